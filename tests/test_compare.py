"""compare's table from known per-episode numbers: std over seeds and pooled, by hand; a bare task."""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import os
import shutil
import statistics
from pathlib import Path

import numpy as np
import pytest
import torch

import tasks
from asap_robotics.broad_evaluation import (
    BROAD_VERSION,
    broad_evaluation,
    common_levels,
    evaluate_run_broadly,
    format_broad,
    reached_levels,
    summarize_methods,
)
from asap_robotics.compare import (
    RunResult,
    describe_difference,
    format_differences,
    format_table,
    method_differences,
    table_rows,
    table_text,
    training_figures,
)
from asap_robotics.config import EnvConfig
from asap_robotics.evaluate import evaluate, load_policy
from asap_robotics.files import PROJECT_ROOT, portable_path, resolve_path
from asap_robotics.terrain import generate_terrain


def run_result(method: str, seed: int | None, episodes: list[tuple[float, float]]) -> RunResult:
    report = {"episodes": [{"re": re, "sm": sm} for re, sm in episodes]}
    return RunResult(f"{method}_s{seed}", method, seed, "model_9.pt", 10, "", report, [np.zeros((3, 2))])


@pytest.fixture
def bare_task(monkeypatch: pytest.MonkeyPatch) -> str:
    """reach's registry entry without extra table columns and without the paper's numbers."""
    bare = dataclasses.replace(tasks.get("reach"), report_columns=(), paper_results={})
    monkeypatch.setattr(importlib.import_module("tasks.reach"), "TASK", bare)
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
    assert "last row" not in table_text(rows, bare_task, "reach")  # nor a note announcing the row
    both = {"ppo": [run_result("ppo", 1, [(2.0, 0.5)])], **sampled}
    assert "The last row is the change from PPO to ASAP" in table_text(
        table_rows({"sampled": both, "deterministic": both}, bare_task), bare_task, "reach"
    )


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
    # a baseline trained elsewhere is not the row's: the row compares PPO and ASAP
    report["runs"] += [
        {"iterations": 300, "run": "/tmp/gone/caps_s42", "method": "caps", "trained_on": "H100"}
    ]
    (tmp_path / "reach_cpu" / "compare.json").write_text(json.dumps(report))
    reach = table4.table4(str(tmp_path), {"reach": str(tmp_path / "reach_cpu")}).splitlines()[2]
    assert reach.startswith("| reach | 300 | 3 |") and reach.endswith("| cpu |")
    (tmp_path / "reach_cpu" / "differences.md").write_text("Reached on the CPU.")
    table4.main(["--compare", f"reach={tmp_path / 'reach_cpu'}", "--out", str(tmp_path / "table4.md")])
    assert "- **reach**: Reached on the CPU." in (tmp_path / "table4.md").read_text()


def test_differences_are_welch_tests_over_seeds_and_over_pooled_episodes() -> None:
    sampled = {
        "ppo": [
            run_result("ppo", s, [(re, 1.0 + 0.1 * s), (re + 1.0, 1.0)])
            for s, re in enumerate((1.0, 2.0, 4.0))
        ],
        "asap": [run_result("asap", s, [(re, 0.5), (re, 0.6 + 0.1 * s)]) for s, re in enumerate((2.0, 3.0))],
    }
    sm = method_differences(sampled)["sm"]
    # Over runs: the per-seed means are the samples. By hand, Welch's t and its Welch–Satterthwaite df:
    a = np.array([np.mean([1.0 + 0.1 * s, 1.0]) for s in range(3)])
    b = np.array([np.mean([0.5, 0.6 + 0.1 * s]) for s in range(2)])
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    t = (b.mean() - a.mean()) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    runs = sm["over_runs"]
    assert runs["difference"] == pytest.approx(b.mean() - a.mean())
    assert runs["relative_percent"] == pytest.approx(100 * (b.mean() - a.mean()) / a.mean())
    assert (runs["t"], runs["df"]) == (pytest.approx(t), pytest.approx(df))
    assert runs["ci_low"] < runs["difference"] < runs["ci_high"] and 0.0 < runs["p"] < 1.0
    assert (runs["n_base"], runs["n_other"]) == (3, 2)
    assert sm["pooled_episodes"]["n_base"] == 6 and sm["pooled_episodes"]["n_other"] == 4
    # One run a method: no test over runs, and the text says so.
    one = method_differences({m: runs_[:1] for m, runs_ in sampled.items()})["re"]["over_runs"]
    assert math.isnan(one["p"]) and "no test" in describe_difference(one)
    assert "Welch t(" in format_differences(method_differences(sampled))
    assert method_differences({"ppo": sampled["ppo"]}) == {}


