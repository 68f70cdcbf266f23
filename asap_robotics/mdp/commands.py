"""Commands: per-world goals that the policy observes and the rewards measure against.

Every command keeps a timer per world; when it runs out (or the world resets) the command draws a new
goal for that world. Subclasses only say how to draw one (``_resample``) and what to report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import torch

from asap_robotics import rotations as rot
from asap_robotics.config import CommandConfig
from asap_robotics.markers import Marker, frame_markers, goal_markers, velocity_markers

if TYPE_CHECKING:
    from asap_robotics.env_view import EnvView

__all__ = [
    "Command",
    "InHandReOrientationCommand",
    "InHandReOrientationCommandConfig",
    "UniformPoseCommand",
    "UniformPoseCommandConfig",
    "UniformVelocityCommand",
    "UniformVelocityCommandConfig",
]


def uniform(shape: tuple[int, ...], low: float, high: float, device: torch.device | str) -> torch.Tensor:
    return torch.rand(shape, device=device) * (high - low) + low


class Command:
    """Timer-driven resampling shared by all commands."""

    command: torch.Tensor
    """``(num_envs, dim)``: what the policy observes."""

    def __init__(self, cfg: CommandConfig, env: EnvView) -> None:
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

    def follow_state(self) -> None:
        """Recompute what the command derives from the current state (heading control's yaw rate). The step
        does it after its resets; the env calls it also where it starts episodes outside a step, once the
        new states' frames are computed (a command drawn at a reset saw the frames of the state it ended)."""

    def update_metrics(self) -> None:
        """Measure how far the state is from the goal (the env calls it after the physics, before resets)."""

    def markers(self, world: int, data: mujoco.MjData) -> list[Marker]:
        """What a video draws of this command in ``world``, whose state ``data`` holds (nothing here)."""
        return []


def pose_markers(
    goal: tuple[torch.Tensor, torch.Tensor], world: int, data: mujoco.MjData, body_id: int, box: float | None
) -> list[Marker]:
    """A pose goal (positions, quaternions of every world) and, thinner, the frame of the body that should
    reach it, so that a video shows the error."""
    goal_pos, goal_quat = (x[world].detach().cpu().numpy() for x in goal)
    body = frame_markers(data.xpos[body_id], data.xquat[body_id], length=0.07, width=0.003)
    return goal_markers(goal_pos, goal_quat, box_half_size=box) + body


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
    track_orientation: bool = True
    """Whether the task asks for the orientation too: measured (``orientation_error``) only then. Lift's
    command is a position; its quaternion stays the identity and no reward reads it."""

    def build(self, env: EnvView, name: str) -> UniformPoseCommand:
        return UniformPoseCommand(self, env)


class UniformPoseCommand(Command):
    """``command`` is (x, y, z, qw, qx, qy, qz) of the target in the base frame."""

    cfg: UniformPoseCommandConfig

    def __init__(self, cfg: UniformPoseCommandConfig, env: EnvView) -> None:
        super().__init__(cfg, env)
        self.entity = env.entities[cfg.entity]
        self.body_id = env.sim.body_id(cfg.body)
        self.command = torch.zeros(env.num_envs, 7, device=env.device)
        self.command[:, 3] = 1.0
        self.metrics = {"position_error": torch.zeros(env.num_envs, device=env.device)}
        if cfg.track_orientation:
            self.metrics["orientation_error"] = torch.zeros(env.num_envs, device=env.device)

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

    def markers(self, world: int, data: mujoco.MjData) -> list[Marker]:
        return pose_markers(self.target_pose_w(), world, data, self.body_id, box=None)

    def update_metrics(self) -> None:
        target_pos, target_quat = self.target_pose_w()
        pos = self.env.sim.xpos[:, self.body_id]
        quat = self.env.sim.xquat[:, self.body_id]
        self.metrics["position_error"] = (pos - target_pos).norm(dim=-1)
        if self.cfg.track_orientation:
            self.metrics["orientation_error"] = rot.quat_error_magnitude(quat, target_quat)


@dataclass
class InHandReOrientationCommandConfig(CommandConfig):
    """A goal orientation for a held object, redrawn when it is reached (Isaac Lab's
    ``InHandReOrientationCommand``): the goal position stays fixed, only the orientation changes."""

    entity: str = "object"
    """The object to turn."""
    position_offset: tuple[float, float, float] = (0.0, 0.0, -0.04)
    """Goal position relative to the object's default position (observed, not rewarded)."""
    orientation_success_threshold: float = 0.1
    """A goal counts as reached when the orientation error is below this (rad)."""
    update_goal_on_success: bool = True
    """Draw a new goal orientation as soon as one is reached."""
    marker_offset: tuple[float, float, float] = (-0.2, -0.06, 0.08)
    """Where videos show the goal, relative to the goal position (beside the hand, not inside it)."""
    marker_half_size: float = 0.03
    """Half the edge of the goal's box marker in videos (the object's)."""

    def build(self, env: EnvView, name: str) -> InHandReOrientationCommand:
        return InHandReOrientationCommand(self, env)


class InHandReOrientationCommand(Command):
    """``command`` is the goal (x, y, z relative to the env origin, qw, qx, qy, qz).

    Goal orientations are rot_x(u₁·π) ⊗ rot_y(u₂·π), u ~ U(−1, 1). ``metrics["consecutive_success"]``
    counts the goals reached in the current episode (the termination on 50 reads it).
    """

    cfg: InHandReOrientationCommandConfig

    def __init__(self, cfg: InHandReOrientationCommandConfig, env: EnvView) -> None:
        super().__init__(cfg, env)
        self.object = env.entities[cfg.entity]
        self.body_id = self.object.root_body_id
        self.command = torch.zeros(env.num_envs, 7, device=env.device)
        offset = torch.tensor(cfg.position_offset, device=env.device)
        self.command[:, :3] = self.object.default_root_pose[:, :3] + offset
        self.command[:, 3] = 1.0
        self._marker_offset = torch.tensor(cfg.marker_offset, device=env.device)
        self._x_axis = torch.tensor([1.0, 0.0, 0.0], device=env.device).expand(env.num_envs, 3)
        self._y_axis = torch.tensor([0.0, 1.0, 0.0], device=env.device).expand(env.num_envs, 3)
        self.reached = torch.zeros(env.num_envs, dtype=torch.bool, device=env.device)
        """Where the goal was reached in the last step (measured before the resets)."""
        self.metrics = {
            "orientation_error": torch.zeros(env.num_envs, device=env.device),
            "position_error": torch.zeros(env.num_envs, device=env.device),
            "consecutive_success": torch.zeros(env.num_envs, device=env.device),
        }

    def orientation_error(self) -> torch.Tensor:
        """(num_envs,) angle (rad) between the object's orientation and the goal's."""
        return rot.quat_error_magnitude(self.object.root_quat_w, self.command[:, 3:])

    def _resample(self, mask: torch.Tensor) -> None:
        u = torch.rand(self.env.num_envs, 2, device=self.env.device) * 2.0 - 1.0
        quat = rot.quat_mul(
            rot.quat_from_angle_axis(u[:, 0] * math.pi, self._x_axis),
            rot.quat_from_angle_axis(u[:, 1] * math.pi, self._y_axis),
        )
        self.command[:, 3:].copy_(torch.where(mask.unsqueeze(-1), quat, self.command[:, 3:]))

    def reset(self, mask: torch.Tensor) -> None:
        self.metrics["consecutive_success"].masked_fill_(mask, 0.0)
        self.reached.masked_fill_(mask, False)
        super().reset(mask)

    def update_metrics(self) -> None:
        error = self.orientation_error()
        self.reached.copy_(error < self.cfg.orientation_success_threshold)
        self.metrics["orientation_error"] = error
        goal_pos = self.command[:, :3] + self.object.origins
        self.metrics["position_error"] = (self.object.root_pos_w - goal_pos).norm(dim=-1)
        self.metrics["consecutive_success"] += self.reached.float()

    def step(self, dt: float) -> None:
        super().step(dt)
        if self.cfg.update_goal_on_success:
            # Worlds reset in this step already drew a goal, and their "reached" was cleared.
            self._resample(self.reached)

    def target_pose_w(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Where videos draw the goal: beside the hand at the marker offset, with the goal orientation."""
        return self.command[:, :3] + self.object.origins + self._marker_offset, self.command[:, 3:]

    def markers(self, world: int, data: mujoco.MjData) -> list[Marker]:
        return pose_markers(self.target_pose_w(), world, data, self.body_id, box=self.cfg.marker_half_size)


@dataclass
class UniformVelocityCommandConfig(CommandConfig):
    """A base velocity (vx, vy in the base frame, yaw rate) drawn uniformly, with optional heading control
    and a share of standing worlds (Isaac Lab's ``UniformVelocityCommand``)."""

    entity: str = "robot"
    """The floating-base entity that should move."""
    lin_vel_x: tuple[float, float] = (-1.0, 1.0)
    """Range of the forward velocity (m/s)."""
    lin_vel_y: tuple[float, float] = (-1.0, 1.0)
    """Range of the sideways velocity (m/s)."""
    ang_vel_z: tuple[float, float] = (-1.0, 1.0)
    """Range of the yaw rate (rad/s); with heading control, its clip."""
    heading: tuple[float, float] = (-math.pi, math.pi)
    """Range of the heading target (rad), for heading-controlled worlds."""
    heading_command: bool = True
    """Derive the yaw rate from a heading target instead of drawing it."""
    heading_control_stiffness: float = 0.5
    """yaw rate = clip(stiffness · wrap(heading target − heading), ang_vel_z)."""
    rel_heading_envs: float = 1.0
    """Share of worlds under heading control."""
    rel_standing_envs: float = 0.02
    """Share of worlds commanded to stand still."""

    def build(self, env: EnvView, name: str) -> UniformVelocityCommand:
        return UniformVelocityCommand(self, env)


class UniformVelocityCommand(Command):
    """``command`` is (vx, vy, yaw rate); vx, vy are in the base's frame."""

    cfg: UniformVelocityCommandConfig

    def __init__(self, cfg: UniformVelocityCommandConfig, env: EnvView) -> None:
        super().__init__(cfg, env)
        self.entity = env.entities[cfg.entity]
        n = env.num_envs
        self.command = torch.zeros(n, 3, device=env.device)
        self.heading_target = torch.zeros(n, device=env.device)
        self.is_heading_env = torch.zeros(n, dtype=torch.bool, device=env.device)
        self.is_standing_env = torch.zeros_like(self.is_heading_env)
        ranges = torch.tensor([cfg.lin_vel_x, cfg.lin_vel_y, cfg.ang_vel_z, cfg.heading], device=env.device)
        self._low, self._span = ranges[:, 0], ranges[:, 1] - ranges[:, 0]
        self.metrics = {
            "error_vel_xy": torch.zeros(n, device=env.device),
            "error_vel_yaw": torch.zeros(n, device=env.device),
        }

    def _resample(self, mask: torch.Tensor) -> None:
        n = self.env.num_envs
        sample = torch.rand(n, 4, device=self.env.device) * self._span + self._low
        draws = torch.rand(n, 2, device=self.env.device)
        m = mask.unsqueeze(-1)
        self.command.copy_(torch.where(m, sample[:, :3], self.command))
        self.heading_target.copy_(torch.where(mask, sample[:, 3], self.heading_target))
        self.is_heading_env.copy_(
            torch.where(
                mask,
                self.cfg.heading_command & (draws[:, 0] <= self.cfg.rel_heading_envs),
                self.is_heading_env,
            )
        )
        self.is_standing_env.copy_(
            torch.where(mask, draws[:, 1] <= self.cfg.rel_standing_envs, self.is_standing_env)
        )
        # The yaw rate and the standing worlds' zeros follow in follow_state, which the step and the env's
        # episode starts call once the new states' frames are computed.

    def follow_state(self) -> None:
        """Heading control and standing worlds (Isaac Lab's ``_update_command``), every step."""
        if self.cfg.heading_command:
            heading = rot.heading(self.entity.root_quat_w)
            low, high = self.cfg.ang_vel_z
            yaw_rate = (
                self.cfg.heading_control_stiffness * rot.wrap_to_pi(self.heading_target - heading)
            ).clamp(low, high)
            self.command[:, 2].copy_(torch.where(self.is_heading_env, yaw_rate, self.command[:, 2]))
        self.command.masked_fill_(self.is_standing_env.unsqueeze(-1), 0.0)

    def step(self, dt: float) -> None:
        super().step(dt)
        self.follow_state()

    def update_metrics(self) -> None:
        velocity_b = rot.quat_apply_inverse(self.entity.root_quat_w, self.entity.root_lin_vel_w)
        self.metrics["error_vel_xy"] = (self.command[:, :2] - velocity_b[:, :2]).norm(dim=-1)
        self.metrics["error_vel_yaw"] = (self.command[:, 2] - self.entity.root_ang_vel_b[:, 2]).abs()

    def markers(self, world: int, data: mujoco.MjData) -> list[Marker]:
        """The commanded planar velocity (green; vx, vy turned by the base's heading) and the base's own
        (blue), as arrows above the robot."""
        planar = torch.zeros(3, device=self.env.device)
        planar[:2] = self.command[world, :2]
        heading = rot.yaw_quat(self.entity.root_quat_w[world : world + 1])
        commanded = rot.quat_apply(heading, planar.unsqueeze(0))[0].detach().cpu().numpy()
        actual = self.entity.root_lin_vel_w[world].detach().cpu().numpy()
        return velocity_markers(data.xpos[self.entity.root_body_id], commanded, actual)
