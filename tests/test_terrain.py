"""The rough-terrain generator against its rules and against what C MuJoCo collides with; the curriculum."""

from __future__ import annotations

import dataclasses
import itertools

import mujoco
import numpy as np
import pytest
import torch

from asap_robotics.terrain import (
    PyramidStairs,
    RandomGrid,
    Terrain,
    TerrainConfig,
    TerrainCurriculum,
    add_terrain,
    generate_terrain,
    rough_terrain_config,
)

# Isaac Lab's ROUGH_TERRAINS_CFG, restated: 20 columns by proportion, 6 steps per staircase.
COLUMN_COUNTS = {
    "pyramid_stairs": 4,
    "pyramid_stairs_inv": 4,
    "boxes": 4,
    "random_rough": 4,
    "hf_pyramid_slope": 2,
    "hf_pyramid_slope_inv": 2,
}
STEPS = 6  # (8 - 2 * 1 - 3) // (2 * 0.3) + 1, Isaac Lab's count
STEP_WIDTH = 0.3
TERRAIN_GROUP = 2


@pytest.fixture(scope="module")
def rough() -> tuple[Terrain, mujoco.MjModel, mujoco.MjData]:
    spec = mujoco.MjSpec()
    terrain = add_terrain(spec, rough_terrain_config())
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return terrain, model, data


