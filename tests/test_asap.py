"""ASAP, the baselines and the predictor actor: losses by hand, gradients, episode masks, whole runner path.

The algorithms run on a small linear system written here as an rsl-rl ``VecEnv`` and are driven by
rsl-rl's own ``OnPolicyRunner`` with ``asap_robotics.rl.config.train_cfg``, so construction, rollout,
storage, shuffling, update, logging and checkpoints are the real ones.
"""

from __future__ import annotations

import copy
import math
from typing import Any, TypedDict

import numpy as np
import pytest
import torch
from rsl_rl.algorithms import PPO
from rsl_rl.env import VecEnv
from rsl_rl.models import MLPModel
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from asap_robotics.equivalence import copy_rollout
from asap_robotics.rl.asap import ASAP, alignment_loss, prediction_loss, temporal_loss
from asap_robotics.rl.baselines import CAPS, L2C2, GradCAPS, hellinger_squared, l2c2_losses
from asap_robotics.rl.config import AgentConfig, PolicyConfig, PPOConfig, train_cfg
from asap_robotics.rl.models import PredictorMLPModel
from asap_robotics.rl.smooth_ppo import (
    ActorPass,
    SmoothPPO,
    history_key,
    masked_mean,
    sum_over_rows,
    valid_key,
)

OBS_DIM, CRITIC_EXTRA_DIM, NUM_ACTIONS = 3, 2, 2


class LinearSystemEnv(VecEnv):
    """x' = A x + B a + noise, reward −|x|²·dt; episodes end when |x| leaves a ball or time runs out."""

    def __init__(self, num_envs: int = 8, max_episode_length: int = 12, seed: int = 0) -> None:
        self.num_envs = num_envs
        self.num_actions = NUM_ACTIONS
        self.max_episode_length = max_episode_length
        self.device = "cpu"
        self.cfg = {"name": "linear_system"}
        self.generator = torch.Generator().manual_seed(seed)
        self.a_matrix = torch.tensor([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.05, 0.0, 0.95]])
        self.b_matrix = torch.tensor([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]])
        self.state = self._initial_states(num_envs)
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long)

    def _initial_states(self, count: int) -> torch.Tensor:
        return torch.rand(count, OBS_DIM, generator=self.generator) * 2.0 - 1.0

    def get_observations(self) -> TensorDict:
        critic_extra = torch.stack([self.state.norm(dim=-1), self.episode_length_buf.float() / 10], dim=-1)
        return TensorDict(
            {"policy": self.state.clone(), "critic": torch.cat([self.state, critic_extra], dim=-1)},
            batch_size=[self.num_envs],
        )

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        noise = 0.01 * torch.randn(self.num_envs, OBS_DIM, generator=self.generator)
        self.state = self.state @ self.a_matrix.T + actions.clamp(-3, 3) @ self.b_matrix.T + noise
        self.episode_length_buf += 1
        rewards = -(self.state.square().sum(dim=-1)) * 0.1
        terminated = self.state.norm(dim=-1) > 3.0
        time_outs = self.episode_length_buf >= self.max_episode_length
        dones = terminated | time_outs
        if dones.any():
            self.state[dones] = self._initial_states(int(dones.sum()))
            self.episode_length_buf[dones] = 0
        return self.get_observations(), rewards, dones.long(), {"time_outs": time_outs}


def small_agent(actor_obs_normalization: bool = True) -> AgentConfig:
    return AgentConfig(
        experiment_name="test_asap",
        max_iterations=3,
        num_steps_per_env=8,
        policy=PolicyConfig(
            actor_hidden_dims=(16, 16),
            critic_hidden_dims=(16, 16),
            actor_obs_normalization=actor_obs_normalization,
            critic_obs_normalization=True,
        ),
        ppo=PPOConfig(num_learning_epochs=2, num_mini_batches=2),
    )


def make_runner(
    algo: str, env: VecEnv | None = None, log_dir: str | None = None, **overrides
) -> OnPolicyRunner:
    torch.manual_seed(0)
    cfg = train_cfg(small_agent(), algo, overrides)
    return OnPolicyRunner(env or LinearSystemEnv(), cfg, log_dir=log_dir, device="cpu")


def stock_ppo_runner() -> OnPolicyRunner:
    """The runner of ``make_runner("ppo")`` with rsl-rl's own PPO in place of the smoothness loop."""
    torch.manual_seed(0)
    cfg = train_cfg(small_agent(), "ppo")
    cfg["algorithm"]["class_name"] = "rsl_rl.algorithms:PPO"
    return OnPolicyRunner(LinearSystemEnv(), cfg, log_dir=None, device="cpu")


def batch_of(observations: TensorDict) -> RolloutStorage.Batch:
    return RolloutStorage.Batch(observations=observations)


# ---------------------------------------------------------------------------------------------------------
# The loss formulas against hand-computed numbers
# ---------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("rows", [1, 64, 1000])
def test_a_compiled_sum_over_rows_in_blocks_is_the_plain_sum(rows: int) -> None:
    values = torch.randn(rows, generator=torch.Generator().manual_seed(rows), dtype=torch.float64)
    compiled = torch.compile(sum_over_rows, dynamic=False)(values)
    assert compiled.item() == pytest.approx(values.sum().item(), rel=1e-12, abs=1e-12)


def test_masked_mean_averages_valid_rows_only() -> None:
    values = torch.tensor([[1.0, 3.0], [5.0, 7.0], [100.0, 100.0]])
    assert masked_mean(values, torch.tensor([True, True, False])).item() == pytest.approx(4.0)
    assert masked_mean(values, torch.tensor([False, False, False])).item() == 0.0


