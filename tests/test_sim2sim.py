"""Sim2sim on real C MuJoCo and MuJoCo-Warp (CPU): the hand-built deployment of every task sees, rewards
and actuates a state exactly as the training env does; the delay line delays by exactly its latency; an
exported policy runs in the standalone example without torch."""

from __future__ import annotations

import os

# Before mujoco is imported anywhere: mujoco picks its default GL backend at import.
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import importlib.util
import itertools
import json
import math
import shutil
import subprocess
import sys
from fractions import Fraction
from pathlib import Path
from types import ModuleType

import imageio.v2 as imageio
import mujoco
import numpy as np
import pytest
import torch

import play
import tasks
from asap_robotics.config import EnvConfig
from asap_robotics.sensors import ContactSensor
from asap_robotics.sim2sim.delay import DelayLine
from asap_robotics.sim2sim.deploy import TaskDeploy, build_model
from asap_robotics.sim2sim.loop import OnnxPolicy, Sim2Sim
from asap_robotics.sim2sim.mirror import mirror_command, mirror_physics, mirror_world
from asap_robotics.sim2sim.spec import deploy_spec
from asap_robotics.sim2sim.tasks import AnymalRough, deploy_class
from robots import anymal_c

TASKS = tasks.NAMES
"""Every registered task: one without a sim-to-sim deployment fails here, naming what is missing."""
ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "deploy_mujoco.py"
RELEASED_REACH = ROOT / "results" / "reach_cpu" / "asap_s42"


def load_example() -> ModuleType:
    """examples/deploy_mujoco.py as a module (it is a script, not part of a package)."""
    spec = importlib.util.spec_from_file_location("deploy_mujoco", EXAMPLE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def deployment(task: str) -> tuple[TaskDeploy, mujoco.MjData]:
    cfg = tasks.get(task).env_config(play=False)
    model, terrain = build_model(cfg)
    return deploy_class(task)(cfg, model, terrain), mujoco.MjData(model)


@pytest.mark.parametrize("task", TASKS)
def test_the_deployment_observes_rewards_and_actuates_a_state_as_the_training_env(task: str) -> None:
    """Random actions in the training env (noise off); at every step, the state of each world copied into
    C MuJoCo: the deployment's actuator targets, contact timers, reward, termination and next observation
    equal the env's, within float32's rounding (the env computes in float32: measured up to 4e-6, on
    ANYmal's height scan)."""
    num_worlds = 2 if task == "anymal_rough" else 1  # ANYmal: a stairs tile and a heightfield tile
    env = tasks.make_env(task, num_envs=num_worlds, device="cpu", seed=5, observation_noise=False)
    deploys = [deployment(task) for _ in range(num_worlds)]
    generator = torch.Generator().manual_seed(0)
    compared = 0
    for _ in range(24):
        actions = 0.5 * torch.randn(num_worlds, env.num_actions, generator=generator)
        for world, (deploy, d) in enumerate(deploys):
            mirror_world(env, world, deploy, d)  # before the step: command, filters, timers, last action
        env.step(actions)
        for world, (deploy, d) in enumerate(deploys):
            targets = deploy.set_action(actions[world].numpy().astype(np.float64))
            ctrl = env.sim.ctrl[world, torch.as_tensor(deploy.actions.actuators)].numpy()
            np.testing.assert_allclose(targets, ctrl, atol=1e-5, err_msg="actuator targets")
            if env.episode_length_buf[world] == 0:
                continue  # reset: the reward was the ended episode's
            mirror_physics(env, world, deploy, d)
            deploy.after_physics(d)  # the rewards read the pre-step command, still the deployment's
            if isinstance(deploy, AnymalRough):
                sensor = env.sensor("feet_contact", ContactSensor)
                np.testing.assert_allclose(
                    deploy.feet.last_air_time, sensor.last_air_time[world].numpy(), atol=1e-6
                )
                np.testing.assert_array_equal(deploy.feet.first_contact, sensor.first_contact[world].numpy())
            assert deploy.reward(d) == pytest.approx(float(env._reward[world]), rel=1e-4, abs=1e-6)
            assert deploy.terminated(d) == bool(env._dones[world] & ~env._time_outs[world])
            mirror_command(env, world, deploy)
            expected = env.obs["policy"][world].numpy()
            observed = deploy.observe(d, ("policy",), None)
            assert observed.shape == expected.shape
            np.testing.assert_allclose(observed, expected, rtol=0, atol=2e-5, err_msg="observation")
            compared += 1
    assert compared >= 20 * num_worlds


@pytest.mark.parametrize("task", TASKS)
def test_the_loop_follows_the_training_env_where_the_engines_agree(task: str) -> None:
    """The same start and the same 20 actions in the training env and in the sim2sim loop (noise, start-up
    randomization and pushes off, so that both simulate the same model): the observations the policy sees
    agree within 5e-4 (measured: 1e-5 on the arm and hand tasks, 6e-5 on ANYmal, whose feet land), so the
    loop applies actions, steps, follows the command and observes in the env's order."""

    def nominal(cfg: EnvConfig) -> None:
        cfg.events = {name: e for name, e in cfg.events.items() if e.mode == "reset"}

    env = tasks.make_env(task, num_envs=1, device="cpu", seed=3, observation_noise=False, configure=nominal)
    generator = torch.Generator().manual_seed(1)
    actions = [0.5 * torch.randn(env.num_actions, generator=generator).double().numpy() for _ in range(20)]
    seen: list[np.ndarray] = []

    def policy(obs: np.ndarray) -> np.ndarray:
        seen.append(obs)
        return actions[len(seen) - 1]

    sim = Sim2Sim(task, policy, observation_noise=False)
    episode = sim.episode(
        0, max_steps=len(actions), on_start=lambda deploy, d: mirror_world(env, 0, deploy, d)
    )
    assert episode.length == len(actions) and not episode.terminated
    expected = [env.obs["policy"][0].numpy().copy()]
    for action in actions[:-1]:
        env.step(torch.as_tensor(action, dtype=torch.float32)[None])
        expected.append(env.obs["policy"][0].numpy().copy())
    for step, (ours, theirs) in enumerate(zip(seen, expected, strict=True)):
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=5e-4, err_msg=f"step {step}")


