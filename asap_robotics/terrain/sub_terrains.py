"""The six sub-terrains of Isaac Lab's rough mix, each as a config that generates one tile.

A tile is a grid of ``size / horizontal_scale + 1`` vertices per axis (x-major, the first index along x),
with its corner at (0, 0); it becomes one heightfield of its own, so its edges may sit at any height (the
sub-terrains keep the ground at z = 0 where they meet their neighbours). What the heightfield cannot carry
(vertical stair faces) comes back as boxes in the same tile coordinates.
Difficulty d in [0, 1] interpolates each parameter range linearly, ``lo + d (hi - lo)``, as in Isaac Lab.

The rules (step counts, border pixels, the origin window, the pyramid-slope formula) follow Isaac Lab's
``height_field/hf_terrains.py`` and ``trimesh/mesh_terrains.py``, including their integer truncations,
so a tile has the dimensions Isaac Lab's would have. The differences are in :mod:`asap_robotics.terrain`.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

# Isaac Lab's height-field origin: the highest vertex within +-1 m of the tile centre (so a robot spawned
# there is above the ground even on noise).
_ORIGIN_HALF_WIDTH = 1.0
# Tolerance for comparing vertex coordinates (multiples of the horizontal scale) with region edges.
_EPS = 1e-9


@dataclass(frozen=True)
class TileGrid:
    """The vertex grid of one tile, shared by every sub-terrain of a terrain."""

    size: tuple[float, float]
    """Tile extent along x and y, m (a multiple of ``horizontal_scale``)."""
    horizontal_scale: float
    """Vertex spacing, m."""
    vertical_scale: float
    """Height quantum of the height-field sub-terrains (noise, slopes), m."""

    @property
    def shape(self) -> tuple[int, int]:
        """Vertices along x and y."""
        return (
            round(self.size[0] / self.horizontal_scale) + 1,
            round(self.size[1] / self.horizontal_scale) + 1,
        )

    def coords(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertex coordinates along x and along y, from the tile's corner."""
        nx, ny = self.shape
        return np.arange(nx) * self.horizontal_scale, np.arange(ny) * self.horizontal_scale

    def zeros(self) -> np.ndarray:
        return np.zeros(self.shape)


@dataclass(frozen=True)
class Tile:
    """One generated sub-terrain."""

    heights: np.ndarray
    """``TileGrid.shape`` vertex heights, m."""
    boxes: np.ndarray
    """``(k, 6)`` boxes (xmin, xmax, ymin, ymax, zmin, zmax), m, tile coordinates; ``(0, 6)`` if none."""
    origin_z: float
    """Isaac Lab's origin height of this tile (where a robot spawns), m."""


def _lerp(bounds: tuple[float, float], difficulty: float) -> float:
    return bounds[0] + difficulty * (bounds[1] - bounds[0])


def _no_boxes() -> np.ndarray:
    return np.zeros((0, 6))


@dataclass(frozen=True)
class SubTerrain(abc.ABC):
    """A sub-terrain type and its share of the grid's columns."""

    proportion: float
    """Relative share of this type (normalized over all types)."""

    @abc.abstractmethod
    def generate(self, difficulty: float, rng: np.random.Generator, grid: TileGrid) -> Tile:
        """One tile at ``difficulty`` in [0, 1], drawing any randomness from ``rng``."""

    def validate(self, grid: TileGrid) -> None:
        """Raise ValueError if this sub-terrain cannot be built on ``grid``."""
        if self.proportion < 0:
            raise ValueError(f"{type(self).__name__}: proportion={self.proportion} must be non-negative")


# Stairs: boxes on a flat (or sunken) heightfield ------------------------------------------------------