def test_prediction_and_alignment_losses_by_hand() -> None:
    prediction = torch.tensor([[1.0, 2.0], [3.0, 4.0], [9.0, 9.0]])
    mean = torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.0, 0.0]])
    valid = torch.tensor([True, True, False])
    # squared errors: row 0 -> 1, 4 (mean 2.5); row 1 -> 4, 9 (mean 6.5); row 2 dropped
    assert prediction_loss(prediction, mean, valid).item() == pytest.approx((2.5 + 6.5) / 2)
    assert alignment_loss(mean, prediction, valid).item() == pytest.approx(0.5 * (2.5 + 6.5) / 2)


def test_temporal_loss_reference_form_by_hand() -> None:
    a_next = torch.tensor([[1.0, 0.5], [0.2, -0.3], [50.0, 50.0]])
    a_mid = torch.tensor([[0.0, 0.5], [0.1, 0.0], [0.0, 0.0]])
    a_prev = torch.tensor([[0.0, 0.5], [0.3, 0.2], [0.0, 0.0]])
    valid = torch.tensor([True, True, False])
    expected_elements = []
    for row in range(2):
        for dim in range(2):
            n, m, p = (float(x[row, dim]) for x in (a_next, a_mid, a_prev))
            expected_elements.append(0.5 * (n - 2 * m + p) ** 2 * math.tanh(1.0 / (n - p + 1e-4) ** 2))
    # row 0 dim 0: 0.5·1²·tanh(1/1.0001²) ≈ 0.3807; row 0 dim 1: 0 (constant action)
    assert expected_elements[0] == pytest.approx(0.5 * math.tanh(1 / 1.0001**2))
    assert expected_elements[1] == 0.0
    loss = temporal_loss(a_next, a_mid, a_prev, valid, form="reference")
    assert loss.item() == pytest.approx(np.mean(expected_elements), rel=1e-6)


def test_temporal_loss_paper_form_by_hand() -> None:
    a_next = torch.tensor([[1.0, 0.5], [0.2, -0.3]])
    a_mid = torch.tensor([[0.0, 0.5], [0.1, 0.0]])
    a_prev = torch.tensor([[0.0, 0.5], [0.3, 0.2]])
    valid = torch.tensor([True, True])
    expected_rows = []
    for row in range(2):
        norm_squared = 0.0
        for dim in range(2):
            n, m, p = (float(x[row, dim]) for x in (a_next, a_mid, a_prev))
            norm_squared += ((n - 2 * m + p) / (abs(math.tanh(n - p)) + 1e-4)) ** 2
        expected_rows.append(norm_squared)
    loss = temporal_loss(a_next, a_mid, a_prev, valid, form="paper")
    assert loss.item() == pytest.approx(np.mean(expected_rows), rel=1e-6)
    with pytest.raises(ValueError, match="temporal_form"):
        temporal_loss(a_next, a_mid, a_prev, valid, form="other")  # type: ignore[arg-type]


def test_temporal_loss_weight_is_stop_gradient() -> None:
    a_next = torch.tensor([[0.7]], requires_grad=True)
    a_mid = torch.tensor([[0.2]], requires_grad=True)
    a_prev = torch.tensor([[-0.1]], requires_grad=True)
    temporal_loss(a_next, a_mid, a_prev, torch.tensor([True])).backward()
    # d/da_next of 0.5·d²·w with w constant is d·w (d: second difference); a gradient through w adds to it
    second_difference, weight = 0.7 - 0.4 - 0.1, math.tanh(1 / (0.8 + 1e-4) ** 2)
    next_grad, mid_grad = a_next.grad, a_mid.grad
    assert next_grad is not None and mid_grad is not None
    assert next_grad.item() == pytest.approx(second_difference * weight, rel=1e-5)
    assert mid_grad.item() == pytest.approx(-2 * second_difference * weight, rel=1e-5)


def caps_batch(valid_t1: list[bool]) -> RolloutStorage.Batch:
    size = len(valid_t1)
    return batch_of(
        TensorDict(
            {valid_key(1): torch.tensor(valid_t1), valid_key(2): torch.tensor(valid_t1)}, batch_size=[size]
        )
    )


def test_caps_terms_by_hand() -> None:
    caps = make_runner("caps").alg
    assert isinstance(caps, CAPS)
    mean_t = torch.tensor([[1.0, 1.0], [0.0, 2.0], [5.0, 5.0]])
    actor = ActorPass(
        means={
            "t": mean_t,
            "t-1": torch.tensor([[0.0, 1.0], [0.0, 0.0], [-5.0, -5.0]]),
            "perturbed": torch.tensor([[1.0, 0.0], [1.0, 2.0], [5.0, 6.0]]),
        },
    )
    terms = caps.smoothness_losses(caps_batch([True, True, False]), actor)
    # temporal: rows 0, 1 -> squared differences (1, 0) and (0, 4), means 0.5 and 2 -> 0.5·1.25; row 2 dropped
    assert terms["caps_L_T"].item() == pytest.approx(0.5 * (0.5 + 2.0) / 2)
    # spatial: every row -> means 0.5, 0.5, 0.5
    assert terms["caps_L_S"].item() == pytest.approx(0.5 * 0.5)


L2C2_EPS = 0.1 / (10.0 - 0.1)  # ε of the defaults σ = 1, λ_lower = 0.1, λ_upper = 10


