"""Training configs: the task's PPO settings plus the smoothness method, turned into rsl-rl's runner dict."""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal, get_args

MLP_ACTOR = "rsl_rl.models:MLPModel"


TemporalForm = Literal["reference", "paper"]
"""How the Grad-CAPS term L_T is written: as the reference code or as the paper writes it."""
TEMPORAL_FORMS: tuple[str, ...] = get_args(TemporalForm)
TEMPORAL_EPS = 1e-4
"""ε of L_T in both forms (the reference code's constant)."""


@dataclass
class PPOTerms:
    """Plain PPO has no smoothness term."""


@dataclass
class ASAPTerms:
    """ASAP's loss weights (Kwak & Hwang, AAAI 2026); each task sets the paper's λ for it."""

    lambda_s: float = 1.0
    """λS, the spatial term: the policy at s_t against the predictor's guess from s_{t-1}."""
    lambda_p: float = 0.02
    """λP, the predictor term: the predictor from s_{t-1} against the policy at s_t."""
    lambda_t: float = 0.1
    """λT, the temporal Grad-CAPS term on the second difference of the actions."""
    temporal_form: TemporalForm = "reference"
    """How L_T is written (:data:`TemporalForm`)."""
    temporal_eps: float = TEMPORAL_EPS
    """L_T's ε (:data:`TEMPORAL_EPS`)."""


@dataclass
class CAPSTerms:
    """CAPS's settings (Mysore et al., 2021), on the action mean μ."""

    lambda_t: float = 0.1
    """λT, the temporal term ``0.5·mse(μ(s_t), μ(s_{t-1}))``."""
    lambda_s: float = 0.5
    """λS, the spatial term ``0.5·mse(μ(s_t), μ(s_t + N(0, σ²)))``."""
    sigma: float = 0.2
    """σ of the spatial term's perturbation of the raw observation."""


@dataclass
class L2C2Terms:
    """L2C2's settings (Kobayashi, 2022): its weights adapt to how far the sampled state s̄ is from s."""

    sigma: float = 1.0
    """σ, scale of the sampling box (needs 0 < σ·λ_lower < λ_upper)."""
    lambda_lower: float = 0.1
    """λ_lower, the policy term's weight at the edge of the box."""
    lambda_upper: float = 10.0
    """λ_upper, the policy term's weight as s̄ approaches s."""
    beta: float = 0.1
    """β, the value term's weight relative to the policy term's."""


@dataclass
class GradCAPSTerms:
    """Grad-CAPS's settings: the temporal term of ASAP alone."""

    lambda_t: float = 0.1
    """λT, the temporal term on the second difference of the actions."""
    temporal_form: TemporalForm = "reference"
    """How L_T is written (:data:`TemporalForm`)."""
    temporal_eps: float = TEMPORAL_EPS
    """L_T's ε (:data:`TEMPORAL_EPS`)."""


COMMAND_LINE_TERMS: tuple[str, ...] = ("lambda_s", "lambda_p", "lambda_t", "temporal_form")
"""The settings train.py has a flag for (``--lambda-s`` ...): each sets the chosen algo's field so named."""


@dataclass(frozen=True)
class Method:
    """A training method: what builds it, what tables call it and which settings it takes."""

    label: str
    """How tables and plots name it."""
    algorithm: str
    """rsl-rl class path of its algorithm."""
    terms: type = PPOTerms
    """Its settings, as a dataclass whose fields are keyword arguments of the algorithm class, with the same
    defaults (a test holds the two together); here so that configs and train.py check names and values
    without importing torch."""
    actor: str = MLP_ACTOR
    """rsl-rl class path of its actor model."""

    @property
    def smoothness_flags(self) -> tuple[str, ...]:
        """Its settings that train.py's flags set."""
        names = {f.name for f in fields(self.terms)}
        return tuple(name for name in COMMAND_LINE_TERMS if name in names)

    def check_terms(self, settings: dict[str, Any], where: str) -> None:
        """A one-line error for a setting the method does not have or a temporal form it does not know."""
        names = [f.name for f in fields(self.terms)]
        for name, value in settings.items():
            if name not in names:
                choices = ", ".join(names) or "none"
                raise ValueError(f"{where}: {self.label} has no setting {name!r}; choose from: {choices}")
            if name == "temporal_form" and value not in TEMPORAL_FORMS:
                raise ValueError(
                    f"{where}: unknown temporal_form {value!r}; choose one of: {', '.join(TEMPORAL_FORMS)}"
                )


METHODS: dict[str, Method] = {
    # PPO runs in the smoothness methods' update loop with no term (rsl-rl's PPO update, tested equal), so
    # that every method trains in the same loop: the same host work per mini-batch, the same random draws.
    "ppo": Method("PPO", "asap_robotics.rl.smooth_ppo:SmoothPPO"),
    "asap": Method(
        "ASAP", "asap_robotics.rl.asap:ASAP", ASAPTerms, actor="asap_robotics.rl.models:PredictorMLPModel"
    ),
    "caps": Method("CAPS", "asap_robotics.rl.baselines:CAPS", CAPSTerms),
    "l2c2": Method("L2C2", "asap_robotics.rl.baselines:L2C2", L2C2Terms),
    "gradcaps": Method("Grad-CAPS", "asap_robotics.rl.baselines:GradCAPS", GradCAPSTerms),
}
"""The methods by the name ``--algo`` takes, in the order tables list them (PPO, the baseline, first)."""

ALGORITHMS: tuple[str, ...] = tuple(METHODS)
"""The ``--algo`` names."""

