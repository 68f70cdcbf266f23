"""PPO plus smoothness terms on the actor's action means: what ASAP and the baselines share.

A smoothness method compares the actor's mean action μ on a state s_t with μ on states near it: the
states that preceded s_t in the same episode (s_{t-1}, s_{t-2}), or perturbed copies of s_t. rsl-rl's
rollout storage keeps s_t only and its mini-batch generator shuffles transitions, so the neighbours
travel *inside* each transition instead:

- the algorithm remembers, per env, the previous two actor observations and whether each still belongs
  to the current episode (``process_env_step`` reads rsl-rl's ``dones`` = terminated | timed out);
  a method whose term also evaluates the critic on neighbouring states (L2C2's value term) sets
  ``stores_critic_neighbours`` and the critic's groups are remembered too;
- ``act`` adds them to the observation TensorDict under ``"<group>@t-1"``, ``"<group>@t-2"`` (one per
  remembered observation group) and ``"valid@t-1"``, ``"valid@t-2"`` (bool per env);
- the storage, built from that augmented template, stores them with every transition, and the mini-batch
  draw (rsl-rl's shuffle by default, :mod:`asap_robotics.rl.mini_batches`) takes them together with s_t,
  so masks and states stay aligned. Actor and critic read only their ``obs_groups`` keys and never see the
  extra ones.

``valid@t-1`` is True when no episode ended between s_{t-1} and s_t; ``valid@t-2`` when none ended
between s_{t-2} and s_t. The history persists across rollouts (the first step of a rollout has the last
state of the previous rollout as s_{t-1}); at the very start everything is invalid. Terms that involve an
invalid neighbour are dropped: :func:`masked_mean` averages over the valid rows only.

Neighbouring states are raw observations, fed through the actor like s_t, so they go through the same
observation normalizer. :meth:`SmoothPPO.update` evaluates the actor on s_t and on all neighbours in one
batched forward; the action distribution is updated from the s_t rows only, so the PPO terms are exactly
rsl-rl's.

A method subclasses :class:`SmoothPPO` and implements :meth:`~SmoothPPO.neighbour_states` (the extra
actor inputs it needs) and :meth:`~SmoothPPO.smoothness_losses` (named terms), and sets
``smoothness_weights`` (term name -> λ). With no terms, :class:`SmoothPPO` is rsl-rl's PPO.
"""

from __future__ import annotations

import contextlib
import functools
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, ParamSpec, TypeVar

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.env import VecEnv
from rsl_rl.models import MLPModel
from rsl_rl.storage import RolloutStorage
from rsl_rl.utils import resolve_obs_groups
from tensordict import TensorDict
from torch import nn

from asap_robotics.rl.captured_update import (
    CapturedUpdate,
    CudaGraphRecorder,
    adapted_learning_rate,
    capturable_optimizer,
    portable_optimizer_state,
)
from asap_robotics.rl.graphed import Capture, GraphedLoss
from asap_robotics.rl.mini_batches import MiniBatchLayout, PackedRollout, check_layout, mini_batch_rows
from asap_robotics.rl.models import PredictorMLPModel

P = ParamSpec("P")
R = TypeVar("R")

HISTORY_LAGS: tuple[int, ...] = (1, 2)
"""How many steps back the stored neighbouring states reach."""

ActorState = Mapping[str, torch.Tensor]
"""An actor input: observation group name -> (batch, dim) tensor, like the actor's slice of a TensorDict."""


def history_key(group: str, lag: int) -> str:
    """Storage key of observation group ``group`` at step t - ``lag``."""
    return f"{group}@t-{lag}"


def valid_key(lag: int) -> str:
    """Storage key of the flag "s_{t-lag} is in the same episode as s_t"."""
    return f"valid@t-{lag}"


def storage_template(obs: TensorDict, groups: Sequence[str]) -> TensorDict:
    """``obs`` plus zeroed neighbouring states of ``groups`` and all-False validity flags: the rollout
    storage template."""
    template = obs.clone(recurse=False)
    num_envs = obs.batch_size[0]
    for lag in HISTORY_LAGS:
        for group in groups:
            template[history_key(group, lag)] = torch.zeros_like(obs[group])
        template[valid_key(lag)] = torch.zeros(num_envs, dtype=torch.bool, device=obs.device)
    return template


def row_weights(valid: torch.Tensor) -> torch.Tensor:
    """``valid`` as float weights summing to 1 over the valid rows (all zero if none is valid).

    Computing them once per mask lets several terms share them (see :func:`masked_mean`).
    """
    weights = valid.to(torch.float32)
    return weights / sum_over_rows(weights).clamp(min=1.0)


