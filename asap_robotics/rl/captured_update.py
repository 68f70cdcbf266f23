"""PPO's update with no host synchronization per mini-batch: each mini-batch step replayed from a CUDA graph.

On a GPU rsl-rl's update is bound by the host launching kernels: a reach mini-batch is ~1 ms of GPU work in
~8 ms of wall time (H200 profile), 32 mini-batches per iteration, and its adaptive learning rate compares
the KL on the host (``if kl_mean > ...``), so the CPU waits for the GPU once per mini-batch.
:class:`CapturedUpdate` runs the same epochs with the whole mini-batch step reading and writing device
memory only: the gather of the mini-batch, the actor (s_t and the neighbouring states), critic and
predictor-head forward, every loss, backward, the two gradient clippings, the optimizer step and the
adaptive learning rate.

- The mini-batch is gathered inside the step through a static index buffer, into which each mini-batch's
  rows are copied: drawn on the device once per update and shared by the epochs
  (:meth:`SmoothPPO.draw_mini_batch_rows`; in the ``"transitions"`` layout rsl-rl's own ``randperm``, so
  the order is rsl-rl's). It reads the algorithm's :class:`~asap_robotics.rl.mini_batches.PackedRollout`,
  into which the rollout is copied once per update, outside the graph: one gather for every field.
- The learning rate is a device tensor. rsl-rl's rule (÷1.5 when the KL is above 2·kl*, ×1.5 when it is
  below kl*/2 and above 0, clamped to [1e-5, 1e-2]) runs as ``torch.where`` in float64, which is what
  Python's floats compute (:func:`adapted_learning_rate`). The optimizer (Adam or AdamW, rsl-rl's
  ``"adam"`` / ``"adamw"``) is rebuilt with ``fused=True, capturable=True`` and reads a float32 copy of it:
  one kernel for all parameters, whose learning rate is read on the device (the fused CUDA kernel reads
  it as float32) and which torch allows on the CPU too.
- The losses are summed on the device; :meth:`SmoothPPO.update` transfers the sums and the learning
  rate once per update, and keeps rsl-rl's ``learning_rate`` attribute as their float view.

On CUDA the step is recorded as one ``torch.cuda.CUDAGraph`` after eager warm-up steps on a side stream
(torch's recipe: lazy initializations such as the optimizer's state and cuBLAS's workspace happen before
the capture, on the stream that captures) and replayed per mini-batch: one copy and one graph launch. The
graph holds as constants every Python number the step reads (PPO's coefficients, a method's λ and
constants, see :func:`frozen_values`) and the addresses of the storage, the modules and the optimizer
state: when one of them changes, the step warms up and records again. The smoothness methods' terms run
inside it eagerly (their own graphs cannot be recorded inside another capture), or compiled where asked
for (``compile_smoothness``: compiled on a warm-up step, the fused kernels recorded). On the CPU there are
no graphs and the same step runs eagerly; the tests check it against the eager loop there.

Where recording fails (an op that cannot be captured), a warning names the error once and the step runs
eagerly from then on. A failed capture leaves torch's CUDA generator in capture mode (seen on an H100 for
the env step): :class:`CudaGraphRecorder` closes it again and probes CUDA; if CUDA still does not work, a
``RuntimeError`` says to train with ``capture_update=False``.
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Callable
from typing import Any, Protocol

import torch
from rsl_rl.storage import RolloutStorage
from torch import nn

from asap_robotics.cli import first_line
from asap_robotics.rl.mini_batches import PackedRollout

LEARNING_RATE_BOUNDS = (1e-5, 1e-2)
"""rsl-rl's clamp of the adaptive learning rate."""

CAPTURABLE_OPTIMIZERS: tuple[type[torch.optim.Optimizer], ...] = (torch.optim.Adam, torch.optim.AdamW)
"""rsl-rl's optimizers that have a fused form reading a tensor learning rate, which a CUDA graph can hold."""

