"""Observations: per group, each term computed -> noise -> clip -> scale, then concatenated."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict

from asap_robotics.config import ObservationGroup
from asap_robotics.env_view import EnvView
from asap_robotics.managers.binding import bind
from asap_robotics.mdp.term import Term


class ObservationManager:
    """The observation groups of an env (one rsl-rl observation group each)."""

    def __init__(
        self, env: EnvView, groups: dict[str, ObservationGroup], noise: bool, stateful: list[Term]
    ) -> None:
        """``noise``: whether the groups with ``enable_corruption`` get their terms' noise."""
        self._env = env
        self.groups = groups
        self.noise = noise
        self._terms: dict[str, dict[str, Any]] = {
            group_name: {
                name: bind(env, term.func, term.params, stateful) for name, term in group.terms.items()
            }
            for group_name, group in groups.items()
        }

    def term(self, group: str, name: str) -> Any:
        """The bound term ``name`` of ``group`` (a class term's instance, or the function with its params)."""
        return self._terms[group][name]

    def compute_group(self, name: str) -> torch.Tensor:
        """Group ``name``'s observation, ``(num_envs, dim)``."""
        group = self.groups[name]
        noisy = group.enable_corruption and self.noise
        parts = []
        for term_name, term in group.terms.items():
            x = self._terms[name][term_name](self._env)
            if noisy and term.noise is not None:
                x = term.noise(x)
            if term.clip is not None:
                x = x.clamp(*term.clip)
            if term.scale is not None:
                x = x * term.scale
            parts.append(x)
        return torch.cat(parts, dim=-1)

    def compute(self, num_envs: int, device: str) -> TensorDict:
        """Every group, as rsl-rl's observation TensorDict."""
        groups = {name: self.compute_group(name) for name in self.groups}
        return TensorDict(groups, batch_size=[num_envs], device=device)