def test_the_delay_line_puts_out_what_went_in_exactly_its_delay_later() -> None:
    line = DelayLine(Fraction(1, 100), np.zeros(2))
    line.push(Fraction(0), np.ones(2))
    line.push(Fraction(1, 60), np.full(2, 2.0))
    assert line.next_arrival(Fraction(0)) == Fraction(1, 100)
    np.testing.assert_array_equal(line.output(Fraction(1, 100) - Fraction(1, 10**9)), [0.0, 0.0])
    np.testing.assert_array_equal(line.output(Fraction(1, 100)), [1.0, 1.0])
    assert line.next_arrival(Fraction(1, 100)) == Fraction(1, 60) + Fraction(1, 100)
    np.testing.assert_array_equal(line.output(Fraction(1, 60) + Fraction(1, 100)), [2.0, 2.0])
    assert line.next_arrival(Fraction(1)) is None


@pytest.mark.parametrize(
    ("task", "latency_ms"),
    [("reach", 0.0), ("reach", 10.0), ("reach", 20.0), ("reach", 45.0), ("lift", 10.0)],
)
def test_the_loop_delays_every_action_by_exactly_the_latency(task: str, latency_ms: float) -> None:
    """Every action's targets reach the actuators exactly L ms of simulated time after the control step
    that computed them, also where L is not a multiple of the physics step (reach: 1/60 s), and the
    physics covers each control period exactly."""
    step_values: list[float] = []

    def policy(obs: np.ndarray) -> np.ndarray:
        step_values.append(0.1 * (len(step_values) + 1))  # a new action every step
        return np.full(num_actions, step_values[-1])

    segments: list[tuple[Fraction, Fraction, np.ndarray]] = []
    sim = Sim2Sim(task, policy, latency_ms=latency_ms, observation_noise=False)
    num_actions = sim.deploy.actions.dim
    episode = sim.episode(0, max_steps=8, on_segment=lambda s, e, ctrl: segments.append((s, e, ctrl.copy())))
    latency, period = Fraction(str(latency_ms)) / 1000, sim.control_dt
    assert segments[0][0] == 0 and segments[-1][1] == episode.length * period
    assert all(a[1] == b[0] for a, b in itertools.pairwise(segments))  # no gap, no overlap
    reset_targets = segments[0][2] if latency > 0 else None
    for start, end, ctrl in segments:
        sent = [k for k in range(episode.length) if k * period + latency <= start]  # steps arrived by `start`
        assert all(
            k * period + latency <= start or k * period + latency >= end for k in range(episode.length)
        )
        if not sent:
            np.testing.assert_array_equal(ctrl, reset_targets)
        else:
            action = np.full(num_actions, step_values[sent[-1]])
            term = sim.deploy.actions.terms[0]
            np.testing.assert_allclose(ctrl[: term.dim], term.targets(action[: term.dim]), atol=1e-12)
    arrivals = [start for start, _, _ in segments if start > 0 and (start - latency) % period == 0]
    assert arrivals[0] == latency if latency > 0 else arrivals[0] == period


