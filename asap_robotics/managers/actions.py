"""Actions: the policy output split into the action terms' inputs, processed into targets and applied."""

from __future__ import annotations

from typing import Any

import torch

from asap_robotics.config import ActionConfig
from asap_robotics.env_view import EnvView


class ActionManager:
    """The action terms of an env, in dict order: the policy's action vector is their inputs concatenated."""

    def __init__(self, env: EnvView, configs: dict[str, ActionConfig], num_envs: int, device: str) -> None:
        self.terms: dict[str, Any] = {name: cfg.build(env, name) for name, cfg in configs.items()}
        """The built terms by name."""
        self.slices: dict[str, slice] = {}
        """Each term's slice of the action vector."""
        start = 0
        for name, term in self.terms.items():
            self.slices[name] = slice(start, start + term.dim)
            start += term.dim
        self.num_actions = start
        self.action = torch.zeros(num_envs, self.num_actions, device=device)
        """(num_envs, num_actions) this step's policy output."""
        self.prev_action = torch.zeros_like(self.action)
        """(num_envs, num_actions) the previous step's."""

    def process(self, actions: torch.Tensor) -> None:
        """Take this step's policy output (the last one becomes ``prev_action``) and turn it into targets."""
        self.prev_action.copy_(self.action)
        self.action.copy_(actions)
        for name, term in self.terms.items():
            term.process(self.action[:, self.slices[name]])

    def apply(self) -> None:
        """Write the targets into the simulation's controls (once per env step, before the physics)."""
        for term in self.terms.values():
            term.apply()

    def reset(self, mask: torch.Tensor) -> None:
        """New episodes where ``mask``: the terms forget their state."""
        for term in self.terms.values():
            term.reset(mask)

    def clear(self, mask: torch.Tensor) -> None:
        """Zero the last and previous actions where ``mask`` (a new episode has taken none yet)."""
        keep = (~mask).unsqueeze(-1)
        self.action *= keep
        self.prev_action *= keep
