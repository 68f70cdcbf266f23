"""Throughput benchmark: ``python -m asap_robotics.bench [--tasks reach] [--num-envs 4096 reach=1024,8192]``.

For each task and world count (by default the task's reference count, ``tasks.get(task).num_envs``) it
measures, on one device:

(a) raw physics: ``decimation`` MuJoCo-Warp steps of the task's model, recorded as one graph — the limit,
    replayed from the states the env step leaves under random actions (the solver's iterations depend on
    the state) and, for reference, back to back from rest;
(b) the full env step (physics × decimation + actions, observations, rewards, terminations, resets),
    eagerly and, with ``--step-graph``, recorded as one CUDA graph; ``--compile-step`` runs the step's
    torch part through ``torch.compile`` (either mode is first checked against the eager step, unless
    ``--no-step-check``);
(c) policy inference: one rollout ``act`` (actor + critic + sampling) and the deterministic actor alone;
(d) one update per iteration (the task's epochs and mini-batches) on a real rollout: rsl-rl's PPO as it
    ships, and PPO and ASAP in the loop users train with (SmoothPPO's), each eagerly (mini-batch by
    mini-batch) and captured (every mini-batch step one CUDA-graph replay; on the CPU the same step run
    eagerly), after a check that the captured update computes the eager one's losses, parameters and
    learning rate (``captured_vs_eager``); PPO and ASAP captured also with whole-trajectory mini-batches
    (``mini_batch_layout="trajectories"``, ASAP's checked against its eager loop too); with
    ``--compiled-terms`` (CUDA) also ASAP with its terms compiled, in the eager loop instead of graphed and
    inside the captured step;
(e) training throughput: env steps/s of ``Runner.learn`` itself (tensorboard writer, checkpoints, the
    per-iteration log) for PPO and ASAP on the defaults (captured update on CUDA), in the eager loop and
    with whole-trajectory mini-batches,
    timed from one iteration's log to the next after warm-up iterations, beside the collection-only rate
    (rollouts with the logger's bookkeeping, no update).

On CUDA it also counts the host synchronizations torch reports during an eager env step, a rollout step
and one update of each path, splits the GPU time of an eager step into Warp (physics) and torch kernels,
and, after all rows, checks that a failed capture of an update step leaves CUDA usable.

It prints two tables (the measurements; training throughput beside published reference points) and writes
JSON. Throughputs count env steps (one env step = ``decimation`` physics steps of one world); ``env/raw`` is
the full env step's throughput over the raw physics' on the env's states, ``env/raw at rest`` over the raw
physics' at rest.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import json
import os
import platform
import tempfile
import time
import warnings
from collections.abc import Callable
from typing import Any

import torch
import warp as wp
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.storage import RolloutStorage
from torch.utils.tensorboard import SummaryWriter

import tasks
from asap_robotics import cli
from asap_robotics.env import Env
from asap_robotics.files import write_json
from asap_robotics.rl.captured_update import CaptureFailed, CudaGraphRecorder
from asap_robotics.rl.config import train_cfg
from asap_robotics.rl.runner import Runner
from asap_robotics.sim import resolve_device


def synchronize(device: str) -> None:
    """Wait for the GPU's queued work on ``device`` (nothing to wait for on the CPU)."""
    if device.startswith("cuda"):
        torch.cuda.synchronize(device)


def timed(fn: Callable[[], Any], device: str, repeats: int, warmup: int = 2) -> float:
    """Mean seconds per call of ``fn`` over ``repeats`` calls, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    synchronize(device)
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    synchronize(device)
    return (time.perf_counter() - start) / repeats


def record_raw_physics(env: Env) -> wp.Graph:
    """``decimation`` bare MuJoCo-Warp steps of all the env's worlds, recorded as one graph."""
    sim = env.sim
    with wp.ScopedDevice(sim.wp_device):

        def substeps() -> None:
            for _ in range(sim.substeps):
                sim.physics_step()

        substeps()  # kernels loaded before the capture
        with wp.ScopedCapture() as capture:
            substeps()
    return capture.graph


