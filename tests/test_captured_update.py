"""The captured PPO update on the CPU: the mini-batch step that CUDA records, run eagerly, against rsl-rl's
eager loop; what it reads on the host; the bookkeeping of its recordings; the switch; checkpoints.

Recording a CUDA graph needs a GPU: there the bench checks the replayed update against the eager one
(``captured_vs_eager``) and what a failed capture leaves behind (``checks.failed_capture``). Here a recorder
that returns the step unchanged stands in for the CUDA graph, so that the bookkeeping around it runs for
real (as ``tests/test_graphed.py`` does for the smoothness terms' graphs).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import pytest
import torch
from rsl_rl.runners import OnPolicyRunner
from test_asap import LinearSystemEnv, collect, make_runner, small_agent
from torch.utils._python_dispatch import TorchDispatchMode

from asap_robotics.equivalence import update_difference
from asap_robotics.rl.captured_update import CapturedUpdate, CaptureFailed, adapted_learning_rate
from asap_robotics.rl.config import AgentConfig, train_cfg
from asap_robotics.rl.smooth_ppo import SmoothPPO

# ---------------------------------------------------------------------------------------------------------
# What reads tensor values on the host
# ---------------------------------------------------------------------------------------------------------

HOST_READ_OPS = frozenset(
    {
        # a Python number out of a tensor: item(), bool(), float(), int(), comparisons in an `if`
        "_local_scalar_dense",
        "is_nonzero",
        "item",
        "equal",
        # outputs whose size depends on the data (on CUDA the host waits to allocate them)
        "nonzero",
        "masked_select",
        "_unique",
        "_unique2",
        "unique_dim",
        "unique_consecutive",
        "repeat_interleave",
    }
)

BOOLEAN_INDEXING = frozenset({"index", "index_put", "index_put_"})
"""Ops whose boolean-mask indices are turned into positions first (``nonzero``, inside the op)."""

COPIES_TO_HOST = ("tolist", "numpy", "cpu", "__array__")
"""Tensor methods that hand data to the host without an op the dispatch mode would see."""


class HostReads(TorchDispatchMode):
    """Records every host read of tensor values while active: the ops of :data:`HOST_READ_OPS` (on CUDA
    each waits for the GPU) and the calls of :data:`COPIES_TO_HOST`, each with the current :attr:`phase`."""

    def __init__(self) -> None:
        super().__init__()
        self.phase = "update"
        self.reads: list[tuple[str, str]] = []
        self._patched: dict[str, Any] = {}

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func.overloadpacket.__name__
        if name in HOST_READ_OPS:
            self.reads.append((self.phase, name))
        elif name in BOOLEAN_INDEXING and any(
            isinstance(index, torch.Tensor) and index.dtype == torch.bool for index in args[1]
        ):
            self.reads.append((self.phase, f"{name} with a boolean mask"))
        return func(*args, **(kwargs or {}))

    def __enter__(self) -> HostReads:
        for name in COPIES_TO_HOST:
            original = self._patched[name] = getattr(torch.Tensor, name)

            def recorded(
                tensor: torch.Tensor, *args: Any, _name: str = name, _original: Any = original
            ) -> Any:
                self.reads.append((self.phase, _name))
                return _original(tensor, *args)

            setattr(torch.Tensor, name, recorded)
        return super().__enter__()

    def __exit__(self, *args: Any) -> None:
        super().__exit__(*args)
        for name, original in self._patched.items():
            setattr(torch.Tensor, name, original)


def test_the_host_read_detector_sees_every_kind_of_read() -> None:
    values = torch.tensor([1.0, 0.0, 2.0])
    tolist = torch.Tensor.tolist
    with HostReads() as detector:
        detector.phase = "probe"
        _ = values.sum() > 1.0  # a tensor: no read
        if values.sum() > 1.0:  # __bool__
            pass
        float(values[0])
        values.tolist()
        values[values > 0.5]  # boolean indexing: data-dependent size
    names = [name for _, name in detector.reads]
    assert names == ["_local_scalar_dense", "_local_scalar_dense", "tolist", "index with a boolean mask"]
    assert torch.Tensor.tolist is tolist  # restored


# ---------------------------------------------------------------------------------------------------------
# The step against the eager loop
# ---------------------------------------------------------------------------------------------------------


def rsl_rl_learning_rate(learning_rate: float, kl_mean: torch.Tensor, desired_kl: float) -> float:
    """rsl-rl 5.5.1's adaptive schedule as its PPO.update writes it, on Python floats."""
    if kl_mean > desired_kl * 2.0:
        return max(1e-5, learning_rate / 1.5)
    if kl_mean < desired_kl / 2.0 and kl_mean > 0.0:
        return min(1e-2, learning_rate * 1.5)
    return learning_rate


