"""The ANYmal rough-terrain task on real MuJoCo-Warp (CPU): the height scan against the terrain's own
formula on every sub-terrain type, standing, air time, thigh and base contacts, the terrain curriculum,
overflow reports, and the play variant."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
import warp as wp

import tasks
from asap_robotics import mdp
from asap_robotics import rotations as rot
from asap_robotics.config import EnvConfig
from asap_robotics.env import Env
from asap_robotics.sensors import ContactSensor, HeightScan

FLAT = torch.tensor([-50.0, 0.0, 0.0])
"""A point of the terrain's flat 20 m border (the tiles span x ∈ [−40, 40])."""


def still_resets(cfg: EnvConfig) -> None:
    """Resets at the env origin, at rest, joints at the default pose, no pushes."""
    cfg.events["reset_base"] = dataclasses.replace(
        cfg.events["reset_base"], params={"pose_range": {}, "velocity_range": {}, "entity": "robot"}
    )
    cfg.events["reset_robot_joints"] = dataclasses.replace(
        cfg.events["reset_robot_joints"], params={"position_range": (1.0, 1.0)}
    )
    cfg.events.pop("push_robot", None)


def nominal(cfg: EnvConfig) -> None:
    """Still resets, and the robot's own mass and centre of mass: under ±5 kg of randomized base mass and
    a shifted centre of mass, default targets (kp 40) do not hold every world up, nor need they."""
    still_resets(cfg)
    del cfg.events["add_base_mass"], cfg.events["base_com"]


def anymal_env(num_envs: int, configure=still_resets, seed: int = 0) -> Env:
    return tasks.make_env("anymal_rough", num_envs=num_envs, device="cpu", seed=seed, configure=configure)


def place(env: Env, origins: torch.Tensor) -> None:
    """Start every world's episode at ``origins`` (num_envs, 3), the curriculum frozen."""
    env.terrain_curriculum_active = False
    env.env_origins.copy_(origins)  # the curriculum's own tensor
    env._start_every_episode()


def test_layout_matches_isaac_lab_anymal_rough() -> None:
    env = anymal_env(2)
    obs = env.get_observations()
    assert obs["policy"].shape == (2, 235) and env.num_actions == 12
    assert env.max_episode_length == 1000 and math.isclose(env.step_dt, 0.02)
    assert env.sensor("height_scanner", HeightScan).num_rays == 187
    # 10 x 20 tiles; the envs start on levels 0..5, spread over the columns.
    terrain, levels = env.terrain, env.terrain_levels
    assert terrain is not None and levels is not None
    assert terrain.origins.shape == (10, 20, 3)
    assert int(levels.levels.max()) <= 5


def test_terms_get_their_sensors_by_name_and_kind() -> None:
    env = anymal_env(1)
    assert env.sensor("feet_contact", ContactSensor) is env.sensors["feet_contact"]
    assert env.sensor("height_scanner", HeightScan) is env.sensors["height_scanner"]
    with pytest.raises(TypeError, match=r"sensor 'height_scanner' is a HeightScan, .* needs a ContactSensor"):
        mdp.undesired_contacts(env, sensor="height_scanner", threshold=1.0)
    with pytest.raises(
        ValueError, match=r"unknown sensor 'feet'; choose one of: height_scanner, feet_contact"
    ):
        mdp.feet_air_time(env, sensor="feet", command="base_velocity", threshold=0.5)


