"""ASAP: Aligning actions with predictions from preceding states (Kwak & Hwang, AAAI 2026), on rsl-rl PPO.

The objective, minimized per mini-batch::

    J = J_PPO + λS·L_S + λP·L_P + λT·L_T

with μ the actor's mean action (pre-clip, never a sample), π_P the predictor head (one Linear on the
actor's last hidden layer, see :class:`~asap_robotics.rl.models.PredictorMLPModel`) and sg = stop-gradient:

- ``L_P = mse(π_P(s_{t-1}), sg(μ(s_t)))``: the head learns to predict, from the previous state, the
  action the policy takes now (no 0.5, as in the reference code).
- ``L_S = 0.5·mse(μ(s_t), sg(π_P(s_{t-1})))``: the action is pulled toward that prediction, i.e. toward
  what was foreseeable one step earlier; the head itself is not moved by it.
- ``L_T``, the Grad-CAPS temporal term on three consecutive means, here centred on s_{t-1}
  (a_{t+1}, a_t, a_{t-1} of the formulas are μ(s_t), μ(s_{t-1}), μ(s_{t-2})):

  - ``temporal_form="reference"`` (default; the reference code's form, which produced the paper's numbers),
    element-wise over action dims, averaged over dims and batch::

        0.5·(a_{t+1} − 2a_t + a_{t−1})² · sg(tanh(1 / (a_{t+1} − a_{t−1} + ε)²)),   ε = 1e-4

    the weight is ≈1 for small displacements and ≈1/displacement² for large ones.
  - ``temporal_form="paper"`` (Eq. 16), the squared norm over action dims, averaged over the batch::

        ‖(a_{t+1} − 2a_t + a_{t−1}) / sg(|tanh(a_{t+1} − a_{t−1})| + ε)‖²

    Two choices beyond the printed equation: the normalizer is stop-gradient (as in the reference form,
    so the term cannot be lowered by making the displacement larger) and uses |tanh| so that it cannot
    vanish when a_{t+1} < a_{t−1}; both agree with Eq. 16's value wherever a_{t+1} ≥ a_{t−1}. The
    normalizer can be as small as ε, so this form is much larger than the reference form for slow
    actions: scale λT (or ε) accordingly.

All "mse" are means over the action dims and over the mini-batch rows whose neighbours lie in the same
episode as s_t: L_S and L_P need s_{t-1} (``valid@t-1``), L_T needs s_{t-2} too (``valid@t-2``). Where
the neighbours come from and how the masks survive rsl-rl's shuffling is in
:mod:`asap_robotics.rl.smooth_ppo`; s_{t-1} and s_{t-2} go through the actor, hence through the same
observation normalizer as s_t (the reference Isaac code skips it there, and the reference Gymnasium code
takes neighbours from inside a shuffled mini-batch: neither mistake is repeated here).

Loss-dict keys (tensorboard ``Loss/<key>``): ``asap_L_S``, ``asap_L_P``, ``asap_L_T`` (unweighted) and
``smoothness`` (λS·L_S + λP·L_P + λT·L_T), beside PPO's ``surrogate``, ``value`` and ``entropy``.
"""

from __future__ import annotations

from typing import ClassVar

import torch
from rsl_rl.models import MLPModel
from rsl_rl.storage import RolloutStorage

from asap_robotics.rl.config import TEMPORAL_EPS, TemporalForm
from asap_robotics.rl.models import PredictorMLPModel
from asap_robotics.rl.smooth_ppo import ActorPass, SmoothPPO, masked_mean, row_weights


def prediction_loss(
    prediction_from_previous: torch.Tensor, mean: torch.Tensor, valid: torch.Tensor
) -> torch.Tensor:
    """L_P = mse(π_P(s_{t-1}), sg(μ(s_t))) over the ``valid`` rows; trains the head (and the trunk below it).

    Args:
        prediction_from_previous: (batch, action_dim) π_P(s_{t-1}).
        mean: (batch, action_dim) μ(s_t); treated as a constant target.
        valid: (batch,) bool, s_{t-1} in the same episode as s_t (or its ``row_weights``).
    """
    return masked_mean((prediction_from_previous - mean.detach()).square(), valid)