def _ray_heights(model: mujoco.MjModel, data: mujoco.MjData, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Surface height under each (x, y) from a downward C MuJoCo ray against the terrain's geom group."""
    start = 5.0
    groups = np.zeros(6, dtype=np.uint8)
    groups[TERRAIN_GROUP] = 1
    geomid = np.zeros(1, dtype=np.int32)
    down = np.array([0.0, 0.0, -1.0])
    dist = np.array(
        [
            mujoco.mj_ray(model, data, np.array([a, b, start]), down, groups, 1, -1, geomid)
            for a, b in zip(x, y, strict=True)
        ]
    )
    return np.where(dist >= 0, start - dist, np.nan)


def _tile_centre(terrain: Terrain, kind: str, row: int) -> tuple[int, np.ndarray]:
    col = terrain.column_types.index(kind)
    return col, terrain.origins[row, col]


def test_reproducible_for_a_seed_and_different_for_another() -> None:
    first, again = (
        generate_terrain(rough_terrain_config(seed=3)),
        generate_terrain(rough_terrain_config(seed=3)),
    )
    other = generate_terrain(rough_terrain_config(seed=4))
    for field in ("heights", "boxes", "origins", "difficulty", "tile_types"):
        np.testing.assert_array_equal(getattr(first, field), getattr(again, field), err_msg=field)
    assert not np.array_equal(first.heights, other.heights)
    assert not np.array_equal(first.boxes, other.boxes)  # step heights follow the random difficulties
    np.testing.assert_array_equal(first.tile_types, other.tile_types)  # types are by proportion, not random


def test_columns_follow_the_proportions_and_rows_the_difficulty() -> None:
    terrain = generate_terrain(rough_terrain_config())
    columns = terrain.column_types
    assert len(columns) == 20
    assert {name: columns.count(name) for name in COLUMN_COUNTS} == COLUMN_COUNTS
    assert list(dict.fromkeys(columns)) == list(COLUMN_COUNTS)  # contiguous, in config order
    assert (terrain.tile_types == terrain.tile_types[0]).all()
    rows = np.arange(10)[:, None]
    assert ((terrain.difficulty >= rows / 10) & (terrain.difficulty < (rows + 1) / 10)).all()


def test_box_count() -> None:
    terrain = generate_terrain(rough_terrain_config())
    stair_tiles = 10 * COLUMN_COUNTS["pyramid_stairs"]
    # A pyramid is one stacked box per level (steps + platform); a pit four per level and its border.
    assert terrain.num_boxes == stair_tiles * (STEPS + 1) + stair_tiles * 4 * (STEPS + 1) == 1400
    assert len(terrain.geom_names) == 200 + 4 + terrain.num_boxes  # a heightfield per tile, the border
    print(f"rough terrain 10 x 20: {terrain.num_boxes} boxes, heightfields {terrain.heights.shape}")  # -s


def test_height_at_matches_mujoco_rays(rough: tuple[Terrain, mujoco.MjModel, mujoco.MjData]) -> None:
    """What C MuJoCo casts rays against (and collides with) is the generator's formula, on every type."""
    terrain, model, data = rough
    rng = np.random.default_rng(0)
    xs, ys = [], []
    for kind in COLUMN_COUNTS:
        for row in (0, 5, 9):
            _, (cx, cy, _) = _tile_centre(terrain, kind, row)
            xs.append(cx + rng.uniform(-4, 4, 400))
            ys.append(cy + rng.uniform(-4, 4, 400))
    xs.append(rng.uniform(-60, 60, 200))  # anywhere, the outer border included
    ys.append(rng.uniform(-100, 100, 200))
    x, y = np.concatenate(xs), np.concatenate(ys)
    # Random points never start exactly on a box face; the heightfield is float32 in MuJoCo.
    np.testing.assert_allclose(_ray_heights(model, data, x, y), terrain.height_at(x, y), rtol=0, atol=1e-6)
    assert np.isnan(terrain.height_at(np.array([60.5, 0.0]), np.array([0.0, -100.5]))).all()


def _profile(model: mujoco.MjModel, data: mujoco.MjData, centre: np.ndarray, axis: int) -> tuple:
    """Ray heights outward from a tile centre along +x or +y, at 1 mm steps (offset off the box faces)."""
    r = np.arange(0.0, 3.5, 0.001) + 0.0003
    x = centre[0] + (r if axis == 0 else 0.37)
    y = centre[1] + (r if axis == 1 else 0.37)
    return r, _ray_heights(model, data, np.broadcast_to(x, r.shape), np.broadcast_to(y, r.shape))


@pytest.mark.parametrize("kind", ["pyramid_stairs", "pyramid_stairs_inv"])
def test_stairs_have_the_specified_steps(
    kind: str, rough: tuple[Terrain, mujoco.MjModel, mujoco.MjData]
) -> None:
    terrain, model, data = rough
    row = 7
    col, centre = _tile_centre(terrain, kind, row)
    step = 0.05 + terrain.difficulty[row, col] * (0.23 - 0.05)
    sign = -1.0 if kind.endswith("inv") else 1.0
    for axis in (0, 1):
        r, z = _profile(model, data, centre, axis)
        # Treads: the platform within 1.2 m, ring k between 3 - 0.3 (k+1) and 3 - 0.3 k, border beyond 3 m.
        edges = 3.0 - STEP_WIDTH * np.arange(STEPS, -1, -1)  # 1.2, 1.5, ..., 3.0
        levels = sign * step * np.arange(STEPS + 1, 0, -1)  # platform, then ring 5 ... ring 0
        inner = edges[0] - 0.002
        np.testing.assert_allclose(z[r < inner], sign * step * (STEPS + 1), atol=1e-9)
        for k, (lo, hi) in enumerate(itertools.pairwise(edges)):
            on_tread = (r > lo + 0.002) & (r < hi - 0.02)
            np.testing.assert_allclose(z[on_tread], levels[k + 1], atol=1e-9, err_msg=f"tread {k}")
        np.testing.assert_allclose(z[r > 3.002], 0.0, atol=1e-6)
        risers = r[np.flatnonzero(np.abs(np.diff(z)) > 1e-3)]
        # Every riser is vertical (one 1 mm sample wide) at its edge.
        np.testing.assert_allclose(risers, edges, atol=0.0012)


def test_origins_lie_on_the_surface() -> None:
    terrain = generate_terrain(rough_terrain_config())
    rows, cols = terrain.tile_types.shape
    expected_xy = np.stack(
        np.meshgrid(-40 + 8 * np.arange(rows) + 4, -80 + 8 * np.arange(cols) + 4, indexing="ij"), axis=-1
    )
    np.testing.assert_allclose(terrain.origins[..., :2], expected_xy)
    surface = terrain.height_at(terrain.origins[..., 0], terrain.origins[..., 1])
    noise = terrain.tile_types == terrain.type_names.index("random_rough")
    np.testing.assert_allclose(terrain.origins[..., 2][~noise], surface[~noise], atol=1e-9)
    # Noise tiles: Isaac Lab's origin is the highest vertex in the central 2 m window, above the centre.
    assert (terrain.origins[..., 2][noise] >= surface[noise]).all()
    for row, col in zip(*np.nonzero(noise), strict=True):
        window = terrain.heights[row, col, 30:50, 30:50]
        assert terrain.origins[row, col, 2] == window.max()


def test_play_variant_is_small_and_random() -> None:
    terrain = generate_terrain(rough_terrain_config(play=True))
    assert terrain.tile_types.shape == (5, 5)
    assert len(np.unique(terrain.tile_types)) > 1
    assert not (terrain.tile_types == terrain.tile_types[0]).all()  # types are per tile, not per column
    with pytest.raises(ValueError, match="column_types needs a curriculum terrain"):
        _ = terrain.column_types


def test_bad_config_is_rejected() -> None:
    cfg = rough_terrain_config()
    with pytest.raises(ValueError, match=r"tile_size\[0\]=8.05 is not a multiple of horizontal_scale=0.1"):
        generate_terrain(dataclasses.replace(cfg, tile_size=(8.05, 8.0)))
    with pytest.raises(ValueError, match="sub_terrains is empty"):
        generate_terrain(TerrainConfig(sub_terrains={}))
    with pytest.raises(ValueError, match="random grid terrain needs square tiles"):
        generate_terrain(
            TerrainConfig(sub_terrains={"boxes": RandomGrid(proportion=1.0)}, tile_size=(8.0, 6.0))
        )
    with pytest.raises(ValueError, match=r"stairs need border_width=-0\.1 >= 0"):
        generate_terrain(
            TerrainConfig(sub_terrains={"pit": PyramidStairs(1.0, inverted=True, border_width=-0.1)})
        )


def test_geom_group_bits_and_friction_reach_the_model() -> None:
    cfg = dataclasses.replace(
        rough_terrain_config(play=True), geom_group=3, contype=2, conaffinity=4, friction=(0.7, 0.01, 0.001)
    )
    spec = mujoco.MjSpec()
    terrain = add_terrain(spec, cfg)
    model = spec.compile()
    ids = [model.geom(name).id for name in terrain.geom_names]
    tiles = terrain.tile_types.size
    assert (model.geom_type[ids[:tiles]] == mujoco.mjtGeom.mjGEOM_HFIELD).all()
    assert (model.geom_type[ids[tiles:]] == mujoco.mjtGeom.mjGEOM_BOX).all()
    assert (model.geom_group[ids] == 3).all()
    assert (model.geom_contype[ids] == 2).all() and (model.geom_conaffinity[ids] == 4).all()
    np.testing.assert_allclose(model.geom_friction[ids], np.tile([0.7, 0.01, 0.001], (len(ids), 1)))


def test_a_dropped_sphere_rests_on_the_formula(rough: tuple[Terrain, mujoco.MjModel, mujoco.MjData]) -> None:
    """C MuJoCo's contact rests a sphere on stair treads (boxes) and on the heightfield at the formula."""
    terrain, _, _ = rough
    radius = 0.03  # ANYmal's foot
    places = {}
    _, c = _tile_centre(terrain, "pyramid_stairs", 8)
    places["pyramid tread (box)"] = (c[0] + 3.0 - 2.5 * STEP_WIDTH, c[1] + 0.31)  # ring 2
    _, c = _tile_centre(terrain, "pyramid_stairs_inv", 8)
    places["pit tread (box)"] = (c[0] - 0.21, c[1] + 3.0 - 1.5 * STEP_WIDTH)  # ring 1
    _, c = _tile_centre(terrain, "boxes", 8)
    places["grid platform (hfield)"] = (c[0] + 0.43, c[1] - 0.27)
    _, c = _tile_centre(terrain, "hf_pyramid_slope", 8)
    places["slope top (hfield)"] = (c[0] - 0.33, c[1] + 0.18)
    places["border (box)"] = (-50.03, 91.17)

    spec = mujoco.MjSpec()
    spec.option.timestep = 0.005
    add_terrain(spec, rough_terrain_config())
    for i, (x, y) in enumerate(places.values()):
        body = spec.worldbody.add_body(
            name=f"ball{i}", pos=[x, y, float(terrain.height_at(x, y)) + radius + 0.01]
        )
        body.add_freejoint()
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], mass=2.0)
    model = spec.compile()
    data = mujoco.MjData(model)
    for _ in range(400):
        mujoco.mj_step(model, data)
    rest = data.qpos.reshape(-1, 7)[:, :3]
    expected = terrain.height_at(rest[:, 0], rest[:, 1]) + radius
    drift = np.linalg.norm(rest[:, :2] - np.array(list(places.values())), axis=1)
    for name, z, want, moved in zip(places, rest[:, 2], expected, drift, strict=True):  # shown with -s
        print(f"sphere on {name}: {1e3 * (z - want):+.2f} mm off the formula, moved {1e3 * moved:.1f} mm")
    np.testing.assert_allclose(rest[:, 2], expected, atol=2e-3)  # MuJoCo's soft contact sinks it a little
    # On the heightfield a free sphere creeps (contact points a few mm off centre roll it), but stays put.
    assert drift.max() < 0.02


