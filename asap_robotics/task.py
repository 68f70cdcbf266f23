"""What a task file registers: :class:`Task`, its MDP and PPO settings plus what the tools around training
need to know about it (camera, report columns, the paper's numbers), so that none of those tools keeps a
table of tasks.

A task file under ``tasks/`` ends with ``TASK = Task(...)``; ``tasks.get(name)`` imports it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from asap_robotics.camera import Camera

if TYPE_CHECKING:
    from asap_robotics.config import EnvConfig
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
    """A registered task: the ``TASK`` of its file under ``tasks/``."""

    name: str
    """Registry name, as given to ``--task``: the name of its file under ``tasks/``."""
    isaac_lab_id: str
    """The Isaac Lab task it replicates."""
    num_envs: int
    """Worlds of the reference setup."""
    env_config: Callable[..., EnvConfig]
    """``env_config(play=False)``: its MDP; ``play`` the evaluation variant (e.g. no pushes)."""
    agent_config: Callable[[], AgentConfig]
    """Its PPO settings and each smoothness method's λ."""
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
    paper_order: int = 0
    """Its row in the paper's Table 4, where tables of every task list it (reach 0 ... ANYmal 3)."""
    throughput_references: tuple[ThroughputReference, ...] = ()
    """Training throughputs of comparable tasks elsewhere, beside ours in the benchmark's table."""

    def action_label(self, dim: int) -> str:
        return self.action_labels[dim] if dim < len(self.action_labels) else f"action {dim}"
