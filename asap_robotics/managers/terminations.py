"""Terminations: which episodes end this step, as terminals or as time-outs."""

from __future__ import annotations

from typing import Any

import torch

from asap_robotics.config import TerminationTerm
from asap_robotics.env_view import EnvView
from asap_robotics.managers.binding import bind, per_ended_episode
from asap_robotics.mdp.term import Term

NON_FINITE = "non_finite"
"""The env's own termination: a world whose state blew up."""


class TerminationManager:
    """The termination terms of an env, and how often each ended an episode."""

    def __init__(self, env: EnvView, terms: dict[str, TerminationTerm], stateful: list[Term]) -> None:
        self._env = env
        self._configs = terms
        self._terms: dict[str, Any] = {
            name: bind(env, t.func, t.params, stateful) for name, t in terms.items()
        }
        self.names = [NON_FINITE, *terms]
        """Every termination, the env's own first."""
        self.last: dict[str, torch.Tensor] = {}
        """Each termination's ``(num_envs,)`` bool of the last step (empty before the first)."""
        device = env.device
        self._finished = torch.zeros((), device=device)
        self._finished_by = torch.zeros(len(self.names), device=device)

    def compute(self, non_finite: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(terminated, time_outs)``, bool ``(num_envs,)`` each; a world both terminated and timed out is a
        terminal (no bootstrapping through it)."""
        terminated = non_finite.clone()
        time_outs = torch.zeros_like(non_finite)
        self.last = {NON_FINITE: non_finite}
        for name, term in self._configs.items():
            hit = self._terms[name](self._env)
            self.last[name] = hit
            if term.time_out:
                time_outs |= hit
            else:
                terminated |= hit
        return terminated, time_outs & ~terminated

    def record_finished(self, mask: torch.Tensor) -> None:
        """Count what ended the episodes ending where ``mask``."""
        self._finished += mask.float().sum()
        if self.last:  # empty before the first step
            hits = torch.stack([self.last[name] for name in self.names], dim=-1)
            self._finished_by += (hits & mask.unsqueeze(-1)).sum(0)

    def log(self) -> dict[str, torch.Tensor]:
        """``Episode_Termination/<name>``: the share of the episodes ended since the last call that it
        ended (NaN where none ended); the counts start again."""
        log = per_ended_episode("Episode_Termination", list(self.names), self._finished_by, self._finished)
        self._finished.zero_()
        self._finished_by.zero_()
        return log
