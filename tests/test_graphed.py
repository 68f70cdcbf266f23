"""The bookkeeping of losses replayed from CUDA graphs, on the CPU: what is recorded, from what, and when.

The CUDA recording itself needs a GPU; the bench checks the replayed ASAP terms and gradients against the
eager ones there (``checks.smoothness_graph_difference``). Here a capture that returns the bound call
unchanged stands in for ``torch.cuda.make_graphed_callables``, so that everything around it runs for real.
"""

from __future__ import annotations

import copy
import warnings

import pytest
import torch
from torch import nn

from asap_robotics.rl.asap import asap_pass_losses
from asap_robotics.rl.graphed import BoundCall, GraphedLoss

ACTIONS, HIDDEN = 3, 5


def head_and_asap_terms(
    stacked: torch.Tensor,
    hidden: torch.Tensor,
    head: nn.Module,
    starts: tuple[int, int, int],
    valid_t1: torch.Tensor,
    valid_t2: torch.Tensor,
    form: str,
    eps: float,
) -> dict[str, torch.Tensor]:
    """ASAP's terms with a predictor head applied inside the region: a loss with tensors, a module and
    constants among its arguments, as a region may have."""
    return asap_pass_losses(stacked, head(hidden), starts, valid_t1, valid_t2, form, eps)  # type: ignore[arg-type]


class RecordingCapture:
    """Keeps what each recording was given and returns the bound call as it is."""

    def __init__(self) -> None:
        self.calls: list[tuple[BoundCall, tuple[torch.Tensor, ...]]] = []

    def __call__(self, bound: nn.Module, samples: tuple[torch.Tensor, ...]) -> nn.Module:
        self.calls.append((bound, samples))  # type: ignore[arg-type]
        return bound


def asap_inputs(batch: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    stacked = torch.randn(3 * batch, ACTIONS, generator=generator).requires_grad_()
    hidden = torch.randn(3 * batch, HIDDEN, generator=generator).requires_grad_()
    valid_t1 = torch.rand(batch, generator=generator) > 0.3
    return stacked, hidden, valid_t1, valid_t1 & (torch.rand(batch, generator=generator) > 0.3)


def starts(batch: int) -> tuple[int, int, int]:
    """The first rows of s_t, s_{t-1}, s_{t-2} in a pass of three blocks."""
    return (0, batch, 2 * batch)


def terms_and_gradients(loss, head: nn.Linear, batch: int = 8) -> tuple[dict, list[torch.Tensor]]:
    stacked, hidden, valid_t1, valid_t2 = asap_inputs(batch)
    terms = loss(stacked, hidden, head, starts(batch), valid_t1, valid_t2, "reference", 1e-4)
    sum(terms.values()).backward()
    grads = [g for g in (stacked.grad, hidden.grad, head.weight.grad, head.bias.grad) if g is not None]
    assert len(grads) == 4, "every input and parameter of the head gets a gradient"
    return terms, grads


def test_bound_call_routes_tensors_modules_and_constants_to_their_places() -> None:
    head = nn.Linear(HIDDEN, ACTIONS)
    capture = RecordingCapture()
    graphed = GraphedLoss(head_and_asap_terms, capture=capture)
    replayed_terms, replayed_grads = terms_and_gradients(graphed, head)
    eager_head = copy.deepcopy(head)
    eager_terms, eager_grads = terms_and_gradients(head_and_asap_terms, eager_head)

    for name, value in eager_terms.items():
        assert torch.equal(replayed_terms[name], value), name
    for replayed, eager in zip(replayed_grads, eager_grads, strict=True):
        assert eager is not None and eager.abs().sum() > 0
        assert torch.equal(replayed, eager)
    # The head is a submodule of the bound call, so its parameters are on the graphed input surface.
    ((bound, samples),) = capture.calls
    assert list(bound.parameters()) == list(head.parameters())
    assert [sample.shape for sample in samples] == [(24, ACTIONS), (24, HIDDEN), (8,), (8,)]


def test_recording_is_from_copies_with_the_callers_requires_grad() -> None:
    capture = RecordingCapture()
    graphed = GraphedLoss(head_and_asap_terms, capture=capture)
    stacked, hidden, valid_t1, valid_t2 = asap_inputs(4)
    graphed(stacked, hidden, nn.Linear(HIDDEN, ACTIONS), starts(4), valid_t1, valid_t2, "reference", 1e-4)
    ((_, samples),) = capture.calls
    for sample, real in zip(samples, (stacked, hidden, valid_t1, valid_t2), strict=True):
        assert sample is not real and sample.data_ptr() != real.data_ptr()
        assert torch.equal(sample, real.detach()) and sample.requires_grad == real.requires_grad
        assert sample.grad_fn is None  # a leaf: recording does not reach into the caller's graph


def test_one_recording_per_signature_and_constants() -> None:
    weights = {"asap_L_S": 1.0}
    capture = RecordingCapture()
    graphed = GraphedLoss(head_and_asap_terms, constants=lambda: tuple(weights.items()), capture=capture)
    head = nn.Linear(HIDDEN, ACTIONS)

    def call(batch: int, form: str = "reference", module: nn.Module = head) -> None:
        stacked, hidden, valid_t1, valid_t2 = asap_inputs(batch, seed=batch)
        graphed(stacked, hidden, module, starts(batch), valid_t1, valid_t2, form, 1e-4)

    call(8)
    call(8)  # same signature, new values: a replay
    assert len(capture.calls) == 1
    call(16)  # another mini-batch size
    call(8, form="paper")  # another constant argument
    call(8, module=nn.Linear(HIDDEN, ACTIONS))  # another head
    weights["asap_L_S"] = 0.5  # λ the graphs would hold as a constant
    call(8)
    assert len(capture.calls) == 5
    call(16)
    assert len(capture.calls) == 6  # λ is part of every signature
    assert len(graphed.graphs) == 6


def test_a_failed_recording_warns_once_and_runs_eagerly() -> None:
    def failing_capture(bound: nn.Module, samples: tuple[torch.Tensor, ...]) -> nn.Module:
        raise RuntimeError("operation not permitted when stream is capturing")

    graphed = GraphedLoss(head_and_asap_terms, capture=failing_capture)
    head = nn.Linear(HIDDEN, ACTIONS)
    with pytest.warns(UserWarning, match="CUDA-graph recording of head_and_asap_terms failed.*capturing"):
        terms, grads = terms_and_gradients(graphed, head)
    eager_terms, eager_grads = terms_and_gradients(head_and_asap_terms, copy.deepcopy(head))
    assert all(torch.equal(terms[name], value) for name, value in eager_terms.items())
    assert all(torch.equal(a, b) for a, b in zip(grads, eager_grads, strict=True))
    assert isinstance(graphed.failed, RuntimeError) and not graphed.graphs
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        terms_and_gradients(graphed, head)  # no second warning, no second attempt
