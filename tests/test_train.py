"""train.py end to end on the CPU: checkpoints, resume, interrupt and kill, torn files, bad input, fault
counters, determinism, every algo, and learning."""

from __future__ import annotations

import json
import math
import os
import re
import resource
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
from asap_robotics.evaluate import load_policy
from asap_robotics.files import read_json
from asap_robotics.rl.config import ALGORITHMS, train_cfg
from asap_robotics.rl.runner import Runner, latest_checkpoint
from asap_robotics.sim import use_cpu_threads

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
    config = read_json(os.path.join(run, "config.json"))
    assert config["algo"] == "ppo" and config["max_iterations"] == 2  # the run's start stays as it was
    assert [(r["checkpoint"], r["iteration"], r["max_iterations"]) for r in config["resumes"]] == [
        ("model_1.pt", 2, 3)
    ]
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


def test_learn_closes_its_tensorboard_writer_so_the_run_folder_can_be_removed(tmp_path) -> None:
    # An open writer's flush thread goes on writing into the folder, racing a removal or a copy of it.
    env = tasks.make_env("reach", num_envs=4, device="cpu")
    agent = train_cfg(tasks.get("reach").agent_config(), "ppo")
    agent["task"] = "reach"
    runner = Runner(env, agent, log_dir=str(tmp_path / "run"), device="cpu")
    runner.learn_until(1)
    writer = runner.logger.writer
    assert writer is not None and writer.all_writers is None  # what SummaryWriter.close leaves
    events = [f for f in os.listdir(tmp_path / "run") if f.startswith("events.out.tfevents")]
    assert len(events) == 1 and os.path.getsize(tmp_path / "run" / events[0]) > 0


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
        (["--task", "nope"], "error: unknown task 'nope'; choose one of: anymal_rough, lift, reach, repose"),
        (["--algo", "sac"], "error: unknown algo 'sac'; choose one of: ppo, asap, caps, l2c2, gradcaps"),
        (["--resume", "/nonexistent/model_9.pt"], "error: checkpoint /nonexistent/model_9.pt does not exist"),
        (["--device", "cuda:3"], "error: device 'cuda:3' is not available here; choose one of: auto, cpu"),
        (["--num-envs", "0"], "error: --num-envs must be at least 1, got 0"),
        (["--lambda-s", "0.5"], "error: --lambda-s is not used by algo ppo; it is used by asap, caps"),
        (
            ["--num-envs", "many"],
            "error: argument --num-envs: invalid int value: 'many' (see train.py --help)",
        ),
    ],
)
def test_bad_input_gives_one_line(tmp_path, args: list[str], message: str) -> None:
    if args[0] == "--device" and torch.cuda.is_available():
        pytest.skip("a GPU is present")
    run = tmp_path / "run"
    result = run_train(
        "--num-envs", "2", "--max-iterations", "1", "--device", "cpu", "--run-dir", str(run), *args
    )
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message), result.stderr
    assert not run.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--num-envs", "0"], "--num-envs must be at least 1, got 0"),
        (["--max-iterations", "0"], "--max-iterations must be at least 1, got 0"),
        (["--max-iterations", "-5"], "--max-iterations must be at least 1, got -5"),
        (["--save-interval", "0"], "--save-interval must be at least 1, got 0"),
        (["--seed", "-1"], "--seed must be ≥ 0, got -1"),
        (["--algo", "asap", "--lambda-s", "nan"], "--lambda-s must be a finite number ≥ 0, got nan"),
        (["--algo", "asap", "--lambda-p", "inf"], "--lambda-p must be a finite number ≥ 0, got inf"),
        (["--algo", "asap", "--lambda-t", "-0.1"], "--lambda-t must be a finite number ≥ 0, got -0.1"),
        (["--lambda-t", "0.1"], "--lambda-t is not used by algo ppo; it is used by asap, caps, gradcaps"),
        (["--algo", "caps", "--lambda-p", "0.1"], "--lambda-p is not used by algo caps; it is used by asap"),
        (
            ["--algo", "caps", "--temporal-form", "paper"],
            "--temporal-form is not used by algo caps; it is used by asap, gradcaps",
        ),
        (
            ["--algo", "l2c2", "--lambda-s", "1"],
            "--lambda-s is not used by algo l2c2; it is used by asap, caps",
        ),
        (["--temporal-form", "loose"], "argument --temporal-form: invalid choice: 'loose'"),
        (["--lambda-s"], "argument --lambda-s: expected one argument"),
        (["--lambda-s", "0.5"], "--lambda-s is not used by algo ppo; it is used by asap, caps"),
        (
            ["--mini-batch-layout", "trajectories", "--num-envs", "2"],
            "mini_batch_layout 'trajectories' needs at least one env per mini-batch: 2 envs, 4 mini-batches",
        ),
        (["--mini-batch-layout", "episodes"], "argument --mini-batch-layout: invalid choice: 'episodes'"),
        (["--task", ""], "unknown task ''; choose one of: anymal_rough, lift, reach, repose"),
        (["--algo", "asap", "--lambda-s", "1e30"], "--lambda-s 1e+30 is above 1000, where it would drown"),
    ],
)
def test_bad_values_are_refused_before_anything_is_written(tmp_path, args: list[str], message: str) -> None:
    run = tmp_path / "run"
    with pytest.raises(ValueError) as error:
        train.main(
            ["--num-envs", "8", "--max-iterations", "1", "--device", "cpu", "--run-dir", str(run), *args]
        )
    assert str(error.value).startswith(message) and "\n" not in str(error.value)
    assert not run.exists()