def raw_physics_seconds(env: Env, graph: wp.Graph, repeats: int) -> float:
    """Seconds per replay of the raw physics ``graph``, replayed back to back from the env's current state.

    With nothing changing the controls, the worlds settle and the solver converges in fewer iterations
    than under a policy's actions: this is the raw physics at rest, an optimistic limit.
    """
    with wp.ScopedDevice(env.sim.wp_device):
        return timed(lambda: wp.capture_launch(graph), env.device, repeats)


def raw_physics_on_env_states_seconds(env: Env, graph: wp.Graph, repeats: int) -> float:
    """Seconds per replay of the raw physics ``graph``, each from the state an env step just left.

    The env steps with random actions (as the env-step timing does) and each replay starts where that
    step ended: the solver meets the env's own states, contacts and controls, so this is the limit the
    env step can reach. On CUDA, events on torch's stream bracket the replay alone and the replay is
    queued behind the env step, so neither the step nor a launch gap is counted.
    """
    actions = torch.zeros(env.num_envs, env.num_actions, device=env.device)
    on_cuda = env.device.startswith("cuda")
    with wp.ScopedDevice(env.sim.wp_device):
        stream = wp.stream_from_torch(torch.cuda.current_stream(env.device)) if on_cuda else None
        spans: list[tuple[Any, Any]] = []
        total = 0.0
        for i in range(repeats + 2):
            env.step(torch.randn_like(actions))
            if on_cuda:
                start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
                start.record()
                wp.capture_launch(graph, stream=stream)
                end.record()
                if i >= 2:  # as timed(): two calls of warm-up
                    spans.append((start, end))
            else:
                begin = time.perf_counter()
                wp.capture_launch(graph)
                if i >= 2:
                    total += time.perf_counter() - begin
        if on_cuda:
            synchronize(env.device)
            total = sum(start.elapsed_time(end) for start, end in spans) / 1e3
    return total / repeats


def fill_rollout(runner: OnPolicyRunner, bookkeeping: bool = False) -> None:
    """A fresh real rollout of the runner's length, so that the next ``alg.update()`` has data; with
    ``bookkeeping``, the logger's episode bookkeeping of each step too, as in training."""
    alg, env = runner.alg, runner.env
    alg.train_mode()
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(runner.cfg["num_steps_per_env"]):
            actions = alg.act(obs)
            obs, rewards, dones, extras = env.step(actions)
            alg.process_env_step(obs, rewards, dones, extras)
            if bookkeeping:
                runner.logger.process_env_step(rewards, dones, extras)
        alg.compute_returns(obs)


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


def collection_seconds(runner: Runner, rollouts: int) -> float:
    """Seconds per rollout of the training loop's collection (act, env step, record, the logger's
    bookkeeping, returns) with no update in between: the collection-only rate."""
    total = 0.0
    for i in range(rollouts + 1):
        synchronize(runner.env.device)
        start = time.perf_counter()
        fill_rollout(runner, bookkeeping=True)
        synchronize(runner.env.device)
        if i > 0:
            total += time.perf_counter() - start
        runner.alg.storage.clear()
    return total / rollouts


def training_throughput(runner: Runner, warmup_iterations: int, iterations: int) -> dict[str, float]:
    """Env steps/s of ``runner.learn`` (the loop users train with), over ``iterations`` iterations after
    ``warmup_iterations`` (lazy initializations, graph recordings, compilations).

    Timed from one iteration's log call to the next: by then the iteration's update has transferred its
    losses, so its rollout and update have run on the device; the writer's start-up and the final
    checkpoint of ``learn`` stay out.
    """
    if warmup_iterations < 1:
        raise ValueError(f"training_throughput needs at least 1 warm-up iteration, got {warmup_iterations}")
    stamps: list[float] = []
    log = runner.logger.log

    def stamped_log(*args: Any, **kwargs: Any) -> None:
        stamps.append(time.perf_counter())
        log(*args, **kwargs)

    runner.logger.log = stamped_log  # type: ignore[method-assign]
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # the runner's progress lines
            runner.learn(warmup_iterations + iterations)
    finally:
        runner.logger.log = log  # type: ignore[method-assign]
    wall = stamps[-1] - stamps[-1 - iterations]
    steps = iterations * runner.env.num_envs * runner.cfg["num_steps_per_env"]
    return {
        "env_steps_per_s": steps / wall,
        "iteration_ms": 1e3 * wall / iterations,
        "iterations": iterations,
    }


