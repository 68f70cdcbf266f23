# Warp kernels index arrays and unpack wp.tid() in ways mypy cannot type (Warp compiles them, not Python):
# mypy: disable-error-code="index,misc,valid-type,attr-defined,no-any-return,call-overload,operator"
# Warp types a literal as a constant; int(0) makes a variable a loop may change, so keep those casts:
# ruff: noqa: UP018, RUF046
"""Geom–heightfield contacts with one thread per heightfield prism: MuJoCo-Warp's contacts, spread wider.

MuJoCo-Warp collides a geom with a heightfield in one GPU thread: the thread walks the grid cells under the
geom's bounds and runs GJK (EPA when they penetrate) on each cell's two triangular prisms one after
another, then keeps up to four of the contacts it found. A legged robot gives each world a few such pairs
(ANYmal on rough terrain: 2.4 feet and 0.95 foot adapters a physics step), so in each warp one or two
threads walk 4–18 prisms while the others wait, and the walk is most of a rough-terrain physics step.

Here the same work is spread over three stages, run from MuJoCo-Warp's contact-filter callback at the end
of its collision pass (inside the recorded step, no host sync):

1. *candidates*: a thread per world and geom–heightfield pair runs MuJoCo-Warp's own broadphase test and
   heightfield filter, and lists the pairs that pass with the grid range under the geom;
2. *prisms*: a thread per prism of a listed pair builds that prism as MuJoCo-Warp does (the same vertices,
   margin and GJK start point) and runs MuJoCo-Warp's ``ccd`` on it; one launch per geom type colliding
   with the heightfield (ANYmal: feet, foot adapters, box slots), side by side on their own streams on a
   GPU;
3. *contacts*: a thread per listed pair goes through its prisms' results in MuJoCo-Warp's order and keeps
   the contacts it keeps: the deepest, the one farthest from it, the one farthest from their line, the one
   farthest from the triangle's edges (MuJoCo's ``mjc_ConvexHField`` rule).

The pairs leave MuJoCo-Warp's pair list, so its broadphase and heightfield kernels no longer see them. The
contacts are the same; they land in the contact buffer after MuJoCo-Warp's others rather than among them,
so the constraint solver sums them in another order (``tests/test_heightfield_collision.py``).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import mujoco_warp as mjw
import numpy as np
import warp as wp
from mujoco_warp._src.collision_convex import _hfield_filter
from mujoco_warp._src.collision_core import contact_params, geom_collision_pair, write_contact
from mujoco_warp._src.collision_driver import MJ_COLLISION_TABLE, _broadphase_filter
from mujoco_warp._src.collision_gjk import ccd
from mujoco_warp._src.math import make_frame, upper_trid_index
from mujoco_warp._src.types import (
    MJ_MAX_EPAFACES,
    MJ_MAX_EPAHORIZON,
    MJ_MAXCONPAIR,
    MJ_MAXVAL,
    CollisionType,
    EnableBit,
    GeomType,
    OverflowType,
    mat63,
    vec5,
)

PRISM_BUFFER_OVERFLOW = 1 << 16
"""Overflow bit (in MuJoCo-Warp's per-world mask, above its own bits) for a pair or prism that did not fit
this module's buffers (``SimConfig.hfield_prisms_per_world``); its contacts are missing that step."""

NEXT_CONTACT_MIN_DISTANCE = 1.0e-3
"""A further contact of a pair closer than this (m, or m² for the line and edge scores) to the ones kept is
not kept (MuJoCo-Warp's ``MIN_DIST_TO_NEXT_CONTACT``)."""


@functools.cache
def _candidates_kernel(broadphase: tuple[int, ...]) -> Any:
    overlaps = _broadphase_filter(*broadphase)

    @wp.kernel(module="unique", enable_backward=False)
    def find_candidates(
        geom_type: wp.array[int],
        geom_dataid: wp.array2d[int],
        geom_size: wp.array2d[wp.vec3],
        geom_rbound: wp.array2d[float],
        geom_margin: wp.array2d[float],
        geom_gap: wp.array2d[float],
        geom_aabb: wp.array3d[wp.vec3],
        pair_margin: wp.array2d[float],
        pair_gap: wp.array2d[float],
        mesh_vertadr: wp.array[int],
        mesh_vertnum: wp.array[int],
        mesh_graphadr: wp.array[int],
        mesh_vert: wp.array[wp.vec3],
        mesh_graph: wp.array[int],
        hfield_size: wp.array[wp.vec4],
        hfield_nrow: wp.array[int],
        hfield_ncol: wp.array[int],
        geom_xpos: wp.array2d[wp.vec3],
        geom_xmat: wp.array2d[wp.mat33],
        pairs: wp.array[wp.vec2i],
        pair_ids: wp.array[wp.vec2i],
        type_slot: wp.array[int],
        candidate_capacity: int,
        prism_capacity: int,
        ncandidate: wp.array[int],
        nprism: wp.array[int],
        candidate_pair: wp.array[wp.vec2i],
        candidate_pairid: wp.array[wp.vec2i],
        candidate_world: wp.array[int],
        candidate_grid: wp.array[wp.vec4i],
        candidate_zmin: wp.array[float],
        candidate_first_prism: wp.array[int],
        candidate_nprism: wp.array[int],
        prism_candidate: wp.array[int],
        overflow: wp.array[int],
    ):
        world, element = wp.tid()
        pair = pairs[element]
        field = pair[0]
        other = pair[1]
        pair_id = pair_ids[element]
        if not wp.static(overlaps)(
            geom_aabb, geom_rbound, geom_margin, geom_gap, pair_margin, pair_gap, geom_xpos, geom_xmat,
            field, other, pair_id[0], world,
        ):  # fmt: skip
            return
        outside, xmin, xmax, ymin, ymax, zmin, _zmax = _hfield_filter(
            geom_type, geom_dataid, geom_size, geom_rbound, geom_margin, mesh_vertadr, mesh_vertnum,
            mesh_graphadr, mesh_vert, mesh_graph, hfield_size, geom_xpos, geom_xmat, world, field, other,
        )  # fmt: skip
        if outside:
            return
        data = geom_dataid[world % geom_dataid.shape[0], field]
        size = hfield_size[data]
        nrow = hfield_nrow[data]
        ncol = hfield_ncol[data]
        # The grid range under the geom's bounds, as MuJoCo-Warp computes it.
        x_scale = 0.5 * float(ncol - 1) / size[0]
        y_scale = 0.5 * float(nrow - 1) / size[1]
        cmin = wp.max(0, int(wp.floor((xmin + size[0]) * x_scale)))
        cmax = wp.min(ncol - 1, int(wp.ceil((xmax + size[0]) * x_scale)))
        rmin = wp.max(0, int(wp.floor((ymin + size[1]) * y_scale)))
        rmax = wp.min(nrow - 1, int(wp.ceil((ymax + size[1]) * y_scale)))
        count = 2 * (cmax - cmin) * (rmax - rmin)
        if cmax <= cmin or rmax <= rmin:
            return
        slot = type_slot[geom_type[other]]
        local = wp.atomic_add(ncandidate, slot, 1)
        if local >= candidate_capacity:
            wp.atomic_or(overflow, world, PRISM_BUFFER_OVERFLOW)
            return
        candidate = slot * candidate_capacity + local
        candidate_pair[candidate] = pair
        candidate_pairid[candidate] = pair_id
        candidate_world[candidate] = world
        candidate_grid[candidate] = wp.vec4i(rmin, rmax, cmin, cmax)
        candidate_zmin[candidate] = zmin
        first = wp.atomic_add(nprism, slot, count)
        if first + count > prism_capacity:
            wp.atomic_or(overflow, world, PRISM_BUFFER_OVERFLOW)
            candidate_nprism[candidate] = 0
            return
        candidate_first_prism[candidate] = first
        candidate_nprism[candidate] = count
        for k in range(count):
            prism_candidate[slot * prism_capacity + first + k] = candidate

    return find_candidates


@functools.cache
def _prisms_kernel(other_type: int, gjk_iterations: int, epa_iterations: int, warn_epa_horizon: bool) -> Any:
    @wp.kernel(module="unique", enable_backward=False)
    def collide_prisms(
        opt_ccd_tolerance: wp.array[float],
        geom_type: wp.array[int],
        geom_condim: wp.array[int],
        geom_dataid: wp.array2d[int],
        geom_priority: wp.array[int],
        geom_solmix: wp.array2d[float],
        geom_solref: wp.array2d[wp.vec2],
        geom_solimp: wp.array2d[vec5],
        geom_size: wp.array2d[wp.vec3],
        geom_friction: wp.array2d[wp.vec3],
        geom_margin: wp.array2d[float],
        geom_gap: wp.array2d[float],
        geom_adhesion: wp.array2d[float],
        mesh_vertadr: wp.array[int],
        mesh_vertnum: wp.array[int],
        mesh_graphadr: wp.array[int],
        mesh_vert: wp.array[wp.vec3],
        mesh_graph: wp.array[int],
        mesh_polynum: wp.array[int],
        mesh_polyadr: wp.array[int],
        mesh_polynormal: wp.array[wp.vec3],
        mesh_polyvertadr: wp.array[int],
        mesh_polyvertnum: wp.array[int],
        mesh_polyvert: wp.array[int],
        mesh_polymapadr: wp.array[int],
        mesh_polymapnum: wp.array[int],
        mesh_polymap: wp.array[int],
        hfield_size: wp.array[wp.vec4],
        hfield_nrow: wp.array[int],
        hfield_ncol: wp.array[int],
        hfield_adr: wp.array[int],
        hfield_data: wp.array[float],
        pair_dim: wp.array[int],
        pair_solref: wp.array2d[wp.vec2],
        pair_solreffriction: wp.array2d[wp.vec2],
        pair_solimp: wp.array2d[vec5],
        pair_margin: wp.array2d[float],
        pair_gap: wp.array2d[float],
        pair_adhesion: wp.array2d[float],
        pair_friction: wp.array2d[vec5],
        geom_xpos: wp.array2d[wp.vec3],
        geom_xmat: wp.array2d[wp.mat33],
        slot: int,
        prism_capacity: int,
        scratch_capacity: int,
        nprism: wp.array[int],
        prism_candidate: wp.array[int],
        candidate_pair: wp.array[wp.vec2i],
        candidate_pairid: wp.array[wp.vec2i],
        candidate_world: wp.array[int],
        candidate_grid: wp.array[wp.vec4i],
        candidate_zmin: wp.array[float],
        candidate_first_prism: wp.array[int],
        candidate_nprism: wp.array[int],
        epa_vert: wp.array2d[wp.vec3],
        epa_vert_index: wp.array2d[int],
        epa_face: wp.array2d[int],
        epa_pr: wp.array2d[wp.vec3],
        epa_norm2: wp.array2d[float],
        epa_horizon: wp.array2d[int],
        nscratch: wp.array[int],
        prism_touches: wp.array[int],
        prism_dist: wp.array[float],
        prism_pos: wp.array[wp.vec3],
        prism_normal: wp.array[wp.vec3],
        overflow: wp.array[int],
    ):
        p = wp.tid()
        if p >= wp.min(nprism[slot], prism_capacity):
            return
        index = slot * prism_capacity + p
        prism_touches[index] = 0
        candidate = prism_candidate[index]
        k = p - candidate_first_prism[candidate]
        if k < 0 or k >= candidate_nprism[candidate]:
            return  # a range reserved by a pair that did not fit (its entries are stale)
        world = candidate_world[candidate]
        pair = candidate_pair[candidate]
        field = pair[0]
        grid = candidate_grid[candidate]
        # MuJoCo-Warp walks row r's grid points in the order (cmin, r+1), (cmin, r), (cmin+1, r+1),
        # (cmin+1, r), ...; every point from the third on closes a prism with the two before it.
        per_row = 2 * (grid[3] - grid[2])
        row = grid[0] + k // per_row
        step = k % per_row

        _pair, margin, gap, _condim, _friction, _solref, _solreffriction, _solimp, _adhesion = contact_params(
            geom_condim, geom_priority, geom_solmix, geom_solref, geom_solimp, geom_friction, geom_margin,
            geom_gap, geom_adhesion, pair_dim, pair_solref, pair_solreffriction, pair_solimp, pair_margin,
            pair_gap, pair_adhesion, pair_friction, candidate_pair, candidate_pairid, candidate, world,
        )  # fmt: skip
        data = geom_dataid[world % geom_dataid.shape[0], field]
        size = hfield_size[data]
        nrow = hfield_nrow[data]
        ncol = hfield_ncol[data]
        adr = hfield_adr[data]
        dx = (2.0 * size[0]) / float(ncol - 1)
        dy = (2.0 * size[1]) / float(nrow - 1)
        prism = mat63()
        for n in range(3):
            point = step + n
            column = grid[2] + point // 2
            r = row + 1 - point % 2
            x = dx * float(column) - size[0]
            y = dy * float(r) - size[1]
            prism[n, 0] = x
            prism[n, 1] = y
            prism[n, 2] = -size[3]
            prism[n + 3, 0] = x
            prism[n + 3, 1] = y
            # The pair's margin lifts the surface, as in MuJoCo-Warp.
            prism[n + 3, 2] = hfield_data[adr + r * ncol + column] * size[2] + margin
        zmin = candidate_zmin[candidate]
        if prism[3, 2] < zmin and prism[4, 2] < zmin and prism[5, 2] < zmin:
            return
        scratch = wp.atomic_add(nscratch, 0, 1)
        if scratch >= scratch_capacity:
            wp.atomic_or(overflow, world, PRISM_BUFFER_OVERFLOW)
            return

        geom1, geom2 = geom_collision_pair(
            geom_type, geom_dataid, geom_size, mesh_vertadr, mesh_vertnum, mesh_graphadr, mesh_vert,
            mesh_graph, mesh_polynum, mesh_polyadr, mesh_polynormal, mesh_polyvertadr, mesh_polyvertnum,
            mesh_polyvert, mesh_polymapadr, mesh_polymapnum, mesh_polymap, geom_xpos, geom_xmat, pair, world,
        )  # fmt: skip
        # The other geom in the heightfield's frame, the heightfield at the origin.
        field_pos = geom_xpos[world, field]
        field_mat = geom_xmat[world, field]
        field_mat_t = wp.transpose(field_mat)
        geom2.pos = field_mat_t @ (geom2.pos - field_pos)
        geom2.rot = field_mat_t @ geom2.rot
        geom2.margin = margin
        geom1.pos = wp.vec3(0.0, 0.0, 0.0)
        geom1.rot = wp.identity(n=3, dtype=float)
        geom1.polyvert = prism
        center = geom1.pos + geom1.rot @ (
            prism[0] + prism[1] + prism[2] + prism[3] + prism[4] + prism[5]
        ) * wp.static(1.0 / 6.0)
        dist, ncontact, w1, w2, _index = ccd(
            opt_ccd_tolerance[world % opt_ccd_tolerance.shape[0]],
            0.0,
            gjk_iterations,
            epa_iterations,
            geom1,
            geom2,
            wp.static(int(GeomType.HFIELD)),
            other_type,
            center,
            geom2.pos,
            epa_vert[scratch],
            epa_vert_index[scratch],
            epa_face[scratch],
            epa_pr[scratch],
            epa_norm2[scratch],
            epa_horizon[scratch],
            warn_epa_horizon,
            world,
            overflow,
        )
        # ccd reports one contact for separated geoms too.
        if ncontact == 0 or dist >= margin + gap:
            return
        frame = make_frame(w1 - w2)
        prism_touches[index] = 1
        prism_dist[index] = dist
        prism_pos[index] = field_mat @ (0.5 * (w1 + w2)) + field_pos
        prism_normal[index] = field_mat @ wp.vec3(frame[0, 0], frame[0, 1], frame[0, 2])

    return collide_prisms


@wp.func
def _spread(
    kind: int, point: wp.vec3, deepest: wp.vec3, second: wp.vec3, third: wp.vec3, normal: wp.vec3
) -> float:
    """How far ``point`` lies from the contacts kept so far: from the deepest (kind 1), from the line through
    the deepest and the second (kind 2), from the edges deepest–third and second–third (kind 3)."""
    if kind == 1:
        return wp.norm_l2(point - deepest)
    if kind == 2:
        return wp.abs(wp.dot(point - deepest, wp.cross(normal, deepest - second)))
    return wp.abs(wp.dot(point - deepest, wp.cross(normal, deepest - third))) + wp.abs(
        wp.dot(second - point, wp.cross(normal, second - third))
    )


@wp.kernel(enable_backward=False)
def _keep_contacts(
    geom_condim: wp.array[int],
    geom_priority: wp.array[int],
    geom_solmix: wp.array2d[float],
    geom_solref: wp.array2d[wp.vec2],
    geom_solimp: wp.array2d[vec5],
    geom_friction: wp.array2d[wp.vec3],
    geom_margin: wp.array2d[float],
    geom_gap: wp.array2d[float],
    geom_adhesion: wp.array2d[float],
    pair_dim: wp.array[int],
    pair_solref: wp.array2d[wp.vec2],
    pair_solreffriction: wp.array2d[wp.vec2],
    pair_solimp: wp.array2d[vec5],
    pair_margin: wp.array2d[float],
    pair_gap: wp.array2d[float],
    pair_adhesion: wp.array2d[float],
    pair_friction: wp.array2d[vec5],
    naconmax: int,
    candidate_capacity: int,
    prism_capacity: int,
    ncandidate: wp.array[int],
    candidate_pair: wp.array[wp.vec2i],
    candidate_pairid: wp.array[wp.vec2i],
    candidate_world: wp.array[int],
    candidate_first_prism: wp.array[int],
    candidate_nprism: wp.array[int],
    prism_touches: wp.array[int],
    prism_dist: wp.array[float],
    prism_pos: wp.array[wp.vec3],
    prism_normal: wp.array[wp.vec3],
    contact_dist: wp.array[float],
    contact_pos: wp.array[wp.vec3],
    contact_frame: wp.array[wp.mat33],
    contact_includemargin: wp.array[float],
    contact_friction: wp.array[vec5],
    contact_solref: wp.array[wp.vec2],
    contact_solreffriction: wp.array[wp.vec2],
    contact_solimp: wp.array[vec5],
    contact_dim: wp.array[int],
    contact_geom: wp.array[wp.vec2i],
    contact_efc_address: wp.array2d[int],
    contact_worldid: wp.array[int],
    contact_type: wp.array[int],
    contact_geomcollisionid: wp.array[int],
    contact_adhesion: wp.array[float],
    nacon: wp.array[int],
    overflow: wp.array[int],
):
    slot, local = wp.tid()
    if local >= wp.min(ncandidate[slot], candidate_capacity):
        return
    candidate = slot * candidate_capacity + local
    world = candidate_world[candidate]
    first = slot * prism_capacity + candidate_first_prism[candidate]

    # The touching prisms in MuJoCo-Warp's order, at most MJ_MAXCONPAIR of them (those before ``end``); the
    # deepest is the first of the smallest distance. Read in place: per-thread copies of up to
    # MJ_MAXCONPAIR contacts would sit in slow local memory.
    count = int(0)
    end = candidate_nprism[candidate]
    deepest = int(-1)
    deepest_dist = float(MJ_MAXVAL)
    for k in range(candidate_nprism[candidate]):
        if count >= MJ_MAXCONPAIR:
            wp.atomic_or(overflow, world, int(OverflowType.HFIELD))
            end = k
            break
        if prism_touches[first + k] == 0:
            continue
        if prism_dist[first + k] < deepest_dist:
            deepest_dist = prism_dist[first + k]
            deepest = k
        count += 1
    if count == 0:
        return

    _, margin, gap, condim, friction, solref, solreffriction, solimp, adhesion = contact_params(
        geom_condim, geom_priority, geom_solmix, geom_solref, geom_solimp, geom_friction, geom_margin,
        geom_gap, geom_adhesion, pair_dim, pair_solref, pair_solreffriction, pair_solimp, pair_margin,
        pair_gap, pair_adhesion, pair_friction, candidate_pair, candidate_pairid, candidate, world,
    )  # fmt: skip
    pair = candidate_pair[candidate]
    pair_id = candidate_pairid[candidate]
    deepest_point = prism_pos[first + deepest]
    deepest_normal = prism_normal[first + deepest]
    kept = wp.vec4i(deepest, -1, -1, -1)
    second = wp.vec3(0.0)
    third = wp.vec3(0.0)
    for kind in range(4):
        chosen = deepest
        if kind > 0:
            chosen = int(-1)
            best = float(-MJ_MAXVAL)
            for k in range(end):
                if prism_touches[first + k] == 0 or k == kept[0] or k == kept[1] or k == kept[2]:
                    continue
                spread = _spread(kind, prism_pos[first + k], deepest_point, second, third, deepest_normal)
                if spread > best:
                    best = spread
                    chosen = k
            if chosen == -1 or (best > 0.0 and best < NEXT_CONTACT_MIN_DISTANCE):
                return
            kept[kind] = chosen
        point = prism_pos[first + chosen]
        if kind == 1:
            second = point
        if kind == 2:
            third = point
        frame = make_frame(prism_normal[first + chosen])
        write_contact(
            naconmax, kind, prism_dist[first + chosen], point, frame, margin, gap, condim, friction, solref,
            solreffriction, solimp, adhesion, pair, pair_id, world, contact_dist, contact_pos, contact_frame,
            contact_includemargin, contact_friction, contact_solref, contact_solreffriction, contact_solimp,
            contact_dim, contact_geom, contact_efc_address, contact_worldid, contact_type,
            contact_geomcollisionid, contact_adhesion, nacon,
        )  # fmt: skip


@dataclasses.dataclass
class _SideStreams:
    """The GPU streams the second and later geom types' prism launches run on, and the events that fork
    them from the caller's stream and join them back."""

    streams: list[wp.Stream]
    fork: wp.Event
    joins: list[wp.Event]


class HeightfieldCollision:
    """Takes every geom–heightfield pair of one MuJoCo-Warp model from its collision pass and collides them
    with one thread per prism (see the module docstring)."""

    def __init__(self, prisms_per_world: int) -> None:
        """``prisms_per_world``: buffer size, prisms (touching or not) per world and step, summed over all
        worlds; a step that needs more marks :data:`PRISM_BUFFER_OVERFLOW` and loses those contacts."""
        if prisms_per_world < 1:
            raise ValueError(f"prisms_per_world must be positive, got {prisms_per_world}")
        self.prisms_per_world = prisms_per_world
        self.pairs: np.ndarray = np.zeros((0, 2), dtype=np.int32)
        """The geom pairs taken over, heightfield first."""

    def bind(self, model: mjw.Model, data: mjw.Data) -> None:
        """Move ``model``'s geom–heightfield pairs here and hook :meth:`collide` into its collision pass."""
        if model.opt.enableflags & EnableBit.SLEEP:
            raise ValueError("the per-prism heightfield collision does not support sleeping bodies")
        pairs = model.nxn_geom_pair_filtered.numpy()
        pair_ids = model.nxn_pairid_filtered.numpy()
        types = model.geom_type.numpy()
        field = int(GeomType.HFIELD)
        with_field = (types[pairs[:, 0]] == field) | (types[pairs[:, 1]] == field)
        if not with_field.any():
            raise ValueError("the model has no colliding geom-heightfield pair")
        if (pair_ids[with_field] != -1).any():
            raise ValueError(
                "the per-prism heightfield collision does not support explicit contact pairs or collision "
                "sensors on heightfields"
            )
        taken = pairs[with_field]
        swap = types[taken[:, 0]] != field
        taken[swap] = taken[swap][:, ::-1]
        if (types[taken[:, 1]] == field).any():
            raise ValueError("heightfield-heightfield pairs do not collide in MuJoCo")
        self.pairs = taken
        device = model.geom_type.device
        model.nxn_geom_pair_filtered = wp.array(pairs[~with_field], dtype=wp.vec2i, device=device)
        model.nxn_pairid_filtered = wp.array(pair_ids[~with_field], dtype=wp.vec2i, device=device)

        self.other_types = sorted({int(t) for t in types[taken[:, 1]]})
        type_slot = np.full(len(GeomType), -1, dtype=np.int32)
        type_slot[self.other_types] = np.arange(len(self.other_types))
        nslot = len(self.other_types)
        self._model, self._data = model, data
        self._pairs: wp.array = wp.array(taken, dtype=wp.vec2i, device=device)
        self._pair_ids: wp.array = wp.array(pair_ids[with_field], dtype=wp.vec2i, device=device)
        self._type_slot: wp.array = wp.array(type_slot, dtype=int, device=device)
        # Buffers: every slot (other geom type) gets the whole budget, since one type may take it all.
        self.prism_capacity = data.nworld * self.prisms_per_world
        self.candidate_capacity = data.nworld * min(len(taken), 16)
        self.scratch_capacity = self.prism_capacity
        nc, npr = nslot * self.candidate_capacity, nslot * self.prism_capacity

        def zeros(n: int | tuple[int, int], dtype: Any) -> wp.array:
            return wp.zeros(n, dtype=dtype, device=device)

        self._ncandidate = zeros(nslot, int)
        self._nprism = zeros(nslot, int)
        self._nscratch = zeros(1, int)
        self._candidate = {
            "pair": zeros(nc, wp.vec2i),
            "pairid": zeros(nc, wp.vec2i),
            "world": zeros(nc, int),
            "grid": zeros(nc, wp.vec4i),
            "zmin": zeros(nc, float),
            "first_prism": zeros(nc, int),
            "nprism": zeros(nc, int),
        }
        self._prism_candidate = zeros(npr, int)
        self._prism = {
            "touches": zeros(npr, int),
            "dist": zeros(npr, float),
            "pos": zeros(npr, wp.vec3),
            "normal": zeros(npr, wp.vec3),
        }
        epa = model.opt.ccd_iterations
        self._epa = [
            zeros((self.scratch_capacity, 10 + 2 * epa), wp.vec3),
            zeros((self.scratch_capacity, 10 + 2 * epa), int),
            zeros((self.scratch_capacity, 6 + MJ_MAX_EPAFACES * epa), int),
            zeros((self.scratch_capacity, 6 + MJ_MAX_EPAFACES * epa), wp.vec3),
            zeros((self.scratch_capacity, 6 + MJ_MAX_EPAFACES * epa), float),
            zeros((self.scratch_capacity, MJ_MAX_EPAHORIZON), int),
        ]
        # On a GPU each geom type's prisms run on a stream of their own, side by side: each launch is bound
        # by its slowest thread (one EPA), not by the threads it keeps busy, so one after another they cost
        # the sum of their tails and side by side about the longest. The first type stays on the caller's
        # stream; the others fork from it and join it again before the contacts are kept.
        self._side_streams: _SideStreams | None = None
        if wp.get_device(device).is_cuda and nslot > 1:
            self._side_streams = _SideStreams(
                streams=[wp.Stream(device) for _ in range(nslot - 1)],
                fork=wp.Event(device),
                joins=[wp.Event(device) for _ in range(nslot - 1)],
            )
        chained = model.callback.contactfilter

        def contact_filter(m: mjw.Model, d: mjw.Data) -> None:
            self.collide()
            if chained is not None:
                chained(m, d)

        model.callback = dataclasses.replace(model.callback, contactfilter=contact_filter)
        _skip_heightfield_launches(model)

    def collide(self) -> None:
        """Append the taken pairs' contacts to the data's contact buffer (Warp launches: recordable)."""
        m, d = self._model, self._data
        self._ncandidate.zero_()
        self._nprism.zero_()
        self._nscratch.zero_()
        c = self._candidate
        broadphase = (
            int(m.opt.broadphase_filter),
            m.geom_aabb.shape[0],
            m.geom_rbound.shape[0],
            m.geom_margin.shape[0],
            m.geom_gap.shape[0],
            m.pair_margin.shape[0],
            m.pair_gap.shape[0],
        )
        wp.launch(
            _candidates_kernel(broadphase),
            dim=(d.nworld, len(self.pairs)),
            inputs=[
                m.geom_type, m.geom_dataid, m.geom_size, m.geom_rbound, m.geom_margin, m.geom_gap,
                m.geom_aabb, m.pair_margin, m.pair_gap, m.mesh_vertadr, m.mesh_vertnum, m.mesh_graphadr,
                m.mesh_vert, m.mesh_graph, m.hfield_size, m.hfield_nrow, m.hfield_ncol, d.geom_xpos,
                d.geom_xmat, self._pairs, self._pair_ids, self._type_slot, self.candidate_capacity,
                self.prism_capacity,
            ],
            outputs=[
                self._ncandidate, self._nprism, c["pair"], c["pairid"], c["world"], c["grid"], c["zmin"],
                c["first_prism"], c["nprism"], self._prism_candidate, d.overflow,
            ],
        )  # fmt: skip
        materials = [
            m.geom_condim, m.geom_priority, m.geom_solmix, m.geom_solref, m.geom_solimp, m.geom_friction,
            m.geom_margin, m.geom_gap, m.geom_adhesion, m.pair_dim, m.pair_solref, m.pair_solreffriction,
            m.pair_solimp, m.pair_margin, m.pair_gap, m.pair_adhesion, m.pair_friction,
        ]  # fmt: skip
        meshes = [
            m.mesh_vertadr, m.mesh_vertnum, m.mesh_graphadr, m.mesh_vert, m.mesh_graph, m.mesh_polynum,
            m.mesh_polyadr, m.mesh_polynormal, m.mesh_polyvertadr, m.mesh_polyvertnum, m.mesh_polyvert,
            m.mesh_polymapadr, m.mesh_polymapnum, m.mesh_polymap,
        ]  # fmt: skip
        p = self._prism
        warn_epa_horizon = bool(int(m.opt.warn_overflow) & int(OverflowType.EPA_HORIZON))
        side = self._side_streams
        streams: list[wp.Stream | None] = [None] * len(self.other_types)
        if side is not None:
            main = wp.get_stream(d.geom_xpos.device)
            main.record_event(side.fork)
            for stream in side.streams:
                stream.wait_event(side.fork)
            streams = [None, *side.streams]
        for slot, other_type in enumerate(self.other_types):
            wp.launch(
                _prisms_kernel(other_type, m.opt.ccd_iterations, m.opt.ccd_iterations, warn_epa_horizon),
                dim=self.prism_capacity,
                inputs=[
                    m.opt.ccd_tolerance, m.geom_type, m.geom_condim, m.geom_dataid, m.geom_priority,
                    m.geom_solmix, m.geom_solref, m.geom_solimp, m.geom_size, m.geom_friction, m.geom_margin,
                    m.geom_gap, m.geom_adhesion, *meshes, m.hfield_size, m.hfield_nrow, m.hfield_ncol,
                    m.hfield_adr, m.hfield_data, m.pair_dim, m.pair_solref, m.pair_solreffriction,
                    m.pair_solimp, m.pair_margin, m.pair_gap, m.pair_adhesion, m.pair_friction, d.geom_xpos,
                    d.geom_xmat, slot, self.prism_capacity, self.scratch_capacity, self._nprism,
                    self._prism_candidate, c["pair"], c["pairid"], c["world"], c["grid"], c["zmin"],
                    c["first_prism"], c["nprism"], *self._epa, self._nscratch,
                ],
                outputs=[p["touches"], p["dist"], p["pos"], p["normal"], d.overflow],
                stream=streams[slot],
            )  # fmt: skip
        if side is not None:
            for stream, joined in zip(side.streams, side.joins, strict=True):
                stream.record_event(joined)
                main.wait_event(joined)
        contact = d.contact
        wp.launch(
            _keep_contacts,
            dim=(len(self.other_types), self.candidate_capacity),
            inputs=[
                *materials, d.naconmax, self.candidate_capacity, self.prism_capacity, self._ncandidate,
                c["pair"], c["pairid"], c["world"], c["first_prism"], c["nprism"], p["touches"], p["dist"],
                p["pos"], p["normal"],
            ],
            outputs=[
                contact.dist, contact.pos, contact.frame, contact.includemargin, contact.friction,
                contact.solref, contact.solreffriction, contact.solimp, contact.dim, contact.geom,
                contact.efc_address, contact.worldid, contact.type, contact.geomcollisionid, contact.adhesion,
                d.nacon, d.overflow,
            ],
        )  # fmt: skip


ContactRow = tuple[int, int, int, int, np.ndarray]
"""(world, geom, geom, contact index of the pair, [position, depth, frame (9)]) of one contact."""


def contact_rows(d: mjw.Data) -> list[ContactRow]:
    """The contact buffer's rows in its order, copied to the host: what the tests and benchmarks compare
    between this collision and MuJoCo-Warp's."""
    n = int(d.nacon.numpy()[0])
    c = d.contact
    geoms, worlds, index = c.geom.numpy()[:n], c.worldid.numpy()[:n], c.geomcollisionid.numpy()[:n]
    values = np.concatenate(
        [c.pos.numpy()[:n], c.dist.numpy()[:n, None], c.frame.numpy()[:n].reshape(n, 9)], axis=1
    )
    return [(int(worlds[i]), int(geoms[i, 0]), int(geoms[i, 1]), int(index[i]), values[i]) for i in range(n)]


def _skip_heightfield_launches(model: mjw.Model) -> None:
    """Zero MuJoCo-Warp's count of geom-heightfield pairs, so that its narrowphase stops launching its
    heightfield kernels over the whole contact buffer for pairs it no longer gets (3 kernels per physics
    step).

    The count also picks the EPA iterations of box pairs: 16 when box-box is the only convex pair type
    left. Where zeroing would flip that choice the counts stay, and the empty launches with them."""
    counts = list(model.geom_pair_type_count)

    def index(a: GeomType, b: GeomType) -> int:
        return int(upper_trid_index(len(GeomType), int(a), int(b)))

    field = [index(a, b) for (a, b) in MJ_COLLISION_TABLE if GeomType.HFIELD in (a, b)]
    convex = [
        index(a, b)
        for (a, b), kind in MJ_COLLISION_TABLE.items()
        if kind == CollisionType.CONVEX and GeomType.HFIELD not in (a, b)
    ]
    box_box = counts[index(GeomType.BOX, GeomType.BOX)]
    if box_box and box_box == sum(counts[i] for i in convex):
        return
    for i in field:
        counts[i] = 0
    model.geom_pair_type_count = tuple(counts)
