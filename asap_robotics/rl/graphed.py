"""A loss function replayed from CUDA graphs, forward and backward, one pair of graphs per call signature.

A smoothness method's terms are a few dozen tiny element-wise kernels, forward and backward. On a GPU
the PPO update is bound by the host launching kernels (the H200 profile: a mini-batch is ~1 ms of GPU
work in ~8 ms of wall time), so what the terms cost is their launches, not their arithmetic. Replayed from
graphs (``torch.cuda.make_graphed_callables``), the forward is a copy per tensor input and one graph
launch, the backward one grad copy and one graph launch, whatever the number of kernels inside.
``torch.compile`` fuses the kernels instead, but its runtime wrappers and Triton launches cost about as
much host time as the eager kernels they replace (1.5 ms per mini-batch on the H200).

:class:`GraphedLoss` records lazily, on the first call of each signature: the shapes, dtypes and
``requires_grad`` of the tensor arguments, the modules passed (their parameters become inputs of the
graphs, so their gradients flow) and every other argument by value, plus whatever ``constants`` returns
(a method's λ, which the graphs hold as constants). A new signature records a new pair; an old one
replays. The graph's outputs live in static memory that the next replay overwrites: a caller uses them
before the next call, as one optimizer step per mini-batch does.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Hashable
from typing import Any

import torch
from torch import nn

Capture = Callable[[nn.Module, tuple[torch.Tensor, ...]], nn.Module]
"""How a bound call is turned into its graphed version: ``torch.cuda.make_graphed_callables``'s signature."""


class BoundCall(nn.Module):
    """``function(*args)`` with its tensor arguments left open: ``forward(*tensors)``.

    The modules among ``args`` are submodules, so that their parameters are part of the graphed input
    surface; every other non-tensor argument is fixed.
    """

    def __init__(self, function: Callable[..., Any], args: tuple[Any, ...]) -> None:
        super().__init__()
        self.function = function
        self.bound_modules = nn.ModuleList(arg for arg in args if isinstance(arg, nn.Module))
        self._template = [None if isinstance(arg, torch.Tensor) else arg for arg in args]
        self._open = [i for i, arg in enumerate(args) if isinstance(arg, torch.Tensor)]

    def forward(self, *tensors: torch.Tensor) -> Any:
        args = list(self._template)
        for position, tensor in zip(self._open, tensors, strict=True):
            args[position] = tensor
        return self.function(*args)


def signature(args: tuple[Any, ...]) -> tuple[Hashable, ...]:
    """What a recorded graph pair depends on; a module by identity (the bound call keeps it alive)."""
    key: list[Hashable] = []
    for arg in args:
        if isinstance(arg, torch.Tensor):
            key.append(("tensor", tuple(arg.shape), arg.dtype, arg.device, arg.requires_grad))
        elif isinstance(arg, nn.Module):
            key.append(("module", id(arg)))
        else:
            key.append(("value", arg))
    return tuple(key)


class GraphedLoss:
    """``function`` (pure tensor arithmetic, positional arguments) replayed from CUDA graphs.

    Args:
        function: returns a dict of tensors; takes tensors, modules and hashable constants, positionally.
        constants: what else the function reads at call time and the graphs would freeze (a method's λ);
            a changed value records anew.
        capture: ``torch.cuda.make_graphed_callables`` (what tests of the bookkeeping may replace).

    Where recording fails (an op that cannot be captured, autocast with its cache on), a warning names
    the error once and the function runs eagerly from then on: the same numbers, more launches.
    """

    def __init__(
        self,
        function: Callable[..., dict[str, torch.Tensor]],
        constants: Callable[[], Hashable] = lambda: None,
        capture: Capture = torch.cuda.make_graphed_callables,  # type: ignore[assignment]
    ) -> None:
        self.function = function
        self.constants = constants
        self.capture = capture
        self.graphs: dict[tuple[Hashable, ...], nn.Module] = {}
        self.failed: BaseException | None = None

    def __call__(self, *args: Any) -> dict[str, torch.Tensor]:
        if self.failed is not None:
            return self.function(*args)
        key = (*signature(args), self.constants())
        graphed = self.graphs.get(key)
        if graphed is None:
            try:
                graphed = self.record(args)
            except Exception as error:  # an error of the function itself comes back from the eager call
                self.failed = error
                warnings.warn(
                    f"CUDA-graph recording of {getattr(self.function, '__name__', 'the loss')} failed "
                    f"({error!r}); it runs eagerly instead",
                    stacklevel=2,
                )
                return self.function(*args)
            self.graphs[key] = graphed
        return graphed.forward(*(arg for arg in args if isinstance(arg, torch.Tensor)))

    def record(self, args: tuple[Any, ...]) -> nn.Module:
        """Record the graph pair of ``args``' signature, from copies of its tensors (the real ones are
        copied in at replay, like any later call's)."""
        samples = tuple(
            arg.detach().clone().requires_grad_(arg.requires_grad)
            for arg in args
            if isinstance(arg, torch.Tensor)
        )
        return self.capture(BoundCall(self.function, args), samples)
