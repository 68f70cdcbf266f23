"""ANYmal rough with MuJoCo-Warp's heightfield contacts and with the per-prism ones, side by side on any
device: are the contacts the same?

    python benchmarks/hfield_contacts_match.py --device cuda --num-envs 1024 --steps 40 --out x.json

The CPU tests compare the two paths to the bit (``tests/test_heightfield_collision.py``). On a GPU neither
path orders its contacts the same way twice (atomics), so the solver's sums round differently from the
first substep on and the two runs part by rounding, then by more as a falling robot amplifies it. This
steps both envs from the same start under the same random actions and, after every env step, matches the
contacts of each world's geom pair (sorted by depth) and prints how far apart they are and how far the
joint positions are: differences that start at rounding and grow with the trajectories' gap are the
order; a pair that one path has and the other lacks while the states still agree would be a bug.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
from collections import defaultdict
from typing import Any

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import mujoco_warp as mjw  # noqa: E402

import tasks  # noqa: E402
from asap_robotics import cli  # noqa: E402
from asap_robotics.config import EnvConfig, HfieldCollision  # noqa: E402
from asap_robotics.files import write_json  # noqa: E402
from asap_robotics.heightfield_collision import contact_rows  # noqa: E402
from asap_robotics.sim import resolve_device  # noqa: E402
from asap_robotics.timing import device_name  # noqa: E402

TASK = "anymal_rough"


def pair_contacts(d: mjw.Data) -> dict[tuple[int, int, int], np.ndarray]:
    """(world, geom, geom) -> (contacts, [position, depth]) sorted by depth."""
    grouped: dict[tuple[int, int, int], list[np.ndarray]] = defaultdict(list)
    for world, geom1, geom2, _index, values in contact_rows(d):
        grouped[(world, geom1, geom2)].append(values[:4])
    return {key: np.array(sorted(rows, key=lambda v: float(v[3]))) for key, rows in grouped.items()}


def compare(
    a: dict[tuple[int, int, int], np.ndarray], b: dict[tuple[int, int, int], np.ndarray]
) -> dict[str, Any]:
    common = [key for key in a if key in b and len(a[key]) == len(b[key])]
    gaps = [np.abs(a[key] - b[key]) for key in common]
    return {
        "pairs": len(a),
        "contacts": int(sum(len(v) for v in a.values())),
        "pairs_only_mujoco_warp": len([key for key in a if key not in b]),
        "pairs_only_per_prism": len([key for key in b if key not in a]),
        "pairs_other_count": len([key for key in a if key in b and len(a[key]) != len(b[key])]),
        "max_position_gap": float(max((g[:, :3].max() for g in gaps), default=0.0)),
        "max_depth_gap": float(max((g[:, 3].max() for g in gaps), default=0.0)),
    }


def with_collision(kind: HfieldCollision) -> Any:
    def configure(cfg: EnvConfig) -> None:
        cfg.sim = dataclasses.replace(cfg.sim, hfield_collision=kind)

    return configure


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=40, help="env steps (default 40)")
    p.add_argument("--out", help="JSON file to write")
    args = p.parse_args(argv)
    cli.check_positive("--num-envs", args.num_envs)
    cli.check_positive("--steps", args.steps)
    device = resolve_device(args.device)
    envs = [
        tasks.make_env(
            TASK, args.num_envs, device=device, seed=0, compile_step=False, configure=with_collision(k)
        )
        for k in ("mujoco_warp", "per_prism")
    ]
    theirs, ours = envs
    generator = torch.Generator(device=device).manual_seed(1)
    rows = []
    for step in range(args.steps):
        action = torch.randn(args.num_envs, theirs.num_actions, generator=generator, device=device) * 0.5
        for env in envs:
            torch.manual_seed(step)
            env.step(action)
        row = {"step": step, **compare(pair_contacts(theirs.sim.wp_data), pair_contacts(ours.sim.wp_data))}
        row["max_qpos_gap"] = float((theirs.sim.qpos - ours.sim.qpos).abs().max())
        rows.append(row)
        if step % 5 == 0 or step == args.steps - 1:
            print(
                f"step {step:3d}: {row['contacts']:6d} contacts in {row['pairs']:5d} pairs; pairs in one "
                f"path only {row['pairs_only_mujoco_warp']}/{row['pairs_only_per_prism']}, other counts "
                f"{row['pairs_other_count']}; gaps: position {row['max_position_gap']:.2e}, depth "
                f"{row['max_depth_gap']:.2e}, qpos {row['max_qpos_gap']:.2e}",
                flush=True,
            )
    if args.out:
        write_json(
            args.out,
            {
                "task": TASK,
                "num_envs": args.num_envs,
                "device": device_name(device),
                "python": platform.python_version(),
                "overflows": {
                    "mujoco_warp": int((theirs.sim.overflow != 0).sum()),
                    "per_prism": int((ours.sim.overflow != 0).sum()),
                },
                "rows": rows,
            },
        )
    return 0


if __name__ == "__main__":
    cli.run(main)
