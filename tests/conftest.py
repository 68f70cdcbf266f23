"""Shared fixtures: small reach envs on the Warp CPU device (real MuJoCo-Warp, no mocks)."""

from __future__ import annotations

import dataclasses
import os
import sys
from collections.abc import Callable

import pytest
import torch

# The repository root holds train.py, play.py and the top-level packages.
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import tasks  # noqa: E402
from asap_robotics.config import EnvConfig  # noqa: E402
from asap_robotics.env import Env  # noqa: E402


@pytest.fixture
def reach_env() -> Env:
    return tasks.make_env("reach", num_envs=8, device="cpu", seed=3)


@pytest.fixture
def reach_play_env() -> Env:
    return tasks.make_env("reach", num_envs=8, device="cpu", seed=3, play=True)


def reach_config_with_nan(group_name: str, where: Callable[[Env], torch.Tensor | bool]) -> EnvConfig:
    """Reach's train config whose observation group ``group_name`` gives NaN in its first term where
    ``where(env)`` is true: a ``(num_envs,)`` mask, or one boolean for every world."""
    cfg = tasks.get("reach").env_config(play=False)
    group = cfg.observations[group_name]
    name = next(iter(group.terms))
    healthy = group.terms[name].func
    assert not isinstance(healthy, type), "the wrapper calls the first term as a function, not a Term class"

    def with_nan(env: Env, **params: object) -> torch.Tensor:
        return torch.where(torch.as_tensor(where(env)).reshape(-1, 1), torch.nan, healthy(env, **params))

    group.terms[name] = dataclasses.replace(group.terms[name], func=with_nan)
    return cfg
