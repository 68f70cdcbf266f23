"""What every task's hand-built deployment on C MuJoCo shares: joints and bodies read from ``MjData``, the
action terms, the observation and reward pipelines, resets, and the base class the tasks fill in.

Nothing here touches MuJoCo-Warp or torch: the state is a ``mujoco.MjData``, arrays are float64 numpy.
The numbers (scales, noise, reset ranges, reward weights and parameters) are read from the task's own
:class:`~asap_robotics.config.EnvConfig`, so they cannot drift from training; what each term *computes*
is written out by hand per task in :mod:`asap_robotics.sim2sim.tasks`, and checked against the training
env state by state (``tests/test_sim2sim.py``).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import mujoco
import numpy as np

from asap_robotics import mdp
from asap_robotics.config import (
    EntityConfig,
    EnvConfig,
    GaussianNoise,
    ObservationGroup,
    UniformNoise,
)
from asap_robotics.markers import Marker
from asap_robotics.sensors import ContactSensorConfig, HeightScanConfig, SensorConfig
from asap_robotics.terrain import Terrain, generate_terrain

# Rotations (w, x, y, z), through MuJoCo's own functions ---------------------------------------------


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    return out


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=np.float64)


def quat_apply(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``v`` rotated by the unit quaternion ``q``."""
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, dtype=np.float64), np.asarray(q, dtype=np.float64))
    return out


def quat_apply_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``v`` rotated by the inverse of ``q`` (world -> body frame)."""
    return quat_apply(quat_conj(q), v)


def quat_from_euler_xyz(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The extrinsic x-y-z rotation R = Rz(yaw) Ry(pitch) Rx(roll), as ``asap_robotics.rotations``."""
    out = np.zeros(4)
    mujoco.mju_euler2Quat(out, np.array([roll, pitch, yaw], dtype=np.float64), "XYZ")
    return out


def quat_from_angle_axis(angle: float, axis: tuple[float, float, float]) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_axisAngle2Quat(out, np.asarray(axis, dtype=np.float64), angle)
    return out


def quat_error_magnitude(a: np.ndarray, b: np.ndarray) -> float:
    """Rotation angle in [0, π] between two orientations."""
    return 2.0 * math.acos(min(abs(float(np.dot(a, b))), 1.0))


def yaw_of(q: np.ndarray) -> float:
    """The heading (rad) of ``q``'s rotation about world z (``rotations.yaw_quat``'s angle)."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def wrap_to_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    low, high = bounds
    return float(rng.uniform(low, high)) if high > low else float(low)


# The model ------------------------------------------------------------------------------------------


def build_model(cfg: EnvConfig) -> tuple[mujoco.MjModel, Terrain | None]:
    """The task's scene as the training env builds it (same terrain, same solver options), for C MuJoCo."""
    terrain = generate_terrain(cfg.terrain) if cfg.terrain is not None else None
    model = cfg.scene() if terrain is None else cfg.scene(terrain)
    cfg.sim.apply_to(model)
    return model, terrain


SensorConfigT = TypeVar("SensorConfigT", bound=SensorConfig)


def sensor_config(cfg: EnvConfig, name: str, kind: type[SensorConfigT]) -> SensorConfigT:
    """The task's sensor ``name``, checked to be a ``kind``."""
    sensor = cfg.sensors[name]
    if not isinstance(sensor, kind):
        raise TypeError(
            f"sensor {name!r} is a {type(sensor).__name__}, the deployment reads a {kind.__name__}"
        )
    return sensor


def object_id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    index = mujoco.mj_name2id(model, kind, name)
    if index < 0:
        raise ValueError(f"the model has no {kind.name.removeprefix('mjOBJ_').lower()} named {name!r}")
    return index


# Joints and bodies ----------------------------------------------------------------------------------


