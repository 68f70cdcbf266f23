"""The sim2sim loop: an exported policy (ONNX through onnxruntime) driving C MuJoCo, one world, at the
task's control rate, as a deployment script drives a robot.

One control step, as the training env's (``asap_robotics.env``), with the hand-built task of
:mod:`asap_robotics.sim2sim.tasks`:

1. the observation, rebuilt from ``MjData`` (training noise optional), goes through the policy;
2. the task's action terms turn its output into actuator targets (scale and offset, the repose EMA, the
   lift gripper's switch), which enter a delay line of ``latency`` seconds;
3. ``decimation`` physics steps of the task's timestep, each taking the targets the delay line puts out
   (a step is split where a delayed target arrives inside it, so the delay is exact); the DC motors of
   ANYmal saturate inside MuJoCo's ``dcmotor`` actuators; then the kinematics of the new state;
4. sensors, reward, terminations, command metrics; the episode ends at its first done;
5. the command's timer and resampling.

No torch network and no MuJoCo-Warp take part: the task config only supplies numbers.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import mujoco
import numpy as np

import tasks
from asap_robotics import metrics
from asap_robotics.sim2sim import DEFAULT_CUTOFF_HZ
from asap_robotics.sim2sim.delay import DelayLine, exact_seconds, latency_seconds
from asap_robotics.sim2sim.deploy import TaskDeploy, build_model
from asap_robotics.sim2sim.tasks import deploy_class

Policy = Callable[[np.ndarray], np.ndarray]
"""Observation (obs_dim,) -> action (num_actions,)."""


class OnnxPolicy:
    """An exported actor (``policy.onnx``: ``obs`` (batch, obs_dim) -> ``actions``) on onnxruntime's CPU."""

    def __init__(self, path: str) -> None:
        import onnxruntime

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = options.inter_op_num_threads = 1
        self.session = onnxruntime.InferenceSession(path, options, providers=["CPUExecutionProvider"])
        (self.input,) = self.session.get_inputs()
        self.obs_dim = int(self.input.shape[1])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        (actions,) = self.session.run(None, {self.input.name: obs[None].astype(np.float32)})
        return np.asarray(actions[0], dtype=np.float64)


@dataclass
class Episode:
    """One sim2sim episode, to its first done (or ``max_steps``)."""

    index: int
    length: int
    terminated: bool
    """Ended by a termination term (a fall, a dropped cube), not by the time limit."""
    unstable: bool
    """The state blew up (non-finite, or faster than the task's ``max_qvel``); counted as terminated."""
    actions: np.ndarray
    """(length, num_actions) the policy's outputs."""
    rewards: np.ndarray
    torques: np.ndarray
    """(length · decimation, joints) actuator forces of the continuously driven joints, per physics step."""
    joint_vel: np.ndarray
    """(length · decimation, joints) their velocities, per physics step."""
    step_metrics: dict[str, np.ndarray] = field(default_factory=dict)


