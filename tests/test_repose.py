"""The repose task on real MuJoCo-Warp (CPU): the hand's pose, a cube resting in the palm under
randomization, goals counted and redrawn, the terminations, the EMA action and the coupled gains."""

from __future__ import annotations

import mujoco_warp as mjw
import torch

import tasks
from asap_robotics import rotations as rot
from asap_robotics.env import Env
from tasks import repose


def repose_env(num_envs: int = 4, seed: int = 0) -> Env:
    return tasks.make_env("repose", num_envs=num_envs, device="cpu", seed=seed)


def hold_default(env: Env) -> torch.Tensor:
    """The action whose EMA target is the default pose (a ∈ [−1, 1] spans the joint limits)."""
    term = env.action_manager.terms["joint_pos"]
    return 2.0 * (env.robot.default_joint_pos - term.low) / (term.high - term.low) - 1.0


def test_layout_matches_isaac_lab_repose() -> None:
    env = repose_env(2)
    obs = env.get_observations()
    assert obs["policy"].shape == (2, 72) and env.num_actions == 16
    assert env.max_episode_length == 600
    assert env.step_dt == 4 / 120


def test_the_palm_faces_up_and_the_fingers_point_along_minus_y() -> None:
    env = repose_env(1)
    palm = env.robot.root_body_id
    rotation = rot.quat_apply(env.sim.xquat[:, palm].expand(3, 4), torch.eye(3))
    # In palm_link's frame the fingers point along +z and close towards +x (robots.allegro).
    assert torch.allclose(rotation[0], torch.tensor([0.0, 0.0, 1.0]), atol=1e-6)  # palm normal: up
    assert torch.allclose(rotation[2], torch.tensor([0.0, -1.0, 0.0]), atol=1e-6)  # fingers: −y
    tip = env.sim.xpos[0, env.sim.body_id("link_7.0_tip")]
    assert tip[1] < -0.1 and abs(float(tip[2]) - 0.5) < 0.05  # joints start within 20 % of their range


def test_cube_rests_in_the_open_palm_in_every_world() -> None:
    env = repose_env(8)  # randomized friction, masses and gains
    cube = env.entities["object"]
    action = hold_default(env)
    for _ in range(15):  # the cube drops its 1 cm onto the palm and settles
        env.step(action)
    settled = cube.root_pos_w.clone()
    for _ in range(60):  # 2 s
        _, _, dones, _ = env.step(action)
        assert not dones.any()
    assert (cube.root_pos_w - settled).norm(dim=-1).max() < 0.005
    resting_height = repose.PALM_TOP[2] + repose.CUBE_EDGE / 2
    assert torch.allclose(cube.root_pos_w[:, 2], torch.full((8,), resting_height), atol=0.003)


def _turn_cube_to_goal(env: Env) -> None:
    """The cube at its goal orientation, 5 cm above the palm, at rest: in free fall for the next step, so
    that nothing turns it away from the goal before the step measures it."""
    cube = env.entities["object"]
    above = cube.default_root_pose_w()[:, :3] + torch.tensor([0.0, 0.0, 0.05])
    pose = torch.cat((above, env.commands["object_pose"].command[:, 3:]), dim=-1)
    cube.write_root_state(torch.ones(env.num_envs, dtype=torch.bool), pose, torch.zeros(env.num_envs, 6))
    env.sim.kinematics()


def test_reaching_the_goal_counts_a_success_and_draws_a_new_goal() -> None:
    env = repose_env(2)
    command = env.commands["object_pose"]
    env.step(hold_default(env))
    goal = command.command[:, 3:].clone()
    cube = env.entities["object"]
    pose = cube.root_pos_w.clone()
    # World 0's cube is turned to its goal; world 1's stays as it is.
    cube.write_root_state(torch.tensor([True, False]), torch.cat((pose, goal), dim=-1), torch.zeros(2, 6))
    env.sim.kinematics()
    env.step(hold_default(env))
    assert command.metrics["consecutive_success"].tolist() == [1.0, 0.0]
    assert not torch.allclose(command.command[0, 3:], goal[0])  # a new goal for world 0
    assert torch.equal(command.command[1, 3:], goal[1])
    assert (
        env.reward_manager.episode_sums["success_bonus"][0] > 0.0
        and env.reward_manager.episode_sums["success_bonus"][1] == 0.0
    )
    assert rot.quat_error_magnitude(command.command[:1, 3:], goal[:1]) > 0.0


