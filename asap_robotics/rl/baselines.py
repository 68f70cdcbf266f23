"""The smoothness baselines ASAP is compared against, in its framework (:mod:`asap_robotics.rl.smooth_ppo`).

CAPS and Grad-CAPS act on the actor's mean action μ, L2C2 on the action distribution and the value; all on
states normalized like the networks' inputs, with temporal neighbours masked at episode boundaries exactly
as ASAP's. The actor is rsl-rl's plain ``MLPModel``.

- :class:`CAPS` (Mysore et al. 2021): temporal ``0.5·mse(μ(s_t), μ(s_{t-1}))`` on consecutive in-episode
  states + spatial ``0.5·mse(μ(s_t), μ(s_t + N(0, σ²)))``. Defaults λT = 0.1, λS = 0.5, σ = 0.2, the
  values the ASAP authors used for their PPO CAPS baseline on most Gymnasium tasks.
- :class:`L2C2` (Kobayashi 2022): a Hellinger term on the action distributions and a value term between
  s_t and a similar state drawn around it, see its docstring. Defaults σ = 1, λ_lower = 0.1, λ_upper = 10,
  β = 0.1, the ASAP authors' PPO settings on most Gymnasium tasks.
- :class:`GradCAPS` (Lee et al. 2024): ASAP's L_T alone (reference form by default). Default λT = 0.1, the
  ASAP authors' PPO Grad-CAPS setting on most Gymnasium tasks and the Reach-Franka λT of ASAP.

Loss-dict keys: ``caps_L_T``, ``caps_L_S``; ``l2c2_policy``, ``l2c2_value``; ``gradcaps_L_T``; each method
also ``smoothness`` (its λ-weighted sum), beside PPO's ``surrogate``, ``value`` and ``entropy``.
"""

from __future__ import annotations

from typing import ClassVar

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import GaussianDistribution, HeteroscedasticGaussianDistribution
from rsl_rl.storage import RolloutStorage

from asap_robotics.rl.asap import temporal_loss
from asap_robotics.rl.config import TEMPORAL_EPS, TemporalForm
from asap_robotics.rl.smooth_ppo import ActorPass, ActorState, SmoothPPO, masked_mean, row_weights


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


