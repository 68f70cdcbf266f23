"""The speed switches: how a run computes, never what.

Each path is tested equal to the eager one (the env step as one CUDA graph or compiled, the PPO update
replayed from a graph, the smoothness terms graphed or compiled), so a run's results do not depend on
them: a resume may change them, and a comparison ignores them. They are one object here, resolved by the
env and the algorithm against the device (``None``: that device's default) and recorded once in the run's
``config.json``.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass, fields, replace
from typing import Any


@dataclass(frozen=True)
class SpeedSwitches:
    """What ``train.py``'s ``--step-graph``, ``--compile-step``, ``--capture-update`` and ``--compile-terms``
    set."""

    step_graph: bool | None = None
    """Replay the whole env step from one CUDA graph (default: on with CUDA)."""
    compile_step: bool | None = None
    """``torch.compile`` the env step's torch part (default: on with CUDA and Triton)."""
    capture_update: bool | None = None
    """Run each mini-batch step of the PPO update as one recorded CUDA graph (default: on with CUDA)."""
    compile_terms: bool | None = None
    """``torch.compile`` the method's smoothness terms into a few fused kernels, inside the recorded update
    step where that runs (``SmoothPPO(compile_smoothness=...)``; default: only for the eager loop on CUDA)."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SpeedSwitches:
        return cls(**{f.name: getattr(args, f.name) for f in fields(cls)})

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> SpeedSwitches:
        """The switches a ``config.json`` (its start, or one of its ``resumes``) recorded."""
        return cls(**{f.name: record.get(f.name) for f in fields(cls)})

    def over(self, earlier: SpeedSwitches) -> SpeedSwitches:
        """These switches where given, ``earlier``'s (a resumed run's) elsewhere."""
        given = {name: value for name, value in asdict(self).items() if value is not None}
        return replace(earlier, **given)

    def record(self) -> dict[str, bool | None]:
        return asdict(self)


@dataclass(frozen=True)
class UpdateSpeed:
    """The algorithm's settings (``SmoothPPO``'s keyword arguments) that change how fast an update runs,
    not what it computes: a comparison of runs ignores them."""

    capture_update: bool | None = None
    graph_smoothness: bool | None = None
    compile_smoothness: bool | None = None
    compile_mode: str | None = None


UPDATE_SPEED_SETTINGS = frozenset(f.name for f in fields(UpdateSpeed))
"""The names of :class:`UpdateSpeed`'s fields, as they appear in a run's algorithm config."""
