"""A broad evaluation beside the paper's protocol: more episodes per run, over several envs, and on a
terrain task every sub-terrain type at the level the run's training reached on it.

The paper's protocol (one env, 10 episodes; :mod:`asap_robotics.compare`) is what its Table 4 reports, but
it is narrow: with one env ANYmal's terrain column is always the first, so all 10 episodes run on one type
of tile (pyramid stairs) at a fresh env's level, and a re-evaluation with another seed can flip the sign of
Δre. Here each run is evaluated with ``episodes`` episodes spread over ``num_envs`` envs (sampled actions,
the training env with its observation noise, as the paper's); on a task with a terrain, ``episodes``
episodes on each sub-terrain type, at the level (row) the run's training envs of that type had reached in
its checkpoint (rounded mean), reported per type and over all types. Per method: the mean (std) over runs,
the figures pooled over episodes, and PPO → ASAP differences with Welch's test (:func:`compare.difference`).

A run evaluated at its own levels meets harder tiles where its training got further, so a per-type difference
between methods carries the difference in level. ``levels="common"`` evaluates every run on each type at the
lowest level any of the compared runs reached there, the same tiles for all.

    python play.py compare RUN... --broad --out results/<task>    # writes broad.md and broad.json there
    python play.py compare RUN... --broad --broad-levels common    # broad_common_level.md and .json
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np

import tasks
from asap_robotics.compare import (
    BASELINE,
    METHOD,
    describe_difference,
    difference,
    label,
    select_checkpoint,
)
from asap_robotics.config import EnvConfig
from asap_robotics.evaluate import evaluate, file_sha256, load_policy, mean_std, read_run_config
from asap_robotics.files import portable_path, write_json
from asap_robotics.rl.config import ALGORITHMS
from asap_robotics.rl.runner import read_checkpoint
from asap_robotics.sim import resolve_device
from asap_robotics.terrain import generate_terrain

OVERALL = "all"
"""The key of the figures over every episode of a run (on a terrain task: over all its types)."""
LEVELS_PLAYED = {
    "reached": "the level its training reached there",
    "common": "the lowest level any compared run's training reached there",
}
"""Where a terrain task's runs play each type (:func:`common_levels` for the lowest any reached), as the
report says it."""
LEVEL_CHOICES = tuple(LEVELS_PLAYED)
REPORT_NAMES = {"reached": "broad", "common": "broad_common_level"}
"""The report files' names (``.json``, ``.md``) for each choice of levels."""
BROAD_VERSION = 1
"""Of the reports' format and of what their episodes depend on; a stored type is reused only from a report of
this version (1: every type played from the eval seed, the checkpoints' sha256 stored)."""
Stored = dict[tuple[str, int | None], list[dict[str, Any]]]
"""One checkpoint's stored episodes by (type or OVERALL, level; None without a terrain)."""


def reached_levels(checkpoint: str, type_names: tuple[str, ...], tile_types: np.ndarray) -> dict[str, int]:
    """Per sub-terrain type, the rounded mean level of the checkpoint's training envs on that type's
    columns (the curriculum spreads envs over the columns in env order); {} without saved levels."""
    env_state = (read_checkpoint(checkpoint).get("infos") or {}).get("env") or {}
    levels = env_state.get("terrain_levels")
    if levels is None:
        return {}
    levels = np.asarray(levels, dtype=np.float64)
    num_cols = tile_types.shape[1]
    columns = np.floor(np.arange(len(levels)) / (len(levels) / num_cols)).astype(int)
    types = tile_types[0, columns]
    return {
        name: round(float(levels[types == k].mean()))
        for k, name in enumerate(type_names)
        if (types == k).any()
    }


def common_levels(checkpoints: list[str]) -> dict[str, int]:
    """Per sub-terrain type, the lowest level the training of any of ``checkpoints`` (one task's) reached
    there; {} for a task without a terrain curriculum."""
    cfg = tasks.get(read_run_config(checkpoints[0])["task"]).env_config(play=False)
    if cfg.terrain is None or not cfg.terrain.curriculum:
        return {}
    terrain = generate_terrain(cfg.terrain)
    reached = [reached_levels(c, terrain.type_names, terrain.tile_types) for c in checkpoints]
    return {
        name: min(levels[name] for levels in reached if name in levels)
        for name in terrain.type_names
        if any(name in levels for levels in reached)
    }


