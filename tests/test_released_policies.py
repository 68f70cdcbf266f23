"""Every policy released under results/ still loads with the current code and acts in its task's env, so
that ``python play.py results/<task>/<run>`` keeps working for users who do not train."""

from __future__ import annotations

import glob
import os

import pytest
import torch

from asap_robotics.evaluate import load_policy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RELEASED = sorted(
    {
        os.path.relpath(os.path.dirname(path), ROOT)
        for path in glob.glob(os.path.join(ROOT, "results", "**", "model_*.pt"), recursive=True)
    }
)


def test_the_main_tasks_have_released_policies() -> None:
    released_tasks = {path.split(os.sep)[1] for path in RELEASED}
    assert {"reach", "lift", "repose", "anymal_rough"} <= released_tasks, RELEASED


@pytest.mark.parametrize("run", RELEASED)
def test_a_released_policy_loads_and_acts(run: str) -> None:
    policy = load_policy(os.path.join(ROOT, run), device="cpu")
    assert policy.iteration > 0
    with torch.inference_mode():  # no env step: a fresh CI machine would compile each model's kernels
        obs = policy.env.get_observations()
        actions = policy.act(obs, deterministic=True)
        sampled = policy.act(obs, deterministic=False)
    assert actions.shape == sampled.shape == (1, policy.env.num_actions)
    assert torch.isfinite(actions).all() and not torch.equal(actions, sampled)