MiniBatchLayout = Literal["transitions", "trajectories"]
"""What a PPO mini-batch holds: shuffled transitions (rsl-rl's) or whole env trajectories
(:mod:`asap_robotics.rl.mini_batches`)."""
LAYOUTS: tuple[str, ...] = get_args(MiniBatchLayout)


@dataclass
class PolicyConfig:
    """Actor and critic networks (rsl-rl MLPs)."""

    actor_hidden_dims: tuple[int, ...] = (256, 128, 64)
    """Hidden layer sizes of the actor."""
    critic_hidden_dims: tuple[int, ...] = (256, 128, 64)
    """Hidden layer sizes of the critic."""
    activation: str = "elu"
    """Activation between layers."""
    init_noise_std: float = 1.0
    """Initial standard deviation of the Gaussian action distribution."""
    actor_obs_normalization: bool = False
    """Empirical normalization of the actor's input (also applied to ASAP's neighbouring states)."""
    critic_obs_normalization: bool = False
    """Empirical normalization of the critic's input."""


@dataclass
class PPOConfig:
    """rsl-rl PPO hyperparameters; defaults are the ones shared by the four Isaac Lab tasks."""

    value_loss_coef: float = 1.0
    use_clipped_value_loss: bool = True
    clip_param: float = 0.2
    entropy_coef: float = 0.005
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    learning_rate: float = 1.0e-3
    schedule: str = "adaptive"
    gamma: float = 0.99
    lam: float = 0.95
    desired_kl: float = 0.01
    max_grad_norm: float = 1.0


@dataclass
class AgentConfig:
    """Everything the runner needs besides the env."""

    experiment_name: str
    """Folder name under ``runs/``."""
    max_iterations: int
    """Training iterations of the reference setup."""
    num_steps_per_env: int = 24
    """Rollout length per env and iteration."""
    save_interval: int = 50
    """Iterations between two checkpoints."""
    seed: int = 42
    """Seed of the reference setup."""
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    """Networks."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO hyperparameters."""
    smoothness: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per-algo settings of the smoothness methods (e.g. ``{"asap": {"lambda_s": 1.0}}``), fields of the
    method's ``terms`` dataclass (:data:`METHODS`; a name it lacks fails when the config is built); its
    defaults fill in what a task does not set."""
    capture_update: bool | None = None
    """Run every PPO mini-batch step (forward, losses, backward, clipping, Adam step, adaptive learning
    rate) as one CUDA-graph replay with no host synchronization (:mod:`asap_robotics.rl.captured_update`).
    ``None``: on CUDA, unless multi-GPU training, mixed precision or an optimizer other than Adam/AdamW
    rules it out (then rsl-rl's eager loop); on the CPU ``True`` runs the same step eagerly."""
    mini_batch_layout: str | None = None
    """``"transitions"`` (rsl-rl's shuffled transitions) or ``"trajectories"`` (whole env rollouts, whose
    earlier rows serve as the history neighbours: ASAP's update costs little more than PPO's), see
    :mod:`asap_robotics.rl.mini_batches`; ``None``: the algorithm's default, ``"transitions"``."""


def train_cfg(agent: AgentConfig, algo: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The rsl-rl ``OnPolicyRunner`` config dict for ``agent`` trained with ``algo``.

    ``overrides`` are extra keyword arguments of the algorithm (e.g. ``{"lambda_s": 0.5}``), applied on top
    of the task's defaults for that algo; a smoothness setting among them must be one of ``algo``'s.
    """
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algo {algo!r}; choose one of: {', '.join(ALGORITHMS)}")
    unknown = [name for name in agent.smoothness if name not in METHODS]
    if unknown:
        raise ValueError(
            f"{agent.experiment_name}: smoothness settings for unknown algo {unknown[0]!r}; "
            f"choose one of: {', '.join(ALGORITHMS)}"
        )
    for name, settings in agent.smoothness.items():
        METHODS[name].check_terms(settings, f"{agent.experiment_name} smoothness[{name!r}]")
    method = METHODS[algo]
    # Overrides may also be PPO's or the update loop's keyword arguments; a smoothness setting must be this
    # method's.
    term_names = {f.name for m in METHODS.values() for f in fields(m.terms)}
    given_terms = {name: value for name, value in (overrides or {}).items() if name in term_names}
    method.check_terms(given_terms, f"{agent.experiment_name} {algo}")
    algorithm: dict[str, Any] = {"class_name": method.algorithm, **asdict(agent.ppo)}
    if agent.capture_update is not None:  # left out, SmoothPPO decides by the device
        algorithm["capture_update"] = agent.capture_update
    if agent.mini_batch_layout is not None:
        algorithm["mini_batch_layout"] = agent.mini_batch_layout
    algorithm.update(copy.deepcopy(agent.smoothness.get(algo, {})))
    algorithm.update(overrides or {})
    p = agent.policy
    # rsl-rl's Gaussian, sampled without a host synchronization per rollout step.
    distribution = {
        "class_name": "asap_robotics.rl.distributions:SyncFreeGaussianDistribution",
        "init_std": p.init_noise_std,
    }
    return {
        "num_steps_per_env": agent.num_steps_per_env,
        "save_interval": agent.save_interval,
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "algorithm": algorithm,
        "actor": {
            "class_name": method.actor,
            "hidden_dims": list(p.actor_hidden_dims),
            "activation": p.activation,
            "obs_normalization": p.actor_obs_normalization,
            "distribution_cfg": distribution,
        },
        "critic": {
            "class_name": MLP_ACTOR,
            "hidden_dims": list(p.critic_hidden_dims),
            "activation": p.activation,
            "obs_normalization": p.critic_obs_normalization,
        },
        "logger": "tensorboard",
        "experiment_name": agent.experiment_name,
        "algo": algo,
    }
