"""Checks that a faster path computes what the eager one does: recorded env steps, captured updates,
graphed loss regions, and what a failed CUDA capture leaves behind.

Each returns the largest differences (or the outcome) for its caller to judge: the bench writes them
beside its timings before it times anything, and ``tests/`` holds them to tolerances, on the CPU where
the eager stand-ins run (``tests/test_captured_update.py``) and on CUDA (``tests/test_on_gpu.py``).
"""

from __future__ import annotations

from typing import Any

import torch
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.storage import RolloutStorage

import tasks
from asap_robotics.rl.captured_update import CaptureFailed, CudaGraphRecorder
from asap_robotics.timing import fill_rollout


def copy_rollout(source: RolloutStorage, target: RolloutStorage) -> None:
    """Copy a filled rollout storage into another of the same layout."""
    for key in source.observations.keys():  # noqa: SIM118 (a TensorDict)
        target.observations[key].copy_(source.observations[key])
    for name in ("actions", "rewards", "dones", "values", "actions_log_prob", "returns", "advantages"):
        getattr(target, name).copy_(getattr(source, name))
    if target.distribution_params is None:  # created by the first transition the target records
        target.distribution_params = tuple(p.clone() for p in source.distribution_params)  # type: ignore[union-attr]
    else:  # in place, as the storage itself writes them: a recorded update reads them where they are
        for mine, theirs in zip(target.distribution_params, source.distribution_params, strict=True):  # type: ignore[arg-type]
            mine.copy_(theirs)
    target.step = source.step


def update_difference(eager: OnPolicyRunner, captured: OnPolicyRunner, seed: int = 0) -> dict[str, float]:
    """Largest differences after one update of one algorithm in the eager loop (``eager``) and on the
    captured path (``captured``), from the same weights, rollout (``eager``'s, filled here) and random
    state: of the mean losses (relative), of the actor's and critic's parameters, and of the learning rate.

    On CUDA the captured update warms up, records its graph and replays it within this one update, so all
    three ways a captured step runs are compared.
    """
    captured.alg.actor.load_state_dict(eager.alg.actor.state_dict())
    captured.alg.critic.load_state_dict(eager.alg.critic.state_dict())
    fill_rollout(eager)
    copy_rollout(eager.alg.storage, captured.alg.storage)
    losses = []
    for runner in (eager, captured):
        torch.manual_seed(seed)  # the same permutation and perturbations (CAPS, L2C2) for both
        losses.append(runner.alg.update())
    eager_losses, captured_losses = losses
    if eager_losses.keys() != captured_losses.keys():
        raise ValueError(
            f"the two updates log different losses: {list(eager_losses)} vs {list(captured_losses)}"
        )
    loss_difference = max(
        abs(eager_losses[key] - captured_losses[key]) / max(abs(eager_losses[key]), 1e-6)
        for key in eager_losses
    )
    parameter_difference = 0.0
    for model in ("actor", "critic"):
        theirs = dict(getattr(captured.alg, model).named_parameters())
        for name, parameter in getattr(eager.alg, model).named_parameters():
            parameter_difference = max(parameter_difference, (parameter - theirs[name]).abs().max().item())
    return {
        "losses": loss_difference,
        "parameters": parameter_difference,
        "learning_rate": abs(eager.alg.learning_rate - captured.alg.learning_rate),
    }


def step_difference(
    task: str, num_envs: int, device: str, steps: int = 50, **variant: Any
) -> dict[str, float]:
    """Largest difference between an eager env and one built with ``variant`` options, same actions.

    Both are play envs (no observation noise) from the same seed, stepped for fewer steps than the first
    command resample or time-out: the random draws of a step are then all masked out, so the two must
    agree up to float rounding however their random streams differ. Halfway, both double their reward
    weights, as a curriculum would: a recorded step graph must then be recorded again.
    """
    envs = [
        tasks.make_env(task, num_envs, device=device, seed=0, play=True, observation_noise=False, **options)
        for options in ({"capture_step": False, "compile_step": False}, variant)
    ]
    generator = torch.Generator().manual_seed(0)
    obs_diff = reward_diff = 0.0
    for step in range(steps):
        if step == steps // 2:
            for env in envs:
                env.reward_weights.update({name: 2.0 * w for name, w in env.reward_weights.items()})
        actions = torch.randn(num_envs, envs[0].num_actions, generator=generator).to(envs[0].device)
        (obs_a, reward_a, *_), (obs_b, reward_b, *_) = (env.step(actions) for env in envs)
        for group, value in obs_a.items():
            obs_diff = max(obs_diff, (value - obs_b[group]).abs().max().item())
        reward_diff = max(reward_diff, (reward_a - reward_b).abs().max().item())
    return {"max_obs_diff": obs_diff, "max_reward_diff": reward_diff, "steps": steps}


def asap_terms_difference(reference: Any, other: Any, device: str, calls: int = 4) -> dict[str, float]:
    """Largest differences between two ASAP algorithms' loss regions, terms and gradients (of the stacked
    means and predictions), over ``calls`` calls on fresh random mini-batches of one shape: a region
    replayed from graphs records on the first and replays on the others."""
    generator = torch.Generator(device=device).manual_seed(0)
    batch, action_dim = 1024, 7
    worst = {"terms": 0.0, "gradients": 0.0}
    for _ in range(calls):
        stacked = torch.randn(3 * batch, action_dim, device=device, generator=generator)
        predictions = torch.randn(3 * batch, action_dim, device=device, generator=generator)
        valid_t1 = torch.rand(batch, device=device, generator=generator) > 0.2
        valid_t2 = valid_t1 & (torch.rand(batch, device=device, generator=generator) > 0.2)
        results = []
        for alg in (reference, other):
            leaves = [stacked.clone().requires_grad_(), predictions.clone().requires_grad_()]
            terms = alg._asap_losses(*leaves, (0, batch, 2 * batch), valid_t1, valid_t2, "reference", 1e-4)
            terms["smoothness"].backward()
            grads = [leaf.grad for leaf in leaves]
            results.append(
                ({k: v.detach().clone() for k, v in terms.items()}, [g.clone() for g in grads])  # type: ignore[union-attr]
            )
        (terms_a, grads_a), (terms_b, grads_b) = results
        for name in terms_a:
            worst["terms"] = max(worst["terms"], (terms_a[name] - terms_b[name]).abs().max().item())
        for grad_a, grad_b in zip(grads_a, grads_b, strict=True):
            worst["gradients"] = max(worst["gradients"], (grad_a - grad_b).abs().max().item())
    return worst


def failed_capture_check(device: str) -> dict[str, Any]:
    """Record a step that reads a device value on the host, which no CUDA graph can hold, and check the
    recorder's way out: :class:`CaptureFailed`, then eager CUDA work and random draws work, and a later
    recording replays fresh random numbers. Run last: a capture that breaks CUDA breaks what follows."""
    recorder = CudaGraphRecorder(device)
    ones = torch.ones(8, device=device)

    def read_on_host() -> None:
        (ones * 2.0).sum().item()

    try:
        recorder.record(read_on_host)
        outcome = "recorded: a capture that reads on the host should fail"
    except CaptureFailed as failure:
        outcome = f"CaptureFailed ({failure})"
    noise = torch.zeros(8, device=device)

    def draw() -> None:
        noise.copy_(torch.rand(8, device=device))

    recorder.warm_up(draw)
    replay = recorder.record(draw)
    replay()
    first = noise.clone()
    replay()
    return {
        "first_capture": outcome,
        "eager_after": float((ones * 2.0).sum().item()),
        "replayed_draws_differ": bool((noise != first).any().item()),
    }