HOST_VIEWS = frozenset({"learning_rate"})
"""Attributes of the algorithm that mirror device values on the host, and that the step does not read."""


def adapted_learning_rate(
    learning_rate: torch.Tensor, kl_mean: torch.Tensor, desired_kl: float
) -> torch.Tensor:
    """rsl-rl's adaptive schedule on the device: ``learning_rate`` shrunk or grown by the mini-batch's KL.

    ÷1.5 (at least 1e-5) when ``kl_mean > 2·desired_kl``, ×1.5 (at most 1e-2) when
    ``0 < kl_mean < desired_kl / 2``, unchanged otherwise (also for a NaN KL, as rsl-rl's comparisons are
    then all false). The comparisons are rsl-rl's own tensor-with-float ones; in float64 the arithmetic is
    that of rsl-rl's Python floats.

    Args:
        learning_rate: 0-dim float64 tensor.
        kl_mean: 0-dim mean KL(old ‖ new) of the mini-batch.
        desired_kl: kl*.
    """
    lower, upper = LEARNING_RATE_BOUNDS
    shrunk = (learning_rate / 1.5).clamp(min=lower)
    grown = (learning_rate * 1.5).clamp(max=upper)
    too_far = kl_mean > desired_kl * 2.0
    too_close = (kl_mean < desired_kl / 2.0) & (kl_mean > 0.0)
    return torch.where(too_far, shrunk, torch.where(too_close, grown, learning_rate))


def capturable_optimizer(
    optimizer: torch.optim.Optimizer, learning_rate: torch.Tensor
) -> torch.optim.Optimizer:
    """A fresh optimizer of ``optimizer``'s class, parameters and settings that reads ``learning_rate``
    (a 1-element float32 tensor on the parameters' device) and runs fused, which a CUDA graph can hold."""
    if type(optimizer) not in CAPTURABLE_OPTIMIZERS:
        names = ", ".join(cls.__name__ for cls in CAPTURABLE_OPTIMIZERS)
        raise ValueError(f"the captured update needs one of {names}, got {type(optimizer).__name__}")
    accepted = inspect.signature(type(optimizer)).parameters
    replaced = {"params", "lr", "foreach", "fused", "capturable", "differentiable"}
    groups = [
        {"params": group["params"], **{k: v for k, v in group.items() if k in accepted and k not in replaced}}
        for group in optimizer.param_groups
    ]
    return type(optimizer)(groups, lr=learning_rate, fused=True, capturable=True)  # type: ignore[call-arg]


def portable_optimizer_state(state: dict[str, Any], learning_rate: float) -> dict[str, Any]:
    """The captured optimizer's ``state_dict()`` in the form the eager loop's optimizer writes: a float
    learning rate, no fused or capturable flag, step counters on the CPU; a checkpoint then loads into
    either path. The live state is not touched (its tensors are shared with the returned dict)."""
    groups = [
        {**group, "lr": learning_rate, "fused": None, "capturable": False} for group in state["param_groups"]
    ]
    per_parameter = {}
    for key, values in state["state"].items():
        per_parameter[key] = dict(values)
        if "step" in values:
            per_parameter[key]["step"] = values["step"].detach().to("cpu", torch.float32)
    return {"state": per_parameter, "param_groups": groups}


class StepLoss(Protocol):
    """One mini-batch's loss as the step needs it (the algorithm's ``MiniBatchLoss``)."""

    loss: torch.Tensor
    logged: dict[str, torch.Tensor]
    kl_mean: torch.Tensor | None

    def logged_values(self) -> torch.Tensor: ...


