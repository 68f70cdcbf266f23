"""Plain dataclass configs for an env built from terms.

A task file builds one :class:`EnvConfig` with a function; its term dicts read like the MDP table of the
task (``rewards = {"action_rate": RewardTerm(...)}``). Term functions are plain torch functions:

- observation ``func(env, **params) -> (num_envs, dim)``
- reward ``func(env, **params) -> (num_envs,)``, multiplied by ``weight`` and by the env step ``dt``
- termination ``func(env, **params) -> (num_envs,) bool``
- event ``func(env, mask, **params) -> None``, acting on the worlds where ``mask`` is true
- curriculum ``func(env, **params) -> None``, called once per env step

A term that keeps state or resolves names once gives a class instead of a function
(:class:`asap_robotics.mdp.Term`): built as ``func(env, **params)`` when the env is built, called as
``term(env)`` (events ``term(env, mask)``), reset with the episodes.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, get_args

import mujoco
import torch

from asap_robotics.entity import EntityConfig
from asap_robotics.sensors import SensorConfig
from asap_robotics.terrain import TerrainConfig

if TYPE_CHECKING:
    from asap_robotics.env_view import EnvView
    from asap_robotics.mdp.term import Term


# Noise ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class UniformNoise:
    """Additive noise drawn from U(low, high), per element."""

    low: float
    high: float

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return x + torch.rand_like(x) * (self.high - self.low) + self.low


@dataclass(frozen=True)
class GaussianNoise:
    """Additive noise drawn from N(mean, std²), per element."""

    std: float
    mean: float = 0.0

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return x + torch.randn_like(x) * self.std + self.mean


Noise = UniformNoise | GaussianNoise


# Terms ------------------------------------------------------------------------------------------------


@dataclass
class ObservationTerm:
    """One slice of an observation group: compute -> noise -> clip -> scale."""

    func: Callable[..., torch.Tensor] | type[Term]
    """``func(env, **params)`` returning ``(num_envs, dim)``."""
    params: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments for ``func``."""
    noise: Noise | None = None
    """Added only when the group's ``enable_corruption`` is on and the env is not in play mode."""
    clip: tuple[float, float] | None = None
    """Bounds applied after the noise."""
    scale: float | None = None
    """Factor applied last."""


@dataclass
class ObservationGroup:
    """The terms concatenated, in dict order, into one observation tensor (one rsl-rl observation group)."""

    terms: dict[str, ObservationTerm]
    """Terms by name; their order is the layout of the vector."""
    enable_corruption: bool = False
    """Whether the terms' noise is applied (the policy group while training; never the critic)."""


@dataclass
class RewardTerm:
    """A reward term; the env adds ``func(env, **params) * weight * dt`` each step."""

    func: Callable[..., torch.Tensor] | type[Term]
    """``func(env, **params)`` returning ``(num_envs,)``."""
    weight: float
    """Multiplier; a curriculum may change it during training. A zero weight skips the term."""
    params: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments for ``func``."""


@dataclass
class TerminationTerm:
    """A condition that ends an episode."""

    func: Callable[..., torch.Tensor] | type[Term]
    """``func(env, **params)`` returning a bool ``(num_envs,)``."""
    params: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments for ``func``."""
    time_out: bool = False
    """True for truncations (the value function bootstraps through them), false for true terminals."""


@dataclass
class EventTerm:
    """Something done to the worlds at start-up, on reset, or at random intervals."""

    func: Callable[..., None] | type[Term]
    """``func(env, mask, **params)``; acts on the worlds where ``mask`` is true."""
    mode: Literal["startup", "reset", "interval"]
    """When it runs."""
    params: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments for ``func``."""
    interval_range_s: tuple[float, float] | None = None
    """For ``interval`` events: each world waits U(range) seconds between two firings."""
    model_fields: tuple[str, ...] = ()
    """MuJoCo-Warp model fields this event writes per world; only these get a world dimension."""


@dataclass
class CurriculumTerm:
    """A change to the MDP driven by training progress (frozen in an evaluation env)."""

    func: Callable[..., None] | type[Term]
    """``"step"``: ``func(env, **params)``; ``"episode_end"``: ``func(env, done, **params)``."""
    params: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments for ``func``."""
    mode: Literal["step", "episode_end"] = "step"
    """``"step"``: after every env step, on the host (a schedule of the step counter, e.g. a reward
    weight); ``"episode_end"``: inside the step, for the worlds whose episodes end (``done``), before their
    reset (e.g. terrain levels by how far the robot walked)."""


# Commands and actions are stateful: their configs build the objects that hold the state. -------------


@dataclass
class CommandConfig:
    """Base of command configs; subclasses name the class they build in ``build``."""

    resampling_time_range: tuple[float, float] = (math.inf, math.inf)
    """Each world draws a new command after U(range) seconds (and on reset)."""

    def build(self, env: EnvView, name: str) -> Any:
        raise NotImplementedError


@dataclass
class ActionConfig:
    """Base of action term configs."""

    entity: str = "robot"
    """The entity whose joints the action drives."""

    def build(self, env: EnvView, name: str) -> Any:
        raise NotImplementedError


# Scene ------------------------------------------------------------------------------------------------


HfieldCollision = Literal["mujoco_warp", "per_prism"]
"""Who makes geom-heightfield contacts on MuJoCo-Warp (``SimConfig.hfield_collision``)."""
HFIELD_COLLISIONS: tuple[str, ...] = get_args(HfieldCollision)


