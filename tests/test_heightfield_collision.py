"""The per-prism heightfield collision on real MuJoCo-Warp (CPU): the same contacts and trajectories as
MuJoCo-Warp's own heightfield narrowphase, for every convex geom type on a rough heightfield and for ANYmal
on the rough grid with its collision window, and its buffer's overflow reported rather than silent."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import mujoco
import mujoco_warp as mjw
import numpy as np
import pytest
import torch

import tasks
from asap_robotics.config import EnvConfig
from asap_robotics.env import Env
from asap_robotics.heightfield_collision import (
    PRISM_BUFFER_OVERFLOW,
    ContactRow,
    HeightfieldCollision,
    contact_rows,
)

FALLING_SHAPES = """
<mujoco>
  <asset><hfield name="rough" nrow="21" ncol="31" size="1.5 1 0.3 0.1"/></asset>
  <worldbody>
    <geom type="hfield" hfield="rough"/>
    <body pos="0.1 0 0.35"><freejoint/><geom type="sphere" size="0.05"/></body>
    <body pos="-0.4 0.2 0.35"><freejoint/><geom type="cylinder" size="0.06 0.03"/></body>
    <body pos="0.5 -0.3 0.4"><freejoint/><geom type="capsule" size="0.04 0.1" euler="0 60 0"/></body>
    <body pos="-0.5 -0.4 0.4"><freejoint/><geom type="box" size="0.08 0.06 0.05" euler="10 20 30"/></body>
    <body pos="0.6 0.5 0.4"><freejoint/><geom type="ellipsoid" size="0.07 0.05 0.04"/></body>
  </worldbody>
</mujoco>"""
"""Five convex shapes dropped onto a random heightfield of 0.1 m cells."""

WORLDS = 6


def falling_shapes() -> mujoco.MjModel:
    model = mujoco.MjModel.from_xml_string(FALLING_SHAPES)
    model.hfield_data[:] = np.random.default_rng(0).uniform(0.25, 0.75, model.hfield_data.shape)
    return model


def upload(model: mujoco.MjModel, per_prism: HeightfieldCollision | None) -> tuple[mjw.Model, mjw.Data]:
    m = mjw.put_model(model)
    d = mjw.make_data(model, nworld=WORLDS, nconmax=64, njmax=256)
    if per_prism is not None:
        per_prism.bind(m, d)
    qpos = np.tile(model.qpos0, (WORLDS, 1))
    offsets = np.random.default_rng(1).uniform(-0.05, 0.05, (WORLDS, model.nbody - 1, 3))
    for body in range(model.nbody - 1):
        qpos[:, 7 * body : 7 * body + 3] += offsets[:, body]
    d.qpos.assign(qpos.astype(np.float32))
    return m, d


def contacts(d: mjw.Data) -> list[ContactRow]:
    """:func:`contact_rows` sorted by world, geoms and index: a heightfield's contacts come last with the
    per-prism collision, in world order with MuJoCo-Warp's."""
    return sorted(contact_rows(d), key=lambda row: row[:4])


def test_every_convex_shape_gets_mujoco_warps_heightfield_contacts() -> None:
    """Dropped, bouncing and coming to rest on the heightfield: at every step the same contacts (pairs,
    positions, depths, frames) as MuJoCo-Warp's narrowphase, and the same trajectory, to the bit on the
    Warp CPU device (a GPU's atomics order contacts differently from step to step anyway)."""
    model = falling_shapes()
    per_prism = HeightfieldCollision(prisms_per_world=256)
    own_m, own_d = upload(model, None)
    m, d = upload(model, per_prism)
    assert sorted(per_prism.other_types) == sorted(
        int(t) for t in (mjw.GeomType.SPHERE, mjw.GeomType.CYLINDER, mjw.GeomType.CAPSULE,
                         mjw.GeomType.BOX, mjw.GeomType.ELLIPSOID)
    )  # fmt: skip
    assert m.nxn_geom_pair_filtered.shape[0] == own_m.nxn_geom_pair_filtered.shape[0] - 5
    assert sum(m.geom_pair_type_count) == sum(own_m.geom_pair_type_count) - 5, "MuJoCo-Warp still launches"
    touched: set[int] = set()
    most = 0
    for step in range(150):
        mjw.step(own_m, own_d)
        mjw.step(m, d)
        theirs, ours = contacts(own_d), contacts(d)
        assert [row[:4] for row in ours] == [row[:4] for row in theirs], f"step {step}: other contacts"
        for a, b in zip(ours, theirs, strict=True):
            assert np.array_equal(a[4], b[4]), f"step {step}, contact {a[:4]}"
        touched |= {row[2] for row in ours}
        most = max(most, max((row[3] for row in ours), default=0))
        assert np.array_equal(d.qpos.numpy(), own_d.qpos.numpy()), f"step {step}: trajectories parted"
    assert touched == set(range(1, 6)), "a shape never touched the heightfield"
    assert most == 3, "no pair kept four contacts"
    assert d.overflow.numpy().max() == 0


