"""How far fewer convex-collision iterations move ANYmal's terrain contacts, on the CPU:
``python benchmarks/ccd_fidelity.py --ccd-iterations 20 10 5``.

MuJoCo-Warp collides each foot sphere, foot adapter and leg box with the heightfield tiles by GJK/EPA over
the prisms under it, at most ``opt.ccd_iterations`` iterations (MuJoCo's 35). That narrowphase is most of
ANYmal rough's physics on the GPU (``results/anymal_physics_breakdown_h200.txt``), so fewer iterations are
a lever, if the contacts stay what they are. This drives the task's env (the collision window on) with a
released policy, and after every env step runs MuJoCo-Warp's collision on that same state again at each
iteration count: the contacts are compared with the task's own (35), pair by pair (the same robot and
terrain geoms), as positions, depths and normals. Trajectories are not compared: the robot moves with the
task's contacts only, so every count sees the same states.

The figures are fidelity, not speed: the Warp CPU device runs one core, and the collision times printed
beside them only say whether the count matters at all; the GPU timing is ``collision_window.py``'s job.
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import time
from typing import Any

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import mujoco_warp as mjw  # noqa: E402
import torch  # noqa: E402
import warp as wp  # noqa: E402

from asap_robotics.env import Env  # noqa: E402
from asap_robotics.evaluate import load_policy  # noqa: E402
from asap_robotics.files import write_json  # noqa: E402

Contacts = dict[tuple[int, int, int], np.ndarray]
"""(world, geom 1, geom 2) -> (n, 7) rows: position (3), depth (1), normal (3), in MuJoCo-Warp's order."""


def collide(env: Env, ccd_iterations: int) -> tuple[Contacts, float]:
    """The contacts of the env's current state at ``ccd_iterations``, and the collision's wall time."""
    model, data = env.sim.wp_model, env.sim.wp_data
    task_iterations = model.opt.ccd_iterations
    model.opt.ccd_iterations = ccd_iterations
    try:
        with wp.ScopedDevice(env.sim.wp_device):
            wp.synchronize()
            start = time.perf_counter()
            mjw.collision(model, data)
            wp.synchronize()
            seconds = time.perf_counter() - start
    finally:
        model.opt.ccd_iterations = task_iterations
    count = int(data.nacon.numpy()[0])
    rows = np.concatenate(
        [
            data.contact.pos.numpy()[:count],
            data.contact.dist.numpy()[:count, None],
            data.contact.frame.numpy()[:count, 0],  # the frame's first row is the contact normal
        ],
        axis=1,
    )
    keys = np.concatenate([data.contact.worldid.numpy()[:count, None], data.contact.geom.numpy()[:count]], 1)
    grouped: dict[tuple[int, int, int], list[np.ndarray]] = {}
    for key, row in zip(map(tuple, keys.tolist()), rows, strict=True):
        grouped.setdefault(key, []).append(row)
    return {key: np.stack(value) for key, value in grouped.items()}, seconds


def differences(reference: Contacts, other: Contacts) -> dict[str, Any]:
    """Pairs touching in one and not the other, contacts of a pair in a different number, and over the
    pairs with equal counts the largest position, depth and normal differences (each contact matched to
    its nearest reference contact of the pair)."""
    only_reference = [k for k in reference if k not in other]
    only_other = [k for k in other if k not in reference]
    other_count = 0
    position, depth, normal = [], [], []
    for key, ref in reference.items():
        if key not in other:
            continue
        rows = other[key]
        if len(rows) != len(ref):
            other_count += 1
            continue
        for row in rows:
            nearest = ref[np.argmin(np.linalg.norm(ref[:, :3] - row[:3], axis=1))]
            position.append(np.linalg.norm(nearest[:3] - row[:3]))
            depth.append(abs(nearest[3] - row[3]))
            normal.append(np.linalg.norm(nearest[4:] - row[4:]))
    return {
        "pairs": len(reference),
        "pairs_only_at_reference": len(only_reference),
        "pairs_only_here": len(only_other),
        "pairs_with_other_contact_counts": other_count,
        "position": np.asarray(position),
        "depth": np.asarray(depth),
        "normal": np.asarray(normal),
    }


