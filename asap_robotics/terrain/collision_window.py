"""The collision window: each world collides only with the terrain geoms around its robot.

MuJoCo-Warp's broadphase tests a fixed list of geom pairs in every world and physics step. With every
terrain geom colliding, that list is the robot's colliding geoms times all of the terrain's (ANYmal on the
10 × 20 rough grid: 19 × 1604 = 30,476 pairs), whatever tile the robot stands on, while a foot touches a
handful at a time. The window keeps the list short without changing what the robot touches:

- The full terrain stays in the model (the height scan casts rays against it, the renderer draws it, C
  MuJoCo collides with it), but the model MuJoCo-Warp gets has its tile heightfields and stair boxes
  non-colliding, so they leave the pair list. The border boxes, four of them, collide as before.
- Each world has ``hfield_slots`` heightfield and ``box_slots`` box *slots*: colliding world-body geoms
  that take the shape and place of a terrain geom per world (per-world ``geom_dataid``, ``geom_size``,
  ``geom_aabb``, ``geom_rbound``, and the static geoms' ``geom_xpos`` / ``geom_xmat``, which MuJoCo-Warp's
  kinematics never rewrites). Unused slots are parked far out of reach.
- Before every physics step a Warp kernel looks up, from its robot's root position, which terrain geoms
  lie within ``radius`` of it and writes them into the world's slots: a table lookup on a grid of
  ``cell_size`` cells, precomputed from the terrain, on the device, inside the recorded step graph, with
  no host sync. Resets and terrain-level moves teleport robots; the next physics step refills for them.

Slots list their terrain geoms in the terrain's own geom order (heightfields, then boxes), and the slots
sit in the model in that order too (the heightfield slots before the border, as the tiles are), so a
world's colliding pairs come in the same order as with the full terrain: on the Warp CPU device, the
contacts and the trajectory are then the same to the bit (``tests/test_collision_window.py``).

The radius must cover the robot's colliding geoms from its root in any pose plus the distance it moves in
one physics step: 2 m holds ANYmal (its feet reach ~0.9 m from the base). The table is sized for the worst
cell of the terrain (45 boxes on the rough grid at 2 m and 0.5 m cells, 4 heightfields), so no geom within
reach can be left out; a geom farther than ``radius`` may still be in a slot, which costs a pair, nothing
else.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

PARK = (1.0e4, 1.0e4, -1.0e3)
"""Where unused slots wait, m: farther than any robot goes."""


@dataclass(frozen=True)
class CollisionWindowConfig:
    """Which terrain geoms collide in a world: those within ``radius`` of its robot's root."""

    radius: float = 2.0
    """Terrain geoms whose xy bounds come this close to the robot's root (m) collide in its world. It must
    cover the robot's colliding geoms in any pose, plus its motion during one physics step."""
    cell_size: float = 0.5
    """Edge of the lookup grid's square cells, m: each cell lists the geoms within ``radius`` of any of its
    points. Smaller cells list fewer geoms each (fewer slots) in a larger table."""
    geom_group: int = 5
    """MuJoCo geom group of the slot geoms: not the terrain's, so the height scan's rays never hit them;
    MuJoCo's renderer hides groups 3-5 by default."""