@dataclass
class Joints:
    """An entity's hinge/slide joints in ``MjData``: addresses, default pose, soft limits (``Entity``'s)."""

    names: tuple[str, ...]
    qpos: np.ndarray
    """qpos address of each joint."""
    dof: np.ndarray
    """qvel address of each joint."""
    default: np.ndarray
    low: np.ndarray
    """Soft limits: the joint range shrunk about its middle by the entity's ``soft_joint_limit_factor``
    (±inf for an unlimited joint)."""
    high: np.ndarray

    @classmethod
    def of(cls, model: mujoco.MjModel, entity: EntityConfig) -> Joints:
        ids = [object_id(model, mujoco.mjtObj.mjOBJ_JOINT, name) for name in entity.joints]
        ranges = model.jnt_range[ids]
        mid, half = ranges.mean(-1), 0.5 * (ranges[:, 1] - ranges[:, 0]) * entity.soft_joint_limit_factor
        limited = model.jnt_limited[ids].astype(bool)
        return cls(
            names=tuple(entity.joints),
            qpos=model.jnt_qposadr[ids].copy(),
            dof=model.jnt_dofadr[ids].copy(),
            default=np.array([entity.default_joint_pos.get(j, 0.0) for j in entity.joints]),
            low=np.where(limited, mid - half, -np.inf),
            high=np.where(limited, mid + half, np.inf),
        )

    def pos(self, d: mujoco.MjData) -> np.ndarray:
        return d.qpos[self.qpos].copy()

    def vel(self, d: mujoco.MjData) -> np.ndarray:
        return d.qvel[self.dof].copy()

    def index(self, names: tuple[str, ...]) -> list[int]:
        return [self.names.index(name) for name in names]


@dataclass
class Body:
    """An entity's root body, and its free joint where it floats (a legged base, a cube)."""

    id: int
    qpos: int | None
    """qpos address of the free joint (position, then quaternion), None for a fixed base."""
    dof: int | None
    """qvel address of the free joint (linear velocity in the world, then angular in the body frame)."""
    default_pose: np.ndarray
    """(7,) reset pose relative to the env origin."""

    @classmethod
    def of(cls, model: mujoco.MjModel, entity: EntityConfig) -> Body:
        body = object_id(model, mujoco.mjtObj.mjOBJ_BODY, entity.root_body) if entity.root_body else 0
        qpos = dof = None
        if entity.free_joint is not None:
            joint = object_id(model, mujoco.mjtObj.mjOBJ_JOINT, entity.free_joint)
            qpos, dof = int(model.jnt_qposadr[joint]), int(model.jnt_dofadr[joint])
        return cls(body, qpos, dof, np.array([*entity.default_root_pos, *entity.default_root_quat]))

    def pos(self, d: mujoco.MjData) -> np.ndarray:
        return d.xpos[self.id].copy()

    def quat(self, d: mujoco.MjData) -> np.ndarray:
        return d.xquat[self.id].copy()

    def lin_vel_w(self, d: mujoco.MjData) -> np.ndarray:
        assert self.dof is not None, "a fixed body has no free-joint velocity"
        return d.qvel[self.dof : self.dof + 3].copy()

    def ang_vel_b(self, d: mujoco.MjData) -> np.ndarray:
        assert self.dof is not None, "a fixed body has no free-joint velocity"
        return d.qvel[self.dof + 3 : self.dof + 6].copy()

    def ang_vel_w(self, d: mujoco.MjData) -> np.ndarray:
        return quat_apply(self.quat(d), self.ang_vel_b(d))

    def set_free_state(self, d: mujoco.MjData, pose: np.ndarray, velocity: np.ndarray) -> None:
        assert self.qpos is not None and self.dof is not None, "only a free body has a pose to set"
        d.qpos[self.qpos : self.qpos + 7] = pose
        d.qvel[self.dof : self.dof + 6] = velocity


def actuator_of_joint(model: mujoco.MjModel) -> dict[int, int]:
    """Joint id -> the actuator driving it (joint transmissions only)."""
    return {
        int(model.actuator_trnid[a, 0]): a
        for a in range(model.nu)
        if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
    }


# Actions ----------------------------------------------------------------------------------------------