class Sim2Sim:
    """A task on C MuJoCo driven by ``policy``, with an action delay and optional observation noise.

    Episode ``index`` draws its start, commands and noise from seeds ``(seed, index)``: episodes with the
    same index start alike whatever the policy or the latency, so that runs compare episode by episode.
    """

    def __init__(
        self,
        task: str,
        policy: Policy,
        latency_ms: float = 0.0,
        observation_noise: bool = True,
        seed: int = 0,
        obs_groups: tuple[str, ...] = ("policy",),
    ) -> None:
        cfg = tasks.get(task).env_config(play=False)
        self.task = task
        self.model, terrain = build_model(cfg)
        self.data = mujoco.MjData(self.model)
        self.deploy: TaskDeploy = deploy_class(task)(cfg, self.model, terrain)
        self.policy = policy
        self.latency = latency_seconds(latency_ms)
        self.observation_noise = observation_noise
        self.seed = seed
        unknown = [g for g in obs_groups if g not in cfg.observations]
        if unknown:
            raise ValueError(
                f"unknown observation groups {unknown}; {task} has: {', '.join(cfg.observations)}"
            )
        self.obs_groups = tuple(obs_groups)
        self.physics_dt = exact_seconds(cfg.sim.dt)
        self.control_dt = self.physics_dt * cfg.sim.decimation
        self.max_qvel = cfg.sim.max_qvel

    def observation_size(self) -> int:
        """The length of the observation the deployment builds (starts an episode to measure it)."""
        self.deploy.start_episode(self.data, np.random.default_rng(0))
        return len(self.deploy.observe(self.data, self.obs_groups, None))

    def episode(
        self,
        index: int,
        max_steps: int | None = None,
        on_state: Callable[[mujoco.MjData], None] | None = None,
        on_segment: Callable[[Fraction, Fraction, np.ndarray], None] | None = None,
        on_start: Callable[[TaskDeploy, mujoco.MjData], None] | None = None,
    ) -> Episode:
        """Run episode ``index`` to its first done.

        ``on_state(data)`` is called before every control step, on the state the policy acts on (a video
        frame); ``on_segment(start, end, ctrl)`` after every ``mj_step``, with the simulated interval (s) and
        the targets applied in it; ``on_start(deploy, data)`` once the episode has started, to replace its
        start (a state from elsewhere: the forward pass is redone after it).
        """
        deploy, d = self.deploy, self.data
        reset_rng = np.random.default_rng([self.seed, index, 0])
        noise_rng = np.random.default_rng([self.seed, index, 1]) if self.observation_noise else None
        deploy.start_episode(d, reset_rng)
        if on_start is not None:
            on_start(deploy, d)
            mujoco.mj_forward(self.model, d)
        line = DelayLine(self.latency, d.ctrl[deploy.actions.actuators])
        joints = deploy.actions.continuous_joints
        dofs = deploy.robot.dof[joints]
        actuators = deploy.actions.continuous_actuators
        actions, rewards, torques, velocities = [], [], [], []
        step_metrics: dict[str, list[float]] = {}
        warnings_before = int(d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number)
        obs = deploy.observe(d, self.obs_groups, noise_rng)
        limit = deploy.max_episode_length if max_steps is None else min(max_steps, deploy.max_episode_length)
        terminated = unstable = False
        step = 0
        while step < limit:
            if on_state is not None:
                on_state(d)
            action = self.policy(obs)
            start = step * self.control_dt
            line.push(start, deploy.set_action(action))
            for k in range(deploy.decimation):
                self._physics_step(start + k * self.physics_dt, line, on_segment)
                torques.append(d.actuator_force[actuators].copy())
                velocities.append(d.qvel[dofs].copy())
            mujoco.mj_kinematics(self.model, d)  # mj_step leaves the frames of the state before its last step
            step += 1
            unstable = bool(
                not np.isfinite(d.qpos).all()
                or np.abs(d.qvel).max() > self.max_qvel
                or d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > warnings_before
            )
            deploy.after_physics(d)
            rewards.append(0.0 if unstable else deploy.reward(d))
            actions.append(action)
            for name, value in deploy.step_metrics(d).items():
                step_metrics.setdefault(name, []).append(value)
            terminated = unstable or deploy.terminated(d)
            deploy.update_command_metrics(d)
            if terminated or step >= deploy.max_episode_length:
                break
            deploy.step_commands(d, reset_rng)
            obs = deploy.observe(d, self.obs_groups, noise_rng)
        return Episode(
            index=index,
            length=step,
            terminated=terminated,
            unstable=unstable,
            actions=np.array(actions),
            rewards=np.array(rewards),
            torques=np.array(torques),
            joint_vel=np.array(velocities),
            step_metrics={name: np.array(values) for name, values in step_metrics.items()},
        )

    def _physics_step(
        self,
        start: Fraction,
        line: DelayLine,
        on_segment: Callable[[Fraction, Fraction, np.ndarray], None] | None,
    ) -> None:
        """One physics step from ``start``, split where a delayed target arrives inside it."""
        d, model, actuators = self.data, self.model, self.deploy.actions.actuators
        end, time = start + self.physics_dt, start
        while time < end:
            ctrl = line.output(time)
            arrival = line.next_arrival(time)
            stop = end if arrival is None or arrival >= end else arrival
            d.ctrl[actuators] = ctrl
            model.opt.timestep = float(stop - time)
            mujoco.mj_step(model, d)
            if on_segment is not None:
                on_segment(time, stop, ctrl)
            time = stop
        model.opt.timestep = float(self.physics_dt)


def summarize_episode(
    episode: Episode, physics_dt: float, step_dt: float, cutoff_hz: float
) -> dict[str, Any]:
    """The figures of one episode: re, sm (fs = 1, the paper's), torque rate (N·m/s), joint jerk (rad/s³),
    the share of action power above ``cutoff_hz``, and the task's step metrics averaged."""
    return {
        "index": episode.index,
        "length": episode.length,
        "terminated": episode.terminated,
        "unstable": episode.unstable,
        "re": metrics.episode_return(episode.rewards),
        "sm": metrics.smoothness(episode.actions, fs=1.0),
        "torque_rate": metrics.torque_rate(episode.torques, physics_dt),
        "jerk": metrics.jerk(episode.joint_vel, physics_dt),
        "hf_share": metrics.high_frequency_share(episode.actions, fs=1.0 / step_dt, cutoff_hz=cutoff_hz),
        **{name: float(np.mean(values)) for name, values in episode.step_metrics.items()},
    }


def mean_std(values: list[float]) -> dict[str, float]:
    array = np.asarray(values, dtype=np.float64)
    return (
        {"mean": float(array.mean()), "std": float(array.std())}
        if array.size
        else {"mean": math.nan, "std": math.nan}
    )


SUMMARY_KEYS = ("re", "sm", "torque_rate", "jerk", "hf_share", "length")


