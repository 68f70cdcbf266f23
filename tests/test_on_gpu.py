"""What only a GPU can check: CUDA graphs replay what the eager code computes.

The CPU suite runs every one of these code paths eagerly (a recorder that returns the step unchanged
stands in for the graph, see ``tests/test_captured_update.py``); the recording itself, its replay and the
way out of a failed capture exist only on CUDA. These tests are marked ``gpu`` and skipped without a CUDA
device; on a card ``python -m pytest -m gpu`` runs them (``python benchmarks/device_session.py gpu-tests``
in a GPU session). The bench makes the same checks before it times anything and writes their figures.

Tolerances: a recorded step and the eager one run the same kernels on the same inputs, so the env step
agrees to float32 rounding; the captured update uses the fused Adam kernel where rsl-rl steps Adam tensor
by tensor, and the bench measured losses within 1.5e-5 (relative) and parameters within 7.4e-7 on four
tasks at their reference world counts on an H100.
"""

from __future__ import annotations

import os

import mujoco_warp as mjw
import pytest
import torch
import warp as wp

import tasks
from asap_robotics import bench, equivalence
from asap_robotics.heightfield_collision import contact_rows
from asap_robotics.rl.runner import Runner

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device"),
]

DEVICE = os.environ.get("ASAP_ROBOTICS_GPU_TEST_DEVICE", "cuda:0")
"""The device under test; the variable exists so that the file's code paths can be run on the CPU by hand
(``ASAP_ROBOTICS_GPU_TEST_DEVICE=cpu``, with the skip removed), where nothing is recorded."""

WORLDS = 256


@pytest.mark.parametrize("task", ["reach", "anymal_rough"])
def test_the_recorded_env_step_is_the_eager_step(task: str) -> None:
    """Reach (the arm tasks' terms) and ANYmal rough (terrain, collision window, height scan, contact
    sensors, curriculum): one recorded graph against the eager step, through a change of reward weights
    that forces a new recording."""
    difference = equivalence.step_difference(
        task, WORLDS, DEVICE, steps=30, capture_step=True, compile_step=False
    )
    assert difference["max_obs_diff"] <= 1e-5 and difference["max_reward_diff"] <= 1e-6, difference


@pytest.mark.parametrize(
    ("eager", "captured"),
    [
        ("ppo_eager", "ppo_captured"),
        ("asap_eager", "asap_captured"),
        ("asap_eager_trajectories", "asap_captured_trajectories"),
    ],
)
def test_the_captured_update_is_the_eager_update_on_a_task(eager: str, captured: str) -> None:
    """One update of reach's PPO and ASAP from the same weights, rollout and seed: the captured one warms
    up, records and replays within it, and lands where the eager loop does."""
    env = tasks.make_env("reach", WORLDS, device=DEVICE, seed=0)

    def runner(variant: str) -> Runner:
        cfg = bench.update_variant_cfg("reach", bench.UPDATE_VARIANTS[variant])
        return Runner(env, cfg, log_dir=None, device=DEVICE)

    eager_runner, captured_runner = runner(eager), runner(captured)
    difference = equivalence.update_difference(eager_runner, captured_runner, seed=3)
    if DEVICE.startswith("cuda"):
        assert captured_runner.alg._captured_update.runs_as == "cuda_graph"
    assert difference["losses"] <= 1e-4 and difference["parameters"] <= 1e-5, difference
    assert difference["learning_rate"] <= 1e-12, difference


def test_the_graphed_asap_terms_are_the_compiled_ones() -> None:
    """ASAP's loss region replayed from its CUDA graphs against the same region compiled, on fresh
    mini-batches: the first call records, the later ones replay."""
    env = tasks.make_env("reach", 16, device=DEVICE, seed=0)
    graphed, compiled = (
        Runner(env, bench.update_variant_cfg("reach", variant), log_dir=None, device=DEVICE).alg
        for variant in (
            bench.UPDATE_VARIANTS["asap_eager"],
            bench.COMPILED_TERMS_VARIANTS["asap_compiled_terms"],
        )
    )
    difference = equivalence.asap_terms_difference(graphed, compiled, DEVICE)
    assert difference["terms"] <= 1e-5 and difference["gradients"] <= 1e-5, difference


def test_heightfield_prisms_side_by_side_make_the_contacts_one_after_another_makes() -> None:
    """ANYmal's per-prism heightfield collision with each geom type's prisms on a stream of its own against
    the same launches on one stream, on the same state: the same contacts, to the bit. The buffer's order
    comes from atomics on a card, so the rows are compared sorted."""
    env = tasks.make_env(
        "anymal_rough", WORLDS, device=DEVICE, seed=0, capture_step=False, compile_step=False
    )
    generator = torch.Generator(device=env.device).manual_seed(0)
    for _ in range(20):
        env.step(0.5 * torch.randn(WORLDS, env.num_actions, device=env.device, generator=generator))
    collision = env.sim.hfield_collision
    assert collision is not None
    side_streams = collision._side_streams
    if DEVICE.startswith("cuda"):
        assert side_streams is not None and len(side_streams.streams) == len(collision.other_types) - 1
    rows = []
    try:
        for streams in (side_streams, None):
            collision._side_streams = streams
            with wp.ScopedDevice(env.sim.wp_device):
                mjw.collision(env.sim.wp_model, env.sim.wp_data)
            rows.append(
                sorted(
                    (world, g1, g2, *values.tolist())
                    for world, g1, g2, _, values in contact_rows(env.sim.wp_data)
                )
            )
    finally:
        collision._side_streams = side_streams
    side_by_side, one_after_another = rows
    assert len(side_by_side) > WORLDS  # the feet stand on the terrain
    assert side_by_side == one_after_another


def test_a_failed_capture_leaves_cuda_usable() -> None:
    """Run last in this file: a capture that broke CUDA would break what follows it."""
    outcome = equivalence.failed_capture_check(DEVICE)
    assert outcome["first_capture"].startswith("CaptureFailed"), outcome
    assert outcome["eager_after"] == 16.0
    assert outcome["replayed_draws_differ"]