@dataclass
class SimConfig:
    """Physics settings: timestep, buffers and the constraint solver's options (MuJoCo's ``opt``)."""

    dt: float
    """Physics timestep in seconds."""
    decimation: int
    """Physics steps per env step; the env step lasts ``dt * decimation``."""
    nconmax: int = 0
    """Contacts allocated per world (MuJoCo-Warp shares ``nconmax × worlds`` among all worlds). Size it
    from a measurement (``benchmarks/contact_budget.py``): oversizing slows every step, undersizing drops
    contacts, which the env reports once per iteration."""
    njmax: int = 32
    """Constraint rows allocated per world (joint limits, contacts, friction): a hard per-world limit."""
    max_qvel: float = 1.0e3
    """A world with any |q̇| above this (rad/s or m/s) has blown up, like one whose state is not finite:
    it is ended and reset before its rewards can reach the learner."""
    cone: Literal["pyramidal", "elliptic"] = "pyramidal"
    """Friction cone of contacts. Elliptic cones hold grasps better but cost solver rows and iterations."""
    impratio: float = 1.0
    """Ratio of frictional to normal constraint impedance; above 1 makes contacts slip less."""
    iterations: int = 100
    """Constraint solver iterations per physics step (MuJoCo's default; fewer are faster)."""
    ls_iterations: int = 50
    """Line-search iterations per solver iteration (MuJoCo's default)."""
    ccd_iterations: int = 35
    """Most GJK/EPA iterations of a convex collision (MuJoCo's default): heightfield prisms against feet and
    legs, boxes against cylinders. ``benchmarks/ccd_fidelity.py`` measures what fewer change."""
    hfield_collision: HfieldCollision = "mujoco_warp"
    """Who collides geoms with heightfields on MuJoCo-Warp: its own narrowphase (one thread walks a geom's
    prisms) or :mod:`asap_robotics.heightfield_collision` (a thread per prism, the same contacts)."""
    hfield_prisms_per_world: int = 64
    """The per-prism collision's buffer: heightfield prisms under geoms per world and step, summed over the
    worlds (an overflow is reported once per iteration)."""
    native_ccd: bool = True
    """MuJoCo's native convex collision (``False`` sets ``mjDSBL_NATIVECCD``: MuJoCo-Warp then collides
    box pairs with its dedicated box-box routine, up to 8 contacts, instead of the general convex path)."""

    def apply_to(self, model: mujoco.MjModel) -> None:
        """Write the timestep and solver options into ``model.opt`` (before it is uploaded)."""
        model.opt.timestep = self.dt
        model.opt.cone = {
            "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL,
            "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC,
        }[self.cone]
        model.opt.impratio = self.impratio
        model.opt.iterations = self.iterations
        model.opt.ls_iterations = self.ls_iterations
        model.opt.ccd_iterations = self.ccd_iterations
        native_ccd_off = int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD)
        if self.native_ccd:
            model.opt.disableflags &= ~native_ccd_off
        else:
            model.opt.disableflags |= native_ccd_off


@dataclass
class EnvConfig:
    """Everything that defines a task's MDP. Built by a function in the task's file."""

    scene: Callable[..., mujoco.MjModel]
    """Builds the compiled MuJoCo model of one world (robot, objects, floor); with a ``terrain``, it is
    called with the generated :class:`~asap_robotics.terrain.Terrain` to add to its spec."""
    entities: dict[str, EntityConfig]
    """Named parts of the scene; ``"robot"`` is required."""
    sim: SimConfig
    """Physics timestep, decimation and buffer sizes."""
    episode_length_s: float
    """Episodes time out after this many seconds."""
    actions: dict[str, ActionConfig]
    """Action terms; the policy's action vector is their concatenation in dict order."""
    observations: dict[str, ObservationGroup]
    """Observation groups by rsl-rl group name (``"policy"``, ``"critic"``)."""
    rewards: dict[str, RewardTerm]
    """Reward terms."""
    terminations: dict[str, TerminationTerm]
    """Termination terms."""
    commands: dict[str, CommandConfig] = field(default_factory=dict)
    """Command generators (goal poses, velocities)."""
    events: dict[str, EventTerm] = field(default_factory=dict)
    """Start-up, reset and interval events (domain randomization, resets, pushes)."""
    curriculum: dict[str, CurriculumTerm] = field(default_factory=dict)
    """Changes to the MDP with training progress."""
    terrain: TerrainConfig | None = None
    """A procedural terrain (:mod:`asap_robotics.terrain`), generated once by the env: its tiles give each
    env its origin and level; a curriculum term (``mdp.terrain_levels_vel``) moves envs between levels."""
    terrain_max_init_level: int | None = 5
    """Highest starting level of the terrain curriculum (``None``: any level)."""
    sensors: dict[str, SensorConfig] = field(default_factory=dict)
    """Sensors by name (contacts, height scan), updated once per step in their phase
    (:mod:`asap_robotics.sensors`); terms read them with ``env.sensor(name, kind)``, which checks the kind."""
    log_interval_steps: int = 24
    """Per-term episode statistics are reported every this many env steps (rsl-rl's steps per rollout)."""
    refresh_frames_after_reset: bool = True
    """Recompute the body and site poses after the step's resets, for observations (and interval events)
    of a new episode that read them. Turn it off only where none does: the step then runs one kinematics
    pass less (on an H200, ~0.05 ms of reach's 1.23 ms step at 4096 worlds). Rewards and command metrics
    are computed before the resets, on poses the physics step refreshed either way."""


def to_jsonable(value: Any) -> Any:
    """A JSON-ready view of a config: callables become ``module:qualname``, dataclasses dicts."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out = {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
        out["type"] = type(value).__name__
        return out
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, enum.Enum):
        return value.name
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    if callable(value):
        return f"{getattr(value, '__module__', '?')}:{getattr(value, '__qualname__', repr(value))}"
    return repr(value)
