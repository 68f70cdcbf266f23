"""How one PPO update splits its rollout into mini-batches: shuffled transitions, or whole env trajectories.

The rollout storage holds ``num_steps`` × ``num_envs`` transitions; :class:`PackedRollout` copies them, once
per update, into ``num_steps·num_envs`` rows of one tensor, row ``t·num_envs + e`` being env ``e`` at step
``t``, and a mini-batch is the rows an index tensor selects (:meth:`PackedRollout.gather`). Two layouts
(``SmoothPPO(mini_batch_layout=...)``):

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

import math
from dataclasses import dataclass
from typing import Any

import torch
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from asap_robotics.rl.config import LAYOUTS, MiniBatchLayout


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


PACKED_DTYPES = (torch.float32, torch.bool)
"""Field dtypes that float32 holds exactly, so that they share the packed rollout's one tensor."""


@dataclass(frozen=True)
class Column:
    """Where one field of the rollout sits in :class:`PackedRollout`'s tensor."""

    field: str
    """``RolloutStorage.Batch`` field, or ``observations/<key>``, or ``old_distribution_params/<i>``."""
    start: int
    """First column."""
    shape: tuple[int, ...]
    """Per-transition shape (``()`` for one number per transition)."""
    dtype: torch.dtype
    """The field's own dtype, restored after the gather."""

    @property
    def width(self) -> int:
        return math.prod(self.shape)


def rollout_fields(storage: RolloutStorage) -> dict[str, torch.Tensor]:
    """Every per-transition field a mini-batch reads, as a (num_steps·num_envs, ...) view; row
    ``t·num_envs + e`` is env ``e`` at step ``t``. The advantages are read here, per update: rsl-rl's
    ``compute_returns`` rebinds them."""
    fields = {f"observations/{key}": value.flatten(0, 1) for key, value in storage.observations.items()}
    fields["actions"] = storage.actions.flatten(0, 1)
    fields["values"] = storage.values.flatten(0, 1)
    fields["advantages"] = storage.advantages.flatten(0, 1)
    fields["returns"] = storage.returns.flatten(0, 1)
    fields["old_actions_log_prob"] = storage.actions_log_prob.flatten(0, 1)
    for i, param in enumerate(storage.distribution_params):  # type: ignore[arg-type]
        fields[f"old_distribution_params/{i}"] = param.flatten(0, 1)
    return fields


class PackedRollout:
    """One update's rollout with every field side by side in one (rows, width) float32 tensor, so that a
    mini-batch is one gather of whole rows instead of one gather per field: on a GPU each field's gather
    is a kernel of its own, and reach's 13 of them were a sixth of its captured mini-batch step (H100
    profile). Fields of a dtype float32 cannot hold exactly are gathered on their own.

    :meth:`pack` copies the storage in, once per update; :meth:`gather` returns the mini-batch at some rows
    as rsl-rl's ``RolloutStorage.Batch``, each field a view of the gathered rows in its own dtype and shape.
    The tensor is kept while the rollout's layout stays, so a recorded step that gathers from it stays
    valid (:attr:`signature`).
    """

    def __init__(self) -> None:
        self.packed = torch.empty(0)
        """(rows, width) float32: the packed fields."""
        self.columns: tuple[Column, ...] = ()
        self.loose: dict[str, torch.Tensor] = {}
        """The fields gathered on their own, as the storage's flat views."""
        self.batch_size: tuple[int, ...] = ()
        """The observations' TensorDict batch size per row (``()``)."""

    @property
    def signature(self) -> tuple[Any, ...]:
        """What a step recorded on :meth:`gather` holds: the packed tensor and the loose fields' addresses and
        the columns."""
        loose = tuple((name, t.data_ptr(), tuple(t.shape)) for name, t in self.loose.items())
        return (self.packed.data_ptr(), tuple(self.packed.shape), self.columns, loose)

    def pack(self, storage: RolloutStorage) -> None:
        """Copy this update's rollout in (after ``compute_returns``)."""
        fields = rollout_fields(storage)
        columns, start = [], 0
        for name, value in fields.items():
            if value.dtype in PACKED_DTYPES:
                columns.append(Column(name, start, tuple(value.shape[1:]), value.dtype))
                start += columns[-1].width
        rows = next(iter(fields.values())).shape[0]
        if tuple(columns) != self.columns or self.packed.shape != (rows, start):
            self.columns = tuple(columns)
            self.packed = torch.empty(rows, start, dtype=torch.float32, device=storage.device)
        for column in self.columns:
            self.packed[:, column.start : column.start + column.width].copy_(
                fields[column.field].reshape(rows, -1)
            )
        self.loose = {name: value for name, value in fields.items() if value.dtype not in PACKED_DTYPES}

    def gather(self, rows: torch.Tensor) -> RolloutStorage.Batch:
        """The mini-batch at ``rows`` (row numbers of :func:`rollout_fields`): the fields of rsl-rl's
        ``mini_batch_generator``."""
        gathered = self.packed[rows]
        fields = {name: value[rows] for name, value in self.loose.items()}
        for column in self.columns:
            if column.shape:
                value = gathered[:, column.start : column.start + column.width].unflatten(1, column.shape)
            else:
                value = gathered[:, column.start]
            fields[column.field] = value != 0 if column.dtype == torch.bool else value
        observations = TensorDict(
            {name.split("/", 1)[1]: v for name, v in fields.items() if name.startswith("observations/")},
            batch_size=[rows.shape[0]],
            device=self.packed.device,
        )
        params = [fields[f"old_distribution_params/{i}"] for i in range(self._num_distribution_params())]
        return RolloutStorage.Batch(
            observations=observations,
            actions=fields["actions"],
            values=fields["values"],
            advantages=fields["advantages"],
            returns=fields["returns"],
            old_actions_log_prob=fields["old_actions_log_prob"],
            old_distribution_params=tuple(params),
        )

    def _num_distribution_params(self) -> int:
        names = [c.field for c in self.columns] + list(self.loose)
        return sum(name.startswith("old_distribution_params/") for name in names)
