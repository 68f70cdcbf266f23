"""How a manager turns a term's config into what it calls each step."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from asap_robotics.env_view import EnvView
from asap_robotics.mdp.term import Term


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