# The curriculum -------------------------------------------------------------------------------------


def _origins(rows: int = 10, cols: int = 20) -> torch.Tensor:
    grid = torch.stack(torch.meshgrid(torch.arange(rows), torch.arange(cols), indexing="ij"), dim=-1).float()
    return torch.cat([grid, grid[..., :1] * 0.1], dim=-1)  # (row, col, row / 10): each tile identifiable


def test_curriculum_starts_low_and_spreads_the_types() -> None:
    num_envs = 4096
    curriculum = TerrainCurriculum(_origins(), num_envs, generator=torch.Generator().manual_seed(0))
    assert curriculum.levels.min() == 0 and curriculum.levels.max() == 5
    counts = torch.bincount(curriculum.types, minlength=20)
    assert counts.min() >= num_envs // 20 and counts.max() <= num_envs // 20 + 1
    assert (curriculum.types[1:] >= curriculum.types[:-1]).all()  # Isaac Lab: in env order
    torch.testing.assert_close(curriculum.env_origins[:, 0], curriculum.levels.float())
    torch.testing.assert_close(curriculum.env_origins[:, 1], curriculum.types.float())
    anywhere = TerrainCurriculum(
        _origins(), num_envs, max_init_level=None, generator=torch.Generator().manual_seed(0)
    )
    assert anywhere.levels.max() == 9


