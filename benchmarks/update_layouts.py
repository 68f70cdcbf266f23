"""The PPO and ASAP update per mini-batch layout, alone (no env or training rows: it runs on a CPU too).

    python benchmarks/update_layouts.py --task reach --num-envs 1024 --device cpu --out results/x.json

Times ``alg.update()`` on real rollouts of the task for PPO and ASAP on the captured path (on the CPU the
same step, eagerly) with shuffled transitions and with whole-trajectory mini-batches, and prints the
ASAP/PPO ratios: the cost of ASAP's neighbour states, which the trajectory layout takes from the rows of
the s_t pass (``asap_robotics.rl.mini_batches``). ``python -m asap_robotics.bench`` measures the same
variants beside the env and training rows.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from typing import Any

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import tasks
from asap_robotics import cli
from asap_robotics.bench import update_variant_cfg
from asap_robotics.files import write_json
from asap_robotics.rl.mini_batches import LAYOUTS
from asap_robotics.rl.runner import Runner
from asap_robotics.sim import resolve_device
from asap_robotics.timing import device_name, update_seconds


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="reach", help=f"one of: {', '.join(tasks.NAMES)}")
    p.add_argument("--num-envs", type=int, default=1024)
    p.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    p.add_argument("--repeats", type=int, default=3, help="timed updates per variant (after one untimed)")
    p.add_argument(
        "--compiled-terms",
        action="store_true",
        help="also ASAP with its loss terms fused by torch.compile inside the captured step "
        "(compile_smoothness; needs a working Triton on CUDA)",
    )
    p.add_argument("--out", help="JSON file to write")
    args = p.parse_args(argv)
    tasks.get(args.task)  # one line naming the choices for an unknown task
    cli.check_positive("--num-envs", args.num_envs)
    cli.check_positive("--repeats", args.repeats)
    device = resolve_device(args.device)
    # Only the update is timed: the env steps eagerly, so that no step graph or compiled step has to be
    # built first (on a GPU that start-up would cost more than the timing itself).
    env = tasks.make_env(
        args.task, num_envs=args.num_envs, device=device, capture_step=False, compile_step=False
    )
    # name -> (algo, overrides): each algo per layout on the captured path, and with --compiled-terms
    # ASAP again with its terms compiled inside the captured step
    variants: dict[str, tuple[str, dict[str, Any]]] = {}
    for layout in LAYOUTS:
        for algo in ("ppo", "asap"):
            variants[f"{algo}_{layout}"] = (algo, {"capture_update": True, "mini_batch_layout": layout})
    if args.compiled_terms:
        for layout in LAYOUTS:
            overrides = {"capture_update": True, "compile_smoothness": True, "mini_batch_layout": layout}
            variants[f"asap_{layout}_compiled_terms"] = ("asap", overrides)
    update_ms: dict[str, float] = {}
    for name, variant in variants.items():
        runner = Runner(env, update_variant_cfg(args.task, variant), log_dir=None, device=device)
        update_ms[name] = 1e3 * update_seconds(runner, args.repeats)
        print(f"{name:<32} {update_ms[name]:8.1f} ms per update", flush=True)
    ratios = {
        f"asap_over_ppo_{layout}": update_ms[f"asap_{layout}"] / update_ms[f"ppo_{layout}"]
        for layout in LAYOUTS
    }
    if args.compiled_terms:
        for layout in LAYOUTS:
            ratios[f"asap_compiled_terms_over_ppo_{layout}"] = (
                update_ms[f"asap_{layout}_compiled_terms"] / update_ms[f"ppo_{layout}"]
            )
    ratios["asap_trajectories_over_ppo_transitions"] = (
        update_ms["asap_trajectories"] / update_ms["ppo_transitions"]
    )
    for name, value in ratios.items():
        print(f"{name}: {value:.2f}")
    if args.out:
        write_json(
            args.out,
            {
                "task": args.task,
                "num_envs": args.num_envs,
                "device": device_name(device),
                "torch": torch.__version__,
                "torch_threads": torch.get_num_threads(),
                "python": platform.python_version(),
                "update_ms": update_ms,
                **ratios,
            },
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
