"""A grid of sub-terrain tiles (Isaac Lab's ``TerrainGenerator``), as heightfields and boxes in an MjSpec.

Layout, as in Isaac Lab: tile (row, col) spans x in ``[-rows sx/2 + row sx, ... + sx]`` and y in
``[-cols sy/2 + col sy, ... + sy]`` (rows along x are the difficulty levels, columns along y the types),
the whole grid centred on the world origin and ringed by a flat ``border_width`` border at z = 0.

Curriculum mode (training): column c has the type ``min{t : c / cols + 0.001 < cumsum(proportions)[t]}``
and tile (row, col) the difficulty ``lo + (hi - lo) (row + U(0, 1)) / rows``, generated column by column.
Random mode (play): each tile, in row-major order, draws its type from the proportions and its
difficulty from U(lo, hi). Every random number comes from one ``np.random.default_rng(seed)``, so a
terrain is a function of its config.

In the spec: one ``mjGEOM_HFIELD`` geom per tile (``<name>_<row>_<col>``), four boxes for the flat border
(``<name>_border<i>``, top at z = 0) and one ``mjGEOM_BOX`` per stair box (``<name>_box<i>``), all in geom
group ``geom_group`` with the given collision bits and friction. MuJoCo splits each heightfield cell along
the diagonal from (x0, y0) to (x1, y1), as Isaac Lab triangulates its meshes; :meth:`Terrain.height_at`
interpolates the same triangles and takes the highest box top above them, which is the surface MuJoCo
collides with and casts rays against.

Why a heightfield per tile: MuJoCo collides a heightfield as one triangular prism per half cell, from
``HFIELD_BASE`` below the field's lowest vertex up to the surface, and MuJoCo-Warp's float32 convex
collision of a foot with tall prisms gives wrong contacts often enough to blow a legged robot up
(``benchmarks/hfield_stability.py``). One field for the whole grid spans its deepest pit to its highest
slope, 2.3 m, so the prisms under the flat ground were 2.3 m + base tall; a field per tile spans only that
tile (0.4 m on grid boxes, 0.75 m at most on the slopes, flat under stairs and pits).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from asap_robotics.terrain.collision_window import (
    CollisionWindowConfig,
    WindowLayout,
    WindowTable,
    window_table,
)
from asap_robotics.terrain.sub_terrains import (
    PyramidSlope,
    PyramidStairs,
    RandomGrid,
    RandomUniform,
    SubTerrain,
    Tile,
    TileGrid,
)

HFIELD_BASE = 0.1
"""Depth of each tile heightfield's solid base below its lowest vertex, m (MuJoCo's hfield size[3])."""
# Depth of the border boxes below z = 0, m.
_BORDER_DEPTH = 1.0
# Elevation range given to MuJoCo for a flat heightfield, which must be positive.
_MIN_ELEVATION = 1e-6


@dataclass
class TerrainConfig:
    """A grid of sub-terrain tiles and how it goes into the spec."""

    sub_terrains: dict[str, SubTerrain]
    """Sub-terrain types by name, in column order."""
    tile_size: tuple[float, float] = (8.0, 8.0)
    """Extent of one tile along x and y, m (multiples of ``horizontal_scale``)."""
    num_rows: int = 10
    """Tiles along x: the difficulty levels."""
    num_cols: int = 20
    """Tiles along y: the types, by proportion."""
    border_width: float = 20.0
    """Flat border at z = 0 around the grid, m (a multiple of ``horizontal_scale``)."""
    horizontal_scale: float = 0.1
    """Heightfield vertex spacing, m."""
    vertical_scale: float = 0.005
    """Height quantum of the noise and slope tiles, m."""
    curriculum: bool = True
    """Types by column and difficulty rising with the row (training); else random tiles (play)."""
    difficulty_range: tuple[float, float] = (0.0, 1.0)
    """Difficulty of the first and past the last row."""
    seed: int = 0
    """Seed of the generator's random numbers."""
    name: str = "terrain"
    """Prefix of the terrain's geoms: ``<name>_<row>_<col>`` (tile heightfields), ``<name>_border<i>``,
    ``<name>_box<i>``."""
    geom_group: int = 2
    """MuJoCo geom group of every terrain geom (ray casts select the terrain with it)."""
    contype: int = 1
    """Collision type bits of the terrain geoms."""
    conaffinity: int = 1
    """Collision affinity bits of the terrain geoms."""
    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001)
    """Sliding, torsional and rolling friction of the terrain geoms. MuJoCo combines two geoms' friction
    by the element-wise max unless one has a higher ``priority``."""
    rgba: tuple[float, float, float, float] = (0.42, 0.46, 0.50, 1.0)
    """Colour of the heightfield."""
    box_rgba: tuple[float, float, float, float] = (0.55, 0.52, 0.46, 1.0)
    """Colour of the stair boxes."""
    collision_window: CollisionWindowConfig | None = field(default_factory=CollisionWindowConfig)
    """On MuJoCo-Warp, each world collides only with the terrain geoms near its robot
    (:mod:`asap_robotics.terrain.collision_window`); None: with the whole terrain. C MuJoCo always
    collides with the whole terrain."""