def run_episodes(
    sim: Sim2Sim,
    num_episodes: int,
    cutoff_hz: float = DEFAULT_CUTOFF_HZ,
    max_steps: int | None = None,
    on_state: Callable[[mujoco.MjData], None] | None = None,
) -> dict[str, Any]:
    """Episodes 0 .. ``num_episodes`` − 1 of ``sim`` (each cut at ``max_steps`` if given): their figures and
    the mean and std over them."""
    if num_episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {num_episodes}")
    if not (0.0 < cutoff_hz < 0.5 / float(sim.control_dt)):
        raise ValueError(
            f"--cutoff-hz {cutoff_hz} must lie between 0 and {sim.task}'s Nyquist frequency "
            f"{0.5 / float(sim.control_dt):g} Hz"
        )
    physics_dt, step_dt = float(sim.physics_dt), float(sim.control_dt)
    episodes = [
        summarize_episode(sim.episode(i, max_steps, on_state), physics_dt, step_dt, cutoff_hz)
        for i in range(num_episodes)
    ]
    task_metrics = [k for k in episodes[0] if k not in (*SUMMARY_KEYS, "index", "terminated", "unstable")]
    summary = {key: mean_std([e[key] for e in episodes]) for key in (*SUMMARY_KEYS, *task_metrics)}
    summary["terminated_share"] = {
        "mean": float(np.mean([e["terminated"] for e in episodes])),
        "std": math.nan,
    }
    return {
        "task": sim.task,
        "latency_ms": float(sim.latency * 1000),
        "observation_noise": sim.observation_noise,
        "seed": sim.seed,
        "num_episodes": num_episodes,
        "physics_dt": physics_dt,
        "control_dt": step_dt,
        "cutoff_hz": cutoff_hz,
        "episodes": episodes,
        "summary": summary,
    }


def open_exported(
    folder: str,
    checkpoint: str,
    task: str,
    latency_ms: float = 0.0,
    observation_noise: bool = True,
    seed: int = 0,
) -> Sim2Sim:
    """The sim2sim of ``policy.onnx`` in ``folder``, which ``play.py --export`` wrote from ``checkpoint``
    of a ``task`` run; one-line errors for a missing, foreign or stale export."""
    from asap_robotics.evaluate import file_sha256
    from asap_robotics.files import read_json
    from asap_robotics.sim2sim.spec import SPEC_NAME

    latency_seconds(latency_ms)  # a bad latency fails before anything is built
    onnx_path, spec_path = os.path.join(folder, "policy.onnx"), os.path.join(folder, SPEC_NAME)
    missing = [os.path.basename(p) for p in (onnx_path, spec_path) if not os.path.isfile(p)]
    if missing:
        raise FileNotFoundError(
            f"no exported policy in {folder} ({' and '.join(missing)} missing): export it first with "
            f"python play.py {checkpoint} --export --export-dir {folder}"
        )
    spec = read_json(spec_path)
    tasks.check(spec.get("task", "?"))
    if spec["task"] != task:
        raise ValueError(f"{spec_path} is a {spec['task']} policy; the run {checkpoint} trained {task}")
    exported_from = spec.get("source", {}).get("sha256")
    if exported_from != file_sha256(checkpoint):
        source = spec.get("source", {}).get("checkpoint", "an unknown checkpoint")
        raise ValueError(
            f"{onnx_path} was exported from {source}, not from {checkpoint}: export it again with "
            f"python play.py {checkpoint} --export --export-dir {folder}"
        )
    policy = OnnxPolicy(onnx_path)
    sim = Sim2Sim(task, policy, latency_ms, observation_noise, seed, tuple(spec["obs_groups"]))
    if sim.observation_size() != policy.obs_dim:
        raise ValueError(
            f"{onnx_path} takes {policy.obs_dim} observations, the {task} deployment builds "
            f"{sim.observation_size()}"
        )
    return sim


UNITS = {
    "re": "",
    "sm": "",
    "torque_rate": "N·m/s",
    "jerk": "rad/s³",
    "hf_share": "",
    "length": "steps",
    "vel_xy_error": "m/s",
    "vel_yaw_error": "rad/s",
    "orientation_error": "rad",
}


def format_sim2sim_summary(report: dict[str, Any]) -> str:
    """One line per figure: mean ± std over the episodes."""
    lines = [
        f"{report['task']}: {report['num_episodes']} episode(s) on C MuJoCo, "
        f"latency {report['latency_ms']:g} ms, "
        f"observation noise {'on' if report['observation_noise'] else 'off'}, seed {report['seed']}; "
        f"high-frequency share above {report['cutoff_hz']:g} Hz"
    ]
    for name, stats in report["summary"].items():
        unit = UNITS.get(name, "")
        spread = "" if math.isnan(stats["std"]) else f" ± {stats['std']:.4g}"
        lines.append(f"  {name:<20} {stats['mean']:12.4g}{spread} {unit}".rstrip())
    return "\n".join(lines)
