"""Commands: per-world goals that the policy observes and the rewards measure against.

Every command keeps a timer per world; when it runs out (or the world resets) the command draws a new
goal for that world. Subclasses only say how to draw one (``_resample``) and what to report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from asap_robotics import rotations as rot
from asap_robotics.config import CommandConfig

if TYPE_CHECKING:
    from asap_robotics.env import Env

__all__ = ["Command", "UniformPoseCommand", "UniformPoseCommandConfig"]


def uniform(shape: tuple[int, ...], low: float, high: float, device: torch.device | str) -> torch.Tensor:
    return torch.rand(shape, device=device) * (high - low) + low


class Command:
    """Timer-driven resampling shared by all commands."""

    command: torch.Tensor
    """``(num_envs, dim)``: what the policy observes."""

    def __init__(self, cfg: CommandConfig, env: Env) -> None:
        self.cfg = cfg
        self.env = env
        self.time_left = torch.zeros(env.num_envs, device=env.device)
        self.metrics: dict[str, torch.Tensor] = {}

    def reset(self, mask: torch.Tensor) -> None:
        self._resample_where(mask)

    def step(self, dt: float) -> None:
        self.time_left -= dt
        self._resample_where(self.time_left <= 0.0)

    def _resample_where(self, mask: torch.Tensor) -> None:
        low, high = self.cfg.resampling_time_range
        fresh = uniform((self.env.num_envs,), low, high, self.env.device) if math.isfinite(high) else high
        # In place: state carried across steps must keep its memory for the captured step graph.
        self.time_left.copy_(torch.where(mask, fresh, self.time_left))
        self._resample(mask)

    def _resample(self, mask: torch.Tensor) -> None:
        raise NotImplementedError

    def update_metrics(self) -> None:
        """Measure how far the state is from the goal (the env calls it after the physics, before resets)."""


@dataclass
class UniformPoseCommandConfig(CommandConfig):
    """A body's target pose, drawn uniformly in the entity's base frame (Isaac Lab's UniformPoseCommand)."""

    entity: str = "robot"
    """The entity whose root frame the pose is expressed in."""
    body: str = ""
    """The body that should reach the pose."""
    pos_x: tuple[float, float] = (0.0, 0.0)
    """Range of the target x in the base frame (m)."""
    pos_y: tuple[float, float] = (0.0, 0.0)
    """Range of the target y in the base frame (m)."""
    pos_z: tuple[float, float] = (0.0, 0.0)
    """Range of the target z in the base frame (m)."""
    roll: tuple[float, float] = (0.0, 0.0)
    """Range of the target roll (rad)."""
    pitch: tuple[float, float] = (0.0, 0.0)
    """Range of the target pitch (rad)."""
    yaw: tuple[float, float] = (0.0, 0.0)
    """Range of the target yaw (rad)."""

    def build(self, env: Env, name: str) -> UniformPoseCommand:
        return UniformPoseCommand(self, env)


class UniformPoseCommand(Command):
    """``command`` is (x, y, z, qw, qx, qy, qz) of the target in the base frame."""

    cfg: UniformPoseCommandConfig

    def __init__(self, cfg: UniformPoseCommandConfig, env: Env) -> None:
        super().__init__(cfg, env)
        self.entity = env.entities[cfg.entity]
        self.body_id = env.sim.body_id(cfg.body)
        self.command = torch.zeros(env.num_envs, 7, device=env.device)
        self.command[:, 3] = 1.0
        self.metrics = {
            "position_error": torch.zeros(env.num_envs, device=env.device),
            "orientation_error": torch.zeros(env.num_envs, device=env.device),
        }

        ranges = torch.tensor(
            [cfg.pos_x, cfg.pos_y, cfg.pos_z, cfg.roll, cfg.pitch, cfg.yaw], device=env.device
        )
        self._low, self._span = ranges[:, 0], ranges[:, 1] - ranges[:, 0]

    def _resample(self, mask: torch.Tensor) -> None:
        # One draw for the six ranges of every world: the step runs this for all worlds, every step.
        sample = torch.rand(self.env.num_envs, 6, device=self.env.device) * self._span + self._low
        quat = rot.quat_from_euler_xyz(*sample[:, 3:].unbind(-1))
        fresh = torch.cat((sample[:, :3], quat), dim=-1)
        self.command.copy_(torch.where(mask.unsqueeze(-1), fresh, self.command))

    def target_pose_w(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Target position and orientation in the world."""
        pos, quat = rot.combine_frame_transforms(
            self.entity.root_pos_w, self.entity.root_quat_w, self.command[:, :3], self.command[:, 3:]
        )
        return pos, quat  # type: ignore[return-value]

    def target_pos_w(self) -> torch.Tensor:
        """(num_envs, 3) target position in the world, for terms that need no orientation."""
        pos, _ = rot.combine_frame_transforms(
            self.entity.root_pos_w, self.entity.root_quat_w, self.command[:, :3]
        )
        return pos

    def target_quat_w(self) -> torch.Tensor:
        """(num_envs, 4) target orientation in the world."""
        return rot.quat_mul(self.entity.root_quat_w, self.command[:, 3:])

    def update_metrics(self) -> None:
        target_pos, target_quat = self.target_pose_w()
        pos = self.env.sim.xpos[:, self.body_id]
        quat = self.env.sim.xquat[:, self.body_id]
        self.metrics["position_error"] = (pos - target_pos).norm(dim=-1)
        self.metrics["orientation_error"] = rot.quat_error_magnitude(quat, target_quat)
