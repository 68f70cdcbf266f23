"""How a manager turns a term's config into what it calls each step."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import torch

from asap_robotics.env_view import EnvView
from asap_robotics.mdp.term import Term


def per_ended_episode(
    prefix: str, names: list[str], totals: torch.Tensor, count: torch.Tensor, per: float = 1.0
) -> dict[str, torch.Tensor]:
    """``<prefix>/<name>``: each term's total over the episodes ended since the last log, divided by their
    ``count`` times ``per`` (NaN where none ended), kept on the device."""
    nan = torch.full((), float("nan"), device=count.device)
    means = totals / (count.clamp(min=1.0) * per)
    return {
        f"{prefix}/{name}": torch.where(count > 0, mean, nan) for name, mean in zip(names, means, strict=True)
    }


def bind(
    env: EnvView, func: Callable[..., Any] | type[Term], params: dict[str, Any], stateful: list[Term]
) -> Any:
    """A term's callable: a class term built here (and appended to ``stateful``, whose terms the env resets
    with the episodes), a function with its parameters bound."""
    if isinstance(func, type):
        if not issubclass(func, Term):
            raise TypeError(f"a class used as a term must subclass asap_robotics.mdp.Term, got {func}")
        term = func(env, **params)
        stateful.append(term)
        return term
    return functools.partial(func, **params)