@dataclass(frozen=True)
class PyramidStairs(SubTerrain):
    """Square rings of steps around a central platform, up from a flat border (``inverted``: down into a pit).

    Isaac Lab's ``MeshPyramidStairsTerrainCfg`` / ``MeshInvertedPyramidStairsTerrainCfg``: step height
    ``lerp(step_height_range, d)``; ``floor((size - 2 border - platform) / (2 step_width)) + 1`` steps
    (6 for the rough mix, so the platform is 2.4 m wide, not 3.0, as in Isaac Lab); ring k (k = 0 outermost)
    at +-(k+1) h, the platform at +-(steps + 1) h, the border at 0; origin on the platform.

    Pyramid: one solid box per level, stacked (level k spans z in [k h, (k+1) h] over the square of
    half-width ``inner/2 - k step_width``; the last level is the platform): steps + 1 boxes, every riser
    vertical. Pit: the tile's heightfield is flat at the platform's depth, the border is a frame of four
    boxes up to z = 0 and each ring's level a slab of four more (a pinwheel around the square hole; a ring
    cannot be one box): 4 (steps + 1) boxes, every riser vertical.
    """

    step_height_range: tuple[float, float] = (0.05, 0.23)
    """Step height at difficulty 0 and 1, m."""
    step_width: float = 0.3
    """Tread depth, m."""
    platform_width: float = 3.0
    """Nominal width of the central platform, m (it enters the step count; see above)."""
    border_width: float = 1.0
    """Flat border at z = 0 around the stairs, m."""
    inverted: bool = False
    """Stairs down into a pit instead of up onto a pyramid."""

    def num_steps(self, grid: TileGrid) -> int:
        # Isaac Lab's float floor division, kept as is so that the step count matches.
        steps = [
            (s - 2 * self.border_width - self.platform_width) // (2 * self.step_width) + 1 for s in grid.size
        ]
        return int(min(steps))

    def validate(self, grid: TileGrid) -> None:
        super().validate(grid)
        steps = self.num_steps(grid)
        platform = min(grid.size) - 2 * self.border_width - 2 * steps * self.step_width
        if steps < 1 or platform <= 0:
            raise ValueError(
                f"stairs with border_width={self.border_width}, step_width={self.step_width} and "
                f"platform_width={self.platform_width} do not fit a {grid.size} m tile"
            )
        if self.border_width < 0:
            raise ValueError(f"stairs need border_width={self.border_width} >= 0")

    def generate(self, difficulty: float, rng: np.random.Generator, grid: TileGrid) -> Tile:
        step = _lerp(self.step_height_range, difficulty)
        steps = self.num_steps(grid)
        center_x, center_y = grid.size[0] / 2, grid.size[1] / 2
        half_x, half_y = center_x - self.border_width, center_y - self.border_width  # the stairs' square
        boxes = []
        heights = grid.zeros()
        if not self.inverted:
            for k in range(steps + 1):
                hx, hy = half_x - k * self.step_width, half_y - k * self.step_width
                boxes.append(
                    (center_x - hx, center_x + hx, center_y - hy, center_y + hy, k * step, (k + 1) * step)
                )
            return Tile(heights, np.array(boxes), (steps + 1) * step)

        depth = (steps + 1) * step
        heights[:] = -depth
        # The border frame first (hole: the stairs' square), then ring k's slab from the floor to its tread.
        holes = [(half_x, half_y, center_x, center_y, 0.0)] if self.border_width > 0 else []
        for k in range(steps):
            inset = (k + 1) * self.step_width
            holes.append((half_x - inset, half_y - inset, half_x, half_y, -(k + 1) * step))
        for hole_x, hole_y, outer_x, outer_y, top in holes:
            for x0, x1, y0, y1 in (  # a pinwheel of four strips covers the square ring exactly once
                (hole_x, outer_x, -outer_y, hole_y),
                (-hole_x, outer_x, hole_y, outer_y),
                (-outer_x, -hole_x, -hole_y, outer_y),
                (-outer_x, hole_x, -outer_y, -hole_y),
            ):
                boxes.append((center_x + x0, center_x + x1, center_y + y0, center_y + y1, -depth, top))
        return Tile(heights, np.array(boxes), -depth)


# Height-field sub-terrains ------------------------------------------------------------------------------


def _border_vertices(border_width: float, grid: TileGrid) -> int:
    # Isaac Lab's height-field border: int(border / scale) + 1 vertices at z = 0 on each side.
    return int(border_width / grid.horizontal_scale) + 1


def _hf_origin_z(heights: np.ndarray, grid: TileGrid) -> float:
    # Isaac Lab's window [int((s/2 - 1) / scale), int((s/2 + 1) / scale)), half-open as there.
    (sx, sy), scale = grid.size, grid.horizontal_scale
    x1, x2 = int((sx * 0.5 - _ORIGIN_HALF_WIDTH) / scale), int((sx * 0.5 + _ORIGIN_HALF_WIDTH) / scale)
    y1, y2 = int((sy * 0.5 - _ORIGIN_HALF_WIDTH) / scale), int((sy * 0.5 + _ORIGIN_HALF_WIDTH) / scale)
    return float(np.max(heights[x1:x2, y1:y2]))