def alignment_loss(
    mean: torch.Tensor, prediction_from_previous: torch.Tensor, valid: torch.Tensor
) -> torch.Tensor:
    """L_S = 0.5·mse(μ(s_t), sg(π_P(s_{t-1}))) over the ``valid`` rows; moves the policy, not the predictor.

    Args:
        mean: (batch, action_dim) μ(s_t).
        prediction_from_previous: (batch, action_dim) π_P(s_{t-1}); treated as a constant target.
        valid: (batch,) bool, s_{t-1} in the same episode as s_t (or its ``row_weights``).
    """
    return 0.5 * masked_mean((mean - prediction_from_previous.detach()).square(), valid)


def temporal_loss(
    mean_next: torch.Tensor,
    mean: torch.Tensor,
    mean_previous: torch.Tensor,
    valid: torch.Tensor,
    form: TemporalForm = "reference",
    eps: float = TEMPORAL_EPS,
) -> torch.Tensor:
    """L_T (Grad-CAPS) on three consecutive means a_{t+1}, a_t, a_{t-1}, over the ``valid`` rows.

    ``form="reference"``: mean over rows and dims of
    ``0.5·(a_{t+1} − 2a_t + a_{t−1})² · sg(tanh(1/(a_{t+1} − a_{t−1} + ε)²))``.
    ``form="paper"``: mean over rows of ``‖(a_{t+1} − 2a_t + a_{t−1}) / sg(|tanh(a_{t+1} − a_{t−1})| + ε)‖²``.
    See the module docstring for why the paper form's normalizer is stop-gradient and uses |tanh|.

    Args:
        mean_next, mean, mean_previous: (batch, action_dim) a_{t+1}, a_t, a_{t-1}.
        valid: (batch,) bool, all three states in one episode (or its ``row_weights``).
        form: which of the two forms.
        eps: ε of either form.
    """
    second_difference = mean_next - 2.0 * mean + mean_previous
    displacement = mean_next - mean_previous
    if form == "reference":
        weight = torch.tanh(1.0 / (displacement + eps).square()).detach()
        return masked_mean(0.5 * second_difference.square() * weight, valid)
    if form == "paper":
        normalizer = (torch.tanh(displacement).abs() + eps).detach()
        return masked_mean((second_difference / normalizer).square().sum(dim=-1), valid)
    raise ValueError(f"unknown temporal_form {form!r}; choose 'reference' or 'paper'")


def asap_losses(
    mean: torch.Tensor,
    mean_t1: torch.Tensor,
    mean_t2: torch.Tensor,
    prediction_from_t1: torch.Tensor,
    valid_t1: torch.Tensor,
    valid_t2: torch.Tensor,
    temporal_form: TemporalForm = "reference",
    temporal_eps: float = TEMPORAL_EPS,
) -> dict[str, torch.Tensor]:
    """ASAP's three terms of a mini-batch, unweighted.

    Args:
        mean, mean_t1, mean_t2: (batch, action_dim) μ(s_t), μ(s_{t-1}), μ(s_{t-2}).
        prediction_from_t1: (batch, action_dim) π_P(s_{t-1}).
        valid_t1: (batch,) bool, s_{t-1} in the episode of s_t (masks L_S and L_P).
        valid_t2: (batch,) bool, s_{t-2} and s_{t-1} in the episode of s_t (masks L_T).
        temporal_form, temporal_eps: see :func:`temporal_loss`.
    """
    weights_t1 = row_weights(valid_t1)  # shared by L_S and L_P
    return {
        "asap_L_S": alignment_loss(mean, prediction_from_t1, weights_t1),
        "asap_L_P": prediction_loss(prediction_from_t1, mean, weights_t1),
        "asap_L_T": temporal_loss(mean, mean_t1, mean_t2, valid_t2, temporal_form, temporal_eps),
    }


