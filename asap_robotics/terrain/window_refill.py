# Warp kernels index arrays and unpack wp.tid() in ways mypy cannot type (Warp compiles them, not Python):
# mypy: disable-error-code="index,misc"
"""The collision window on the device: the Warp kernel that fills each world's slots before a physics step.

See :mod:`asap_robotics.terrain.collision_window` for what the window is. This module holds the part that
needs Warp (kept apart so that importing the terrain stays light).
"""

from __future__ import annotations

import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from asap_robotics.terrain.collision_window import PARK, WindowLayout

BATCHED_FIELDS = ("geom_dataid", "geom_size", "geom_aabb", "geom_rbound")
"""The model fields a slot takes from its terrain geom, one value per world (with the static geom's
``geom_xpos`` / ``geom_xmat``, which are per-world data anyway)."""


@wp.kernel(enable_backward=False)
def _fill_slots(
    qpos: wp.array2d[float],
    root_x: int,
    origin: wp.vec2,
    inverse_cell: float,
    cells_x: int,
    cells_y: int,
    sources: wp.array2d[int],
    slots: wp.array[int],
    source_xpos: wp.array[wp.vec3],
    source_xmat: wp.array[wp.mat33],
    source_size: wp.array[wp.vec3],
    source_aabb: wp.array2d[wp.vec3],
    source_rbound: wp.array[float],
    source_dataid: wp.array[int],
    park: wp.vec3,
    geom_xpos: wp.array2d[wp.vec3],
    geom_xmat: wp.array2d[wp.mat33],
    geom_size: wp.array2d[wp.vec3],
    geom_aabb: wp.array3d[wp.vec3],
    geom_rbound: wp.array2d[float],
    geom_dataid: wp.array2d[int],
    slot_sources: wp.array2d[int],
):
    world, slot = wp.tid()
    x = (qpos[world, root_x] - origin[0]) * inverse_cell
    y = (qpos[world, root_x + 1] - origin[1]) * inverse_cell
    # A non-finite root (a world about to be reset) looks up the first cell.
    finite = wp.isfinite(x) and wp.isfinite(y)
    i = wp.where(finite, wp.clamp(int(wp.floor(wp.clamp(x, -1.0, float(cells_x)))), 0, cells_x - 1), 0)
    j = wp.where(finite, wp.clamp(int(wp.floor(wp.clamp(y, -1.0, float(cells_y)))), 0, cells_y - 1), 0)
    source = sources[i * cells_y + j, slot]
    geom = slots[slot]
    slot_sources[world, slot] = source
    if source < 0:
        geom_xpos[world, geom] = park
        return
    geom_xpos[world, geom] = source_xpos[source]
    geom_xmat[world, geom] = source_xmat[source]
    geom_size[world, geom] = source_size[source]
    geom_aabb[world, geom, 0] = source_aabb[source, 0]
    geom_aabb[world, geom, 1] = source_aabb[source, 1]
    geom_rbound[world, geom] = source_rbound[source]
    geom_dataid[world, geom] = source_dataid[source]


class WindowRefill:
    """Fills the slots of every world of one MuJoCo-Warp model and data from its robot's root position."""

    def __init__(self, layout: WindowLayout, root_qpos_address: int) -> None:
        """``root_qpos_address``: where the robot's free joint starts in ``qpos`` (its x, y lead)."""
        self.layout = layout
        self.root_qpos_address = root_qpos_address
        self._model: mjw.Model | None = None
        self._data: mjw.Data | None = None

    def bind(self, model: mjw.Model, data: mjw.Data) -> None:
        """Attach to the uploaded model and data (whose :data:`BATCHED_FIELDS` have a world dimension)."""
        for name in BATCHED_FIELDS:
            if getattr(model, name).shape[0] != data.nworld:
                raise ValueError(
                    f"the collision window needs {name} batched per world (put_model batch_sizes)"
                )
        self._model, self._data = model, data
        table = self.layout.table
        self._sources: wp.array = wp.array(self.layout.sources, dtype=int)
        self._slots: wp.array = wp.array(self.layout.slots, dtype=int)
        ngeom = model.ngeom
        self._source_xpos = wp.zeros(ngeom, dtype=wp.vec3)
        self._source_xmat = wp.zeros(ngeom, dtype=wp.mat33)
        self._source_size = wp.zeros(ngeom, dtype=wp.vec3)
        self._source_aabb = wp.zeros((ngeom, 2), dtype=wp.vec3)
        self._source_rbound = wp.zeros(ngeom, dtype=float)
        self._source_dataid = wp.zeros(ngeom, dtype=int)
        self.slot_sources = wp.full((data.nworld, len(self.layout.slots)), -1, dtype=int)
        """``(worlds, slots)``: the terrain geom each slot held in the last fill (-1: parked)."""
        self._origin = wp.vec2(*table.origin)
        self._inverse_cell = 1.0 / table.cell_size
        self.read_sources()

    def read_sources(self) -> None:
        """Copy the terrain geoms' shapes and poses the slots take (world 0's), again after ``set_const``
        has recomputed the model's geom bounds."""
        m, d = self._model, self._data
        assert m is not None and d is not None, "bind() first"
        for target, source in (
            (self._source_xpos, d.geom_xpos),
            (self._source_xmat, d.geom_xmat),
            (self._source_size, m.geom_size),
            (self._source_aabb, m.geom_aabb),
            (self._source_rbound, m.geom_rbound),
            (self._source_dataid, m.geom_dataid),
        ):
            wp.copy(target, _first_world(source))

    def fill(self) -> None:
        """Write every world's slots (a Warp launch: recordable in a graph)."""
        m, d = self._model, self._data
        assert m is not None and d is not None, "bind() first"
        nx, ny = self.layout.table.shape
        wp.launch(
            _fill_slots,
            dim=(d.nworld, len(self.layout.slots)),
            inputs=[
                d.qpos,
                self.root_qpos_address,
                self._origin,
                self._inverse_cell,
                nx,
                ny,
                self._sources,
                self._slots,
                self._source_xpos,
                self._source_xmat,
                self._source_size,
                self._source_aabb,
                self._source_rbound,
                self._source_dataid,
                wp.vec3(*PARK),
            ],
            outputs=[
                d.geom_xpos,
                d.geom_xmat,
                m.geom_size,
                m.geom_aabb,
                m.geom_rbound,
                m.geom_dataid,
                self.slot_sources,
            ],
        )

    def slot_sources_torch(self) -> torch.Tensor:
        """:attr:`slot_sources` as a torch tensor (the same memory)."""
        return wp.to_torch(self.slot_sources)


def _first_world(array: wp.array) -> wp.array:
    """World 0's slice of a per-world array, contiguous."""
    return wp.array(np.ascontiguousarray(array.numpy()[0]), dtype=array.dtype, device=array.device)
