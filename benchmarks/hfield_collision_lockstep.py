"""A released policy's evaluation env twice, MuJoCo-Warp's heightfield contacts and the per-prism ones, in
lockstep on the CPU: where do the two part?

    python benchmarks/hfield_collision_lockstep.py results/anymal_rough/asap_s42 --steps 1000

Both envs come from the evaluation's ``load_policy`` (the task's training config, observation noise on,
one world); every step the first env's policy samples the action and both step it under the same seed, so
the two stay the same state for as long as their physics agrees. Each step compares the contacts as sets
(pairs, positions, depths, frames, to the bit) and in the contact buffer's order, and the joint positions.
The per-prism contacts land after MuJoCo-Warp's others in the buffer, so where the robot touches another
terrain geom (a stair box) at the same time the solver sums them in another order; the script prints the
first step of each kind of difference.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from hfield_contacts_match import with_collision  # noqa: E402 (this folder, on the path as the script's)

from asap_robotics import cli  # noqa: E402
from asap_robotics.evaluate import load_policy  # noqa: E402
from asap_robotics.heightfield_collision import ContactRow, contact_rows  # noqa: E402


def same(a: list[ContactRow], b: list[ContactRow]) -> bool:
    return [r[:4] for r in a] == [r[:4] for r in b] and all(
        np.array_equal(x[4], y[4]) for x, y in zip(a, b, strict=True)
    )


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", help="a run folder or checkpoint of a task with a heightfield terrain")
    p.add_argument("--steps", type=int, default=1000, help="env steps at most (default 1000)")
    args = p.parse_args(argv)
    cli.check_positive("--steps", args.steps)
    theirs = load_policy(args.run, device="cpu", configure=with_collision("mujoco_warp"))
    ours = load_policy(args.run, device="cpu", configure=with_collision("per_prism"))
    obs = theirs.env.get_observations()
    first_reorder = None
    with torch.inference_mode():
        for step in range(args.steps):
            torch.manual_seed(1000 + step)
            action = theirs.act(obs, False)
            for policy in (theirs, ours):
                torch.manual_seed(step)
                stepped = policy.env.step(action)[0]
                if policy is theirs:
                    obs = stepped
            a, b = contact_rows(theirs.env.sim.wp_data), contact_rows(ours.env.sim.wp_data)
            if not same(sorted(a, key=lambda r: r[:4]), sorted(b, key=lambda r: r[:4])):
                print(
                    f"step {step}: other contacts ({len(a)} with MuJoCo-Warp's collision, {len(b)} per prism)"
                )
                return 0
            if first_reorder is None and not same(a, b):
                first_reorder = step
                pairs = [r[1:3] for r in a], [r[1:3] for r in b]
                print(f"step {step}: the same contacts in another order: {pairs[0]} / {pairs[1]}")
            difference = (theirs.env.sim.qpos - ours.env.sim.qpos).abs().max().item()
            if difference > 0:
                print(f"step {step}: the same contacts, joint positions {difference:.3g} apart")
                return 0
    print(f"the same contacts and joint positions for all {args.steps} steps")
    return 0


if __name__ == "__main__":
    cli.run(main)