def update_seconds(runner: Runner, repeats: int) -> float:
    """Seconds per ``alg.update()``, each on a fresh real rollout of the runner's length."""
    alg, env = runner.alg, runner.env
    total = 0.0
    for i in range(repeats + 1):
        fill_rollout(runner)
        synchronize(env.device)
        start = time.perf_counter()
        alg.update()
        synchronize(env.device)
        if i > 0:  # the first update pays for lazy initializations
            total += time.perf_counter() - start
    return total / repeats


def inference_ms(runner: Runner, repeats: int) -> tuple[float, float]:
    """Milliseconds of one rollout ``act`` (actor, critic, sampling) and of the deterministic actor."""
    obs = runner.env.get_observations()
    policy = runner.alg.get_policy()
    device = runner.env.device
    with torch.inference_mode():
        act = timed(lambda: runner.alg.act(obs), device, repeats)
        runner.alg.transition.clear()
        actor = timed(lambda: policy(obs), device, repeats)
    return 1e3 * act, 1e3 * actor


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


def host_syncs(fn: Callable[[], Any], device: str) -> int:
    """How many synchronizing CUDA operations torch reports while ``fn`` runs (0 on the CPU)."""
    if not device.startswith("cuda"):
        return 0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            fn()
        finally:
            torch.cuda.set_sync_debug_mode("default")
    return sum("synchroniz" in str(w.message) for w in caught)


def gpu_time_split(env: Env, steps: int = 10) -> dict[str, float]:
    """GPU milliseconds per eager env step in Warp kernels (physics, resets, kinematics) and torch kernels."""
    actions = torch.zeros(env.num_envs, env.num_actions, device=env.device)
    env.step(actions)
    torch.cuda.synchronize(env.device)
    activities = [torch.profiler.ProfilerActivity.CPU, torch.profiler.ProfilerActivity.CUDA]
    with torch.profiler.profile(activities=activities) as profile:
        for _ in range(steps):
            env.step(actions)
        torch.cuda.synchronize(env.device)
    warp_us = torch_us = 0.0
    kernels = 0
    for event in profile.events():
        if event.device_type != torch.autograd.DeviceType.CUDA:
            continue
        kernels += 1
        # Warp names its kernels <name>_cuda_kernel_forward (backward for adjoints)
        if "_cuda_kernel_" in event.name:
            warp_us += event.time_range.elapsed_us()
        else:
            torch_us += event.time_range.elapsed_us()
    return {
        "warp_gpu_ms": warp_us / steps / 1e3,
        "torch_gpu_ms": torch_us / steps / 1e3,
        "kernels_per_step": kernels / steps,
    }


UPDATE_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    # name -> (train.py's --algo, algorithm config overrides)
    "ppo": ("ppo", {"class_name": "rsl_rl.algorithms:PPO"}),  # PPO as rsl-rl ships it
    # SmoothPPO's loop, which every --algo trains in: mini-batch by mini-batch (on CUDA ASAP's terms
    # from their own graphs) ...
    "ppo_eager": ("ppo", {"capture_update": False}),
    "asap_eager": ("asap", {"capture_update": False}),
    # ... and captured, the default on CUDA (on the CPU the same step, eagerly)
    "ppo_captured": ("ppo", {"capture_update": True}),
    "asap_captured": ("asap", {"capture_update": True}),
    # ... and with whole-trajectory mini-batches, where s_{t-1} and s_{t-2} are rows of the s_t pass
    "asap_eager_trajectories": ("asap", {"capture_update": False, "mini_batch_layout": "trajectories"}),
    "ppo_captured_trajectories": ("ppo", {"capture_update": True, "mini_batch_layout": "trajectories"}),
    "asap_captured_trajectories": ("asap", {"capture_update": True, "mini_batch_layout": "trajectories"}),
}