def test_the_learning_rate_rule_of_both_paths_is_rsl_rls() -> None:
    """:func:`adapted_learning_rate` (the one rule of the captured step and of the eager loop) against
    rsl-rl's host rule, exactly, at and around both thresholds, at both clamps, for KL 0 and NaN."""
    alg = make_runner("ppo").alg
    assert alg._captured_update is None
    desired = alg.desired_kl
    kls = [math.nan, -1e-3, 0.0, 1e-9, desired / 2 * (1 - 1e-6), desired / 2, desired, 2 * desired]
    kls += [2 * desired * (1 + 1e-6), 1.0]
    outcomes = set()
    for learning_rate in (1e-5, 1.2e-5, 1e-3, 6.7e-3, 1e-2):
        for kl in kls:
            kl_mean = torch.tensor(kl)  # float32, as the update's
            expected = rsl_rl_learning_rate(learning_rate, kl_mean, desired)
            on_device = adapted_learning_rate(
                torch.tensor(learning_rate, dtype=torch.float64), kl_mean, desired
            )
            assert on_device.item() == expected, (learning_rate, kl)
            alg.learning_rate = learning_rate
            alg._adapt_learning_rate(kl_mean)
            assert alg.learning_rate == expected and alg.optimizer.param_groups[0]["lr"] == expected
            outcomes.add((expected > learning_rate) - (expected < learning_rate))
    assert outcomes == {1, -1, 0}  # grown, shrunk and kept all happened


def captured_and_eager(algo: str, **overrides: Any) -> tuple[OnPolicyRunner, OnPolicyRunner]:
    return make_runner(algo, **overrides), make_runner(algo, capture_update=True, **overrides)


@pytest.mark.parametrize(
    ("algo", "overrides"),
    [
        ("ppo", {}),
        ("asap", {}),
        ("caps", {}),
        ("l2c2", {}),
        ("gradcaps", {}),
        ("asap", {"normalize_advantage_per_mini_batch": True}),
        ("ppo", {"schedule": "fixed"}),
        ("asap", {"compile_smoothness": True}),  # the terms compiled, inside the step
        ("ppo", {"mini_batch_layout": "trajectories"}),
        ("asap", {"mini_batch_layout": "trajectories"}),
        ("caps", {"mini_batch_layout": "trajectories"}),
    ],
)
def test_captured_update_is_the_eager_update(algo: str, overrides: dict[str, Any]) -> None:
    """One update from the same weights, rollout and seed: the same mean losses, parameters and learning
    rate (the only difference: the fused Adam kernel's rounding against rsl-rl's per-tensor Adam)."""
    eager, captured = captured_and_eager(algo, **overrides)
    assert eager.alg._captured_update is None and captured.alg._captured_update.runs_as == "eager"
    before = {name: value.clone() for name, value in captured.alg.actor.named_parameters()}
    difference = update_difference(eager, captured, seed=5)
    assert difference["losses"] <= 1e-5 and difference["parameters"] <= 1e-6, difference
    assert difference["learning_rate"] == 0.0
    assert isinstance(captured.alg.learning_rate, float)
    moved = max(
        (value - before[name]).abs().max().item() for name, value in captured.alg.actor.named_parameters()
    )
    assert moved > 1e-4  # the update did something to compare


def test_the_update_check_finds_a_different_update_different() -> None:
    eager = make_runner("asap")
    other = make_runner("asap", capture_update=True, lambda_s=0.5)
    difference = update_difference(eager, other, seed=5)
    assert difference["losses"] > 1e-3 and difference["parameters"] > 1e-6


@pytest.mark.parametrize(
    ("algo", "layout"),
    [("asap", "transitions"), ("l2c2", "transitions"), ("caps", "transitions"), ("asap", "trajectories")],
)
def test_mini_batch_steps_read_nothing_on_the_host(algo: str, layout: str) -> None:
    """The captured path's steps read no tensor value on the host; its whole update reads once (the losses
    and the learning rate, together). The eager loop reads at least once per mini-batch (its KL rule)."""
    runner = make_runner(algo, capture_update=True, mini_batch_layout=layout)
    collect(runner, runner.cfg["num_steps_per_env"])
    captured = runner.alg._captured_update
    step = captured.step
    steps = 0
    with HostReads() as detector:

        def watched_step() -> None:
            nonlocal steps
            detector.phase, steps = "step", steps + 1
            step()
            detector.phase = "update"

        captured.step = watched_step  # what _run_step calls
        losses = runner.alg.update()
    mini_batches = runner.alg.num_learning_epochs * runner.alg.num_mini_batches
    assert steps == mini_batches
    assert detector.reads == [("update", "tolist")], detector.reads
    assert "smoothness" in losses

    eager = make_runner(algo, mini_batch_layout=layout)
    collect(eager, eager.cfg["num_steps_per_env"])
    with HostReads() as detector:
        eager.alg.update()
    assert len(detector.reads) >= mini_batches