def asap_pass_losses(
    stacked_means: torch.Tensor,
    stacked_predictions: torch.Tensor,
    starts: tuple[int, int, int],
    valid_t1: torch.Tensor,
    valid_t2: torch.Tensor,
    temporal_form: TemporalForm = "reference",
    temporal_eps: float = TEMPORAL_EPS,
) -> dict[str, torch.Tensor]:
    """:func:`asap_losses` of one actor pass holding s_t, s_{t-1} and s_{t-2}.

    Taking the pass whole lets one region (graphed or compiled) hold the slicing into the three states and
    the terms, forward and backward.

    Args:
        stacked_means: (rows of the pass, action_dim) μ on every row of the pass.
        stacked_predictions: (rows of the pass, action_dim) π_P on the same rows (``ActorPass.predictions``).
        starts: the first row of s_t, s_{t-1} and s_{t-2} in the pass (``ActorPass.starts``); each spans
            ``len(valid_t1)`` rows.
        valid_t1, valid_t2, temporal_form, temporal_eps: see :func:`asap_losses`.
    """
    rows = valid_t1.shape[0]
    mean, mean_t1, mean_t2 = (stacked_means[start : start + rows] for start in starts)
    prediction_from_t1 = stacked_predictions[starts[1] : starts[1] + rows].float()
    return asap_losses(
        mean, mean_t1, mean_t2, prediction_from_t1, valid_t1, valid_t2, temporal_form, temporal_eps
    )


class ASAP(SmoothPPO):
    """PPO + ASAP's smoothness loss (module docstring); the actor must be a ``PredictorMLPModel``.

    Args:
        actor, critic, storage: as rsl-rl's PPO (``construct_algorithm`` builds them from the runner config).
        lambda_s: λS, weight of L_S (alignment of the action with the prediction).
        lambda_p: λP, weight of L_P (training of the predictor head).
        lambda_t: λT, weight of L_T (Grad-CAPS temporal term).
        temporal_form: ``"reference"`` (default) or ``"paper"`` form of L_T.
        temporal_eps: ε of L_T.
        **ppo_kwargs: rsl-rl PPO's hyperparameters, and SmoothPPO's options (``capture_update``,
            ``mini_batch_layout``, ``graph_smoothness``, ``compile_smoothness``, ``compile_mode``).

    The λ defaults are the paper's Reach-Franka values; tasks pass theirs through ``cfg["algorithm"]``.
    """

    history_neighbours: ClassVar[dict[str, int]] = {"t-1": 1, "t-2": 2}
    """s_{t-1} (for π_P and L_T) and s_{t-2} (for L_T)."""

    def __init__(
        self,
        actor: MLPModel,
        critic: MLPModel,
        storage: RolloutStorage,
        lambda_s: float = 1.0,
        lambda_p: float = 0.02,
        lambda_t: float = 0.1,
        temporal_form: TemporalForm = "reference",
        temporal_eps: float = TEMPORAL_EPS,
        **ppo_kwargs,
    ) -> None:
        if not isinstance(actor, PredictorMLPModel):
            raise TypeError(
                "ASAP needs an actor with a predictor head: set the actor's class_name to "
                f"'asap_robotics.rl.models:PredictorMLPModel' (got {type(actor).__name__})"
            )
        if temporal_form not in ("reference", "paper"):
            raise ValueError(f"unknown temporal_form {temporal_form!r}; choose 'reference' or 'paper'")
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.temporal_form: TemporalForm = temporal_form
        self.temporal_eps = temporal_eps
        self.smoothness_weights = {"asap_L_S": lambda_s, "asap_L_P": lambda_p, "asap_L_T": lambda_t}
        self._asap_losses = self.fused_terms(asap_pass_losses)

    def smoothness_losses(self, batch: RolloutStorage.Batch, actor: ActorPass) -> dict[str, torch.Tensor]:
        """L_S, L_P and L_T of the mini-batch, each over the rows whose neighbours share s_t's episode."""
        if actor.stacked_means is None or actor.predictions is None or actor.starts is None:
            raise ValueError("ASAP needs the whole actor pass: stacked_means, starts, the head's predictions")
        return self._asap_losses(
            actor.stacked_means,
            actor.predictions,
            (actor.starts["t"], actor.starts["t-1"], actor.starts["t-2"]),
            self.previous_valid(batch, 1),
            self.previous_valid(batch, 2),
            self.temporal_form,
            self.temporal_eps,
        )
