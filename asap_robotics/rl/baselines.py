"""The smoothness baselines ASAP is compared against, in its framework (:mod:`asap_robotics.rl.smooth_ppo`).

All act on the actor's mean action μ, on states normalized like the actor's input, with temporal
neighbours masked at episode boundaries exactly as ASAP's. The actor is rsl-rl's plain ``MLPModel``.

- :class:`CAPS` (Mysore et al. 2021): temporal ``0.5·mse(μ(s_t), μ(s_{t-1}))`` on consecutive in-episode
  states + spatial ``0.5·mse(μ(s_t), μ(s_t + N(0, σ²)))``. Defaults λT = 0.1, λS = 0.5, σ = 0.2, the
  values the ASAP authors used for their PPO CAPS baseline on most Gymnasium tasks.
- :class:`L2C2` (Kobayashi 2022), see its docstring. Defaults σ = 1, λ_lower = 0.1, λ_upper = 10, the ASAP
  authors' PPO settings on most Gymnasium tasks.
- :class:`GradCAPS` (Lee et al. 2024): ASAP's L_T alone (reference form by default). Default λT = 0.1, the
  ASAP authors' PPO Grad-CAPS setting on most Gymnasium tasks and the Reach-Franka λT of ASAP.

Loss-dict keys: ``caps_L_T``, ``caps_L_S``; ``l2c2``; ``gradcaps_L_T``; each method also ``smoothness``
(its λ-weighted sum), beside PPO's ``surrogate``, ``value`` and ``entropy``.
"""

from __future__ import annotations

import torch
from rsl_rl.models import MLPModel
from rsl_rl.storage import RolloutStorage

from asap_robotics.rl.asap import TEMPORAL_EPS, TemporalForm, temporal_loss
from asap_robotics.rl.smooth_ppo import ActorPass, ActorState, SmoothPPO, masked_mean


def caps_losses(
    mean: torch.Tensor, mean_t1: torch.Tensor, mean_perturbed: torch.Tensor, valid_t1: torch.Tensor
) -> dict[str, torch.Tensor]:
    """CAPS's terms: temporal ``0.5·mse(μ(s_t), μ(s_{t-1}))`` over ``valid_t1`` rows, spatial over all rows.

    Args:
        mean, mean_t1, mean_perturbed: (batch, action_dim) μ(s_t), μ(s_{t-1}), μ(s_t + noise).
        valid_t1: (batch,) bool, s_{t-1} in the episode of s_t.
    """
    return {
        "caps_L_T": 0.5 * masked_mean((mean - mean_t1).square(), valid_t1),
        "caps_L_S": 0.5 * (mean - mean_perturbed).square().mean(),
    }


def l2c2_loss(
    mean: torch.Tensor, mean_similar: torch.Tensor, constraint_weight: torch.Tensor, valid_t1: torch.Tensor
) -> torch.Tensor:
    """L2C2's policy term: mean over ``valid_t1`` rows of λ(u)·mse_row(μ(s), μ(s̄)).

    Args:
        mean, mean_similar: (batch, action_dim) μ(s_t), μ(s̄).
        constraint_weight: (batch,) λ(u) of each row's draw.
        valid_t1: (batch,) bool, s_{t-1} (the other end of the segment) in the episode of s_t.
    """
    return masked_mean(constraint_weight[:, None] * (mean - mean_similar).square(), valid_t1)


def l2c2_losses(
    mean: torch.Tensor, mean_similar: torch.Tensor, constraint_weight: torch.Tensor, valid_t1: torch.Tensor
) -> dict[str, torch.Tensor]:
    """:func:`l2c2_loss` under its loss-dict name."""
    return {"l2c2": l2c2_loss(mean, mean_similar, constraint_weight, valid_t1)}


def gradcaps_losses(
    mean: torch.Tensor,
    mean_t1: torch.Tensor,
    mean_t2: torch.Tensor,
    valid_t2: torch.Tensor,
    form: TemporalForm = "reference",
    eps: float = TEMPORAL_EPS,
) -> dict[str, torch.Tensor]:
    """ASAP's :func:`~asap_robotics.rl.asap.temporal_loss` under Grad-CAPS's loss-dict name."""
    return {"gradcaps_L_T": temporal_loss(mean, mean_t1, mean_t2, valid_t2, form, eps)}


