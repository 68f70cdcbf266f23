"""The term managers on a small fake env (plain tensors, no simulation): what each computes, when its
terms run, and what it logs."""

from __future__ import annotations

import math
from typing import Any

import pytest
import torch

from asap_robotics.config import (
    CurriculumTerm,
    EventTerm,
    ObservationGroup,
    ObservationTerm,
    RewardTerm,
    TerminationTerm,
    UniformNoise,
)
from asap_robotics.managers import (
    CurriculumManager,
    EventManager,
    ObservationManager,
    RewardManager,
    TerminationManager,
)
from asap_robotics.mdp.term import Term

N = 4


class FakeEnv:
    """Just what the managers and these terms read."""

    def __init__(self) -> None:
        self.num_envs, self.device = N, "cpu"
        self.value = torch.arange(N, dtype=torch.float32)
        self.common_step_counter = 0
        self.reward_weights: dict[str, float] = {}
        self.initial_reward_weights: dict[str, float] = {}


def value(env: FakeEnv, times: float = 1.0) -> torch.Tensor:
    return env.value * times


def test_rewards_are_weighted_by_dt_summed_per_episode_and_logged_per_second() -> None:
    env = FakeEnv()
    terms = {
        "a": RewardTerm(value, weight=2.0),
        "b": RewardTerm(value, weight=-1.0, params={"times": 3.0}),
        "off": RewardTerm(value, weight=0.0),
    }
    rewards = RewardManager(env, terms, step_dt=0.5, num_envs=N, stateful=[])  # type: ignore[arg-type]
    total = rewards.compute()
    # a: v·2·0.5 = v; b: 3v·(-1)·0.5 = -1.5v
    assert torch.allclose(total, -0.5 * env.value)
    rewards.compute()
    assert torch.allclose(rewards.episode_sums["a"], 2.0 * env.value) and torch.equal(
        rewards.episode_sums["off"], torch.zeros(N)
    )
    ended = torch.tensor([False, False, True, True])
    rewards.record_finished(ended)
    assert torch.equal(
        rewards.episode_sums["a"], torch.tensor([0.0, 2.0, 0.0, 0.0])
    )  # ended ones start again
    log = rewards.log(episode_length_s=10.0)
    # mean over the two ended episodes (v = 2, 3) of 2v, per second of episode
    assert log["Episode_Reward/a"].item() == pytest.approx((4.0 + 6.0) / 2 / 10.0)
    assert math.isnan(rewards.log(episode_length_s=10.0)["Episode_Reward/a"].item())  # none ended since


def test_terminations_split_terminals_from_time_outs_and_log_what_ended_episodes() -> None:
    env = FakeEnv()

    def fell(env: FakeEnv) -> torch.Tensor:
        return env.value >= 2

    def timed_out(env: FakeEnv) -> torch.Tensor:
        return env.value != 1

    manager = TerminationManager(
        env,  # type: ignore[arg-type]
        {"fell": TerminationTerm(fell), "time_out": TerminationTerm(timed_out, time_out=True)},
        stateful=[],
    )
    non_finite = torch.tensor([False, True, False, False])
    terminated, time_outs = manager.compute(non_finite)
    assert terminated.tolist() == [False, True, True, True]
    assert time_outs.tolist() == [True, False, False, False]  # a terminal that also timed out is a terminal
    manager.record_finished(terminated | time_outs)
    log = manager.log()
    assert log["Episode_Termination/non_finite"].item() == pytest.approx(0.25)
    assert log["Episode_Termination/fell"].item() == pytest.approx(0.5)
    assert log["Episode_Termination/time_out"].item() == pytest.approx(0.75)


def column(env: FakeEnv) -> torch.Tensor:
    return env.value.unsqueeze(-1)


def test_observation_groups_apply_noise_only_where_corrupted_then_clip_and_scale() -> None:
    env = FakeEnv()
    terms = {"v": ObservationTerm(column, noise=UniformNoise(10.0, 10.0), clip=(0.0, 11.5), scale=2.0)}
    groups = {"policy": ObservationGroup(terms, enable_corruption=True), "critic": ObservationGroup(terms)}
    noisy = ObservationManager(env, groups, noise=True, stateful=[])  # type: ignore[arg-type]
    assert noisy.compute_group("policy")[:, 0].tolist() == [20.0, 22.0, 23.0, 23.0]  # +10, clipped, ×2
    assert noisy.compute_group("critic")[:, 0].tolist() == [0.0, 2.0, 4.0, 6.0]
    quiet = ObservationManager(env, groups, noise=False, stateful=[])  # type: ignore[arg-type]
    assert torch.equal(quiet.compute_group("policy"), quiet.compute_group("critic"))
    assert set(quiet.compute(N, "cpu").keys()) == {"policy", "critic"}


class Pushes(Term):
    def __init__(self, env: Any) -> None:
        super().__init__(env)
        self.fired = torch.zeros(N, dtype=torch.long)

    def __call__(self, env: Any, mask: torch.Tensor) -> None:
        self.fired += mask.long()


def test_interval_events_fire_each_world_after_its_waiting_time_and_draw_a_new_one() -> None:
    env = FakeEnv()
    stateful: list[Term] = []
    events = {"push": EventTerm(Pushes, mode="interval", interval_range_s=(1.0, 1.0))}
    manager = EventManager(env, events, N, stateful)  # type: ignore[arg-type]
    pushes = stateful[0]
    assert isinstance(pushes, Pushes)
    manager.restart_intervals(torch.tensor([True, True, False, False]))  # the others wait 0 s
    manager.apply_intervals(0.6)
    assert pushes.fired.tolist() == [0, 0, 1, 1]
    manager.apply_intervals(0.6)
    assert pushes.fired.tolist() == [1, 1, 1, 1]
    with pytest.raises(ValueError, match="interval event 'bad' needs interval_range_s"):
        EventManager(env, {"bad": EventTerm(Pushes, mode="interval")}, N, [])  # type: ignore[arg-type]


def test_curriculum_terms_run_by_mode_and_not_at_all_when_frozen() -> None:
    env = FakeEnv()
    calls: list[str] = []

    def per_step(env: FakeEnv) -> None:
        calls.append("step")

    def at_episode_end(env: FakeEnv, done: torch.Tensor) -> None:
        calls.append(f"end {int(done.sum())}")

    terms = {"s": CurriculumTerm(per_step), "e": CurriculumTerm(at_episode_end, mode="episode_end")}
    manager = CurriculumManager(env, terms, frozen=False, stateful=[])  # type: ignore[arg-type]
    manager.episodes_end(torch.tensor([True, False, True, False]))
    manager.after_step()
    assert calls == ["end 2", "step"]
    frozen = CurriculumManager(env, terms, frozen=True, stateful=[])  # type: ignore[arg-type]
    frozen.episodes_end(torch.ones(N, dtype=torch.bool))
    frozen.after_step()
    assert calls == ["end 2", "step"]
