"""Commands: goals a policy is asked to follow (poses, orientations, velocities), resampled on timers."""

from __future__ import annotations

from typing import Any

import torch

from asap_robotics.config import CommandConfig
from asap_robotics.env_view import EnvView


class CommandManager:
    """The command terms of an env; terms read them as ``env.commands[name]``."""

    def __init__(self, env: EnvView, configs: dict[str, CommandConfig]) -> None:
        self.terms: dict[str, Any] = {name: cfg.build(env, name) for name, cfg in configs.items()}
        """The built commands by name."""

    def update_metrics(self) -> None:
        """Measure each command's tracking error on the state the step's action led to."""
        for command in self.terms.values():
            command.update_metrics()

    def step(self, dt: float) -> None:
        """Advance the resampling timers by ``dt`` and resample where they ran out."""
        for command in self.terms.values():
            command.step(dt)

    def reset(self, mask: torch.Tensor) -> None:
        for command in self.terms.values():
            command.reset(mask)

    def follow_state(self) -> None:
        """Let every command recompute what it derives from the current state (``Command.follow_state``)."""
        for command in self.terms.values():
            command.follow_state()

    def log(self) -> dict[str, torch.Tensor]:
        """``Metrics/<command>/<metric>``: each metric's mean over the worlds."""
        return {
            f"Metrics/{name}/{metric}": value.mean()
            for name, command in self.terms.items()
            for metric, value in command.metrics.items()
        }