class CAPS(SmoothPPO):
    """PPO + CAPS: temporal and spatial smoothness of the action mean.

    Args:
        lambda_t: weight of the temporal term ``0.5·mse(μ(s_t), μ(s_{t-1}))`` (in-episode pairs only).
        lambda_s: weight of the spatial term ``0.5·mse(μ(s_t), μ(s_t + N(0, σ²)))``.
        sigma: std of the spatial perturbation, added to the raw observation (before the actor's
            normalizer, like any state fed to the actor).
        **ppo_kwargs: rsl-rl PPO's hyperparameters, and SmoothPPO's ``graph_smoothness``,
            ``compile_smoothness`` and ``compile_mode``.
    """

    def __init__(
        self,
        actor: MLPModel,
        critic: MLPModel,
        storage: RolloutStorage,
        lambda_t: float = 0.1,
        lambda_s: float = 0.5,
        sigma: float = 0.2,
        **ppo_kwargs,
    ) -> None:
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.sigma = sigma
        self.smoothness_weights = {"caps_L_T": lambda_t, "caps_L_S": lambda_s}
        self._caps_losses = self.fused_terms(caps_losses)

    def neighbour_states(self, batch: RolloutStorage.Batch) -> dict[str, ActorState]:
        """s_{t-1} for the temporal term and a Gaussian perturbation of s_t for the spatial one."""
        current = self.current_state(batch)
        perturbed = {group: value + self.sigma * torch.randn_like(value) for group, value in current.items()}
        return {"t-1": self.previous_state(batch, 1), "perturbed": perturbed}

    def smoothness_losses(self, batch: RolloutStorage.Batch, actor: ActorPass) -> dict[str, torch.Tensor]:
        """CAPS's temporal (masked at episode boundaries) and spatial terms."""
        return self._caps_losses(
            actor.means["t"], actor.means["t-1"], actor.means["perturbed"], self.previous_valid(batch, 1)
        )


class L2C2(SmoothPPO):
    """PPO + L2C2, a local Lipschitz constraint on the policy between consecutive states.

    For each transition, with s = s_t and its temporal neighbour s' = s_{t-1} (same episode only), a
    similar state is drawn per element between and around them::

        s̄ = s + (s' − s) ⊙ u,   u ~ U(−w, w)

    and the policy is penalized for changing more than the distance allows::

        L = mean over valid rows of  λ(u) · mse_row(μ(s), μ(s̄)),   λ(u) = ε·λ_upper / (‖u‖∞ + ε)

    with ε = σ·λ_lower / (λ_upper − σ·λ_lower) and w = σ + (σ − 1)·ε: λ(u) grows as s̄ approaches s
    (a Lipschitz bound: the same output change over a shorter input distance costs more), and for σ = 1
    it spans [λ_lower, λ_upper]. This parametrization follows Kobayashi's L2C2 as the ASAP authors'
    reimplementation states it; the paper itself could not be read here.

    Choices to know:

    - The policy distance is the squared distance of the action means (like every term here), not a
      divergence between the action distributions: with rsl-rl's state-independent std the divergences
      are functions of that distance.
    - L2C2 also regularizes the value function; this class does not (the critic may read privileged
      observation groups that the actor's neighbour bookkeeping does not store).
    - s' is the preceding state rather than the next one: u is symmetric, so the sampled region has the
      same shape, and μ(s_t) is reused from the PPO forward.

    Args:
        sigma: σ, scale of the sampling region (w = σ + (σ − 1)·ε).
        lambda_lower: λ_lower, the weight when s̄ is as far as the neighbour (‖u‖∞ = 1, σ = 1).
        lambda_upper: λ_upper, the weight's limit as s̄ approaches s.
        **ppo_kwargs: rsl-rl PPO's hyperparameters, and SmoothPPO's ``graph_smoothness``,
            ``compile_smoothness`` and ``compile_mode``.
    """

    def __init__(
        self,
        actor: MLPModel,
        critic: MLPModel,
        storage: RolloutStorage,
        sigma: float = 1.0,
        lambda_lower: float = 0.1,
        lambda_upper: float = 10.0,
        **ppo_kwargs,
    ) -> None:
        if not 0.0 < sigma * lambda_lower < lambda_upper:
            raise ValueError(
                f"L2C2 needs 0 < sigma·lambda_lower < lambda_upper, got {sigma=}, {lambda_lower=}, "
                f"{lambda_upper=}"
            )
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.sigma = sigma
        self.lambda_lower = lambda_lower
        self.lambda_upper = lambda_upper
        self.eps = sigma * lambda_lower / (lambda_upper - sigma * lambda_lower)
        self.width = sigma + (sigma - 1.0) * self.eps
        # λ(u) is inside the term; the term's outer weight stays 1.
        self.smoothness_weights = {"l2c2": 1.0}
        self._row_weights: torch.Tensor | None = None
        self._l2c2_losses = self.fused_terms(l2c2_losses)

    def constraint_weight(self, u_inf_norm: torch.Tensor) -> torch.Tensor:
        """λ(u) = ε·λ_upper / (‖u‖∞ + ε) per row."""
        return self.eps * self.lambda_upper / (u_inf_norm + self.eps)

    def neighbour_states(self, batch: RolloutStorage.Batch) -> dict[str, ActorState]:
        """The similar state s̄ between s_t and s_{t-1}; keeps λ(u) for :meth:`smoothness_losses`."""
        current = self.current_state(batch)
        previous = self.previous_state(batch, 1)
        similar: dict[str, torch.Tensor] = {}
        u_inf_norm: torch.Tensor | None = None
        for group, value in current.items():
            u = (torch.rand_like(value) * 2.0 - 1.0) * self.width
            similar[group] = value + (previous[group] - value) * u
            group_norm = u.abs().amax(dim=-1)
            u_inf_norm = group_norm if u_inf_norm is None else torch.maximum(u_inf_norm, group_norm)
        # Drawn here with s̄, used by this mini-batch's smoothness_losses() right after.
        self._row_weights = self.constraint_weight(u_inf_norm)  # type: ignore[arg-type]
        return {"similar": similar}

    def smoothness_losses(self, batch: RolloutStorage.Batch, actor: ActorPass) -> dict[str, torch.Tensor]:
        """λ(u)-weighted mse between μ(s_t) and μ(s̄), over rows whose s_{t-1} shares s_t's episode."""
        assert self._row_weights is not None
        return self._l2c2_losses(
            actor.means["t"], actor.means["similar"], self._row_weights, self.previous_valid(batch, 1)
        )