class ActionTerm:
    """The numpy twin of an ``asap_robotics.mdp.actions`` term, built from the same config: ``dim`` policy
    outputs -> position targets of its joints' actuators."""

    dim: int
    continuous: bool = True
    """Whether the targets follow the action continuously (joint metrics cover these joints, not a
    gripper's switch)."""

    def __init__(self, joints: tuple[str, ...], robot: Joints, model: mujoco.MjModel) -> None:
        names = joints or robot.names
        self.joint_index = robot.index(names)
        """Position of each driven joint among the robot's joints."""
        by_joint = actuator_of_joint(model)
        self.actuators = np.array(
            [by_joint[object_id(model, mujoco.mjtObj.mjOBJ_JOINT, name)] for name in names], dtype=np.int64
        )

    def targets(self, action: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def reset(self, d: mujoco.MjData, robot: Joints) -> None:
        """Restart the term's state at a new episode (stateless terms keep none)."""


class JointPositionTerm(ActionTerm):
    """``offset + scale · a`` (``JointPositionAction``), not clipped."""

    def __init__(self, cfg: mdp.JointPositionActionConfig, robot: Joints, model: mujoco.MjModel) -> None:
        super().__init__(cfg.joints, robot, model)
        self.dim = len(self.joint_index)
        self.scale = cfg.scale
        self.offset = robot.default[self.joint_index] if cfg.use_default_offset else np.zeros(self.dim)

    def targets(self, action: np.ndarray) -> np.ndarray:
        return self.offset + self.scale * action


class BinaryJointPositionTerm(ActionTerm):
    """One input: ``a < 0`` closes every driven joint, otherwise they open (``BinaryJointPositionAction``)."""

    continuous = False

    def __init__(
        self, cfg: mdp.BinaryJointPositionActionConfig, robot: Joints, model: mujoco.MjModel
    ) -> None:
        super().__init__(cfg.joints, robot, model)
        self.dim = 1
        self.open, self.close = cfg.open_position, cfg.close_position

    def targets(self, action: np.ndarray) -> np.ndarray:
        return np.full(len(self.joint_index), self.close if action[0] < 0.0 else self.open)


class EMAJointPositionToLimitsTerm(ActionTerm):
    """``a ∈ [−1, 1]`` across the soft limits, smoothed: α·new + (1 − α)·previous, the filter restarting
    at the joints' position (``EMAJointPositionToLimitsAction``)."""

    def __init__(
        self, cfg: mdp.EMAJointPositionToLimitsActionConfig, robot: Joints, model: mujoco.MjModel
    ) -> None:
        super().__init__(cfg.joints, robot, model)
        self.dim = len(self.joint_index)
        self.scale, self.alpha = cfg.scale, cfg.alpha
        self.low, self.high = robot.low[self.joint_index], robot.high[self.joint_index]
        self.previous = np.zeros(self.dim)

    def targets(self, action: np.ndarray) -> np.ndarray:
        unit = np.clip(action * self.scale, -1.0, 1.0)
        target = self.low + 0.5 * (unit + 1.0) * (self.high - self.low)
        self.previous = np.clip(self.alpha * target + (1.0 - self.alpha) * self.previous, self.low, self.high)
        return self.previous.copy()

    def reset(self, d: mujoco.MjData, robot: Joints) -> None:
        self.previous = robot.pos(d)[self.joint_index]


ACTION_TERMS: dict[type, type[ActionTerm]] = {
    mdp.JointPositionActionConfig: JointPositionTerm,
    mdp.BinaryJointPositionActionConfig: BinaryJointPositionTerm,
    mdp.EMAJointPositionToLimitsActionConfig: EMAJointPositionToLimitsTerm,
}


class Actions:
    """The task's action terms in config order: the policy's action -> each driven actuator's target."""

    def __init__(self, cfg: EnvConfig, robot: Joints, model: mujoco.MjModel) -> None:
        self.terms: list[ActionTerm] = []
        for name, term_cfg in cfg.actions.items():
            if term_cfg.entity != "robot":
                raise ValueError(f"action term {name!r} drives {term_cfg.entity!r}; sim2sim drives the robot")
            kind = ACTION_TERMS.get(type(term_cfg))
            if kind is None:
                raise ValueError(
                    f"action term {name!r} is a {type(term_cfg).__name__}, which sim2sim has no twin of; "
                    f"it has: {', '.join(t.__name__ for t in ACTION_TERMS)}"
                )
            self.terms.append(kind(term_cfg, robot, model))  # type: ignore[arg-type]
        self.dim = sum(term.dim for term in self.terms)
        self.actuators = np.concatenate([term.actuators for term in self.terms])
        """Every driven actuator, in the order of :meth:`targets`."""
        continuous = [term for term in self.terms if term.continuous]
        self.continuous_joints = [j for term in continuous for j in term.joint_index]
        """The robot joints (indices) continuous terms drive: the joints of the torque and jerk metrics."""
        self.continuous_actuators = np.concatenate([term.actuators for term in continuous])

    def targets(self, action: np.ndarray) -> np.ndarray:
        """Each term's targets for its slice of ``action``, concatenated (updates the terms' filters)."""
        parts, start = [], 0
        for term in self.terms:
            parts.append(term.targets(action[start : start + term.dim]))
            start += term.dim
        return np.concatenate(parts)

    def reset(self, d: mujoco.MjData, robot: Joints) -> None:
        for term in self.terms:
            term.reset(d, robot)


# Observation and reward pipelines ---------------------------------------------------------------------


def corrupt(noise: UniformNoise | GaussianNoise, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``x`` plus the training noise ``noise`` describes (per element)."""
    if isinstance(noise, UniformNoise):
        return x + rng.uniform(noise.low, noise.high, size=x.shape)
    return x + rng.normal(noise.mean, noise.std, size=x.shape)


def finish_group(
    group: ObservationGroup, values: Mapping[str, np.ndarray], rng: np.random.Generator | None
) -> np.ndarray:
    """The env's pipeline on hand-computed term values: noise (where ``rng`` is given and the group is
    corrupted), clip, scale, concatenated in the group's order."""
    missing = [name for name in group.terms if name not in values]
    if missing:
        raise ValueError(f"the deployment computes no observation terms {missing}")
    parts = []
    for name, term in group.terms.items():
        x = np.atleast_1d(np.asarray(values[name], dtype=np.float64))
        if rng is not None and group.enable_corruption and term.noise is not None:
            x = corrupt(term.noise, x, rng)
        if term.clip is not None:
            x = np.clip(x, *term.clip)
        if term.scale is not None:
            x = x * term.scale
        parts.append(x)
    return np.concatenate(parts)


def term_params(func: Callable[..., Any], params: Mapping[str, Any]) -> dict[str, Any]:
    """A term function's keyword arguments as the env binds them: its defaults, overridden by ``params``."""
    defaults = {
        name: p.default
        for name, p in inspect.signature(func).parameters.items()
        if p.default is not inspect.Parameter.empty
    }
    return {**defaults, **params}


# The base of the tasks' deployments ---------------------------------------------------------------------


class TaskDeploy:
    """One task's MDP, rebuilt by hand on C MuJoCo. A subclass per task (:mod:`asap_robotics.sim2sim.tasks`)
    says how an episode starts (:meth:`reset`), how its command is drawn and followed, and computes its
    observation terms, reward terms and terminations from ``MjData``; this base holds what they share.

    Deliberately left out, as on a second simulator of the nominal robot: start-up randomization (masses,
    friction, gains keep the model's nominal values) and interval events (pushes).
    """

    reset_events: tuple[str, ...] = ()
    """The task's reset events that :meth:`reset` performs; the config's must be exactly these."""
    terminations: tuple[str, ...] = ()
    """The task's termination terms besides the time-out that :meth:`terminated` checks; the config's must
    be exactly these."""

    def __init__(self, cfg: EnvConfig, model: mujoco.MjModel, terrain: Terrain | None = None) -> None:
        self.cfg, self.model, self.terrain = cfg, model, terrain
        self.robot = Joints.of(model, cfg.entities["robot"])
        self.bodies = {name: Body.of(model, entity) for name, entity in cfg.entities.items()}
        self.base = self.bodies["robot"]
        self.actions = Actions(cfg, self.robot, model)
        self.physics_dt = cfg.sim.dt
        self.decimation = cfg.sim.decimation
        self.step_dt = cfg.sim.dt * cfg.sim.decimation
        self.max_episode_length = math.ceil(cfg.episode_length_s / self.step_dt)
        if len(cfg.commands) != 1:
            raise ValueError(f"sim2sim follows one command per task, this one has {list(cfg.commands)}")
        ((self.command_name, self.command_cfg),) = cfg.commands.items()
        mirrored = {
            "reset events": ({n for n, e in cfg.events.items() if e.mode == "reset"}, self.reset_events),
            "terminations": ({n for n, t in cfg.terminations.items() if not t.time_out}, self.terminations),
        }
        for kind, (configured, handled) in mirrored.items():
            if configured != set(handled):
                raise ValueError(
                    f"{type(self).__name__} mirrors the {kind} {sorted(handled)}, the task config has "
                    f"{sorted(configured)}"
                )
        by_joint = actuator_of_joint(model)
        joint_ids = [object_id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in self.robot.names]
        self.actuated = [i for i, joint in enumerate(joint_ids) if joint in by_joint]
        """The robot joints (indices) that have an actuator."""
        self.robot_actuators = np.array([by_joint[joint_ids[i]] for i in self.actuated], dtype=np.int64)
        self.origin = np.zeros(3)
        """World position of the episode's env origin (a terrain tile's; zero elsewhere)."""
        self.action = np.zeros(self.actions.dim)
        """The policy's last output (the ``last_action`` observation)."""
        self.prev_action = np.zeros(self.actions.dim)
        self.command = np.zeros(0)
        self.command_time_left = math.inf

    # What a task fills in ---------------------------------------------------------------------------

    def pick_origin(self, rng: np.random.Generator) -> np.ndarray:
        """The env origin of a new episode (a terrain tile's); zero without a terrain."""
        return np.zeros(3)

    def reset(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        """The task's reset events, on a state already at the entities' defaults."""

    def resample_command(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        raise NotImplementedError

    def follow_command(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        """What the command does every step after its timer (heading control, a new goal once reached)."""

    def observation_terms(self, d: mujoco.MjData) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def reward_terms(self, d: mujoco.MjData) -> dict[str, float]:
        raise NotImplementedError

    def terminated(self, d: mujoco.MjData) -> bool:
        """A termination term other than the time-out fired."""
        return False

    def after_physics(self, d: mujoco.MjData) -> None:
        """Sensors that the rewards and terminations read (contacts and their timers)."""

    def update_command_metrics(self, d: mujoco.MjData) -> None:
        """After the rewards: what the command measures for its next step (goals reached)."""

    def step_metrics(self, d: mujoco.MjData) -> dict[str, float]:
        """Task figures of this step, averaged over the episode (ANYmal: velocity-tracking errors)."""
        return {}

    def markers(self, d: mujoco.MjData) -> list[Marker]:
        """Goal markers for videos."""
        return []

    # Shared -----------------------------------------------------------------------------------------

    def event(self, name: str, func: Callable[..., Any]) -> dict[str, Any]:
        """The parameters of reset event ``name``, checked to be the term ``func`` this deployment mirrors."""
        event = self.cfg.events[name]
        if event.func is not func:
            raise ValueError(f"event {name!r} is {event.func}, the deployment mirrors {func}")
        return term_params(func, event.params)

    def reward_params(self, name: str) -> dict[str, Any]:
        term = self.cfg.rewards[name]
        return term_params(term.func, term.params)

    def start_episode(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        """The env's reset: model defaults, entity defaults, the task's reset events, action terms and
        command, then the kinematics the first observation reads."""
        mujoco.mj_resetData(self.model, d)
        self.origin = self.pick_origin(rng)
        d.qpos[self.robot.qpos] = self.robot.default
        d.qvel[self.robot.dof] = 0.0
        for body in self.bodies.values():
            if body.qpos is not None:
                pose = body.default_pose.copy()
                pose[:3] += self.origin
                body.set_free_state(d, pose, np.zeros(6))
        d.ctrl[self.robot_actuators] = self.robot.default[self.actuated]  # Entity.reset's targets
        self.reset(d, rng)
        self.actions.reset(d, self.robot)
        self.action = np.zeros(self.actions.dim)
        self.prev_action = np.zeros(self.actions.dim)
        mujoco.mj_kinematics(self.model, d)  # the command may read the new pose (heading control)
        self._resample(d, rng)
        mujoco.mj_forward(self.model, d)

    def set_action(self, action: np.ndarray) -> np.ndarray:
        """Take the policy's output; returns the targets of :attr:`Actions.actuators`."""
        self.prev_action, self.action = self.action, np.asarray(action, dtype=np.float64).copy()
        return self.actions.targets(self.action)

    def observe(
        self, d: mujoco.MjData, groups: tuple[str, ...], rng: np.random.Generator | None
    ) -> np.ndarray:
        """The actor's input: its observation groups, each through the env's pipeline, concatenated."""
        values = self.observation_terms(d)
        return np.concatenate([finish_group(self.cfg.observations[g], values, rng) for g in groups])

    def reward(self, d: mujoco.MjData) -> float:
        """Σ term · weight · dt over the task's reward terms (their initial weights, as the evaluation's)."""
        values = self.reward_terms(d)
        expected = {name for name, term in self.cfg.rewards.items() if term.weight != 0.0}
        if not expected <= set(values):
            raise ValueError(f"the deployment computes no reward terms {sorted(expected - set(values))}")
        return sum(values[name] * self.cfg.rewards[name].weight * self.step_dt for name in sorted(expected))

    def step_commands(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        """The command's timer; a new command when it runs out; then :meth:`follow_command`."""
        self.command_time_left -= self.step_dt
        if self.command_time_left <= 0.0:
            self._resample(d, rng)
        self.follow_command(d, rng)

    def _resample(self, d: mujoco.MjData, rng: np.random.Generator) -> None:
        low, high = self.command_cfg.resampling_time_range
        self.command_time_left = uniform(rng, (low, high)) if math.isfinite(high) else math.inf
        self.resample_command(d, rng)


# Resets and commands the tasks share (the numpy twins of asap_robotics.mdp's) ---------------------------


def reset_joints_by_scale(
    joints: Joints, d: mujoco.MjData, rng: np.random.Generator, position_range: tuple[float, float], **_: Any
) -> None:
    """Default pose × U(range) per joint, clamped to the soft limits, zero velocity
    (``mdp.reset_joints_by_scale``; its default velocity range (0, 0) leaves zero)."""
    q = joints.default * rng.uniform(*position_range, size=len(joints.names))
    d.qpos[joints.qpos] = np.clip(q, joints.low, joints.high)
    d.qvel[joints.dof] = 0.0


def reset_joints_within_limits_range(
    joints: Joints,
    d: mujoco.MjData,
    rng: np.random.Generator,
    position_fraction: tuple[float, float],
    **_: Any,
) -> None:
    """Default pose + U(a·lower, b·upper) per joint, clamped to the soft limits, zero velocity."""
    low, high = position_fraction[0] * joints.low, position_fraction[1] * joints.high
    q = joints.default + rng.uniform(size=len(joints.names)) * (high - low) + low
    d.qpos[joints.qpos] = np.clip(q, joints.low, joints.high)
    d.qvel[joints.dof] = 0.0


POSE_AXES = ("x", "y", "z", "roll", "pitch", "yaw")


def reset_root_state_uniform(
    body: Body,
    d: mujoco.MjData,
    rng: np.random.Generator,
    origin: np.ndarray,
    pose_range: Mapping[str, tuple[float, float]],
    velocity_range: Mapping[str, tuple[float, float]] | None = None,
    **_: Any,
) -> None:
    """Default pose + U offsets (x, y, z in the world, roll-pitch-yaw composed onto the default
    orientation), U velocities (linear world, angular body): ``mdp.reset_root_state_uniform``."""
    offset = np.array([uniform(rng, pose_range.get(axis, (0.0, 0.0))) for axis in POSE_AXES])
    velocity = np.array([uniform(rng, (velocity_range or {}).get(axis, (0.0, 0.0))) for axis in POSE_AXES])
    position = body.default_pose[:3] + origin + offset[:3]
    orientation = quat_mul(body.default_pose[3:], quat_from_euler_xyz(*offset[3:]))
    body.set_free_state(d, np.concatenate([position, orientation]), velocity)


def uniform_pose_command(cfg: mdp.UniformPoseCommandConfig, rng: np.random.Generator) -> np.ndarray:
    """(x, y, z, qw, qx, qy, qz) in the base frame, every range uniform (``UniformPoseCommand``)."""
    x, y, z = (uniform(rng, r) for r in (cfg.pos_x, cfg.pos_y, cfg.pos_z))
    roll, pitch, yaw = (uniform(rng, r) for r in (cfg.roll, cfg.pitch, cfg.yaw))
    return np.concatenate([[x, y, z], quat_from_euler_xyz(roll, pitch, yaw)])


def pose_in_world(base: Body, d: mujoco.MjData, command: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A pose command (in the base frame) in the world: position and orientation."""
    quat = base.quat(d)
    return base.pos(d) + quat_apply(quat, command[:3]), quat_mul(quat, command[3:7])


# Sensors (the numpy twins of asap_robotics.sensors') --------------------------------------------------


class ContactTracker:
    """Net contact forces from the scene's MuJoCo contact sensors, with Isaac Lab's air and contact times
    (``sensors.ContactSensor``), sampled once per env step after its physics."""

    def __init__(self, cfg: ContactSensorConfig, model: mujoco.MjModel) -> None:
        self.threshold = cfg.force_threshold
        columns = []
        for name in cfg.sensors:
            sensor = object_id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
            start = int(model.sensor_adr[sensor]) + 1  # after "found"
            columns.append([start, start + 1, start + 2])
        self.columns = np.array(columns)
        count = len(cfg.sensors)
        self.force = np.zeros((count, 3))
        self.in_contact = np.zeros(count, dtype=bool)
        self.current_air_time = np.zeros(count)
        self.last_air_time = np.zeros(count)
        self.first_contact = np.zeros(count, dtype=bool)

    def reset(self) -> None:
        self.force[:] = 0.0
        self.in_contact[:] = False
        self.current_air_time[:] = 0.0
        self.last_air_time[:] = 0.0
        self.first_contact[:] = False

    def update(self, d: mujoco.MjData, dt: float) -> None:
        self.force = d.sensordata[self.columns].copy()
        contact = np.linalg.norm(self.force, axis=-1) > self.threshold
        touched_down = contact & ~self.in_contact
        self.last_air_time = np.where(touched_down, self.current_air_time + dt, self.last_air_time)
        self.current_air_time = np.where(contact, 0.0, self.current_air_time + dt)
        self.first_contact = touched_down
        self.in_contact = contact

    def pressing(self, threshold: float) -> np.ndarray:
        """Which tracked geoms/bodies press with more than ``threshold`` N."""
        return np.linalg.norm(self.force, axis=-1) > threshold


class HeightScanner:
    """Isaac Lab's height scan by ``mj_ray``: a yaw-aligned grid of rays cast straight down onto one geom
    group (``sensors.HeightScan``: the same grid, jitter, start height and miss depth)."""

    def __init__(self, cfg: HeightScanConfig, model: mujoco.MjModel) -> None:
        nx = round(cfg.size[0] / cfg.resolution) + 1
        ny = round(cfg.size[1] / cfg.resolution) + 1
        xs = np.linspace(-cfg.size[0] / 2, cfg.size[0] / 2, nx) + cfg.jitter
        ys = np.linspace(-cfg.size[1] / 2, cfg.size[1] / 2, ny) + cfg.jitter
        grid_x, grid_y = np.meshgrid(xs, ys, indexing="xy")  # x varies fastest, as Isaac Lab's grid
        self.grid = np.stack([grid_x.ravel(), grid_y.ravel()], axis=-1)
        """(rays, 2) x, y of each ray in the base's yaw frame."""
        self.start_height, self.miss_depth = cfg.start_height, cfg.miss_depth
        self.groups = np.zeros(6, dtype=np.uint8)
        self.groups[cfg.geom_group] = 1
        self.model = model
        self._geom = np.zeros(1, dtype=np.int32)

    def hit_heights(self, d: mujoco.MjData, base: Body) -> np.ndarray:
        """(rays,) world z of each ray's hit (a miss reads ``miss_depth`` below its start)."""
        position = base.pos(d)
        yaw = yaw_of(base.quat(d))
        c, s = math.cos(yaw), math.sin(yaw)
        starts = np.empty((len(self.grid), 3))
        starts[:, 0] = position[0] + c * self.grid[:, 0] - s * self.grid[:, 1]
        starts[:, 1] = position[1] + s * self.grid[:, 0] + c * self.grid[:, 1]
        starts[:, 2] = position[2] + self.start_height
        down = np.array([0.0, 0.0, -1.0])
        depth = np.array(
            [mujoco.mj_ray(self.model, d, start, down, self.groups, 1, -1, self._geom) for start in starts]
        )
        return starts[:, 2] - np.where(depth < 0.0, self.miss_depth, depth)
