"""Rewards: Σ term · weight · dt each step, with each term's sum over the episode for the logs."""

from __future__ import annotations

from typing import Any

import torch

from asap_robotics.config import RewardTerm
from asap_robotics.env_view import EnvView
from asap_robotics.managers.binding import bind, per_ended_episode
from asap_robotics.mdp.term import Term


class RewardManager:
    """The reward terms of an env, their current weights and their per-episode sums."""

    def __init__(
        self, env: EnvView, terms: dict[str, RewardTerm], step_dt: float, num_envs: int, stateful: list[Term]
    ) -> None:
        self._env = env
        self.step_dt = step_dt
        self.initial_weights = {name: term.weight for name, term in terms.items()}
        """The weights the task's config gives the terms."""
        self.weights = dict(self.initial_weights)
        """Their current weights, which a curriculum term may change."""
        self._terms: dict[str, Any] = {
            name: bind(env, t.func, t.params, stateful) for name, t in terms.items()
        }
        device = env.device
        # One tensor per statistic, a column per term: the step touches each with a few kernels, not a few
        # per term.
        self._sums = torch.zeros(num_envs, len(terms), device=device)
        self.episode_sums = {name: self._sums[:, i] for i, name in enumerate(terms)}
        """Each term's weighted sum over the running episode, ``(num_envs,)`` per term."""
        self._finished = torch.zeros((), device=device)
        self._finished_reward = torch.zeros(len(terms), device=device)

    def compute(self) -> torch.Tensor:
        """This step's reward ``(num_envs,)``; each term's share is added to its episode sum."""
        total = torch.zeros(self._env.num_envs, device=self._env.device)
        for name in self._terms:
            weight = self.weights[name]
            if weight == 0.0:
                continue
            value = self._terms[name](self._env) * (weight * self.step_dt)
            self.episode_sums[name] += value
            total += value
        return total

    def record_finished(self, mask: torch.Tensor) -> None:
        """The episodes ending where ``mask``: their sums go to the log, and start again from zero."""
        done = mask.float().unsqueeze(-1)
        self._finished += done.sum()
        self._finished_reward += (self._sums * done).sum(0)
        self._sums.mul_(1.0 - done)

    def log(self, episode_length_s: float) -> dict[str, torch.Tensor]:
        """``Episode_Reward/<term>``: the mean per second of episode over the episodes ended since the last
        call (NaN where none did), as Isaac Lab logs it; the counts start again."""
        log = per_ended_episode(
            "Episode_Reward", list(self._terms), self._finished_reward, self._finished, per=episode_length_s
        )
        self._finished.zero_()
        self._finished_reward.zero_()
        return log
