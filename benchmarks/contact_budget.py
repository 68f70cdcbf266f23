"""Contacts and constraint rows a task's worlds need: ``python benchmarks/contact_budget.py --task lift``.

MuJoCo-Warp allocates ``nconmax × worlds`` contacts (shared) and ``njmax`` constraint rows per world;
what does not fit is dropped. This script builds the task with generous buffers, drives it (random
actions around the default pose, plus, for lift, the scripted grasp of :mod:`asap_robotics.scripted`),
and prints the most contacts and rows any world had after an env step, with a percentile, and whether
any overflow happened at the sizes the task configures. The task's ``SimConfig`` sizes come from its output.

``--checkpoint RUN`` drives the worlds with a trained policy instead (sampled actions, its task's
training env): trained grasps and gaits press harder than random actions, and need more rows. It adds
the share of world-steps whose rows exceed the task's ``njmax``, which the policy's training dropped.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable

import numpy as np
import torch
import warp as wp
from tensordict import TensorDict

import tasks
from asap_robotics.config import EnvConfig
from asap_robotics.env import Env
from asap_robotics.evaluate import load_policy
from asap_robotics.scripted import PickAndLift

ActionSource = Callable[[TensorDict, int], torch.Tensor]
"""The actions of every world at env step ``step``, given the observations before it."""


def per_world_counts(env: Env) -> tuple[np.ndarray, np.ndarray, float]:
    """(contacts, constraint rows) of each world after the last physics substep, and the broadphase's
    candidate pairs per world (they fill the shared contact buffer before the narrowphase keeps the
    contacts; a heightfield's bounding box holds every robot geom, so each is a candidate)."""
    d = env.sim.wp_data
    nacon = int(d.nacon.numpy()[0])
    candidates = int(d.ncollision.numpy()[0]) / env.num_envs
    worlds = wp.to_torch(d.contact.worldid)[:nacon].long().cpu()
    contacts = torch.bincount(worlds, minlength=env.num_envs).numpy()
    # A copy: on the CPU, .cpu().numpy() would share the Warp array's memory, which the next step overwrites.
    return contacts, wp.to_torch(d.nefc).cpu().numpy().copy(), candidates


def random_actions(env: Env, noise: float, scripted: bool, seed: int) -> ActionSource:
    """Lift's scripted grasp first (if ``scripted``), then Gaussian actions of std ``noise``."""
    generator = torch.Generator().manual_seed(seed)
    script = PickAndLift().actions(env) if scripted else []

    def actions(obs: TensorDict, step: int) -> torch.Tensor:
        if step < len(script):
            return script[step]
        return torch.randn(env.num_envs, env.num_actions, generator=generator) * noise

    return actions


def drive(
    env: Env, steps: int, actions: ActionSource
) -> tuple[list[np.ndarray], list[np.ndarray], list[float]]:
    contacts, rows, candidates = [], [], []
    obs = env.get_observations()
    with torch.inference_mode():
        for step in range(steps):
            obs = env.step(actions(obs, step).to(env.device))[0]
            c, r, k = per_world_counts(env)
            contacts.append(c)
            rows.append(r)
            candidates.append(k)
    return contacts, rows, candidates


def generous(cfg: EnvConfig) -> None:
    cfg.sim.nconmax, cfg.sim.njmax = 256, 1024
    cfg.episode_length_s = max(cfg.episode_length_s, 20.0)  # room for the scripted grasp


def drive_policy(
    checkpoint: str, num_envs: int, steps: int, device: str, action_std: float | None = None
) -> dict[str, object]:
    """Rows and contacts a trained policy's worlds need, with generous buffers; and how often its rows
    pass the task's ``njmax``, i.e. how often its training (at that size) dropped rows.

    ``action_std``: the policy's mean action plus Gaussian noise of this std instead of its own (trained,
    small) std; at 1.0, rsl-rl's initial std, it stands in for a policy early in training, which already
    reaches and pushes the object but still explores widely."""
    policy = load_policy(checkpoint, num_envs=num_envs, device=device, configure=generous)
    env = policy.env
    generator = torch.Generator(device=env.device).manual_seed(0)

    def act(obs: TensorDict, step: int) -> torch.Tensor:
        if action_std is None:
            return policy.act(obs, deterministic=False)
        mean = policy.act(obs, deterministic=True)
        return mean + action_std * torch.randn(mean.shape, generator=generator, device=mean.device)

    contacts, rows, _ = drive(env, steps, act)
    c, r = np.stack(contacts), np.stack(rows)
    njmax = tasks.get(policy.task).env_config().sim.njmax
    return {
        "checkpoint": checkpoint,
        "task": policy.task,
        "algo": policy.algo,
        "iteration": policy.iteration,
        "action_std": action_std if action_std is not None else "the policy's own",
        "num_envs": num_envs,
        "steps": steps,
        "max_contacts_per_world": int(c.max()),
        "mean_contacts_per_world": float(c.mean()),
        "max_rows_per_world": int(r.max()),
        "p99_rows_per_world": float(np.percentile(r, 99)),
        "p99_9_rows_per_world": float(np.percentile(r, 99.9)),
        "mean_rows_per_world": float(r.mean()),
        "configured_njmax": njmax,
        "world_steps_over_configured_njmax": float((r > njmax).mean()),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="lift", help=f"one of: {', '.join(tasks.NAMES)}")
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument(
        "--steps", type=int, default=600, help="env steps per phase (random; scripted first for lift)"
    )
    p.add_argument("--noise", type=float, default=1.0, help="std of the random actions")
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--checkpoint",
        nargs="+",
        help="drive with these trained policies (run folders, model_*.pt) instead",
    )
    p.add_argument(
        "--action-std",
        type=float,
        help="with --checkpoint: the mean action plus noise of this std (1.0: like early training)",
    )
    args = p.parse_args(argv)
    if args.checkpoint:
        reports = [
            drive_policy(c, args.num_envs, args.steps, args.device, args.action_std) for c in args.checkpoint
        ]
        print(json.dumps(reports, indent=2))
        return 0
    spec = tasks.get(args.task)
    configured = spec.env_config().sim
    env = tasks.make_env(args.task, args.num_envs, device=args.device, seed=0, configure=generous)
    scripted = args.task == "lift"
    contacts, rows, candidates = drive(env, args.steps, random_actions(env, args.noise, scripted, seed=0))
    overflows = env.report_overflows()
    c, r = np.stack(contacts), np.stack(rows)
    report = {
        "task": args.task,
        "num_envs": args.num_envs,
        "steps": args.steps,
        "scripted_grasp": scripted,
        "max_contacts_per_world": int(c.max()),
        "p99_9_contacts_per_world": float(np.percentile(c, 99.9)),
        "mean_contacts_per_world": float(c.mean()),
        "max_broadphase_candidates_per_world": float(max(candidates)),
        "mean_broadphase_candidates_per_world": float(np.mean(candidates)),
        "max_rows_per_world": int(r.max()),
        "p99_9_rows_per_world": float(np.percentile(r, 99.9)),
        "overflows_with_generous_buffers": overflows,
        "configured": {"nconmax": configured.nconmax, "njmax": configured.njmax},
    }
    # The configured sizes, driven the same way: they must not overflow.
    env = tasks.make_env(
        args.task,
        args.num_envs,
        device=args.device,
        seed=0,
        configure=lambda cfg: setattr(cfg, "episode_length_s", max(cfg.episode_length_s, 12.0)),
    )
    drive(env, args.steps, random_actions(env, args.noise, scripted, seed=0))
    report["overflows_at_configured_sizes"] = env.report_overflows()
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