def test_height_scan_matches_the_terrain_formula_on_every_sub_terrain_type() -> None:
    env = anymal_env(6)
    terrain = env.terrain
    assert terrain is not None
    types = terrain.type_names
    columns = [int(np.nonzero(terrain.tile_types[5] == k)[0][0]) for k in range(len(types))]
    origins = torch.as_tensor(terrain.origins[5, columns], dtype=torch.float32)
    place(env, origins)
    # Turn each base by its own yaw: the grid follows the yaw only.
    yaw = torch.linspace(-2.0, 2.0, 6)
    robot = env.robot
    pose = torch.cat(
        (robot.root_pos_w, rot.quat_from_euler_xyz(torch.full((6,), 0.05), torch.zeros(6), yaw)), dim=-1
    )
    robot.write_root_state(torch.ones(6, dtype=torch.bool), pose)
    env.sim.kinematics()
    scan = env.sensor("height_scanner", HeightScan)
    scan.update(env.step_dt)
    grid = torch.as_tensor(scan.grid_points_b)
    cos, sin = torch.cos(yaw).unsqueeze(-1), torch.sin(yaw).unsqueeze(-1)
    x = robot.root_pos_w[:, :1] + cos * grid[:, 0] - sin * grid[:, 1]
    y = robot.root_pos_w[:, 1:2] + sin * grid[:, 0] + cos * grid[:, 1]
    expected = terrain.height_at(x.numpy(), y.numpy())
    assert np.isfinite(expected).all()
    for world, name in enumerate(types):
        error = np.abs(scan.hit_z[world].numpy() - expected[world]).max()
        assert error < 2e-3, f"{name}: the height scan is off by {error:.4f} m"
    # What the policy observes: base height above each hit, minus 0.5, clipped to ±1.
    observed = mdp.height_scan(env).clamp(-1.0, 1.0)
    assert torch.allclose(observed, (scan.pos_w[:, 2:3] - scan.hit_z - 0.5).clamp(-1.0, 1.0))


def test_default_targets_stand_on_a_flat_tile_for_two_seconds() -> None:
    env = anymal_env(2, configure=nominal)
    place(env, FLAT + torch.tensor([[0.0, 0.0, 0.0], [0.0, 4.0, 0.0]]))
    robot = env.robot
    heights = []
    for _ in range(100):
        _, _, dones, _ = env.step(torch.zeros(2, 12))
        assert not dones.any()
        heights.append(robot.root_pos_w[:, 2].clone())
    settled, end = heights[24], heights[-1]  # after 0.5 s, after 2 s
    assert ((end - settled).abs() < 0.05).all(), (settled, end)
    assert (end > 0.35).all()
    assert (robot.projected_gravity_b[:, 2] < -0.95).all()  # upright
    assert env.sensor("feet_contact", ContactSensor).in_contact.all()


def test_random_actions_on_the_rough_grid_stay_finite_and_slow() -> None:
    """The training env (DR, pushes, curriculum starts) under random actions: no world blows up.

    With one heightfield for the whole grid (2.3 m of prisms under the flat ground) this gave ~1.5 % of
    world-steps above 30 rad/s, joints up to 830 rad/s and non-finite states within 300 steps; tile
    heightfields give a few steps above 30 and none above ~45 (see ``benchmarks/hfield_stability.py``).
    """
    env = tasks.make_env("anymal_rough", num_envs=32, device="cpu", seed=1)
    generator = torch.Generator().manual_seed(0)
    fastest = 0.0
    for _ in range(150):
        env.step(torch.randn(32, 12, generator=generator))
        fastest = max(fastest, float(env.sim.qvel.abs().max()))
    assert int(env.non_finite_resets) == 0
    assert fastest < 100.0, fastest


def test_a_dropped_robot_lands_with_the_air_time_it_spent_in_the_air() -> None:
    env = anymal_env(1, configure=nominal)
    place(env, FLAT.unsqueeze(0))
    for _ in range(50):
        env.step(torch.zeros(1, 12))
    feet = env.sensor("feet_contact", ContactSensor)
    assert feet.in_contact.all()
    robot = env.robot
    lifted = robot.root_pos_w.clone()
    lifted[:, 2] += 0.3
    robot.write_root_state(torch.ones(1, dtype=torch.bool), torch.cat((lifted, robot.root_quat_w), dim=-1))
    command = env.commands["base_velocity"]
    in_air, landed = 0, None
    for _ in range(40):
        command.command[:] = torch.tensor([[1.0, 0.0, 0.0]])  # a moving command: the reward is on
        env.step(torch.zeros(1, 12))
        if feet.in_contact[0, 0]:
            landed = feet
            break
        in_air += 1
    assert landed is not None and in_air > 5  # about 0.25 s of fall at 50 Hz
    assert bool(feet.first_contact[0, 0])
    assert math.isclose(float(feet.last_air_time[0, 0]), in_air * env.step_dt + env.step_dt, rel_tol=1e-4)
    reward = mdp.feet_air_time(env, "feet_contact", "base_velocity", threshold=0.5)
    expected = ((feet.last_air_time - 0.5) * feet.first_contact).sum(-1)
    assert torch.allclose(reward, expected) and float(reward) != 0.0
    command.command.zero_()
    assert float(mdp.feet_air_time(env, "feet_contact", "base_velocity", threshold=0.5)) == 0.0