@dataclass(frozen=True)
class WindowTable:
    """For each cell of a grid over the terrain's tiles, the terrain geoms within reach of it.

    Geoms are named by their index in :attr:`Terrain.geom_names`: tiles (row-major) first, then the border,
    then the stair boxes. The border always collides and is in no list.
    """

    origin: tuple[float, float]
    """World (x, y) of the grid's corner with the smallest coordinates, m (the first tile's corner)."""
    cell_size: float
    shape: tuple[int, int]
    """Cells along x and y."""
    hfields: np.ndarray
    """``(cells, hfield_slots)`` int: the tiles within reach of each cell (x-major cell order), ascending,
    padded with -1."""
    boxes: np.ndarray
    """``(cells, box_slots)`` int: the stair boxes within reach of each cell, ascending, padded with -1."""

    @property
    def hfield_slots(self) -> int:
        return self.hfields.shape[1]

    @property
    def box_slots(self) -> int:
        return self.boxes.shape[1]

    def cell(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The cell index of world points (x, y); points off the grid take the nearest cell on it."""
        i = np.clip(
            np.floor((np.asarray(x) - self.origin[0]) / self.cell_size).astype(int), 0, self.shape[0] - 1
        )
        j = np.clip(
            np.floor((np.asarray(y) - self.origin[1]) / self.cell_size).astype(int), 0, self.shape[1] - 1
        )
        return i * self.shape[1] + j


def window_table(
    tiles: np.ndarray, boxes: np.ndarray, grid: tuple[float, float, float, float], cfg: CollisionWindowConfig
) -> WindowTable:
    """The lookup table of the terrain geoms within ``cfg.radius`` of each cell of a grid over ``grid``.

    ``tiles``, ``boxes``: ``(n, 4)`` xy rectangles (xmin, xmax, ymin, ymax) of the tile heightfields and of
    the stair boxes, in the terrain's geom order; ``grid``: (xmin, xmax, ymin, ymax) of the tiles. A cell
    lists a geom when the geom's rectangle comes within ``radius`` plus half the cell's diagonal of the
    cell's centre, so it lists every geom within ``radius`` of any point of the cell. A point off the grid
    looks up the nearest cell: the geoms are all on the grid, so none is nearer to the point than to that
    cell's nearest point.
    """
    if cfg.radius <= 0 or cfg.cell_size <= 0:
        raise ValueError(f"collision window radius {cfg.radius} and cell_size {cfg.cell_size} must be > 0")
    xmin, xmax, ymin, ymax = grid
    nx = int(np.ceil((xmax - xmin) / cfg.cell_size - 1e-9))
    ny = int(np.ceil((ymax - ymin) / cfg.cell_size - 1e-9))
    centres_x = xmin + (np.arange(nx) + 0.5) * cfg.cell_size
    centres_y = ymin + (np.arange(ny) + 0.5) * cfg.cell_size
    reach = cfg.radius + cfg.cell_size * np.sqrt(0.5)
    return WindowTable(
        (xmin, ymin),
        cfg.cell_size,
        (nx, ny),
        _within_reach(tiles, centres_x, centres_y, reach),
        _within_reach(boxes, centres_x, centres_y, reach),
    )


def _within_reach(rects: np.ndarray, xs: np.ndarray, ys: np.ndarray, reach: float) -> np.ndarray:
    """``(len(xs) * len(ys), kmax)``: per point of the grid xs × ys (x-major), the indices of the
    rectangles (xmin, xmax, ymin, ymax) within ``reach`` of it, ascending, padded with -1."""
    if len(rects) == 0:
        return np.full((len(xs) * len(ys), 0), -1, dtype=np.int32)
    dx = np.maximum(0.0, np.maximum(rects[None, :, 0] - xs[:, None], xs[:, None] - rects[None, :, 1]))
    dy = np.maximum(0.0, np.maximum(rects[None, :, 2] - ys[:, None], ys[:, None] - rects[None, :, 3]))
    lists: list[np.ndarray] = []
    for row in dx:  # one x at a time: (len(ys), rects) at most in memory
        near = row[None, :] ** 2 + dy**2 <= reach**2
        lists.extend(np.flatnonzero(n) for n in near)
    kmax = max(len(found) for found in lists)
    table = np.full((len(lists), kmax), -1, dtype=np.int32)
    for cell, found in enumerate(lists):
        table[cell, : len(found)] = found
    return table


@dataclass(frozen=True)
class WindowLayout:
    """The window as it sits in one compiled model, in model geom ids."""

    slots: np.ndarray
    """``(slots,)`` the slot geoms: heightfield slots first, then box slots."""
    sources: np.ndarray
    """``(cells, slots)`` the terrain geom each slot takes in each cell of the table (-1: parked)."""
    windowed: np.ndarray
    """The terrain geoms that collide only through slots (tiles and stair boxes; not the border)."""
    table: WindowTable

    @classmethod
    def of(
        cls,
        model: mujoco.MjModel,
        table: WindowTable,
        tiles: Sequence[str],
        boxes: Sequence[str],
        slots: Sequence[str],
    ) -> WindowLayout:
        """The layout in ``model`` of a window with ``table``, whose entries index the geoms named
        ``tiles`` and ``boxes`` (the terrain's), filled into the geoms named ``slots``."""

        def ids(names: Sequence[str]) -> np.ndarray:
            found = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name) for name in names]
            if -1 in found:
                raise ValueError(f"the model has no geom {names[found.index(-1)]!r} of its collision window")
            return np.array(found, dtype=np.int32)

        slot_ids, tile_ids, box_ids = ids(slots), ids(tiles), ids(boxes)
        if len(slot_ids) != table.hfield_slots + table.box_slots:
            raise ValueError("the model's collision-window slots do not match its terrain's table")

        def geoms(entries: np.ndarray, of: np.ndarray) -> np.ndarray:
            return np.where(entries >= 0, of[np.maximum(entries, 0)], -1) if len(of) else entries

        sources = np.concatenate([geoms(table.hfields, tile_ids), geoms(table.boxes, box_ids)], axis=1)
        return cls(slot_ids, sources.astype(np.int32), np.concatenate([tile_ids, box_ids]), table)
