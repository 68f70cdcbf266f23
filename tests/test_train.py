"""train.py end to end on the CPU: checkpoints, resume, interrupt, errors, every algo, and learning."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from conftest import reach_config_with_nan

import tasks
import train
from asap_robotics.env import Env
from asap_robotics.rl.config import ALGORITHMS, train_cfg
from asap_robotics.rl.runner import Runner, latest_checkpoint

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_train(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "train.py", *args], cwd=ROOT, capture_output=True, text=True, timeout=600
    )


def load_checkpoint(path: str) -> dict:
    return torch.load(path, weights_only=False, map_location="cpu")


def test_resume_continues_iterations_and_curriculum(tmp_path) -> None:
    run = str(tmp_path / "run")
    common = ["--num-envs", "8", "--device", "cpu", "--save-interval", "1"]
    assert train.main([*common, "--max-iterations", "2", "--run-dir", run]) == 0
    first = load_checkpoint(latest_checkpoint(run))
    assert first["iter"] == 2
    assert first["infos"]["env"]["common_step_counter"] == 2 * 24
    assert first["infos"]["task"] == "reach" and first["infos"]["num_actions"] == 7

    assert train.main([*common, "--max-iterations", "3", "--resume", run]) == 0
    resumed = load_checkpoint(latest_checkpoint(run))
    assert resumed["iter"] == 3
    assert resumed["infos"]["env"]["common_step_counter"] == 3 * 24
    with open(os.path.join(run, "metrics.json")) as f:
        metrics = json.load(f)
    assert [h["iteration"] for h in metrics["history"]] == [1, 2, 3]
    with open(os.path.join(run, "config.json")) as f:
        config = json.load(f)
    assert config["algo"] == "ppo" and config["resumed_from"].endswith(".pt")
    assert not [f for f in os.listdir(run) if f.endswith(".tmp")]


def test_a_save_that_fails_midway_keeps_the_previous_checkpoint(tmp_path, monkeypatch) -> None:
    run = str(tmp_path / "run")
    assert train.main(["--num-envs", "8", "--device", "cpu", "--max-iterations", "1", "--run-dir", run]) == 0
    path = latest_checkpoint(run)
    with open(path, "rb") as f:
        saved = f.read()
    env = tasks.make_env("reach", num_envs=8, device="cpu")
    cfg = train_cfg(tasks.get("reach").agent_config(), "ppo")
    cfg["task"] = "reach"
    runner = Runner(env, cfg, log_dir=None, device="cpu")
    runner.load(path)

    def save_then_fail(obj: object, f: str, *args: object, **kwargs: object) -> None:
        with open(f, "wb") as out:
            out.write(b"half a checkpoint")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", save_then_fail)
    with pytest.raises(OSError, match="disk full"):
        runner.save(path)
    with open(path, "rb") as f:
        assert f.read() == saved


def test_nan_from_the_env_stops_training_after_the_iteration(tmp_path) -> None:
    # rsl-rl's per-step NaN check is off (it synchronizes every step); the env's counts replace it.
    cfg = reach_config_with_nan("policy", lambda env: env.common_step_counter >= 30)
    env = Env(cfg, 4, device="cpu", seed=0)
    agent = train_cfg(tasks.get("reach").agent_config(), "ppo")
    agent["task"] = "reach"
    runner = Runner(env, agent, log_dir=str(tmp_path), device="cpu")
    assert runner.cfg["check_for_nan"] is False
    with pytest.raises(ValueError, match=r"^the env returned NaN or inf in policy \(1\d steps\)"):
        runner.learn_until(5)
    assert env.common_step_counter == 48  # the second iteration ran to its end, then training stopped
    # The first iteration's checkpoint stands, and none was written from the NaN-fed update.
    assert sorted(f for f in os.listdir(tmp_path) if f.endswith(".pt")) == ["model_0.pt"]
    assert load_checkpoint(latest_checkpoint(str(tmp_path)))["iter"] == 1


def test_sigint_finishes_the_iteration_and_saves(tmp_path) -> None:
    run = str(tmp_path / "run")
    proc = subprocess.Popen(
        [
            sys.executable,
            "train.py",
            "--num-envs",
            "8",
            "--device",
            "cpu",
            "--max-iterations",
            "100000",
            "--save-interval",
            "100000",
            "--run-dir",
            run,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    deadline = time.time() + 300
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith("it ") and line.split()[1].startswith("3/"):
            proc.send_signal(signal.SIGINT)
            break
        assert time.time() < deadline, "training did not start"
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out
    checkpoint = load_checkpoint(latest_checkpoint(run))
    assert checkpoint["iter"] >= 3
    with open(os.path.join(run, "metrics.json")) as f:
        assert json.load(f)["interrupted"] is True


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--task", "nope"], "error: unknown task 'nope'; choose one of: reach"),
        (["--algo", "sac"], "error: unknown algo 'sac'; choose one of: ppo, asap, caps, l2c2, gradcaps"),
        (["--resume", "/nonexistent/model_9.pt"], "error: checkpoint /nonexistent/model_9.pt does not exist"),
        (["--device", "cuda:3"], "error: device 'cuda:3' is not available here; choose one of: auto, cpu"),
    ],
)
def test_bad_input_gives_one_line(args: list[str], message: str) -> None:
    if args[0] == "--device" and torch.cuda.is_available():
        pytest.skip("a GPU is present")
    result = run_train(
        *args,
        "--num-envs",
        "2",
        "--max-iterations",
        "1",
        "--device",
        args[1] if args[0] == "--device" else "cpu",
    )
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message), result.stderr


def test_incompatible_checkpoint_is_refused(tmp_path) -> None:
    run = str(tmp_path / "run")
    assert train.main(["--num-envs", "8", "--device", "cpu", "--max-iterations", "1", "--run-dir", run]) == 0
    path = latest_checkpoint(run)
    checkpoint = load_checkpoint(path)
    checkpoint["infos"]["obs_dims"] = {"policy": 99, "critic": 99}
    torch.save(checkpoint, path)
    result = run_train("--num-envs", "8", "--device", "cpu", "--resume", path, "--max-iterations", "2")
    assert result.returncode == 2
    assert result.stderr.strip().startswith(f"error: checkpoint {path} is incompatible: its obs_dims")


@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_every_algo_trains_reach_with_finite_losses(tmp_path, algo: str) -> None:
    run = str(tmp_path / algo)
    assert (
        train.main(
            ["--algo", algo, "--num-envs", "16", "--device", "cpu", "--max-iterations", "2", "--run-dir", run]
        )
        == 0
    )
    with open(os.path.join(run, "metrics.json")) as f:
        history = json.load(f)["history"]
    losses = {k: v for h in history for k, v in h.items() if k.startswith("loss/")}
    assert losses and all(math.isfinite(v) for v in losses.values())
    with open(os.path.join(run, "config.json")) as f:
        assert json.load(f)["algo"] == algo
    if algo == "asap":
        assert {"loss/asap_L_S", "loss/asap_L_P", "loss/asap_L_T"} <= set(losses)


@pytest.mark.slow
def test_reach_training_return_rises(tmp_path) -> None:
    """256 worlds, 120 iterations (about a minute on two cores): the full-episode return climbs."""
    run = str(tmp_path / "run")
    assert (
        train.main(["--num-envs", "256", "--device", "cpu", "--max-iterations", "120", "--run-dir", run]) == 0
    )
    with open(os.path.join(run, "metrics.json")) as f:
        history = json.load(f)["history"]
    # Episodes start at random lengths, so the return means only full episodes once the lengths reach 360.
    full = [h for h in history if h["mean_episode_length"] >= 359.0]
    assert len(full) > 40
    assert full[-1]["mean_return"] > full[0]["mean_return"] + 0.5, (full[0], full[-1])
