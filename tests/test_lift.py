"""The lift task on real MuJoCo-Warp (CPU): resting cube, scripted grasp, termination, per-world
randomization that changes the dynamics, the gripper action and contact-buffer overflow reports."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import mujoco
import pytest
import torch
import warp as wp

import tasks
from asap_robotics import mdp
from asap_robotics.config import EnvConfig
from asap_robotics.env import Env
from asap_robotics.scripted import PickAndLift

OPEN_HOLD = torch.tensor([0.0] * 7 + [1.0])  # arm at its default pose, gripper open


def lift_env(num_envs: int = 4, seed: int = 0, configure: Callable[[EnvConfig], None] | None = None) -> Env:
    return tasks.make_env("lift", num_envs=num_envs, device="cpu", seed=seed, configure=configure)


def longer_episodes(cfg: EnvConfig) -> None:
    cfg.episode_length_s = 20.0  # the scripted grasp takes 9 s


def test_layout_matches_isaac_lab_lift() -> None:
    env = lift_env(2)
    obs = env.get_observations()
    assert obs["policy"].shape == (2, 36) and obs["critic"].shape == (2, 36)
    assert env.num_actions == 8
    assert env.max_episode_length == 250
    # The cube position in the base frame sits after the 18 joint values; here the base is the world.
    assert torch.allclose(obs["critic"][:, 18:21], env.entities["object"].root_pos_w, atol=1e-6)
    # Noise on the joint terms of the policy group only.
    obs, *_ = env.step(OPEN_HOLD.expand(2, -1))
    diff = (obs["policy"] - obs["critic"]).abs()
    assert 0.0 < diff[:, :18].max() <= 0.01 + 1e-6
    assert diff[:, 18:].max() == 0.0
    # The command is a position: its evaluation reports no orientation error (reach's pose command does).
    assert list(env.commands["object_pose"].metrics) == ["position_error"]


def test_binary_gripper_closes_on_negative_actions() -> None:
    env = lift_env(2)
    fingers = env.action_manager.terms["gripper"].actuator_ids
    action = OPEN_HOLD.expand(2, -1).clone()
    action[0, 7] = -0.3
    env.step(action)
    assert torch.equal(env.sim.ctrl[0, fingers], torch.zeros(2))
    assert torch.allclose(env.sim.ctrl[1, fingers], torch.full((2,), 0.04))


def test_cube_rests_on_the_table_in_every_world() -> None:
    env = lift_env(8)  # randomized masses and frictions
    cube = env.entities["object"]
    start = cube.root_pos_w.clone()
    for _ in range(100):  # 2 s
        _, _, dones, _ = env.step(OPEN_HOLD.expand(8, -1))
        assert not dones.any()
    moved = (cube.root_pos_w - start).norm(dim=-1)
    assert moved.max() < 0.005, moved


def test_scripted_grasp_lifts_the_cube_and_the_lifted_reward_turns_on() -> None:
    env = lift_env(4, configure=longer_episodes)
    cube = env.entities["object"]
    script = PickAndLift().actions(env)
    lift_starts = sum(PickAndLift().steps_per_phase[:3])
    for step, action in enumerate(script):
        _, _, dones, _ = env.step(action)
        assert not dones.any()
        if step == lift_starts - 1:
            assert (cube.root_pos_w[:, 2] < 0.03).all()  # still on the table, closed on it
            assert (env.reward_manager.episode_sums["lifting_object"] == 0.0).all()
    assert (cube.root_pos_w[:, 2] > 0.15).all(), cube.root_pos_w
    assert torch.equal(mdp.object_is_lifted(env, 0.04), torch.ones(4))
    assert (env.reward_manager.episode_sums["lifting_object"] > 0.0).all()
    assert (env.reward_manager.episode_sums["object_goal_tracking"] > 0.0).all()


def test_cube_pushed_off_the_table_ends_the_episode() -> None:
    env = lift_env(2)
    cube = env.entities["object"]
    pose = cube.default_root_pose_w()
    velocity = torch.zeros(2, 6)
    velocity[0, 0] = 3.0  # world 0's cube slides off the table's far edge (x = 1.0 m)
    cube.write_root_state(torch.ones(2, dtype=torch.bool), pose, velocity)
    for _ in range(40):
        _, _, dones, extras = env.step(OPEN_HOLD.expand(2, -1))
        if dones[0]:
            break
    assert dones[0] and not extras["time_outs"][0]
    assert bool(env.termination_manager.last["object_dropping"][0])
    assert not dones[1]


def _slide(env: Env, velocity_y: float, steps: int) -> torch.Tensor:
    cube = env.entities["object"]
    all_worlds = torch.ones(env.num_envs, dtype=torch.bool)
    velocity = torch.zeros(env.num_envs, 6)
    velocity[:, 1] = velocity_y
    cube.write_root_state(all_worlds, cube.default_root_pose_w(), velocity)
    env.sim.kinematics()
    start = cube.root_pos_w.clone()
    for _ in range(steps):
        env.step(OPEN_HOLD.expand(env.num_envs, -1))
    return (cube.root_pos_w - start)[:, 1]


def test_randomized_friction_slides_the_cubes_different_distances() -> None:
    env = lift_env(4, seed=1)
    friction = env.sim.model_fields["geom_friction"][:, env.sim.geom_id("object"), 0]
    assert len(set(friction.tolist())) == 4 and (friction >= 0.6).all() and (friction <= 1.2).all()
    distance = _slide(env, 1.0, 25)
    # Sliding to rest from v goes d = v² / (2 μ g): the least slippery cube goes farthest. (MuJoCo's
    # pyramidal cone and the cube's tipping make the distances ~5-30 % shorter than the formula.)
    expected = 1.0 / (2.0 * friction * 9.81)
    assert torch.equal(torch.argsort(distance), torch.argsort(expected))
    assert ((distance > 0.6 * expected) & (distance < 1.1 * expected)).all(), (distance, expected)


def test_without_priority_the_table_decides_the_friction() -> None:
    """MuJoCo takes the larger friction of the two geoms: below the table's 1.0, the cube's does nothing."""

    def no_priority(cfg: EnvConfig) -> None:
        build = cfg.scene

        def scene() -> mujoco.MjModel:
            model = build()
            model.geom_priority[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "object")] = 0
            return model

        cfg.scene = scene
        event = cfg.events["object_friction"]
        cfg.events["object_friction"] = dataclasses.replace(
            event, params={**event.params, "value_range": (0.6, 0.95)}
        )

    env = lift_env(4, seed=1, configure=no_priority)
    distance = _slide(env, 1.0, 25)
    assert torch.allclose(distance, distance[0].expand(4), atol=1e-4)


def test_randomized_mass_is_felt_by_the_table_in_every_world() -> None:
    """Per-world masses with their derived constants: the table carries m·g of each world's cube."""
    env = lift_env(4, seed=2)
    body = env.sim.body_id("object")
    mass = env.sim.model_fields["body_mass"][:, body]
    default = env.sim.default_model_fields["body_mass"][0, body]
    assert len(set(mass.tolist())) == 4
    assert ((mass >= 0.5 * default - 1e-6) & (mass <= 1.5 * default + 1e-6)).all()
    assert torch.allclose(env.sim.model_fields["body_subtreemass"][:, body], mass)
    for _ in range(25):
        env.step(OPEN_HOLD.expand(4, -1))
    free_dof = env.entities["object"].free_dof_adr
    assert free_dof is not None
    z_dof = free_dof + 2
    support = wp.to_torch(env.sim.wp_data.qfrc_constraint)[:, z_dof]
    assert torch.allclose(support, mass * 9.81, rtol=0.02), (support, mass * 9.81)


