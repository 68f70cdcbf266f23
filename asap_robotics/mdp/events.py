"""Event terms: ``func(env, mask, **params)``, acting only on the worlds where ``mask`` is true."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch

from asap_robotics import rotations as rot
from asap_robotics.config import EventTerm
from asap_robotics.mdp.term import Term

if TYPE_CHECKING:
    from asap_robotics.env_view import EnvView

__all__ = [
    "MASS_DERIVED_FIELDS",
    "push_by_setting_velocity",
    "randomize",
    "randomize_actuator_gains",
    "randomize_center_of_mass",
    "randomize_mass",
    "randomize_model_field",
    "reset_joints_by_scale",
    "reset_joints_within_limits_range",
    "reset_root_state_uniform",
    "scale_actuator_gains",
    "scale_body_mass",
    "shift_center_of_mass",
]

MASS_DERIVED_FIELDS = ("body_subtreemass", "body_invweight0", "dof_invweight0")
"""Model fields MuJoCo derives from the masses. MuJoCo-Warp's ``set_const`` recomputes them per world only
where they are per-world themselves: with ``body_mass`` alone randomized, the worlds share constants
computed from one world's masses, and they drift apart (some went NaN or dropped the cube through the
table)."""

_POSE_AXES = ("x", "y", "z", "roll", "pitch", "yaw")


def reset_joints_by_scale(
    env: EnvView,
    mask: torch.Tensor,
    position_range: tuple[float, float],
    velocity_range: tuple[float, float] = (0.0, 0.0),
    entity: str = "robot",
) -> None:
    """Default joint state times U(range) per joint, positions clamped to the soft limits."""
    e = env.entities[entity]
    low, high = position_range
    pos = e.default_joint_pos * (torch.rand_like(e.default_joint_pos) * (high - low) + low)
    pos = pos.clamp(e.soft_joint_limits[:, 0], e.soft_joint_limits[:, 1])
    low, high = velocity_range
    vel = e.default_joint_vel * (torch.rand_like(e.default_joint_vel) * (high - low) + low)
    e.write_joint_state(mask, pos, vel)


def reset_joints_within_limits_range(
    env: EnvView, mask: torch.Tensor, position_fraction: tuple[float, float], entity: str = "robot"
) -> None:
    """Default joint pose plus U(a·lower, b·upper) per joint (``position_fraction = (a, b)`` of the soft
    limits), clamped to them, zero velocity: Isaac Lab's ``reset_joints_within_limits_range`` with
    ``operation="scale"`` and ``use_default_offset=True``."""
    e = env.entities[entity]
    low = position_fraction[0] * e.soft_joint_limits[:, 0]
    high = position_fraction[1] * e.soft_joint_limits[:, 1]
    pos = e.default_joint_pos + torch.rand_like(e.default_joint_pos) * (high - low) + low
    pos = torch.maximum(torch.minimum(pos, e.soft_joint_limits[:, 1]), e.soft_joint_limits[:, 0])
    e.write_joint_state(mask, pos, torch.zeros_like(pos))


class reset_root_state_uniform(Term):  # snake case: tasks name it like the function terms beside it
    """A floating root at its default pose plus uniform offsets, with uniform velocities (Isaac Lab's
    ``reset_root_state_uniform``), relative to the env's origin.

    ``pose_range`` maps x, y, z (m, world axes) and roll, pitch, yaw (rad, composed onto the default
    orientation) to ranges; ``velocity_range`` the same keys to linear (world) and angular (body) velocity
    ranges. Missing keys are zero. A class term: the ranges become device tensors once, not in every
    (possibly recorded) step.
    """

    def __init__(
        self,
        env: EnvView,
        pose_range: dict[str, tuple[float, float]],
        velocity_range: dict[str, tuple[float, float]] | None = None,
        entity: str = "object",
    ) -> None:
        super().__init__(env)
        self.entity = env.entities[entity]
        self._pose_low, self._pose_span = _ranges(pose_range, env.device)
        self._vel_low, self._vel_span = _ranges(velocity_range or {}, env.device)

    def __call__(self, env: EnvView, mask: torch.Tensor) -> None:
        e = self.entity
        num = e.default_root_pose.shape[0]
        offset = torch.rand(num, 6, device=env.device) * self._pose_span + self._pose_low
        velocity = torch.rand(num, 6, device=env.device) * self._vel_span + self._vel_low
        position = e.default_root_pose[:, :3] + e.origins + offset[:, :3]
        orientation = rot.quat_mul(
            e.default_root_pose[:, 3:], rot.quat_from_euler_xyz(*offset[:, 3:].unbind(-1))
        )
        e.write_root_state(mask, torch.cat((position, orientation), dim=-1), velocity)


def _ranges(ranges: dict[str, tuple[float, float]], device: str) -> tuple[torch.Tensor, torch.Tensor]:
    """(low, span) over x, y, z, roll, pitch, yaw of a range dict; missing keys are (0, 0)."""
    unknown = set(ranges) - set(_POSE_AXES)
    if unknown:
        raise ValueError(f"unknown axes {sorted(unknown)}; choose from {', '.join(_POSE_AXES)}")
    bounds = torch.tensor([ranges.get(k, (0.0, 0.0)) for k in _POSE_AXES], device=device)
    return bounds[:, 0], bounds[:, 1] - bounds[:, 0]


def randomize_model_field(
    env: EnvView,
    mask: torch.Tensor,
    field: str,
    value_range: tuple[float, float],
    operation: str = "scale",
    distribution: str = "uniform",
    index: tuple[int, ...] | None = None,
    names: tuple[str, ...] | None = None,
    kind: str = "body",
    column: int | None = None,
) -> None:
    """Draw a per-world value of a MuJoCo-Warp model field, relative to the compiled model's value.

    ``operation``: ``"scale"`` (default · x), ``"add"`` (default + x) or ``"abs"`` (x). ``distribution``:
    ``"uniform"`` or ``"log_uniform"``. The elements are chosen by ``index`` (row ids) or ``names`` (of
    ``kind`` body/geom/actuator/dof); ``column`` picks one column of a 2-D field (e.g. friction's
    sliding coefficient). Use it through :func:`randomize`, which declares the field for the sim.
    """
    values = env.sim.model_fields[field]
    default = env.sim.default_model_fields[field]
    rows = _resolve_rows(env, index, names, kind, values.shape[1])
    target = values[:, rows] if column is None else values[:, rows, column]
    base = default[:, rows] if column is None else default[:, rows, column]
    sample = _draw(torch.rand_like(target), value_range, distribution)
    if operation == "scale":
        new = base * sample
    elif operation == "add":
        new = base + sample
    elif operation == "abs":
        new = sample
    else:
        raise ValueError(f"unknown operation {operation!r}; choose one of: scale, add, abs")
    shape = (-1,) + (1,) * (new.dim() - 1)
    new = torch.where(mask.view(shape), new, target)
    if column is None:
        values[:, rows] = new
    else:
        values[:, rows, column] = new


def randomize(
    field: str, value_range: tuple[float, float], mode: str = "startup", **params: object
) -> EventTerm:
    """An event that randomizes ``field`` per world (see :func:`randomize_model_field` for ``params``)."""
    return EventTerm(
        randomize_model_field,
        mode=mode,  # type: ignore[arg-type]
        params={"field": field, "value_range": value_range, **params},
        model_fields=(field,),
    )


def scale_body_mass(
    env: EnvView,
    mask: torch.Tensor,
    names: tuple[str, ...],
    value_range: tuple[float, float],
    operation: str = "scale",
) -> None:
    """Each named body's mass times (``"scale"``) or plus (``"add"``, kg) one U(range) draw per world; the
    inertia scales with the mass (the shape stays). The env recomputes the derived constants after the
    start-up events."""
    rows = _resolve_rows(env, None, names, "body", 0)
    low, high = value_range
    masses = env.sim.model_fields["body_mass"]
    default = env.sim.default_model_fields["body_mass"][:, rows]
    draw = torch.rand_like(masses[:, rows]) * (high - low) + low
    if operation == "scale":
        new = default * draw
    elif operation == "add":
        new = default + draw
    else:
        raise ValueError(f"unknown operation {operation!r}; choose one of: scale, add")
    if (new <= 0.0).any():
        raise ValueError(f"randomized masses of {names} would not all be positive (range {value_range})")
    keep = ~mask.unsqueeze(-1)
    masses[:, rows] = torch.where(keep, masses[:, rows], new)
    inertia = env.sim.model_fields["body_inertia"]
    default_inertia = env.sim.default_model_fields["body_inertia"][:, rows]
    scaled = default_inertia * (new / default).unsqueeze(-1)
    inertia[:, rows] = torch.where(keep.unsqueeze(-1), inertia[:, rows], scaled)


def randomize_mass(
    names: tuple[str, ...], value_range: tuple[float, float], operation: str = "scale"
) -> EventTerm:
    """A start-up event drawing the masses of ``names`` per world (see :func:`scale_body_mass`), with the
    constants derived from them made per-world too (:data:`MASS_DERIVED_FIELDS`), so that ``set_const``
    gives each world its own.

    Start-up only: ``set_const`` runs once, after the start-up events, outside any recorded step.
    """
    return EventTerm(
        scale_body_mass,
        mode="startup",
        params={"names": names, "value_range": value_range, "operation": operation},
        model_fields=("body_mass", "body_inertia", *MASS_DERIVED_FIELDS),
    )


def shift_center_of_mass(
    env: EnvView, mask: torch.Tensor, names: tuple[str, ...], offset_range: dict[str, tuple[float, float]]
) -> None:
    """Move each named body's centre of mass by U(range) along its x, y, z (Isaac Lab's
    ``randomize_rigid_body_com``)."""
    rows = _resolve_rows(env, None, names, "body", 0)
    low, span = _ranges(offset_range, env.device)
    ipos = env.sim.model_fields["body_ipos"]
    default = env.sim.default_model_fields["body_ipos"][:, rows]
    offset = torch.rand_like(default) * span[:3] + low[:3]
    ipos[:, rows] = torch.where(mask.view(-1, 1, 1), default + offset, ipos[:, rows])


def randomize_center_of_mass(
    names: tuple[str, ...], offset_range: dict[str, tuple[float, float]]
) -> EventTerm:
    """A start-up event moving the centres of mass of ``names`` per world (the derived constants too)."""
    return EventTerm(
        shift_center_of_mass,
        mode="startup",
        params={"names": names, "offset_range": offset_range},
        model_fields=("body_ipos", *MASS_DERIVED_FIELDS),
    )


class push_by_setting_velocity(Term):  # snake case: tasks name it like the function terms beside it
    """Add U(range) to a floating root's velocity (Isaac Lab's ``push_by_setting_velocity``): linear x, y, z
    in the world, angular roll, pitch, yaw about the body's axes."""

    def __init__(
        self, env: EnvView, velocity_range: dict[str, tuple[float, float]], entity: str = "robot"
    ) -> None:
        super().__init__(env)
        self.entity = env.entities[entity]
        self._low, self._span = _ranges(velocity_range, env.device)

    def __call__(self, env: EnvView, mask: torch.Tensor) -> None:
        e = self.entity
        velocity = e.free_joint_qvel
        push = torch.rand_like(velocity) * self._span + self._low
        velocity.copy_(torch.where(mask.unsqueeze(-1), velocity + push, velocity))


