"""Timers of the env, the physics, the update and the training loop, on the CPU or one GPU.

Each returns seconds (or milliseconds, or env steps/s) of one thing measured in place, with the device's
queued work waited for around the timed span; :mod:`asap_robotics.bench` builds its rows from them, and
the scripts under ``benchmarks/`` time their own variants with them.
"""

from __future__ import annotations

import contextlib
import io
import os
import platform
import time
import warnings
from collections.abc import Callable
from typing import Any

import torch
import warp as wp
from rsl_rl.runners import OnPolicyRunner

from asap_robotics.env import Env
from asap_robotics.rl.runner import Runner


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
    """The env step's ``decimation`` bare MuJoCo-Warp steps of all its worlds (``Simulation.physics_steps``),
    recorded as one graph."""
    sim = env.sim
    with wp.ScopedDevice(sim.wp_device):
        sim.physics_steps()  # kernels loaded before the capture
        with wp.ScopedCapture() as capture:
            sim.physics_steps()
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


def rollout_step(runner: Runner) -> None:
    """One step of rsl-rl's collection loop: act, env step, record (what runs num_steps_per_env times)."""
    with torch.inference_mode():
        obs = runner.env.get_observations()
        actions = runner.alg.act(obs)
        obs, rewards, dones, extras = runner.env.step(actions)
        runner.alg.process_env_step(obs, rewards, dones, extras)
        runner.logger.process_env_step(rewards, dones, extras)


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


def device_name(device: str) -> str:
    if device.startswith("cuda"):
        return torch.cuda.get_device_name(device)
    return f"cpu ({platform.processor() or platform.machine()}, {os.cpu_count()} cores; Warp CPU device)"
