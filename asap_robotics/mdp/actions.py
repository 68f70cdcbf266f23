"""Action terms: each turns its slice of the policy output into actuator targets.

Every term follows :class:`ActionTerm`: ``process`` once per env step (raw action -> targets, with any
state the term keeps, such as a filter), ``apply`` right before the physics (targets -> ``ctrl``), and
``reset`` when worlds start a new episode. State is updated in place, so that the step can be replayed
from a recorded CUDA graph.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from asap_robotics.config import ActionConfig

if TYPE_CHECKING:
    from asap_robotics.entity import Entity
    from asap_robotics.env_view import EnvView

__all__ = [
    "ActionTerm",
    "BinaryJointPositionAction",
    "BinaryJointPositionActionConfig",
    "EMAJointPositionToLimitsAction",
    "EMAJointPositionToLimitsActionConfig",
    "JointPositionAction",
    "JointPositionActionConfig",
]


class ActionTerm:
    """Base of action terms: ``dim`` inputs of the policy's action vector drive some of an entity's joints.

    Subclasses set ``processed`` (the targets, one column per driven joint) in ``process`` and may keep
    state; the base writes ``processed`` to the driven joints' position actuators in ``apply``.
    """

    dim: int
    """Number of policy outputs the term reads."""
    processed: torch.Tensor
    """(num_envs, num driven joints) the targets of the last ``process``."""

    def __init__(self, cfg: ActionConfig, env: EnvView, joints: tuple[str, ...]) -> None:
        """Resolve the driven ``joints`` (empty: every actuated joint of the entity) to actuators, once."""
        self.cfg = cfg
        self.env = env
        self.entity: Entity = env.entities[cfg.entity]
        entity = self.entity
        names = joints or tuple(entity.joint_names[int(i)] for i in entity.actuated_joint_index)
        missing = [j for j in names if j not in entity.joint_names]
        if missing:
            raise ValueError(
                f"entity {cfg.entity!r} has no joints {missing}; it has {list(entity.joint_names)}"
            )
        index = [entity.joint_names.index(j) for j in names]
        actuated = entity.actuated_joint_index.tolist()
        unactuated = [names[i] for i, j in enumerate(index) if j not in actuated]
        if unactuated:
            raise ValueError(f"joints {unactuated} of {cfg.entity!r} have no actuator")
        self.joint_names = names
        self.joint_index = torch.tensor(index, dtype=torch.long, device=env.device)
        """Position of each driven joint in the entity's joint list."""
        self.actuator_ids = entity.actuator_ids[[actuated.index(j) for j in index]]
        self.processed = torch.zeros(env.num_envs, len(names), device=env.device)

    def process(self, action: torch.Tensor) -> None:
        """Turn the raw ``(num_envs, dim)`` action into ``processed`` targets (once per env step)."""
        raise NotImplementedError

    def apply(self) -> None:
        """Write the targets to the position actuators (before the physics substeps)."""
        self.env.sim.ctrl[:, self.actuator_ids] = self.processed

    def reset(self, mask: torch.Tensor) -> None:
        """Clear the term's state in the worlds where ``mask`` (stateless terms keep nothing)."""


@dataclass
class JointPositionActionConfig(ActionConfig):
    """Joint position targets ``offset + scale · a`` for position actuators (not clipped, as in Isaac Lab)."""

    joints: tuple[str, ...] = ()
    """Driven joints, in the order of the action vector; empty means every actuated joint of the entity."""
    scale: float = 1.0
    """Multiplier on the raw action."""
    use_default_offset: bool = True
    """Add the entity's default joint position, so that a zero action holds the default pose."""

    def build(self, env: EnvView, name: str) -> JointPositionAction:
        return JointPositionAction(self, env)