# ---------------------------------------------------------------------------------------------------------
# Recording bookkeeping, with a recorder that hands the step back unchanged
# ---------------------------------------------------------------------------------------------------------


class PassThroughRecorder:
    """Counts warm-ups, recordings and replays; a "recording" runs nothing and its replay runs the step."""

    def __init__(self) -> None:
        self.warm_ups = self.recordings = self.replays = 0

    def warm_up(self, step: Callable[[], None]) -> None:
        self.warm_ups += 1
        step()

    def record(self, step: Callable[[], None]) -> Callable[[], None]:
        self.recordings += 1

        def replay() -> None:
            self.replays += 1
            step()

        return replay


def with_recorder(runner: OnPolicyRunner, recorder: Any) -> CapturedUpdate:
    captured = runner.alg._captured_update
    captured.recorder = recorder
    return captured


def test_steps_warm_up_then_record_once_then_replay() -> None:
    """Small agent: 2 epochs × 2 mini-batches per update, 3 warm-up steps. Every mini-batch's step runs
    exactly once (the update equals the eager one twice in a row); changed constants or a loaded checkpoint
    record again."""
    eager, captured = captured_and_eager("asap")
    recorder = PassThroughRecorder()
    bookkeeping = with_recorder(captured, recorder)
    assert bookkeeping.runs_as == "cuda_graph"
    for _ in range(2):
        difference = update_difference(eager, captured)
        assert difference["losses"] <= 1e-5 and difference["parameters"] <= 1e-6, difference
    assert (recorder.warm_ups, recorder.recordings, recorder.replays) == (3, 1, 1 + 4)

    captured.alg.smoothness_weights["asap_L_S"] = 0.5  # a λ the graph holds as a constant
    collect(captured, 8)
    captured.alg.update()
    assert (recorder.warm_ups, recorder.recordings) == (6, 2)
    captured.alg.a_new_constant = 1.0  # any public number of the method counts
    collect(captured, 8)
    captured.alg.update()
    assert recorder.recordings == 3
    # The graph reads the packed copy of the rollout, not the storage: new storage memory records nothing.
    captured.alg.storage.values = captured.alg.storage.values.clone()
    collect(captured, 8)
    captured.alg.update()
    assert recorder.recordings == 3 and bookkeeping.recordings == 3
    captured.alg.load(captured.alg.save(), None, strict=True)  # replaces the optimizer's state tensors
    collect(captured, 8)
    captured.alg.update()
    assert recorder.recordings == 4


class FailingRecorder(PassThroughRecorder):
    def record(self, step: Callable[[], None]) -> Callable[[], None]:
        self.recordings += 1
        try:
            raise RuntimeError("operation not permitted when stream is capturing")
        except RuntimeError as error:
            raise CaptureFailed("operation not permitted when stream is capturing") from error


def test_a_failed_recording_warns_once_and_steps_eagerly() -> None:
    eager, captured = captured_and_eager("gradcaps")
    recorder = FailingRecorder()
    bookkeeping = with_recorder(captured, recorder)
    with pytest.warns(
        UserWarning, match=r"recording the PPO mini-batch step .*failed \(operation not permitted"
    ):
        difference = update_difference(eager, captured)
    assert difference["losses"] <= 1e-5 and difference["parameters"] <= 1e-6, difference
    assert isinstance(bookkeeping.failed, RuntimeError) and bookkeeping.runs_as == "eager"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        difference = update_difference(eager, captured)  # no second warning, no second attempt
    assert difference["parameters"] <= 1e-6 and recorder.recordings == 1


# ---------------------------------------------------------------------------------------------------------
# The switch, the learning rate's host view, checkpoints
# ---------------------------------------------------------------------------------------------------------