def _lay(env: Env, roll: float, height: float) -> None:
    robot = env.robot
    all_worlds = torch.ones(env.num_envs, dtype=torch.bool)
    quat = rot.quat_from_euler_xyz(
        torch.full((env.num_envs,), roll), torch.zeros(env.num_envs), torch.zeros(env.num_envs)
    )
    position = env.env_origins + torch.tensor([0.0, 0.0, height])
    robot.write_joint_state(all_worlds, robot.default_joint_pos, robot.default_joint_vel)
    robot.write_root_state(all_worlds, torch.cat((position, quat), dim=-1), torch.zeros(env.num_envs, 6))
    env.sim.kinematics()


def test_a_thigh_on_the_ground_is_penalized() -> None:
    env = anymal_env(1)
    place(env, FLAT.unsqueeze(0))
    _lay(env, roll=math.pi / 2, height=0.25)  # on its side: the lower thighs reach the ground
    thighs = env.sensor("thigh_contact", ContactSensor)
    for _ in range(15):
        env.step(torch.zeros(1, 12))
        if (thighs.force.norm(dim=-1) > 1.0).any():
            break
    touching = int((thighs.force.norm(dim=-1) > 1.0).sum())
    assert touching >= 1
    assert float(mdp.undesired_contacts(env, "thigh_contact", threshold=1.0)) == touching
    assert env.reward_manager.episode_sums["undesired_contacts"][0] < 0.0


def test_the_base_on_the_ground_ends_the_episode() -> None:
    env = anymal_env(2)
    place(env, FLAT + torch.tensor([[0.0, 0.0, 0.0], [0.0, 4.0, 0.0]]))
    _lay(env, roll=math.pi, height=0.2)  # upside down, the trunk falls onto the ground
    env.robot.write_root_state(
        torch.tensor([False, True]),
        torch.cat((env.env_origins + torch.tensor([0.0, 0.0, 0.6]), torch.tensor([[1.0, 0, 0, 0]] * 2)), -1),
        torch.zeros(2, 6),
    )
    env.sim.kinematics()
    for _ in range(20):
        _, _, dones, extras = env.step(torch.zeros(2, 12))
        if dones.any():
            break
    assert dones.tolist() == [True, False]
    assert not extras["time_outs"][0] and bool(env.termination_manager.last["base_contact"][0])