class GradCAPS(SmoothPPO):
    """PPO + Grad-CAPS: ASAP's temporal term L_T alone (see :func:`asap_robotics.rl.asap.temporal_loss`).

    Args:
        lambda_t: weight of L_T on μ(s_t), μ(s_{t-1}), μ(s_{t-2}) (in-episode triples only).
        temporal_form: ``"reference"`` (default) or ``"paper"`` (Eq. 16) form.
        temporal_eps: ε of L_T.
        **ppo_kwargs: rsl-rl PPO's hyperparameters, and SmoothPPO's ``graph_smoothness``,
            ``compile_smoothness`` and ``compile_mode``.
    """

    def __init__(
        self,
        actor: MLPModel,
        critic: MLPModel,
        storage: RolloutStorage,
        lambda_t: float = 0.1,
        temporal_form: TemporalForm = "reference",
        temporal_eps: float = TEMPORAL_EPS,
        **ppo_kwargs,
    ) -> None:
        if temporal_form not in ("reference", "paper"):
            raise ValueError(f"unknown temporal_form {temporal_form!r}; choose 'reference' or 'paper'")
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.temporal_form: TemporalForm = temporal_form
        self.temporal_eps = temporal_eps
        self.smoothness_weights = {"gradcaps_L_T": lambda_t}
        self._gradcaps_losses = self.fused_terms(gradcaps_losses)

    def neighbour_states(self, batch: RolloutStorage.Batch) -> dict[str, ActorState]:
        """s_{t-1} and s_{t-2}."""
        return {"t-1": self.previous_state(batch, 1), "t-2": self.previous_state(batch, 2)}

    def smoothness_losses(self, batch: RolloutStorage.Batch, actor: ActorPass) -> dict[str, torch.Tensor]:
        """L_T over rows whose s_{t-1}, s_{t-2} share s_t's episode."""
        return self._gradcaps_losses(
            actor.means["t"],
            actor.means["t-1"],
            actor.means["t-2"],
            self.previous_valid(batch, 2),
            self.temporal_form,
            self.temporal_eps,
        )
