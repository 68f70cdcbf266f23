"""Evaluate a checkpoint: per-episode return (re), smoothness (sm), length and the task's command errors.

The protocol is the ASAP paper's (appendix B.4: "all evaluations used the default Isaac-Lab training
environments, which already incorporate ... observation noise"; the authors' evaluation script builds the
task's registered training config, not its play config):

- the env is the task's **training** config (``tasks.make_env(task, play=False)``), so whatever the task
  randomizes in training (observation noise, pushes, ...) is on; its play config is not used here. The
  one switch is the observation noise (``observation_noise=False`` turns it off, for a noise-free
  comparison); the rest of the training env stays as it is;
- one env and 10 episodes, each run to its first done; with more envs the episodes run in parallel
  (see :func:`rollout`);
- actions are **sampled** from the policy (its Gaussian, not the mean) unless ``deterministic`` asks for
  the mean, and *sm* is ``metrics.smoothness`` (fs = 1) of the (T, d) actions that were applied;
- the reward weights are the env's initial ones and stay frozen: the curriculum does not advance during
  an evaluation (see :func:`load_policy`).

A report is a JSON file with the settings, per-episode values and their mean and std, plus an ``.npz`` of
the same name with the per-step actions and rewards, which :mod:`asap_robotics.compare` plots.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import io
import json
import math
import os
import pickle
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from rsl_rl.models import MLPModel

import tasks
from asap_robotics import metrics
from asap_robotics.cli import first_line
from asap_robotics.config import EnvConfig
from asap_robotics.env import Env
from asap_robotics.files import atomic_output, move_into_superseded, portable_path, write_json
from asap_robotics.rl.runner import Runner, latest_checkpoint
from asap_robotics.run_folder import read_config
from asap_robotics.sim import use_cpu_threads

SM_FS = 1.0  # the paper evaluates sm in cycles per step
REPORT_VERSION = 4  # 4: the training env, noise switch on by default; older reports are recomputed


@dataclass
class Policy:
    """A checkpoint loaded into a fresh env of its task (the training config, see the module docstring)."""

    checkpoint: str
    run_dir: str
    run_config: dict[str, Any]
    """The run's ``config.json``."""
    env: Env
    runner: Runner
    actor: MLPModel
    observation_noise: bool
    """Whether the policy's observations carry the task's training noise."""

    @property
    def task(self) -> str:
        return self.run_config["task"]

    @property
    def algo(self) -> str:
        return self.run_config["algo"]

    @property
    def iteration(self) -> int:
        """Training iterations completed when the checkpoint was written."""
        return self.runner.current_learning_iteration

    def act(self, obs: Any, deterministic: bool) -> torch.Tensor:
        return self.actor(obs, stochastic_output=not deterministic)


UNREADABLE_CHECKPOINT = (RuntimeError, EOFError, OSError, pickle.UnpicklingError)
"""What ``torch.load`` raises for a file that is no (complete) checkpoint."""


def unreadable(checkpoint: str, error: BaseException) -> ValueError:
    """The one-line error for a checkpoint that ``torch.load`` could not read."""
    return ValueError(f"checkpoint {checkpoint} could not be loaded: {first_line(error)}")


def read_run_config(checkpoint: str) -> dict[str, Any]:
    """The ``config.json`` that ``train.py`` wrote next to ``checkpoint``; one-line errors otherwise."""
    return read_config(os.path.dirname(os.path.abspath(checkpoint)), "play", ("task", "algo", "train_cfg"))