def evaluate_run_broadly(
    checkpoint: str,
    episodes: int,
    num_envs: int,
    seed: int,
    device: str,
    observation_noise: bool,
    levels_given: dict[str, int] | None = None,
    configure: Callable[[EnvConfig], None] | None = None,
    stored: Stored | None = None,
) -> dict[str, Any]:
    """One run's broad evaluation: ``{"levels": {type: level}, "by_type": {type or OVERALL: [episode]}}``,
    each episode a dict of re, sm, length, terminated. On a terrain task each type is played at the level
    ``levels_given`` names for it, else at the one the run's training reached.

    Every type starts from the eval ``seed`` again, so that its figures do not depend on which types were
    played before it, nor at which levels (their episodes would otherwise draw other numbers from the
    shared generators). So a type already played at that level with these settings is taken from ``stored``
    (:func:`stored_episodes`) rather than played again; ``"reused"`` lists those. ``configure`` edits the env
    config before the env is built (a test's short episodes)."""
    policy = load_policy(checkpoint, num_envs, device, seed, observation_noise, configure)
    env = policy.env
    by_type: dict[str, list[dict[str, Any]]] = {}
    levels: dict[str, int] = {}
    reused: list[str] = []

    def run(name: str, level: int | None) -> None:
        if stored is not None and (name, level) in stored:
            by_type[name] = stored[(name, level)]
            reused.append(name)
            return
        if level is not None:
            env.reseed(seed)
            env.start_on_sub_terrain(name, level)
        report, _ = evaluate(policy, episodes, deterministic=False)
        by_type[name] = [{k: e[k] for k in ("re", "sm", "length", "terminated")} for e in report["episodes"]]

    if env.terrain is not None and env.terrain.config.curriculum:
        reached = reached_levels(checkpoint, env.terrain.type_names, env.terrain.tile_types)
        default = env.cfg.terrain_max_init_level or 0
        for name in env.terrain.type_names:
            levels[name] = (levels_given or {}).get(name, reached.get(name, default))
            run(name, levels[name])
        by_type[OVERALL] = [e for name in env.terrain.type_names for e in by_type[name]]
    else:
        run(OVERALL, None)
    return {"levels": levels, "by_type": by_type, "device": str(env.device), "reused": reused}


def stored_episodes(out_dir: str, settings: dict[str, Any]) -> dict[tuple[str, str], Stored]:
    """The episodes the broad reports in ``out_dir`` hold, by (checkpoint sha256, evaluation device), from
    reports of this :data:`BROAD_VERSION` made with these ``settings`` (episodes, num_envs, eval_seed,
    observation_noise)."""
    found: dict[tuple[str, str], Stored] = {}
    for name in REPORT_NAMES.values():
        path = os.path.join(out_dir, f"{name}.json")
        if not os.path.exists(path):
            continue
        with open(path) as f:
            report = json.load(f)
        if report.get("version") != BROAD_VERSION or any(report.get(k) != v for k, v in settings.items()):
            continue
        for run in report["runs"]:
            episodes = found.setdefault((run["checkpoint_sha256"], run["device"]), {})
            if not run["levels"]:
                episodes[(OVERALL, None)] = run["by_type"][OVERALL]
            for type_name, level in run["levels"].items():
                episodes[(type_name, level)] = run["by_type"][type_name]
    return found


