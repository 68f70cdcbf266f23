"""ANYmal rough with the terrain's collision window and with the whole terrain colliding, side by side.

    python benchmarks/collision_window.py --num-envs 4096 8192 16384 --out results/collision_window_h100.json
    python benchmarks/collision_window.py --num-envs 64 --train-iterations 0     # the CPU (Warp CPU device)
    python benchmarks/collision_window.py --paths on --ccd-iterations 35 20 10  # fewer GJK/EPA iterations
    python benchmarks/collision_window.py --paths on --hfield-collision mujoco_warp per_prism

Per world count and path, in one process on one device: the colliding geom pairs per world, raw physics
(``decimation`` bare ``mjw.step`` calls recorded as one graph; at rest, and from the env's own states), the
env step as train.py runs it (recorded and compiled on CUDA) and env/raw, then training throughput of ASAP
(``Runner.learn``, captured update) over ``--train-iterations`` iterations. Figures print as JSON lines and
a table, and go to ``--out`` after every row.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import tasks  # noqa: E402
from asap_robotics import bench, timing  # noqa: E402
from asap_robotics.config import HFIELD_COLLISIONS, EnvConfig  # noqa: E402
from asap_robotics.files import write_json  # noqa: E402
from asap_robotics.rl.runner import Runner  # noqa: E402
from asap_robotics.sim import resolve_device  # noqa: E402

TASK = "anymal_rough"


def variant(
    window: bool, ccd_iterations: int | None, hfield_collision: str | None
) -> Callable[[EnvConfig], None]:
    """The task's config with the window off (``window`` false), another ccd iteration count and another
    heightfield collision (``SimConfig.hfield_collision``)."""

    def configure(cfg: EnvConfig) -> None:
        assert cfg.terrain is not None
        if not window:
            cfg.terrain = dataclasses.replace(cfg.terrain, collision_window=None)
        if ccd_iterations is not None:
            cfg.sim.ccd_iterations = ccd_iterations
        if hfield_collision is not None:
            cfg.sim.hfield_collision = hfield_collision  # type: ignore[assignment]

    return configure


def measure(
    num_envs: int,
    window: bool,
    device: str,
    repeats: int,
    train_iterations: int,
    ccd_iterations: int | None,
    hfield_collision: str | None,
) -> dict[str, Any]:
    start = time.time()
    configure = variant(window, ccd_iterations, hfield_collision)
    env = tasks.make_env(TASK, num_envs, device=device, seed=0, configure=configure)
    taken = env.sim.hfield_collision.pairs if env.sim.hfield_collision is not None else ()
    row: dict[str, Any] = {
        "task": TASK,
        "num_envs": num_envs,
        "collision_window": window,
        "ccd_iterations": int(env.sim.mj_model.opt.ccd_iterations),
        "hfield_collision": env.cfg.sim.hfield_collision,
        # MuJoCo-Warp's pairs plus those the per-prism collision took from it.
        "pairs_per_world": int(env.sim.wp_model.nxn_geom_pair_filtered.shape[0]) + len(taken),
        "build_s": round(time.time() - start, 1),
    }
    row.update(bench.env_measurements(env, repeats))
    if train_iterations > 0:
        with tempfile.TemporaryDirectory() as logs:
            runner = Runner(
                env,
                bench.update_variant_cfg(TASK, bench.TRAIN_VARIANTS["asap"]),
                log_dir=logs,
                device=env.device,
            )
            row["train_asap"] = timing.training_throughput(runner, 3, train_iterations)
    row["overflows"] = env.report_overflows()
    row["wall_s"] = round(time.time() - start, 1)
    return row


def rate(value: float) -> str:
    """Env steps/s: 3.41M, 156k, or 944 (the CPU's)."""
    return bench.millions(value) if value >= 1e4 else f"{value:.0f}"


def table(rows: list[dict[str, Any]]) -> str:
    """One line per world count and path; throughputs in env steps/s."""
    columns = (
        "worlds | window | ccd it. | hfield collision | pairs/world | raw at rest | raw (env states) "
        "| env step | env/raw | ASAP training"
    )
    lines = [f"| {columns} |", "|---:|---|---:|---|---:|---:|---:|---:|---:|---:|"]
    for row in rows:
        train = row.get("train_asap", {}).get("env_steps_per_s")
        cells = [
            str(row["num_envs"]),
            "on" if row["collision_window"] else "off",
            str(row.get("ccd_iterations", 35)),  # rows from before the column ran at MuJoCo's 35
            row.get("hfield_collision", "mujoco_warp"),
            str(row["pairs_per_world"]),
            rate(row["raw_at_rest_env_steps_per_s"]),
            rate(row["raw_env_steps_per_s"]),
            rate(row["env_steps_per_s"]),
            f"{row['env_over_raw']:.2f}",
            rate(train) if train else "—",
        ]
        lines.append(f"| {' | '.join(cells)} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[4096], help="world counts (default 4096)")
    p.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    p.add_argument("--repeats", type=int, default=50, help="timed calls per measurement (default 50)")
    p.add_argument("--train-iterations", type=int, default=10, help="timed training iterations; 0 skips")
    p.add_argument("--paths", nargs="+", choices=["on", "off"], default=["on", "off"], help="window on/off")
    p.add_argument(
        "--ccd-iterations",
        type=int,
        nargs="+",
        default=[None],
        help="convex-collision iteration counts to time (default: the task's)",
    )
    p.add_argument(
        "--hfield-collision",
        nargs="+",
        choices=HFIELD_COLLISIONS,
        default=[None],
        help="heightfield collisions to time (SimConfig.hfield_collision; default: the task's)",
    )
    p.add_argument("--out", help="JSON file to write")
    args = p.parse_args(argv)
    for count in args.ccd_iterations:
        if count is not None and count < 1:
            p.error(f"--ccd-iterations must be at least 1, got {count}")
    device = resolve_device(args.device)
    rows: list[dict[str, Any]] = []
    for num_envs in args.num_envs:
        for path, count, hfield in itertools.product(args.paths, args.ccd_iterations, args.hfield_collision):
            rows.append(
                measure(num_envs, path == "on", device, args.repeats, args.train_iterations, count, hfield)
            )
            print(json.dumps(rows[-1]), flush=True)
            if args.out:
                write_json(
                    args.out, {"device": timing.device_name(device), "rows": rows, "table": table(rows)}
                )
    print(f"\ndevice: {timing.device_name(device)}\n\n{table(rows)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