COMPILED_TERMS_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    # ASAP's eager loop with its terms compiled instead of graphed (what the graphs replaced), after a
    # check of both regions against each other (asap_graphs_difference) ...
    "asap_compiled_terms": ("asap", {"capture_update": False, "graph_smoothness": False}),
    # ... and the captured step with the terms compiled inside it: a few fused kernels instead of ~70
    "asap_captured_compiled_terms": ("asap", {"capture_update": True, "compile_smoothness": True}),
}

TRAIN_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    # name -> (--algo, overrides): the defaults users train with, and the eager loop beside them
    "ppo": ("ppo", {}),
    "asap": ("asap", {}),
    "ppo_eager": ("ppo", {"capture_update": False}),
    "asap_eager": ("asap", {"capture_update": False}),
    "ppo_trajectories": ("ppo", {"mini_batch_layout": "trajectories"}),
    "asap_trajectories": ("asap", {"mini_batch_layout": "trajectories"}),
}


def update_variants(device: str, compiled_terms: bool = False) -> dict[str, tuple[str, dict[str, Any]]]:
    """:data:`UPDATE_VARIANTS`, plus on CUDA with ``compiled_terms`` :data:`COMPILED_TERMS_VARIANTS`."""
    if compiled_terms and device.startswith("cuda"):
        return {**UPDATE_VARIANTS, **COMPILED_TERMS_VARIANTS}
    return dict(UPDATE_VARIANTS)


def asap_terms_difference(reference: Any, other: Any, device: str, calls: int = 4) -> dict[str, float]:
    """Largest differences between two ASAP algorithms' loss regions, terms and gradients (of the inputs
    and of the predictor head), over ``calls`` calls on fresh random mini-batches of one shape: a region
    replayed from graphs records on the first and replays on the others."""
    generator = torch.Generator(device=device).manual_seed(0)
    batch, hidden_dim, action_dim = 1024, 64, 7
    head = torch.nn.Linear(hidden_dim, action_dim, device=device)
    heads = [copy.deepcopy(head), copy.deepcopy(head)]  # one per algorithm, kept across calls
    worst = {"terms": 0.0, "gradients": 0.0}
    for _ in range(calls):
        stacked = torch.randn(3 * batch, action_dim, device=device, generator=generator)
        hidden = torch.randn(3 * batch, hidden_dim, device=device, generator=generator)
        valid_t1 = torch.rand(batch, device=device, generator=generator) > 0.2
        valid_t2 = valid_t1 & (torch.rand(batch, device=device, generator=generator) > 0.2)
        results = []
        for alg, predictor in zip((reference, other), heads, strict=True):
            leaves = [stacked.clone().requires_grad_(), hidden.clone().requires_grad_()]
            predictor.zero_grad(set_to_none=True)
            terms = alg._asap_losses(
                *leaves, predictor, (0, batch, 2 * batch), valid_t1, valid_t2, "reference", 1e-4
            )
            terms["smoothness"].backward()
            grads = [leaves[0].grad, leaves[1].grad, predictor.weight.grad, predictor.bias.grad]
            results.append(
                ({k: v.detach().clone() for k, v in terms.items()}, [g.clone() for g in grads])  # type: ignore[union-attr]
            )
        (terms_a, grads_a), (terms_b, grads_b) = results
        for name in terms_a:
            worst["terms"] = max(worst["terms"], (terms_a[name] - terms_b[name]).abs().max().item())
        for grad_a, grad_b in zip(grads_a, grads_b, strict=True):
            worst["gradients"] = max(worst["gradients"], (grad_a - grad_b).abs().max().item())
    return worst


def update_variant_cfg(task: str, variant: tuple[str, dict[str, Any]]) -> dict[str, Any]:
    """The runner config of ``task`` for one ``(algo, overrides)`` of :data:`UPDATE_VARIANTS`."""
    algo, overrides = variant
    cfg = train_cfg(tasks.get(task).agent_config(), algo, overrides)
    cfg["task"] = task
    return cfg