def load_policy(
    path: str,
    num_envs: int = 1,
    device: str = "auto",
    seed: int = 0,
    observation_noise: bool = True,
    configure: Callable[[EnvConfig], None] | None = None,
) -> Policy:
    """Load a checkpoint (a ``model_*.pt`` file, or a run folder meaning its newest one) into a fresh env
    of its task's training config (the paper's protocol, see the module docstring).

    The task, algo and networks come from the run's ``config.json``; the policy is rebuilt through
    :class:`Runner`, so every algo's actor (ASAP's predictor head included) loads, and ``Runner.load``
    refuses a checkpoint that does not fit the env with a one-line error.

    Args:
        observation_noise: the task's observation noise on (default, as in training) or off.
        configure: Edits the env config before the env is built (``benchmarks/contact_budget.py`` gives
            the policy larger buffers than the task's, to see what it needs).
    """
    checkpoint = os.path.abspath(latest_checkpoint(path))
    config = read_run_config(checkpoint)
    env = tasks.make_env(  # an unknown task is refused here, naming the choices
        config["task"],
        num_envs=num_envs,
        device=device,
        seed=seed,
        play=False,
        observation_noise=observation_noise,
        # A fresh env's reward weights and terrain levels, frozen: as in the paper's evaluation, the
        # curriculum has not advanced, and a long evaluation does not cross a step of it (reach's comes at
        # 4500 steps) nor move envs between terrain levels.
        evaluation=True,
        configure=configure,
    )
    train_cfg = copy.deepcopy(config["train_cfg"])
    train_cfg["multi_gpu"] = None
    # rsl-rl prints the networks and a git warning while building the runner; play output stays readable.
    with contextlib.redirect_stdout(io.StringIO()):
        runner = Runner(env, train_cfg, log_dir=None, device=env.device)
        try:
            runner.load(checkpoint, map_location=env.device)
        except UNREADABLE_CHECKPOINT as error:
            raise unreadable(checkpoint, error) from None
    # The reward is a fresh env's, as in the paper's evaluation: its curriculum has not advanced, so the
    # penalties have their initial weights. They are frozen there, so that a long evaluation does not
    # cross a curriculum step (reach's comes at 4500 steps).
    use_cpu_threads(env.device)
    actor = runner.get_inference_policy(device=env.device)
    return Policy(checkpoint, os.path.dirname(checkpoint), config, env, runner, actor, observation_noise)


@dataclass
class Episode:
    """One evaluation episode of one world."""

    world: int
    index: int
    """Which episode of its world (0 = the first)."""
    re: float
    """Undiscounted return: the sum of the env's rewards (which already include the ·dt scaling)."""
    sm: float
    """``metrics.smoothness`` of the applied actions, fs = 1."""
    length: int
    terminated: bool
    """Ended by a termination term rather than by the time limit."""
    command_metrics: dict[str, float] = field(default_factory=dict)
    """``"<command>/<metric>"`` averaged over the episode (reach: ``"ee_pose/position_error"`` in m)."""
    actions: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)
    """(length, num_actions) actions applied."""
    rewards: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    """(length,) rewards."""


@dataclass
class StepLog:
    """What every step of a rollout gave, for all worlds, to cut episodes out of."""

    actions: list[np.ndarray] = field(default_factory=list)
    rewards: list[np.ndarray] = field(default_factory=list)
    command_metrics: list[dict[str, np.ndarray]] = field(default_factory=list)

    def record(self, env: Env, actions: torch.Tensor, rewards: torch.Tensor) -> None:
        self.actions.append(actions.detach().cpu().numpy().astype(np.float64))
        self.rewards.append(rewards.detach().cpu().numpy().astype(np.float64))
        self.command_metrics.append(
            {
                f"{cname}/{mname}": value.detach().cpu().numpy().astype(np.float64)
                for cname, command in env.commands.items()
                for mname, value in command.metrics.items()
            }
        )

    def episode(self, world: int, index: int, begin: int, end: int, terminated: bool) -> Episode:
        """The episode of ``world`` made of steps ``begin`` .. ``end - 1``."""
        actions = np.stack([a[world] for a in self.actions[begin:end]])
        rewards = np.array([r[world] for r in self.rewards[begin:end]])
        measured = self.command_metrics[begin:end]
        command_metrics = {
            name: float(np.mean([m[name][world] for m in measured])) if measured else math.nan
            for name in self.command_metrics[begin]
        }
        return Episode(
            world=world,
            index=index,
            re=metrics.episode_return(rewards),
            sm=metrics.smoothness(actions, fs=SM_FS),
            length=end - begin,
            terminated=terminated,
            command_metrics=command_metrics,
            actions=actions,
            rewards=rewards,
        )


