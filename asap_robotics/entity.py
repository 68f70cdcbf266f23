"""A named part of the scene (a robot, a cube) as index sets into the simulation's state tensors."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import mujoco
import torch

from asap_robotics import rotations as rot
from asap_robotics.sim import Simulation

if TYPE_CHECKING:
    from robots.urdf import RobotInfo


@dataclass
class EntityConfig:
    """A named part of the scene: an articulated robot or a free object."""

    joints: tuple[str, ...] = ()
    """Hinge/slide joints of the entity, in the order observations and actions use."""
    default_joint_pos: dict[str, float] = field(default_factory=dict)
    """Reset pose of those joints (missing joints default to 0)."""
    root_body: str | None = None
    """The body whose pose is the entity's root pose (the base of a robot, the object itself)."""
    free_joint: str | None = None
    """Name of the free joint of a floating entity; ``None`` for a fixed base."""
    default_root_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Reset position of a floating root, in the world."""
    default_root_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    """Reset orientation of a floating root, in the world."""
    soft_joint_limit_factor: float = 1.0
    """Fraction of each joint's range, about its middle, that resets and actions may use."""

    @classmethod
    def of_robot(cls, info: RobotInfo, **overrides: Any) -> EntityConfig:
        """A robot's entity from its :class:`robots.RobotInfo`: its actuated joints and default pose, its
        base body and, for a floating base, its free joint and start pose; ``overrides`` replace fields."""
        fields: dict[str, Any] = {
            "joints": info.joint_names,
            "default_joint_pos": info.default_joint_pos,
            "root_body": info.base_body,
        }
        if info.floating_base:
            fields.update(
                free_joint=info.free_joint,
                default_root_pos=info.default_base_pos,
                default_root_quat=info.default_base_quat,
            )
        return cls(**{**fields, **overrides})

    @classmethod
    def free_body(cls, body: str, free_joint: str, position: tuple[float, float, float]) -> EntityConfig:
        """A free object (a cube): its body, its free joint and its start, relative to the env origin."""
        return cls(root_body=body, free_joint=free_joint, default_root_pos=position)


