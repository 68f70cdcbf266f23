"""Where one env step's GPU time goes: ``python benchmarks/profile_step.py [--task reach] [--num-envs 4096]``.

For the raw physics graph and each way of running the env step (eager, compiled torch terms, whole-step
CUDA graph, both), it reports the wall time per step and, from torch's profiler, the kernels per step,
the sum of their durations, and the time the GPU was busy (the union of kernel intervals): a step whose
wall time is well above its busy time is bound by the host launching work, one whose busy time is well
above its kernel sum has its kernels waiting on each other. For the graph variants it also times the
bare ``replay()``, which tells the env wrapper's host cost apart from the graph's.

It also profiles one update of rsl-rl's PPO and of PPO and ASAP in SmoothPPO's loop, eager and captured
(host time per op name, kernels per mini-batch, and where a captured update first waits for the GPU),
which says where an update's time goes. Writes JSON (``--out``). Meant for CUDA; on the CPU it runs
without the graph variants and with no kernels to count.
"""

from __future__ import annotations

import argparse
import functools
import json
import tempfile
import traceback
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import torch
import warp as wp
from torch.utils.tensorboard import SummaryWriter

import tasks
from asap_robotics.bench import update_variant_cfg, update_variants
from asap_robotics.env import Env
from asap_robotics.equivalence import asap_terms_difference, update_difference
from asap_robotics.files import write_json
from asap_robotics.rl.runner import Runner
from asap_robotics.timing import (
    device_name,
    fill_rollout,
    raw_physics_on_env_states_seconds,
    raw_physics_seconds,
    record_raw_physics,
    rollout_step,
    synchronize,
    timed,
    update_seconds,
)

VARIANTS: dict[str, tuple[bool, bool]] = {
    # name -> (compiled torch terms, whole-step CUDA graph)
    "eager": (False, False),
    "graph_eager": (False, True),
    "compiled": (True, False),
    "graph_compiled": (True, True),
}


def wall_ms(fn: Callable[[], Any], device: str, repeats: int) -> float:
    """Milliseconds per call; the warm-up also covers a graph variant's eager steps and its capture."""
    return 1e3 * timed(fn, device, repeats, warmup=5)


def profiled(fn: Callable[[], Any], device: str, calls: int, prepare: Callable[[], Any] | None = None) -> Any:
    """torch's profile (host and CUDA) of ``calls`` calls of ``fn``, after one unprofiled call.

    ``prepare`` (for an update: a fresh rollout) runs before each call of ``fn``, outside the profile;
    with it, ``calls`` must be 1.
    """
    if prepare is not None and calls != 1:
        raise ValueError("profiled(prepare=...) takes calls=1")
    if prepare is not None:
        prepare()
    fn()  # lazy initializations and compilations stay out of the profile
    if prepare is not None:
        prepare()
    synchronize(device)
    activities = [torch.profiler.ProfilerActivity.CPU, torch.profiler.ProfilerActivity.CUDA]
    with torch.profiler.profile(activities=activities) as profile:
        for _ in range(calls):
            fn()
        synchronize(device)
    return profile


def gpu_summary(profile: Any, calls: int, top: int = 12) -> dict[str, Any]:
    """Kernels per call, their summed duration and the GPU's busy time per call, and the costliest kernels."""
    intervals = []
    by_name: dict[str, list[float]] = defaultdict(lambda: [0, 0.0])
    top_level_ops: dict[str, int] = defaultdict(int)
    for event in profile.events():
        if event.device_type == torch.autograd.DeviceType.CUDA:
            start, end = event.time_range.start, event.time_range.end
            intervals.append((start, end))
            entry = by_name[event.name[:90]]
            entry[0] += 1
            entry[1] += end - start
        elif event.cpu_parent is None and event.name.startswith("aten::"):
            top_level_ops[event.name] += 1
    intervals.sort()
    busy = 0.0
    reach = float("-inf")
    for start, end in intervals:
        if end > reach:
            busy += end - max(start, reach)
            reach = end
    span = intervals[-1][1] - intervals[0][0] if intervals else 0.0
    costliest = sorted(by_name.items(), key=lambda item: -item[1][1])[:top]
    return {
        "kernels_per_call": len(intervals) / calls,
        "kernel_sum_ms": sum(e - s for s, e in intervals) / calls / 1e3,
        "busy_ms": busy / calls / 1e3,
        "span_ms": span / calls / 1e3,
        "top_level_aten_ops_per_call": sum(top_level_ops.values()) / calls,
        # What the Python code itself launches: the ops to remove when the host is the bound.
        "top_level_aten_ops": {
            name: count / calls for name, count in sorted(top_level_ops.items(), key=lambda item: -item[1])
        },
        "costliest_kernels": [
            {"name": name, "per_call": count / calls, "us_per_call": total / calls}
            for name, (count, total) in costliest
        ],
    }


