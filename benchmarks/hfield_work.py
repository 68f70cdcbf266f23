"""Which of ANYmal's geoms make MuJoCo-Warp's heightfield narrowphase work, on the CPU:
``python benchmarks/hfield_work.py --out results/hfield_work_anymal_rough_cpu.json``.

With the collision window on, the heightfield narrowphase is most of what ANYmal rough's physics costs
beyond a plane (``results/anymal_physics_breakdown_h200.txt``). MuJoCo-Warp runs it as one thread per
candidate pair (a heightfield tile and a robot geom that passed the broadphase): the thread filters the
pair against the tile's box, takes the grid cells under the geom's bounding box, and runs GJK (and EPA when
they overlap) on each cell's two triangular prisms whose top reaches the geom's lowest point, one after the
other. This drives the task's env with a released policy and, after every env step, replays that filter
in NumPy on MuJoCo-Warp's own broadphase candidates, so it counts per robot geom group: candidates, the
prisms that reach GJK (the work), the most prisms one candidate runs in a row (a thread's serial chain)
and the heightfield contacts MuJoCo-Warp's collision makes on that state. A lever on that narrowphase
should aim at the group with the work. Counts are per world and env step (the state after its last physics
step); the Warp CPU device runs them.
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
from collections import Counter
from typing import Any

import mujoco
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import mujoco_warp as mjw  # noqa: E402
import torch  # noqa: E402
import warp as wp  # noqa: E402
from mujoco_warp._src import collision_driver  # noqa: E402  (the broadphase alone, as collision() runs it)

from asap_robotics.env import Env  # noqa: E402
from asap_robotics.evaluate import load_policy  # noqa: E402
from asap_robotics.files import write_json  # noqa: E402
from tasks.anymal_rough import COLLIDING_GEOMS  # noqa: E402

GROUPS = (("FOOT_adapter", "foot adapter"), ("FOOT", "foot"), ("shank", "shank"), ("thigh", "thigh"))
"""Name fragment -> group, first match wins; every other robot geom is the trunk."""


def group_of(name: str) -> str:
    return next((group for fragment, group in GROUPS if fragment in name), "trunk")


def describe(name: str) -> str:
    """A geom's group, or "terrain box" for a geom that is not the robot's."""
    return group_of(name) if name in COLLIDING_GEOMS else "terrain box"


def candidate_pairs(env: Env) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo-Warp's broadphase candidates for the env's current state: (n, 2) geom pairs and their worlds."""
    model, data = env.sim.wp_model, env.sim.wp_data
    with wp.ScopedDevice(env.sim.wp_device):
        context = collision_driver.create_collision_context(data.naconmax)
        data.ncollision.zero_()
        collision_driver.nxn_broadphase(model, data, context, None)
        count = int(data.ncollision.numpy()[0])
        return context.collision_pair.numpy()[:count], context.collision_worldid.numpy()[:count]


