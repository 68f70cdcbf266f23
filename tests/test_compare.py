"""compare's table from known per-episode numbers: std over seeds and pooled, by hand; a bare task."""

from __future__ import annotations

import dataclasses
import math
import statistics

import numpy as np
import pytest

import tasks
from asap_robotics.compare import RunResult, format_table, table_rows, table_text, training_figures


def run_result(method: str, seed: int | None, episodes: list[tuple[float, float]]) -> RunResult:
    report = {"episodes": [{"re": re, "sm": sm} for re, sm in episodes]}
    return RunResult(f"{method}_s{seed}", method, seed, "model_9.pt", 10, "", report, [np.zeros((3, 2))])


@pytest.fixture
def bare_task(monkeypatch: pytest.MonkeyPatch) -> str:
    """reach's registry entry without extra table columns and without the paper's numbers."""
    bare = dataclasses.replace(tasks.get("reach"), report_columns=(), paper_results={})
    monkeypatch.setitem(tasks.TASKS, "reach", bare)
    return "reach"


def test_table_takes_the_std_over_seeds_and_pooled_over_episodes(bare_task: str) -> None:
    sampled = {
        "ppo": [
            run_result("ppo", 1, [(1.0, 0.5), (3.0, 0.7)]),
            run_result("ppo", 2, [(2.0, 0.4), (4.0, 0.4)]),
        ],
        "asap": [
            run_result("asap", 1, [(3.0, 0.2), (3.0, 0.2)]),
            run_result("asap", 2, [(5.0, 0.3), (5.0, 0.1)]),
        ],
    }
    deterministic = {
        method: [run_result(method, r.seed, [(10.0 * (r.seed or 0), 0.1)]) for r in runs]
        for method, runs in sampled.items()
    }
    rows = table_rows({"sampled": sampled, "deterministic": deterministic}, bare_task)
    ppo, asap = rows
    assert (ppo["method"], ppo["runs"], ppo["episodes"]) == ("ppo", 2, 4)
    # per-seed means of re: ppo 2.0 and 3.0 -> mean 2.5, sample std √0.5; pooled: 1, 3, 2, 4
    assert ppo["re_mean"] == pytest.approx(2.5)
    assert ppo["re_std"] == pytest.approx(math.sqrt(0.5))
    assert ppo["re_pooled_mean"] == pytest.approx(2.5)
    assert ppo["re_pooled_std"] == pytest.approx(statistics.pstdev([1.0, 3.0, 2.0, 4.0]))
    assert asap["sm_mean"] == pytest.approx(0.2)  # per-seed 0.2 and 0.2
    assert asap["sm_std"] == pytest.approx(0.0)
    assert asap["sm_pooled_std"] == pytest.approx(statistics.pstdev([0.2, 0.2, 0.3, 0.1]))
    assert ppo["re_det_mean"] == pytest.approx(15.0) and ppo["re_det_std"] == pytest.approx(math.sqrt(50.0))
    assert math.isnan(ppo["paper_re"]) and math.isnan(asap["paper_sm"])

    table = format_table(rows, bare_task)
    assert table.splitlines()[0] == (
        "| method | runs | re | sm | re, mean action | sm, mean action | paper re | paper sm |"
    )
    assert "| PPO | 2 | 2.500 (0.707) | 0.500 (0.141) | 15.000 (7.071) | 0.100 (0.000) | — | — |" in table
    # PPO -> ASAP: re 2.5 -> 4.0 (+60 %), sm 0.5 -> 0.2 (-60 %), re with the mean action 15 -> 15 (0 %)
    assert "| PPO → ASAP | | +60.0 % | -60.0 % | +0.0 % | +0.0 % | — | — |" in table
    text = table_text(rows, bare_task, "reach after 10 training iterations")
    assert "The paper reports no numbers for this task." in text
    assert "| PPO | 4 | 2.500 (1.118) | 0.500 (0.122) |" in text  # the pooled table


def test_table_without_the_baseline_has_no_change_row(bare_task: str) -> None:
    sampled = {"asap": [run_result("asap", 1, [(3.0, 0.2)])], "l2c2": [run_result("l2c2", 1, [(2.0, 0.3)])]}
    rows = table_rows({"sampled": sampled, "deterministic": sampled}, bare_task)
    table = format_table(rows, bare_task)
    assert "→" not in table
    assert "| L2C2 | 1 | 2.000 | 0.300 |" in table  # one run: no std over runs