def scale_actuator_gains(
    env: EnvView,
    mask: torch.Tensor,
    stiffness_range: tuple[float, float],
    damping_range: tuple[float, float],
    distribution: str = "log_uniform",
    names: tuple[str, ...] | None = None,
) -> None:
    """Scale the kp and kd of position actuators per world, keeping their gain and bias terms coupled.

    A MuJoCo position actuator's force is ``gain·ctrl + bias[1]·q + bias[2]·q̇`` with gain = kp,
    bias[1] = −kp and bias[2] = −kd: kp sits in two places, and scaling one without the other would push a
    joint that sits at its target. One draw of kp's factor goes to both.
    """
    rows = _resolve_rows(env, None, names, "actuator", env.sim.model_fields["actuator_gainprm"].shape[1])
    gain, bias = env.sim.model_fields["actuator_gainprm"], env.sim.model_fields["actuator_biasprm"]
    default_gain = env.sim.default_model_fields["actuator_gainprm"][:, rows]
    default_bias = env.sim.default_model_fields["actuator_biasprm"][:, rows]
    kp_scale = _draw(torch.rand_like(default_gain[..., 0]), stiffness_range, distribution)
    kd_scale = _draw(torch.rand_like(default_gain[..., 0]), damping_range, distribution)
    new_gain, new_bias = default_gain.clone(), default_bias.clone()
    new_gain[..., 0] *= kp_scale
    new_bias[..., 1] *= kp_scale
    new_bias[..., 2] *= kd_scale
    keep = ~mask.view(-1, 1, 1)
    gain[:, rows] = torch.where(keep, gain[:, rows], new_gain)
    bias[:, rows] = torch.where(keep, bias[:, rows], new_bias)