@pytest.mark.parametrize("task", TASKS)
def test_the_example_observes_and_actuates_as_the_deployment(task: str) -> None:
    """examples/deploy_mujoco.py, reading only deploy.json, builds the deployment's observation and
    actuator targets for the same state (the same engine: equal to 1e-12)."""
    example = load_example()
    spec, _ = deploy_spec(task, ["policy"])
    sim = Sim2Sim(task, lambda obs: planned[-1], observation_noise=False)
    deployment = example.Deployment(spec, sim.model)
    generator = np.random.default_rng(0)
    planned: list[np.ndarray] = []
    expected_targets: list[np.ndarray] = []
    compared: list[int] = []

    def on_state(d: mujoco.MjData) -> None:
        deploy = sim.deploy
        deployment.last_action = deploy.action.copy()
        deployment.commands[deploy.command_name] = deploy.command.copy()
        deployment.origin = deploy.origin.copy()
        for k, term in enumerate(deploy.actions.terms):
            if hasattr(term, "previous"):
                deployment.ema_state[k] = term.previous.copy()
        np.testing.assert_allclose(
            deployment.observe(d), deploy.observe(d, ("policy",), None), rtol=0, atol=1e-12
        )
        planned.append(0.5 * generator.standard_normal(deploy.actions.dim))
        actuators, targets = deployment.targets(planned[-1])
        np.testing.assert_array_equal(actuators, deploy.actions.actuators)
        expected_targets.append(targets)
        compared.append(len(planned))

    def on_segment(start: Fraction, end: Fraction, ctrl: np.ndarray) -> None:
        np.testing.assert_allclose(ctrl, expected_targets[-1], rtol=0, atol=1e-12)

    sim.episode(0, max_steps=15, on_state=on_state, on_segment=on_segment)
    assert len(compared) == 15