class Entity:
    """Joint, actuator and body indices of one entity, with its default state.

    Reads return fresh tensors gathered from the simulation's views; writes go through the ``write_*``
    methods, which touch only the worlds where a mask is true.
    """

    def __init__(
        self, name: str, cfg: EntityConfig, sim: Simulation, origins: torch.Tensor | None = None
    ) -> None:
        """Resolve the entity's names to indices.

        ``origins`` is the env's ``(num_worlds, 3)`` world position of each env's origin (terrain tiles
        differ per world; zeros elsewhere): a floating root's default pose is relative to it.
        """
        m = sim.mj_model
        self.name = name
        self.cfg = cfg
        self.sim = sim
        device = sim.device
        n = sim.num_worlds

        joint_ids = [sim.joint_id(j) for j in cfg.joints]
        self.joint_names = tuple(cfg.joints)
        self.num_joints = len(joint_ids)
        self.qpos_ids = torch.tensor([m.jnt_qposadr[j] for j in joint_ids], dtype=torch.long, device=device)
        self.dof_ids = torch.tensor([m.jnt_dofadr[j] for j in joint_ids], dtype=torch.long, device=device)

        # The actuator driving each joint, where there is one (actuators with a joint transmission).
        joint_to_actuator = {
            int(m.actuator_trnid[a, 0]): a
            for a in range(m.nu)
            if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
        }
        self.actuated = [j for j in joint_ids if j in joint_to_actuator]
        self.actuator_ids = torch.tensor(
            [joint_to_actuator[j] for j in self.actuated], dtype=torch.long, device=device
        )
        # Position of each actuated joint within this entity's joint list.
        self.actuated_joint_index = torch.tensor(
            [joint_ids.index(j) for j in self.actuated], dtype=torch.long, device=device
        )

        unknown = set(cfg.default_joint_pos) - set(cfg.joints)
        if unknown:
            raise ValueError(
                f"default_joint_pos of {name!r} names joints it does not have: {sorted(unknown)}"
            )
        default = torch.tensor([cfg.default_joint_pos.get(j, 0.0) for j in cfg.joints], device=device)
        # Per world, so that randomization of the default pose stays possible.
        self.default_joint_pos = default.expand(n, -1).clone()
        self.default_joint_vel = torch.zeros(n, self.num_joints, device=device)

        ranges = torch.tensor(m.jnt_range[joint_ids], dtype=torch.float32, device=device).reshape(-1, 2)
        limited = torch.tensor(m.jnt_limited[joint_ids], dtype=torch.bool, device=device)
        mid = ranges.mean(-1)
        half = 0.5 * (ranges[:, 1] - ranges[:, 0]) * cfg.soft_joint_limit_factor
        inf = torch.full_like(mid, float("inf"))
        self.soft_joint_limits = torch.stack(
            (torch.where(limited, mid - half, -inf), torch.where(limited, mid + half, inf)), dim=-1
        )

        self.root_body_id = sim.body_id(cfg.root_body) if cfg.root_body else 0
        self.free_qpos_adr: int | None = None
        self.free_dof_adr: int | None = None
        if cfg.free_joint is not None:
            jid = sim.joint_id(cfg.free_joint)
            if m.jnt_type[jid] != mujoco.mjtJoint.mjJNT_FREE:
                raise ValueError(f"joint {cfg.free_joint!r} of {name!r} is not a free joint")
            self.free_qpos_adr = int(m.jnt_qposadr[jid])
            self.free_dof_adr = int(m.jnt_dofadr[jid])
        self.default_root_pose = (
            torch.tensor((*cfg.default_root_pos, *cfg.default_root_quat), dtype=torch.float32, device=device)
            .expand(n, -1)
            .clone()
        )
        """(num_worlds, 7) reset pose of a floating root, position relative to the env's origin."""
        self.origins = torch.zeros(n, 3, device=device) if origins is None else origins

    # Reads ------------------------------------------------------------------------------------------

    @property
    def joint_pos(self) -> torch.Tensor:
        return self.sim.qpos[:, self.qpos_ids]

    @property
    def joint_vel(self) -> torch.Tensor:
        return self.sim.qvel[:, self.dof_ids]

    @property
    def joint_acc(self) -> torch.Tensor:
        return self.sim.qacc[:, self.dof_ids]

    @property
    def actuator_force(self) -> torch.Tensor:
        return self.sim.actuator_force[:, self.actuator_ids]

    @property
    def root_pos_w(self) -> torch.Tensor:
        return self.sim.xpos[:, self.root_body_id]

    @property
    def root_quat_w(self) -> torch.Tensor:
        return self.sim.xquat[:, self.root_body_id]

    @property
    def free_joint_qpos(self) -> torch.Tensor:
        """(num_worlds, 7) view of a floating root's pose in ``qpos``: position, quaternion wxyz."""
        if self.free_qpos_adr is None:
            raise ValueError(f"entity {self.name!r} has no floating root (its config's free_joint is None)")
        return self.sim.qpos[:, self.free_qpos_adr : self.free_qpos_adr + 7]

    @property
    def free_joint_qvel(self) -> torch.Tensor:
        """(num_worlds, 6) view of a floating root's velocity in ``qvel``: linear (world), angular (body)."""
        if self.free_dof_adr is None:
            raise ValueError(f"entity {self.name!r} has no floating root (its config's free_joint is None)")
        return self.sim.qvel[:, self.free_dof_adr : self.free_dof_adr + 6]

    @property
    def root_lin_vel_w(self) -> torch.Tensor:
        """World-frame linear velocity of a floating root (MuJoCo's free-joint qvel[0:3])."""
        return self.free_joint_qvel[:, :3]

    @property
    def root_ang_vel_b(self) -> torch.Tensor:
        """Body-frame angular velocity of a floating root (MuJoCo's free-joint qvel[3:6])."""
        return self.free_joint_qvel[:, 3:]

    @property
    def root_ang_vel_w(self) -> torch.Tensor:
        """World-frame angular velocity of a floating root."""
        return rot.quat_apply(self.root_quat_w, self.root_ang_vel_b)

    @property
    def projected_gravity_b(self) -> torch.Tensor:
        """The unit gravity direction (world −z) in the root body's frame."""
        down = torch.zeros_like(self.root_pos_w)
        down[:, 2] = -1.0
        return rot.quat_apply_inverse(self.root_quat_w, down)

    @property
    def root_pos_env(self) -> torch.Tensor:
        """Root position relative to the env's origin."""
        return self.root_pos_w - self.origins

    def default_root_pose_w(self) -> torch.Tensor:
        """(num_worlds, 7) the reset pose of a floating root in the world (default pose + env origin)."""
        return torch.cat(
            (self.default_root_pose[:, :3] + self.origins, self.default_root_pose[:, 3:]), dim=-1
        )

    def body_pos_w(self, body_id: int) -> torch.Tensor:
        return self.sim.xpos[:, body_id]

    def body_quat_w(self, body_id: int) -> torch.Tensor:
        return self.sim.xquat[:, body_id]

    # Writes (masked) --------------------------------------------------------------------------------

    def write_joint_state(self, mask: torch.Tensor, pos: torch.Tensor, vel: torch.Tensor) -> None:
        m = mask.unsqueeze(-1)
        self.sim.qpos[:, self.qpos_ids] = torch.where(m, pos, self.sim.qpos[:, self.qpos_ids])
        self.sim.qvel[:, self.dof_ids] = torch.where(m, vel, self.sim.qvel[:, self.dof_ids])

    def write_root_state(
        self, mask: torch.Tensor, pose: torch.Tensor, vel: torch.Tensor | None = None
    ) -> None:
        """Set a floating root's pose (pos, quat wxyz) and velocity (lin world, ang body) where ``mask``."""
        m = mask.unsqueeze(-1)
        q = self.free_joint_qpos
        q.copy_(torch.where(m, pose, q))
        if vel is not None:
            v = self.free_joint_qvel
            v.copy_(torch.where(m, vel, v))

    def write_joint_targets(self, mask: torch.Tensor, targets: torch.Tensor) -> None:
        """Set the position-actuator targets of the actuated joints (``targets`` over all joints)."""
        current = self.sim.ctrl[:, self.actuator_ids]
        chosen = targets[:, self.actuated_joint_index]
        self.sim.ctrl[:, self.actuator_ids] = torch.where(mask.unsqueeze(-1), chosen, current)

    def reset(self, mask: torch.Tensor) -> None:
        """Default joint state, root pose and actuator targets for the worlds in ``mask``."""
        self.write_joint_state(mask, self.default_joint_pos, self.default_joint_vel)
        if self.free_qpos_adr is not None:
            self.write_root_state(
                mask, self.default_root_pose_w(), torch.zeros_like(self.default_root_pose[:, :6])
            )
        if len(self.actuated):
            self.write_joint_targets(mask, self.default_joint_pos)
