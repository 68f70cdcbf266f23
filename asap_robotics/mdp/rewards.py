"""Reward terms: ``func(env, **params) -> (num_envs,)``; the env multiplies by weight and dt."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from asap_robotics import rotations as rot
from asap_robotics.sensors import ContactSensor

if TYPE_CHECKING:
    from asap_robotics.env_view import EnvView

__all__ = [
    "action_l2",
    "action_rate_l2",
    "ang_vel_xy_l2",
    "feet_air_time",
    "joint_acc_l2",
    "joint_torques_l2",
    "joint_vel_l2",
    "lin_vel_z_l2",
    "object_ee_distance",
    "object_goal_distance",
    "object_is_lifted",
    "orientation_command_error",
    "position_command_error",
    "position_command_error_tanh",
    "success_bonus",
    "track_ang_vel_z_exp",
    "track_lin_vel_xy_exp",
    "track_orientation_inv_l2",
    "undesired_contacts",
]


def position_command_error(env: EnvView, command: str) -> torch.Tensor:
    """Distance (m) between the commanded body and its target position."""
    cmd = env.commands[command]
    return (env.sim.xpos[:, cmd.body_id] - cmd.target_pos_w()).norm(dim=-1)


def position_command_error_tanh(env: EnvView, command: str, std: float) -> torch.Tensor:
    """1 − tanh(distance / std): dense near the target, flat far from it."""
    return 1.0 - torch.tanh(position_command_error(env, command) / std)


def orientation_command_error(env: EnvView, command: str) -> torch.Tensor:
    """Rotation angle (rad) between the commanded body and its target orientation."""
    cmd = env.commands[command]
    return rot.quat_error_magnitude(env.sim.xquat[:, cmd.body_id], cmd.target_quat_w())


def action_l2(env: EnvView) -> torch.Tensor:
    """Σ a² over action dimensions."""
    return env.action.square().sum(-1)


def action_rate_l2(env: EnvView) -> torch.Tensor:
    """Σ (a_t − a_{t−1})² over action dimensions."""
    return (env.action - env.prev_action).square().sum(-1)


def joint_vel_l2(env: EnvView, entity: str = "robot") -> torch.Tensor:
    """Σ q̇² over the entity's joints."""
    return env.entities[entity].joint_vel.square().sum(-1)


def object_ee_distance(env: EnvView, std: float, ee_body: str, object: str = "object") -> torch.Tensor:
    """1 − tanh(‖object − end effector‖ / std): reaching for the object."""
    distance = (env.entities[object].root_pos_w - env.sim.xpos[:, env.sim.body_id(ee_body)]).norm(dim=-1)
    return 1.0 - torch.tanh(distance / std)


def object_is_lifted(env: EnvView, minimal_height: float, object: str = "object") -> torch.Tensor:
    """1 where the object's root is above ``minimal_height`` (world z), else 0."""
    return (env.entities[object].root_pos_w[:, 2] > minimal_height).float()


def object_goal_distance(
    env: EnvView, std: float, minimal_height: float, command: str, object: str = "object"
) -> torch.Tensor:
    """(object lifted) · (1 − tanh(‖object − commanded position‖ / std)): carrying it to the goal."""
    cmd = env.commands[command]
    distance = (env.entities[object].root_pos_w - cmd.target_pos_w()).norm(dim=-1)
    return object_is_lifted(env, minimal_height, object) * (1.0 - torch.tanh(distance / std))


def track_orientation_inv_l2(env: EnvView, command: str, rot_eps: float = 0.1) -> torch.Tensor:
    """1 / (dθ + ε), dθ the angle (rad) between the commanded object's orientation and the goal's."""
    return 1.0 / (env.commands[command].orientation_error() + rot_eps)


def success_bonus(env: EnvView, command: str) -> torch.Tensor:
    """1 where the object's orientation is within the command's success threshold of the goal."""
    cmd = env.commands[command]
    return (cmd.orientation_error() <= cmd.cfg.orientation_success_threshold).float()


def _base_velocities(env: EnvView, entity: str) -> tuple[torch.Tensor, torch.Tensor]:
    e = env.entities[entity]
    return rot.quat_apply_inverse(e.root_quat_w, e.root_lin_vel_w), e.root_ang_vel_b


def track_lin_vel_xy_exp(env: EnvView, std: float, command: str, entity: str = "robot") -> torch.Tensor:
    """exp(−‖v_cmd,xy − v_base,xy‖² / std²), velocities in the base frame."""
    linear, _ = _base_velocities(env, entity)
    error = (env.commands[command].command[:, :2] - linear[:, :2]).square().sum(-1)
    return torch.exp(-error / std**2)


def track_ang_vel_z_exp(env: EnvView, std: float, command: str, entity: str = "robot") -> torch.Tensor:
    """exp(−(ω_cmd,z − ω_base,z)² / std²)."""
    _, angular = _base_velocities(env, entity)
    error = (env.commands[command].command[:, 2] - angular[:, 2]).square()
    return torch.exp(-error / std**2)


def lin_vel_z_l2(env: EnvView, entity: str = "robot") -> torch.Tensor:
    """Vertical base velocity squared (base frame)."""
    linear, _ = _base_velocities(env, entity)
    return linear[:, 2].square()


def ang_vel_xy_l2(env: EnvView, entity: str = "robot") -> torch.Tensor:
    """Roll and pitch rates squared (base frame)."""
    _, angular = _base_velocities(env, entity)
    return angular[:, :2].square().sum(-1)


def joint_torques_l2(env: EnvView, entity: str = "robot") -> torch.Tensor:
    """Σ τ² of the entity's actuators."""
    return env.entities[entity].actuator_force.square().sum(-1)


def joint_acc_l2(env: EnvView, entity: str = "robot") -> torch.Tensor:
    """Σ q̈² of the entity's joints (the accelerations of the last physics substep)."""
    return env.entities[entity].joint_acc.square().sum(-1)


def feet_air_time(env: EnvView, sensor: str, command: str, threshold: float) -> torch.Tensor:
    """Σ over feet of (air time − ``threshold``) at each touchdown, zero for near-zero commands (Isaac Lab's
    ``feet_air_time``): long steps are rewarded, shuffling is penalized."""
    contacts = env.sensor(sensor, ContactSensor)
    reward = ((contacts.last_air_time - threshold) * contacts.first_contact).sum(-1)
    return reward * (env.commands[command].command[:, :2].norm(dim=-1) > 0.1)


def undesired_contacts(env: EnvView, sensor: str, threshold: float) -> torch.Tensor:
    """Number of the sensor's bodies pressing on something with more than ``threshold`` N."""
    return (env.sensor(sensor, ContactSensor).force.norm(dim=-1) > threshold).sum(-1).float()
