"""How far one PPO update carries a rounding-sized difference: the yardstick for the captured-vs-eager check.

The bench checks the captured update against the eager loop before it times them (``captured_vs_eager``);
on an H100 they agreed to 3e-6 at 1024 and 4096 reach worlds and moved 1e-3 to 6e-3 apart at 8192 and 16384
(``results/bench_training_h100.json``). Whether that is the captured path or the update itself, this script
measures on the CPU, for reach's PPO at each world count: the eager loop against the captured step (run
eagerly on the CPU: the same losses, a fused Adam step), and the eager loop against itself with every actor
parameter scaled by (1 + 1e-7), one float32 rounding step:

    python benchmarks/update_sensitivity.py --out results/update_sensitivity_cpu.json  # 1024-8192 worlds
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import tasks
from asap_robotics import cli
from asap_robotics.bench import UPDATE_VARIANTS, update_variant_cfg
from asap_robotics.equivalence import update_difference
from asap_robotics.files import write_json
from asap_robotics.rl.runner import Runner

TASK = "reach"
NUDGE = 1e-7


def nudge_after_copy(runner: Runner, factor: float) -> None:
    """Scale the runner's actor parameters by ``factor`` right after ``update_difference`` copies the other
    runner's weights into it, so that the two updates start one rounding step apart."""
    load = runner.alg.actor.load_state_dict

    def load_then_nudge(*args: Any, **kwargs: Any) -> Any:
        result = load(*args, **kwargs)
        with torch.no_grad():
            for parameter in runner.alg.actor.parameters():
                parameter.mul_(factor)
        return result

    runner.alg.actor.load_state_dict = load_then_nudge  # type: ignore[method-assign]


def measure(num_envs: int, seed: int) -> dict[str, Any]:
    env = tasks.make_env(TASK, num_envs, device="cpu", seed=0)

    def runner(variant: str) -> Runner:
        return Runner(env, update_variant_cfg(TASK, UPDATE_VARIANTS[variant]), log_dir=None, device="cpu")

    captured = update_difference(runner("ppo_eager"), runner("ppo_captured"), seed=seed)
    nudged_runner = runner("ppo_eager")
    nudge_after_copy(nudged_runner, 1.0 + NUDGE)
    nudged = update_difference(runner("ppo_eager"), nudged_runner, seed=seed)
    return {"num_envs": num_envs, "captured_vs_eager": captured, "eager_vs_nudged_eager": nudged}


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[1024, 4096, 8192])
    p.add_argument("--seed", type=int, default=0, help="the seed both updates draw their mini-batches from")
    p.add_argument("--out", help="JSON file to write")
    args = p.parse_args(argv)
    for n in args.num_envs:
        cli.check_positive("--num-envs", n)
    rows = []
    for n in args.num_envs:
        rows.append(measure(n, args.seed))
        print(json.dumps(rows[-1]), flush=True)
    if args.out:
        write_json(args.out, {"task": TASK, "algo": "ppo", "device": "cpu", "nudge": NUDGE, "rows": rows})
    return 0


if __name__ == "__main__":
    cli.run(main)