def half_extents(geom_type: int, size: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Half extents of the geom's bounding box along the axes of a frame it is rotated by ``rotation`` in:
    exact for the robot's spheres, boxes and cylinders, as MuJoCo-Warp's support functions give them."""
    if geom_type == mujoco.mjtGeom.mjGEOM_SPHERE:
        return np.full(3, size[0])
    if geom_type == mujoco.mjtGeom.mjGEOM_BOX:
        return np.abs(rotation) @ size
    if geom_type == mujoco.mjtGeom.mjGEOM_CYLINDER:
        axis = rotation[:, 2]
        return np.abs(axis) * size[1] + size[0] * np.sqrt(np.clip(1.0 - axis**2, 0.0, 1.0))
    raise ValueError(f"geom type {geom_type} is not a sphere, box or cylinder")


def prisms_to_gjk(
    mj_model: mujoco.MjModel,
    hfield: int,
    size: np.ndarray,
    geom_type: int,
    position: np.ndarray,
    rotation: np.ndarray,
    margin: float,
) -> int:
    """How many prisms of heightfield ``hfield`` MuJoCo-Warp runs GJK on for a geom at ``position`` /
    ``rotation`` in the field's frame: 0 when the geom's box misses the field's, else the prisms of the cells
    under the geom whose top reaches the geom's lowest point, cells and triangles in the kernel's order."""
    field = mj_model.hfield_size[hfield]
    rows, cols = int(mj_model.hfield_nrow[hfield]), int(mj_model.hfield_ncol[hfield])
    extent = half_extents(geom_type, size, rotation)
    low, high = position - extent, position + extent
    if (
        low[0] - margin > field[0]
        or high[0] + margin < -field[0]
        or low[1] - margin > field[1]
        or high[1] + margin < -field[1]
        or low[2] - margin > field[2]
        or high[2] + margin < -field[3]
    ):
        return 0
    x_scale, y_scale = 0.5 * (cols - 1) / field[0], 0.5 * (rows - 1) / field[1]
    col_min = max(0, int(np.floor((low[0] + field[0]) * x_scale)))
    col_max = min(cols - 1, int(np.ceil((high[0] + field[0]) * x_scale)))
    row_min = max(0, int(np.floor((low[1] + field[1]) * y_scale)))
    row_max = min(rows - 1, int(np.ceil((high[1] + field[1]) * y_scale)))
    start = mj_model.hfield_adr[hfield]
    heights = mj_model.hfield_data[start : start + rows * cols].reshape(rows, cols) * field[2] + margin
    count = 0
    for r in range(row_min, row_max):
        for c in range(col_min + 1, col_max + 1):
            # A cell's two triangles: (r, c-1), (r+1, c-1), (r, c) and (r+1, c-1), (r, c), (r+1, c).
            first = max(heights[r, c - 1], heights[r + 1, c - 1], heights[r, c])
            second = max(heights[r + 1, c - 1], heights[r, c], heights[r + 1, c])
            count += int(first >= low[2]) + int(second >= low[2])
    return count


def count_step(env: Env, names: list[str], totals: dict[str, Counter[str]], longest: Counter[str]) -> None:
    """Add one state's candidates, prisms and heightfield contacts to ``totals`` (and each contact to
    "contact pairs" by whether its candidate had a prism to GJK), the longest prism run to ``longest``."""
    mj_model = env.sim.mj_model
    model, data = env.sim.wp_model, env.sim.wp_data
    pairs, worlds = candidate_pairs(env)
    xpos, xmat = data.geom_xpos.numpy(), data.geom_xmat.numpy()
    dataid, margins = model.geom_dataid.numpy(), model.geom_margin.numpy()
    working: set[tuple] = set()
    for (g1, g2), world in zip(pairs.tolist(), worlds.tolist(), strict=True):
        if mj_model.geom_type[g2] == mujoco.mjtGeom.mjGEOM_HFIELD:
            g1, g2 = g2, g1
        if mj_model.geom_type[g1] != mujoco.mjtGeom.mjGEOM_HFIELD:
            first, second = sorted((describe(names[g1]), describe(names[g2])))
            totals["other candidates"][f"{first} – {second}"] += 1
            continue
        hfield = int(dataid[world % dataid.shape[0], g1])
        group = group_of(names[g2])
        totals["candidates"][group] += 1
        frame = xmat[world, g1].reshape(3, 3)
        position = frame.T @ (xpos[world, g2] - xpos[world, g1])
        rotation = frame.T @ xmat[world, g2].reshape(3, 3)
        margin = float(margins[world % margins.shape[0], g1] + margins[world % margins.shape[0], g2])
        prisms = prisms_to_gjk(
            mj_model, hfield, mj_model.geom_size[g2], int(mj_model.geom_type[g2]), position, rotation, margin
        )
        totals["prisms to GJK"][group] += prisms
        longest[group] = max(longest[group], prisms)
        if prisms:
            working.add((world, g1, g2))
    # The contacts of this same state: the env's own are from its last physics step's positions.
    with wp.ScopedDevice(env.sim.wp_device):
        mjw.collision(model, data)
    count = int(data.nacon.numpy()[0])
    for world, (g1, g2) in zip(
        data.contact.worldid.numpy()[:count].tolist(), data.contact.geom.numpy()[:count].tolist(), strict=True
    ):
        if mj_model.geom_type[g2] == mujoco.mjtGeom.mjGEOM_HFIELD:
            g1, g2 = g2, g1
        if mj_model.geom_type[g1] == mujoco.mjtGeom.mjGEOM_HFIELD:
            totals["contacts"][group_of(names[g2])] += 1
            totals["contact pairs"][str((world, g1, g2) in working)] += 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=os.path.join(ROOT, "results", "anymal_rough", "asap_s42"))
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--steps", type=int, default=100, help="env steps of the policy")
    p.add_argument("--out", help="JSON file for the figures")
    args = p.parse_args(argv)
    policy = load_policy(args.checkpoint, num_envs=args.num_envs, device="cpu")
    env = policy.env
    names = [
        mujoco.mj_id2name(env.sim.mj_model, mujoco.mjtObj.mjOBJ_GEOM, i) or f"geom{i}"
        for i in range(env.sim.mj_model.ngeom)
    ]
    totals: dict[str, Counter[str]] = {
        k: Counter() for k in ("candidates", "prisms to GJK", "contacts", "contact pairs", "other candidates")
    }
    longest: Counter[str] = Counter()
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(args.steps):
            obs = env.step(policy.act(obs, deterministic=False))[0]
            count_step(env, names, totals, longest)
    samples = args.num_envs * args.steps
    groups = sorted(set(totals["candidates"]) | set(totals["contacts"]))
    work = sum(totals["prisms to GJK"].values())
    rows = {
        group: {
            "candidates": totals["candidates"][group] / samples,
            "prisms_to_gjk": totals["prisms to GJK"][group] / samples,
            "share_of_prisms": totals["prisms to GJK"][group] / work if work else 0.0,
            "most_prisms_one_candidate": longest[group],
            "contacts": totals["contacts"][group] / samples,
        }
        for group in groups
    }
    report: dict[str, Any] = {
        "command": " ".join(["python benchmarks/hfield_work.py", *(sys.argv[1:] if argv is None else argv)]),
        "date": datetime.date.today().isoformat(),
        "checkpoint": os.path.relpath(policy.checkpoint, ROOT),
        "num_envs": args.num_envs,
        "steps": args.steps,
        "per": "world and env step (the state after its last physics step)",
        "groups": rows,
        "other_candidates": {k: v / samples for k, v in totals["other candidates"].most_common()},
        "heightfield_contacts_from_counted_candidates": totals["contact pairs"]["True"],
        "heightfield_contacts_from_uncounted_candidates": totals["contact pairs"]["False"],
        "terrain_levels_of_the_envs": None
        if env.terrain_levels is None
        else env.terrain_levels.levels.tolist(),
    }
    for group, row in rows.items():
        print(
            f"{group:>13}: candidates {row['candidates']:.2f}, prisms to GJK {row['prisms_to_gjk']:.2f} "
            f"({100 * row['share_of_prisms']:.0f} %), at most {row['most_prisms_one_candidate']} in one "
            f"candidate, contacts {row['contacts']:.2f}",
            flush=True,
        )
    uncounted = report["heightfield_contacts_from_uncounted_candidates"]
    print(f"heightfield contacts from candidates counted with no prism: {uncounted}")
    if args.out:
        write_json(args.out, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