def rollout(
    policy: Policy,
    deterministic: bool = False,
    num_episodes: int | None = None,
    max_steps: int | None = None,
    on_state: Callable[[], None] | None = None,
) -> list[Episode]:
    """Run the policy and return the counted episodes, ordered by (index, world).

    Episode ``k`` of world ``w`` is counted when ``k · num_envs + w < num_episodes``: with one env that is
    its first ``num_episodes`` episodes, with ``num_envs >= num_episodes`` each world's first episode. The
    counted set is fixed in advance, so short episodes are not favoured over long ones, and the rollout
    stops once all of them have ended. Worlds that are done go on stepping (the batch moves together) but
    are not counted again. ``max_steps`` caps the steps; ``num_episodes=None`` then counts every episode
    that ends within them.

    ``on_state`` is called before every step, with the env in the state the policy is about to act on
    (a video records one frame there).

    Command metrics are read after each step; the value after the done step already measures the next
    episode's reset state, so an episode's mean is over its states s_1 .. s_{T-1}.
    """
    env = policy.env
    if num_episodes is None and max_steps is None:
        raise ValueError("give num_episodes, max_steps or both")
    num_worlds = env.num_envs
    if num_episodes is None:
        needed = [math.inf] * num_worlds
    else:
        needed = [len(range(world, num_episodes, num_worlds)) for world in range(num_worlds)]
    finished = [0] * num_worlds
    start = [0] * num_worlds
    log = StepLog()
    episodes: list[Episode] = []

    obs = env.get_observations()
    step = 0
    with torch.inference_mode():
        while any(f < n for f, n in zip(finished, needed, strict=True)):
            if max_steps is not None and step >= max_steps:
                break
            if on_state is not None:
                on_state()
            actions = policy.act(obs, deterministic)
            obs, rewards, dones, extras = env.step(actions)
            log.record(env, actions, rewards)
            step += 1
            terminated = (dones & ~extras["time_outs"]).cpu().numpy()
            for world in np.flatnonzero(dones.cpu().numpy()).tolist():
                if finished[world] < needed[world]:
                    episode = log.episode(world, finished[world], start[world], step, bool(terminated[world]))
                    episodes.append(episode)
                finished[world] += 1
                start[world] = step
    return sorted(episodes, key=lambda e: (e.index, e.world))


def mean_std(values: list[float], ddof: int = 0) -> dict[str, float]:
    """Mean and std of the finite values: population std by default (``ddof=0``), sample std with ``ddof=1``;
    NaN where there are too few values."""
    finite = np.asarray([v for v in values if math.isfinite(v)], dtype=np.float64)
    mean = float(finite.mean()) if finite.size else math.nan
    std = float(finite.std(ddof=ddof)) if finite.size > ddof else math.nan
    return {"mean": mean, "std": std}


def summarize(episodes: list[Episode]) -> dict[str, dict[str, float]]:
    """Mean and std over episodes of re, sm, length and each command metric."""
    summary = {
        "re": mean_std([e.re for e in episodes]),
        "sm": mean_std([e.sm for e in episodes]),
        "length": mean_std([float(e.length) for e in episodes]),
    }
    for name in episodes[0].command_metrics if episodes else []:
        summary[name] = mean_std([e.command_metrics[name] for e in episodes])
    return summary


def file_sha256(path: str) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def settings(
    checkpoint: str,
    num_episodes: int,
    deterministic: bool,
    num_envs: int,
    seed: int,
    observation_noise: bool,
) -> dict[str, Any]:
    """What determines an evaluation's outcome; a stored report is reused only when all of it matches."""
    return {
        "checkpoint_sha256": file_sha256(checkpoint),
        "actions": "deterministic" if deterministic else "sampled",
        "num_episodes": num_episodes,
        "num_envs": num_envs,
        "seed": seed,
        "observation_noise": observation_noise,
    }


def matches(report: dict[str, Any], wanted: dict[str, Any]) -> bool:
    return report.get("version") == REPORT_VERSION and all(report.get(k) == v for k, v in wanted.items())


def evaluate(
    policy: Policy,
    num_episodes: int = 10,
    deterministic: bool = False,
    on_state: Callable[[], None] | None = None,
) -> tuple[dict[str, Any], list[Episode]]:
    """Run the evaluation on the policy's env (fresh from :func:`load_policy`) and build its report.

    ``on_state`` is passed to :func:`rollout` (e.g. to record a video of the evaluation).
    """
    if num_episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {num_episodes}")
    episodes = rollout(policy, deterministic=deterministic, num_episodes=num_episodes, on_state=on_state)
    env = policy.env
    # Physics that dropped contacts or constraint rows is not the task's: the report says how often.
    overflows = env.report_overflows()
    report = {
        "version": REPORT_VERSION,
        "checkpoint": portable_path(policy.checkpoint),
        "iterations_done": policy.iteration,
        "run_dir": portable_path(policy.run_dir),
        "task": policy.task,
        "algo": policy.algo,
        "train_seed": policy.run_config.get("seed"),
        **settings(
            policy.checkpoint,
            num_episodes,
            deterministic,
            env.num_envs,
            env.seed,
            policy.observation_noise,
        ),
        "deterministic": deterministic,
        "device": str(env.device),
        "max_episode_length": env.max_episode_length,
        "step_dt": env.step_dt,
        "sm_fs": SM_FS,
        "env_config": "training",
        "std": "population (ddof 0), over episodes",
        # What re measures: the env's initial reward weights (the curriculum's first ones), frozen.
        "reward_weights": dict(env.reward_weights),
        "buffer_overflows": overflows,  # world-steps per kind over the whole rollout; {} when none
        "episodes": [
            {
                "world": e.world,
                "index": e.index,
                "re": e.re,
                "sm": e.sm,
                "length": e.length,
                "terminated": e.terminated,
                **e.command_metrics,
            }
            for e in episodes
        ],
        "summary": summarize(episodes),
    }
    return report, episodes


