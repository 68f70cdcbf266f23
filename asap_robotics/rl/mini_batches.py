"""How one PPO update splits its rollout into mini-batches: shuffled transitions, or whole env trajectories.

The rollout storage holds ``num_steps`` × ``num_envs`` transitions; :func:`flat_sources` views them as
``num_steps·num_envs`` rows, row ``t·num_envs + e`` being env ``e`` at step ``t``, and a mini-batch is the
rows an index tensor selects (:func:`gather`). Two layouts (``SmoothPPO(mini_batch_layout=...)``):

- ``"transitions"`` (rsl-rl's ``mini_batch_generator``): one permutation of all rows per update, each
  mini-batch a slice of it, every epoch walking the same slices. The draw is rsl-rl's own ``randperm``,
  so the order is rsl-rl's.
- ``"trajectories"``: one permutation of the envs per update, each mini-batch all ``num_steps``
  transitions of ``num_envs // num_mini_batches`` of them, time-major (the rows of step 0 first, in the
  permuted env order, then step 1, ...). The state one step earlier in the same env then sits exactly
  ``envs per mini-batch`` rows above, so a method that evaluates the actor on s_{t-1} and s_{t-2} reads
  those rows of the s_t pass instead of a forward of its own (``SmoothPPO.evaluate_actor``): ASAP's actor
  work per transition drops from three rows to (num_steps + 2) / num_steps. The envs left over when
  ``num_mini_batches`` does not divide ``num_envs`` sit out that update, as rsl-rl leaves the rows over.

The PPO terms of a mini-batch do not depend on its layout; their sampling does: a trajectory mini-batch
holds whole, correlated rollouts of fewer envs (rsl-rl's recurrent generator batches the same way).
"""

from __future__ import annotations

from typing import Any, Literal, get_args

import torch
from rsl_rl.storage import RolloutStorage

MiniBatchLayout = Literal["transitions", "trajectories"]

LAYOUTS: tuple[str, ...] = get_args(MiniBatchLayout)


def check_layout(layout: str) -> MiniBatchLayout:
    """``layout`` if it is one of :data:`LAYOUTS`; a one-line ``ValueError`` naming the choices if not."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown mini_batch_layout {layout!r}; choose one of: {', '.join(LAYOUTS)}")
    return layout  # type: ignore[return-value]


def mini_batch_rows(
    layout: MiniBatchLayout, num_steps: int, num_envs: int, num_mini_batches: int, device: str | torch.device
) -> torch.Tensor:
    """(num_mini_batches, rows per mini-batch) the rows of each mini-batch of one update, drawn on the
    device (no host synchronization).

    Args:
        layout: see the module.
        num_steps, num_envs: the rollout's shape.
        num_mini_batches: how many mini-batches an epoch has.
        device: where the rows are drawn (the storage's device).
    """
    if layout == "transitions":
        size = num_steps * num_envs // num_mini_batches
        permutation = torch.randperm(num_mini_batches * size, requires_grad=False, device=device)
        return permutation.view(num_mini_batches, size)
    envs_per_mini_batch = envs_per_trajectory_mini_batch(num_envs, num_mini_batches)
    envs = torch.randperm(num_envs, device=device)[: num_mini_batches * envs_per_mini_batch]
    envs = envs.view(num_mini_batches, 1, envs_per_mini_batch)
    steps = torch.arange(num_steps, device=device).view(1, num_steps, 1)
    return (steps * num_envs + envs).view(num_mini_batches, num_steps * envs_per_mini_batch)


def envs_per_trajectory_mini_batch(num_envs: int, num_mini_batches: int) -> int:
    """How many envs' rollouts one ``"trajectories"`` mini-batch holds; an error if fewer than one."""
    if num_envs < num_mini_batches:
        raise ValueError(
            f"mini_batch_layout 'trajectories' needs at least one env per mini-batch: {num_envs} envs, "
            f"{num_mini_batches} mini-batches; lower num_mini_batches or use 'transitions'"
        )
    return num_envs // num_mini_batches


def flat_sources(storage: RolloutStorage) -> dict[str, Any]:
    """The storage's fields a mini-batch reads, as (num_steps·num_envs, ...) views, keyed by the fields of
    ``RolloutStorage.Batch`` (the advantages apart: rsl-rl's ``compute_returns`` rebinds them)."""
    return {
        "observations": storage.observations.flatten(0, 1),
        "actions": storage.actions.flatten(0, 1),
        "values": storage.values.flatten(0, 1),
        "returns": storage.returns.flatten(0, 1),
        "old_actions_log_prob": storage.actions_log_prob.flatten(0, 1),
        "old_distribution_params": tuple(p.flatten(0, 1) for p in storage.distribution_params),  # type: ignore[union-attr]
    }


def gather(sources: dict[str, Any], advantages: torch.Tensor, rows: torch.Tensor) -> RolloutStorage.Batch:
    """The mini-batch at ``rows`` of :func:`flat_sources` and the flat ``advantages``: the fields of rsl-rl's
    ``mini_batch_generator``."""
    return RolloutStorage.Batch(
        observations=sources["observations"][rows],
        actions=sources["actions"][rows],
        values=sources["values"][rows],
        advantages=advantages[rows],
        returns=sources["returns"][rows],
        old_actions_log_prob=sources["old_actions_log_prob"][rows],
        old_distribution_params=tuple(p[rows] for p in sources["old_distribution_params"]),
    )