@pytest.mark.parametrize("sigma", [1.0, 2.0])
def test_l2c2_weights_span_their_bounds(sigma: float) -> None:
    """λ_π is λ_upper at u = 0 and λ_lower at the edge of the box, for any σ; λ_V = β·λ_π / (‖u‖∞ + ε)."""
    l2c2 = make_runner("l2c2", sigma=sigma).alg
    assert isinstance(l2c2, L2C2)
    eps = sigma * 0.1 / (10.0 - sigma * 0.1)
    assert l2c2.eps == pytest.approx(eps)
    assert l2c2.width == pytest.approx(sigma + (sigma - 1.0) * eps)
    assert l2c2.constraint_weight(torch.tensor([0.0])).item() == pytest.approx(10.0)
    assert l2c2.constraint_weight(torch.tensor([l2c2.width])).item() == pytest.approx(0.1)
    u = torch.tensor([0.3])
    expected = 0.1 * (eps * 10.0 / (0.3 + eps)) / (0.3 + eps)
    assert l2c2.value_weight(u).item() == pytest.approx(expected)


def test_hellinger_closed_form_is_the_integral_and_the_reference_estimators_mean() -> None:
    mean, other, std = torch.tensor([[0.3, -0.2]]), torch.tensor([[-0.1, 0.4]]), torch.tensor([0.5, 0.8])
    closed = hellinger_squared(mean, other, std).item()
    # 1 − BC with BC = Π_j ∫ √(p_j q_j) da, integrated numerically
    grid = np.linspace(-8.0, 8.0, 40001)
    coefficient = 1.0
    for m, o, s in zip(mean[0].tolist(), other[0].tolist(), std.tolist(), strict=True):
        p = np.exp(-0.5 * ((grid - m) / s) ** 2) / (s * math.sqrt(2 * math.pi))
        q = np.exp(-0.5 * ((grid - o) / s) ** 2) / (s * math.sqrt(2 * math.pi))
        coefficient *= np.trapezoid(np.sqrt(p * q), grid)
    assert closed == pytest.approx(1.0 - coefficient, rel=1e-6)
    # The reference's Monte Carlo estimate: 1 − mean of √(π(a|s̄)/π(a|s)) over a ~ π(·|s)
    generator = torch.Generator().manual_seed(0)
    samples = mean + std * torch.randn(400_000, 2, generator=generator, dtype=torch.float64)
    log_p = torch.distributions.Normal(mean, std).log_prob(samples).sum(-1)
    log_q = torch.distributions.Normal(other, std).log_prob(samples).sum(-1)
    assert 1.0 - torch.exp(0.5 * (log_q - log_p)).mean().item() == pytest.approx(closed, abs=2e-3)


def test_l2c2_terms_by_hand_on_two_states() -> None:
    """Two states with chosen μ(s), μ(s̄), σ, V(s), V(s̄) and ‖u‖∞, against the formulas written out."""
    l2c2 = make_runner("l2c2").alg
    mean = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
    mean_similar = torch.tensor([[0.4, -0.2], [1.0, 0.5]])
    std = torch.tensor([[0.5, 1.0], [0.5, 1.0]])
    value, value_similar = torch.tensor([[1.0], [2.0]]), torch.tensor([[0.5], [2.5]])
    u_norm = torch.tensor([0.5, 0.1])
    args = (
        mean,
        mean_similar,
        std,
        value,
        value_similar,
        l2c2.constraint_weight(u_norm),
        l2c2.value_weight(u_norm),
    )

    policy_weight = [L2C2_EPS * 10.0 / (u + L2C2_EPS) for u in (0.5, 0.1)]
    value_weight = [0.1 * w / (u + L2C2_EPS) for w, u in zip(policy_weight, (0.5, 0.1), strict=True)]
    # H² = 1 − exp(−Σ (Δμ/σ)² / 8): row 0 (0.8² + 0.2²) = 0.68, row 1 (0 + 0.5²) = 0.25
    hellinger = [1.0 - math.exp(-0.68 / 8.0), 1.0 - math.exp(-0.25 / 8.0)]
    value_distance = [0.5 * 0.5, 0.5 * 0.5]  # ½|V(s) − V(s̄)|

    both = l2c2_losses(*args, torch.tensor([True, True]))
    assert both["l2c2_policy"].item() == pytest.approx(
        (policy_weight[0] * hellinger[0] + policy_weight[1] * hellinger[1]) / 2, rel=1e-6
    )
    assert both["l2c2_value"].item() == pytest.approx(
        (value_weight[0] * value_distance[0] + value_weight[1] * value_distance[1]) / 2, rel=1e-6
    )
    first = l2c2_losses(*args, torch.tensor([True, False]))  # the second state has no neighbour
    assert first["l2c2_policy"].item() == pytest.approx(policy_weight[0] * hellinger[0], rel=1e-6)
    assert first["l2c2_value"].item() == pytest.approx(value_weight[0] * value_distance[0], rel=1e-6)


def l2c2_batch(current: torch.Tensor, previous: torch.Tensor) -> RolloutStorage.Batch:
    """A batch of the linear system's layout (critic = policy state + 2 more) with the given s_t, s_{t-1}."""
    extra = torch.tensor([[0.5, 0.1]]).expand(len(current), -1)
    return batch_of(
        TensorDict(
            {
                "policy": current,
                "critic": torch.cat([current, extra], -1),
                history_key("policy", 1): previous,
                history_key("critic", 1): torch.cat([previous, extra + 1.0], -1),
                valid_key(1): torch.ones(len(current), dtype=torch.bool),
            },
            batch_size=[len(current)],
        )
    )