def rough_terrain_config(play: bool = False, seed: int = 0) -> TerrainConfig:
    """Isaac Lab's ``ROUGH_TERRAINS_CFG``: 10 x 20 tiles of 8 m, 20 m border; ``play``: 5 x 5 random tiles."""
    stairs: dict[str, Any] = dict(
        step_height_range=(0.05, 0.23), step_width=0.3, platform_width=3.0, border_width=1.0
    )
    slope: dict[str, Any] = dict(slope_range=(0.0, 0.4), platform_width=2.0, border_width=0.25)
    cfg = TerrainConfig(
        sub_terrains={
            "pyramid_stairs": PyramidStairs(proportion=0.2, **stairs),
            "pyramid_stairs_inv": PyramidStairs(proportion=0.2, inverted=True, **stairs),
            "boxes": RandomGrid(
                proportion=0.2, grid_width=0.45, grid_height_range=(0.05, 0.2), platform_width=2.0
            ),
            "random_rough": RandomUniform(
                proportion=0.2, noise_range=(0.02, 0.10), noise_step=0.02, border_width=0.25
            ),
            "hf_pyramid_slope": PyramidSlope(proportion=0.1, **slope),
            "hf_pyramid_slope_inv": PyramidSlope(proportion=0.1, inverted=True, **slope),
        },
        seed=seed,
    )
    if play:
        # Isaac Lab's PLAY variant: a smaller grid of randomly drawn tiles.
        cfg.num_rows, cfg.num_cols, cfg.curriculum = 5, 5, False
    return cfg