def randomize_actuator_gains(
    stiffness_range: tuple[float, float],
    damping_range: tuple[float, float],
    distribution: str = "log_uniform",
    names: tuple[str, ...] | None = None,
) -> EventTerm:
    """A start-up event scaling the position actuators' kp and kd per world (:func:`scale_actuator_gains`)."""
    return EventTerm(
        scale_actuator_gains,
        mode="startup",
        params={
            "stiffness_range": stiffness_range,
            "damping_range": damping_range,
            "distribution": distribution,
            "names": names,
        },
        model_fields=("actuator_gainprm", "actuator_biasprm"),
    )


def _draw(u: torch.Tensor, value_range: tuple[float, float], distribution: str) -> torch.Tensor:
    """``u`` ~ U(0, 1) mapped to U(range) or to log-uniform over it."""
    low, high = value_range
    if distribution == "log_uniform":
        return torch.exp(u * (math.log(high) - math.log(low)) + math.log(low))
    if distribution == "uniform":
        return u * (high - low) + low
    raise ValueError(f"unknown distribution {distribution!r}; choose one of: uniform, log_uniform")


def _resolve_rows(
    env: EnvView, index: tuple[int, ...] | None, names: tuple[str, ...] | None, kind: str, size: int
) -> torch.Tensor | slice:
    if index is not None:
        return torch.tensor(index, dtype=torch.long, device=env.device)
    if names is not None:
        lookup = {
            "body": env.sim.body_id,
            "geom": env.sim.geom_id,
            "actuator": env.sim.actuator_id,
            "joint": env.sim.joint_id,
        }[kind]
        return torch.tensor([lookup(n) for n in names], dtype=torch.long, device=env.device)
    return slice(0, size)