def summarize(found: list[dict[str, Any]], seconds: list[float]) -> dict[str, Any]:
    position = np.concatenate([f["position"] for f in found])
    depth = np.concatenate([f["depth"] for f in found])
    normal = np.concatenate([f["normal"] for f in found])

    def spread(values: np.ndarray) -> dict[str, float]:
        if values.size == 0:
            return {"max": 0.0, "p99_9": 0.0, "mean": 0.0}
        return {
            "max": float(values.max()),
            "p99_9": float(np.percentile(values, 99.9)),
            "mean": float(values.mean()),
        }

    totals = {
        key: int(sum(f[key] for f in found))
        for key in ("pairs", "pairs_only_at_reference", "pairs_only_here", "pairs_with_other_contact_counts")
    }
    return {
        **totals,
        "contacts_compared": int(position.size),
        "position_m": spread(position),
        "depth_m": spread(depth),
        "normal": spread(normal),
        "contacts_over_1e-4_m_depth_difference": int((depth > 1e-4).sum()),
        "collision_ms_cpu": 1e3 * float(np.median(seconds)),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=os.path.join(ROOT, "results", "anymal_rough", "asap_s42"))
    p.add_argument("--ccd-iterations", nargs="+", type=int, default=[20, 10, 5])
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--steps", type=int, default=200, help="env steps of the policy")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", help="JSON file for the figures")
    args = p.parse_args(argv)
    for count in args.ccd_iterations:
        if count < 1:
            raise SystemExit(f"error: --ccd-iterations must be at least 1, got {count}")
    policy = load_policy(args.checkpoint, num_envs=args.num_envs, device=args.device)
    env = policy.env
    reference_iterations = int(env.sim.wp_model.opt.ccd_iterations)
    found: dict[int, list[dict[str, Any]]] = {n: [] for n in args.ccd_iterations}
    seconds: dict[int, list[float]] = {n: [] for n in [reference_iterations, *args.ccd_iterations]}
    obs = env.get_observations()
    with torch.inference_mode():
        for step in range(args.steps):
            obs = env.step(policy.act(obs, deterministic=False))[0]
            reference, took = collide(env, reference_iterations)
            seconds[reference_iterations].append(took)
            for count in args.ccd_iterations:
                contacts, took = collide(env, count)
                seconds[count].append(took)
                found[count].append(differences(reference, contacts))
            if (step + 1) % 50 == 0:
                print(f"step {step + 1} of {args.steps}", flush=True)
    report = {
        "command": " ".join(["python benchmarks/ccd_fidelity.py", *(sys.argv[1:] if argv is None else argv)]),
        "date": datetime.date.today().isoformat(),
        "task": policy.task,
        "checkpoint": os.path.relpath(policy.checkpoint, ROOT),
        "num_envs": args.num_envs,
        "steps": args.steps,
        "device": args.device,
        "reference_ccd_iterations": reference_iterations,
        "reference_collision_ms_cpu": 1e3 * float(np.median(seconds[reference_iterations])),
        "variants": {str(n): summarize(found[n], seconds[n]) for n in args.ccd_iterations},
        "overflows": env.report_overflows(),
    }
    for count, row in report["variants"].items():
        print(
            f"ccd_iterations {count:>3}: pairs {row['pairs']}, lost {row['pairs_only_at_reference']}, new "
            f"{row['pairs_only_here']}, other counts {row['pairs_with_other_contact_counts']}; max |Δpos| "
            f"{row['position_m']['max']:.2e} m, max |Δdepth| {row['depth_m']['max']:.2e} m, max |Δnormal| "
            f"{row['normal']['max']:.2e}; collision {row['collision_ms_cpu']:.1f} ms "
            f"({reference_iterations}: {report['reference_collision_ms_cpu']:.1f})",
            flush=True,
        )
    if args.out:
        write_json(args.out, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