def masked_mean(values: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` over its trailing dims and over the rows where ``valid``; 0 if no row is valid.

    Args:
        values: (batch, ...) per-element values.
        valid: (batch,) bool, the rows to keep; or their :func:`row_weights`.
    """
    weights = row_weights(valid) if valid.dtype == torch.bool else valid
    return sum_over_rows(values.reshape(values.shape[0], -1).mean(dim=-1) * weights)


COMPILED_SUM_BLOCK = 64
"""Rows summed per block first when a sum over rows is compiled (see :func:`sum_over_rows`)."""


def sum_over_rows(per_row: torch.Tensor) -> torch.Tensor:
    """The sum of a (rows,) tensor; compiled, as blocks of :data:`COMPILED_SUM_BLOCK` rows, then the blocks.

    Inductor gives a sum to one number a few thread blocks (three for reach's 24,576-row mini-batch on an
    H100) and fuses the per-row work into it, so ASAP's terms, with their tanh and divisions, ran on three
    SMs in one 26 µs kernel. Summed in blocks, the per-row work gets a thread block per 64 rows.
    """
    if not torch.compiler.is_compiling():
        return per_row.sum()
    padding = (-per_row.shape[0]) % COMPILED_SUM_BLOCK
    if padding:
        per_row = torch.nn.functional.pad(per_row, (0, padding))
    return per_row.view(-1, COMPILED_SUM_BLOCK).sum(dim=-1).sum()


def weighted_sum(terms: Mapping[str, torch.Tensor], weights: Mapping[str, float]) -> torch.Tensor:
    """Σ λ·term over ``terms``, each term's λ looked up by name in ``weights``."""
    weighted = [weights[name] * term for name, term in terms.items()]
    total = weighted[0]
    for term in weighted[1:]:
        total = total + term
    return total


@dataclass
class ActorPass:
    """The actor on one mini-batch: μ per evaluated state, and what a predictor head reads.

    Keys of ``means`` are ``"t"`` for s_t, the names of :attr:`SmoothPPO.history_neighbours` and those
    returned by :meth:`SmoothPPO.neighbour_states`. Means are the distribution's deterministic output
    (pre-clip), in float32.
    """

    means: dict[str, torch.Tensor]
    """(batch, action_dim) μ per state name: views into ``stacked_means``."""
    stacked_means: torch.Tensor | None = None
    """(rows of the pass, action_dim) all of them: a loss that takes them whole keeps their slicing (and its
    backward) inside its own region (see :meth:`SmoothPPO.fused_terms`)."""
    predictions: torch.Tensor | None = None
    """(rows of the pass, action_dim) the predictor head π_P on the same rows (from the output layer's matmul,
    see :meth:`~asap_robotics.rl.models.PredictorMLPModel.mlp_output_and_prediction`); only for actors with
    a predictor head. Not cast: the method casts the rows it uses."""
    starts: dict[str, int] | None = None
    """The first row of each state of ``means`` in ``stacked_means`` (each spans ``batch`` rows). In the
    ``"transitions"`` layout the blocks follow one another in the order of ``means``; in the
    ``"trajectories"`` layout a history neighbour's block overlaps s_t's, shifted by its lag."""


@dataclass
class MiniBatchLoss:
    """One mini-batch's loss, what is logged of it, and the KL the adaptive learning rate reads."""

    loss: torch.Tensor
    """What the optimizer step minimizes: PPO's loss plus the λ-weighted smoothness terms."""
    logged: dict[str, torch.Tensor]
    """``value``, ``surrogate``, ``entropy``, each smoothness term and ``smoothness`` (their weighted sum)."""
    kl_mean: torch.Tensor | None
    """Mean KL(old ‖ new) of the s_t rows (no gradient); ``None`` unless the schedule is adaptive."""

    def logged_values(self) -> torch.Tensor:
        """The logged values stacked in float32 without gradient: what an update sums on the device."""
        with torch.no_grad():
            return torch.stack([value.float() for value in self.logged.values()])


class SmoothPPO(PPO):
    """rsl-rl's PPO with per-transition neighbouring states and a smoothness term added to its loss.

    Accepts rsl-rl PPO's keyword arguments. RND, symmetry augmentation and recurrent models are not
    supported (their losses and mini-batch layout do not fit the neighbour bookkeeping).

    On a GPU the update is bound by the host launching kernels and waiting for the GPU, not by the GPU.
    Two ways to run it:

    - ``capture_update`` (default on CUDA): every mini-batch step (forward, losses, backward, clipping, the
      optimizer step and the adaptive learning rate) is recorded once as a CUDA graph and replayed, with no
      host synchronization per mini-batch (:mod:`asap_robotics.rl.captured_update`); the method's terms run
      eagerly inside it, or, with ``compile_smoothness=True`` asked for, compiled (on the eager warm-up
      steps) into a few fused kernels that the graph records. On the CPU, ``True`` runs the same step
      eagerly. Off, and refused when asked for,
      with multi-GPU training (the gradients and the KL are all-reduced between processes every
      mini-batch, and the main process's learning rate broadcast from the host), with mixed precision
      (autocast caches casts of the weights, which a graph cannot record) and with an optimizer other than
      Adam or AdamW (no fused form that reads the learning rate as a tensor).
    - the eager loop (``capture_update=False``, and where the captured step cannot run): rsl-rl's loop,
      mini-batch by mini-batch, the KL rule on the host. There the method's loss arithmetic (a few dozen
      tiny element-wise kernels, forward and backward) runs as one region, see :meth:`fused_terms`:
      ``graph_smoothness`` replays it, forward and backward, from CUDA graphs (a copy per input and one
      launch each way), by default on CUDA unless ``compile_smoothness`` is asked for or mixed precision
      is on (whose autocast cache graphs cannot record); ``compile_smoothness`` fuses it with
      ``torch.compile`` instead, by default on CUDA where the graphs are off; ``compile_mode`` is
      ``torch.compile``'s ``mode``. Asking for ``graph_smoothness`` turns the default ``capture_update``
      off (it excludes it); ``compile_smoothness`` keeps it, and the compiled terms run inside the recorded
      step (reach's ASAP update on an H100 with trajectory mini-batches: 24.6 against 28.1 ms).

    On the CPU all of these default to off: there the kernels cost their arithmetic.

    ``mini_batch_layout`` (:mod:`asap_robotics.rl.mini_batches`): ``"transitions"`` (default) shuffles
    transitions as rsl-rl does; ``"trajectories"`` batches whole env rollouts, so that the history
    neighbours are rows of the s_t pass itself (ASAP's pass shrinks from 3 to (T + 2) / T rows per
    transition). Both update paths follow it, for every method and for plain PPO alike.
    """

    smoothness_weights: dict[str, float]
    """λ per term name of :meth:`smoothness_losses`; the weighted sum is added to the PPO loss."""
    optimizer: torch.optim.Optimizer
    """rsl-rl's optimizer; with the captured update its fused, capturable twin (same settings)."""
    learning_rate: float
    """rsl-rl's learning rate, which the adaptive schedule changes after every mini-batch (eager loop) or
    update (captured loop)."""
    stores_critic_neighbours: ClassVar[bool] = False
    """Whether the neighbouring states are stored for the critic's observation groups too, not only for
    the actor's (see :meth:`history_groups`)."""
    history_neighbours: ClassVar[dict[str, int]] = {}
    """The neighbour states that are s_{t-lag} of the same env, name -> lag (at most 2): evaluated with s_t
    in every pass (:meth:`evaluate_actor`), from the stored neighbours (``"transitions"`` layout) or from
    the rows of the earlier steps of the same mini-batch (``"trajectories"``)."""
    graph_capture: Capture = staticmethod(torch.cuda.make_graphed_callables)  # type: ignore[assignment]
    """What records a region's CUDA graphs (see :class:`~asap_robotics.rl.graphed.GraphedLoss`)."""

    def __init__(
        self,
        actor: MLPModel,
        critic: MLPModel,
        storage: RolloutStorage,
        rnd_cfg: dict | None = None,
        symmetry_cfg: dict | None = None,
        graph_smoothness: bool | None = None,
        compile_smoothness: bool | None = None,
        compile_mode: str | None = None,
        capture_update: bool | None = None,
        mini_batch_layout: MiniBatchLayout = "transitions",
        **ppo_kwargs,
    ) -> None:
        name = type(self).__name__
        self.mini_batch_layout: MiniBatchLayout = check_layout(mini_batch_layout)
        self.rollout = PackedRollout()
        """This update's rollout, packed for one gather per mini-batch (both update paths read it)."""
        _refuse_extensions(name, rnd_cfg, symmetry_cfg)
        if actor.is_recurrent or critic.is_recurrent:
            raise ValueError(f"{name} does not support recurrent actor or critic models")
        if actor.distribution is None:
            raise ValueError(f"{name} needs a stochastic actor (distribution_cfg)")
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.smoothness_weights = {}
        on_cuda = torch.device(self.device).type == "cuda"
        if graph_smoothness and compile_smoothness:
            raise ValueError("graph_smoothness and compile_smoothness exclude each other; set one False")
        if capture_update and graph_smoothness:
            raise ValueError(
                "capture_update=True records the smoothness terms inside the mini-batch step's graph, where "
                "their own graphs cannot be recorded: set graph_smoothness False (or capture_update False)"
            )
        if graph_smoothness and not on_cuda:
            raise ValueError(f"graph_smoothness=True needs a CUDA device, got {self.device!r}; set it False")
        not_capturable = self._why_update_cannot_be_captured()
        if capture_update and not_capturable:
            raise ValueError(f"capture_update=True is not possible: {not_capturable}; set it False")
        if capture_update is None:
            capture_update = on_cuda and not (not_capturable or graph_smoothness)
        if graph_smoothness is None:
            graph_smoothness = (
                on_cuda and not capture_update and not compile_smoothness and not self.use_mixed_precision
            )
        if compile_smoothness is None:
            compile_smoothness = on_cuda and not capture_update and not graph_smoothness
        self.graph_smoothness = graph_smoothness
        self.compile_smoothness = compile_smoothness
        self.compile_mode = compile_mode
        self.capture_update = capture_update
        self._captured_update: CapturedUpdate | None = None
        if capture_update:
            captured = CapturedUpdate(self, CudaGraphRecorder(self.device) if on_cuda else None)
            # Replaced before any step, so no optimizer state is lost: the fused kernel reads the device rate.
            self.optimizer = capturable_optimizer(self.optimizer, captured.optimizer_learning_rate)
            self._captured_update = captured

        self._actor_groups: list[str] = list(actor.obs_groups)
        self._critic_groups: list[str] = list(critic.obs_groups)
        self._history_groups = self.history_groups(
            {"actor": self._actor_groups, "critic": self._critic_groups}
        )
        stored = set(storage.observations.keys())
        missing = [key for key in storage_template_keys(self._history_groups) if key not in stored]
        if missing:
            raise ValueError(
                f"the rollout storage lacks {missing}: build it from "
                f"smooth_ppo.storage_template(obs, {name}.history_groups(obs_groups)) "
                f"({name}.construct_algorithm does this)"
            )
        # Per-env history; the first transitions have no valid neighbours.
        self._history: dict[int, dict[str, torch.Tensor]] = {
            lag: {group: torch.zeros_like(storage.observations[group][0]) for group in self._history_groups}
            for lag in HISTORY_LAGS
        }
        self._history_valid: dict[int, torch.Tensor] = {
            lag: torch.zeros(storage.num_envs, dtype=torch.bool, device=storage.device)
            for lag in HISTORY_LAGS
        }
        self._current: dict[str, torch.Tensor] | None = None

    # ---------------------------------------------------------------------------------------------------
    # What a smoothness method implements
    # ---------------------------------------------------------------------------------------------------

    @classmethod
    def history_groups(cls, obs_groups: Mapping[str, Sequence[str]]) -> list[str]:
        """The observation groups whose neighbouring states are stored: the actor's, and with
        ``stores_critic_neighbours`` the critic's after them.

        Args:
            obs_groups: rsl-rl's resolved ``obs_groups`` (``"actor"`` and ``"critic"`` -> group names).
        """
        groups = list(obs_groups["actor"])
        if cls.stores_critic_neighbours:
            groups += [group for group in obs_groups["critic"] if group not in groups]
        return groups

    def neighbour_states(self, batch: RolloutStorage.Batch) -> dict[str, ActorState]:
        """Extra actor inputs to evaluate together with s_t, by name, besides the
        :attr:`history_neighbours` (e.g. perturbed copies of s_t; none for plain PPO)."""
        return {}

    def smoothness_losses(self, batch: RolloutStorage.Batch, actor: ActorPass) -> dict[str, torch.Tensor]:
        """Unweighted smoothness terms by name; ``smoothness_weights`` gives their λ (none for plain PPO).

        The dict may also hold their weighted sum under ``"smoothness"`` (what :meth:`fused_terms` adds);
        where it does not, the update computes it.
        """
        return {}

    # ---------------------------------------------------------------------------------------------------
    # Helpers for the methods
    # ---------------------------------------------------------------------------------------------------

    def fused_terms(
        self, loss_function: Callable[P, dict[str, torch.Tensor]]
    ) -> Callable[P, dict[str, torch.Tensor]]:
        """``loss_function``'s named terms plus their λ-weighted sum under ``"smoothness"``, as one region.

        ``loss_function`` is pure tensor arithmetic on positional arguments (tensors, modules such as a
        predictor head, constants), returning unweighted terms by name; the weights are read from
        ``smoothness_weights`` at each call. The region runs one of three ways, which the returned
        function's ``runs_as`` names:

        - ``"cuda_graphs"`` (``graph_smoothness``): forward and backward replayed from CUDA graphs
          (:mod:`asap_robotics.rl.graphed`), recorded on the first call and again for a changed λ or
          mini-batch shape. The unweighted terms come back detached: they are logged, not trained.
        - ``"torch_compile"`` (``compile_smoothness``): fused by ``torch.compile``, forward and backward; a
          changed λ recompiles.
        - ``"eager"``: op by op.

        Where recording or compiling fails (no working toolchain, an op that cannot be captured), a
        warning says so and the region runs eagerly from then on: same numbers, more launches.
        """

        if self.graph_smoothness:
            positional_only: Callable[..., dict[str, torch.Tensor]] = loss_function  # graphs take no kwargs

            def logged_and_trained(*args: Any) -> dict[str, torch.Tensor]:
                # Only the sum gets a gradient: detached terms spare the backward graph their zero grads.
                terms = positional_only(*args)
                weighted = weighted_sum(terms, self.smoothness_weights)
                return {**{name: term.detach() for name, term in terms.items()}, "smoothness": weighted}

            graphed = GraphedLoss(
                logged_and_trained,
                constants=lambda: tuple(self.smoothness_weights.items()),
                capture=self.graph_capture,
            )

            @functools.wraps(loss_function)
            def replayed(*args: P.args, **kwargs: P.kwargs) -> dict[str, torch.Tensor]:
                if kwargs:
                    raise TypeError(f"{loss_function.__name__} runs from graphs: pass arguments positionally")
                terms = graphed(*args)
                if graphed.failed is not None:
                    replayed.runs_as = "eager"  # type: ignore[attr-defined]
                return terms

            replayed.runs_as = "cuda_graphs"  # type: ignore[attr-defined]
            return replayed

        @functools.wraps(loss_function)
        def with_weighted_sum(*args: P.args, **kwargs: P.kwargs) -> dict[str, torch.Tensor]:
            terms = loss_function(*args, **kwargs)
            return {**terms, "smoothness": weighted_sum(terms, self.smoothness_weights)}

        if not self.compile_smoothness:
            with_weighted_sum.runs_as = "eager"  # type: ignore[attr-defined]
            return with_weighted_sum
        fused: Callable[P, dict[str, torch.Tensor]] = torch.compile(
            with_weighted_sum, dynamic=False, mode=self.compile_mode
        )  # type: ignore[assignment]

        @functools.wraps(loss_function)
        def fused_or_eager(*args: P.args, **kwargs: P.kwargs) -> dict[str, torch.Tensor]:
            nonlocal fused
            try:
                return fused(*args, **kwargs)
            except Exception as error:  # an error of the function itself comes back from the eager call
                if fused is with_weighted_sum:
                    raise
                warnings.warn(
                    f"torch.compile of {loss_function.__name__} failed ({error!r}); it runs eagerly instead",
                    stacklevel=2,
                )
                fused = with_weighted_sum
                fused_or_eager.runs_as = "eager"  # type: ignore[attr-defined]
                return with_weighted_sum(*args, **kwargs)

        fused_or_eager.runs_as = "torch_compile"  # type: ignore[attr-defined]
        return fused_or_eager

    def current_state(
        self, batch: RolloutStorage.Batch, groups: Sequence[str] | None = None
    ) -> dict[str, torch.Tensor]:
        """The observation ``groups`` (default: the actor's) of s_t in ``batch``."""
        return {group: batch.observations[group] for group in groups or self._actor_groups}

    def previous_state(
        self, batch: RolloutStorage.Batch, lag: int, groups: Sequence[str] | None = None
    ) -> dict[str, torch.Tensor]:
        """The observation ``groups`` (default: the actor's; any of :meth:`history_groups`) of s_{t-lag}
        (only meaningful where :meth:`previous_valid`)."""
        return {group: batch.observations[history_key(group, lag)] for group in groups or self._actor_groups}

    def previous_valid(self, batch: RolloutStorage.Batch, lag: int) -> torch.Tensor:
        """(batch,) bool: s_{t-lag}, ..., s_t all lie in one episode."""
        return batch.observations[valid_key(lag)]

    # ---------------------------------------------------------------------------------------------------
    # Rollout: remember the neighbouring states
    # ---------------------------------------------------------------------------------------------------

    def act(self, obs: TensorDict) -> torch.Tensor:
        """Sample actions for ``obs`` (s_t); record the transition with s_{t-1}, s_{t-2} and their masks."""
        # A copy: envs may write their next observation into the same buffers.
        self._current = {group: obs[group].clone() for group in self._history_groups}
        augmented = obs.clone(recurse=False)
        for lag in HISTORY_LAGS:
            for group in self._history_groups:
                augmented[history_key(group, lag)] = self._history[lag][group]
            augmented[valid_key(lag)] = self._history_valid[lag]
        return super().act(augmented)

    def process_env_step(
        self, obs: TensorDict, rewards: torch.Tensor, dones: torch.Tensor, extras: dict[str, torch.Tensor]
    ) -> None:
        """Record the step, then shift the history: s_t becomes the next step's s_{t-1}."""
        super().process_env_step(obs, rewards, dones, extras)
        if self._current is None:
            raise RuntimeError("process_env_step() called before act()")
        # rsl-rl's dones include time-outs: a timed-out episode's last state is no neighbour of a reset state.
        same_episode = ~dones.view(-1).to(torch.bool)
        self._history[2], self._history[1] = self._history[1], self._current
        self._history_valid[2] = self._history_valid[1] & same_episode
        self._history_valid[1] = same_episode
        self._current = None

    # ---------------------------------------------------------------------------------------------------
    # Update: rsl-rl's PPO loop with the smoothness term added
    # ---------------------------------------------------------------------------------------------------

    def update(self) -> dict[str, float]:
        """Run PPO's optimization epochs with ``Σ λ·term`` added to the loss; return the mean losses.

        The returned keys are PPO's (``value``, ``surrogate``, ``entropy``), each smoothness term, and
        ``smoothness`` (the λ-weighted sum); rsl-rl's logger writes them as ``Loss/<key>``. Either path
        (see the class) sums them on the device and transfers them once, at the end.
        """
        captured = self._captured_update
        if captured is not None:
            sums, keys = captured.run(), captured.keys
        else:
            sums, keys = self._eager_epochs()

        # Update the normalizers from s_t only (the stored neighbours are the same states again)
        obs = self.storage.observations.flatten(0, 1)
        for model in (self.actor, self.critic):
            with buffers_kept_in_place(model):
                model.update_normalization(obs)  # type: ignore[arg-type]

        means = sums / (self.num_learning_epochs * self.num_mini_batches)
        if captured is not None:
            # One transfer for the losses and rsl-rl's learning_rate, which its runner logs as a float
            *values, learning_rate = torch.cat([means.double(), captured.learning_rate.view(1)]).tolist()
            self.learning_rate = learning_rate
            captured.published(learning_rate)
        else:
            values = means.tolist()
        self.storage.clear()
        return dict(zip(keys, values, strict=True))

    def _eager_epochs(self) -> tuple[torch.Tensor, list[str]]:
        """rsl-rl's loop over the mini-batches, the learning rate adapted on the host; returns the
        sums of the logged losses (on the device: a float per mini-batch would wait for the GPU) and their
        names."""
        sums: torch.Tensor | None = None
        keys: list[str] = []
        for batch in self._mini_batches():
            result = self.mini_batch_loss(batch)
            if result.kl_mean is not None:
                self._adapt_learning_rate(result.kl_mean)
            self.apply_gradients(result.loss)
            logged = result.logged_values()
            sums = logged if sums is None else sums + logged
            keys = list(result.logged)
        assert sums is not None
        return sums, keys

    def draw_mini_batch_rows(self) -> torch.Tensor:
        """(mini-batches, rows) of this update, in :attr:`mini_batch_layout`, drawn once and walked by every
        epoch (in the ``"transitions"`` layout rsl-rl's own draw); both update paths read them."""
        storage = self.storage
        return mini_batch_rows(
            self.mini_batch_layout,
            storage.num_transitions_per_env,
            storage.num_envs,
            self.num_mini_batches,
            self.device,
        )

    def _mini_batches(self) -> Iterator[RolloutStorage.Batch]:
        """The eager loop's mini-batches of every epoch (those of rsl-rl's generator in the ``"transitions"``
        layout, whole env rollouts in the ``"trajectories"`` layout; :mod:`asap_robotics.rl.mini_batches`)."""
        rows = self.draw_mini_batch_rows()
        self.rollout.pack(self.storage)
        for _ in range(self.num_learning_epochs):
            for mini_batch in rows:
                yield self.rollout.gather(mini_batch)

    def mini_batch_loss(self, batch: RolloutStorage.Batch) -> MiniBatchLoss:
        """PPO's loss on one mini-batch plus the method's smoothness terms, and the KL of the s_t rows for
        the adaptive learning rate: what both update paths compute per mini-batch, on the device."""
        if self.normalize_advantage_per_mini_batch:
            with torch.no_grad():
                batch.advantages = (batch.advantages - batch.advantages.mean()) / (  # type: ignore[union-attr]
                    batch.advantages.std() + 1e-8  # type: ignore[union-attr]
                )

        with torch.amp.autocast(  # type: ignore[attr-defined]
            device_type=torch.device(self.device).type,
            enabled=self.use_mixed_precision,
            dtype=torch.bfloat16,
        ):
            # One actor forward over s_t and the neighbours; the distribution is set from the s_t rows.
            actor_pass = self.evaluate_actor(batch)
            actions_log_prob = self.actor.get_output_log_prob(batch.actions)  # type: ignore[arg-type]
            values = self.critic(batch.observations)
            entropy = self.actor.output_entropy
            kl_mean = None
            if self.desired_kl is not None and self.schedule == "adaptive":
                with torch.no_grad():
                    kl_mean = torch.mean(
                        self.actor.get_kl_divergence(
                            batch.old_distribution_params,  # type: ignore[arg-type]
                            self.actor.output_distribution_params,
                        )
                    )

            # PPO's clipped surrogate
            advantages = torch.squeeze(batch.advantages)  # type: ignore[arg-type]
            ratio = torch.exp(actions_log_prob - torch.squeeze(batch.old_actions_log_prob))  # type: ignore[arg-type]
            surrogate = -advantages * ratio
            surrogate_clipped = -advantages * torch.clamp(ratio, 1.0 - self.clip_param, 1.0 + self.clip_param)
            surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()

            # PPO's (clipped) value loss
            if self.use_clipped_value_loss:
                clip = self.clip_param
                value_clipped = batch.values + (values - batch.values).clamp(-clip, clip)
                value_losses = (values - batch.returns).pow(2)
                value_losses_clipped = (value_clipped - batch.returns).pow(2)
                value_loss = torch.max(value_losses, value_losses_clipped).mean()
            else:
                value_loss = (batch.returns - values).pow(2).mean()

            entropy_mean = entropy.mean()
            loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy_mean

            # The method's smoothness terms and their weighted sum (see fused_terms())
            terms = self.smoothness_losses(batch, actor_pass)
            if terms:
                if "smoothness" not in terms:
                    terms = {**terms, "smoothness": weighted_sum(terms, self.smoothness_weights)}
                loss = loss + terms["smoothness"]

        logged = {"value": value_loss, "surrogate": surrogate_loss, "entropy": entropy_mean, **terms}
        return MiniBatchLoss(loss=loss, logged=logged, kl_mean=kl_mean)

    def apply_gradients(self, loss: torch.Tensor) -> None:
        """Backward, the gradients all-reduced between processes (multi-GPU), actor and critic gradients
        clipped to ``max_grad_norm`` separately as rsl-rl does, optimizer step."""
        self.optimizer.zero_grad()
        loss.backward()
        if self.is_multi_gpu:
            self.reduce_parameters()
        nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
        nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
        self.optimizer.step()

    def evaluate_actor(self, batch: RolloutStorage.Batch) -> ActorPass:
        """μ on s_t, the history neighbours and the method's other neighbour states, in one forward; sets
        the distribution from the s_t rows.

        The pass's rows: in the ``"transitions"`` layout s_t, then each history neighbour from its stored
        copy, then the other states, one block of ``batch`` rows each. In the ``"trajectories"`` layout
        (rows time-major, ``envs`` per step) the history neighbours need no rows of their own: the pass
        starts with the ``depth`` states before the rollout (the stored neighbours of the first step's
        rows, oldest first, ``envs`` rows each), then s_t, so that s_{t-lag} of every row sits
        ``lag·envs`` rows above it; then the other states.
        """
        rows = batch.observations.batch_size[0]  # type: ignore[union-attr]
        history = self.history_neighbours
        blocks: list[ActorState] = []
        if self.mini_batch_layout == "trajectories" and history:
            envs = rows // self.storage.num_transitions_per_env
            depth = max(history.values())
            for lag in range(depth, 0, -1):
                before_rollout = self.previous_state(batch, lag)
                blocks.append({group: value[:envs] for group, value in before_rollout.items()})
            first_of_t = depth * envs
            starts = {"t": first_of_t, **{name: first_of_t - lag * envs for name, lag in history.items()}}
            blocks.append(self.current_state(batch))
            end = first_of_t + rows
        else:
            starts = {"t": 0, **{name: (i + 1) * rows for i, name in enumerate(history)}}
            blocks.append(self.current_state(batch))
            blocks += [self.previous_state(batch, lag) for lag in history.values()]
            end = (1 + len(history)) * rows
        for name, state in self.neighbour_states(batch).items():
            blocks.append(state)
            starts[name] = end
            end += rows
        if len(blocks) > 1:
            # A plain dict: the actor only looks its groups up, and a TensorDict costs host time to build.
            actor_input: Mapping[str, torch.Tensor] = {
                group: torch.cat([block[group] for block in blocks]) for group in self._actor_groups
            }
        else:
            actor_input = batch.observations  # type: ignore[assignment]

        # The steps of MLPModel.forward (latent -> MLP -> distribution), and a predictor head's output
        if isinstance(self._raw_actor, PredictorMLPModel):
            mlp_output, predictions = self.actor.mlp_output_and_prediction(actor_input)  # type: ignore[operator]
        else:
            mlp_output, predictions = self.actor.mlp(self.actor.get_latent(actor_input)), None
        distribution = self.actor.distribution
        distribution.update(mlp_output[starts["t"] : starts["t"] + rows])  # type: ignore[union-attr]
        means = distribution.deterministic_output(mlp_output).float()  # type: ignore[union-attr]
        return ActorPass(
            means={name: means[start : start + rows] for name, start in starts.items()},
            stacked_means=means,
            predictions=predictions,
            starts=starts,
        )

    def _adapt_learning_rate(self, kl_mean: torch.Tensor) -> None:
        """rsl-rl's adaptive schedule on the host: shrink/grow the learning rate when the KL leaves
        [kl*/2, 2·kl*] (each comparison waits for the GPU)."""
        if self.is_multi_gpu:
            torch.distributed.all_reduce(kl_mean, op=torch.distributed.ReduceOp.SUM)
            kl_mean /= self.gpu_world_size
        # The main process decides, the others follow its broadcast; the rule is the captured step's too.
        if self.gpu_global_rank == 0:
            current = torch.tensor(self.learning_rate, dtype=torch.float64, device=kl_mean.device)
            self.learning_rate = float(adapted_learning_rate(current, kl_mean, self.desired_kl))  # type: ignore[arg-type]
        if self.is_multi_gpu:
            lr_tensor = torch.tensor(self.learning_rate, device=self.device)
            torch.distributed.broadcast(lr_tensor, src=0)
            self.learning_rate = lr_tensor.item()
        for param_group in self.optimizer.param_groups:
            param_group["lr"] = self.learning_rate

    def _why_update_cannot_be_captured(self) -> str | None:
        """Why the mini-batch step cannot be recorded as a CUDA graph here, or None."""
        if self.is_multi_gpu:
            return (
                "multi-GPU training all-reduces the gradients and the KL between processes and broadcasts "
                "the learning rate from the host every mini-batch"
            )
        if self.use_mixed_precision:
            return "mixed precision's autocast caches casts of the weights, which a CUDA graph cannot record"
        if not isinstance(self.optimizer, (torch.optim.Adam, torch.optim.AdamW)):
            return (
                f"the optimizer {type(self.optimizer).__name__} has no fused form that reads the learning "
                "rate as a tensor (rsl-rl's 'adam' and 'adamw' have)"
            )
        return None

    def save(self) -> dict:
        """rsl-rl's checkpoint dict; the optimizer's state in the eager loop's form whatever path trained."""
        saved = super().save()
        if self._captured_update is not None:
            saved["optimizer_state_dict"] = portable_optimizer_state(
                saved["optimizer_state_dict"], self.learning_rate
            )
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """rsl-rl's loading; the captured path then adopts the loaded optimizer state and learning rate."""
        load_iteration = super().load(loaded_dict, load_cfg, strict)
        if self._captured_update is not None:
            loaded_learning_rate = self._captured_update.adopt_loaded_optimizer_state()
            if loaded_learning_rate is not None:
                self.learning_rate = loaded_learning_rate
        return load_iteration

    @classmethod
    def construct_algorithm(cls, obs: TensorDict, env: VecEnv, cfg: dict, device: str) -> PPO:
        """rsl-rl's construction, with the rollout storage built from the history-augmented template."""
        algorithm_cfg = cfg["algorithm"]
        _refuse_extensions(
            algorithm_cfg["class_name"], algorithm_cfg.get("rnd_cfg"), algorithm_cfg.get("symmetry_cfg")
        )
        cfg["obs_groups"] = resolve_obs_groups(obs, cfg["obs_groups"], ["actor", "critic"])
        template = storage_template(obs, cls.history_groups(cfg["obs_groups"]))
        return PPO.construct_algorithm(template, env, cfg, device)


@contextlib.contextmanager
def buffers_kept_in_place(module: nn.Module) -> Iterator[None]:
    """Within this block, a buffer of ``module`` that is rebound to a new tensor is copied back into the old
    one, which stays registered.

    rsl-rl's ``EmpiricalNormalization.update`` rebinds ``_std`` (``self._std = torch.sqrt(self._var)``). A
    recorded CUDA graph of the update step reads the buffer at its recorded address: rebound, that memory
    is freed and reused, and the next replays normalized the observations by garbage (NaN on an H100).
    """
    before = {name: buffer for name, buffer in module.named_buffers()}
    yield
    for name, buffer in module.named_buffers():
        old = before.get(name)
        if old is not None and buffer is not old and buffer.shape == old.shape:
            old.copy_(buffer)
            owner_name, _, attribute = name.rpartition(".")
            owner = module.get_submodule(owner_name) if owner_name else module
            owner.register_buffer(attribute, old)


def storage_template_keys(groups: Sequence[str]) -> list[str]:
    """The keys :func:`storage_template` adds for ``groups``."""
    keys = []
    for lag in HISTORY_LAGS:
        keys += [history_key(group, lag) for group in groups]
        keys.append(valid_key(lag))
    return keys


def _refuse_extensions(algorithm: str, rnd_cfg: dict | None, symmetry_cfg: dict | None) -> None:
    """Raise for rsl-rl's RND and symmetry extensions, whose losses the smoothness update loop leaves out."""
    if rnd_cfg:
        raise ValueError(f"{algorithm} does not support RND (rnd_cfg); remove it from the algorithm config")
    if symmetry_cfg:
        raise ValueError(f"{algorithm} does not support symmetry augmentation (symmetry_cfg); remove it")
