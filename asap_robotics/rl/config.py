"""Training configs: the task's PPO settings plus the smoothness method, turned into rsl-rl's runner dict."""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field
from typing import Any, Literal, get_args

ALGORITHMS: dict[str, dict[str, str]] = {
    # algo name -> rsl-rl class paths of its algorithm and actor model. PPO runs in the smoothness methods'
    # update loop with no term (rsl-rl's PPO update, tested equal), so that every method trains in the same
    # loop: the same host work per mini-batch and the same random numbers drawn.
    "ppo": {"algorithm": "asap_robotics.rl.smooth_ppo:SmoothPPO", "actor": "rsl_rl.models:MLPModel"},
    "asap": {"algorithm": "asap_robotics.rl.asap:ASAP", "actor": "asap_robotics.rl.models:PredictorMLPModel"},
    "caps": {"algorithm": "asap_robotics.rl.baselines:CAPS", "actor": "rsl_rl.models:MLPModel"},
    "l2c2": {"algorithm": "asap_robotics.rl.baselines:L2C2", "actor": "rsl_rl.models:MLPModel"},
    "gradcaps": {"algorithm": "asap_robotics.rl.baselines:GradCAPS", "actor": "rsl_rl.models:MLPModel"},
}

SMOOTHNESS_PARAMETERS: dict[str, tuple[str, ...]] = {
    # algo -> the smoothness keyword arguments of its algorithm class (the command line's λ flags), here so
    # that train.py can check and explain its flags without importing torch; a test holds it to the
    # constructors.
    "ppo": (),
    "asap": ("lambda_s", "lambda_p", "lambda_t", "temporal_form"),
    "caps": ("lambda_s", "lambda_t"),
    "l2c2": (),
    "gradcaps": ("lambda_t", "temporal_form"),
}

MiniBatchLayout = Literal["transitions", "trajectories"]
"""What a PPO mini-batch holds: shuffled transitions (rsl-rl's) or whole env trajectories
(:mod:`asap_robotics.rl.mini_batches`)."""
LAYOUTS: tuple[str, ...] = get_args(MiniBatchLayout)

ALGORITHM_LABELS: dict[str, str] = {
    "ppo": "PPO",
    "asap": "ASAP",
    "caps": "CAPS",
    "l2c2": "L2C2",
    "gradcaps": "Grad-CAPS",
}
"""How tables and plots name each algo."""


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
    """Per-algo keyword arguments of the smoothness methods (e.g. ``{"asap": {"lambda_s": 1.0}}``); the
    algorithm classes' own defaults fill in what a task does not set."""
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
    of the task's defaults for that algo.
    """
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algo {algo!r}; choose one of: {', '.join(ALGORITHMS)}")
    classes = ALGORITHMS[algo]
    algorithm: dict[str, Any] = {"class_name": classes["algorithm"], **asdict(agent.ppo)}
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
            "class_name": classes["actor"],
            "hidden_dims": list(p.actor_hidden_dims),
            "activation": p.activation,
            "obs_normalization": p.actor_obs_normalization,
            "distribution_cfg": distribution,
        },
        "critic": {
            "class_name": "rsl_rl.models:MLPModel",
            "hidden_dims": list(p.critic_hidden_dims),
            "activation": p.activation,
            "obs_normalization": p.critic_obs_normalization,
        },
        "logger": "tensorboard",
        "experiment_name": agent.experiment_name,
        "algo": algo,
    }