def test_capture_update_switch_defaults_and_refusals() -> None:
    assert make_runner("asap").alg.capture_update is False  # default: on CUDA only
    alg = make_runner("l2c2", capture_update=True).alg
    assert alg.capture_update and alg._captured_update.runs_as == "eager"
    group = alg.optimizer.param_groups[0]
    assert group["fused"] and group["capturable"] and isinstance(group["lr"], torch.Tensor)
    with pytest.raises(ValueError, match="graph, where their own graphs cannot be recorded"):
        make_runner("asap", capture_update=True, graph_smoothness=True)  # refused before the CUDA check
    compiled = make_runner("asap", capture_update=True, compile_smoothness=True).alg
    assert compiled._asap_losses.runs_as == "torch_compile" and compiled._captured_update is not None
    assert not make_runner("asap", compile_smoothness=True).alg.capture_update  # the CPU's default
    with pytest.raises(ValueError, match="capture_update=True is not possible: mixed precision"):
        make_runner("ppo", capture_update=True, use_mixed_precision=True)
    with pytest.raises(ValueError, match="the optimizer SGD has no fused form"):
        make_runner("caps", capture_update=True, optimizer="sgd")
    plain = make_runner("ppo").alg
    with pytest.raises(ValueError, match="capture_update=True is not possible: multi-GPU"):
        SmoothPPO(
            plain.actor,
            plain.critic,
            plain.storage,
            capture_update=True,
            multi_gpu_cfg={"global_rank": 0, "local_rank": 0, "world_size": 2},
        )
    adamw = make_runner("ppo", capture_update=True, optimizer="adamw").alg
    assert isinstance(adamw.optimizer, torch.optim.AdamW) and adamw.optimizer.param_groups[0]["fused"]
    assert "capture_update" not in train_cfg(small_agent(), "ppo")["algorithm"]
    off = AgentConfig(experiment_name="x", max_iterations=1, capture_update=False)
    assert train_cfg(off, "asap")["algorithm"]["capture_update"] is False


def test_learning_rate_set_from_outside_reaches_the_device() -> None:
    runner = make_runner("ppo", capture_update=True, schedule="fixed")
    runner.alg.learning_rate = 4e-4  # what a schedule or a user would write
    collect(runner, 8)
    runner.alg.update()
    assert runner.alg.learning_rate == 4e-4
    assert runner.alg._captured_update.learning_rate.item() == 4e-4
    assert runner.alg.optimizer.param_groups[0]["lr"].item() == pytest.approx(4e-4)


def test_checkpoints_load_into_either_path(tmp_path) -> None:
    """A checkpoint of the captured path holds the eager loop's optimizer form; loaded into either path,
    the next update is the same (the Adam moments and the learning rate came across)."""
    trained = make_runner("asap", log_dir=str(tmp_path), capture_update=True)
    trained.learn(num_learning_iterations=2)
    checkpoint = sorted(tmp_path.glob("model_*.pt"))[-1]
    saved = torch.load(checkpoint, weights_only=False)["optimizer_state_dict"]
    assert saved["param_groups"][0]["lr"] == trained.alg.learning_rate
    assert not saved["param_groups"][0]["capturable"] and saved["param_groups"][0]["fused"] is None
    assert all(state["step"].device.type == "cpu" for state in saved["state"].values())

    eager, captured = make_runner("asap"), make_runner("asap", capture_update=True)
    for runner in (eager, captured):
        runner.load(str(checkpoint))
        assert runner.alg.learning_rate == trained.alg.learning_rate
    group = captured.alg.optimizer.param_groups[0]
    assert group["lr"] is captured.alg._captured_update.optimizer_learning_rate and group["fused"]
    assert captured.alg._captured_update.learning_rate.item() == trained.alg.learning_rate
    difference = update_difference(eager, captured, seed=1)
    assert difference["losses"] <= 1e-5 and difference["parameters"] <= 1e-6, difference


def test_the_runner_trains_on_the_captured_path() -> None:
    runner = OnPolicyRunner(
        LinearSystemEnv(),
        train_cfg(small_agent(), "asap", {"capture_update": True}),
        log_dir=None,
        device="cpu",
    )
    runner.learn(num_learning_iterations=3)
    assert runner.alg._captured_update.keys == [
        "value",
        "surrogate",
        "entropy",
        "asap_L_S",
        "asap_L_P",
        "asap_L_T",
        "smoothness",
    ]


def test_normalizer_buffers_keep_their_memory_through_an_update() -> None:
    """rsl-rl's normalizer rebinds its std buffer on update; a recorded update step would then read freed
    memory (NaN on an H100 for repose): the update copies it back into the recorded tensor."""
    from rsl_rl.modules import EmpiricalNormalization

    from asap_robotics.rl.smooth_ppo import buffers_kept_in_place

    normalizer = EmpiricalNormalization(3)
    std = normalizer._std
    with buffers_kept_in_place(normalizer):
        normalizer.update(torch.randn(64, 3) * 5.0)
    assert normalizer._std is std
    assert torch.allclose(std, torch.sqrt(normalizer._var))
    assert not torch.allclose(std, torch.ones_like(std))