def test_curriculum_promotes_demotes_and_wraps() -> None:
    curriculum = TerrainCurriculum(_origins(), 8, generator=torch.Generator().manual_seed(0))
    curriculum.levels.copy_(torch.tensor([3, 3, 3, 3, 0, 9, 4, 4]))
    walked = torch.tensor([4.5, 1.0, 3.0, 4.5, 0.0, 5.0, 5.0, 0.0])
    commanded = torch.tensor([20.0, 4.0, 4.0, 0.0, 4.0, 0.0, 0.0, 4.0])
    mask = torch.tensor([True, True, True, True, True, True, False, False])
    curriculum.update(walked, commanded, mask)
    levels = curriculum.levels.tolist()
    # promote (> 4 m, even if short of half the command), demote (< half of 4 m), stay (3 m of 4 m: 3 >= 2),
    # promote, demote at 0 stays 0, past the top -> random; masked envs keep their level
    assert levels[:5] == [4, 2, 3, 4, 0]
    assert 0 <= levels[5] < 10
    assert levels[6:] == [4, 4]
    torch.testing.assert_close(curriculum.env_origins[:, 0], curriculum.levels.float())
    torch.testing.assert_close(curriculum.env_origins[:, 1], curriculum.types.float())


def test_curriculum_past_the_top_is_uniform_over_rows() -> None:
    num_envs = 2000
    curriculum = TerrainCurriculum(_origins(), num_envs, generator=torch.Generator().manual_seed(1))
    curriculum.levels.fill_(9)
    curriculum.update(
        torch.full((num_envs,), 5.0), torch.zeros(num_envs), torch.ones(num_envs, dtype=torch.bool)
    )
    counts = torch.bincount(curriculum.levels, minlength=10)
    assert counts.sum() == num_envs and counts.min() > 0.6 * num_envs / 10


def test_curriculum_state_round_trip() -> None:
    source = TerrainCurriculum(_origins(), 64, generator=torch.Generator().manual_seed(2))
    target = TerrainCurriculum(_origins(), 64, generator=torch.Generator().manual_seed(3))
    target.load_state_dict(source.state_dict())
    torch.testing.assert_close(target.levels, source.levels)
    torch.testing.assert_close(target.env_origins, source.env_origins)
    with pytest.raises(ValueError, match="terrain levels of shape"):
        target.load_state_dict({"levels": torch.zeros(3, dtype=torch.long)})