def test_l2c2_similar_states_of_the_actor_and_critic_groups() -> None:
    """s̄ = s + (s' − s)·u within the box for both networks' inputs; unmoved elements stay; each network's
    weight from ‖u‖∞ over its own input's moved elements; the critic evaluated on its s̄."""
    l2c2 = make_runner("l2c2").alg
    current = torch.tensor([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    previous = torch.tensor([[1.0, -2.0, 4.0], [1.0, 5.0, 3.0]])  # row 1 moved in element 1 only
    batch = l2c2_batch(current, previous)
    torch.manual_seed(4)
    similar = l2c2.neighbour_states(batch)["similar"]
    assert set(similar) == {"policy"}
    draw = l2c2._draw
    assert draw is not None
    norms = {}
    for group, s_bar in (("policy", similar["policy"]), ("critic", draw["critic/critic"])):
        s, s_prev = batch.observations[group], batch.observations[history_key(group, 1)]
        moved = s_prev != s
        u = torch.where(moved, (s_bar - s) / torch.where(moved, s_prev - s, 1.0), 0.0)
        assert torch.all(u.abs() <= l2c2.width)
        assert torch.equal(s_bar[~moved], s[~moved])
        norms[group] = u.abs().amax(-1)
    assert torch.allclose(draw["policy_weight"], l2c2.constraint_weight(norms["policy"]))
    assert torch.allclose(draw["value_weight"], l2c2.value_weight(norms["critic"]))

    actor = l2c2.evaluate_actor(batch)
    terms = l2c2.smoothness_losses(batch, actor)
    with torch.no_grad():
        values = l2c2.critic({"critic": batch.observations["critic"]})
        values_similar = l2c2.critic({"critic": l2c2._draw["critic/critic"]})
        expected = l2c2_losses(
            actor.means["t"],
            actor.means["similar"],
            l2c2.actor.distribution.std,
            values,
            values_similar,
            l2c2._draw["policy_weight"],
            l2c2._draw["value_weight"],
            batch.observations[valid_key(1)],
        )
    for name in ("l2c2_policy", "l2c2_value"):
        assert terms[name].item() == pytest.approx(expected[name].item(), rel=1e-5)
        assert terms[name].item() > 0.0


def test_l2c2_stores_the_critics_neighbours_and_trains_both_networks() -> None:
    runner = make_runner("l2c2")
    collect(runner, runner.cfg["num_steps_per_env"])
    alg = runner.alg
    stored = alg.storage.observations
    assert history_key("critic", 1) in stored.keys()  # noqa: SIM118 (a TensorDict)
    # the linear system's critic input starts with the policy's state: both histories from the same steps
    assert torch.equal(stored[history_key("critic", 1)][..., :OBS_DIM], stored[history_key("policy", 1)])
    batch = next(alg.storage.mini_batch_generator(1, 1))
    assert batch.observations[valid_key(1)].any()

    alg.optimizer.zero_grad()
    alg.smoothness_losses(batch, alg.evaluate_actor(batch))["l2c2_policy"].backward()
    assert gradient_norms(alg.actor.mlp) > 0.0
    assert alg.actor.distribution.std_param.grad.abs().sum() > 0.0  # a distribution distance: σ matters
    assert gradient_norms(alg.critic) == 0.0
    alg.optimizer.zero_grad()
    alg.smoothness_losses(batch, alg.evaluate_actor(batch))["l2c2_value"].backward()
    assert gradient_norms(alg.critic) > 0.0
    assert gradient_norms(alg.actor) == 0.0


def test_l2c2_refuses_a_state_dependent_std() -> None:
    cfg = train_cfg(small_agent(), "l2c2")
    cfg["actor"]["distribution_cfg"] = {"class_name": "rsl_rl.modules:HeteroscedasticGaussianDistribution"}
    with pytest.raises(ValueError, match="state-independent std"):
        OnPolicyRunner(LinearSystemEnv(), cfg, log_dir=None, device="cpu")


# ---------------------------------------------------------------------------------------------------------
# The predictor actor
# ---------------------------------------------------------------------------------------------------------


class ActorKwargs(TypedDict):
    hidden_dims: list[int]
    obs_normalization: bool
    distribution_cfg: dict[str, Any]


def predictor_and_plain_models() -> tuple[PredictorMLPModel, MLPModel, TensorDict]:
    obs = TensorDict({"policy": torch.randn(5, OBS_DIM)}, batch_size=[5])
    kwargs: ActorKwargs = {
        "hidden_dims": [16, 8],
        "obs_normalization": True,
        "distribution_cfg": {"class_name": "rsl_rl.modules:GaussianDistribution", "init_std": 0.5},
    }
    groups = {"actor": ["policy"]}
    predictor = PredictorMLPModel(obs, groups, "actor", NUM_ACTIONS, **kwargs)
    predictor.train()
    predictor.update_normalization(TensorDict({"policy": 3 + 2 * torch.randn(64, OBS_DIM)}, batch_size=[64]))
    plain = MLPModel(obs, groups, "actor", NUM_ACTIONS, **kwargs)
    missing, unexpected = plain.load_state_dict(predictor.state_dict(), strict=False)
    assert not missing and set(unexpected) == {"predictor.weight", "predictor.bias"}
    return predictor, plain, obs


def test_predictor_model_forward_is_mlp_models() -> None:
    predictor, plain, obs = predictor_and_plain_models()
    assert torch.equal(predictor(obs), plain(obs))
    torch.manual_seed(1)
    sample_predictor = predictor(obs, stochastic_output=True)
    torch.manual_seed(1)
    assert torch.equal(sample_predictor, plain(obs, stochastic_output=True))
    assert torch.equal(
        predictor.get_output_log_prob(sample_predictor), plain.get_output_log_prob(sample_predictor)
    )
    mean, prediction = predictor.mean_and_prediction(obs)
    assert torch.allclose(mean, plain(obs))
    hidden = predictor.last_hidden(obs)
    assert torch.allclose(prediction, hidden @ predictor.predictor.weight.T + predictor.predictor.bias)
    # The stacked matmul trains both layers as separate ones would.
    mlp_output, prediction = predictor.mlp_output_and_prediction(obs)
    (mlp_output.square().sum() + prediction.sum()).backward()
    fused = [p.grad.clone() for p in (*predictor.mlp[-1].parameters(), *predictor.predictor.parameters())]
    predictor.zero_grad()
    (predictor.mlp[-1](hidden).square().sum() + predictor.predictor(hidden).sum()).backward()
    separate = [p.grad for p in (*predictor.mlp[-1].parameters(), *predictor.predictor.parameters())]
    for fused_grad, separate_grad in zip(fused, separate, strict=True):
        assert separate_grad is not None and separate_grad.abs().sum() > 0
        assert torch.allclose(fused_grad, separate_grad, atol=1e-6)


def test_predictor_model_exports_the_actor_alone() -> None:
    predictor, _, obs = predictor_and_plain_models()
    flat_obs = obs["policy"]
    for exported in (predictor.as_jit(), predictor.as_onnx(verbose=False)):
        assert not any("predictor" in name for name in exported.state_dict())
        assert torch.allclose(exported(flat_obs), predictor(obs))
    scripted = torch.jit.script(predictor.as_jit())
    assert torch.allclose(scripted(flat_obs), predictor(obs))


def test_predictor_model_refuses_reshaping_distributions() -> None:
    obs = TensorDict({"policy": torch.randn(2, OBS_DIM)}, batch_size=[2])
    beta = {"class_name": "rsl_rl.modules:BetaDistribution"}
    with pytest.raises(ValueError, match="last layer"):
        PredictorMLPModel(obs, {"actor": ["policy"]}, "actor", NUM_ACTIONS, distribution_cfg=beta)


# ---------------------------------------------------------------------------------------------------------
# Neighbouring states: storage, shuffling, episode boundaries, normalization, gradients
# ---------------------------------------------------------------------------------------------------------


def collect(runner: OnPolicyRunner, num_steps: int) -> None:
    env, alg = runner.env, runner.alg
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(num_steps):
            obs, rewards, dones, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rewards, dones, extras)
        alg.compute_returns(obs)


class CountingEnv(LinearSystemEnv):
    """The linear system whose first observation feature is a serial number: step·num_envs + env + 1."""

    def __init__(self, num_envs: int = 4, max_episode_length: int = 5) -> None:
        super().__init__(num_envs, max_episode_length)
        self.steps_taken = 0

    def get_observations(self) -> TensorDict:
        obs = super().get_observations()
        obs["policy"][:, 0] = self.steps_taken * self.num_envs + torch.arange(self.num_envs) + 1.0
        return obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        self.steps_taken += 1
        return super().step(actions)


def test_neighbours_survive_shuffling_and_stop_at_dones() -> None:
    env = CountingEnv(num_envs=4, max_episode_length=5)
    runner = make_runner("asap", env=env)
    alg = runner.alg
    done_log: list[torch.Tensor] = []
    obs = env.get_observations()
    with torch.inference_mode():
        # two rollouts of 8 steps: the history must carry over the rollout boundary
        for rollout in range(2):
            for _ in range(runner.cfg["num_steps_per_env"]):
                obs, rewards, dones, extras = env.step(alg.act(obs))
                alg.process_env_step(obs, rewards, dones, extras)
                done_log.append(dones.bool().clone())
            alg.compute_returns(obs)
            if rollout == 0:
                alg.storage.clear()
    dones_by_step = torch.stack(done_log)  # (16, envs), from the first step of the first rollout
    num_envs, steps = env.num_envs, runner.cfg["num_steps_per_env"]
    assert dones_by_step.any(), "the test needs episode ends inside the rollouts"

    seen_rows = 0
    for batch in alg.storage.mini_batch_generator(num_mini_batches=4, num_epochs=1):
        serial = batch.observations["policy"][:, 0]
        step = (serial - 1).long() // num_envs  # global step index of s_t
        env_index = (serial - 1).long() % num_envs
        for lag in (1, 2):
            expected_valid = step >= lag
            for back in range(1, lag + 1):
                ok = step - back >= 0
                expected_valid &= ok & ~dones_by_step[(step - back).clamp(min=0), env_index]
            assert torch.equal(batch.observations[valid_key(lag)], expected_valid)
            previous_serial = batch.observations[history_key("policy", lag)][:, 0]
            valid = expected_valid
            assert torch.equal(previous_serial[valid], serial[valid] - lag * num_envs)
        seen_rows += len(serial)
        assert torch.all(step >= steps)  # the second rollout is the one stored
    assert seen_rows == num_envs * steps


def scripted_asap(obs_sequence: list[torch.Tensor], dones_sequence: list[list[bool]]) -> ASAP:
    """An ASAP whose rollout storage holds exactly the given observations and dones."""
    runner = make_runner("asap", env=LinearSystemEnv(num_envs=2))
    alg = runner.alg
    assert isinstance(alg, ASAP)
    with torch.inference_mode():
        for policy_obs, dones in zip(obs_sequence, dones_sequence, strict=True):
            obs = TensorDict(
                {
                    "policy": policy_obs,
                    "critic": torch.cat([policy_obs, torch.zeros(2, CRITIC_EXTRA_DIM)], -1),
                },
                batch_size=[2],
            )
            alg.act(obs)
            done_tensor = torch.tensor(dones, dtype=torch.long)
            alg.process_env_step(
                obs, torch.zeros(2), done_tensor, {"time_outs": torch.zeros(2, dtype=torch.bool)}
            )
    return alg


def losses_at(alg: ASAP, step: int, env_index: int) -> dict[str, torch.Tensor]:
    """ASAP's terms on the single stored transition (step, env)."""
    batch = batch_of(alg.storage.observations[step][env_index : env_index + 1])
    with torch.no_grad():
        return alg.smoothness_losses(batch, alg.evaluate_actor(batch))


def test_no_loss_crosses_an_episode_boundary() -> None:
    """Env 0's episode ends after the action at s_k, env 1's does not; then s_k is changed in both."""
    torch.manual_seed(3)
    k = 2
    base = [torch.randn(2, OBS_DIM) for _ in range(6)]
    changed = [x.clone() for x in base]
    changed[k] = changed[k] + 5.0
    dones = [[False, False] for _ in range(6)]
    dones[k] = [True, False]

    original, modified = scripted_asap(base, dones), scripted_asap(changed, dones)
    modified.actor.load_state_dict(original.actor.state_dict())
    # s_k is s_{t-1} of step k+1 (all three terms) and s_{t-2} of step k+2 (L_T)
    for step, terms in ((k + 1, ["asap_L_S", "asap_L_P", "asap_L_T"]), (k + 2, ["asap_L_T"])):
        ended, running = 0, 1
        for name in terms:
            assert torch.equal(losses_at(original, step, ended)[name], losses_at(modified, step, ended)[name])
            assert not torch.allclose(
                losses_at(original, step, running)[name], losses_at(modified, step, running)[name]
            ), (step, name)
    # the reset state has no valid neighbour at all, so its terms are exactly zero
    assert all(value.item() == 0.0 for value in losses_at(original, k + 1, 0).values())
    assert losses_at(original, k + 2, 0)["asap_L_S"].item() > 0.0  # s_{k+1} -> s_{k+2} is in one episode


def test_neighbours_use_the_actor_normalizer() -> None:
    runner = make_runner("asap")
    collect(runner, runner.cfg["num_steps_per_env"])
    alg = runner.alg
    alg.actor.obs_normalizer.update(3.0 + 4.0 * torch.randn(512, OBS_DIM))  # a normalizer far from identity
    batch = next(alg.storage.mini_batch_generator(1, 1))
    actor_pass = alg.evaluate_actor(batch)
    previous = TensorDict(
        {"policy": batch.observations[history_key("policy", 1)]}, batch_size=batch.observations.batch_size
    )
    expected_mean, expected_prediction = alg.actor.mean_and_prediction(previous)
    assert torch.allclose(actor_pass.means["t-1"], expected_mean, atol=1e-6)
    assert actor_pass.predictions is not None and actor_pass.stacked_means is not None
    prediction_t1 = actor_pass.predictions.chunk(3)[1]  # what asap_pass_losses takes
    assert torch.allclose(prediction_t1, expected_prediction, atol=1e-6)
    assert torch.equal(actor_pass.stacked_means.chunk(3)[1], actor_pass.means["t-1"])
    assert torch.allclose(actor_pass.means["t"], alg.actor(batch.observations), atol=1e-6)
    raw = alg.actor.mlp(previous["policy"])  # what skipping the normalizer would give
    assert not torch.allclose(actor_pass.means["t-1"], raw, atol=1e-3)


def gradient_norms(module: torch.nn.Module) -> float:
    return sum(float(p.grad.abs().sum()) for p in module.parameters() if p.grad is not None)


def test_stop_gradients_of_alignment_and_prediction_losses() -> None:
    runner = make_runner("asap")
    collect(runner, runner.cfg["num_steps_per_env"])
    alg = runner.alg
    batch = next(alg.storage.mini_batch_generator(1, 1))
    assert batch.observations[valid_key(1)].any()
    trunk, output_layer, head = alg.actor.mlp[0], alg.actor.mlp[-1], alg.actor.predictor

    alg.optimizer.zero_grad()
    alg.smoothness_losses(batch, alg.evaluate_actor(batch))["asap_L_S"].backward()
    assert gradient_norms(head) == 0.0  # L_S moves the policy toward the prediction, not the prediction
    assert gradient_norms(trunk) > 0.0 and gradient_norms(output_layer) > 0.0

    alg.optimizer.zero_grad()
    alg.smoothness_losses(batch, alg.evaluate_actor(batch))["asap_L_P"].backward()
    assert gradient_norms(head) > 0.0  # L_P trains the head on a constant target ...
    assert gradient_norms(output_layer) == 0.0  # ... so the action output layer gets nothing
    assert gradient_norms(alg.critic) == 0.0


# ---------------------------------------------------------------------------------------------------------
# The update loop and the runner path
# ---------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", ["ppo", "asap_without_smoothness"])
def test_update_loop_is_rsl_rl_ppo_without_smoothness(algo: str) -> None:
    """``--algo ppo`` (SmoothPPO's loop with no term), and ASAP with all λ = 0, give rsl-rl PPO's update on
    the same rollout."""
    stock_runner = stock_ppo_runner()
    collect(stock_runner, stock_runner.cfg["num_steps_per_env"])
    if algo == "ppo":
        other = make_runner("ppo").alg
        assert type(other) is SmoothPPO
    else:
        other = make_runner("asap", lambda_s=0.0, lambda_p=0.0, lambda_t=0.0).alg
    ppo = stock_runner.alg
    assert type(ppo) is PPO
    other.actor.load_state_dict(ppo.actor.state_dict(), strict=False)
    other.critic.load_state_dict(ppo.critic.state_dict())
    copy_rollout(ppo.storage, other.storage)

    torch.manual_seed(5)
    ppo_losses = ppo.update()
    torch.manual_seed(5)
    other_losses = other.update()
    for key in ("value", "surrogate", "entropy"):
        assert other_losses[key] == pytest.approx(ppo_losses[key], rel=1e-5, abs=1e-7)
    assert other.learning_rate == pytest.approx(ppo.learning_rate)
    other_parameters = dict(other.actor.named_parameters())
    for name, parameter in ppo.actor.named_parameters():
        assert torch.allclose(other_parameters[name], parameter, atol=1e-6), name
    for mine, theirs in zip(other.critic.parameters(), ppo.critic.parameters(), strict=True):
        assert torch.allclose(mine, theirs, atol=1e-6)


ALGO_TERMS = {
    "ppo": [],
    "asap": ["asap_L_S", "asap_L_P", "asap_L_T", "smoothness"],
    "caps": ["caps_L_T", "caps_L_S", "smoothness"],
    "l2c2": ["l2c2_policy", "l2c2_value", "smoothness"],
    "gradcaps": ["gradcaps_L_T", "smoothness"],
}


@pytest.mark.parametrize("algo", list(ALGO_TERMS))
def test_every_algo_trains_through_the_runner(algo: str) -> None:
    runner = make_runner(algo)
    logged: list[dict[str, float]] = []
    log = runner.logger.log

    def recording_log(*args, **kwargs) -> None:
        logged.append(dict(kwargs["loss_dict"]))
        log(*args, **kwargs)

    runner.logger.log = recording_log  # type: ignore[method-assign]
    before = copy.deepcopy(runner.alg.actor.state_dict())
    runner.learn(num_learning_iterations=3)
    assert len(logged) == 3
    for loss_dict in logged:
        assert set(ALGO_TERMS[algo]) | {"value", "surrogate", "entropy"} <= set(loss_dict)
        assert all(math.isfinite(value) for value in loss_dict.values()), loss_dict
    if ALGO_TERMS[algo]:
        assert any(loss_dict["smoothness"] > 0.0 for loss_dict in logged)
    after = runner.alg.actor.state_dict()
    assert any(not torch.equal(before[name], after[name]) for name in before)


def test_asap_paper_form_trains() -> None:
    runner = make_runner("asap", temporal_form="paper", lambda_t=1e-4)
    runner.learn(num_learning_iterations=2)
    assert runner.alg.temporal_form == "paper"


def test_asap_logs_to_tensorboard_and_checkpoints_reload(tmp_path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    runner = make_runner("asap", log_dir=str(tmp_path), lambda_s=0.5)
    assert runner.alg.smoothness_weights["asap_L_S"] == 0.5
    runner.learn(num_learning_iterations=2)  # closes (and flushes) the writer at the end
    tags = EventAccumulator(str(tmp_path)).Reload().Tags()["scalars"]
    for key in ("asap_L_S", "asap_L_P", "asap_L_T", "smoothness", "surrogate"):
        assert f"Loss/{key}" in tags

    checkpoint = sorted(tmp_path.glob("model_*.pt"))[-1]
    reloaded = make_runner("asap")
    reloaded.load(str(checkpoint))
    for name, value in runner.alg.actor.state_dict().items():
        assert torch.equal(reloaded.alg.actor.state_dict()[name], value), name
    assert "predictor.weight" in reloaded.alg.actor.state_dict()


def test_unsupported_configurations_are_refused() -> None:
    with pytest.raises(TypeError, match="PredictorMLPModel"):
        cfg = train_cfg(small_agent(), "asap")
        cfg["actor"]["class_name"] = "rsl_rl.models:MLPModel"
        OnPolicyRunner(LinearSystemEnv(), cfg, log_dir=None, device="cpu")
    with pytest.raises(ValueError, match="RND"):
        make_runner("caps", rnd_cfg={"weight": 1.0})
    with pytest.raises(ValueError, match="symmetry"):
        make_runner("gradcaps", symmetry_cfg={"use_data_augmentation": True})
    with pytest.raises(ValueError, match="temporal_form"):
        make_runner("asap", temporal_form="eq16")
    runner = stock_ppo_runner()  # its storage lacks the neighbouring states
    with pytest.raises(ValueError, match="storage"):
        SmoothPPO(runner.alg.actor, runner.alg.critic, runner.alg.storage)


def test_loss_arithmetic_is_compiled_on_request_only() -> None:
    """On the CPU the terms run eagerly by default; compile_smoothness=True wraps them in torch.compile;
    CUDA graphs are refused on the CPU, and together with compiling, with errors that name the setting."""
    from asap_robotics.rl.asap import asap_pass_losses

    eager = make_runner("asap").alg
    assert not eager.compile_smoothness and not eager.graph_smoothness
    assert eager._asap_losses.runs_as == "eager"
    assert eager._asap_losses.__wrapped__ is asap_pass_losses
    compiled = make_runner("asap", compile_smoothness=True).alg
    assert compiled.compile_smoothness and compiled._asap_losses.runs_as == "torch_compile"
    with pytest.raises(ValueError, match="graph_smoothness=True needs a CUDA device, got 'cpu'"):
        make_runner("asap", graph_smoothness=True)
    with pytest.raises(ValueError, match="exclude each other"):
        make_runner("gradcaps", graph_smoothness=True, compile_smoothness=True)


@pytest.mark.parametrize("compile_mode", [None, "reduce-overhead"])
def test_compiled_terms_and_their_sum_match_the_eager_ones(compile_mode: str | None) -> None:
    """The fused region (split, terms, λ-weighted sum) gives eager autograd's values and gradients, in
    torch.compile's default mode and in the CUDA-graph mode (which on the CPU compiles without graphs)."""
    eager = make_runner("asap").alg
    compiled = make_runner("asap", compile_smoothness=True, compile_mode=compile_mode).alg
    generator = torch.Generator().manual_seed(0)
    batch = 16
    inputs = {
        "stacked_means": torch.randn(3 * batch, NUM_ACTIONS, generator=generator),
        "stacked_predictions": torch.randn(3 * batch, NUM_ACTIONS, generator=generator),
    }
    valid_t1 = torch.rand(batch, generator=generator) > 0.2
    valid_t2 = valid_t1 & (torch.rand(batch, generator=generator) > 0.2)
    results = []
    for alg in (eager, compiled):
        leaves = {name: value.clone().requires_grad_() for name, value in inputs.items()}
        terms = alg._asap_losses(
            leaves["stacked_means"], leaves["stacked_predictions"], (0, batch, 2 * batch), valid_t1, valid_t2
        )
        terms["smoothness"].backward()
        grads = [leaves["stacked_means"].grad, leaves["stacked_predictions"].grad]
        results.append((terms, grads))
    (eager_terms, eager_grads), (compiled_terms, compiled_grads) = results
    assert compiled._asap_losses.runs_as == "torch_compile"
    assert compiled.compile_mode == compile_mode
    assert list(compiled_terms) == ["asap_L_S", "asap_L_P", "asap_L_T", "smoothness"]
    for name, value in eager_terms.items():
        assert torch.allclose(compiled_terms[name], value, atol=1e-6), name
    weights = eager.smoothness_weights
    expected_sum = sum(weights[name] * eager_terms[name] for name in weights)
    assert torch.allclose(eager_terms["smoothness"], expected_sum)
    for eager_grad, compiled_grad in zip(eager_grads, compiled_grads, strict=True):
        assert eager_grad is not None and eager_grad.abs().sum() > 0
        assert compiled_grad is not None
        assert torch.allclose(compiled_grad, eager_grad, atol=1e-6)


def test_algorithm_classes_match_the_config_table() -> None:
    runner_classes = {
        algo: type(make_runner(algo).alg) for algo in ("ppo", "asap", "caps", "l2c2", "gradcaps")
    }
    assert runner_classes == {
        "ppo": SmoothPPO,
        "asap": ASAP,
        "caps": CAPS,
        "l2c2": L2C2,
        "gradcaps": GradCAPS,
    }


def test_the_bench_check_of_two_loss_regions_finds_equal_ones_equal_and_different_ones_not() -> None:
    """``equivalence.asap_terms_difference``, which checks the CUDA-graph region against the compiled one on
    the GPU: here between eager and compiled terms, then against a different λ."""
    from asap_robotics.equivalence import asap_terms_difference

    eager = make_runner("asap").alg
    compiled = make_runner("asap", compile_smoothness=True).alg
    same = asap_terms_difference(eager, compiled, "cpu", calls=2)
    assert same["terms"] <= 1e-6 and same["gradients"] <= 1e-6
    other = make_runner("asap", lambda_s=0.5).alg
    different = asap_terms_difference(eager, other, "cpu", calls=2)
    assert different["terms"] > 1e-3 and different["gradients"] > 1e-6


def test_graphed_region_detaches_the_logged_terms_and_trains_through_their_sum() -> None:
    """fused_terms' CUDA-graph path on the CPU, with a capture that returns the bound call as it is (the
    recording itself is checked on the GPU by the bench): the same terms and gradients as the eager
    region, the unweighted terms detached, and a new recording for a changed λ."""
    from asap_robotics.rl.asap import asap_pass_losses

    recordings = []

    def passthrough(bound, samples):
        recordings.append(samples)
        return bound

    alg = make_runner("asap").alg
    alg.graph_smoothness, alg.graph_capture = True, passthrough
    replayed = alg.fused_terms(asap_pass_losses)
    assert replayed.runs_as == "cuda_graphs"
    generator = torch.Generator().manual_seed(0)
    inputs = [
        torch.randn(3 * 16, NUM_ACTIONS, generator=generator),
        torch.randn(3 * 16, NUM_ACTIONS, generator=generator),
    ]
    valid = torch.rand(16, generator=generator) > 0.2
    results = []
    for region in (make_runner("asap").alg._asap_losses, replayed):
        leaves = [value.clone().requires_grad_() for value in inputs]
        terms = region(*leaves, (0, 16, 32), valid, valid, "reference", 1e-4)
        terms["smoothness"].backward()
        results.append((terms, [leaves[0].grad, leaves[1].grad]))
    (eager_terms, eager_grads), (graph_terms, graph_grads) = results
    for name, value in eager_terms.items():
        assert torch.equal(graph_terms[name], value.detach()), name
    assert graph_terms["smoothness"].requires_grad
    assert not any(graph_terms[name].requires_grad for name in ("asap_L_S", "asap_L_P", "asap_L_T"))
    for graph_grad, eager_grad in zip(graph_grads, eager_grads, strict=True):
        assert graph_grad is not None and eager_grad is not None
        assert torch.equal(graph_grad, eager_grad)
    leaves = [value.clone().requires_grad_() for value in inputs]
    replayed(*leaves, (0, 16, 32), valid, valid, "reference", 1e-4)
    assert len(recordings) == 1  # the same signature replays
    alg.smoothness_weights["asap_L_S"] = 0.5
    replayed(*leaves, (0, 16, 32), valid, valid, "reference", 1e-4)
    assert len(recordings) == 2
    with pytest.raises(TypeError, match="pass arguments positionally"):
        replayed(*leaves, (0, 16, 32), valid, valid, temporal_form="reference")