def test_a_buffer_too_small_is_reported_not_silent() -> None:
    model = falling_shapes()
    m, d = upload(model, HeightfieldCollision(prisms_per_world=2))
    for _ in range(80):
        mjw.step(m, d)
    assert (d.overflow.numpy() & PRISM_BUFFER_OVERFLOW).any()
    assert np.isfinite(d.qpos.numpy()).all()


def test_bad_settings_are_one_line_errors() -> None:
    with pytest.raises(ValueError, match="prisms_per_world must be positive, got 0"):
        HeightfieldCollision(prisms_per_world=0)
    flat = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><geom type='plane' size='1 1 1'/>"
        "<body><freejoint/><geom type='sphere' size='0.1'/></body></worldbody></mujoco>"
    )
    with pytest.raises(ValueError, match="no colliding geom-heightfield pair"):
        HeightfieldCollision(8).bind(mjw.put_model(flat), mjw.make_data(flat, nworld=1))


ANYMAL_WORLDS = 12
"""Six sub-terrain types at a low and a high level."""


def mujoco_warps_collision(cfg: EnvConfig) -> None:
    cfg.sim = dataclasses.replace(cfg.sim, hfield_collision="mujoco_warp")


@pytest.fixture(scope="module")
def anymal_pair() -> Iterator[tuple[Env, Env]]:
    """MuJoCo-Warp's heightfield narrowphase, and the task's default: the per-prism collision."""
    yield (
        tasks.make_env(
            "anymal_rough", num_envs=ANYMAL_WORLDS, device="cpu", seed=0, configure=mujoco_warps_collision
        ),
        tasks.make_env("anymal_rough", num_envs=ANYMAL_WORLDS, device="cpu", seed=0),
    )


def test_anymal_on_the_rough_grid_touches_the_terrain_as_with_mujoco_warps_collision(
    anymal_pair: tuple[Env, Env],
) -> None:
    """With the collision window, on every sub-terrain type at a low and a high level, under random
    actions: each step's contacts are MuJoCo-Warp's, and the trajectory is the same to the bit."""
    own, ours = anymal_pair
    assert ours.sim.hfield_collision is not None and own.sim.hfield_collision is None
    terrain = own.terrain
    assert terrain is not None
    columns = [int(np.nonzero(terrain.tile_types[0] == k)[0][0]) for k in range(len(terrain.type_names))]
    rows, cols = [1, 8] * len(columns), [c for c in columns for _ in range(2)]
    for env in anymal_pair:
        torch.manual_seed(5)
        assert env.terrain_levels is not None
        env.terrain_levels.assign(torch.tensor(rows), torch.tensor(cols))
        env.terrain_curriculum_active = False
        env._start_every_episode()
    generator = torch.Generator().manual_seed(1)
    field_contacts = 0
    for step in range(120):
        action = torch.randn(ANYMAL_WORLDS, own.num_actions, generator=generator) * 0.5
        for env in anymal_pair:
            torch.manual_seed(step)
            env.step(action)
        theirs, mine = contacts(own.sim.wp_data), contacts(ours.sim.wp_data)
        assert [row[:4] for row in mine] == [row[:4] for row in theirs], f"step {step}: other contacts"
        for a, b in zip(mine, theirs, strict=True):
            assert np.array_equal(a[4], b[4]), f"step {step}, contact {a[:4]}"
        assert torch.equal(ours.sim.qpos, own.sim.qpos), f"step {step}: trajectories parted"
        field_contacts += sum(
            int(own.sim.mj_model.geom_type[row[1]] == mujoco.mjtGeom.mjGEOM_HFIELD) for row in theirs
        )
    assert field_contacts > 1000, f"only {field_contacts} heightfield contacts in 120 steps"
    assert not (ours.sim.overflow & PRISM_BUFFER_OVERFLOW).any()