def test_heavier_cubes_slide_less_under_the_same_push() -> None:
    def mass_only(cfg: EnvConfig) -> None:
        # Slippery cubes, so that a push slides them before it tips them over (a cube on μ = 1 tips
        # under any force that can slide it).
        event = cfg.events["object_friction"]
        cfg.events["object_friction"] = dataclasses.replace(
            event, params={**event.params, "value_range": (0.2, 0.2)}
        )

    env = lift_env(4, seed=2, configure=mass_only)
    mass = env.sim.model_fields["body_mass"][:, env.sim.body_id("object")]
    for _ in range(5):
        env.step(OPEN_HOLD.expand(4, -1))
    start = env.entities["object"].root_pos_w.clone()
    # 0.18 N along y for 0.2 s: above friction's 0.2·m·g for every mass (≤ 0.066 kg), below the
    # lightest cube's tipping force m·g.
    for _ in range(10):
        env.sim.xfrc_applied[:, env.sim.body_id("object"), 1] = 0.18
        env.step(OPEN_HOLD.expand(4, -1))
    env.sim.xfrc_applied.zero_()
    for _ in range(25):
        env.step(OPEN_HOLD.expand(4, -1))
    distance = (env.entities["object"].root_pos_w - start)[:, 1]
    assert (distance > 0.0).all()
    assert torch.equal(torch.argsort(distance), torch.argsort(mass, descending=True)), (distance, mass)


def test_overflow_is_reported_when_nconmax_is_too_small(capsys: pytest.CaptureFixture[str]) -> None:
    def tiny_buffers(cfg: EnvConfig) -> None:
        cfg.sim.nconmax = 1  # a resting cube alone touches the table at 4 points

    env = lift_env(2, configure=tiny_buffers)
    capsys.readouterr()
    for _ in range(24):
        _, _, _, extras = env.step(OPEN_HOLD.expand(2, -1))
    assert extras["log"]["Sim/overflows/contacts"] > 0
    assert extras["log"]["Sim/overflows/epa_horizon"] == 0  # each kind is counted apart
    found = env.report_overflows()
    assert found.get("contacts", 0) > 0
    err = capsys.readouterr().err
    assert "contacts in" in err and "raise SimConfig.nconmax" in err
    assert env.report_overflows() == {}  # counted once: the next check starts from zero


def test_configured_buffers_do_not_overflow_in_a_grasp() -> None:
    env = lift_env(2, configure=longer_episodes)
    for action in PickAndLift().actions(env):
        env.step(action)
    assert env.report_overflows() == {}