@pytest.fixture(scope="module")
def reach_export(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The released reach ASAP policy, exported by play.py into a temporary folder."""
    folder = tmp_path_factory.mktemp("export") / "reach_asap"
    assert play.main([str(RELEASED_REACH), "--export", "--export-dir", str(folder), "--device", "cpu"]) == 0
    return folder


BLOCKED = ("torch", "asap_robotics", "tasks", "robots", "warp", "mujoco_warp", "rsl_rl", "tensordict")
RUN_BLOCKED = f"""
import importlib.abc, runpy, sys
class Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {BLOCKED!r}:
            raise ImportError(f"{{name}} is blocked: the example must run without it")
sys.meta_path.insert(0, Blocked())
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def test_an_exported_policy_runs_in_the_example_without_torch(reach_export: Path, tmp_path: Path) -> None:
    """The example, in a fresh interpreter where importing torch (or this project, or Warp) fails, runs
    the exported policy from the export folder alone."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    result = subprocess.run(
        [sys.executable, "-c", RUN_BLOCKED, str(EXAMPLE), str(reach_export), "--seconds", "2"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "reach: 60 control steps" in result.stdout
    assert result.stdout.count("|action|") == 2  # a line per simulated second


def test_the_example_and_the_sim2sim_loop_run_the_same_trajectory(reach_export: Path) -> None:
    """From the example's start (the default pose, its example command), the example and play.py's loop
    (latency 0, noise off) feed the ONNX policy the same observations, step for step: both are C MuJoCo."""
    example = load_example()
    deployment, session = example.load(str(reach_export))
    seen_by_example = example.run(deployment, session, mujoco.MjData(deployment.model), 40)

    def start(deploy: TaskDeploy, d: mujoco.MjData) -> None:
        deployment.reset(d)
        deploy.command = deployment.commands[deploy.command_name].copy()

    onnx = OnnxPolicy(str(reach_export / "policy.onnx"))
    seen_by_loop: list[np.ndarray] = []

    def policy(obs: np.ndarray) -> np.ndarray:
        seen_by_loop.append(obs)
        return onnx(obs)

    sim = Sim2Sim("reach", policy, observation_noise=False)
    sim.episode(0, max_steps=40, on_start=start)
    np.testing.assert_allclose(np.array(seen_by_loop), np.array(seen_by_example), rtol=0, atol=1e-9)


def test_sim2sim_runs_from_play_and_writes_its_report(reach_export: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "report.json"
    argv = [str(RELEASED_REACH), "--sim2sim", "--export-dir", str(reach_export), "--latency-ms", "20"]
    assert play.main([*argv, "--episodes", "2", "--steps", "30", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "latency 20 ms" in printed and "torque_rate" in printed
    report = json.loads(out.read_text())
    assert report["latency_ms"] == 20.0 and report["num_episodes"] == 2 and report["algo"] == "asap"
    assert [e["length"] for e in report["episodes"]] == [30, 30]
    for key in ("re", "sm", "torque_rate", "jerk", "hf_share"):
        assert math.isfinite(report["summary"][key]["mean"]), key
    assert 0.0 <= report["summary"]["hf_share"]["mean"] <= 1.0


def test_sim2sim_video_shows_the_c_mujoco_run(reach_export: Path, tmp_path: Path) -> None:
    path = tmp_path / "clip.mp4"
    argv = [str(RELEASED_REACH), "--sim2sim", "--export-dir", str(reach_export), "--video", str(path)]
    assert (
        play.main([*argv, "--steps", "6", "--width", "160", "--height", "120", "--video-quality", "4"]) == 0
    )
    frames = np.stack(imageio.mimread(path))
    assert frames.shape == (6, 120, 160, 3)
    assert frames[-1].std() > 10.0 and len(np.unique(frames[-1].reshape(-1, 3), axis=0)) > 20


def edited_export(source: Path, folder: Path, **changes: object) -> Path:
    """A copy of an export folder whose deploy.json has ``changes`` (``sha256``: in its source)."""
    shutil.copytree(source, folder)
    spec = json.loads((folder / "deploy.json").read_text())
    if "sha256" in changes:
        spec["source"]["sha256"] = changes.pop("sha256")
    spec.update(changes)
    (folder / "deploy.json").write_text(json.dumps(spec))
    return folder


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--latency-ms", "-5"], r"--latency-ms must be a finite number ≥ 0, got -5.0"),
        (["--latency-ms", "nan"], r"--latency-ms must be a finite number ≥ 0, got nan"),
        (["--cutoff-hz", "0"], r"--cutoff-hz must be a frequency above 0 Hz, got 0.0"),
        (["--cutoff-hz", "20"], r"--cutoff-hz 20.0 must lie between 0 and reach's Nyquist frequency 15 Hz"),
        (["--eval"], r"--eval does not go with --sim2sim"),
        (["--num-envs", "4"], r"--num-envs does not go with --sim2sim, which runs one world"),
        (["--episodes", "0"], r"--episodes must be at least 1, got 0"),
        (["--video", "clip.mp4", "--video-quality", "11"], r"--video-quality 11.0 must lie between 1 and 10"),
    ],
)
def test_sim2sim_refuses_bad_values_in_one_line(reach_export: Path, extra: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        play.main([str(RELEASED_REACH), "--sim2sim", "--export-dir", str(reach_export), *extra])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--tasks", "walk"], r"unknown task 'walk'; choose one of: anymal_rough, lift, reach, repose"),
        (["--latencies", "0", "-3"], r"--latencies must be finite numbers ≥ 0 \(ms\), got -3.0"),
        (["--episodes", "0"], r"--episodes must be at least 1, got 0"),
    ],
)
def test_the_comparison_refuses_bad_values_in_one_line(argv: list[str], message: str, tmp_path: Path) -> None:
    spec = importlib.util.spec_from_file_location("sim2sim_benchmark", ROOT / "benchmarks" / "sim2sim.py")
    assert spec is not None and spec.loader is not None
    benchmark = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(benchmark)
    with pytest.raises(ValueError, match=message):
        benchmark.main([*argv, "--out", str(tmp_path)])
    assert not list(tmp_path.iterdir())


def test_a_rerun_of_one_task_keeps_the_other_tasks_of_the_same_settings(tmp_path: Path) -> None:
    spec = importlib.util.spec_from_file_location("sim2sim_benchmark", ROOT / "benchmarks" / "sim2sim.py")
    assert spec is not None and spec.loader is not None
    benchmark = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(benchmark)
    earlier = {
        "command": "python benchmarks/sim2sim.py --out x",
        "date": "2026-12-01",
        "episodes": 10,
        "latencies_ms": [0.0, 10.0],
        "cutoff_hz": 5.0,
        "seed": 0,
        "tasks": {"reach": {"runs": {"ppo": 1}}, "lift": {"runs": {"asap": 2}}},
    }
    path = tmp_path / "sim2sim.json"
    path.write_text(json.dumps(earlier))
    args = argparse.Namespace(tasks=["reach"], episodes=10, latencies=[0.0, 10.0], cutoff_hz=5.0, seed=0)
    kept = benchmark.kept_tasks(str(path), args)
    assert list(kept) == ["lift"]
    assert kept["lift"] == {"command": earlier["command"], "date": "2026-12-01", "runs": {"asap": 2}}
    args.episodes = 3  # other settings: nothing is kept, the rows would not compare
    assert benchmark.kept_tasks(str(path), args) == {}


def test_latency_without_sim2sim_is_refused() -> None:
    with pytest.raises(ValueError, match=r"--latency-ms applies to --sim2sim runs only; add --sim2sim"):
        play.main([str(RELEASED_REACH), "--latency-ms", "10"])


def test_a_run_without_export_says_how_to_export_it(tmp_path: Path) -> None:
    """Through play.py's entry point: one line on stderr, exit code 2."""
    empty = tmp_path / "nothing_here"
    empty.mkdir()
    result = subprocess.run(
        [sys.executable, str(ROOT / "play.py"), str(RELEASED_REACH), "--sim2sim", "--export-dir", str(empty)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1, result.stderr
    assert result.stderr.startswith(
        f"error: no exported policy in {empty} (policy.onnx and deploy.json missing)"
    )
    assert f"play.py {RELEASED_REACH / 'model_299.pt'} --export --export-dir {empty}" in result.stderr


def test_an_export_of_another_task_or_checkpoint_is_refused(reach_export: Path, tmp_path: Path) -> None:
    walk = edited_export(reach_export, tmp_path / "walk", task="walk")
    with pytest.raises(
        ValueError, match=r"unknown task 'walk'; choose one of: anymal_rough, lift, reach, repose"
    ):
        play.main([str(RELEASED_REACH), "--sim2sim", "--export-dir", str(walk)])
    lift_run = ROOT / "results" / "lift" / "asap_s42"
    with pytest.raises(ValueError, match=r"deploy.json is a reach policy; the run .* trained lift"):
        play.main([str(lift_run), "--sim2sim", "--export-dir", str(reach_export)])
    stale = edited_export(reach_export, tmp_path / "stale", sha256="0" * 64)
    with pytest.raises(
        ValueError, match=r"policy.onnx was exported from .*model_299.pt, not from .*: export it again"
    ):
        play.main([str(RELEASED_REACH), "--sim2sim", "--export-dir", str(stale)])


def test_anymal_torques_in_the_loop_saturate_as_the_dc_motor() -> None:
    """Under large random actions, every torque C MuJoCo applies in the loop is Isaac Lab's DC motor on the
    state it was computed from: the PD torque clipped to saturation·(±1 − q̇/velocity limit) and to ±effort;
    and the envelope binds."""
    generator = np.random.default_rng(0)
    sim = Sim2Sim("anymal_rough", lambda obs: 3.0 * generator.standard_normal(12), observation_noise=False)
    joints = sim.deploy.robot
    actuators = sim.deploy.robot_actuators
    state: list[tuple[np.ndarray, np.ndarray]] = []
    saturated = 0

    def remember(deploy: TaskDeploy, d: mujoco.MjData) -> None:
        state.append((joints.pos(d), joints.vel(d)))

    def check(start: Fraction, end: Fraction, ctrl: np.ndarray) -> None:
        nonlocal saturated
        q, qd = state[-1]
        pd = anymal_c.KP * (ctrl - q) - anymal_c.KD * qd
        low = anymal_c.SATURATION * (-1.0 - qd / anymal_c.VELOCITY_LIMIT)
        high = anymal_c.SATURATION * (1.0 - qd / anymal_c.VELOCITY_LIMIT)
        expected = np.clip(np.clip(pd, low, high), -anymal_c.EFFORT, anymal_c.EFFORT)
        np.testing.assert_allclose(sim.data.actuator_force[actuators], expected, rtol=1e-9, atol=1e-9)
        saturated += int(np.sum(np.abs(expected - pd) > 1.0))
        remember(sim.deploy, sim.data)

    sim.episode(0, max_steps=25, on_segment=check, on_start=remember)
    assert saturated > 50
