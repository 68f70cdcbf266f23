"""Procedural terrain for legged tasks: Isaac Lab's rough-terrain grid, rebuilt for MuJoCo.

    cfg = rough_terrain_config()               # ROUGH_TERRAINS_CFG: 10 x 20 tiles of 8 m, 20 m border
    terrain = add_terrain(spec, cfg)           # a heightfield per tile + border and stair boxes
    terrain.origins                            # (rows, cols, 3) spawn points, Isaac Lab's terrain_origins
    terrain.height_at(x, y)                    # the exact surface (numpy), for tests of ray casts
    curriculum = TerrainCurriculum(torch.as_tensor(terrain.origins), num_envs)

How the sub-terrains are built, and where they differ from Isaac Lab's (whose stairs and grid boxes are
meshes with vertical faces, PhysX colliding with them):

- Every tile is a heightfield of its own (MuJoCo-Warp's contacts with tall heightfield prisms blow legged
  robots up; see :mod:`asap_robotics.terrain.generator`).
- Stairs (up and down) are boxes with vertical faces: a pyramid as one stacked solid box per level
  (steps + 1 = 7 boxes per tile), a pit as four boxes per level and four for its border on a flat floor
  (4 (steps + 1) = 28). Isaac Lab uses 4 boxes per ring plus a border (29 per tile). The 10 x 20 rough
  grid has 40 + 40 such tiles: 1400 boxes.
- Random grid boxes are in the heightfield: 0.45 m cells on 0.1 m vertices, so 0.1 m ramps between
  cells instead of vertical faces, cells 0.3-0.4 m flat.
- Noise and slopes are heightfields in Isaac Lab too, with the same vertices; MuJoCo has no equivalent of
  Isaac Lab's ``slope_threshold`` (moving vertices of cells steeper than 0.75 to make them vertical), so
  the noise's up-to-0.08 m steps between vertices stay 0.1 m ramps. The slopes (<= 0.4) are unaffected.
- The 20 m border is four boxes with their top at z = 0, every tile border heightfield or box at z = 0
  (Isaac Lab: a flat mesh).
- One seeded numpy generator for everything (Isaac Lab mixes its seeded generator with numpy's and torch's
  global ones), so the terrain is a function of the config.
- Recent Isaac Lab configs also set ``convert_to_heightfield=True`` on the mesh sub-terrains, which lets
  backends with heightfield collision (Newton) rasterize the stairs into 0.1 m ramps; we keep the
  vertical faces of the meshes.
"""

from asap_robotics.terrain.collision_window import CollisionWindowConfig
from asap_robotics.terrain.curriculum import TerrainCurriculum
from asap_robotics.terrain.generator import (
    Terrain,
    TerrainConfig,
    add_terrain,
    generate_terrain,
    rough_terrain_config,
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

__all__ = [
    "CollisionWindowConfig",
    "PyramidSlope",
    "PyramidStairs",
    "RandomGrid",
    "RandomUniform",
    "SubTerrain",
    "Terrain",
    "TerrainConfig",
    "TerrainCurriculum",
    "Tile",
    "TileGrid",
    "add_terrain",
    "generate_terrain",
    "rough_terrain_config",
]