def hellinger_squared(mean: torch.Tensor, mean_other: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """Squared Hellinger distance H² = 1 − BC per row between N(mean, diag std²) and N(mean_other, diag std²).

    For two Gaussians of equal diagonal std the Bhattacharyya coefficient is
    BC = exp(−Σ_j (μ_j − μ'_j)² / (8 σ_j²)), so H² ∈ [0, 1): it grows like ‖Δμ/σ‖²/8 for close means and
    depends on σ (a wider policy is closer to its neighbour), unlike a squared distance of the means.

    Args:
        mean, mean_other: (batch, action_dim) the two means.
        std: (batch, action_dim) or (action_dim,) the common std.
    """
    return 1.0 - torch.exp(-0.125 * ((mean - mean_other) / std).square().sum(dim=-1))


def l2c2_losses(
    mean: torch.Tensor,
    mean_similar: torch.Tensor,
    std: torch.Tensor,
    value: torch.Tensor,
    value_similar: torch.Tensor,
    policy_weight: torch.Tensor,
    value_weight: torch.Tensor,
    valid: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """L2C2's policy and value terms, each a mean over the ``valid`` rows of a per-row weight × distance.

    - ``l2c2_policy``: λ_π · H²(π(·|s), π(·|s̄)), see :func:`hellinger_squared`;
    - ``l2c2_value``: λ_V · ½|V(s) − V(s̄)|.

    Args:
        mean, mean_similar: (batch, action_dim) μ(s), μ(s̄).
        std: (batch, action_dim) the policy's std (state-independent: the same at s and s̄).
        value, value_similar: (batch, 1) V(s), V(s̄).
        policy_weight, value_weight: (batch,) λ_π and λ_V of each row's draw.
        valid: (batch,) bool, the neighbour that spans the row's region lies in the episode of s.
    """
    weights = row_weights(valid)  # shared by both terms
    policy_distance = hellinger_squared(mean, mean_similar, std)
    value_distance = 0.5 * (value - value_similar).abs().sum(dim=-1)
    return {
        "l2c2_policy": masked_mean(policy_weight * policy_distance, weights),
        "l2c2_value": masked_mean(value_weight * value_distance, weights),
    }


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
        **ppo_kwargs: rsl-rl PPO's hyperparameters, and SmoothPPO's options (``capture_update``,
            ``mini_batch_layout``, ``graph_smoothness``, ``compile_smoothness``, ``compile_mode``).
    """

    history_neighbours: ClassVar[dict[str, int]] = {"t-1": 1}
    """s_{t-1}, for the temporal term."""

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
        """A Gaussian perturbation of s_t, for the spatial term."""
        current = self.current_state(batch)
        perturbed = {group: value + self.sigma * torch.randn_like(value) for group, value in current.items()}
        return {"perturbed": perturbed}

    def smoothness_losses(self, batch: RolloutStorage.Batch, actor: ActorPass) -> dict[str, torch.Tensor]:
        """CAPS's temporal (masked at episode boundaries) and spatial terms."""
        return self._caps_losses(
            actor.means["t"], actor.means["t-1"], actor.means["perturbed"], self.previous_valid(batch, 1)
        )


class L2C2(SmoothPPO):
    """PPO + L2C2 (Kobayashi 2022): a local Lipschitz constraint on the policy and the value function.

    For each transition, with s = s_t and its temporal neighbour s' = s_{t-1} (same episode only), a similar
    state is drawn per element in the box the transition spans, scaled by σ::

        s̄ = s + (s' − s) ⊙ u,   u ~ U(−w, w),   w = σ + (σ − 1)·ε,   ε = σ·λ_lower / (λ_upper − σ·λ_lower)

    and the two networks are penalized for changing more between s and s̄ than their distance allows::

        L = mean over valid rows of  λ_π(u)·H²(π(·|s), π(·|s̄)) + λ_V(u)·½|V(s) − V(s̄)|
        λ_π(u) = ε·λ_upper / (‖u‖∞ + ε),   λ_V(u) = β·λ_π(u) / (‖u‖∞ + ε)

    λ_π grows as s̄ approaches s (the same change over a shorter distance breaks a Lipschitz bound more):
    it is λ_upper at u = 0 and λ_lower at the box's edge ‖u‖∞ = w, for every σ. H² is the squared Hellinger
    distance of the two action distributions (:func:`hellinger_squared`). ‖u‖∞ is taken over the elements
    that moved between s' and s: where s'_j = s_j, s̄_j = s_j whatever u_j is.

    What this follows, and where it departs. Checked: the ASAP authors' L2C2 baseline (github
    AIRLABkhu/ASAP, ``ppo/models/custom_ppo.py`` ``L2C2PPO``, with ``ppo/tests/modules/params.py``); of
    Kobayashi's paper (arXiv 2202.07152) only the abstract could be read here ("the spatio-temporal locally
    compact space ... from the state transition at each time step"); a summary of Kobayashi & Yamanaka 2026
    ("Redesigning Regularization for Effective Policy Smoothing") says the original measured the policy
    with the Hellinger distance, which their L2C2-v2 replaces by a KL divergence (v2, github
    prinlab/rsl_rl_l2c2, takes s' = s_{t+1} and perturbs every observation group; it is not what this
    class implements):

    - ε, w, u, s̄, λ_π, λ_V, the ½|ΔV| value distance and the defaults σ = 1, λ_lower = 0.1,
      λ_upper = 10, β = 0.1 (the authors' setting on most Gymnasium tasks) are the reference's.
    - H² in closed form. The reference estimates it by Monte Carlo, 1 − mean of √(π(a|s̄)/π(a|s)) over 4
      actions a ~ π(·|s), clamped at 0; the closed form is that estimator's expectation, without its noise.
      It needs a Gaussian policy with a state-independent std (rsl-rl's default), which is checked.
    - s' is the preceding state of the same episode. The reference takes the next row of a shuffled
      mini-batch (in effect a random state); the paper builds the region from the transition s_t → s_{t+1}.
      u is symmetric, so the region has the same shape around s; the first state of each episode has no
      s' and is left out (the reference has no episode mask).
    - ‖u‖∞ only over moved elements: the reference's (s̄ − s)/(s' − s + 1e-8) is 0 at the others too.
    - The critic may read other observation groups than the actor (reach's critic has its own noise-free
      copy; ANYmal's is privileged). The neighbours of the critic's groups are stored as well
      (``stores_critic_neighbours``), each group gets its u (one draw per group, shared where both networks
      read the same group), and λ_V takes ‖u‖∞ over the critic's input, λ_π over the actor's.
    - Both terms are averaged over the mini-batch rows whose s' shares the episode of s.

    Args:
        sigma: σ, scale of the sampling box (w = σ + (σ − 1)·ε).
        lambda_lower: λ_lower, λ_π at the edge of the box.
        lambda_upper: λ_upper, λ_π as s̄ approaches s.
        beta: β, scale of the value term's weight λ_V relative to λ_π.
        **ppo_kwargs: rsl-rl PPO's hyperparameters, and SmoothPPO's options (``capture_update``,
            ``mini_batch_layout``, ``graph_smoothness``, ``compile_smoothness``, ``compile_mode``).
    """

    stores_critic_neighbours = True

    def __init__(
        self,
        actor: MLPModel,
        critic: MLPModel,
        storage: RolloutStorage,
        sigma: float = 1.0,
        lambda_lower: float = 0.1,
        lambda_upper: float = 10.0,
        beta: float = 0.1,
        **ppo_kwargs,
    ) -> None:
        if not 0.0 < sigma * lambda_lower < lambda_upper:
            raise ValueError(
                f"L2C2 needs 0 < sigma·lambda_lower < lambda_upper, got {sigma=}, {lambda_lower=}, "
                f"{lambda_upper=}"
            )
        if beta < 0.0:
            raise ValueError(f"L2C2 needs beta >= 0, got {beta=}")
        distribution = actor.distribution
        if not isinstance(distribution, GaussianDistribution) or isinstance(
            distribution, HeteroscedasticGaussianDistribution
        ):
            raise ValueError(
                "L2C2's Hellinger term needs a Gaussian policy with a state-independent std "
                f"(rsl-rl's GaussianDistribution), got {type(distribution).__name__}"
            )
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.sigma = sigma
        self.lambda_lower = lambda_lower
        self.lambda_upper = lambda_upper
        self.beta = beta
        self.eps = sigma * lambda_lower / (lambda_upper - sigma * lambda_lower)
        self.width = sigma + (sigma - 1.0) * self.eps
        # λ_π and λ_V are inside the terms; their outer weights stay 1.
        self.smoothness_weights = {"l2c2_policy": 1.0, "l2c2_value": 1.0}
        self._draw: dict[str, torch.Tensor] | None = None
        self._l2c2_losses = self.fused_terms(l2c2_losses)

    def constraint_weight(self, u_inf_norm: torch.Tensor) -> torch.Tensor:
        """λ_π(u) = ε·λ_upper / (‖u‖∞ + ε) per row."""
        return self.eps * self.lambda_upper / (u_inf_norm + self.eps)

    def value_weight(self, u_inf_norm: torch.Tensor) -> torch.Tensor:
        """λ_V(u) = β·λ_π(u) / (‖u‖∞ + ε) per row."""
        return self.beta * self.constraint_weight(u_inf_norm) / (u_inf_norm + self.eps)

    def neighbour_states(self, batch: RolloutStorage.Batch) -> dict[str, ActorState]:
        """The similar state s̄ of every stored group; keeps the critic's s̄ and both weights for
        :meth:`smoothness_losses`."""
        current = self.current_state(batch, self._history_groups)
        previous = self.previous_state(batch, 1, self._history_groups)
        similar: dict[str, torch.Tensor] = {}
        moved_u: dict[str, torch.Tensor] = {}
        for group, value in current.items():
            u = (torch.rand_like(value) * 2.0 - 1.0) * self.width
            step = previous[group] - value
            similar[group] = value + step * u
            moved_u[group] = (u.abs() * (step != 0.0)).amax(dim=-1)

        def inf_norm(groups: list[str]) -> torch.Tensor:
            return torch.stack([moved_u[group] for group in groups]).amax(dim=0)

        # Drawn here with s̄, used by this mini-batch's smoothness_losses() right after.
        self._draw = {
            "policy_weight": self.constraint_weight(inf_norm(self._actor_groups)),
            "value_weight": self.value_weight(inf_norm(self._critic_groups)),
            **{f"critic/{group}": similar[group] for group in self._critic_groups},
        }
        return {"similar": {group: similar[group] for group in self._actor_groups}}

    def smoothness_losses(self, batch: RolloutStorage.Batch, actor: ActorPass) -> dict[str, torch.Tensor]:
        """L2C2's policy and value terms over the rows whose s_{t-1} shares s_t's episode."""
        assert self._draw is not None
        draw = self._draw
        # V(s) and V(s̄) in one critic pass; a plain dict, as the actor's input (the critic looks groups up)
        critic_input = {
            group: torch.cat([batch.observations[group], draw[f"critic/{group}"]])
            for group in self._critic_groups
        }
        value, value_similar = self.critic(critic_input).float().chunk(2)
        return self._l2c2_losses(
            actor.means["t"],
            actor.means["similar"],
            self.actor.distribution.std.float(),  # type: ignore[union-attr]
            value,
            value_similar,
            draw["policy_weight"],
            draw["value_weight"],
            self.previous_valid(batch, 1),
        )


class GradCAPS(SmoothPPO):
    """PPO + Grad-CAPS: ASAP's temporal term L_T alone (see :func:`asap_robotics.rl.asap.temporal_loss`).

    Args:
        lambda_t: weight of L_T on μ(s_t), μ(s_{t-1}), μ(s_{t-2}) (in-episode triples only).
        temporal_form: ``"reference"`` (default) or ``"paper"`` (Eq. 16) form.
        temporal_eps: ε of L_T.
        **ppo_kwargs: rsl-rl PPO's hyperparameters, and SmoothPPO's options (``capture_update``,
            ``mini_batch_layout``, ``graph_smoothness``, ``compile_smoothness``, ``compile_mode``).
    """

    history_neighbours: ClassVar[dict[str, int]] = {"t-1": 1, "t-2": 2}
    """s_{t-1} and s_{t-2}."""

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