def summarize_methods(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per method and type: mean (std) over runs of re and sm, pooled figures, and the differences."""
    methods = sorted(
        {r["method"] for r in runs}, key=lambda m: list(ALGORITHMS).index(m) if m in ALGORITHMS else 99
    )
    types = list(runs[0]["by_type"])
    table: dict[str, Any] = {}
    for name in types:
        per_method: dict[str, Any] = {}
        for method in methods:
            mine = [r for r in runs if r["method"] == method]
            row: dict[str, Any] = {"runs": len(mine), "episodes": sum(len(r["by_type"][name]) for r in mine)}
            for figure in ("re", "sm"):
                per_run = [float(np.mean([e[figure] for e in r["by_type"][name]])) for r in mine]
                pooled = [e[figure] for r in mine for e in r["by_type"][name]]
                row[figure] = {
                    "over_runs": mean_std(per_run, ddof=1),
                    "pooled": mean_std(pooled),
                    "per_run": per_run,
                }
            row["falls"] = sum(e["terminated"] for r in mine for e in r["by_type"][name])
            # At the levels each run reached, the methods' runs can meet other levels on a type, which a
            # per-type difference then carries.
            row["levels"] = [r["levels"][name] for r in mine if name in r.get("levels", {})]
            per_method[method] = row
        entry: dict[str, Any] = {"methods": per_method}
        if BASELINE in per_method and METHOD in per_method:
            entry["differences"] = {
                figure: {
                    "over_runs": difference(
                        per_method[BASELINE][figure]["per_run"], per_method[METHOD][figure]["per_run"]
                    ),
                    "pooled_episodes": difference(
                        [e[figure] for r in runs if r["method"] == BASELINE for e in r["by_type"][name]],
                        [e[figure] for r in runs if r["method"] == METHOD for e in r["by_type"][name]],
                    ),
                }
                for figure in ("re", "sm")
            }
        table[name] = entry
    return table


def _cell(stats: dict[str, float]) -> str:
    mean, std = stats["mean"], stats["std"]
    if not math.isfinite(mean):
        return "—"
    return f"{mean:.3f} ({std:.3f})" if math.isfinite(std) else f"{mean:.3f}"


def format_broad(table: dict[str, Any], protocol: str) -> str:
    """``broad.md``: one table row per type and method, then the differences per type."""
    lines = [
        "| terrain | method | runs | episodes | level, per run | falls | re | sm | re, pooled | sm, pooled |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, entry in table.items():
        for method, row in entry["methods"].items():
            cells = [
                name,
                label(method),
                str(row["runs"]),
                str(row["episodes"]),
                ", ".join(map(str, row.get("levels", []))) or "—",
                str(row["falls"]),
                _cell(row["re"]["over_runs"]),
                _cell(row["sm"]["over_runs"]),
                _cell(row["re"]["pooled"]),
                _cell(row["sm"]["pooled"]),
            ]
            lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        f"{protocol}. re and sm: mean (sample std) over runs of each run's mean over its episodes; pooled: "
        "mean (population std) over all episodes of a method's runs; falls: episodes ended by a termination "
        "rather than the time limit; level: the terrain level each run was evaluated at (where the two "
        "methods' runs reached other levels, their difference on that type carries that of the levels).",
        "",
        f"{label(METHOD)} − {label(BASELINE)} (over runs: the seeds are the samples; pooled: every episode a "
        "sample, which tells how reliably the evaluation separates these runs, not the methods):",
        "",
    ]
    for name, entry in table.items():
        for figure, parts in entry.get("differences", {}).items():
            lines.append(
                f"- {name}, {figure}: over runs {describe_difference(parts['over_runs'])}; "
                f"pooled {describe_difference(parts['pooled_episodes'])}"
            )
    return "\n".join(lines) + "\n"


def broad_evaluation(
    run_dirs: list[str],
    out_dir: str,
    iteration: int | None = None,
    episodes: int = 50,
    num_envs: int = 10,
    seed: int = 0,
    device: str = "auto",
    observation_noise: bool = True,
    levels: str = "reached",
    log: Callable[[str], None] = print,
    configure: Callable[[EnvConfig], None] | None = None,
) -> dict[str, Any]:
    """Evaluate every run broadly and write ``broad.json`` and ``broad.md`` into ``out_dir``
    (``broad_common_level.*`` with ``levels="common"``).

    ``episodes``: per run (per sub-terrain type on a terrain task), spread over ``num_envs`` envs.
    ``levels``: one of :data:`LEVEL_CHOICES`, where a terrain task's runs play each type. A type that the
    broad reports already in ``out_dir`` hold for the same checkpoint, level and settings is reused, not
    played again (an evaluation at common levels after one at reached levels plays only the types whose level
    changed; a new seed's comparison plays only the new runs). ``configure``: as for
    :func:`evaluate_run_broadly`.
    """
    if episodes < 1 or num_envs < 1:
        raise ValueError(f"--broad-episodes and --num-envs must be at least 1, got {episodes} and {num_envs}")
    if levels not in LEVEL_CHOICES:
        raise ValueError(f"unknown --broad-levels {levels!r}; choose one of: {', '.join(LEVEL_CHOICES)}")
    checkpoints = [select_checkpoint(run_dir, iteration) for run_dir in run_dirs]
    levels_given = common_levels(checkpoints) if levels == "common" else None
    settings = {
        "episodes": episodes,
        "num_envs": num_envs,
        "eval_seed": seed,
        "observation_noise": observation_noise,
    }
    stored = stored_episodes(out_dir, settings)
    on = resolve_device(device)
    runs = []
    for run_dir, checkpoint in zip(run_dirs, checkpoints, strict=True):
        config = read_run_config(checkpoint)
        sha = file_sha256(checkpoint)
        result = evaluate_run_broadly(
            checkpoint,
            episodes,
            num_envs,
            seed,
            device,
            observation_noise,
            levels_given,
            configure,
            stored.get((sha, on)),
        )
        overall = result["by_type"][OVERALL]
        reused = result.pop("reused")
        log(
            f"{config['algo']:>8}  {run_dir}: broad, {len(overall)} episodes"
            f"{f' ({len(reused)} stored part(s) reused)' if reused else ''}  "
            f"re {np.mean([e['re'] for e in overall]):.3f}  sm {np.mean([e['sm'] for e in overall]):.3f}"
        )
        runs.append(
            {
                "run": portable_path(run_dir),
                "checkpoint": portable_path(checkpoint),
                "checkpoint_sha256": sha,
                "method": config["algo"],
                "seed": config.get("seed"),
                **result,
            }
        )
    task = read_run_config(runs[0]["checkpoint"])["task"]
    per_type = f" on each sub-terrain type at {LEVELS_PLAYED[levels]}" if runs[0]["levels"] else ""
    protocol = (
        f"{task}, broad evaluation: {episodes} episodes per run{per_type}, {num_envs} envs, the training env "
        f"with observation noise {'on' if observation_noise else 'off'}, sampled actions, eval seed {seed}, "
        f"on {runs[0]['device']}"
    )
    table = summarize_methods(runs)
    os.makedirs(out_dir, exist_ok=True)
    name = REPORT_NAMES[levels]
    write_json(
        os.path.join(out_dir, f"{name}.json"),
        {
            "version": BROAD_VERSION,
            "task": task,
            "protocol": protocol,
            **settings,
            "levels": levels,
            "table": table,
            "runs": runs,
        },
    )
    with open(os.path.join(out_dir, f"{name}.md"), "w") as f:
        f.write(format_broad(table, protocol))
    return table