class UpdatingAlgorithm(Protocol):
    """What :class:`CapturedUpdate` reads of the algorithm whose update it runs (``SmoothPPO``): it calls
    the algorithm's per-mini-batch loss and gradient step and reads its settings, and writes none of its
    attributes."""

    device: str
    learning_rate: float
    desired_kl: float | None
    num_learning_epochs: int
    smoothness_weights: dict[str, float]
    actor: nn.Module
    critic: nn.Module
    optimizer: torch.optim.Optimizer
    storage: RolloutStorage
    rollout: PackedRollout

    def draw_mini_batch_rows(self) -> torch.Tensor: ...

    def mini_batch_loss(self, batch: RolloutStorage.Batch) -> StepLoss: ...

    def apply_gradients(self, loss: torch.Tensor) -> None: ...


def frozen_values(alg: UpdatingAlgorithm) -> tuple[Any, ...]:
    """What a recorded step holds as constants besides memory addresses: the algorithm's public numbers,
    flags and names (PPO's coefficients, a method's constants such as σ or the temporal form), the method's
    λ, and the identity and train/eval mode of its modules and optimizer. A change records anew."""
    scalars = sorted(
        (name, value)
        for name, value in vars(alg).items()
        if not name.startswith("_")
        and name not in HOST_VIEWS
        and isinstance(value, bool | int | float | str | None)
    )
    modules = (id(alg.actor), alg.actor.training, id(alg.critic), alg.critic.training, id(alg.optimizer))
    return (*scalars, tuple(alg.smoothness_weights.items()), modules)


class CaptureFailed(Exception):
    """Recording a step failed; CUDA is usable again (the cause is the recording's error)."""


class StepRecorder(Protocol):
    """How :class:`CapturedUpdate` records its step (:class:`CudaGraphRecorder` on CUDA)."""

    def warm_up(self, step: Callable[[], None]) -> None:
        """Run ``step`` eagerly where recordings happen, so that its lazy initializations happen there."""

    def record(self, step: Callable[[], None]) -> Callable[[], None]:
        """Record ``step``'s device work without running it; return what replays it. Raises
        :class:`CaptureFailed` when recording fails."""


def root_cause(error: BaseException) -> BaseException:
    """The first error of a chain: a capture that an op invalidates fails again when it ends, and that
    second error ("operation failed due to a previous error during capture") hides the op's."""
    while error.__context__ is not None:
        error = error.__context__
    return error


class CudaGraphRecorder:
    """Records steps as ``torch.cuda.CUDAGraph`` objects on a side stream, after warm-up steps on that same
    stream (torch's recipe for whole-network capture).

    When a capture fails, ending it fails too, and torch skips closing the capture mode of the CUDA
    generator's state, which every graph and every eager random op share: the next eager draw would raise
    ("Offset increment outside graph capture"). A capture of one trivial op then opens and closes that
    state again, in place, so that the graphs recorded before keep advancing the same random stream as
    the eager ops; CUDA is probed, and :class:`CaptureFailed` raised. If CUDA still does not work, a
    ``RuntimeError`` says to turn the captured update off.
    """

    def __init__(self, device: str | torch.device) -> None:
        device = torch.device(device)
        self.device = torch.device(
            "cuda", device.index if device.index is not None else torch.cuda.current_device()
        )
        self.stream = torch.cuda.Stream(self.device)

    def warm_up(self, step: Callable[[], None]) -> None:
        current = torch.cuda.current_stream(self.device)
        self.stream.wait_stream(current)
        with torch.cuda.stream(self.stream):
            step()
        current.wait_stream(self.stream)

    def record(self, step: Callable[[], None]) -> Callable[[], None]:
        graph = torch.cuda.CUDAGraph()
        try:
            self._capture(graph, step)
        except Exception as error:
            self._recover(error)
            raise CaptureFailed(first_line(root_cause(error))) from error
        return graph.replay

    def _capture(self, graph: torch.cuda.CUDAGraph, work: Callable[[], Any]) -> None:
        # The outer stream context restores the current stream even when ending the capture raises
        # (torch.cuda.graph then skips restoring it).
        with torch.cuda.stream(self.stream), torch.cuda.graph(graph, stream=self.stream):
            work()

    def _recover(self, error: BaseException) -> None:
        """Close the generator's capture mode left open by ``error``'s capture and check that CUDA works;
        a ``RuntimeError`` naming the switch where it does not."""
        try:
            scratch = torch.zeros(1, device=self.device)
            self._capture(torch.cuda.CUDAGraph(), lambda: scratch.add_(1.0))
            if torch.cuda.is_current_stream_capturing():
                raise RuntimeError("the stream is still capturing")
            torch.cuda.synchronize(self.device)
            torch.rand(1, device=self.device)  # raises while the generator's state is in capture mode
            torch.cuda.synchronize(self.device)
        except Exception as broken:
            cause = first_line(root_cause(error))
            raise RuntimeError(
                f"recording the PPO mini-batch step as a CUDA graph failed ({cause}) and left CUDA unusable "
                f"({first_line(broken)}); train with capture_update=False"
            ) from error