def test_result_files_name_paths_inside_the_repository_relative_to_it(tmp_path: Path) -> None:
    inside = os.path.join(PROJECT_ROOT, "results", "lift", "ppo_s42")
    assert portable_path(inside) == os.path.join("results", "lift", "ppo_s42")
    assert resolve_path(portable_path(inside)) == inside
    assert portable_path(str(tmp_path / "run")) == str(tmp_path / "run")  # outside: absolute


def test_broad_evaluation_reads_the_levels_training_reached_per_terrain_type(tmp_path: Path) -> None:
    # 8 training envs on 4 columns (2 envs each) of types 0, 0, 1, 2: type 0 holds envs 0-3.
    tile_types = np.array([[0, 0, 1, 2]] * 3)
    levels = torch.tensor([1, 2, 2, 3, 0, 0, 2, 1])
    path = tmp_path / "model_5.pt"
    networks: dict[str, dict] = {"actor_state_dict": {}, "critic_state_dict": {}}
    torch.save({**networks, "iter": 5, "infos": {"env": {"terrain_levels": levels}}}, path)
    assert reached_levels(str(path), ("stairs", "pits", "slopes"), tile_types) == {
        "stairs": 2,  # mean of 1, 2, 2, 3
        "pits": 0,
        "slopes": 2,  # 1.5 rounds to the even 2
    }
    torch.save({**networks, "iter": 5, "infos": {}}, path)
    assert reached_levels(str(path), ("stairs",), tile_types) == {}


def test_the_broad_table_says_at_which_level_each_run_was_evaluated() -> None:
    """Each run plays every sub-terrain type at the level its own training reached, so runs of the two
    methods can face other levels there; the table shows them beside the figures that carry them."""
    pits = {"re": 1.0, "sm": 2.0, "length": 10, "terminated": False}
    runs = [
        {"method": method, "levels": {"pits": level}, "by_type": {"pits": [pits], "all": [pits]}}
        for method, level in (("ppo", 6), ("asap", 4), ("ppo", 6), ("asap", 3))
    ]
    table = summarize_methods(runs)
    assert table["pits"]["methods"]["asap"]["levels"] == [4, 3]
    assert table["all"]["methods"]["ppo"]["levels"] == []
    text = format_broad(table, "a protocol")
    assert "| pits | ASAP | 2 | 2 | 4, 3 | 0 |" in text
    assert "| pits | PPO | 2 | 2 | 6, 6 | 0 |" in text
    assert "| all | PPO | 2 | 2 | — | 0 |" in text


def test_common_levels_put_every_run_on_the_lowest_level_any_reached_per_terrain_type(tmp_path: Path) -> None:
    """With ``--broad-levels common`` every run plays a type at the lowest level any compared run's training
    reached there, so that all meet the same tiles; the types come from the task's own terrain."""
    terrain_config = tasks.get("anymal_rough").env_config(play=False).terrain
    assert terrain_config is not None
    terrain = generate_terrain(terrain_config)
    columns = terrain.tile_types.shape[1]
    pits = terrain.type_names.index("pyramid_stairs_inv")
    config = Path(PROJECT_ROOT) / "results" / "anymal_rough" / "ppo_s42" / "config.json"
    checkpoints = []
    for name, pit_level in (("far", 6), ("short_of_the_pits", 3)):
        run = tmp_path / name
        run.mkdir()
        shutil.copyfile(config, run / "config.json")
        # one training env per column, in column order: 6 everywhere but in the pit columns
        levels = torch.tensor([pit_level if t == pits else 6 for t in terrain.tile_types[0]])
        assert len(levels) == columns
        infos = {"env": {"terrain_levels": levels}}
        torch.save(
            {"actor_state_dict": {}, "critic_state_dict": {}, "iter": 9, "infos": infos}, run / "model_9.pt"
        )
        checkpoints.append(str(run / "model_9.pt"))
    expected = {name: 3 if name == "pyramid_stairs_inv" else 6 for name in terrain.type_names}
    assert common_levels(checkpoints) == expected
    assert common_levels(checkpoints[:1]) == {name: 6 for name in terrain.type_names}
    with pytest.raises(ValueError, match="unknown --broad-levels 'lowest'; choose one of: reached, common"):
        broad_evaluation([str(tmp_path / "far")], str(tmp_path / "out"), levels="lowest")