def test_the_curriculum_promotes_and_demotes_by_the_rule() -> None:
    env = anymal_env(3)
    levels = env.terrain_levels
    assert levels is not None
    levels.levels[:] = 3
    env.env_origins.copy_(levels.origins[levels.levels, levels.types])
    env._reset(torch.ones(3, dtype=torch.bool))
    robot, command = env.robot, env.commands["base_velocity"]
    # World 0 walked 5 m (> half a tile): promoted. World 1 stayed, commanded 1 m/s: demoted (it walked
    # less than half of 20 m). World 2 stayed with a zero command: kept.
    shift = torch.tensor([[5.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    robot.write_root_state(
        torch.ones(3, dtype=torch.bool), torch.cat((robot.root_pos_w + shift, robot.root_quat_w), dim=-1)
    )
    env.sim.kinematics()
    command.command[:] = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    command.is_standing_env[:] = False
    command.time_left[:] = 100.0  # no resampling in this step
    env.episode_length_buf[:] = env.max_episode_length - 1  # the next step times out
    _, _, dones, extras = env.step(torch.zeros(3, 12))
    assert dones.all() and extras["time_outs"].all()
    assert levels.levels.tolist() == [4, 2, 3]
    assert torch.equal(env.env_origins, levels.origins[levels.levels, levels.types])
    assert extras.get("log") is None or "Curriculum/terrain_levels" in extras["log"]


def test_overflow_is_reported_when_nconmax_is_too_small(capsys: pytest.CaptureFixture[str]) -> None:
    def tiny(cfg: EnvConfig) -> None:
        still_resets(cfg)
        cfg.sim.nconmax = 1  # four feet on the ground need four

    env = anymal_env(2, configure=tiny)
    place(env, FLAT + torch.tensor([[0.0, 0.0, 0.0], [0.0, 4.0, 0.0]]))
    capsys.readouterr()
    for _ in range(30):
        env.step(torch.zeros(2, 12))
    assert env.report_overflows().get("contacts", 0) > 0
    assert "raise SimConfig.nconmax" in capsys.readouterr().err


def test_episodes_can_start_on_one_sub_terrain_type() -> None:
    env = anymal_env(3)
    env.start_on_sub_terrain("pyramid_stairs_inv", level=3)
    terrain = env.terrain
    assert terrain is not None
    col = terrain.column_types.index("pyramid_stairs_inv")
    expected = torch.as_tensor(terrain.origins[3, col], dtype=torch.float32).expand(3, 3)
    torch.testing.assert_close(env.env_origins, expected)
    assert not env.terrain_curriculum_active
    # The new episodes start there (U(±0.5 m) around the origin), and the height scan sees the pit's floor.
    offset = env.robot.root_pos_w[:, :2] - expected[:, :2]
    assert (offset.abs() <= 0.5 + 1e-5).all()
    scan = env.sensor("height_scanner", HeightScan)
    torch.testing.assert_close(scan.hit_z.median(dim=1).values, expected[:, 2], atol=1e-4, rtol=0)
    # ... and so do the observations the policy acts on next (the critic's are noise-free), the heading
    # control's yaw rate among them, which follows the new episodes' headings.
    critic = env.observation_manager.compute_group("critic")
    torch.testing.assert_close(env.get_observations()["critic"], critic)
    velocity = env.commands["base_velocity"]
    turn = 0.5 * rot.wrap_to_pi(velocity.heading_target - rot.heading(env.robot.root_quat_w))
    yaw_rate = torch.where(velocity.is_standing_env, 0.0, turn.clamp(*velocity.cfg.ang_vel_z))
    torch.testing.assert_close(velocity.command[:, 2], yaw_rate)
    with pytest.raises(ValueError, match="unknown sub-terrain 'stairs'; choose one of: pyramid_stairs, "):
        env.start_on_sub_terrain("stairs")
    for level in (-1, 10):  # the grid's rows are 0-9: refused, not clamped to a level not asked for
        with pytest.raises(ValueError, match=f"terrain level {level} is off the grid; choose one of 0 to 9"):
            env.start_on_sub_terrain("pyramid_stairs_inv", level=level)


def test_play_differs_from_training_only_in_terrain_and_pushes() -> None:
    train = tasks.get("anymal_rough").env_config(play=False)
    play = tasks.get("anymal_rough").env_config(play=True)
    assert "push_robot" in train.events and "push_robot" not in play.events
    train_terrain, play_terrain = train.terrain, play.terrain
    assert train_terrain is not None and play_terrain is not None
    assert train_terrain.curriculum and not play_terrain.curriculum
    assert (play_terrain.num_rows, play_terrain.num_cols) == (5, 5)
    for field in dataclasses.fields(train):
        if field.name not in ("scene", "terrain", "events"):
            assert repr(getattr(train, field.name)) == repr(getattr(play, field.name)), field.name


def test_sensors_on_the_last_physics_step_only_leave_state_and_readings_as_on_every_step() -> None:
    """The env step computes sensors on its last physics step alone; every physics step computing them
    (what ``mj_step`` does) ends in the same states and the same ``sensordata``, to the bit, while the
    feet stand, slip and swing under random targets."""
    env = anymal_env(8)
    sim = env.sim
    # The solver starts from the last step's accelerations: part of the state to rewind.
    state = (sim.qpos, sim.qvel, sim.time, sim.qacc, wp.to_torch(sim.wp_data.qacc_warmstart))
    generator = torch.Generator().manual_seed(3)
    touched = 0
    for _ in range(12):
        sim.ctrl.copy_(0.5 * torch.randn(sim.ctrl.shape, generator=generator))
        start = [tensor.clone() for tensor in state]
        sim.physics_steps()
        skipped = (sim.qpos.clone(), sim.qvel.clone(), sim.sensordata.clone())
        for tensor, saved in zip(state, start, strict=True):
            tensor.copy_(saved)
        for _ in range(sim.substeps):
            sim.physics_step()
        for a, b in zip(skipped, (sim.qpos, sim.qvel, sim.sensordata), strict=True):
            assert torch.equal(a, b)
        touched += int((sim.sensordata != 0).any(dim=1).sum())
    assert touched > 0  # the contact sensors did read something