def default_report_path(checkpoint: str, deterministic: bool, observation_noise: bool = True) -> str:
    """``<run>/eval/<checkpoint name>_<sampled|deterministic>[_no_noise].json``."""
    stem = os.path.splitext(os.path.basename(checkpoint))[0]
    mode = "deterministic" if deterministic else "sampled"
    noise = "" if observation_noise else "_no_noise"
    return os.path.join(os.path.dirname(os.path.abspath(checkpoint)), "eval", f"{stem}_{mode}{noise}.json")


def checkpoint_iterations(checkpoint: str) -> int:
    """Training iterations completed when ``checkpoint`` was written (its ``iter``); one-line errors."""
    try:
        loaded = torch.load(checkpoint, map_location="cpu", weights_only=False)
    except UNREADABLE_CHECKPOINT as error:
        raise unreadable(checkpoint, error) from None
    if not isinstance(loaded, dict) or "iter" not in loaded:
        raise ValueError(
            f"checkpoint {checkpoint} has no iteration count ('iter'); was it written by train.py?"
        )
    return int(loaded["iter"])


def actions_path(report_path: str) -> str:
    return os.path.splitext(report_path)[0] + ".npz"


def move_aside(path: str) -> str | None:
    """Move an existing report (``.json`` and its ``.npz``) into ``superseded_<date>/`` beside it; returns
    the folder, or None when there was none."""
    files = [p for p in (path, os.path.splitext(path)[0] + ".npz") if os.path.isfile(p)]
    if not files:
        return None
    folder = move_into_superseded(files, os.path.dirname(os.path.abspath(path)))
    print(f"note: moved the earlier {os.path.basename(path)} to {folder}", file=sys.stderr)
    return folder


def save_report(path: str, report: dict[str, Any], episodes: list[Episode]) -> None:
    """Write the report JSON and, next to it, the ``.npz`` of the episodes' per-step data; an earlier report
    at ``path`` is moved into ``superseded_<date>/`` beside it first, not overwritten (it may be the one a
    comparison was made from, with other settings: a quick ``--episodes 1`` must not replace it).

    The npz holds ``actions`` (episodes, max length, num_actions) and ``rewards`` (episodes, max length),
    NaN-padded past each episode's end, with ``lengths``, ``worlds`` and ``indices`` (episodes,), in the
    order of the JSON's ``episodes``.
    """
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    move_aside(path)
    longest = max(e.length for e in episodes)
    num_actions = episodes[0].actions.shape[1]
    actions = np.full((len(episodes), longest, num_actions), np.nan)
    rewards = np.full((len(episodes), longest), np.nan)
    for i, e in enumerate(episodes):
        actions[i, : e.length] = e.actions
        rewards[i, : e.length] = e.rewards
    npz = actions_path(path)
    report = {**report, "actions_file": os.path.basename(npz)}
    # Written atomically, actions before the report: an interrupted run leaves no half report to reuse.
    # numpy appends .npz to a name without it, so the temporary keeps that suffix.
    with atomic_output(npz, suffix=".npz") as tmp:
        np.savez_compressed(
            tmp,
            actions=actions,
            rewards=rewards,
            lengths=np.array([e.length for e in episodes]),
            worlds=np.array([e.world for e in episodes]),
            indices=np.array([e.index for e in episodes]),
        )
    write_json(path, report)


def load_report(path: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """A report written by :func:`save_report` and its npz arrays."""
    with open(path) as f:
        report = json.load(f)
    with np.load(actions_path(path)) as data:
        arrays = {key: data[key] for key in data.files}
    return report, arrays


def format_summary(report: dict[str, Any]) -> str:
    """One line per figure: mean ± std over the episodes."""
    lines = [
        f"{report['task']} / {report['algo']} checkpoint {os.path.basename(report['checkpoint'])} "
        f"(after {report['iterations_done']} iterations): {report['num_episodes']} episodes, "
        f"{report['actions']} actions, observation noise {'on' if report['observation_noise'] else 'off'}, "
        f"{report['num_envs']} env(s), seed {report['seed']}"
    ]
    for name, stats in report["summary"].items():
        lines.append(f"  {name:<28} {stats['mean']:10.4f} ± {stats['std']:.4f}")
    return "\n".join(lines)
