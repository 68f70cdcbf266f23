"""Curriculum: changes to the MDP driven by training progress (reward weights, terrain levels)."""

from __future__ import annotations

from typing import Any

import torch

from asap_robotics.config import CurriculumTerm
from asap_robotics.env_view import EnvView
from asap_robotics.managers.binding import bind
from asap_robotics.mdp.term import Term


class CurriculumManager:
    """The curriculum terms of an env: ``"step"`` ones run on the host after every env step (they read the
    step counter), ``"episode_end"`` ones inside the step, for the worlds whose episodes end, before their
    reset. ``frozen`` (an evaluation env) runs neither."""

    def __init__(
        self, env: EnvView, terms: dict[str, CurriculumTerm], frozen: bool, stateful: list[Term]
    ) -> None:
        self._env = env
        self.frozen = frozen
        self._terms: dict[str, Any] = {
            name: bind(env, t.func, t.params, stateful) for name, t in terms.items()
        }
        self._per_step = [self._terms[name] for name, t in terms.items() if t.mode == "step"]
        self._at_episode_end = [self._terms[name] for name, t in terms.items() if t.mode == "episode_end"]

    def after_step(self) -> None:
        if not self.frozen:
            for term in self._per_step:
                term(self._env)

    def episodes_end(self, done: torch.Tensor) -> None:
        """The episodes ending where ``done`` are judged before the reset erases them."""
        if not self.frozen:
            for term in self._at_episode_end:
                term(self._env, done)
