"""Task registry: ``tasks.make_env(name, ...)`` builds a task's env; ``tasks.get(name)`` gives its configs.

Each task lives in one file that defines ``env_config(play)`` (its MDP) and ``agent_config()`` (its PPO
settings and smoothness λ), built from the shared terms in ``asap_robotics.mdp``. What the tools around
training need to know about a task (its camera, the extra columns of the comparison table, which action
dims drive joints) is in its registry entry here, not in tables inside those tools.

:func:`make_env` is the one way an env of a registered task is built: train, play, evaluation and the
benchmark all go through it. Importing the registry loads no simulator (MuJoCo-Warp, Warp, torch), so that
the command lines can parse and check their arguments in well under a second.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from types import ModuleType
from typing import TYPE_CHECKING

from asap_robotics.camera import Camera
from robots import allegro, anymal_c, franka

if TYPE_CHECKING:
    from asap_robotics.config import EnvConfig
    from asap_robotics.env import Env
    from asap_robotics.rl.config import AgentConfig


@dataclass(frozen=True)
class ReportColumn:
    """An extra column of ``play.py compare``'s table: an episode mean of a command metric."""

    header: str
    """Column header in ``table.md`` (with its unit)."""
    key: str
    """Column name in ``table.csv`` and ``compare.json``."""
    metric: str
    """``"<command>/<metric>"`` of the evaluation report."""
    scale: float = 1.0
    """Factor from the metric's unit to the column's (m -> cm: 100)."""


@dataclass(frozen=True)
class ThroughputReference:
    """A published or measured training throughput of a comparable task elsewhere, for the benchmark's
    table (``python -m asap_robotics.bench``)."""

    name: str
    """What was measured, and with what."""
    num_envs: int
    card: str
    stepping_env_steps_per_s: float | None
    """Env steps/s of collection alone, where given."""
    training_env_steps_per_s: float
    """Env steps/s including the update."""
    source: str
    """Published, or measured (and where)."""


@dataclass(frozen=True)
class Task:
    """A registered task."""

    name: str
    """Registry name, as given to ``--task``."""
    isaac_lab_id: str
    """The Isaac Lab task it replicates."""
    num_envs: int
    """Worlds of the reference setup."""
    module: str
    """The module defining ``env_config(play)`` and ``agent_config()``."""
    camera: Camera = field(default_factory=lambda: Camera(follow_robot=True))
    """How videos frame the scene."""
    report_columns: tuple[ReportColumn, ...] = ()
    """Extra columns of the comparison table, after re and sm."""
    joint_action_dims: tuple[int, ...] = ()
    """The action dims that drive a joint (not a gripper switch): the Δa plot offers these, the first by
    default. Empty means every dim."""
    action_labels: tuple[str, ...] = ()
    """A name per action dim, for plot labels (empty: ``action k``)."""
    paper_results: dict[str, tuple[float, float]] = field(default_factory=dict)
    """The ASAP paper's Table 4 (Isaac Lab, rl_games PPO) for this task: algo -> (re, sm)."""
    throughput_references: tuple[ThroughputReference, ...] = ()
    """Training throughputs of comparable tasks elsewhere, beside ours in the benchmark's table."""

    def _load(self) -> ModuleType:
        return importlib.import_module(self.module)

    @property
    def env_config(self) -> Callable[..., EnvConfig]:
        return self._load().env_config

    @property
    def agent_config(self) -> Callable[[], AgentConfig]:
        return self._load().agent_config

    def action_label(self, dim: int) -> str:
        return self.action_labels[dim] if dim < len(self.action_labels) else f"action {dim}"


FRANKA_ARM_LABELS = franka.ARM_JOINTS
ALLEGRO_NAMES = allegro.ISAAC_LAB_NAMES
ANYMAL_JOINTS = anymal_c.JOINTS