def test_resuming_an_older_checkpoint_moves_the_old_branch_aside(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    common = ["--num-envs", "8", "--device", "cpu", "--save-interval", "1"]
    assert train.main([*common, "--max-iterations", "4", "--run-dir", str(run)]) == 0
    old_branch = {p.name: p.read_bytes() for p in run.glob("model_*.pt") if p.name > "model_1.pt"}
    assert sorted(old_branch) == ["model_2.pt", "model_3.pt"]
    capsys.readouterr()
    assert train.main([*common, "--max-iterations", "3", "--resume", str(run / "model_1.pt")]) == 0
    (aside,) = run.glob("superseded_*")
    assert {p.name: p.read_bytes() for p in aside.iterdir()} == old_branch  # moved whole, not rewritten
    assert "note: moved model_2.pt, model_3.pt (newer than model_1.pt" in capsys.readouterr().err
    assert sorted(p.name for p in run.glob("model_*.pt")) == ["model_0.pt", "model_1.pt", "model_2.pt"]


def test_the_output_is_the_progress_lines_unless_verbose(tmp_path, capsys) -> None:
    common = ["--num-envs", "8", "--device", "cpu", "--max-iterations", "1"]
    assert train.main([*common, "--run-dir", str(tmp_path / "quiet")]) == 0
    quiet = capsys.readouterr().out
    assert "it     1/1" in quiet and "return        —" in quiet  # no episode has ended yet: no "nan"
    for noise in ("Actor Model", "Resolved observation sets", "Storing git diff"):
        assert noise not in quiet
    assert train.main([*common, "--run-dir", str(tmp_path / "loud"), "--verbose"]) == 0
    assert "Actor Model" in capsys.readouterr().out


def test_an_env_count_the_memory_cannot_hold_is_one_line_naming_the_flag(tmp_path) -> None:
    def cap_address_space() -> None:  # the same on any machine: what does not fit 16 GB
        resource.setrlimit(resource.RLIMIT_AS, (16 * 2**30, 16 * 2**30))

    run = tmp_path / "run"
    result = subprocess.run(
        [sys.executable, "train.py", "--num-envs", str(10**9), "--device", "cpu", "--run-dir", str(run)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        preexec_fn=cap_address_space,
    )
    assert result.returncode == 2, result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("error: 1000000000 worlds do not fit the memory of cpu (Failed to allocate")
    assert last.endswith("lower --num-envs") and "Traceback" not in result.stderr
    assert not run.exists()


def test_video_while_training_records_world_0_every_interval(tmp_path) -> None:
    import imageio.v2 as imageio

    run = tmp_path / "run"
    argv = ["--num-envs", "4", "--device", "cpu", "--max-iterations", "3", "--run-dir", str(run)]
    assert train.main([*argv, "--video", "--video-interval", "2", "--video-length", "30"]) == 0
    # Iterations 0 and 2 start a recording; the first runs 30 of its 24 steps into iteration 1.
    videos = sorted(p.name for p in (run / "videos").iterdir())
    assert videos == ["iteration_0.mp4", "iteration_2.mp4"]
    for name, frames in (("iteration_0.mp4", 30), ("iteration_2.mp4", 24)):  # training ends at 3 × 24
        reader = imageio.get_reader(str(run / "videos" / name))
        images = list(reader.iter_data())  # not list(reader): it asks len(), inf for an mp4
        reader.close()
        assert len(images) == frames and images[0].shape == (480, 640, 3)
        assert len({image.tobytes() for image in images}) > 1  # the arm moves
    # Each recording is in tensorboard too, as an animated GIF at half size, at the iteration it started.
    import imageio.v3 as iio
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    log = EventAccumulator(str(run), size_guidance={"images": 0})
    log.Reload()
    assert sorted(log.Tags()["images"]) == ["videos/iteration_0", "videos/iteration_2"]
    gif = log.Images("videos/iteration_2")[0]
    assert gif.step == 2 and (gif.width, gif.height) == (320, 240)
    assert gif.encoded_image_string.startswith(b"GIF89a")
    gif_frames = iio.imread(gif.encoded_image_string, index=None, extension=".gif")
    assert gif_frames.shape[:3] == (24, 240, 320)  # every frame of the mp4
    with pytest.raises(ValueError, match="--video-interval sets up --video; add --video"):
        train.main([*argv, "--video-interval", "2"])


def test_the_cpu_path_runs_torch_on_one_thread_unless_omp_num_threads_says(monkeypatch) -> None:
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        monkeypatch.setenv("OMP_NUM_THREADS", "2")
        use_cpu_threads("cpu")
        assert torch.get_num_threads() == 2  # the user's choice stands
        monkeypatch.delenv("OMP_NUM_THREADS")
        use_cpu_threads("cuda:0")
        assert torch.get_num_threads() == 2  # the GPU path is not touched
        use_cpu_threads("cpu")
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_a_run_dir_that_is_a_file_is_refused_and_left_alone(tmp_path) -> None:
    taken = tmp_path / "notes.txt"
    taken.write_text("mine")
    with pytest.raises(ValueError, match="is a file; give a folder"):
        train.main(["--num-envs", "8", "--max-iterations", "1", "--device", "cpu", "--run-dir", str(taken)])
    assert taken.read_text() == "mine"


@pytest.mark.parametrize(("key", "value"), [("obs_dims", {"policy": 99, "critic": 99}), ("algo", "caps")])
def test_incompatible_checkpoint_is_refused(tmp_path, key: str, value: object) -> None:
    run = str(tmp_path / "run")
    assert train.main(["--num-envs", "8", "--device", "cpu", "--max-iterations", "1", "--run-dir", run]) == 0
    path = latest_checkpoint(run)
    checkpoint = load_checkpoint(path)
    trained_for = checkpoint["infos"][key]
    checkpoint["infos"][key] = value
    torch.save(checkpoint, path)
    with pytest.raises(ValueError) as error:
        train.main(["--device", "cpu", "--resume", path, "--max-iterations", "2"])
    assert str(error.value) == (
        f"checkpoint {path} is incompatible: its {key} is {value!r}, this run has {trained_for!r}"
    )


def test_a_killed_asap_run_keeps_its_history_and_resumes_as_itself(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    flags = [
        "--algo",
        "asap",
        "--seed",
        "43",
        "--num-envs",
        "8",
        "--lambda-s",
        "0.7",
        "--max-iterations",
        "8",
    ]
    proc = subprocess.Popen(
        [
            sys.executable,
            "train.py",
            *flags,
            "--save-interval",
            "1",
            "--device",
            "cpu",
            "--run-dir",
            str(run),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith("it ") and line.split()[1] == "3/8":
            proc.kill()  # SIGKILL: no handler runs, what is on disk is all that is left
            break
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL

    # The history is on disk up to the newest checkpoint (one more iteration if the kill came between the
    # history and the checkpoint of an iteration).
    newest = load_checkpoint(latest_checkpoint(str(run)))["iter"]
    metrics = read_json(str(run / "metrics.json"))
    done = len(metrics["history"])
    assert [h["iteration"] for h in metrics["history"]] == list(range(1, done + 1))
    assert newest >= 2 and newest <= done <= newest + 1
    assert metrics["finished"] is False
    started = read_json(str(run / "config.json"))

    assert train.main(["--resume", str(run)]) == 0  # no other flag: everything comes from the run
    header = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("task "))
    assert "algo asap, 8 envs" in header and "seed 43, 8 iterations" in header
    config = read_json(str(run / "config.json"))
    resumes = config.pop("resumes")
    assert config == {k: v for k, v in started.items() if k != "resumes"}  # the run's start, untouched
    assert config["train_cfg"]["algorithm"]["lambda_s"] == 0.7
    assert [(r["checkpoint"], r["iteration"]) for r in resumes] == [(f"model_{newest - 1}.pt", newest)]
    final = load_checkpoint(str(run / "model_7.pt"))
    assert final["iter"] == 8 and final["infos"]["algo"] == "asap"
    assert "predictor.weight" in final["actor_state_dict"]
    metrics = read_json(str(run / "metrics.json"))
    assert [h["iteration"] for h in metrics["history"]] == list(range(1, 9))
    assert metrics["finished"] is True and metrics["iterations_done"] == 8


def test_flags_that_contradict_the_run_are_refused_and_change_nothing(tmp_path) -> None:
    run = tmp_path / "run"
    flags = ["--algo", "asap", "--seed", "43", "--num-envs", "8", "--lambda-s", "0.7"]
    assert train.main([*flags, "--max-iterations", "1", "--device", "cpu", "--run-dir", str(run)]) == 0
    before = {f: (run / f).read_bytes() for f in os.listdir(run) if os.path.isfile(run / f)}
    resume = ["--resume", str(run), "--device", "cpu"]
    cases = [
        (["--algo", "caps"], f"--algo caps contradicts the run in {run}, which has asap; a resume keeps"),
        (["--seed", "42"], f"--seed 42 contradicts the run in {run}, which has 43;"),
        (["--num-envs", "16"], f"--num-envs 16 contradicts the run in {run}, which has 8;"),
        (["--task", "lift"], f"--task lift contradicts the run in {run}, which has reach;"),
        (["--lambda-s", "0.5"], f"--lambda-s 0.5 contradicts the run in {run}, which has 0.7;"),
        (["--lambda-t", "0.2"], f"--lambda-t 0.2 contradicts the run in {run}, which has 0.1;"),  # the task's
        (["--temporal-form", "paper"], "--temporal-form paper contradicts the run"),  # the class default
        (["--mini-batch-layout", "trajectories"], "--mini-batch-layout trajectories contradicts the run"),
        (["--run-dir", str(tmp_path / "other")], f"--run-dir {tmp_path / 'other'} contradicts --resume"),
    ]
    for args, message in cases:
        with pytest.raises(ValueError, match="^" + re.escape(message)) as error:
            train.main([*resume, "--max-iterations", "2", *args])
        assert "\n" not in str(error.value)
    with pytest.raises(
        ValueError, match=r"is complete \(1 of 1 iterations done\); give --max-iterations above 1"
    ):
        train.main(resume)
    with pytest.raises(ValueError, match=r"^--max-iterations 1 leaves nothing to do"):
        train.main([*resume, "--max-iterations", "1"])
    assert {f: (run / f).read_bytes() for f in os.listdir(run) if os.path.isfile(run / f)} == before

    # The run's own values may be repeated (benchmarks/seeds.py does), and the others may change.
    args = [*resume, *flags, "--run-dir", str(run), "--max-iterations", "2", "--save-interval", "5"]
    assert train.main(args) == 0
    assert load_checkpoint(latest_checkpoint(str(run)))["iter"] == 2
    assert read_json(str(run / "config.json"))["resumes"][-1]["save_interval"] == 5


def test_torn_checkpoints_are_named_and_a_run_folder_resumes_from_the_newest_that_loads(
    tmp_path, capsys
) -> None:
    run = tmp_path / "run"
    common = ["--num-envs", "8", "--device", "cpu"]
    assert train.main([*common, "--max-iterations", "3", "--save-interval", "1", "--run-dir", str(run)]) == 0
    torn = run / "model_2.pt"
    torn.write_bytes(torn.read_bytes()[:1000])
    garbage = run / "model_9.pt"
    garbage.write_bytes(b"not a checkpoint")
    good = run / "model_1.pt"
    for path in (torn, garbage):
        with pytest.raises(ValueError) as error:
            train.main([*common, "--resume", str(path), "--max-iterations", "4"])
        message = str(error.value)
        assert message.startswith(f"checkpoint {path} could not be loaded (") and "\n" not in message
        assert message.endswith(f"; the newest checkpoint there that loads is {good}")
    with pytest.raises(ValueError, match=f"^checkpoint {re.escape(str(torn))} could not be loaded"):
        load_policy(str(torn), device="cpu")  # play and evaluation load the same way

    capsys.readouterr()
    assert train.main([*common, "--resume", str(run), "--max-iterations", "4"]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning:")]
    assert [line.split(",")[0] for line in warnings] == [
        f"warning: skipping {garbage}",
        f"warning: skipping {torn}",
    ]
    assert load_checkpoint(str(run / "model_3.pt"))["iter"] == 4
    # The files the resume skipped are kept, out of the way of the new branch's.
    (aside,) = run.glob("superseded_*")
    assert sorted(p.name for p in aside.iterdir()) == ["model_2.pt", "model_9.pt"]
    assert not (run / "model_9.pt").exists()
    resumed = read_json(str(run / "config.json"))["resumes"][-1]
    assert resumed["checkpoint"] == good.name and len(resumed["skipped"]) == 2
    # Iteration 3 of the lost part is trained again, not listed twice.
    assert [h["iteration"] for h in read_json(str(run / "metrics.json"))["history"]] == [1, 2, 3, 4]


def test_a_world_whose_state_turns_nan_is_reset_counted_and_training_goes_on(
    tmp_path, monkeypatch, capsys
) -> None:
    world, at_step = 3, 30  # in the second iteration (24 steps per rollout)
    seen: dict[str, object] = {}
    step = Env.step

    def step_with_nan(self: Env, actions: torch.Tensor):
        inject = self.common_step_counter == at_step
        if inject:
            self.sim.qvel[world] = torch.nan
        result = step(self, actions)
        if inject:
            seen["done"] = bool(result[2][world])
            seen["episode_length"] = int(self.episode_length_buf[world])
            seen["state_finite"] = bool(
                torch.isfinite(self.sim.qpos).all() and torch.isfinite(self.sim.qvel).all()
            )
        return result

    monkeypatch.setattr(Env, "step", step_with_nan)
    run = tmp_path / "run"
    assert (
        train.main(["--num-envs", "8", "--device", "cpu", "--max-iterations", "3", "--run-dir", str(run)])
        == 0
    )
    assert seen == {"done": True, "episode_length": 0, "state_finite": True}
    history = read_json(str(run / "metrics.json"))["history"]
    assert [h.get("Sim/non_finite_resets") for h in history] == [None, 1, None]  # a fault only when one
    assert all(math.isfinite(v) for h in history for k, v in h.items() if k.startswith("loss/"))
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("it ")]
    assert [line.endswith("  faults: non_finite_resets 1") for line in lines] == [False, True, False]


def test_the_same_seed_gives_the_same_losses_on_the_cpu(tmp_path) -> None:
    def losses(name: str, seed: str) -> list[dict[str, float]]:
        run = tmp_path / name
        args = [
            "--algo",
            "asap",
            "--num-envs",
            "8",
            "--device",
            "cpu",
            "--max-iterations",
            "3",
            "--seed",
            seed,
        ]
        assert train.main([*args, "--run-dir", str(run)]) == 0
        history = read_json(str(run / "metrics.json"))["history"]
        return [{k: v for k, v in h.items() if k.startswith("loss/")} for h in history]

    first = losses("first", "7")
    assert len(first) == 3 and first == losses("again", "7")
    assert losses("other", "8") != first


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
    """256 worlds, 80 iterations (about 80 s on one core): the full-episode return climbs (by 0.66 here)."""
    run = str(tmp_path / "run")
    assert (
        train.main(["--num-envs", "256", "--device", "cpu", "--max-iterations", "80", "--run-dir", run]) == 0
    )
    with open(os.path.join(run, "metrics.json")) as f:
        history = json.load(f)["history"]
    # Episodes start at random lengths, so the return means only full episodes once the lengths reach 360.
    full = [h for h in history if h["mean_episode_length"] >= 359.0]
    assert len(full) > 40
    assert full[-1]["mean_return"] > full[0]["mean_return"] + 0.5, (full[0], full[-1])


def test_a_terrain_task_records_its_mean_terrain_level_per_iteration(tmp_path) -> None:
    run = tmp_path / "anymal"
    args = ["--task", "anymal_rough", "--num-envs", "8", "--device", "cpu", "--max-iterations", "2"]
    assert train.main([*args, "--run-dir", str(run)]) == 0
    history = read_json(str(run / "metrics.json"))["history"]
    levels = [h["Curriculum/terrain_levels"] for h in history]
    # The last iteration's value is the mean of the levels its checkpoint saved; training starts them in
    # [0, 5] and 48 steps move an env one level at most.
    saved = load_checkpoint(str(run / "model_1.pt"))["infos"]["env"]["terrain_levels"].float().mean()
    assert levels[-1] == pytest.approx(float(saved))
    assert all(0.0 <= level <= 6.0 for level in levels)


def test_a_trajectory_mini_batch_run_trains_and_resumes_as_itself(tmp_path) -> None:
    run = str(tmp_path / "run")
    common = ["--algo", "asap", "--num-envs", "8", "--device", "cpu"]
    args = [*common, "--mini-batch-layout", "trajectories", "--max-iterations", "1", "--run-dir", run]
    runner = train.train(train.parse_args(args))
    assert runner.alg.mini_batch_layout == "trajectories"
    assert read_json(os.path.join(run, "config.json"))["algorithm"]["mini_batch_layout"] == "trajectories"
    last = runner.logger.history[-1]
    assert last["loss/asap_L_T"] > 0 and all(
        math.isfinite(v) for k, v in last.items() if k.startswith("loss/")
    )
    resumed = train.train(train.parse_args(["--resume", run, "--device", "cpu", "--max-iterations", "2"]))
    assert resumed.alg.mini_batch_layout == "trajectories" and resumed.iterations_done == 2


def test_capture_update_flag_reaches_the_algorithm_and_a_resume_may_switch_it(tmp_path, monkeypatch) -> None:
    from asap_robotics.rl.smooth_ppo import SmoothPPO

    built: list[bool] = []
    init = SmoothPPO.__init__

    def recording_init(self, *args, **kwargs) -> None:
        init(self, *args, **kwargs)
        built.append(self.capture_update)

    monkeypatch.setattr(SmoothPPO, "__init__", recording_init)
    run = tmp_path / "run"
    common = ["--num-envs", "8", "--device", "cpu"]
    assert train.main([*common, "--max-iterations", "1", "--capture-update", "--run-dir", str(run)]) == 0
    assert train.main([*common, "--resume", str(run), "--max-iterations", "2", "--no-capture-update"]) == 0
    assert train.main([*common, "--resume", str(run), "--max-iterations", "3"]) == 0  # keeps the last one
    assert built == [True, False, False]  # on the CPU the default would be False: the flag decided
    config = read_json(str(run / "config.json"))
    assert config["capture_update"] is True
    assert [r["capture_update"] for r in config["resumes"]] == [False, False]


def test_compile_terms_flag_reaches_the_algorithm_and_is_recorded(tmp_path, monkeypatch) -> None:
    from asap_robotics.rl.asap import ASAP

    built: list[tuple[bool, bool, str]] = []
    init = ASAP.__init__

    def recording_init(self, *args, **kwargs) -> None:
        init(self, *args, **kwargs)
        built.append((self.compile_smoothness, self.capture_update, self._asap_losses.runs_as))

    monkeypatch.setattr(ASAP, "__init__", recording_init)
    run = tmp_path / "run"
    common = ["--algo", "asap", "--num-envs", "8", "--device", "cpu"]
    flags = ["--max-iterations", "1", "--compile-terms", "--capture-update", "--run-dir", str(run)]
    assert train.main([*common, *flags]) == 0
    assert train.main([*common, "--resume", str(run), "--max-iterations", "2", "--no-compile-terms"]) == 0
    # compiled inside the captured step, then eager terms (the CPU default); the update trained both times
    assert built == [(True, True, "torch_compile"), (False, True, "eager")]
    config = read_json(str(run / "config.json"))
    assert config["compile_terms"] is True and config["resumes"][0]["compile_terms"] is False
    assert read_json(str(run / "metrics.json"))["iterations_done"] == 2