def test_fifty_goals_end_the_episode() -> None:
    env = repose_env(1)
    for reached in range(50):
        _turn_cube_to_goal(env)
        _, _, dones, extras = env.step(hold_default(env))
        assert not dones[0], reached
    assert env.commands["object_pose"].metrics["consecutive_success"][0] == 50
    _, _, dones, extras = env.step(hold_default(env))
    assert dones[0] and not extras["time_outs"][0]
    assert bool(env.termination_manager.last["max_consecutive_success"][0])
    assert env.commands["object_pose"].metrics["consecutive_success"][0] == 0  # a new episode


def test_cube_out_of_reach_ends_the_episode() -> None:
    env = repose_env(2)
    cube = env.entities["object"]
    pose = cube.root_pos_w.clone()
    pose[0, 0] += 0.31
    cube.write_root_state(
        torch.tensor([True, False]), torch.cat((pose, cube.root_quat_w), dim=-1), torch.zeros(2, 6)
    )
    env.sim.kinematics()
    _, _, dones, extras = env.step(hold_default(env))
    assert dones.tolist() == [True, False] and not extras["time_outs"][0]
    assert bool(env.termination_manager.last["object_out_of_reach"][0])


def test_ema_action_converges_at_the_rate_alpha_gives() -> None:
    # Curling the fingers flings the cube; without the terminations no reset restarts the filter.
    env = tasks.make_env("repose", num_envs=2, device="cpu", configure=lambda cfg: cfg.terminations.clear())
    term = env.action_manager.terms["joint_pos"]
    start = term.previous.clone()
    action = torch.full((2, 16), 0.5)
    target = term.low + 0.75 * (term.high - term.low)  # a = 0.5 is three quarters up the range
    for k in range(1, 11):
        env.step(action)
        expected = target + (start - target) * (1.0 - 0.95) ** k
        assert torch.allclose(term.processed, expected, atol=1e-5), k
    assert torch.allclose(env.sim.ctrl[:, term.actuator_ids], term.processed)


def test_ema_restarts_at_the_joint_positions_on_reset() -> None:
    env = repose_env(2)
    term = env.action_manager.terms["joint_pos"]
    for _ in range(5):
        env.step(torch.ones(2, 16))
    env._reset(torch.tensor([True, False]))
    assert torch.allclose(term.previous[0], env.robot.joint_pos[0])
    assert not torch.allclose(term.previous[1], env.robot.joint_pos[1], atol=1e-3)


def test_randomized_gains_differ_per_world_and_a_joint_at_its_target_feels_no_torque() -> None:
    env = repose_env(4)
    gain = env.sim.model_fields["actuator_gainprm"][..., 0]
    bias = env.sim.model_fields["actuator_biasprm"]
    default_kp = env.sim.default_model_fields["actuator_gainprm"][0, :, 0]
    default_kd = -env.sim.default_model_fields["actuator_biasprm"][0, :, 2]
    assert len(set(gain[:, 0].tolist())) == 4
    kp_scale, kd_scale = gain / default_kp, -bias[..., 2] / default_kd
    assert ((kp_scale >= 0.3 - 1e-5) & (kp_scale <= 3.0 + 1e-5)).all()
    assert ((kd_scale >= 0.75 - 1e-5) & (kd_scale <= 1.5 + 1e-5)).all()
    assert torch.equal(bias[..., 1], -gain)  # kp in the gain and in the bias: one draw
    # Targets at the joints, at rest: no actuator force in any world.
    actuators = env.robot.actuator_ids
    env.sim.qvel.zero_()
    env.sim.ctrl[:, actuators] = env.robot.joint_pos
    mjw.forward(env.sim.wp_model, env.sim.wp_data)
    assert env.sim.actuator_force[:, actuators].abs().max() < 1e-5
    # A target 0.1 rad away: each world pushes with its own kp (below the 0.5 N·m limit).
    env.sim.ctrl[:, actuators[0]] += 0.1
    mjw.forward(env.sim.wp_model, env.sim.wp_data)
    expected = (0.1 * gain[:, 0]).clamp(max=0.5)
    assert torch.allclose(env.sim.actuator_force[:, actuators[0]], expected, atol=1e-4)
