"""The base of stateful terms: a class given as the ``func`` of an observation, reward, termination or
event term, for what a plain function cannot do well.

A plain function ``func(env, **params)`` runs its whole body every step. A class term is built once,
``Term(env, **params)``, where it resolves names to indices and allocates its buffers; every step it is
called as ``term(env)`` (events: ``term(env, mask)``), and ``reset(mask)`` runs when the worlds in
``mask`` start a new episode. Building index tensors in a step would also break the recorded step graph,
which replays fixed memory: state is updated in place.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from asap_robotics.env_view import EnvView

__all__ = ["Term"]


class Term:
    """Subclass and implement ``__call__``; ``reset`` if the term keeps per-episode state."""

    def __init__(self, env: EnvView, **params: Any) -> None:
        self.env = env

    def __call__(self, env: EnvView, *args: Any) -> Any:
        raise NotImplementedError

    def reset(self, mask: torch.Tensor) -> None:
        """Forget the state of the worlds where ``mask`` is true (a new episode starts there)."""