@dataclass(frozen=True)
class RandomGrid(SubTerrain):
    """Square cells of random height around a raised platform (Isaac Lab's ``MeshRandomGridTerrainCfg``).

    ``int(size / grid_width)`` cells per side, centred (the remainder is a flat border at 0); each cell's
    height uniform in [-g, g], g = ``lerp(grid_height_range, d)``; the platform at +g; origin on it.
    Built into the heightfield: every vertex takes the height of the cell (or platform, or border) it lies
    in, so cell tops are flat between their own vertices and neighbouring cells meet in one-cell ramps
    instead of vertical faces (0.45 m cells on 0.1 m vertices: 0.3-0.4 m flat, 0.1 m ramps).
    """

    grid_width: float = 0.45
    """Cell width, m."""
    grid_height_range: tuple[float, float] = (0.05, 0.2)
    """Bound g of the cell heights at difficulty 0 and 1, m."""
    platform_width: float = 2.0
    """Width of the central platform, m."""

    def validate(self, grid: TileGrid) -> None:
        super().validate(grid)
        if grid.size[0] != grid.size[1]:
            raise ValueError(f"random grid terrain needs square tiles, got {grid.size}")
        if grid.size[0] - int(grid.size[0] / self.grid_width) * self.grid_width <= 0:
            raise ValueError(f"grid_width={self.grid_width} leaves no border on a {grid.size[0]} m tile")

    def generate(self, difficulty: float, rng: np.random.Generator, grid: TileGrid) -> Tile:
        bound = _lerp(self.grid_height_range, difficulty)
        size = grid.size[0]
        cells = int(size / self.grid_width)
        border = size - cells * self.grid_width
        cell_heights = rng.uniform(-bound, bound, (cells, cells))
        x, y = grid.coords()
        ix = np.floor((x - border / 2) / self.grid_width).astype(int)
        iy = np.floor((y - border / 2) / self.grid_width).astype(int)
        valid_x, valid_y = (ix >= 0) & (ix < cells), (iy >= 0) & (iy < cells)
        heights = grid.zeros()
        inner = np.ix_(valid_x, valid_y)
        heights[inner] = cell_heights[np.ix_(ix[valid_x], iy[valid_y])]
        on_x = np.abs(x - size / 2) <= self.platform_width / 2 + _EPS
        on_y = np.abs(y - size / 2) <= self.platform_width / 2 + _EPS
        heights[np.ix_(on_x, on_y)] = bound
        return Tile(heights, _no_boxes(), bound)


@dataclass(frozen=True)
class RandomUniform(SubTerrain):
    """Independent random vertex heights (Isaac Lab's ``HfRandomUniformTerrainCfg``; difficulty is ignored).

    Every vertex inside the border gets a height drawn from {lo, lo + step, ..., hi} (in units of the
    vertical scale, truncated as in Isaac Lab): 0.02-0.10 m in 0.02 m steps for the rough mix.
    """

    noise_range: tuple[float, float] = (0.02, 0.10)
    """Lowest and highest vertex height, m."""
    noise_step: float = 0.02
    """Spacing of the possible heights, m."""
    border_width: float = 0.25
    """Flat border at z = 0, m."""

    def generate(self, difficulty: float, rng: np.random.Generator, grid: TileGrid) -> Tile:
        scale = grid.vertical_scale
        low, high = int(self.noise_range[0] / scale), int(self.noise_range[1] / scale)
        step = int(self.noise_step / scale)
        levels = np.arange(low, high + step, step)
        border = _border_vertices(self.border_width, grid)
        heights = grid.zeros()
        inner = heights[border:-border, border:-border]
        inner[:] = rng.choice(levels, size=inner.shape) * scale
        return Tile(heights, _no_boxes(), _hf_origin_z(heights, grid))


@dataclass(frozen=True)
class PyramidSlope(SubTerrain):
    """A four-sided slope up to a flat top (``inverted``: down to a flat bottom); Isaac Lab's
    ``HfPyramidSlopedTerrainCfg`` / ``HfInvertedPyramidSlopedTerrainCfg``.

    Isaac Lab's formula, on the n vertices inside the border (c = int(n / 2)): height
    ``H (c - |c - i|)/c (c - |c - j|)/c`` with H = ``int(slope (n scale) / 2 / vscale)`` quanta, slope =
    ``lerp(slope_range, d)``; clipped at its value on the platform's corner (``platform_width / 2`` from the
    centre), then rounded to the vertical scale. Origin on the flat top.
    """

    slope_range: tuple[float, float] = (0.0, 0.4)
    """Slope (rise over run) at difficulty 0 and 1."""
    platform_width: float = 2.0
    """Width of the flat top, m."""
    border_width: float = 0.25
    """Flat border at z = 0, m."""
    inverted: bool = False
    """Slope down into a pit instead of up onto a pyramid."""

    def generate(self, difficulty: float, rng: np.random.Generator, grid: TileGrid) -> Tile:
        slope = _lerp(self.slope_range, difficulty) * (-1 if self.inverted else 1)
        border = _border_vertices(self.border_width, grid)
        heights = grid.zeros()
        inner = heights[border:-border, border:-border]
        nx, ny = inner.shape
        peak = int(slope * (nx * grid.horizontal_scale) / 2 / grid.vertical_scale)
        cx, cy = int(nx / 2), int(ny / 2)
        ramp_x = (cx - np.abs(cx - np.arange(nx))) / cx
        ramp_y = (cy - np.abs(cy - np.arange(ny))) / cy
        raw = peak * ramp_x[:, None] * ramp_y[None, :]
        corner = int(self.platform_width / grid.horizontal_scale / 2)
        plateau = raw[nx // 2 - corner, ny // 2 - corner]
        inner[:] = np.rint(np.clip(raw, min(0.0, plateau), max(0.0, plateau))) * grid.vertical_scale
        return Tile(heights, _no_boxes(), _hf_origin_z(heights, grid))