class CapturedUpdate:
    """The epochs of one PPO update with the mini-batch step replayed from a recorded graph (see the module).

    The algorithm's optimizer must read :attr:`optimizer_learning_rate` (build it with
    :func:`capturable_optimizer`); the algorithm keeps ``learning_rate``, its host view, up to date from
    what :meth:`run` leaves in :attr:`learning_rate`.

    Args:
        alg: the algorithm whose update this runs.
        recorder: records the step (:class:`CudaGraphRecorder` on CUDA); ``None`` runs it eagerly (the CPU).
        warmup_steps: eager steps before each recording (at least 1: the optimizer's state and the loss sums
            are created outside the capture).
    """

    def __init__(self, alg: UpdatingAlgorithm, recorder: StepRecorder | None, warmup_steps: int = 3) -> None:
        if warmup_steps < 1:
            raise ValueError(f"warmup_steps must be at least 1, got {warmup_steps}")
        self.alg = alg
        self.recorder = recorder
        self.warmup_steps = warmup_steps
        device = torch.device(alg.device)
        self.learning_rate = torch.tensor(alg.learning_rate, dtype=torch.float64, device=device)
        """The learning rate on the device, in float64 like rsl-rl's Python float; ``alg.learning_rate`` is
        its host view, refreshed once per update."""
        self.optimizer_learning_rate = self.learning_rate.float()
        """The float32 copy the fused optimizer kernel reads."""
        self._host_view = float(alg.learning_rate)
        self.keys: list[str] = []
        """Names of the loss sums :meth:`run` returns, in their order."""
        self.failed: BaseException | None = None
        """The error of a recording that failed; from then on the step runs eagerly."""
        self.recordings = 0
        """Graphs recorded so far."""
        self._replay: Callable[[], None] | None = None
        self._eager_steps_before_recording = warmup_steps
        self._frozen: tuple[Any, ...] | None = None
        self._index = torch.empty(0, dtype=torch.long, device=device)
        self._sums: torch.Tensor | None = None

    @property
    def runs_as(self) -> str:
        """``"cuda_graph"`` where steps are (or will be, after the warm-up) replayed, else ``"eager"``."""
        return "cuda_graph" if self.recorder is not None and self.failed is None else "eager"

    def set_learning_rate(self, value: float) -> None:
        """Set the device learning rate (the algorithm's host view is ``value`` already)."""
        self.learning_rate.fill_(value)
        self.optimizer_learning_rate.fill_(value)
        self._host_view = float(value)

    def published(self, value: float) -> None:
        """The algorithm has set its host view to ``value``, read from :attr:`learning_rate`."""
        self._host_view = value

    def forget(self) -> None:
        """Drop the recorded graph: the next steps warm up and record again."""
        self._replay = None
        self._eager_steps_before_recording = self.warmup_steps

    def adopt_loaded_optimizer_state(self) -> float | None:
        """After ``optimizer.load_state_dict`` (a checkpoint): the loaded groups read the device learning
        rate again, run fused and capturable, their step counters move to the device, and the graph, which
        wrote the replaced state tensors, is dropped. Returns the loaded learning rate for the algorithm's
        host view; None when the optimizer was not loaded."""
        optimizer = self.alg.optimizer
        loaded = optimizer.param_groups[0]["lr"]
        if loaded is self.optimizer_learning_rate:
            return None
        self.set_learning_rate(float(loaded))
        for group in optimizer.param_groups:
            group.update(lr=self.optimizer_learning_rate, fused=True, capturable=True, foreach=None)
        for state in optimizer.state.values():
            if "step" in state:
                state["step"] = state["step"].to(self.learning_rate.device, torch.float32)
        self.forget()
        return float(loaded)

    def run(self) -> torch.Tensor:
        """All epochs of one update over the storage's rollout; returns the sums over the mini-batches of
        the logged losses (on the device, float32, in the order of :attr:`keys`)."""
        alg = self.alg
        if alg.learning_rate != self._host_view:  # set from outside since the last update
            self.set_learning_rate(alg.learning_rate)
        rows = alg.draw_mini_batch_rows()
        self._bind(alg.storage, rows.shape[1])
        if self._sums is not None:
            self._sums.zero_()
        for _ in range(alg.num_learning_epochs):
            for mini_batch in rows:
                self._index.copy_(mini_batch)
                self._run_step()
        assert self._sums is not None
        return self._sums

    def step(self) -> None:
        """One mini-batch step on the mini-batch that the index buffer selects: losses, the adaptive
        learning rate, backward, clipping, optimizer step, loss sums. Device work only: this is what is
        recorded."""
        alg = self.alg
        result = alg.mini_batch_loss(self._gather())
        if result.kl_mean is not None:
            with torch.no_grad():
                self.learning_rate.copy_(
                    adapted_learning_rate(self.learning_rate, result.kl_mean, alg.desired_kl)  # type: ignore[arg-type]
                )
                self.optimizer_learning_rate.copy_(self.learning_rate)
        alg.apply_gradients(result.loss)
        logged = result.logged_values()
        if self._sums is None:  # in the first (eager) step: the sums live outside every graph's memory
            self.keys, self._sums = list(result.logged), torch.zeros_like(logged)
        self._sums.add_(logged)

    def _run_step(self) -> None:
        """The step for the current index: replayed, warmed up, recorded (then replayed), or eager."""
        if self._replay is not None:
            self._replay()
            return
        if self.recorder is None or self.failed is not None:
            self.step()
            return
        if self._eager_steps_before_recording > 0:
            self._eager_steps_before_recording -= 1
            self.recorder.warm_up(self.step)
            return
        try:
            replay = self.recorder.record(self.step)
        except CaptureFailed as failure:
            self.failed = failure.__cause__ or failure
            warnings.warn(
                f"recording the PPO mini-batch step as a CUDA graph failed ({failure}); it runs eagerly from "
                "now on (the same numbers, one launch per kernel; capture_update=False chooses it upfront)",
                stacklevel=4,
            )
            self.step()
            return
        self.recordings += 1
        self._replay = replay
        replay()  # recording ran nothing: this is the mini-batch's step

    def _bind(self, storage: RolloutStorage, mini_batch_size: int) -> None:
        """Pack this update's rollout; drop the graph when anything it holds has changed."""
        rollout = self.alg.rollout
        rollout.pack(storage)
        frozen = (frozen_values(self.alg), rollout.signature, mini_batch_size)
        if frozen != self._frozen:
            self._frozen = frozen
            self.forget()
            self._index = torch.empty(mini_batch_size, dtype=torch.long, device=rollout.packed.device)

    def _gather(self) -> RolloutStorage.Batch:
        """The mini-batch at the index buffer, the fields of rsl-rl's ``mini_batch_generator``."""
        return self.alg.rollout.gather(self._index)
