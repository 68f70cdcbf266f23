"""Sim-to-sim of the released policies: does ASAP's smoothness survive C MuJoCo and an action delay?

    python benchmarks/sim2sim.py --out results/sim2sim             # every task, PPO and ASAP, 0/10/20 ms
    python benchmarks/sim2sim.py --tasks reach --episodes 3 --out runs/sim2sim_try

For each released run of each task (``results/<task>/<algo>_s42``):
exports it (``play.py --export``) under ``--export-root`` unless a fresh export is there, then runs
``--episodes`` episodes of ``play.py --sim2sim`` at every latency: the exported ONNX policy's mean action
on C MuJoCo, the task's observation noise on, episode k of every run and latency starting from the same
draw. Writes ``sim2sim.json`` (every episode's re, sm, torque rate, jerk, high-frequency share, the task's
tracking errors, one list per figure; means and stds over the episodes) and ``table.md`` into ``--out``,
beside:

- each run's re and sm in its training env on MuJoCo-Warp (mean action, from the task's ``compare.json``,
  the paper's evaluation: start-up randomization and pushes on there, off here);
- the engines' difference on one step: the ASAP policy run 50 steps in the training env (MuJoCo-Warp,
  randomization and pushes off, noise off), then the same state and the same actuator targets stepped
  once more by MuJoCo-Warp and by C MuJoCo: the largest |Δqpos| and |Δqvel| after one control step, and
  after 25 more with the same targets, open loop.

``--videos`` also renders one short clip per task (ASAP, latency 0) from the C MuJoCo run into
``<out>/videos/``.
"""

from __future__ import annotations

import datetime
import glob
import math
import os
import platform
import sys
import time
from typing import Any

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import warp as wp  # noqa: E402

import play  # noqa: E402
import tasks  # noqa: E402
from asap_robotics import cli  # noqa: E402
from asap_robotics.compare import label  # noqa: E402
from asap_robotics.evaluate import file_sha256  # noqa: E402
from asap_robotics.files import read_json, write_json  # noqa: E402
from asap_robotics.metrics import smoothness  # noqa: E402
from asap_robotics.rl.config import ALGORITHMS  # noqa: E402
from asap_robotics.rl.runner import latest_checkpoint  # noqa: E402
from asap_robotics.run_folder import read_config  # noqa: E402
from asap_robotics.sim2sim.deploy import build_model  # noqa: E402
from asap_robotics.sim2sim.loop import (  # noqa: E402
    DEFAULT_CUTOFF_HZ,
    OnnxPolicy,
    Sim2Sim,
    mean_std,
    open_exported,
    run_episodes,
)
from asap_robotics.sim2sim.mirror import mirror_world  # noqa: E402
from asap_robotics.sim2sim.spec import SPEC_NAME  # noqa: E402

VIDEO_STEPS = {"reach": 150, "lift": 250, "repose": 150, "anymal_rough": 150}
"""3-5 s of each task's control steps."""
VIDEO_QUALITY = "4"
"""H.264 at a constant rate factor of 30: clips of tens of kB, enough to check the motion by eye."""
ENGINE_WARMUP_STEPS, ENGINE_HORIZON = 50, 25
CLOSED_LOOP_STARTS = 5


def released_runs(task: str) -> dict[str, str]:
    """algo -> the released run folder of seed 42 (every algo released for the task)."""
    folder = os.path.join(ROOT, "results", task)
    runs = {}
    for run in sorted(glob.glob(os.path.join(folder, "*_s42"))):
        if glob.glob(os.path.join(run, "model_*.pt")):
            runs[read_config(run, "sim2sim")["algo"]] = run
    if not runs:
        raise FileNotFoundError(f"no released run of {task} (a *_s42 folder with a checkpoint) in {folder}")
    return dict(sorted(runs.items(), key=lambda item: ALGORITHMS.index(item[0])))


def ensure_export(run: str, folder: str) -> None:
    """Export ``run`` into ``folder`` unless an export of its checkpoint is there already."""
    spec = os.path.join(folder, SPEC_NAME)
    checkpoint = latest_checkpoint(run)
    if os.path.isfile(spec) and read_json(spec).get("source", {}).get("sha256") == file_sha256(checkpoint):
        return
    play.main([run, "--export", "--export-dir", folder, "--device", "cpu"])


