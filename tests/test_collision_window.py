"""The terrain's collision window on real MuJoCo-Warp (CPU): ANYmal on the rough grid with the window and
with the whole terrain colliding, side by side under the same actions and random draws, must touch the same
terrain geoms at the same points and follow the same trajectory; plus the window's table, a walk across a
tile border, resets onto other tiles, the height scan and the rendered terrain."""

from __future__ import annotations

import dataclasses
import importlib.util
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pytest
import torch

import tasks
from asap_robotics.config import EnvConfig
from asap_robotics.env import Env
from asap_robotics.render import EnvRenderer
from asap_robotics.sensors import ContactSensor, HeightScan
from asap_robotics.terrain import CollisionWindowConfig, generate_terrain, rough_terrain_config
from tasks.anymal_rough import COLLIDING_GEOMS

ROOT = Path(__file__).resolve().parent.parent

NUM_WORLDS = 14
"""Six sub-terrain types at a low and a high level, and two robots that walk across a tile border."""


def whole_terrain(cfg: EnvConfig) -> None:
    assert cfg.terrain is not None
    cfg.terrain = dataclasses.replace(cfg.terrain, collision_window=None)


class Twins:
    """The same env with and without the window, stepped in lockstep with the same random draws."""

    def __init__(self) -> None:
        self.window = tasks.make_env("anymal_rough", num_envs=NUM_WORLDS, device="cpu", seed=0)
        self.whole = tasks.make_env(
            "anymal_rough", num_envs=NUM_WORLDS, device="cpu", seed=0, configure=whole_terrain
        )
        self._rng = {id(env): torch.get_rng_state() for env in self.envs}

    @property
    def envs(self) -> tuple[Env, Env]:
        return self.window, self.whole

    def do(self, action: Callable[[Env], Any]) -> list[Any]:
        """``action(env)`` on both, each continuing its own stream of torch's random numbers."""
        results = []
        for env in self.envs:
            torch.set_rng_state(self._rng[id(env)])
            results.append(action(env))
            self._rng[id(env)] = torch.get_rng_state()
        return results

    def start_on(self, rows: list[int], cols: list[int]) -> None:
        """New episodes on tiles (rows, cols), the curriculum frozen; the same random draws in both."""
        torch.manual_seed(5)
        self._rng = {id(env): torch.get_rng_state() for env in self.envs}

        def start(env: Env) -> None:
            assert env.terrain_levels is not None
            env.terrain_levels.assign(torch.tensor(rows), torch.tensor(cols))
            env.terrain_curriculum_active = False
            env._start_every_episode()

        self.do(start)


def terrain_contacts(env: Env) -> list[list[tuple[str, str, np.ndarray, float]]]:
    """Per world, its contacts as (robot geom, terrain geom, position, depth), terrain geoms by name (a
    slot's by the terrain geom it held), in MuJoCo-Warp's order."""
    data, model = env.sim.wp_data, env.sim.mj_model
    count = int(data.nacon.numpy()[0])
    geoms = data.contact.geom.numpy()[:count]
    positions, depths = data.contact.pos.numpy()[:count], data.contact.dist.numpy()[:count]
    worlds = data.contact.worldid.numpy()[:count]
    window = env.sim.collision_window
    held = window.slot_sources.numpy() if window is not None else None
    slot_index = {int(g): k for k, g in enumerate(window.layout.slots)} if window is not None else {}
    per_world: list[list[tuple[str, str, np.ndarray, float]]] = [[] for _ in range(env.num_envs)]
    for c in range(count):
        names = []
        for geom in geoms[c]:
            k = slot_index.get(int(geom))
            if k is not None:
                assert held is not None
                geom = held[worlds[c], k]
                assert geom >= 0, "a parked slot touched the robot"
            names.append(model.geom(int(geom)).name)
        per_world[worlds[c]].append((names[0], names[1], positions[c], float(depths[c])))
    return per_world