def bench_task(
    task: str,
    num_envs: int,
    device: str,
    repeats: int,
    step_graph: bool = False,
    compile_step: bool = False,
    train_iterations: int = 0,
    compiled_terms: bool = False,
) -> dict[str, Any]:
    env = tasks.make_env(
        task, num_envs, device=device, seed=0, capture_step=step_graph, compile_step=compile_step
    )
    row: dict[str, Any] = {
        "task": task,
        "num_envs": num_envs,
        "decimation": env.cfg.sim.decimation,
        "compile_step": compile_step,
    }
    row.update(env_measurements(env, repeats))
    row.update(update_measurements(env, task, repeats, compiled_terms))
    if train_iterations > 0:
        row.update(training_measurements(env, task, train_iterations))
    return row


def env_measurements(env: Env, repeats: int) -> dict[str, Any]:
    """(a) and (b): raw physics, the env step (eager and as configured), its eager profile."""
    num_envs = env.num_envs
    row: dict[str, Any] = {}
    raw_graph = record_raw_physics(env)
    row["raw_at_rest_env_steps_per_s"] = num_envs / raw_physics_seconds(env, raw_graph, repeats)

    actions = torch.zeros(num_envs, env.num_actions, device=env.device)
    captured = env.capture_step

    def step() -> None:
        env.step(torch.randn_like(actions))

    env.capture_step = False
    row["eager_env_steps_per_s"] = num_envs / timed(step, env.device, repeats)
    env.capture_step = captured
    # The warm-up covers the eager steps before the capture and the capture itself, which the timed
    # loop would otherwise average in.
    row["env_steps_per_s"] = (
        num_envs / timed(step, env.device, repeats, warmup=env._eager_steps_before_capture + 3)
        if captured
        else row["eager_env_steps_per_s"]
    )
    row["step_graph"] = captured
    row["raw_env_steps_per_s"] = num_envs / raw_physics_on_env_states_seconds(env, raw_graph, repeats)
    row["env_over_raw"] = row["env_steps_per_s"] / row["raw_env_steps_per_s"]
    row["env_over_raw_at_rest"] = row["env_steps_per_s"] / row["raw_at_rest_env_steps_per_s"]

    # Eager profile of the step: where the time goes when it is not one graph.
    env.capture_step = False
    physics = timed(env.sim.step, env.device, repeats)
    mask = torch.zeros(num_envs, dtype=torch.bool, device=env.device)
    reset = timed(lambda: env._reset(mask), env.device, repeats)
    row["profile_ms"] = {
        "physics_and_kinematics": 1e3 * physics,
        "reset_pipeline": 1e3 * reset,
        "eager_step": 1e3 * num_envs / row["eager_env_steps_per_s"],
    }
    if env.device.startswith("cuda"):
        try:
            row["profile_ms"].update(gpu_time_split(env))
        except Exception as error:  # the profile explains the figures; it must not cost them
            row["profile_ms"]["error"] = repr(error)[:300]
        row["host_syncs_per_env_step"] = host_syncs(lambda: env.step(torch.randn_like(actions)), env.device)
    env.capture_step = captured
    return row