def columns(episodes: list[dict[str, Any]]) -> dict[str, list[Any]]:
    """Per-episode figures as one list per figure, floats to 6 significant digits (the file stays small;
    the means and stds beside them are computed from the full values)."""
    return {
        key: [float(f"{e[key]:.6g}") if isinstance(e[key], float) else e[key] for e in episodes]
        for key in episodes[0]
    }


def warp_reference(task: str, algo: str) -> dict[str, Any] | None:
    """re and sm of the seed-42 run with mean actions in its training env (MuJoCo-Warp), from compare.json."""
    path = os.path.join(ROOT, "results", task, "compare.json")
    if not os.path.isfile(path):
        return None
    report = read_json(path)
    for run in report["runs"]:
        if run["method"] == algo and run["seed"] == 42:
            summary = run["summary"]["deterministic"]
            return {
                "source": os.path.relpath(path, ROOT),
                "episodes": report["num_episodes"],
                "re": summary["re"],
                "sm": summary["sm"],
            }
    return None


def nominal(cfg: Any) -> None:
    """The training env of the nominal model: no start-up randomization, no pushes."""
    cfg.events = {name: e for name, e in cfg.events.items() if e.mode == "reset"}


def closed_loop_difference(task: str, onnx_path: str, starts: int = CLOSED_LOOP_STARTS) -> dict[str, Any]:
    """From ``starts`` episode starts of the training env (one per world), the same policy and command, noise
    off, closed loop on both engines, until the command is redrawn (the two draw it from different
    generators) or the episode ends: where the actions part, and each episode's sm and re on both."""
    env = tasks.make_env(
        task, num_envs=starts, device="cpu", seed=11, observation_noise=False, configure=nominal
    )
    (command,) = env.commands.values()
    redrawn_after = command.cfg.resampling_time_range[0] / env.step_dt
    horizon = int(min(env.max_episode_length, redrawn_after if math.isfinite(redrawn_after) else math.inf))
    policy = OnnxPolicy(onnx_path)
    sim = Sim2Sim(task, policy, observation_noise=False)
    on_c_mujoco = []
    for world in range(starts):

        def start(deploy: Any, d: mujoco.MjData, world: int = world) -> None:
            mirror_world(env, world, deploy, d)  # the env's reset state, before it steps

        on_c_mujoco.append(sim.episode(0, horizon, on_start=start))
    actions: list[list[np.ndarray]] = [[] for _ in range(starts)]
    rewards: list[list[float]] = [[] for _ in range(starts)]
    running = np.ones(starts, dtype=bool)
    for _ in range(horizon):
        batch = np.stack([policy(obs.numpy().astype(np.float64)) for obs in env.obs["policy"]])
        _, reward, done, _ = env.step(torch.as_tensor(batch, dtype=torch.float32))
        for world in np.flatnonzero(running).tolist():
            actions[world].append(batch[world])
            rewards[world].append(float(reward[world]))
        running &= ~done.numpy()
    episodes: list[dict[str, Any]] = []
    for world, c_episode in enumerate(on_c_mujoco):
        steps = min(len(actions[world]), c_episode.length)
        warp = np.array(actions[world][:steps])
        apart = np.abs(warp - c_episode.actions[:steps]).max(axis=1)
        parted = int(np.argmax(apart > 1e-3)) if (apart > 1e-3).any() else None
        episodes.append(
            {
                "steps": steps,
                "first_step_actions_differ_by_1e-3": parted,
                "max_abs_action_difference": float(apart.max()),
                "sm": {"mujoco_warp": smoothness(warp), "c_mujoco": smoothness(c_episode.actions[:steps])},
                "re": {
                    "mujoco_warp": float(np.sum(rewards[world][:steps])),
                    "c_mujoco": float(np.sum(c_episode.rewards[:steps])),
                },
            }
        )
    return {
        "starts": starts,
        "episodes": episodes,
        "sm": {k: mean_std([e["sm"][k] for e in episodes]) for k in ("mujoco_warp", "c_mujoco")},
        "re": {k: mean_std([e["re"][k] for e in episodes]) for k in ("mujoco_warp", "c_mujoco")},
    }


