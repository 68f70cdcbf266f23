"""Each task's MDP rebuilt by hand on C MuJoCo, one class per task: how an episode starts, how its command is
drawn, its observation terms, reward terms and terminations, computed from ``mujoco.MjData``.

This is what a deployment script for the robot does (unitree_rl_gym's ``deploy_mujoco``, Isaac Lab ->
MuJoCo transfers): it knows the observation layout and rebuilds it from the simulator's state. The
numbers come from the task's own config (``tasks/<task>.py``); the formulas are written out here and
checked state by state against the training env (``tests/test_sim2sim.py``). Each class names the
training-env terms it mirrors; the noise, clip and scale of each observation term, and the weights of the
reward terms, are applied by the shared pipelines in :mod:`asap_robotics.sim2sim.deploy`.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from asap_robotics import mdp
from asap_robotics.config import EnvConfig
from asap_robotics.markers import Marker, frame_markers, goal_markers, velocity_markers
from asap_robotics.sensors import ContactSensorConfig, HeightScanConfig
from asap_robotics.sim2sim.deploy import (
    ContactTracker,
    HeightScanner,
    TaskDeploy,
    object_id,
    pose_in_world,
    quat_apply_inverse,
    quat_conj,
    quat_error_magnitude,
    quat_from_angle_axis,
    quat_mul,
    reset_joints_by_scale,
    reset_joints_within_limits_range,
    reset_root_state_uniform,
    sensor_config,
    uniform,
    uniform_pose_command,
    wrap_to_pi,
)
from asap_robotics.terrain import Terrain


class PoseCommandDeploy(TaskDeploy):
    """A task whose one command is a uniformly drawn pose in the robot's base frame (reach, lift)."""

    def __init__(self, cfg: EnvConfig, model: mujoco.MjModel, terrain: Terrain | None = None) -> None:
        super().__init__(cfg, model, terrain)
        assert isinstance(self.command_cfg, mdp.UniformPoseCommandConfig)
        self.pose_cfg = self.command_cfg

    def resample_command(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        self.command = uniform_pose_command(self.pose_cfg, rng)


class Reach(PoseCommandDeploy):
    """``tasks.reach``: the Panda hand to a commanded pose (joint states, pose command, last action)."""

    reset_events = ("reset_robot_joints",)

    def __init__(self, cfg: EnvConfig, model: mujoco.MjModel, terrain: Terrain | None = None) -> None:
        super().__init__(cfg, model, terrain)
        self.hand = object_id(model, mujoco.mjtObj.mjOBJ_BODY, self.pose_cfg.body)

    def reset(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        reset_joints_by_scale(
            self.robot, d, rng, **self.event("reset_robot_joints", mdp.reset_joints_by_scale)
        )

    def observation_terms(self, d: mujoco.MjData) -> dict[str, np.ndarray]:
        return {
            "joint_pos": self.robot.pos(d) - self.robot.default,
            "joint_vel": self.robot.vel(d),
            "pose_command": self.command,
            "actions": self.action,
        }

    def reward_terms(self, d: mujoco.MjData) -> dict[str, float]:
        target_pos, target_quat = pose_in_world(self.base, d, self.command)
        error = float(np.linalg.norm(d.xpos[self.hand] - target_pos))
        std = self.reward_params("end_effector_position_tracking_fine_grained")["std"]
        return {
            "end_effector_position_tracking": error,
            "end_effector_position_tracking_fine_grained": 1.0 - math.tanh(error / std),
            "end_effector_orientation_tracking": quat_error_magnitude(d.xquat[self.hand], target_quat),
            "action_rate": float(np.sum((self.action - self.prev_action) ** 2)),
            "joint_vel": float(np.sum(self.robot.vel(d) ** 2)),
        }

    def markers(self, d: mujoco.MjData) -> list[Marker]:
        target_pos, target_quat = pose_in_world(self.base, d, self.command)
        hand = frame_markers(d.xpos[self.hand], d.xquat[self.hand], length=0.07, width=0.003)
        return goal_markers(target_pos, target_quat) + hand


class Lift(PoseCommandDeploy):
    """``tasks.lift``: grasp the cube and carry it to a commanded position (arm joints, binary gripper)."""

    reset_events = ("reset_object_position",)
    terminations = ("object_dropping",)

    def __init__(self, cfg: EnvConfig, model: mujoco.MjModel, terrain: Terrain | None = None) -> None:
        super().__init__(cfg, model, terrain)
        self.cube = self.bodies["object"]
        self.ee = object_id(model, mujoco.mjtObj.mjOBJ_BODY, self.reward_params("reaching_object")["ee_body"])
        self.drop_height = self.cfg.terminations["object_dropping"].params["minimum_height"]

    def reset(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        params = self.event("reset_object_position", mdp.reset_root_state_uniform)
        reset_root_state_uniform(self.bodies[params.pop("entity")], d, rng, self.origin, **params)

    def observation_terms(self, d: mujoco.MjData) -> dict[str, np.ndarray]:
        return {
            "joint_pos": self.robot.pos(d) - self.robot.default,
            "joint_vel": self.robot.vel(d),
            "object_position": quat_apply_inverse(self.base.quat(d), self.cube.pos(d) - self.base.pos(d)),
            "target_object_position": self.command,
            "actions": self.action,
        }

    def reward_terms(self, d: mujoco.MjData) -> dict[str, float]:
        cube = self.cube.pos(d)
        target, _ = pose_in_world(self.base, d, self.command)
        reaching = self.reward_params("reaching_object")
        lifting = self.reward_params("lifting_object")
        coarse = self.reward_params("object_goal_tracking")
        fine = self.reward_params("object_goal_tracking_fine_grained")
        to_goal = float(np.linalg.norm(cube - target))
        return {
            "reaching_object": 1.0 - math.tanh(np.linalg.norm(cube - d.xpos[self.ee]) / reaching["std"]),
            "lifting_object": float(cube[2] > lifting["minimal_height"]),
            "object_goal_tracking": (cube[2] > coarse["minimal_height"])
            * (1 - math.tanh(to_goal / coarse["std"])),
            "object_goal_tracking_fine_grained": (cube[2] > fine["minimal_height"])
            * (1.0 - math.tanh(to_goal / fine["std"])),
            "action_rate": float(np.sum((self.action - self.prev_action) ** 2)),
            "joint_vel": float(np.sum(self.robot.vel(d) ** 2)),
        }

    def terminated(self, d: mujoco.MjData) -> bool:
        return bool(self.cube.pos(d)[2] < self.drop_height)

    def markers(self, d: mujoco.MjData) -> list[Marker]:
        return goal_markers(*pose_in_world(self.base, d, self.command))


class Repose(TaskDeploy):
    """``tasks.repose``: turn the cube in the Allegro hand to goal orientations, each redrawn when reached
    (absolute joint targets through the EMA action)."""

    reset_events = ("reset_object", "reset_robot_joints")
    terminations = ("max_consecutive_success", "object_out_of_reach")

    def __init__(self, cfg: EnvConfig, model: mujoco.MjModel, terrain: Terrain | None = None) -> None:
        super().__init__(cfg, model, terrain)
        assert isinstance(self.command_cfg, mdp.InHandReOrientationCommandConfig)
        self.goal_cfg = self.command_cfg
        self.cube = self.bodies[self.goal_cfg.entity]
        self.goal_position = self.cube.default_pose[:3] + np.array(self.goal_cfg.position_offset)
        self.successes = 0
        """Goals reached in this episode (the command's ``consecutive_success``)."""
        self.reached = False
        out_of_reach = self.cfg.terminations["object_out_of_reach"].params
        self.reach_limit = out_of_reach["threshold"]
        self.max_successes = self.cfg.terminations["max_consecutive_success"].params["num_success"]

    def reset(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        cube = self.event("reset_object", mdp.reset_root_state_uniform)
        reset_root_state_uniform(self.bodies[cube.pop("entity")], d, rng, self.origin, **cube)
        joints = self.event("reset_robot_joints", mdp.reset_joints_within_limits_range)
        reset_joints_within_limits_range(self.robot, d, rng, **joints)
        self.successes, self.reached = 0, False

    def resample_command(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        u1, u2 = rng.uniform(-1.0, 1.0, size=2)
        goal = quat_mul(
            quat_from_angle_axis(u1 * math.pi, (1, 0, 0)), quat_from_angle_axis(u2 * math.pi, (0, 1, 0))
        )
        self.command = np.concatenate([self.goal_position, goal])

    def orientation_error(self, d: mujoco.MjData) -> float:
        return quat_error_magnitude(self.cube.quat(d), self.command[3:])

    def observation_terms(self, d: mujoco.MjData) -> dict[str, np.ndarray]:
        q, low, high = self.robot.pos(d), self.robot.low, self.robot.high
        cube_quat = self.cube.quat(d)
        return {
            "joint_pos": 2.0 * (q - low) / (high - low) - 1.0,
            "joint_vel": self.robot.vel(d),
            "object_pos": self.cube.pos(d) - self.origin,
            "object_quat": cube_quat,
            "object_lin_vel": self.cube.lin_vel_w(d),
            "object_ang_vel": self.cube.ang_vel_w(d),
            "goal_pose": self.command,
            "goal_quat_diff": quat_mul(cube_quat, quat_conj(self.command[3:])),
            "last_action": self.action,
        }

    def reward_terms(self, d: mujoco.MjData) -> dict[str, float]:
        error = self.orientation_error(d)
        return {
            "track_orientation_inv_l2": 1.0
            / (error + self.reward_params("track_orientation_inv_l2")["rot_eps"]),
            "success_bonus": float(error <= self.goal_cfg.orientation_success_threshold),
            "joint_vel_l2": float(np.sum(self.robot.vel(d) ** 2)),
            "action_l2": float(np.sum(self.action**2)),
            "action_rate_l2": float(np.sum((self.action - self.prev_action) ** 2)),
        }

    def terminated(self, d: mujoco.MjData) -> bool:
        away = np.linalg.norm(self.cube.pos(d) - self.base.pos(d)) > self.reach_limit
        return bool(away or self.successes >= self.max_successes)

    def update_command_metrics(self, d: mujoco.MjData) -> None:
        self.reached = self.orientation_error(d) < self.goal_cfg.orientation_success_threshold
        self.successes += int(self.reached)

    def follow_command(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        if self.goal_cfg.update_goal_on_success and self.reached:
            self.resample_command(d, rng)

    def step_metrics(self, d: mujoco.MjData) -> dict[str, float]:
        return {"orientation_error": self.orientation_error(d), "goals_reached": float(self.successes)}

    def markers(self, d: mujoco.MjData) -> list[Marker]:
        position = self.command[:3] + self.origin + np.array(self.goal_cfg.marker_offset)
        return goal_markers(position, self.command[3:], box_half_size=self.goal_cfg.marker_half_size)


class AnymalRough(TaskDeploy):
    """``tasks.anymal_rough``: follow a velocity command over the rough terrain (base velocities, gravity,
    command, joint states, last action and the 187-ray height scan; DC motors in the model)."""

    reset_events = ("reset_base", "reset_robot_joints")
    terminations = ("base_contact",)

    def __init__(self, cfg: EnvConfig, model: mujoco.MjModel, terrain: Terrain | None = None) -> None:
        super().__init__(cfg, model, terrain)
        assert isinstance(self.command_cfg, mdp.UniformVelocityCommandConfig)
        self.velocity_cfg = self.command_cfg
        if terrain is None:
            raise ValueError("anymal_rough walks on its terrain; build the model with it")
        self.scanner = HeightScanner(sensor_config(cfg, "height_scanner", HeightScanConfig), model)
        scan_term = cfg.observations["policy"].terms["height_scan"]
        self.scan_offset = scan_term.params.get("offset", 0.5)  # mdp.height_scan's default
        self.feet = ContactTracker(sensor_config(cfg, "feet_contact", ContactSensorConfig), model)
        self.thighs = ContactTracker(sensor_config(cfg, "thigh_contact", ContactSensorConfig), model)
        self.trunk = ContactTracker(sensor_config(cfg, "base_contact", ContactSensorConfig), model)
        self.heading_target = 0.0
        self.heading_env = False
        self.standing = False

    def pick_origin(self, rng: np.random.Generator) -> np.ndarray:
        # TerrainCurriculum with one env: a level up to the highest start level, in column 0 (its type).
        assert self.terrain is not None
        rows = self.terrain.origins.shape[0]
        top = (
            rows - 1
            if self.cfg.terrain_max_init_level is None
            else min(self.cfg.terrain_max_init_level, rows - 1)
        )
        return np.array(self.terrain.origins[int(rng.integers(0, top + 1)), 0], dtype=np.float64)

    def reset(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        base = self.event("reset_base", mdp.reset_root_state_uniform)
        reset_root_state_uniform(self.bodies[base.pop("entity")], d, rng, self.origin, **base)
        reset_joints_by_scale(
            self.robot, d, rng, **self.event("reset_robot_joints", mdp.reset_joints_by_scale)
        )
        for tracker in (self.feet, self.thighs, self.trunk):
            tracker.reset()

    def resample_command(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        cfg = self.velocity_cfg
        self.command = np.array(
            [uniform(rng, cfg.lin_vel_x), uniform(rng, cfg.lin_vel_y), uniform(rng, cfg.ang_vel_z)]
        )
        self.heading_target = uniform(rng, cfg.heading)
        self.heading_env = cfg.heading_command and rng.uniform() <= cfg.rel_heading_envs
        self.standing = rng.uniform() <= cfg.rel_standing_envs
        self.follow_command(d, rng)

    def follow_command(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        cfg = self.velocity_cfg
        if self.heading_env:  # heading control: the yaw rate that turns the base to its heading target
            forward = d.xmat[self.base.id].reshape(3, 3)[:, 0]
            heading = math.atan2(forward[1], forward[0])
            yaw_rate = cfg.heading_control_stiffness * wrap_to_pi(self.heading_target - heading)
            self.command[2] = np.clip(yaw_rate, *cfg.ang_vel_z)
        if self.standing:
            self.command[:] = 0.0

    def markers(self, d: mujoco.MjData) -> list[Marker]:
        forward = d.xmat[self.base.id].reshape(3, 3)[:, 0]
        yaw = math.atan2(forward[1], forward[0])  # the command's vx, vy are in the base's heading frame
        vx, vy = self.command[:2]
        commanded = np.array(
            [math.cos(yaw) * vx - math.sin(yaw) * vy, math.sin(yaw) * vx + math.cos(yaw) * vy]
        )
        return velocity_markers(self.base.pos(d), commanded, self.base.lin_vel_w(d))

    def base_velocities(self, d: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Linear and angular velocity of the base in its own frame."""
        return quat_apply_inverse(self.base.quat(d), self.base.lin_vel_w(d)), self.base.ang_vel_b(d)

    def observation_terms(self, d: mujoco.MjData) -> dict[str, np.ndarray]:
        linear, angular = self.base_velocities(d)
        hits = self.scanner.hit_heights(d, self.base)
        return {
            "base_lin_vel": linear,
            "base_ang_vel": angular,
            "projected_gravity": quat_apply_inverse(self.base.quat(d), np.array([0.0, 0.0, -1.0])),
            "velocity_commands": self.command,
            "joint_pos": self.robot.pos(d) - self.robot.default,
            "joint_vel": self.robot.vel(d),
            "actions": self.action,
            "height_scan": self.base.pos(d)[2] - hits - self.scan_offset,
        }

    def after_physics(self, d: mujoco.MjData) -> None:
        for tracker in (self.feet, self.thighs, self.trunk):
            tracker.update(d, self.step_dt)

    def reward_terms(self, d: mujoco.MjData) -> dict[str, float]:
        linear, angular = self.base_velocities(d)
        lin_std = self.reward_params("track_lin_vel_xy_exp")["std"]
        yaw_std = self.reward_params("track_ang_vel_z_exp")["std"]
        air = self.reward_params("feet_air_time")
        moving = np.linalg.norm(self.command[:2]) > 0.1
        steps = float(np.sum((self.feet.last_air_time - air["threshold"]) * self.feet.first_contact))
        thigh_threshold = self.reward_params("undesired_contacts")["threshold"]
        return {
            "track_lin_vel_xy_exp": math.exp(-np.sum((self.command[:2] - linear[:2]) ** 2) / lin_std**2),
            "track_ang_vel_z_exp": math.exp(-((self.command[2] - angular[2]) ** 2) / yaw_std**2),
            "lin_vel_z_l2": float(linear[2] ** 2),
            "ang_vel_xy_l2": float(np.sum(angular[:2] ** 2)),
            "dof_torques_l2": float(np.sum(d.actuator_force[self.robot_actuators] ** 2)),
            "dof_acc_l2": float(np.sum(d.qacc[self.robot.dof] ** 2)),
            "action_rate_l2": float(np.sum((self.action - self.prev_action) ** 2)),
            "feet_air_time": steps * moving,
            "undesired_contacts": float(np.sum(self.thighs.pressing(thigh_threshold))),
        }

    def terminated(self, d: mujoco.MjData) -> bool:
        threshold = self.cfg.terminations["base_contact"].params["threshold"]
        return bool(self.trunk.pressing(threshold).any())

    def step_metrics(self, d: mujoco.MjData) -> dict[str, float]:
        linear, angular = self.base_velocities(d)
        return {
            "vel_xy_error": float(np.linalg.norm(self.command[:2] - linear[:2])),
            "vel_yaw_error": float(abs(self.command[2] - angular[2])),
        }


DEPLOYS: dict[str, type[TaskDeploy]] = {
    "reach": Reach,
    "lift": Lift,
    "repose": Repose,
    "anymal_rough": AnymalRough,
}
"""The hand-built deployment of each registered task."""


def deploy_class(task: str) -> type[TaskDeploy]:
    if task not in DEPLOYS:
        raise ValueError(f"unknown task {task!r} for sim2sim; choose one of: {', '.join(DEPLOYS)}")
    return DEPLOYS[task]