def update_measurements(env: Env, task: str, repeats: int, compiled_terms: bool) -> dict[str, Any]:
    """(c) and (d): inference, the check of the captured update against the eager one, then the update
    times of every variant and the host synchronizations of one update per path."""
    row: dict[str, Any] = {}
    runners = {
        name: Runner(env, update_variant_cfg(task, variant), log_dir=None, device=env.device)
        for name, variant in update_variants(env.device, compiled_terms).items()
    }
    row["act_ms"], row["actor_ms"] = inference_ms(runners["ppo"], repeats)
    # A captured update that computes something else is no speed-up: the check comes first.
    row["captured_vs_eager"] = {
        algo: update_difference(runners[f"{algo}_eager"], runners[f"{algo}_captured"])
        for algo in ("ppo", "asap")
    }
    row["captured_vs_eager"]["asap_trajectories"] = update_difference(
        runners["asap_eager_trajectories"], runners["asap_captured_trajectories"]
    )
    row["update_paths"] = {
        name: captured.runs_as
        for name, runner in runners.items()
        if (captured := getattr(runner.alg, "_captured_update", None)) is not None
    }
    if "asap_compiled_terms" in runners:
        row["asap_graphs_difference"] = asap_terms_difference(
            runners["asap_eager"].alg, runners["asap_compiled_terms"].alg, env.device
        )
        # Against the eager loop with compiled terms: both runners are still fresh (no optimizer state)
        row["captured_vs_eager"]["asap_compiled_terms"] = update_difference(
            runners["asap_compiled_terms"], runners["asap_captured_compiled_terms"]
        )
    with tempfile.TemporaryDirectory() as logs:
        # With a writer, as in training: the logger's episode bookkeeping runs only then.
        runner = runners["asap_captured"]
        runner.logger.writer = SummaryWriter(logs)
        row["host_syncs_per_rollout_step"] = host_syncs(lambda: rollout_step(runner), env.device)
        runner.logger.writer.close()
        runner.logger.writer = None
        runner.alg.storage.clear()  # the timed updates below start from an empty rollout
    for name, runner in runners.items():
        row[f"{name}_update_ms"] = 1e3 * update_seconds(runner, max(2, repeats // 20))
    algorithm = runners["ppo"].cfg["algorithm"]
    row["mini_batches_per_update"] = algorithm["num_learning_epochs"] * algorithm["num_mini_batches"]
    if env.device.startswith("cuda"):
        row["host_syncs_per_update"] = {}
        for name in ("ppo_captured", "asap_captured", "asap_eager"):
            fill_rollout(runners[name])
            row["host_syncs_per_update"][name] = host_syncs(runners[name].alg.update, env.device)
    for path in ("eager", "captured"):
        row[f"asap_over_ppo_{path}_update"] = row[f"asap_{path}_update_ms"] / row[f"ppo_{path}_update_ms"]
    row["asap_captured_over_rsl_rl_ppo_update"] = row["asap_captured_update_ms"] / row["ppo_update_ms"]
    trajectories = row["asap_captured_trajectories_update_ms"]
    row["asap_over_ppo_captured_trajectories_update"] = (
        trajectories / row["ppo_captured_trajectories_update_ms"]
    )
    # Against PPO as users train it by default (shuffled transitions): what ASAP's switch costs
    row["asap_trajectories_over_ppo_captured_update"] = trajectories / row["ppo_captured_update_ms"]
    if "asap_captured_compiled_terms_update_ms" in row:
        compiled = row["asap_captured_compiled_terms_update_ms"]
        row["asap_compiled_terms_over_ppo_captured_update"] = compiled / row["ppo_captured_update_ms"]
    return row


def training_measurements(env: Env, task: str, iterations: int, warmup: int = 3) -> dict[str, Any]:
    """(e): training throughput of each :data:`TRAIN_VARIANTS` and the collection-only rate beside it.

    The eager variants, whose iterations are the long ones, run a third of ``iterations`` (at least 3).
    """
    row: dict[str, Any] = {"train": {}}
    with tempfile.TemporaryDirectory() as logs:
        for name, variant in TRAIN_VARIANTS.items():
            # Its own run folder: tensorboard writer and checkpoints, as train.py's runs have
            runner = Runner(
                env, update_variant_cfg(task, variant), log_dir=os.path.join(logs, name), device=env.device
            )
            timed_iterations = max(3, iterations // 3) if name.endswith("_eager") else iterations
            row["train"][name] = training_throughput(runner, warmup, timed_iterations)
            if name == "ppo":
                steps = env.num_envs * runner.cfg["num_steps_per_env"]
                row["collect_env_steps_per_s"] = steps / collection_seconds(runner, max(2, iterations // 5))
    for figures in row["train"].values():
        figures["over_collect"] = figures["env_steps_per_s"] / row["collect_env_steps_per_s"]
    return row


def rollout_step(runner: Runner) -> None:
    """One step of rsl-rl's collection loop: act, env step, record (what runs num_steps_per_env times)."""
    with torch.inference_mode():
        obs = runner.env.get_observations()
        actions = runner.alg.act(obs)
        obs, rewards, dones, extras = runner.env.step(actions)
        runner.alg.process_env_step(obs, rewards, dones, extras)
        runner.logger.process_env_step(rewards, dones, extras)


def device_name(device: str) -> str:
    if device.startswith("cuda"):
        return torch.cuda.get_device_name(device)
    return f"cpu ({platform.processor() or platform.machine()}, {os.cpu_count()} cores; Warp CPU device)"


def millions(value: float) -> str:
    """A throughput as ``3.41M`` (or ``82k`` below a million)."""
    return f"{value / 1e6:.2f}M" if value >= 1e6 else f"{value / 1e3:.0f}k"


def format_table(rows: list[dict[str, Any]]) -> str:
    """The measurements, one line per task and world count (env steps/s; update times in ms)."""
    head = (
        "| task | envs | raw physics | env step | env/raw | act (ms) | collect | train PPO | train ASAP "
        "| train/collect PPO, ASAP | train PPO, ASAP eager | PPO update eager / captured "
        "| ASAP update eager / captured | ASAP/PPO captured | ASAP/PPO captured, trajectories "
        "| train PPO, ASAP trajectories | rsl-rl PPO update |"
    )
    lines = [head, "|" + "---|" * 17]
    for r in rows:
        train = r.get("train", {})

        def rate(name: str, train: dict[str, Any] = train) -> str:
            return millions(train[name]["env_steps_per_s"]) if name in train else "–"

        ratios = f"{train['ppo']['over_collect']:.2f}, {train['asap']['over_collect']:.2f}" if train else "–"
        collect = millions(r["collect_env_steps_per_s"]) if "collect_env_steps_per_s" in r else "–"
        lines.append(
            f"| {r['task']} | {r['num_envs']} | {millions(r['raw_env_steps_per_s'])} "
            f"| {millions(r['env_steps_per_s'])} | {r['env_over_raw']:.2f} | {r['act_ms']:.2f} | {collect} "
            f"| {rate('ppo')} | {rate('asap')} | {ratios} | {rate('ppo_eager')}, {rate('asap_eager')} "
            f"| {r['ppo_eager_update_ms']:.1f} / {r['ppo_captured_update_ms']:.1f} "
            f"| {r['asap_eager_update_ms']:.1f} / {r['asap_captured_update_ms']:.1f} "
            f"| {r['asap_over_ppo_captured_update']:.2f} "
            f"| {r['asap_over_ppo_captured_trajectories_update']:.2f} "
            f"| {rate('ppo_trajectories')}, {rate('asap_trajectories')} | {r['ppo_update_ms']:.1f} |"
        )
    return "\n".join(lines)


def format_reference_table(rows: list[dict[str, Any]]) -> str:
    """Our training throughput per task at its reference world count, beside the task's
    ``throughput_references`` (comparable tasks elsewhere)."""
    head = (
        "| task | envs | ours: collect | ours: train PPO | ours: train ASAP | reference | its envs, card "
        "| its stepping | its training |"
    )
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        if r["num_envs"] != tasks.get(r["task"]).num_envs or "train" not in r:
            continue
        ours = (
            f"| {r['task']} | {r['num_envs']} | {millions(r['collect_env_steps_per_s'])} "
            f"| {millions(r['train']['ppo']['env_steps_per_s'])} "
            f"| {millions(r['train']['asap']['env_steps_per_s'])} "
        )
        references = tasks.get(r["task"]).throughput_references
        if not references:
            lines.append(ours + "| – | – | – | – |")
        for point in references:
            stepping = millions(point.stepping_env_steps_per_s) if point.stepping_env_steps_per_s else "–"
            lines.append(
                ours + f"| {point.name} ({point.source}) | {point.num_envs}, {point.card} | {stepping} "
                f"| {millions(point.training_env_steps_per_s)} |"
            )
    return "\n".join(lines)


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


def sizes_by_task(
    items: list[str] | None, names: list[str], default: Callable[[str], list[int]]
) -> dict[str, list[int]]:
    """``--num-envs``: ``N`` applies to every task, ``task=N,M`` to that task alone; a task with neither
    runs at ``default(task)``."""
    common: list[int] = []
    per_task: dict[str, list[int]] = {}
    for item in items or []:
        task, _, counts = item.rpartition("=")
        try:
            sizes = [int(count) for count in counts.split(",")]
        except ValueError:
            raise ValueError(f"--num-envs: {item!r} is neither N nor task=N,M") from None
        for size in sizes:
            cli.check_positive("--num-envs", size)
        if not task:
            common += sizes
        elif task not in names:
            raise ValueError(f"--num-envs: {task!r} is not among the --tasks ({', '.join(names)})")
        else:
            per_task[task] = per_task.get(task, []) + sizes
    return {name: per_task.get(name) or common or default(name) for name in names}


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=list(tasks.NAMES), help="registered tasks to measure")
    p.add_argument(
        "--num-envs",
        nargs="+",
        help="world counts: N for every task, task=N,M for one (default: each task's reference count on "
        "a GPU, 64 and 256 on the CPU)",
    )
    p.add_argument("--device", default="auto")
    p.add_argument("--repeats", type=int, help="timed calls per measurement (default: 200 GPU, 20 CPU)")
    p.add_argument(
        "--train-iterations",
        type=int,
        help="timed Runner.learn iterations per training variant, after 3 of warm-up; 0 skips training "
        "(default: 15 GPU, 0 CPU)",
    )
    p.add_argument("--out", help="JSON file to write (default: print only)")
    p.add_argument(
        "--step-graph", action="store_true", help="also time the env step recorded as one CUDA graph"
    )
    p.add_argument(
        "--compile-step", action="store_true", help="run the step's torch part through torch.compile"
    )
    p.add_argument(
        "--no-step-check",
        action="store_true",
        help="skip the check of the recorded or compiled step against the eager one (it builds two more "
        "envs per task, whose first steps compile)",
    )
    p.add_argument(
        "--compiled-terms",
        action="store_true",
        help="also ASAP with its terms compiled, in the eager loop and in the captured step (CUDA)",
    )
    args = p.parse_args(argv)
    device = resolve_device(args.device)
    on_gpu = device.startswith("cuda")
    for name in args.tasks:
        tasks.check(name)
    sizes = sizes_by_task(
        args.num_envs, args.tasks, lambda name: [tasks.get(name).num_envs] if on_gpu else [64, 256]
    )
    repeats = args.repeats or (200 if on_gpu else 20)
    train_iterations = args.train_iterations if args.train_iterations is not None else (15 if on_gpu else 0)
    cli.check_positive("--repeats", repeats)
    rows: list[dict[str, Any]] = []
    checks: dict[str, Any] = {}
    for task in args.tasks:
        if (args.step_graph or args.compile_step) and not args.no_step_check:
            # A graph or a compiled step that computes something else is no speed-up: check it first.
            variant = {"capture_step": args.step_graph, "compile_step": args.compile_step}
            checks[task] = {**variant, **step_difference(task, min(sizes[task]), device, **variant)}
            print(json.dumps({"check": task, **checks[task]}), flush=True)
        for n in sizes[task]:
            start = time.time()
            rows.append(
                bench_task(
                    task,
                    n,
                    device,
                    repeats,
                    args.step_graph,
                    args.compile_step,
                    train_iterations,
                    args.compiled_terms,
                )
            )
            rows[-1]["wall_s"] = time.time() - start
            print(json.dumps(rows[-1]), flush=True)
            if args.out:  # after every row, so that a run cut short still leaves its measurements
                write_report(args.out, device, rows, checks)
    if on_gpu:
        checks["failed_capture"] = failed_capture_check(device)
        print(json.dumps({"check": "failed_capture", **checks["failed_capture"]}), flush=True)
        if args.out:
            write_report(args.out, device, rows, checks)
    print(f"\ndevice: {device_name(device)}\n\n{format_table(rows)}\n\n{format_reference_table(rows)}")
    return 0


def write_report(path: str, device: str, rows: list[dict[str, Any]], checks: dict[str, Any]) -> None:
    report = {
        "device": device_name(device),
        "checks": checks,
        "rows": rows,
        "table": format_table(rows),
        "reference_table": format_reference_table(rows),
    }
    write_json(path, report)


if __name__ == "__main__":
    cli.run(main)