class JointPositionAction(ActionTerm):
    cfg: JointPositionActionConfig

    def __init__(self, cfg: JointPositionActionConfig, env: EnvView) -> None:
        super().__init__(cfg, env, cfg.joints)
        self.dim = len(self.joint_names)

    def process(self, action: torch.Tensor) -> None:
        target = action * self.cfg.scale
        if self.cfg.use_default_offset:
            target = target + self.entity.default_joint_pos[:, self.joint_index]
        self.processed.copy_(target)


@dataclass
class BinaryJointPositionActionConfig(ActionConfig):
    """One input switching joints between two positions: ``a < 0`` closes, otherwise opens (a gripper)."""

    joints: tuple[str, ...] = ()
    """Driven joints (e.g. both fingers of a gripper)."""
    open_position: float = 0.04
    """Target of every driven joint while open (Franka fingers: 0.04 m)."""
    close_position: float = 0.0
    """Target of every driven joint while closed."""

    def build(self, env: EnvView, name: str) -> BinaryJointPositionAction:
        return BinaryJointPositionAction(self, env)


class BinaryJointPositionAction(ActionTerm):
    """Isaac Lab's ``BinaryJointPositionAction``: the sign of one policy output picks the target."""

    cfg: BinaryJointPositionActionConfig

    def __init__(self, cfg: BinaryJointPositionActionConfig, env: EnvView) -> None:
        super().__init__(cfg, env, cfg.joints)
        self.dim = 1

    def process(self, action: torch.Tensor) -> None:
        close = action[:, :1] < 0.0
        self.processed.copy_(
            torch.where(close, self.cfg.close_position, self.cfg.open_position).expand_as(self.processed)
        )


@dataclass
class EMAJointPositionToLimitsActionConfig(ActionConfig):
    """Absolute joint targets: ``a ∈ [−1, 1]`` spans each joint's soft limits, smoothed by an exponential
    moving average (Isaac Lab's ``EMAJointPositionToLimitsAction``, the Allegro hand's action)."""

    joints: tuple[str, ...] = ()
    """Driven joints; empty means every actuated joint of the entity."""
    scale: float = 1.0
    """Multiplier on the raw action before it is clipped to [−1, 1]."""
    alpha: float = 1.0
    """Weight of the new target: applied = α·new + (1 − α)·previous applied (1 = no smoothing)."""

    def build(self, env: EnvView, name: str) -> EMAJointPositionToLimitsAction:
        return EMAJointPositionToLimitsAction(self, env)


class EMAJointPositionToLimitsAction(ActionTerm):
    """Targets in the soft joint limits, low-pass filtered; the filter restarts at the joints' position."""

    cfg: EMAJointPositionToLimitsActionConfig

    def __init__(self, cfg: EMAJointPositionToLimitsActionConfig, env: EnvView) -> None:
        if not 0.0 < cfg.alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], got {cfg.alpha}")
        super().__init__(cfg, env, cfg.joints)
        self.dim = len(self.joint_names)
        limits = self.entity.soft_joint_limits[self.joint_index]
        if not torch.isfinite(limits).all():
            raise ValueError(f"joints of {cfg.entity!r} driven to their limits must all be limited")
        self.low, self.high = limits[:, 0], limits[:, 1]
        self.previous = self.entity.joint_pos[:, self.joint_index].clone()
        """The targets applied last step: the filter's state."""

    def process(self, action: torch.Tensor) -> None:
        unit = (action * self.cfg.scale).clamp(-1.0, 1.0)
        target = self.low + 0.5 * (unit + 1.0) * (self.high - self.low)
        smoothed = self.cfg.alpha * target + (1.0 - self.cfg.alpha) * self.previous
        smoothed = torch.maximum(torch.minimum(smoothed, self.high), self.low)
        self.previous.copy_(smoothed)
        self.processed.copy_(smoothed)

    def reset(self, mask: torch.Tensor) -> None:
        current = self.entity.joint_pos[:, self.joint_index]
        self.previous.copy_(torch.where(mask.unsqueeze(-1), current, self.previous))
