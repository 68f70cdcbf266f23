"""Observation terms: ``func(env, **params) -> (num_envs, dim)``."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from asap_robotics import rotations as rot
from asap_robotics.sensors import HeightScan

if TYPE_CHECKING:
    from asap_robotics.env_view import EnvView

__all__ = [
    "base_ang_vel",
    "base_lin_vel",
    "entity_position_in_root_frame",
    "generated_commands",
    "goal_quat_diff",
    "height_scan",
    "joint_pos_limit_normalized",
    "joint_pos_rel",
    "joint_vel_rel",
    "last_action",
    "projected_gravity",
    "root_ang_vel_w",
    "root_lin_vel_w",
    "root_pos_env",
    "root_quat_w",
]


def joint_pos_rel(env: EnvView, entity: str = "robot") -> torch.Tensor:
    """Joint positions relative to the default pose."""
    e = env.entities[entity]
    return e.joint_pos - e.default_joint_pos


def joint_pos_limit_normalized(env: EnvView, entity: str = "robot") -> torch.Tensor:
    """Joint positions mapped to [−1, 1] across each joint's soft limits."""
    e = env.entities[entity]
    low, high = e.soft_joint_limits[:, 0], e.soft_joint_limits[:, 1]
    return 2.0 * (e.joint_pos - low) / (high - low) - 1.0


def joint_vel_rel(env: EnvView, entity: str = "robot") -> torch.Tensor:
    """Joint velocities relative to the default velocities."""
    e = env.entities[entity]
    return e.joint_vel - e.default_joint_vel


def last_action(env: EnvView) -> torch.Tensor:
    """The raw policy output of the previous step."""
    return env.action


def generated_commands(env: EnvView, command: str) -> torch.Tensor:
    """The current goal of a command term."""
    return env.commands[command].command


def entity_position_in_root_frame(env: EnvView, entity: str = "object", frame: str = "robot") -> torch.Tensor:
    """Position of ``entity``'s root body in the root frame of the entity ``frame`` (Isaac Lab's
    ``object_position_in_robot_root_frame``)."""
    base = env.entities[frame]
    position, _ = rot.subtract_frame_transforms(
        base.root_pos_w, base.root_quat_w, env.entities[entity].root_pos_w
    )
    return position


def root_pos_env(env: EnvView, entity: str = "object") -> torch.Tensor:
    """Root position relative to the env's origin."""
    return env.entities[entity].root_pos_env


def root_quat_w(env: EnvView, entity: str = "object") -> torch.Tensor:
    """Root orientation in the world (w, x, y, z)."""
    return env.entities[entity].root_quat_w


def root_lin_vel_w(env: EnvView, entity: str = "object") -> torch.Tensor:
    """Linear velocity of a floating root, world frame."""
    return env.entities[entity].root_lin_vel_w


def root_ang_vel_w(env: EnvView, entity: str = "object") -> torch.Tensor:
    """Angular velocity of a floating root, world frame."""
    return env.entities[entity].root_ang_vel_w


def goal_quat_diff(env: EnvView, command: str, entity: str = "object") -> torch.Tensor:
    """q_entity ⊗ conj(q_goal): the rotation still to undo (Isaac Lab's ``goal_quat_diff``)."""
    goal = env.commands[command].command[:, 3:7]
    return rot.quat_mul(env.entities[entity].root_quat_w, rot.quat_conjugate(goal))


def base_lin_vel(env: EnvView, entity: str = "robot") -> torch.Tensor:
    """Linear velocity of a floating base in its own frame."""
    e = env.entities[entity]
    return rot.quat_apply_inverse(e.root_quat_w, e.root_lin_vel_w)


def base_ang_vel(env: EnvView, entity: str = "robot") -> torch.Tensor:
    """Angular velocity of a floating base in its own frame."""
    return env.entities[entity].root_ang_vel_b


def projected_gravity(env: EnvView, entity: str = "robot") -> torch.Tensor:
    """The unit gravity direction in the base's frame: (0, 0, −1) when upright."""
    return env.entities[entity].projected_gravity_b


def height_scan(env: EnvView, sensor: str = "height_scanner", offset: float = 0.5) -> torch.Tensor:
    """Base height above each ray's hit, minus ``offset`` (Isaac Lab's ``height_scan``; clip it ±1)."""
    scan = env.sensor(sensor, HeightScan)
    return scan.pos_w[:, 2:3] - scan.hit_z - offset