def assert_same_contacts(twins: Twins, step: int) -> None:
    with_window, whole = (terrain_contacts(env) for env in twins.envs)
    for world, (a, b) in enumerate(zip(with_window, whole, strict=True)):
        assert [c[:2] for c in a] == [c[:2] for c in b], f"step {step}, world {world}: other geoms touched"
        for ca, cb in zip(a, b, strict=True):
            assert np.abs(ca[2] - cb[2]).max() <= 1e-5 and abs(ca[3] - cb[3]) <= 1e-5, (
                f"step {step}, {ca[:2]}"
            )


@pytest.fixture(scope="module")
def twins() -> Iterator[Twins]:
    yield Twins()


def test_the_table_lists_every_geom_within_reach_of_any_point() -> None:
    terrain = generate_terrain(rough_terrain_config())
    cfg = terrain.config.collision_window
    assert cfg == CollisionWindowConfig()  # the rough grid's is the default window
    table = terrain.collision_window_table
    assert table.hfield_slots == 4  # a point near a tile corner reaches four tiles
    rng = np.random.default_rng(0)
    xmin, xmax, ymin, ymax = terrain.extent
    points = rng.uniform((xmin, ymin), (xmax, ymax), size=(4000, 2))
    boxes = terrain.boxes
    for x, y in points:
        dx = np.maximum(0.0, np.maximum(boxes[:, 0] - x, x - boxes[:, 1]))
        dy = np.maximum(0.0, np.maximum(boxes[:, 2] - y, y - boxes[:, 3]))
        near = set(np.flatnonzero(np.hypot(dx, dy) <= cfg.radius))
        listed = set(table.boxes[table.cell(x, y)]) - {-1}
        assert near <= listed, f"({x:.2f}, {y:.2f}): boxes {near - listed} within reach are not listed"


def test_only_the_slots_and_the_border_collide_on_mujoco_warp(twins: Twins) -> None:
    window, whole = twins.envs
    assert window.terrain is not None and window.sim.collision_window is not None

    def terrain_pairs(env: Env) -> int:
        robot = {env.sim.geom_id(name) for name in COLLIDING_GEOMS}
        pairs = env.sim.wp_model.nxn_geom_pair_filtered.numpy()
        if env.sim.hfield_collision is not None:  # it took the heightfield pairs from MuJoCo-Warp's list
            pairs = np.concatenate([pairs, env.sim.hfield_collision.pairs])
        return int(sum(not (a in robot and b in robot) for a, b in pairs))

    slots = len(window.sim.collision_window.layout.slots)
    assert terrain_pairs(window) == len(COLLIDING_GEOMS) * (slots + 4)  # the slots and the border
    assert terrain_pairs(whole) == len(COLLIDING_GEOMS) * len(window.terrain.geom_names)
    # C MuJoCo's model (the renderer's, sim-to-sim's) keeps the whole terrain colliding, the slots inert.
    model = window.sim.mj_model
    assert all(model.geom(name).contype == 1 for name in window.terrain.geom_names)
    assert all(
        model.geom(name).contype == model.geom(name).conaffinity == 0 for name in window.terrain.slot_names()
    )