@dataclass(frozen=True, eq=False)
class Terrain:
    """A generated terrain: what the env needs to place robots on it, and its exact surface."""

    config: TerrainConfig
    """The config it was generated from."""
    type_names: tuple[str, ...]
    """The sub-terrain names, indexed by ``tile_types``."""
    tile_types: np.ndarray
    """``(rows, cols)`` int: the type of each tile (in curriculum mode the same down each column)."""
    difficulty: np.ndarray
    """``(rows, cols)``: the difficulty each tile was generated at."""
    origins: np.ndarray
    """``(rows, cols, 3)``: each tile's centre, z = its origin height (Isaac Lab's ``terrain_origins``:
    the platform or surface there; on noise tiles the highest vertex within 1 m of the centre)."""
    heights: np.ndarray
    """``(rows, cols, tnx, tny)`` vertex heights of each tile's heightfield, m, x-major: vertex (i, j) of
    tile (row, col) is at ``tile_corner(row, col) + (i, j) horizontal_scale``."""
    boxes: np.ndarray
    """``(num_boxes, 6)`` stair boxes (xmin, xmax, ymin, ymax, zmin, zmax) in world coordinates, m."""
    box_tiles: np.ndarray
    """``(num_boxes,)`` the flat tile index ``row * cols + col`` of each box (boxes never cross tiles)."""
    border_boxes: np.ndarray
    """``(4, 6)`` the flat border around the grid as boxes, top at z = 0, same layout as ``boxes``
    (``(0, 6)`` without a border)."""
    geom_names: tuple[str, ...] = field(init=False)
    """The terrain's geom names in the spec: the tile heightfields in row-major order, the border boxes,
    then the stair boxes in ``boxes`` order."""

    def slot_names(self) -> tuple[str, ...]:
        """The collision window's slot geoms in the spec: heightfield slots, then box slots (empty without
        a window)."""
        if self.config.collision_window is None:
            return ()
        table, name = self.collision_window_table, self.config.name
        return (
            *(f"{name}_hfield_slot{i}" for i in range(table.hfield_slots)),
            *(f"{name}_box_slot{i}" for i in range(table.box_slots)),
        )

    @functools.cached_property
    def collision_window_table(self) -> WindowTable:
        """The terrain geoms within reach of each cell, for the collision window's slots."""
        window = self.config.collision_window
        if window is None:
            raise ValueError("this terrain has no collision window (TerrainConfig.collision_window is None)")
        rows, cols = self.tile_types.shape
        size_x, size_y = self.config.tile_size
        corners = [self.tile_corner(row, col) for row in range(rows) for col in range(cols)]
        tiles = np.array([(x0, x0 + size_x, y0, y0 + size_y) for x0, y0 in corners])
        x0, y0 = corners[0]
        grid = (x0, x0 + rows * size_x, y0, y0 + cols * size_y)
        return window_table(tiles, self.boxes[:, :4], grid, window)

    def collision_window_layout(self, model: mujoco.MjModel) -> WindowLayout:
        """Where this terrain's collision window sits in ``model`` (built with :func:`add_terrain`)."""
        num_tiles, num_border = self.tile_types.size, len(self.border_boxes)
        return WindowLayout.of(
            model,
            self.collision_window_table,
            tiles=self.geom_names[:num_tiles],
            boxes=self.geom_names[num_tiles + num_border :],
            slots=self.slot_names(),
        )

    def __post_init__(self) -> None:
        name = self.config.name
        rows, cols = self.tile_types.shape
        names = (
            *(f"{name}_{row}_{col}" for row in range(rows) for col in range(cols)),
            *(f"{name}_border{i}" for i in range(len(self.border_boxes))),
            *(f"{name}_box{i}" for i in range(len(self.boxes))),
        )
        object.__setattr__(self, "geom_names", names)

    @property
    def num_boxes(self) -> int:
        return len(self.boxes)

    @property
    def column_types(self) -> tuple[str, ...]:
        """The type name of each column (curriculum mode)."""
        if not self.config.curriculum:
            raise ValueError("column_types needs a curriculum terrain; random terrains have a type per tile")
        return tuple(self.type_names[t] for t in self.tile_types[0])

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the terrain, border included, m."""
        rx, ry = _half_extent(self.config)
        return (-rx, rx, -ry, ry)

    def tile_corner(self, row: int, col: int) -> tuple[float, float]:
        """World (x, y) of tile (row, col)'s corner with the smallest coordinates, m."""
        return _tile_corner(self.config, row, col)

    def height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The terrain's surface height at world (x, y), m; NaN outside the terrain.

        On a tile, its heightfield's triangles interpolated as MuJoCo splits them (a point on the seam of
        two tiles belongs to the one with the larger index; both are at z = 0 there), maxed with the tops
        of the boxes that contain the point (edges included); on the border, 0.
        """
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        cfg = self.config
        xmin, xmax, ymin, ymax = self.extent
        scale = cfg.horizontal_scale
        gx, gy = x - xmin - cfg.border_width, y - ymin - cfg.border_width  # from the grid's corner
        row = np.floor(gx / cfg.tile_size[0]).astype(int)
        col = np.floor(gy / cfg.tile_size[1]).astype(int)
        in_grid = (row >= 0) & (row < cfg.num_rows) & (col >= 0) & (col < cfg.num_cols)
        row, col = np.where(in_grid, row, 0), np.where(in_grid, col, 0)
        tnx, tny = self.heights.shape[2:]
        fx, fy = (gx - row * cfg.tile_size[0]) / scale, (gy - col * cfg.tile_size[1]) / scale
        i = np.clip(np.floor(fx).astype(int), 0, tnx - 2)
        j = np.clip(np.floor(fy).astype(int), 0, tny - 2)
        u, v = fx - i, fy - j
        h00, h10 = self.heights[row, col, i, j], self.heights[row, col, i + 1, j]
        h01, h11 = self.heights[row, col, i, j + 1], self.heights[row, col, i + 1, j + 1]
        upper = v >= u  # the triangle (x0, y0), (x0, y1), (x1, y1)
        surface = np.where(
            upper, h00 + u * (h11 - h01) + v * (h01 - h00), h00 + u * (h10 - h00) + v * (h11 - h10)
        )
        surface = np.where(in_grid, surface, 0.0)

        if self.num_boxes:
            table = self._boxes_by_tile
            candidates = table[np.where(in_grid, row * cfg.num_cols + col, 0)]  # (..., kmax, 5)
            px, py = x[..., None], y[..., None]
            inside = (
                (px >= candidates[..., 0])
                & (px <= candidates[..., 1])
                & (py >= candidates[..., 2])
                & (py <= candidates[..., 3])
                & in_grid[..., None]
            )
            tops = np.where(inside, candidates[..., 4], -np.inf).max(axis=-1, initial=-np.inf)
            surface = np.maximum(surface, tops)

        outside = (x < xmin) | (x > xmax) | (y < ymin) | (y > ymax)
        return np.where(outside, np.nan, surface)

    @functools.cached_property
    def _boxes_by_tile(self) -> np.ndarray:
        """``(tiles, kmax, 5)`` (xmin, xmax, ymin, ymax, top) per tile, padded with empty boxes."""
        tiles = self.config.num_rows * self.config.num_cols
        counts = np.bincount(self.box_tiles, minlength=tiles)
        table = np.full((tiles, max(int(counts.max()), 1), 5), np.nan)
        table[..., 0], table[..., 1] = np.inf, -np.inf  # empty slots contain no point
        slot = np.zeros(tiles, dtype=int)
        for box, tile in zip(self.boxes, self.box_tiles, strict=True):
            table[tile, slot[tile]] = (*box[:4], box[5])
            slot[tile] += 1
        return table


def _half_extent(cfg: TerrainConfig) -> tuple[float, float]:
    return (
        cfg.num_rows * cfg.tile_size[0] / 2 + cfg.border_width,
        cfg.num_cols * cfg.tile_size[1] / 2 + cfg.border_width,
    )


def _tile_corner(cfg: TerrainConfig, row: int, col: int) -> tuple[float, float]:
    half_x, half_y = _half_extent(cfg)
    return (
        -half_x + cfg.border_width + row * cfg.tile_size[0],
        -half_y + cfg.border_width + col * cfg.tile_size[1],
    )


def _cells(length: float, scale: float, what: str) -> int:
    cells = length / scale
    if abs(cells - round(cells)) > 1e-6 or round(cells) < 0:
        raise ValueError(f"{what}={length} is not a multiple of horizontal_scale={scale}")
    return round(cells)


def _validate(cfg: TerrainConfig, grid: TileGrid) -> None:
    if not cfg.sub_terrains:
        raise ValueError("sub_terrains is empty; give at least one sub-terrain")
    if cfg.num_rows < 1 or cfg.num_cols < 1:
        raise ValueError(f"num_rows={cfg.num_rows} and num_cols={cfg.num_cols} must be at least 1")
    proportions = [sub.proportion for sub in cfg.sub_terrains.values()]
    if min(proportions) < 0 or sum(proportions) <= 0:
        raise ValueError(f"sub-terrain proportions {proportions} must be non-negative with a positive sum")
    _cells(cfg.tile_size[0], cfg.horizontal_scale, "tile_size[0]")
    _cells(cfg.tile_size[1], cfg.horizontal_scale, "tile_size[1]")
    _cells(cfg.border_width, cfg.horizontal_scale, "border_width")
    for sub in cfg.sub_terrains.values():
        sub.validate(grid)


def generate_terrain(cfg: TerrainConfig) -> Terrain:
    """Generate the tiles of ``cfg`` and assemble them into a heightfield, boxes and origins (numpy only)."""
    grid = TileGrid(cfg.tile_size, cfg.horizontal_scale, cfg.vertical_scale)
    _validate(cfg, grid)
    rng = np.random.default_rng(cfg.seed)
    names = tuple(cfg.sub_terrains)
    subs = tuple(cfg.sub_terrains.values())
    proportions = np.array([sub.proportion for sub in subs], dtype=float)
    proportions /= proportions.sum()
    rows, cols = cfg.num_rows, cfg.num_cols
    lo, hi = cfg.difficulty_range

    tile_types = np.zeros((rows, cols), dtype=int)
    difficulty = np.zeros((rows, cols))
    tiles: dict[tuple[int, int], Tile] = {}
    if cfg.curriculum:
        cumulative = np.cumsum(proportions)
        for col in range(cols):
            kind = int(np.min(np.nonzero(col / cols + 0.001 < cumulative)[0]))
            for row in range(rows):
                level = lo + (hi - lo) * (row + rng.uniform()) / rows
                tile_types[row, col], difficulty[row, col] = kind, level
                tiles[row, col] = subs[kind].generate(level, rng, grid)
    else:
        for index in range(rows * cols):
            row, col = divmod(index, cols)
            kind = int(rng.choice(len(subs), p=proportions))
            level = rng.uniform(lo, hi)
            tile_types[row, col], difficulty[row, col] = kind, level
            tiles[row, col] = subs[kind].generate(level, rng, grid)

    heights = np.zeros((rows, cols, *grid.shape))
    half_x, half_y = _half_extent(cfg)
    origins = np.zeros((rows, cols, 3))
    boxes, box_tiles = [], []
    for (row, col), tile in tiles.items():
        heights[row, col] = tile.heights
        x0, y0 = _tile_corner(cfg, row, col)
        origins[row, col] = (x0 + cfg.tile_size[0] / 2, y0 + cfg.tile_size[1] / 2, tile.origin_z)
        if len(tile.boxes):
            boxes.append(tile.boxes + np.array([x0, x0, y0, y0, 0.0, 0.0]))
            box_tiles.append(np.full(len(tile.boxes), row * cols + col))
    # The border frame: two full-length strips along x, two between them along y.
    gx, gy = half_x - cfg.border_width, half_y - cfg.border_width
    border = [
        (-half_x, half_x, -half_y, -gy),
        (-half_x, half_x, gy, half_y),
        (-half_x, -gx, -gy, gy),
        (gx, half_x, -gy, gy),
    ]
    border_boxes = np.array([(*b, -_BORDER_DEPTH, 0.0) for b in border if b[1] > b[0] and b[3] > b[2]])
    return Terrain(
        config=cfg,
        type_names=names,
        tile_types=tile_types,
        difficulty=difficulty,
        origins=origins,
        heights=heights,
        boxes=np.concatenate(boxes) if boxes else np.zeros((0, 6)),
        box_tiles=np.concatenate(box_tiles) if box_tiles else np.zeros(0, dtype=int),
        border_boxes=border_boxes.reshape(-1, 6),
    )


def add_terrain(spec: mujoco.MjSpec, cfg: TerrainConfig | Terrain) -> Terrain:
    """Add a terrain to ``spec``'s worldbody: a heightfield per tile, the border and the stair boxes, and
    with a collision window its slots, parked (heightfield slots before the border, box slots last: the
    order of the terrain geoms they stand for).

    ``cfg`` is a config (generated here) or an already generated :class:`Terrain` (the env generates it
    once, for its origins, and the task's scene adds that one).
    """
    terrain = cfg if isinstance(cfg, Terrain) else generate_terrain(cfg)
    cfg = terrain.config
    common = dict(
        group=cfg.geom_group, contype=cfg.contype, conaffinity=cfg.conaffinity, friction=list(cfg.friction)
    )
    rows, cols, nx, ny = terrain.heights.shape
    half_tile = (cfg.tile_size[0] / 2, cfg.tile_size[1] / 2)
    names = iter(terrain.geom_names)
    for row in range(rows):
        for col in range(cols):
            heights = terrain.heights[row, col]
            low = float(heights.min())
            elevation = max(float(heights.max()) - low, _MIN_ELEVATION)
            name = next(names)
            # MuJoCo rescales hfield data to [0, 1]; give it [0, 1] so that elevation * data + low is the
            # height. Its rows run along y and its columns along x: the transpose of our x-major array.
            spec.add_hfield(
                name=name,
                nrow=ny,
                ncol=nx,
                size=[*half_tile, elevation, HFIELD_BASE],
                userdata=((heights - low) / elevation).T.astype(np.float32).ravel(),
            )
            x0, y0 = terrain.tile_corner(row, col)
            spec.worldbody.add_geom(
                name=name,
                type=mujoco.mjtGeom.mjGEOM_HFIELD,
                hfieldname=name,
                pos=[x0 + half_tile[0], y0 + half_tile[1], low],
                rgba=list(cfg.rgba),
                **common,
            )
    # The slots collide on MuJoCo-Warp only (the simulation swaps their collision bits with the terrain's
    # when it uploads the model); in C MuJoCo they are inert, hidden, and stand on the first tile, inside
    # the terrain's bounds, so that the model's statistics (which size the renderer's view) stay the same.
    window = cfg.collision_window
    slots = iter(terrain.slot_names())
    first_tile = spec.geom(terrain.geom_names[0])
    slot_common: dict[str, Any] = dict(
        group=window.geom_group if window else 0,
        contype=0,
        conaffinity=0,
        friction=list(cfg.friction),
        rgba=[0.0, 0.0, 0.0, 0.0],
        pos=list(first_tile.pos),
    )
    if window is not None:
        for _ in range(terrain.collision_window_table.hfield_slots):
            spec.worldbody.add_geom(
                name=next(slots),
                type=mujoco.mjtGeom.mjGEOM_HFIELD,
                hfieldname=terrain.geom_names[0],
                **slot_common,
            )
    for box, rgba in (
        *((b, cfg.rgba) for b in terrain.border_boxes),
        *((b, cfg.box_rgba) for b in terrain.boxes),
    ):
        x0, x1, y0, y1, z0, z1 = box
        spec.worldbody.add_geom(
            name=next(names),
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[(x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2],
            size=[(x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2],
            rgba=list(rgba),
            **common,
        )
    if window is not None:
        for _ in range(terrain.collision_window_table.box_slots):
            spec.worldbody.add_geom(
                name=next(slots), type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.1, 0.1], **slot_common
            )
    return terrain