def test_the_terrain_level_a_run_trained_to_is_a_column_read_from_its_checkpoint(
    bare_task: str, tmp_path
) -> None:
    import torch

    levels = {42: torch.tensor([0, 9, 5, 2]), 43: torch.tensor([3, 3, 4, 6])}  # each a mean of 4.0
    sampled: dict[str, list[RunResult]] = {"ppo": [], "asap": []}
    for method in sampled:
        for seed, level in levels.items():
            checkpoint = tmp_path / f"{method}_{seed}.pt"
            shift = 1 if method == "asap" else 0
            infos = {"env": {"common_step_counter": 7, "terrain_levels": level + shift}}
            torch.save(
                {"actor_state_dict": {}, "critic_state_dict": {}, "iter": 9, "infos": infos}, checkpoint
            )
            result = run_result(method, seed, [(1.0, 0.5)])
            sampled[method].append(dataclasses.replace(result, training=training_figures(str(checkpoint))))
    assert sampled["ppo"][1].training == {"terrain_level": pytest.approx(4.0)}
    rows = table_rows({"sampled": sampled, "deterministic": sampled}, bare_task)
    assert rows[0]["terrain_level_mean"] == pytest.approx(4.0)
    assert rows[1]["terrain_level_mean"] == pytest.approx(5.0) and rows[1]["terrain_level_std"] == 0.0
    table = format_table(rows, bare_task)
    assert table.splitlines()[0].endswith("| terrain level (training) | paper re | paper sm |")
    assert "| PPO → ASAP | | +0.0 % | +0.0 % | +0.0 % | +0.0 % | +25.0 % | — | — |" in table
    assert "where its curriculum had taken them" in table_text(rows, bare_task, "anymal_rough")

    # A checkpoint of a task without a terrain curriculum has no such figure, and its table no column.
    plain_checkpoint = {"actor_state_dict": {}, "critic_state_dict": {}, "iter": 9}
    torch.save({**plain_checkpoint, "infos": {"env": {"common_step_counter": 7}}}, tmp_path / "reach.pt")
    assert training_figures(str(tmp_path / "reach.pt")) == {}
    plain = {"ppo": [run_result("ppo", 42, [(1.0, 0.5)])]}
    assert "terrain" not in format_table(
        table_rows({"sampled": plain, "deterministic": plain}, bare_task), bare_task
    )


def test_table4_puts_each_compared_task_beside_the_paper(tmp_path) -> None:
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    import table4

    rows = [
        {"method": "ppo", "runs": 3, "re_mean": 2.0, "re_std": 0.5, "sm_mean": 1.0, "sm_std": 0.1},
        {"method": "asap", "runs": 3, "re_mean": 2.5, "re_std": math.nan, "sm_mean": 0.75, "sm_std": 0.2},
    ]
    report = {"table": rows, "runs": [{"iterations": 500, "run": "somewhere/lift/ppo_s42"}] * 6}
    (tmp_path / "lift" / "ppo_s42").mkdir(parents=True)
    (tmp_path / "lift" / "compare.json").write_text(json.dumps(report))
    (tmp_path / "lift" / "ppo_s42" / "metrics.json").write_text(json.dumps({"device_name": "NVIDIA H200"}))
    (tmp_path / "lift" / "differences.md").write_text("Ours lifts\nhigher.\n")
    lines = {line.split(" | ")[0].strip("| "): line for line in table4.table4(str(tmp_path)).splitlines()}
    assert lines["lift"] == (
        "| lift | 500 | 3 | 2.000 (0.500) | 1.000 (0.100) | 2.500 | 0.750 (0.200) | +25.0 % | -25.0 % "
        "| 136.100 / 2.315 | 134.000 / 0.926 | NVIDIA H200 |"
    )
    assert lines["reach"].startswith("| reach | not compared yet |")
    assert lines["reach"].count("|") == lines["lift"].count("|")
    table4.main(["--results", str(tmp_path), "--out", str(tmp_path / "table4.md")])
    assert "- **lift**: Ours lifts higher." in (tmp_path / "table4.md").read_text()

    # A task compared elsewhere (reach on the CPU), its device as compare.json records it
    (tmp_path / "reach_cpu").mkdir()
    report["runs"] = [{"iterations": 300, "run": "/tmp/gone/ppo_s42", "trained_on": "cpu"}] * 6
    (tmp_path / "reach_cpu" / "compare.json").write_text(json.dumps(report))
    reach = table4.table4(str(tmp_path), {"reach": str(tmp_path / "reach_cpu")}).splitlines()[2]
    assert reach.startswith("| reach | 300 | 3 |") and reach.endswith("| cpu |")
    (tmp_path / "reach_cpu" / "differences.md").write_text("Reached on the CPU.")
    table4.main(["--compare", f"reach={tmp_path / 'reach_cpu'}", "--out", str(tmp_path / "table4.md")])
    assert "- **reach**: Reached on the CPU." in (tmp_path / "table4.md").read_text()
