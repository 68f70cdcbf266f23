"""The throughput benchmark on the CPU, and the compiled env step it offers against the eager one."""

from __future__ import annotations

import json
import os
import sys

import pytest

from asap_robotics import bench, equivalence


def test_compiled_step_computes_what_the_eager_step_does() -> None:
    difference = equivalence.step_difference("reach", 16, "cpu", steps=30, compile_step=True)
    assert difference["max_obs_diff"] <= 1e-6
    assert difference["max_reward_diff"] <= 1e-6


def test_bench_writes_its_tables(tmp_path) -> None:
    """One reach row with every update variant and the training loop: the captured update (run eagerly on
    the CPU) checked against the eager one first, training throughput beside the collection-only rate."""
    out = tmp_path / "bench.json"
    argv = ["--tasks", "reach", "--num-envs", "16", "--repeats", "2", "--train-iterations", "1"]
    assert bench.main([*argv, "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    (row,) = report["rows"]
    assert row["task"] == "reach" and row["num_envs"] == 16
    for key in ("raw_env_steps_per_s", "env_steps_per_s", "ppo_update_ms", "collect_env_steps_per_s"):
        assert row[key] > 0
    for path in ("eager", "captured"):
        assert row[f"ppo_{path}_update_ms"] > 0 and row[f"asap_over_ppo_{path}_update"] > 0
    # Ratios of rates timed apart: their size is the bench's figure, not the test's (another process on
    # the cores moves it), so the test holds the arithmetic
    assert row["env_over_raw"] == pytest.approx(row["env_steps_per_s"] / row["raw_env_steps_per_s"])
    assert row["update_paths"] == {  # no graphs on the CPU
        "ppo_captured": "eager",
        "asap_captured": "eager",
        "ppo_captured_trajectories": "eager",
        "asap_captured_trajectories": "eager",
    }
    assert row["asap_over_ppo_captured_trajectories_update"] > 0
    for algo in ("ppo", "asap", "asap_trajectories"):
        difference = row["captured_vs_eager"][algo]
        assert difference["losses"] <= 1e-5 and difference["parameters"] <= 1e-6, difference
        assert difference["learning_rate"] == 0.0
    assert set(row["train"]) == {
        "ppo",
        "asap",
        "ppo_eager",
        "asap_eager",
        "ppo_trajectories",
        "asap_trajectories",
    }
    for figures in row["train"].values():
        assert figures["env_steps_per_s"] > 0
        collect = row["collect_env_steps_per_s"]
        assert figures["over_collect"] == pytest.approx(figures["env_steps_per_s"] / collect)
    assert "| reach | 16 |" in report["table"]
    # The reference table takes rows at a task's reference world count only, each beside that task's points
    assert "| reach |" not in report["reference_table"]
    anymal_like = {**row, "task": "anymal_rough", "num_envs": 4096}
    lines = bench.format_reference_table([row, anymal_like]).splitlines()[2:]
    assert len(lines) == 2 and all(line.startswith("| anymal_rough | 4096 |") for line in lines)
    assert "Isaac Lab G1 rough" in lines[0] and "| 82k | 73k |" in lines[1]


def test_bench_sizes_per_task_and_their_errors() -> None:
    names = ["reach", "lift"]
    reference = {"reach": [4096], "lift": [4096]}.__getitem__
    assert bench.sizes_by_task(None, names, reference) == {"reach": [4096], "lift": [4096]}
    reach_sizes = bench.sizes_by_task(["reach=1024,8192"], names, reference)
    assert reach_sizes == {"reach": [1024, 8192], "lift": [4096]}
    assert bench.sizes_by_task(["64", "lift=32"], names, reference) == {"reach": [64], "lift": [32]}
    with pytest.raises(ValueError, match="'anymal_rough' is not among the --tasks"):
        bench.sizes_by_task(["anymal_rough=64"], names, reference)
    with pytest.raises(ValueError, match="'reach=many' is neither N nor task=N,M"):
        bench.sizes_by_task(["reach=many"], names, reference)
    with pytest.raises(ValueError, match="--num-envs must be at least 1, got 0"):
        bench.sizes_by_task(["0"], names, reference)


def test_update_layouts_benchmark_times_both_layouts(tmp_path) -> None:
    sys.path.insert(
        0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks")
    )
    import update_layouts

    out = tmp_path / "layouts.json"
    assert (
        update_layouts.main(["--num-envs", "8", "--device", "cpu", "--repeats", "1", "--out", str(out)]) == 0
    )
    report = json.loads(out.read_text())
    assert set(report["update_ms"]) == {
        "ppo_transitions",
        "asap_transitions",
        "ppo_trajectories",
        "asap_trajectories",
    }
    assert all(value > 0 for value in report["update_ms"].values())
    assert report["asap_over_ppo_trajectories"] > 0 and report["asap_trajectories_over_ppo_transitions"] > 0