def gpu_profile(fn: Callable[[], Any], device: str, calls: int, top: int = 12) -> dict[str, Any]:
    return gpu_summary(profiled(fn, device, calls), calls, top)


def host_summary(profile: Any, top: int = 25) -> list[dict[str, Any]]:
    """Host-side self time per op name."""
    rows = sorted(profile.key_averages(), key=lambda row: -row.self_cpu_time_total)[:top]
    return [{"name": r.key[:90], "calls": r.count, "self_us": r.self_cpu_time_total} for r in rows]


def host_top_level_us(profile: Any, calls: int, top: int = 30) -> dict[str, dict[str, float]]:
    """Per name of the events the Python code itself runs (ops, autograd nodes, compiled regions, the
    optimizer): calls and host microseconds (children included) per call; the rows add up to the host's
    share of the call."""
    totals: dict[str, list[float]] = defaultdict(lambda: [0, 0.0])
    for event in profile.events():
        if event.cpu_parent is None and event.device_type == torch.autograd.DeviceType.CPU:
            entry = totals[event.name[:90]]
            entry[0] += 1
            entry[1] += event.cpu_time_total
    ranked = sorted(totals.items(), key=lambda item: -item[1][1])[:top]
    return {name: {"calls": count / calls, "us": total / calls} for name, (count, total) in ranked}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="reach")
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--repeats", type=int, default=200)
    p.add_argument("--skip-updates", action="store_true")
    p.add_argument(
        "--compiled-terms",
        action="store_true",
        help="also ASAP with its terms compiled, in the eager loop and inside the captured step",
    )
    p.add_argument(
        "--variants",
        nargs="+",
        default=list(VARIANTS),
        choices=list(VARIANTS),
        help="env-step variants to profile (default: all)",
    )
    p.add_argument(
        "--update-variants",
        nargs="+",
        metavar="NAME",
        help="only these updates (names of asap_robotics.bench's update variants; default: all)",
    )
    p.add_argument("--top", type=int, default=12, help="costliest kernels listed per row (default 12)")
    p.add_argument("--out", help="JSON file to write")
    args = p.parse_args(argv)
    # On the CPU (a smoke test of this script) there are no kernels to count and no step graph.
    device = "cuda" if torch.cuda.is_available() else "cpu"
    tasks.check(args.task)
    n = args.num_envs
    report: dict[str, Any] = {"device": device_name(device), "task": args.task, "num_envs": n}

    def save() -> None:
        print(json.dumps(report)[-3000:], flush=True)
        if args.out:
            write_json(args.out, report)

    wanted = [VARIANTS[name] for name in args.variants]
    if not args.skip_updates:
        wanted.append((True, False))  # the updates run on the compiled env
    envs = {
        compiled: tasks.make_env(args.task, n, device=device, seed=0, compile_step=compiled)
        for compiled in sorted({compiled for compiled, _ in wanted})
    }
    env = next(iter(envs.values()))
    raw_graph = record_raw_physics(env)
    report["raw"] = {"wall_ms": 1e3 * raw_physics_seconds(env, raw_graph, args.repeats)}
    with wp.ScopedDevice(env.sim.wp_device):
        report["raw"].update(gpu_profile(lambda: wp.capture_launch(raw_graph), device, 10, args.top))
    # The kernels above are those of the raw graph at rest; the limit for the env step is its replay
    # from the env's own states, where the solver iterates more.
    report["raw"]["on_env_states_wall_ms"] = 1e3 * raw_physics_on_env_states_seconds(
        env, raw_graph, args.repeats
    )
    save()

    actions = torch.zeros(n, env.num_actions, device=device)
    for name in args.variants:
        compiled, graph = VARIANTS[name]
        if graph and device != "cuda":
            continue
        env = envs[compiled]
        env.capture_step = graph

        def step(env: Env = env) -> None:
            env.step(torch.randn_like(actions))

        try:
            row: dict[str, Any] = {"wall_ms": wall_ms(step, device, args.repeats)}
            row.update(gpu_profile(step, device, 10, args.top))
            if graph and env._step_graph is not None:
                replay = env._step_graph.replay
                row["replay_only_wall_ms"] = wall_ms(replay, device, args.repeats)
                row["replay_only"] = gpu_profile(replay, device, 10, top=6)
            row["env_over_raw_at_rest"] = report["raw"]["wall_ms"] / row["wall_ms"]
            row["env_over_raw"] = report["raw"]["on_env_states_wall_ms"] / row["wall_ms"]
        except Exception as error:
            row = {"error": repr(error)[:400]}
        report[name] = row
        save()
    for built in envs.values():
        built.capture_step = False

    if not args.skip_updates:
        env = envs[True]
        # PPO and ASAP in the loop users train with, eager and captured (the default on CUDA); with
        # --compiled-terms also ASAP's eager loop with its terms compiled, checked against the graphs first.
        runners: dict[str, Runner] = {}
        variants = update_variants(device, args.compiled_terms)
        unknown = sorted(set(args.update_variants or ()) - set(variants))
        if unknown:
            p.error(f"unknown --update-variants {unknown}; choose from: {', '.join(variants)}")
        for variant, algo_and_overrides in variants.items():
            if args.update_variants and variant not in args.update_variants:
                continue
            cfg = update_variant_cfg(args.task, algo_and_overrides)
            runner = runners[variant] = Runner(env, cfg, log_dir=None, device=env.device)
            updates: dict[str, Any] = {}
            try:
                if variant == "asap_compiled_terms":
                    updates["difference_to_graphs"] = asap_terms_difference(
                        runners["asap_eager"].alg, runner.alg, device
                    )
                if "_captured" in variant:  # a captured update that computes something else is no speed-up
                    # against a fresh eager runner: both start from the same weights and no optimizer state
                    eager_cfg = update_variant_cfg(
                        args.task, (algo_and_overrides[0], {"capture_update": False})
                    )
                    eager = Runner(env, eager_cfg, log_dir=None, device=env.device)
                    updates["difference_to_eager"] = update_difference(eager, runner)
            except Exception as error:
                report[f"{variant}_update"] = {"error": repr(error)[:400]}
                save()
                continue
            updates["update_ms"] = 1e3 * update_seconds(runner, 3)

            mini_batches = cfg["algorithm"]["num_learning_epochs"] * cfg["algorithm"]["num_mini_batches"]
            updates["mini_batches"] = mini_batches
            profile = profiled(runner.alg.update, device, 1, prepare=functools.partial(fill_rollout, runner))
            updates["host"] = host_summary(profile)
            updates["host_top_level_us_per_mini_batch"] = host_top_level_us(profile, mini_batches)
            updates["gpu"] = gpu_summary(profile, mini_batches, args.top)
            if variant.endswith("_captured") and device == "cuda":
                # The update's first host synchronization: the transfer of the losses at its end, if none
                # comes earlier
                updates["first_sync_in_update"] = first_host_sync(
                    functools.partial(fill_and_update, runner), warmup=1, calls=1
                )
                runner.alg.storage.clear()  # the update stopped at that synchronization
            if variant == "asap_captured" and device == "cuda":
                with tempfile.TemporaryDirectory() as logs:
                    runner.logger.writer = SummaryWriter(logs)  # the logger's bookkeeping runs only then
                    updates["first_sync_in_rollout_step"] = first_host_sync(
                        functools.partial(rollout_step, runner)
                    )
                    runner.logger.writer.close()
                    runner.logger.writer = None
                runner.alg.storage.clear()
                updates["first_sync_in_env_step"] = first_host_sync(
                    lambda: env.step(torch.randn_like(actions))
                )
            report[f"{variant}_update"] = updates
            save()
    return 0


def fill_and_update(runner: Runner) -> None:
    """A fresh rollout, then the update on it."""
    fill_rollout(runner)
    runner.alg.update()


def first_host_sync(fn: Callable[[], Any], warmup: int = 3, calls: int = 3) -> str | None:
    """Where ``fn`` first makes the host wait for the GPU after ``warmup`` calls: its last frames, or None."""
    for _ in range(warmup):
        fn()
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        for _ in range(calls):
            fn()
    except RuntimeError as error:
        frames = traceback.extract_tb(error.__traceback__)[-6:]
        return (
            str(error).splitlines()[0]
            + " | "
            + " <- ".join(
                f"{frame.filename.rsplit('/', 2)[-1]}:{frame.lineno} {frame.line}"
                for frame in reversed(frames)
            )
        )
    finally:
        torch.cuda.set_sync_debug_mode("default")
    return None


if __name__ == "__main__":
    raise SystemExit(main())
