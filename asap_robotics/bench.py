"""Throughput benchmark: ``python -m asap_robotics.bench [--tasks reach] [--num-envs 4096 reach=1024,8192]``.

For each task and world count (by default the task's reference count, ``tasks.get(task).num_envs``) it
measures, on one device:

(a) raw physics: ``decimation`` MuJoCo-Warp steps of the task's model, recorded as one graph — the limit,
    replayed from the states the env step leaves under random actions (the solver's iterations depend on
    the state) and, for reference, back to back from rest;
(b) the full env step (physics × decimation + actions, observations, rewards, terminations, resets),
    eagerly and, with ``--step-graph``, recorded as one CUDA graph; ``--compile-step`` runs the step's
    torch part through ``torch.compile`` (either mode is first checked against the eager step, unless
    ``--no-step-check``);
(c) policy inference: one rollout ``act`` (actor + critic + sampling) and the deterministic actor alone;
(d) one update per iteration (the task's epochs and mini-batches) on a real rollout: rsl-rl's PPO as it
    ships, and PPO and ASAP in the loop users train with (SmoothPPO's), each eagerly (mini-batch by
    mini-batch) and captured (every mini-batch step one CUDA-graph replay; on the CPU the same step run
    eagerly), after a check that the captured update computes the eager one's losses, parameters and
    learning rate (``captured_vs_eager``); PPO and ASAP captured also with whole-trajectory mini-batches
    (``mini_batch_layout="trajectories"``, ASAP's checked against its eager loop too); with
    ``--compiled-terms`` (CUDA) also ASAP with its terms compiled, in the eager loop instead of graphed and
    inside the captured step;
(e) training throughput: env steps/s of ``Runner.learn`` itself (tensorboard writer, checkpoints, the
    per-iteration log) for PPO and ASAP on the defaults (captured update on CUDA), in the eager loop and
    with whole-trajectory mini-batches,
    timed from one iteration's log to the next after warm-up iterations, beside the collection-only rate
    (rollouts with the logger's bookkeeping, no update).

On CUDA it also counts the host synchronizations torch reports during an eager env step, a rollout step
and one update of each path, splits the GPU time of an eager step into Warp (physics) and torch kernels,
and, after all rows, checks that a failed capture of an update step leaves CUDA usable.

The timers are :mod:`asap_robotics.timing`'s and the checks :mod:`asap_robotics.equivalence`'s (which the
suite also runs: ``tests/test_captured_update.py`` on the CPU, ``tests/test_on_gpu.py`` on CUDA); this
module is the command: the variants it times, one row per task and world count, and its tables.

It prints two tables (the measurements; training throughput beside published reference points) and writes
JSON. Throughputs count env steps (one env step = ``decimation`` physics steps of one world); ``env/raw`` is
the full env step's throughput over the raw physics' on the env's states, ``env/raw at rest`` over the raw
physics' at rest.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections.abc import Callable
from typing import Any

import torch
from torch.utils.tensorboard import SummaryWriter

import tasks
from asap_robotics import cli
from asap_robotics.env import Env
from asap_robotics.equivalence import (
    asap_terms_difference,
    failed_capture_check,
    step_difference,
    update_difference,
)
from asap_robotics.files import write_json
from asap_robotics.rl.config import train_cfg
from asap_robotics.rl.runner import Runner
from asap_robotics.sim import resolve_device
from asap_robotics.timing import (
    collection_seconds,
    device_name,
    fill_rollout,
    gpu_time_split,
    host_syncs,
    inference_ms,
    raw_physics_on_env_states_seconds,
    raw_physics_seconds,
    record_raw_physics,
    rollout_step,
    timed,
    training_throughput,
    update_seconds,
)

UPDATE_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    # name -> (train.py's --algo, algorithm config overrides)
    "ppo": ("ppo", {"class_name": "rsl_rl.algorithms:PPO"}),  # PPO as rsl-rl ships it
    # SmoothPPO's loop, which every --algo trains in: mini-batch by mini-batch (on CUDA ASAP's terms
    # from their own graphs) ...
    "ppo_eager": ("ppo", {"capture_update": False}),
    "asap_eager": ("asap", {"capture_update": False}),
    # ... and captured, the default on CUDA (on the CPU the same step, eagerly)
    "ppo_captured": ("ppo", {"capture_update": True}),
    "asap_captured": ("asap", {"capture_update": True}),
    # ... and with whole-trajectory mini-batches, where s_{t-1} and s_{t-2} are rows of the s_t pass
    "asap_eager_trajectories": ("asap", {"capture_update": False, "mini_batch_layout": "trajectories"}),
    "ppo_captured_trajectories": ("ppo", {"capture_update": True, "mini_batch_layout": "trajectories"}),
    "asap_captured_trajectories": ("asap", {"capture_update": True, "mini_batch_layout": "trajectories"}),
}

COMPILED_TERMS_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    # ASAP's eager loop with its terms compiled instead of graphed (what the graphs replaced), after a
    # check of both regions against each other (asap_graphs_difference) ...
    "asap_compiled_terms": ("asap", {"capture_update": False, "graph_smoothness": False}),
    # ... and the captured step with the terms compiled inside it: a few fused kernels instead of ~70
    "asap_captured_compiled_terms": ("asap", {"capture_update": True, "compile_smoothness": True}),
    "asap_captured_compiled_terms_trajectories": (
        "asap",
        {"capture_update": True, "compile_smoothness": True, "mini_batch_layout": "trajectories"},
    ),
}

TRAIN_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    # name -> (--algo, overrides): the defaults users train with, and the eager loop beside them
    "ppo": ("ppo", {}),
    "asap": ("asap", {}),
    "ppo_eager": ("ppo", {"capture_update": False}),
    "asap_eager": ("asap", {"capture_update": False}),
    "ppo_trajectories": ("ppo", {"mini_batch_layout": "trajectories"}),
    "asap_trajectories": ("asap", {"mini_batch_layout": "trajectories"}),
}


def update_variants(device: str, compiled_terms: bool = False) -> dict[str, tuple[str, dict[str, Any]]]:
    """:data:`UPDATE_VARIANTS`, plus on CUDA with ``compiled_terms`` :data:`COMPILED_TERMS_VARIANTS`."""
    if compiled_terms and device.startswith("cuda"):
        return {**UPDATE_VARIANTS, **COMPILED_TERMS_VARIANTS}
    return dict(UPDATE_VARIANTS)


def update_variant_cfg(task: str, variant: tuple[str, dict[str, Any]]) -> dict[str, Any]:
    """The runner config of ``task`` for one ``(algo, overrides)`` of :data:`UPDATE_VARIANTS`."""
    algo, overrides = variant
    cfg = train_cfg(tasks.get(task).agent_config(), algo, overrides)
    cfg["task"] = task
    return cfg


def bench_task(
    task: str,
    num_envs: int,
    device: str,
    repeats: int,
    step_graph: bool = False,
    compile_step: bool = False,
    train_iterations: int = 0,
    compiled_terms: bool = False,
) -> dict[str, Any]:
    env = tasks.make_env(
        task, num_envs, device=device, seed=0, capture_step=step_graph, compile_step=compile_step
    )
    row: dict[str, Any] = {
        "task": task,
        "num_envs": num_envs,
        "decimation": env.cfg.sim.decimation,
        "compile_step": compile_step,
    }
    row.update(env_measurements(env, repeats))
    row.update(update_measurements(env, task, repeats, compiled_terms))
    if train_iterations > 0:
        row.update(training_measurements(env, task, train_iterations))
    return row


def env_measurements(env: Env, repeats: int) -> dict[str, Any]:
    """(a) and (b): raw physics, the env step (eager and as configured), its eager profile."""
    num_envs = env.num_envs
    row: dict[str, Any] = {}
    raw_graph = record_raw_physics(env)
    row["raw_at_rest_env_steps_per_s"] = num_envs / raw_physics_seconds(env, raw_graph, repeats)

    actions = torch.zeros(num_envs, env.num_actions, device=env.device)
    captured = env.capture_step

    def step() -> None:
        env.step(torch.randn_like(actions))

    env.capture_step = False
    row["eager_env_steps_per_s"] = num_envs / timed(step, env.device, repeats)
    env.capture_step = captured
    # The warm-up covers the eager steps before the capture and the capture itself, which the timed
    # loop would otherwise average in.
    row["env_steps_per_s"] = (
        num_envs / timed(step, env.device, repeats, warmup=env._eager_steps_before_capture + 3)
        if captured
        else row["eager_env_steps_per_s"]
    )
    row["step_graph"] = captured
    row["raw_env_steps_per_s"] = num_envs / raw_physics_on_env_states_seconds(env, raw_graph, repeats)
    row["env_over_raw"] = row["env_steps_per_s"] / row["raw_env_steps_per_s"]
    row["env_over_raw_at_rest"] = row["env_steps_per_s"] / row["raw_at_rest_env_steps_per_s"]

    # Eager profile of the step: where the time goes when it is not one graph.
    env.capture_step = False
    physics = timed(env.sim.step, env.device, repeats)
    mask = torch.zeros(num_envs, dtype=torch.bool, device=env.device)
    reset = timed(lambda: env._reset(mask), env.device, repeats)
    row["profile_ms"] = {
        "physics_and_kinematics": 1e3 * physics,
        "reset_pipeline": 1e3 * reset,
        "eager_step": 1e3 * num_envs / row["eager_env_steps_per_s"],
    }
    if env.device.startswith("cuda"):
        try:
            row["profile_ms"].update(gpu_time_split(env))
        except Exception as error:  # the profile explains the figures; it must not cost them
            row["profile_ms"]["error"] = repr(error)[:300]
        row["host_syncs_per_env_step"] = host_syncs(lambda: env.step(torch.randn_like(actions)), env.device)
    env.capture_step = captured
    return row


def update_measurements(env: Env, task: str, repeats: int, compiled_terms: bool) -> dict[str, Any]:
    """(c) and (d): inference, the check of the captured update against the eager one, then the update
    times of every variant and the host synchronizations of one update per path."""
    row: dict[str, Any] = {}
    runners = {
        name: Runner(env, update_variant_cfg(task, variant), log_dir=None, device=env.device)
        for name, variant in update_variants(env.device, compiled_terms).items()
    }
    row["act_ms"], row["actor_ms"] = inference_ms(runners["ppo"], repeats)
    # A captured update that computes something else is no speed-up: the check comes first.
    row["captured_vs_eager"] = {
        algo: update_difference(runners[f"{algo}_eager"], runners[f"{algo}_captured"])
        for algo in ("ppo", "asap")
    }
    row["captured_vs_eager"]["asap_trajectories"] = update_difference(
        runners["asap_eager_trajectories"], runners["asap_captured_trajectories"]
    )
    row["update_paths"] = {
        name: captured.runs_as
        for name, runner in runners.items()
        if (captured := getattr(runner.alg, "_captured_update", None)) is not None
    }
    if "asap_compiled_terms" in runners:
        row["asap_graphs_difference"] = asap_terms_difference(
            runners["asap_eager"].alg, runners["asap_compiled_terms"].alg, env.device
        )
        # Against the eager loop with compiled terms: both runners are still fresh (no optimizer state)
        row["captured_vs_eager"]["asap_compiled_terms"] = update_difference(
            runners["asap_compiled_terms"], runners["asap_captured_compiled_terms"]
        )
    with tempfile.TemporaryDirectory() as logs:
        # With a writer, as in training: the logger's episode bookkeeping runs only then.
        runner = runners["asap_captured"]
        runner.logger.writer = SummaryWriter(logs)
        row["host_syncs_per_rollout_step"] = host_syncs(lambda: rollout_step(runner), env.device)
        runner.logger.writer.close()
        runner.logger.writer = None
        runner.alg.storage.clear()  # the timed updates below start from an empty rollout
    for name, runner in runners.items():
        row[f"{name}_update_ms"] = 1e3 * update_seconds(runner, max(2, repeats // 20))
    algorithm = runners["ppo"].cfg["algorithm"]
    row["mini_batches_per_update"] = algorithm["num_learning_epochs"] * algorithm["num_mini_batches"]
    if env.device.startswith("cuda"):
        row["host_syncs_per_update"] = {}
        for name in ("ppo_captured", "asap_captured", "asap_eager"):
            fill_rollout(runners[name])
            row["host_syncs_per_update"][name] = host_syncs(runners[name].alg.update, env.device)
    for path in ("eager", "captured"):
        row[f"asap_over_ppo_{path}_update"] = row[f"asap_{path}_update_ms"] / row[f"ppo_{path}_update_ms"]
    row["asap_captured_over_rsl_rl_ppo_update"] = row["asap_captured_update_ms"] / row["ppo_update_ms"]
    trajectories = row["asap_captured_trajectories_update_ms"]
    row["asap_over_ppo_captured_trajectories_update"] = (
        trajectories / row["ppo_captured_trajectories_update_ms"]
    )
    # Against PPO as users train it by default (shuffled transitions): what ASAP's switch costs
    row["asap_trajectories_over_ppo_captured_update"] = trajectories / row["ppo_captured_update_ms"]
    if "asap_captured_compiled_terms_update_ms" in row:
        compiled = row["asap_captured_compiled_terms_update_ms"]
        row["asap_compiled_terms_over_ppo_captured_update"] = compiled / row["ppo_captured_update_ms"]
    return row


def training_measurements(env: Env, task: str, iterations: int, warmup: int = 3) -> dict[str, Any]:
    """(e): training throughput of each :data:`TRAIN_VARIANTS` and the collection-only rate beside it.

    The eager variants, whose iterations are the long ones, run a third of ``iterations`` (at least 3).
    """
    row: dict[str, Any] = {"train": {}}
    with tempfile.TemporaryDirectory() as logs:
        for name, variant in TRAIN_VARIANTS.items():
            # Its own run folder: tensorboard writer and checkpoints, as train.py's runs have
            runner = Runner(
                env, update_variant_cfg(task, variant), log_dir=os.path.join(logs, name), device=env.device
            )
            timed_iterations = max(3, iterations // 3) if name.endswith("_eager") else iterations
            row["train"][name] = training_throughput(runner, warmup, timed_iterations)
            if name == "ppo":
                steps = env.num_envs * runner.cfg["num_steps_per_env"]
                row["collect_env_steps_per_s"] = steps / collection_seconds(runner, max(2, iterations // 5))
    for figures in row["train"].values():
        figures["over_collect"] = figures["env_steps_per_s"] / row["collect_env_steps_per_s"]
    return row


def millions(value: float) -> str:
    """A throughput as ``3.41M`` (or ``82k`` below a million)."""
    return f"{value / 1e6:.2f}M" if value >= 1e6 else f"{value / 1e3:.0f}k"


def format_table(rows: list[dict[str, Any]]) -> str:
    """The measurements, one line per task and world count (env steps/s; update times in ms)."""
    head = (
        "| task | envs | raw physics | env step | env/raw | act (ms) | collect | train PPO | train ASAP "
        "| train/collect PPO, ASAP | train PPO, ASAP eager | PPO update eager / captured "
        "| ASAP update eager / captured | ASAP/PPO captured | ASAP/PPO captured, trajectories "
        "| train PPO, ASAP trajectories | rsl-rl PPO update |"
    )
    lines = [head, "|" + "---|" * 17]
    for r in rows:
        train = r.get("train", {})

        def rate(name: str, train: dict[str, Any] = train) -> str:
            return millions(train[name]["env_steps_per_s"]) if name in train else "–"

        ratios = f"{train['ppo']['over_collect']:.2f}, {train['asap']['over_collect']:.2f}" if train else "–"
        collect = millions(r["collect_env_steps_per_s"]) if "collect_env_steps_per_s" in r else "–"
        lines.append(
            f"| {r['task']} | {r['num_envs']} | {millions(r['raw_env_steps_per_s'])} "
            f"| {millions(r['env_steps_per_s'])} | {r['env_over_raw']:.2f} | {r['act_ms']:.2f} | {collect} "
            f"| {rate('ppo')} | {rate('asap')} | {ratios} | {rate('ppo_eager')}, {rate('asap_eager')} "
            f"| {r['ppo_eager_update_ms']:.1f} / {r['ppo_captured_update_ms']:.1f} "
            f"| {r['asap_eager_update_ms']:.1f} / {r['asap_captured_update_ms']:.1f} "
            f"| {r['asap_over_ppo_captured_update']:.2f} "
            f"| {r['asap_over_ppo_captured_trajectories_update']:.2f} "
            f"| {rate('ppo_trajectories')}, {rate('asap_trajectories')} | {r['ppo_update_ms']:.1f} |"
        )
    return "\n".join(lines)


def format_reference_table(rows: list[dict[str, Any]]) -> str:
    """Our training throughput per task at its reference world count, beside the task's
    ``throughput_references`` (comparable tasks elsewhere)."""
    head = (
        "| task | envs | ours: collect | ours: train PPO | ours: train ASAP | reference | its envs, card "
        "| its stepping | its training |"
    )
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        if r["num_envs"] != tasks.get(r["task"]).num_envs or "train" not in r:
            continue
        ours = (
            f"| {r['task']} | {r['num_envs']} | {millions(r['collect_env_steps_per_s'])} "
            f"| {millions(r['train']['ppo']['env_steps_per_s'])} "
            f"| {millions(r['train']['asap']['env_steps_per_s'])} "
        )
        references = tasks.get(r["task"]).throughput_references
        if not references:
            lines.append(ours + "| – | – | – | – |")
        for point in references:
            stepping = millions(point.stepping_env_steps_per_s) if point.stepping_env_steps_per_s else "–"
            lines.append(
                ours + f"| {point.name} ({point.source}) | {point.num_envs}, {point.card} | {stepping} "
                f"| {millions(point.training_env_steps_per_s)} |"
            )
    return "\n".join(lines)


def sizes_by_task(
    items: list[str] | None, names: list[str], default: Callable[[str], list[int]]
) -> dict[str, list[int]]:
    """``--num-envs``: ``N`` applies to every task, ``task=N,M`` to that task alone; a task with neither
    runs at ``default(task)``."""
    common: list[int] = []
    per_task: dict[str, list[int]] = {}
    for item in items or []:
        task, _, counts = item.rpartition("=")
        try:
            sizes = [int(count) for count in counts.split(",")]
        except ValueError:
            raise ValueError(f"--num-envs: {item!r} is neither N nor task=N,M") from None
        for size in sizes:
            cli.check_positive("--num-envs", size)
        if not task:
            common += sizes
        elif task not in names:
            raise ValueError(f"--num-envs: {task!r} is not among the --tasks ({', '.join(names)})")
        else:
            per_task[task] = per_task.get(task, []) + sizes
    return {name: per_task.get(name) or common or default(name) for name in names}


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=list(tasks.NAMES), help="registered tasks to measure")
    p.add_argument(
        "--num-envs",
        nargs="+",
        help="world counts: N for every task, task=N,M for one (default: each task's reference count on "
        "a GPU, 64 and 256 on the CPU)",
    )
    p.add_argument("--device", default="auto")
    p.add_argument("--repeats", type=int, help="timed calls per measurement (default: 200 GPU, 20 CPU)")
    p.add_argument(
        "--train-iterations",
        type=int,
        help="timed Runner.learn iterations per training variant, after 3 of warm-up; 0 skips training "
        "(default: 15 GPU, 0 CPU)",
    )
    p.add_argument("--out", help="JSON file to write (default: print only)")
    p.add_argument(
        "--step-graph", action="store_true", help="also time the env step recorded as one CUDA graph"
    )
    p.add_argument(
        "--compile-step", action="store_true", help="run the step's torch part through torch.compile"
    )
    p.add_argument(
        "--no-step-check",
        action="store_true",
        help="skip the check of the recorded or compiled step against the eager one (it builds two more "
        "envs per task, whose first steps compile)",
    )
    p.add_argument(
        "--compiled-terms",
        action="store_true",
        help="also ASAP with its terms compiled, in the eager loop and in the captured step (CUDA)",
    )
    args = p.parse_args(argv)
    device = resolve_device(args.device)
    on_gpu = device.startswith("cuda")
    for name in args.tasks:
        tasks.check(name)
    sizes = sizes_by_task(
        args.num_envs, args.tasks, lambda name: [tasks.get(name).num_envs] if on_gpu else [64, 256]
    )
    repeats = args.repeats or (200 if on_gpu else 20)
    train_iterations = args.train_iterations if args.train_iterations is not None else (15 if on_gpu else 0)
    cli.check_positive("--repeats", repeats)
    rows: list[dict[str, Any]] = []
    checks: dict[str, Any] = {}
    for task in args.tasks:
        if (args.step_graph or args.compile_step) and not args.no_step_check:
            # A graph or a compiled step that computes something else is no speed-up: check it first.
            variant = {"capture_step": args.step_graph, "compile_step": args.compile_step}
            checks[task] = {**variant, **step_difference(task, min(sizes[task]), device, **variant)}
            print(json.dumps({"check": task, **checks[task]}), flush=True)
        for n in sizes[task]:
            start = time.time()
            rows.append(
                bench_task(
                    task,
                    n,
                    device,
                    repeats,
                    args.step_graph,
                    args.compile_step,
                    train_iterations,
                    args.compiled_terms,
                )
            )
            rows[-1]["wall_s"] = time.time() - start
            print(json.dumps(rows[-1]), flush=True)
            if args.out:  # after every row, so that a run cut short still leaves its measurements
                write_report(args.out, device, rows, checks)
    if on_gpu:
        checks["failed_capture"] = failed_capture_check(device)
        print(json.dumps({"check": "failed_capture", **checks["failed_capture"]}), flush=True)
        if args.out:
            write_report(args.out, device, rows, checks)
    print(f"\ndevice: {device_name(device)}\n\n{format_table(rows)}\n\n{format_reference_table(rows)}")
    return 0


def write_report(path: str, device: str, rows: list[dict[str, Any]], checks: dict[str, Any]) -> None:
    report = {
        "device": device_name(device),
        "checks": checks,
        "rows": rows,
        "table": format_table(rows),
        "reference_table": format_reference_table(rows),
    }
    write_json(path, report)


if __name__ == "__main__":
    cli.run(main)