def test_random_actions_touch_the_same_terrain_as_the_whole_terrain(twins: Twins) -> None:
    """On every sub-terrain type at a low and a high level, then after every robot is reset onto another
    tile: the same contacts, and the same state to the bit."""
    window, whole = twins.envs
    terrain = window.terrain
    assert terrain is not None
    columns = [int(np.nonzero(terrain.tile_types[0] == k)[0][0]) for k in range(len(terrain.type_names))]
    rows, cols = [1, 8] * len(columns) + [3, 3], [c for c in columns for _ in range(2)] + [0, 4]
    twins.start_on(rows, cols)
    generator = torch.Generator().manual_seed(1)
    for step in range(200):
        if step == 120:  # every robot onto another tile: the slots must follow
            twins.start_on([9 - r for r in rows], [(c + 9) % 20 for c in cols])
        action = torch.randn(NUM_WORLDS, window.num_actions, generator=generator) * 0.5
        outputs = twins.do(lambda env, a=action: env.step(a))  # type: ignore[misc]
        assert_same_contacts(twins, step)
        assert torch.equal(window.sim.qpos, whole.sim.qpos), f"step {step}: the trajectories parted"
        assert torch.equal(outputs[0][0]["policy"], outputs[1][0]["policy"])
    held = window.sim.collision_window.slot_sources_torch()  # type: ignore[union-attr]
    tile_geoms = [window.sim.geom_id(terrain.geom_names[r * 20 + c]) for r, c in zip(rows, cols, strict=True)]
    for world, (r, c) in enumerate(zip(rows, cols, strict=True)):
        geom = window.sim.geom_id(terrain.geom_names[(9 - r) * 20 + (c + 9) % 20])
        assert geom in held[world].tolist(), f"world {world}: its new tile is in no slot"
        assert tile_geoms[world] not in held[world].tolist() or (9 - r, (c + 9) % 20) == (r, c)


def test_a_robot_walking_across_a_tile_border_keeps_its_contacts(twins: Twins) -> None:
    """Two robots 0.4 m before the border of two pit tiles (along x, into the next level) and of a grid-box
    tile and a rough tile (along y), carried across it at 1 m/s, upright at their standing height, feet on
    the ground."""
    window, whole = twins.envs
    terrain = window.terrain
    assert terrain is not None
    twins.start_on([2] * NUM_WORLDS, [0] * NUM_WORLDS)
    x_border = terrain.tile_corner(3, 0)[0]
    y_border = terrain.tile_corner(0, 12)[1]
    starts = torch.tensor(
        [
            [x_border - 0.4, terrain.tile_corner(2, 5)[1] + 4.0],
            [terrain.tile_corner(0, 11)[0] + 4.0, y_border - 0.4],
        ]
    )
    direction = torch.tensor([[1.0, 0.0], [0.0, 1.0]])

    ground = torch.as_tensor(
        terrain.height_at(starts[:, 0].numpy(), starts[:, 1].numpy()), dtype=torch.float32
    )

    def place(env: Env) -> None:
        pose = env.robot.free_joint_qpos
        pose[-2:, 2] += ground - env.env_origins[-2:, 2]  # as high above the ground as at the origin
        pose[-2:, :2] = starts
        env.sim.kinematics()

    twins.do(place)
    height = window.robot.free_joint_qpos[-2:, 2].clone() - 0.12  # feet pressed onto the ground
    feet = []
    for step in range(60):

        def carry(env: Env) -> None:
            velocity = env.robot.free_joint_qvel[-2:]
            velocity[:, :2] = direction
            velocity[:, 2] = (height - env.robot.free_joint_qpos[-2:, 2]) / env.step_dt
            velocity[:, 3:] = 0.0
            env.step(torch.zeros(NUM_WORLDS, env.num_actions))

        twins.do(carry)
        assert_same_contacts(twins, step)
        assert torch.equal(window.sim.qpos, whole.sim.qpos), f"step {step}: the trajectories parted"
        feet.append(window.sensor("feet_contact", ContactSensor).force[-2:].norm(dim=-1).sum(-1))
    crossed = (window.robot.free_joint_qpos[-2:, :2] - starts) * direction
    assert (crossed.sum(-1) > 0.6).all(), "the robots did not cross the border"
    standing = torch.stack(feet[10:])
    assert (standing > 10.0).all(), "a robot lost its foot contacts while crossing"