def engine_difference(task: str, onnx_path: str) -> dict[str, Any]:
    """One control step of the same state and targets on MuJoCo-Warp (float32) and C MuJoCo (float64)."""
    env = tasks.make_env(task, num_envs=1, device="cpu", seed=7, observation_noise=False, configure=nominal)
    policy = OnnxPolicy(onnx_path)
    for _ in range(ENGINE_WARMUP_STEPS):
        action = policy(env.obs["policy"][0].numpy().astype(np.float64))
        env.step(torch.as_tensor(action, dtype=torch.float32)[None])
    model, _ = build_model(tasks.get(task).env_config(play=False))
    d = mujoco.MjData(model)
    warmstart = wp.to_torch(env.sim.wp_data.qacc_warmstart)
    d.qpos[:], d.qvel[:] = env.sim.qpos[0].numpy(), env.sim.qvel[0].numpy()
    d.ctrl[:], d.qacc_warmstart[:] = env.sim.ctrl[0].numpy(), warmstart[0].numpy()
    mujoco.mj_forward(model, d)
    contacts = int(d.ncon)
    before = d.qpos.copy()
    rows = []
    for step in range(1 + ENGINE_HORIZON):
        env.sim.step()  # decimation physics steps and the kinematics, as in the env step; the same ctrl
        for _ in range(env.cfg.sim.decimation):
            mujoco.mj_step(model, d)
        if step in (0, ENGINE_HORIZON):
            qpos_w, qvel_w = (
                env.sim.qpos[0].numpy().astype(np.float64),
                env.sim.qvel[0].numpy().astype(np.float64),
            )
            joints = env.robot.qpos_ids.numpy()
            rows.append(
                {
                    "control_steps": step + 1,
                    "max_abs_joint_qpos_rad": float(np.abs(qpos_w[joints] - d.qpos[joints]).max()),
                    "max_abs_qpos": float(np.abs(qpos_w - d.qpos).max()),
                    "max_abs_qvel": float(np.abs(qvel_w - d.qvel).max()),
                    "max_abs_qpos_motion": float(np.abs(d.qpos - before).max()),
                }
            )
    return {
        "state": f"after {ENGINE_WARMUP_STEPS} steps of the ASAP policy in the training env (randomization, "
        "pushes and noise off); then the same actuator targets held, open loop",
        "contacts": contacts,
        "steps": rows,
        "closed_loop": closed_loop_difference(task, onnx_path),
    }


def fmt(stats: dict[str, float], digits: int) -> str:
    mean, std = stats["mean"], stats["std"]
    if not math.isfinite(mean):
        return "—"
    return f"{mean:.{digits}f} ({std:.{digits}f})" if math.isfinite(std) else f"{mean:.{digits}f}"


def change(base: float, other: float) -> str:
    return "—" if not base else f"{100.0 * (other - base) / abs(base):+.0f} %"


COLUMNS = (
    ("re", "re", 3),
    ("sm", "sm", 3),
    ("torque_rate", "torque rate (N·m/s)", 0),
    ("jerk", "jerk (rad/s³)", 0),
    ("hf_share", "HF share", 4),
)


PROTOCOL = (
    "{episodes} episodes per cell (mean (std) over the episodes): the exported ONNX policy's mean action, "
    "one world at the task's control rate, the task's observation noise on, the nominal model (no start-up "
    "randomization, no pushes). Latency: every action reaches the actuators that much simulated time late. "
    "Torque rate and jerk: mean |dτ/dt| and |d³q/dt³| over the physics steps and the continuously driven "
    "joints (lift: the arm, not the gripper). HF share: the share of action power above {cutoff:g} Hz. "
    "Falls: episodes ended by a termination (ANYmal: base contact; lift: cube dropped; repose: cube lost or "
    "50 goals). MuJoCo-Warp re / sm: the same run in its training env (mean action, randomization and "
    "pushes on), from the task's compare.json."
)
TASK_METRICS = {
    "vel_xy_error": "xy velocity error (m/s)",
    "vel_yaw_error": "yaw rate error (rad/s)",
    "orientation_error": "orientation error (rad)",
    "goals_reached": "goals reached",
}


def task_table(block: dict[str, Any]) -> list[str]:
    """The rows of one task: every run at every latency."""
    first = next(iter(block["runs"].values()))["latencies"]
    extra = [k for k in TASK_METRICS if k in next(iter(first.values()))["summary"]]
    header = [
        "method",
        "latency (ms)",
        *(label for _, label, _ in COLUMNS),
        "falls",
        *(TASK_METRICS[k] for k in extra),
    ]
    lines = ["| " + " | ".join([*header, "MuJoCo-Warp re / sm"]) + " |", "|---|" + "---:|" * len(header)]
    for algo, run in block["runs"].items():
        warp = run["mujoco_warp"]
        reference = f"{warp['re']['mean']:.3f} / {warp['sm']['mean']:.3f}" if warp else "—"
        for k, (latency, cell) in enumerate(run["latencies"].items()):
            s, n = cell["summary"], cell["num_episodes"]
            cells = [label(algo), latency, *(fmt(s[key], digits) for key, _, digits in COLUMNS)]
            cells += [f"{round(s['terminated_share']['mean'] * n)}/{n}", *(fmt(s[key], 3) for key in extra)]
            lines.append("| " + " | ".join([*cells, reference if k == 0 else ""]) + " |")
    return lines