def short_episodes(cfg: EnvConfig) -> None:
    """Episodes of 4 steps (0.08 s at 50 Hz), so that every type is played in seconds on the CPU."""
    cfg.episode_length_s = 0.08


def test_each_terrain_type_is_evaluated_from_the_eval_seed_whatever_was_played_before(tmp_path: Path) -> None:
    """A broad evaluation plays the types in turn in one env; each starts from the eval seed again, so the
    last type's episodes are those of a fresh env that plays only it (on the shared generators they would
    follow whatever the types before it drew)."""
    checkpoint = os.path.join(PROJECT_ROOT, "results", "anymal_rough", "ppo_s42", "model_1499.pt")
    seed = 3
    broad = evaluate_run_broadly(checkpoint, 2, 2, seed, "cpu", True, configure=short_episodes)
    alone = load_policy(checkpoint, 2, "cpu", seed, True, short_episodes)
    names = alone.env.terrain.type_names  # type: ignore[union-attr]
    assert list(broad["by_type"]) == [*names, "all"]
    alone.env.reseed(seed)
    alone.env.start_on_sub_terrain(names[-1], broad["levels"][names[-1]])
    report, _ = evaluate(alone, 2)
    expected = [{k: e[k] for k in ("re", "sm", "length", "terminated")} for e in report["episodes"]]
    assert broad["by_type"][names[-1]] == expected
    # The types do differ, so the equality above is not that of any two rollouts.
    assert broad["by_type"][names[0]] != expected


def test_a_broad_evaluation_reuses_the_types_a_stored_report_holds_at_equal_settings(tmp_path: Path) -> None:
    """Each type is played from the eval seed, so one played before at the same level, with the same
    checkpoint and settings, is read back from the report in the output folder instead of played again."""
    run = tmp_path / "ppo_s42"
    run.mkdir()
    released = Path(PROJECT_ROOT) / "results" / "anymal_rough" / "ppo_s42"
    for name in ("config.json", "model_1499.pt"):
        shutil.copyfile(released / name, run / name)
    out = tmp_path / "out"
    settings = {"episodes": 2, "num_envs": 2, "seed": 3, "device": "cpu", "configure": short_episodes}
    lines: list[str] = []
    broad_evaluation([str(run)], str(out), log=lines.append, **settings)  # type: ignore[arg-type]
    assert "reused" not in lines[-1]
    report = json.loads((out / "broad.json").read_text())
    assert report["version"] == BROAD_VERSION and len(report["runs"][0]["checkpoint_sha256"]) == 64
    # Mark one stored episode: a reused type carries the mark into the next report, a type played again not.
    report["runs"][0]["by_type"]["boxes"][0]["re"] = 1234.0
    (out / "broad.json").write_text(json.dumps(report))

    # One run: the common levels are its own, so every type is reused.
    broad_evaluation([str(run)], str(out), levels="common", log=lines.append, **settings)  # type: ignore[arg-type]
    assert "(6 stored part(s) reused)" in lines[-1]
    common = json.loads((out / "broad_common_level.json").read_text())["runs"][0]
    assert common["by_type"]["boxes"][0]["re"] == 1234.0
    assert common["by_type"]["pyramid_stairs"] == report["runs"][0]["by_type"]["pyramid_stairs"]

    # Other settings: played again.
    broad_evaluation([str(run)], str(out), log=lines.append, **{**settings, "episodes": 3})  # type: ignore[arg-type]
    assert "reused" not in lines[-1]
    again = json.loads((out / "broad.json").read_text())["runs"][0]
    assert len(again["by_type"]["boxes"]) == 3 and again["by_type"]["boxes"][0]["re"] != 1234.0