TASKS: dict[str, Task] = {
    "reach": Task(
        "reach",
        "Isaac-Reach-Franka-v0",
        4096,
        "tasks.reach",
        # The arm from the front right, framing its base and the whole command box (x 0.35-0.65, y ±0.2,
        # z 0.15-0.5 m in the base frame).
        camera=Camera(lookat=(0.35, 0.0, 0.4), distance=1.5, azimuth=120.0, elevation=-20.0),
        report_columns=(ReportColumn("ee error (cm)", "ee_error_cm", "ee_pose/position_error", 100.0),),
        joint_action_dims=tuple(range(7)),
        action_labels=FRANKA_ARM_LABELS,
        paper_results={"ppo": (0.380, 0.959), "asap": (0.525, 0.658)},
    ),
    "lift": Task(
        "lift",
        "Isaac-Lift-Cube-Franka-v0",
        4096,
        "tasks.lift",
        # The table from the front right: the cube's start area (x 0.4-0.6, y ±0.25) and the targets above.
        camera=Camera(lookat=(0.45, 0.0, 0.2), distance=1.6, azimuth=140.0, elevation=-22.0),
        report_columns=(
            ReportColumn("cube–goal error (cm)", "goal_error_cm", "object_pose/position_error", 100.0),
        ),
        joint_action_dims=tuple(range(7)),
        action_labels=(*FRANKA_ARM_LABELS, "gripper"),
        paper_results={"ppo": (136.1, 2.315), "asap": (134.0, 0.926)},
    ),
    "repose": Task(
        "repose",
        "Isaac-Repose-Cube-Allegro-v0",
        8192,
        "tasks.repose",
        # The palm from the side, with the goal marker beside the hand (at -x).
        camera=Camera(lookat=(-0.08, 0.02, 0.53), distance=0.75, azimuth=200.0, elevation=-35.0),
        report_columns=(
            ReportColumn("orientation error (rad)", "orientation_error", "object_pose/orientation_error"),
            ReportColumn("goals reached", "consecutive_success", "object_pose/consecutive_success"),
        ),
        joint_action_dims=tuple(range(16)),
        action_labels=tuple(f"{name} ({joint})" for joint, name in ALLEGRO_NAMES.items()),
        paper_results={"ppo": (31.90, 2.658), "asap": (32.82, 2.363)},
        throughput_references=(
            ThroughputReference(
                "Isaac Lab Shadow-hand repose, rsl-rl", 8192, "RTX 4090", None, 170e3, "published"
            ),
        ),
    ),
    "anymal_rough": Task(
        "anymal_rough",
        "Isaac-Velocity-Rough-Anymal-C-v0",
        4096,
        "tasks.anymal_rough",
        camera=Camera(distance=3.0, azimuth=135.0, elevation=-25.0, follow_robot=True),
        report_columns=(
            ReportColumn("xy velocity error (m/s)", "vel_xy_error", "base_velocity/error_vel_xy"),
            ReportColumn("yaw rate error (rad/s)", "vel_yaw_error", "base_velocity/error_vel_yaw"),
        ),
        joint_action_dims=tuple(range(12)),
        action_labels=ANYMAL_JOINTS,
        paper_results={"ppo": (16.69, 3.502), "asap": (16.09, 2.861)},
        throughput_references=(
            ThroughputReference("Isaac Lab G1 rough, rsl-rl", 4096, "RTX 4090", None, 82e3, "published"),
            ThroughputReference(
                "mjlab 1.6.0 Go1 rough terrain",
                4096,
                "H100",
                82e3,
                73e3,
                "measured here by an earlier session",
            ),
        ),
    ),
}


def get(name: str) -> Task:
    """The task registered as ``name``; a one-line error naming the choices otherwise."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose one of: {', '.join(TASKS)}")
    return TASKS[name]


def make_env(
    task: str,
    num_envs: int | None = None,
    device: str = "auto",
    seed: int = 0,
    play: bool = False,
    observation_noise: bool | None = None,
    capture_step: bool | None = None,
    compile_step: bool | None = None,
    configure: Callable[[EnvConfig], None] | None = None,
    evaluation: bool = False,
) -> Env:
    """Build the env of a registered task.

    Args:
        task: Registry name (``"reach"``).
        num_envs: Parallel worlds; the task's reference count when ``None``.
        device: ``"auto"`` (CUDA when present), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
        seed: Seed of the env's random draws.
        play: Evaluation variant of the task (the task's play config, e.g. no pushes).
        observation_noise: Force policy observation noise on or off (default: off in play, on otherwise).
        capture_step: Replay the whole env step from one CUDA graph (default: on CUDA).
        compile_step: ``torch.compile`` the step's torch part (default: on CUDA with Triton).
        configure: Edits the task's env config in place before the env is built (e.g. train.py sets the
            log interval to the rollout length; tests shrink buffers).
        evaluation: Every curriculum frozen at its start (see :class:`Env`).
    """
    from asap_robotics.env import Env  # the simulator stack: not needed to name, list or describe tasks

    spec = get(task)
    cfg = spec.env_config(play=play)
    if configure is not None:
        configure(cfg)
    return Env(
        cfg,
        num_envs or spec.num_envs,
        device=device,
        seed=seed,
        play=play,
        observation_noise=observation_noise,
        capture_step=capture_step,
        compile_step=compile_step,
        evaluation=evaluation,
    )