def change_table(runs: dict[str, Any]) -> list[str]:
    """PPO -> ASAP at each latency, in % of PPO's value."""
    keys = ("sm", "torque_rate", "jerk", "hf_share", "re")
    lines = [
        "| latency (ms) | Δsm | Δtorque rate | Δjerk | ΔHF share | Δre |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for latency, cell in runs["ppo"]["latencies"].items():
        ppo, asap = cell["summary"], runs["asap"]["latencies"][latency]["summary"]
        lines.append(
            f"| {latency} | " + " | ".join(change(ppo[k]["mean"], asap[k]["mean"]) for k in keys) + " |"
        )
    return lines


def engine_sentence(engine: dict[str, Any]) -> str:
    first, last, loop = engine["steps"][0], engine["steps"][-1], engine["closed_loop"]
    contacts = engine["contacts"]
    together = [
        e["steps"]
        if e["first_step_actions_differ_by_1e-3"] is None
        else e["first_step_actions_differ_by_1e-3"]
        for e in loop["episodes"]
    ]
    lengths = sorted({e["steps"] for e in loop["episodes"]})
    return (
        f"Engines (MuJoCo-Warp, float32, against C MuJoCo, float64), the same state ({contacts} "
        f"contact{'s' if contacts != 1 else ''}) and the same targets: after one control step max |Δq| "
        f"{first['max_abs_joint_qpos_rad']:.1e} rad on the robot's joints, {first['max_abs_qpos']:.1e} over "
        f"all of qpos, max |Δq̇| {first['max_abs_qvel']:.1e} (the step moved qpos by up to "
        f"{first['max_abs_qpos_motion']:.1e}); after {last['control_steps']} steps of the same targets "
        f"{last['max_abs_qpos']:.1e} and {last['max_abs_qvel']:.1e}. Closed loop from {loop['starts']} "
        f"starts (noise off, the same command, {'/'.join(map(str, lengths))} steps): the actions stay within "
        f"1e-3 of each other for {', '.join(map(str, together))} steps; "
        f"sm {fmt(loop['sm']['mujoco_warp'], 3)} on MuJoCo-Warp, "
        f"{fmt(loop['sm']['c_mujoco'], 3)} on C MuJoCo; re {fmt(loop['re']['mujoco_warp'], 3)} and "
        f"{fmt(loop['re']['c_mujoco'], 3)}."
    )


def markdown(result: dict[str, Any]) -> str:
    lines = [
        "# Sim-to-sim: the released policies on C MuJoCo",
        "",
        PROTOCOL.format(episodes=result["episodes"], cutoff=result["cutoff_hz"]),
        "",
    ]
    for task, block in result["tasks"].items():
        lines += [f"## {task}", "", f"`{block['command']}`, {block['date']}.", "", *task_table(block), ""]
        if "ppo" in block["runs"] and "asap" in block["runs"]:
            lines += ["PPO → ASAP, per latency:", "", *change_table(block["runs"]), ""]
        lines += [engine_sentence(block["engine_difference"]), ""]
    return "\n".join(lines)


def kept_tasks(path: str, args: Any) -> dict[str, Any]:
    """The tasks of an earlier ``sim2sim.json`` at ``path`` that this call does not run again, if it ran
    with the same episodes, latencies, cutoff and seed (a rerun of one task keeps the others' rows)."""
    if not os.path.isfile(path):
        return {}
    earlier = read_json(path)
    same = {
        "episodes": args.episodes,
        "latencies_ms": args.latencies,
        "cutoff_hz": args.cutoff_hz,
        "seed": args.seed,
    }
    if any(earlier.get(key) != value for key, value in same.items()):
        print(f"{path} ran with other settings; its tasks are not kept", flush=True)
        return {}
    legacy = {key: earlier[key] for key in ("command", "date", "machine") if key in earlier}
    return {
        task: {**legacy, **block}  # files from before the per-task command name it once for all tasks
        for task, block in earlier.get("tasks", {}).items()
        if task not in args.tasks
    }


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(prog="benchmarks/sim2sim.py", description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=list(tasks.NAMES), metavar="TASK", help="default: all four")
    p.add_argument("--latencies", nargs="+", type=float, default=[0.0, 10.0, 20.0], metavar="MS")
    p.add_argument("--episodes", type=int, default=10, help="episodes per run and latency (default 10)")
    p.add_argument("--cutoff-hz", type=float, default=DEFAULT_CUTOFF_HZ, help="of the high-frequency share")
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes' starts, commands and noise")
    p.add_argument("--export-root", default=os.path.join(ROOT, "runs", "sim2sim", "exports"))
    p.add_argument("--out", required=True, help="folder for sim2sim.json and table.md")
    p.add_argument("--videos", action="store_true", help="also one clip per task (ASAP, latency 0)")
    p.add_argument(
        "--table-only",
        action="store_true",
        help="rewrite table.md from the sim2sim.json in --out, run nothing",
    )
    args = p.parse_args(argv)
    if args.table_only:
        with open(os.path.join(args.out, "table.md"), "w") as f:
            f.write(markdown(read_json(os.path.join(args.out, "sim2sim.json"))))
        print(f"wrote {args.out}/table.md from its sim2sim.json")
        return 0
    for task in args.tasks:
        tasks.check(task)
    paper_order = [spec.name for spec in tasks.in_paper_order()]
    for latency in args.latencies:
        if not (math.isfinite(latency) and latency >= 0.0):
            raise ValueError(f"--latencies must be finite numbers ≥ 0 (ms), got {latency}")
    cli.check_positive("--episodes", args.episodes)
    command = "python benchmarks/sim2sim.py " + " ".join(argv if argv is not None else sys.argv[1:])
    result: dict[str, Any] = {
        "episodes": args.episodes,
        "latencies_ms": args.latencies,
        "cutoff_hz": args.cutoff_hz,
        "seed": args.seed,
        "observation_noise": True,
        "tasks": kept_tasks(os.path.join(args.out, "sim2sim.json"), args),
    }
    for task in args.tasks:
        block: dict[str, Any] = {
            "command": command,
            "date": datetime.date.today().isoformat(),
            "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores; MuJoCo {mujoco.__version__}",
            "runs": {},
        }
        for algo, run in released_runs(task).items():
            folder = os.path.join(args.export_root, task, algo)
            ensure_export(run, folder)
            checkpoint = os.path.abspath(latest_checkpoint(run))
            entry: dict[str, Any] = {
                "run": os.path.relpath(run, ROOT),
                "checkpoint_sha256": file_sha256(checkpoint),
                "mujoco_warp": warp_reference(task, algo),
                "latencies": {},
            }
            for latency in args.latencies:
                start = time.time()
                sim = open_exported(folder, checkpoint, task, latency, True, args.seed)
                report = run_episodes(sim, args.episodes, args.cutoff_hz)
                report.pop("task")
                report["episodes"] = columns(report["episodes"])
                entry["latencies"][f"{latency:g}"] = report
                summary = report["summary"]
                figures = " ".join(f"{key} {summary[key]['mean']:.4g}" for key, _, _ in COLUMNS)
                print(f"{task} {algo} {latency:g} ms: {figures} ({time.time() - start:.0f} s)", flush=True)
            block["runs"][algo] = entry
        engine_policy = os.path.join(args.export_root, task, "asap" if "asap" in block["runs"] else algo)
        block["engine_difference"] = engine_difference(task, os.path.join(engine_policy, "policy.onnx"))
        result["tasks"][task] = block
        result["tasks"] = {name: result["tasks"][name] for name in paper_order if name in result["tasks"]}
        write_json(os.path.join(args.out, "sim2sim.json"), result)
        if args.videos:
            video = os.path.join(args.out, "videos", f"{task}.mp4")
            run = released_runs(task).get("asap", next(iter(released_runs(task).values())))
            play.main(
                [
                    run,
                    "--sim2sim",
                    "--export-dir",
                    engine_policy,
                    "--video",
                    video,
                    "--episodes",
                    "1",
                    "--steps",
                    str(VIDEO_STEPS.get(task, 150)),
                    "--width",
                    "320",
                    "--height",
                    "240",
                    "--video-quality",
                    VIDEO_QUALITY,
                ]
            )
    with open(os.path.join(args.out, "table.md"), "w") as f:
        f.write(markdown(result))
    print(f"wrote {args.out}/sim2sim.json and table.md")
    return 0


if __name__ == "__main__":
    cli.run(main)