def test_the_height_scan_and_the_picture_are_the_whole_terrain(twins: Twins) -> None:
    twins.start_on([5] * NUM_WORLDS, list(range(NUM_WORLDS)))
    scans = [env.sensor("height_scanner", HeightScan).hit_z for env in twins.envs]
    assert torch.equal(scans[0], scans[1])
    camera = tasks.get("anymal_rough").camera
    images = []
    for env in twins.envs:
        renderer = EnvRenderer(env, camera, width=160, height=120)
        images.append(renderer.frame())
        renderer.close()
    assert images[0].std() > 5.0, "the frame shows nothing"
    assert np.array_equal(images[0], images[1])


def benchmark(name: str) -> Any:
    """The script ``benchmarks/<name>.py`` as a module (the folder is not a package)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_ccd_comparison_matches_contacts_by_pair_and_counts_what_differs() -> None:
    """benchmarks/ccd_fidelity.py's comparison: contacts of a pair are matched by position whatever their
    order, and pairs lost, gained or with another contact count are counted, not compared."""
    ccd = benchmark("ccd_fidelity")
    up = [0.0, 0.0, 1.0]
    reference = {
        (0, 1, 2): np.array([[0.0, 0.0, 0.0, -0.010, *up], [0.5, 0.0, 0.0, -0.020, *up]]),
        (0, 3, 4): np.array([[1.0, 1.0, 0.0, -0.001, *up]]),
        (1, 1, 2): np.array([[2.0, 0.0, 0.0, -0.003, *up]]),
    }
    other = {
        # The same pair's contacts in the other order, one moved by 1 mm and 0.5 mm deeper.
        (0, 1, 2): np.array([[0.501, 0.0, 0.0, -0.0205, *up], [0.0, 0.0, 0.0, -0.010, *up]]),
        (1, 1, 2): np.array([[2.0, 0.0, 0.0, -0.003, *up], [2.1, 0.0, 0.0, -0.001, *up]]),
        (1, 5, 6): np.array([[3.0, 0.0, 0.0, -0.002, *up]]),
    }
    found = ccd.differences(reference, other)
    assert found["pairs"] == 3
    assert found["pairs_only_at_reference"] == 1 and found["pairs_only_here"] == 1
    assert found["pairs_with_other_contact_counts"] == 1
    np.testing.assert_allclose(sorted(found["position"]), [0.0, 0.001], atol=1e-12)
    np.testing.assert_allclose(sorted(found["depth"]), [0.0, 0.0005], atol=1e-12)
    summary = ccd.summarize([found], [0.002])
    assert summary["contacts_compared"] == 2 and summary["contacts_over_1e-4_m_depth_difference"] == 1


def test_the_heightfield_work_count_takes_the_cells_under_a_geom_and_the_prisms_reaching_it() -> None:
    """benchmarks/hfield_work.py's replica of MuJoCo-Warp's heightfield filter on a 5 × 5 field of 0.1 m
    cells: a sphere over flat ground meets the 8 prisms of the 4 cells under it while its bottom is below
    their top, none above it or off the field, and the 6 prisms around a raised vertex above flat ground."""
    work = benchmark("hfield_work")
    xml = """<mujoco><asset><hfield name="field" nrow="5" ncol="5" size="0.2 0.2 0.1 0.05"/></asset>
      <worldbody><geom type="hfield" hfield="field"/></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    sphere, size, still = int(mujoco.mjtGeom.mjGEOM_SPHERE), np.array([0.03, 0.0, 0.0]), np.eye(3)

    def count(x: float, y: float, z: float) -> int:
        return work.prisms_to_gjk(model, 0, size, sphere, np.array([x, y, z]), still, 0.0)

    assert count(0.0, 0.0, 0.02) == 8
    assert count(0.0, 0.0, 0.05) == 0  # the sphere's bottom above the ground
    assert count(0.5, 0.0, 0.0) == 0  # off the field
    model.hfield_data[2 * 5 + 2] = 0.3  # the centre vertex (row 2, column 2), 0.03 m up
    assert count(0.0, 0.0, 0.05) == 6
