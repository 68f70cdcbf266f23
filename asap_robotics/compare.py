"""Compare methods over several runs each, at equal training iterations: the paper's Table 4 and Fig. 3.

A run's method is the ``algo`` of its ``config.json``. Every run is compared at one checkpoint, its newest
or, with ``iteration=N``, its ``model_N.pt``; they must all hold the same number of training iterations,
otherwise :func:`compare` refuses with a one-line error naming each run's checkpoint and iterations. The
runs must also have trained alike (:func:`check_equal_training`): a method's runs differ in their seed only,
and every method's PPO (env count, rollout, PPO settings, mini-batch layout) is the same.

Each checkpoint is evaluated twice with :mod:`asap_robotics.evaluate` (the paper's protocol: the task's
training env with its observation noise on unless switched off, one env, 10 episodes): with sampled
actions, which is what the paper reports, and with the policy's mean action. A stored report made with the
same settings is reused. Written into the output folder, for any registered task (what differs per task
comes from its registry entry: extra table columns, the joint of the Δa plot, the paper's numbers):

- ``table.md`` / ``table.csv``: per method, re and sm with sampled actions and with the mean action, and
  the task's extra columns (reach: end-effector error), each as mean (std) over runs of the runs' means
  over their episodes (sample std, ddof 1), and where the task has a terrain curriculum the level its
  training envs had reached (from the checkpoint); the mean (std) pooled over all episodes, as the paper's
  reference evaluation computes it; the paper's Table 4 numbers beside them and the PPO → ASAP change;
- ``delta_a_joint<k>.png``: |a_{t+1} − a_t| of action dim k against the step (the paper's Fig. 3: PPO
  and ASAP where both are there, else every method; ``delta_a_joint<k>_all.png`` has every method when
  there are more), sampled actions; per run the mean over its episodes, per method the median run as a
  line, the min–max over runs as a band;
- ``spectra.png``: the mean amplitude spectrum of the sampled actions (2/T·|FFT|, mean over action dims and
  episodes) per method, with the min–max over runs as a band; the DC bin is left out;
- ``re_sm_scatter.png``: re against sm, one point per run, sampled and mean actions side by side, with
  the Pareto front over all runs (higher re, lower sm) and the paper's points;
- ``compare.json``: which runs, checkpoints and reports went into them, and every number of the table.
"""

from __future__ import annotations

import csv
import math
import os
import textwrap
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from scipy import stats

import tasks
from asap_robotics import metrics
from asap_robotics.evaluate import (
    checkpoint_iterations,
    default_report_path,
    evaluate,
    load_policy,
    load_report,
    matches,
    mean_std,
    read_run_config,
    save_report,
    settings,
)
from asap_robotics.files import atomic_output, checkpoint_names, portable_path, write_json
from asap_robotics.rl.config import ALGORITHMS, METHODS, PPOConfig
from asap_robotics.rl.runner import latest_checkpoint, read_checkpoint
from asap_robotics.run_folder import read_metrics
from asap_robotics.speed import UPDATE_SPEED_SETTINGS

MODES = ("sampled", "deterministic")
"""The two evaluations of every checkpoint: sampled actions (the paper's) and the policy's mean action."""

BASELINE, METHOD = "ppo", "asap"
"""The change column of the table is from BASELINE to METHOD, as in the paper's Table 4."""


@dataclass
class RunResult:
    """One run's evaluation in one mode: its report and the per-episode actions."""

    run: str
    method: str
    seed: int | None
    checkpoint: str
    iterations: int
    report_path: str
    report: dict[str, Any]
    actions: list[np.ndarray]
    """Per episode, the (T, num_actions) actions, padding removed."""
    training: dict[str, float] = field(default_factory=dict)
    """Figures of the run's training envs at the checkpoint (:func:`training_figures`)."""


TRAINING_FIGURES = {"terrain_level": "terrain level (training)"}
"""Per-run figures of where training had got to, not of the evaluation episodes: key -> table header. The
evaluation starts every run on a fresh env's terrain levels, so the level a run's curriculum reached is
read from its checkpoint."""


def training_figures(checkpoint: str) -> dict[str, float]:
    """The mean terrain level of the training envs saved in ``checkpoint`` (Isaac Lab's logged curriculum
    value; levels 0 to the terrain's rows − 1), where the task has a terrain curriculum."""
    env_state = (read_checkpoint(checkpoint).get("infos") or {}).get("env") or {}
    levels = env_state.get("terrain_levels")
    return {} if levels is None else {"terrain_level": float(np.asarray(levels, dtype=np.float64).mean())}


# -------------------------------------------------------------------------------------------------------
# Which checkpoints: one per run, all after the same number of training iterations
# -------------------------------------------------------------------------------------------------------


def trained_on(run: str) -> str | None:
    """The device ``train.py`` recorded in the run's ``metrics.json`` (a card's name, or ``cpu``)."""
    metrics = read_metrics(run)
    return metrics.get("device_name") or metrics.get("device")


def select_checkpoint(run: str, iteration: int | None) -> str:
    """The checkpoint a run is compared at: ``model_<iteration>.pt`` of the run folder, or its newest
    (``run`` may also be a checkpoint file, when no iteration is asked for)."""
    if iteration is None:
        return os.path.abspath(latest_checkpoint(run))
    if not os.path.isdir(run):
        raise FileNotFoundError(f"--iteration needs run folders; {run} is not one")
    names = checkpoint_names(run)
    if iteration not in names:
        have = ", ".join(str(n) for n in sorted(names)) or "none"
        raise FileNotFoundError(f"run {run} has no model_{iteration}.pt (its checkpoints: N = {have})")
    return os.path.abspath(os.path.join(run, names[iteration]))


def check_equal_iterations(checkpoints: dict[str, str]) -> int:
    """The training iterations all ``checkpoints`` (run -> file) hold; a one-line error when they differ,
    naming each and the ``--iteration`` values every run has."""
    iterations = {run: checkpoint_iterations(path) for run, path in checkpoints.items()}
    if len(set(iterations.values())) == 1:
        return next(iter(iterations.values()))
    found = "; ".join(
        f"{run}: {os.path.basename(checkpoints[run])} after {count} iterations"
        for run, count in iterations.items()
    )
    common = set.intersection(*(set(checkpoint_names(run)) for run in checkpoints))
    offer = (
        f"every run has model_N.pt for N in {{{', '.join(str(n) for n in sorted(common))}}}"
        if common
        else "no model_N.pt is in every run"
    )
    raise ValueError(
        f"the runs' checkpoints are at different training iterations ({found}); compare them at equal "
        f"ones with --iteration N ({offer})"
    )


SHARED_SETTINGS = (
    "num_envs",
    "num_steps_per_env",
    "mini_batch_layout",
    *(field.name for field in fields(PPOConfig)),
)
"""What every method of a comparison must have trained with alike: PPO itself, around the method's terms."""


def training_settings(config: dict[str, Any]) -> dict[str, Any]:
    """A run's training settings from its ``config.json``, besides its seed and the speed switches: env
    count, rollout length and every algorithm setting (PPO's and the method's)."""
    train_cfg = config.get("train_cfg", {})
    algorithm = {k: v for k, v in train_cfg.get("algorithm", {}).items() if k not in UPDATE_SPEED_SETTINGS}
    algorithm.setdefault("mini_batch_layout", "transitions")  # runs from before the setting
    return {
        "num_envs": config.get("num_envs"),
        "num_steps_per_env": train_cfg.get("num_steps_per_env"),
        **algorithm,
    }


def check_equal_training(configs: dict[str, dict[str, Any]]) -> None:
    """A one-line error unless the runs (run -> ``config.json``) trained alike: the runs of one method may
    differ in their seed only, and all methods share :data:`SHARED_SETTINGS` (the comparison is of the
    methods' terms, not of their PPO)."""
    settings = {run: training_settings(config) for run, config in configs.items()}
    first_of_method: dict[str, str] = {}
    for run, config in configs.items():
        method = config["algo"]
        other = first_of_method.setdefault(method, run)
        for key in sorted(settings[run].keys() | settings[other].keys()):
            ours, theirs = settings[run].get(key), settings[other].get(key)
            if ours != theirs:
                raise ValueError(
                    f"the {label(method)} runs trained differently: {other} has {key} {theirs!r}, {run} has "
                    f"{ours!r}; a method's runs may differ in their seed only (compare the variants apart)"
                )
    reference = next(iter(configs))
    for run in first_of_method.values():
        for key in SHARED_SETTINGS:
            ours, theirs = settings[run].get(key), settings[reference].get(key)
            if ours != theirs:
                raise ValueError(
                    f"the methods trained with different {key}: {label(configs[reference]['algo'])} "
                    f"({reference}) {theirs!r}, {label(configs[run]['algo'])} ({run}) {ours!r}; a fair "
                    "comparison trains every method's PPO alike"
                )


# -------------------------------------------------------------------------------------------------------
# Evaluation
# -------------------------------------------------------------------------------------------------------


def evaluate_run(
    run: str,
    checkpoint: str,
    iterations: int,
    deterministic: bool,
    num_episodes: int,
    num_envs: int,
    seed: int,
    device: str,
    observation_noise: bool,
    log: Callable[[str], None] = print,
) -> RunResult:
    """Evaluate ``checkpoint`` of ``run``, or reuse its stored report made with the same settings."""
    config = read_run_config(checkpoint)
    method = config["algo"]
    path = default_report_path(checkpoint, deterministic, observation_noise)
    wanted = settings(checkpoint, num_episodes, deterministic, num_envs, seed, observation_noise)
    reused = False
    if os.path.isfile(path) and os.path.isfile(os.path.splitext(path)[0] + ".npz"):
        report, arrays = load_report(path)
        reused = matches(report, wanted)
    if not reused:
        policy = load_policy(checkpoint, num_envs, device, seed, observation_noise)
        report, episodes = evaluate(policy, num_episodes, deterministic)
        save_report(path, report, episodes)
        report, arrays = load_report(path)
    summary = report["summary"]
    log(
        f"{method:>8}  {run}: {'reused' if reused else 'evaluated'} {os.path.basename(checkpoint)} "
        f"({report['actions']})  re {summary['re']['mean']:.3f}  sm {summary['sm']['mean']:.3f}"
    )
    actions = [a[:length] for a, length in zip(arrays["actions"], arrays["lengths"], strict=True)]
    training = training_figures(checkpoint)
    return RunResult(run, method, config.get("seed"), checkpoint, iterations, path, report, actions, training)


def group_by_method(results: list[RunResult]) -> dict[str, list[RunResult]]:
    """Runs per method: the known algos in their registry order (PPO first), then others as they come."""
    groups: dict[str, list[RunResult]] = {}
    for result in results:
        groups.setdefault(result.method, []).append(result)
    order = list(ALGORITHMS)
    return dict(
        sorted(groups.items(), key=lambda item: order.index(item[0]) if item[0] in order else len(order))
    )


def label(method: str) -> str:
    return METHODS[method].label if method in METHODS else method


def method_color(method: str, methods: list[str]) -> str:
    """A method's colour, the same in every figure: by its place among the known algos."""
    order = list(ALGORITHMS)
    index = order.index(method) if method in order else len(order) + methods.index(method)
    return f"C{index % 10}"


# -------------------------------------------------------------------------------------------------------
# Figures
# -------------------------------------------------------------------------------------------------------


def _pad_stack(rows: list[np.ndarray]) -> np.ndarray:
    out = np.full((len(rows), max(len(r) for r in rows)), np.nan)
    for i, row in enumerate(rows):
        out[i, : len(row)] = row
    return out


def delta_a_curve(actions: list[np.ndarray], joint: int) -> np.ndarray:
    """Mean over episodes of |Δa| of one action dim per step (episodes shorter than a step do not count)."""
    return np.nanmean(_pad_stack([metrics.action_deltas(a)[:, joint] for a in actions]), axis=0)


def amplitude_spectrum(actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(frequencies in cycles per step, amplitude 2/T·|FFT| averaged over action dims) of one episode."""
    num_steps = actions.shape[0]
    amplitude = 2.0 / num_steps * np.abs(np.fft.fft(actions, axis=0))[: num_steps // 2]
    return np.fft.fftfreq(num_steps)[: num_steps // 2], amplitude.mean(axis=1)


def mean_spectrum(actions: list[np.ndarray], frequencies: np.ndarray) -> np.ndarray:
    """Mean amplitude spectrum of the episodes, each interpolated onto ``frequencies`` (lengths differ)."""
    spectra = [np.interp(frequencies, *amplitude_spectrum(a)) for a in actions]
    return np.mean(spectra, axis=0)


def figure_title(*lines: str, width: int = 100) -> str:
    """A figure title: each line wrapped to ``width`` characters."""
    return "\n".join(textwrap.fill(line, width) for line in lines)


def _runs(count: int) -> str:
    return f"{count} run" if count == 1 else f"{count} runs"


def save_figure(figure: Any, path: str) -> None:
    """Write ``figure`` to ``path``, atomically; matplotlib picks the format from the suffix."""
    with atomic_output(path, suffix=os.path.splitext(path)[1]) as tmp:
        figure.savefig(tmp, dpi=120)


def plot_delta_a(
    groups: dict[str, list[RunResult]], joint: int, path: str, title: str, joint_label: str | None = None
) -> None:
    figure = Figure(figsize=(8, 4.2), layout="constrained")
    axes = figure.subplots()
    for method, runs in groups.items():
        color = method_color(method, list(groups))
        curves = _pad_stack([delta_a_curve(r.actions, joint) for r in runs])
        steps = np.arange(1, curves.shape[1] + 1)
        median = np.nanmedian(curves, axis=0)
        axes.fill_between(
            steps, np.nanmin(curves, axis=0), np.nanmax(curves, axis=0), color=color, alpha=0.25, lw=0
        )
        axes.plot(steps, median, color=color, lw=1.2, label=f"{label(method)} (median of {_runs(len(runs))})")
    axes.set_xlabel("step")
    axes.set_ylabel(f"|Δa| of {joint_label or f'action {joint}'}")
    axes.set_title(title, fontsize=10)
    axes.set_xlim(left=1)
    axes.set_ylim(bottom=0)
    axes.legend()
    save_figure(figure, path)


def plot_spectra(groups: dict[str, list[RunResult]], path: str, title: str) -> None:
    longest = max(len(a) for runs in groups.values() for r in runs for a in r.actions)
    # The DC bin (the mean action) says nothing of smoothness.
    frequencies = np.fft.fftfreq(longest)[1 : longest // 2]
    figure = Figure(figsize=(8, 4.2), layout="constrained")
    axes = figure.subplots()
    for method, runs in groups.items():
        color = method_color(method, list(groups))
        spectra = np.stack([mean_spectrum(r.actions, frequencies) for r in runs])
        axes.fill_between(
            frequencies, spectra.min(axis=0), spectra.max(axis=0), color=color, alpha=0.25, lw=0
        )
        axes.plot(
            frequencies,
            spectra.mean(axis=0),
            color=color,
            lw=1.2,
            label=f"{label(method)} ({_runs(len(runs))})",
        )
    axes.set_xlabel("frequency (cycles per step)")
    axes.set_ylabel("amplitude 2/T·|FFT(a)|, mean over action dims")
    axes.set_yscale("log")
    axes.set_title(title, fontsize=10)
    axes.legend()
    save_figure(figure, path)


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the (re, sm) points no other point beats (re at least as high and sm at least as low,
    one of them strictly), ordered by re."""
    front = [
        i
        for i, (re, sm) in enumerate(points)
        if not any(
            (re_j >= re and sm_j <= sm) and (re_j > re or sm_j < sm)
            for j, (re_j, sm_j) in enumerate(points)
            if j != i
        )
    ]
    return sorted(front, key=lambda i: points[i])


def run_point(result: RunResult) -> tuple[float, float]:
    summary = result.report["summary"]
    return summary["re"]["mean"], summary["sm"]["mean"]


def plot_re_sm_scatter(
    groups_by_mode: dict[str, dict[str, list[RunResult]]],
    paper_results: dict[str, tuple[float, float]],
    path: str,
    protocol: str,
) -> None:
    """re against sm per run, one panel per mode, with the Pareto front of all runs and the paper's points."""
    figure = Figure(figsize=(11, 4.6), layout="constrained")
    panels = figure.subplots(1, len(groups_by_mode), squeeze=False)[0]
    names = {"sampled": "sampled actions (the paper's protocol)", "deterministic": "mean action"}
    for axes, (mode, groups) in zip(panels, groups_by_mode.items(), strict=True):
        points: list[tuple[float, float]] = []
        for method, runs in groups.items():
            color = method_color(method, list(groups))
            method_points = [run_point(r) for r in runs]
            points += method_points
            re, sm = np.array(method_points).T
            axes.scatter(re, sm, color=color, s=28, label=f"{label(method)} ({_runs(len(runs))})")
            axes.scatter(re.mean(), sm.mean(), color=color, s=110, marker="D", edgecolor="black", lw=0.8)
            if mode == "sampled" and method in paper_results:
                paper_re, paper_sm = paper_results[method]
                axes.scatter(paper_re, paper_sm, s=130, marker="*", facecolor="none", edgecolor=color, lw=1.2)
        front = [points[i] for i in pareto_front(points)]
        if front:
            axes.plot(
                *np.array(front).T, color="0.3", ls="--", lw=1, drawstyle="steps-pre", label="Pareto front"
            )
        axes.set_xlabel("re (return; higher is better)")
        axes.set_ylabel("sm (smoothness; lower is smoother)")
        axes.set_title(names.get(mode, mode), fontsize=10)
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8)
    note = "dot: one run; diamond: mean over runs" + (
        "; hollow star: the paper's Table 4" if paper_results else ""
    )
    figure.suptitle(figure_title(protocol, note, width=140), fontsize=10)
    save_figure(figure, path)


# -------------------------------------------------------------------------------------------------------
# The table
# -------------------------------------------------------------------------------------------------------


def column_values(result: RunResult, name: str, scale: float = 1.0) -> list[float]:
    """Per episode, ``name`` (re, sm or a command metric) of a run's report, times ``scale``."""
    return [episode.get(name, math.nan) * scale for episode in result.report["episodes"]]


def table_rows(groups_by_mode: dict[str, dict[str, list[RunResult]]], task: str) -> list[dict[str, Any]]:
    """Per method: the number of runs and episodes, then for every figure its mean and std over runs
    (``<figure>_mean``, ``<figure>_std``) and pooled over episodes (``<figure>_pooled_mean``, ...).

    Figures: ``re``, ``sm`` and the task's extra columns with sampled actions, ``re_det`` and ``sm_det``
    with the mean action; the paper's ``paper_re`` and ``paper_sm`` where its Table 4 has the method; then
    the :data:`TRAINING_FIGURES` that any run has (mean and std over runs; NaN for a method without).
    """
    spec = tasks.get(task)
    figures = [("re", "re", 1.0), ("sm", "sm", 1.0)] + [
        (c.key, c.metric, c.scale) for c in spec.report_columns
    ]
    sampled, deterministic = groups_by_mode["sampled"], groups_by_mode["deterministic"]
    training = [
        key for key in TRAINING_FIGURES if any(key in r.training for runs in sampled.values() for r in runs)
    ]
    rows = []
    for method, runs in sampled.items():
        row: dict[str, Any] = {
            "method": method,
            "runs": len(runs),
            "episodes": sum(len(r.report["episodes"]) for r in runs),
        }
        for mode_runs, suffix, names in ((runs, "", figures), (deterministic[method], "_det", figures[:2])):
            for key, name, scale in names:
                per_run = [float(np.nanmean(column_values(r, name, scale))) for r in mode_runs]
                pooled = [v for r in mode_runs for v in column_values(r, name, scale)]
                over_runs, over_episodes = mean_std(per_run, ddof=1), mean_std(pooled)
                row[f"{key}{suffix}_mean"], row[f"{key}{suffix}_std"] = over_runs["mean"], over_runs["std"]
                row[f"{key}{suffix}_pooled_mean"] = over_episodes["mean"]
                row[f"{key}{suffix}_pooled_std"] = over_episodes["std"]
        paper = spec.paper_results.get(method)
        row["paper_re"], row["paper_sm"] = paper if paper else (math.nan, math.nan)
        for key in training:
            over_runs = mean_std([r.training.get(key, math.nan) for r in runs], ddof=1)
            row[f"{key}_mean"], row[f"{key}_std"] = over_runs["mean"], over_runs["std"]
        rows.append(row)
    return rows


def change_percent(rows: list[dict[str, Any]], keys: list[str]) -> dict[str, float] | None:
    """100·(METHOD − BASELINE)/|BASELINE| per key, or None when either method is missing."""
    by_method = {row["method"]: row for row in rows}
    if BASELINE not in by_method or METHOD not in by_method:
        return None
    base, other = by_method[BASELINE], by_method[METHOD]
    return {key: 100.0 * (other[key] - base[key]) / abs(base[key]) if base[key] else math.nan for key in keys}


def difference(base: list[float], other: list[float], confidence: float = 0.95) -> dict[str, float]:
    """``other`` − ``base`` of one figure: the difference of the means, Welch's t-test (two-sided) and the
    ``confidence`` interval of the difference; NaN where a side has fewer than two finite values."""
    a = np.asarray([v for v in base if math.isfinite(v)], dtype=np.float64)
    b = np.asarray([v for v in other if math.isfinite(v)], dtype=np.float64)
    out = {
        "n_base": float(a.size),
        "n_other": float(b.size),
        "difference": float(b.mean() - a.mean()) if a.size and b.size else math.nan,
        "relative_percent": 100.0 * float(b.mean() - a.mean()) / abs(float(a.mean()))
        if a.size and b.size and a.mean()
        else math.nan,
        "t": math.nan,
        "df": math.nan,
        "p": math.nan,
        "ci_low": math.nan,
        "ci_high": math.nan,
    }
    if a.size >= 2 and b.size >= 2 and (a.var() > 0 or b.var() > 0):
        test = stats.ttest_ind(b, a, equal_var=False)
        interval = test.confidence_interval(confidence)
        out.update(
            t=float(test.statistic),
            df=float(test.df),
            p=float(test.pvalue),
            ci_low=float(interval.low),
            ci_high=float(interval.high),
        )
    return out


def method_differences(sampled: dict[str, list[RunResult]]) -> dict[str, dict[str, dict[str, float]]]:
    """METHOD − BASELINE of re and sm (sampled actions): over runs (each run's mean over its episodes: the
    seeds are the samples) and pooled over episodes (every episode a sample; with one run per method this
    measures the evaluation's noise only, not the method's). Empty unless both methods are there."""
    if BASELINE not in sampled or METHOD not in sampled:
        return {}
    out: dict[str, dict[str, dict[str, float]]] = {}
    for name in ("re", "sm"):
        per_run = {
            m: [float(np.nanmean(column_values(r, name))) for r in sampled[m]] for m in (BASELINE, METHOD)
        }
        pooled = {m: [v for r in sampled[m] for v in column_values(r, name)] for m in (BASELINE, METHOD)}
        out[name] = {
            "over_runs": difference(per_run[BASELINE], per_run[METHOD]),
            "pooled_episodes": difference(pooled[BASELINE], pooled[METHOD]),
        }
    return out


def describe_difference(d: dict[str, float], digits: int = 3) -> str:
    """``−0.733 (−13.9 %), 95 % CI [−1.2, −0.3], Welch p = 0.012`` or, untestable, the difference alone."""
    if not math.isfinite(d["difference"]):
        return "—"
    text = f"{d['difference']:+.{digits}f} ({_percent(d['relative_percent'])})"
    if math.isfinite(d["p"]):
        text += (
            f", 95 % CI [{d['ci_low']:+.{digits}f}, {d['ci_high']:+.{digits}f}], Welch t({d['df']:.1f}) = "
            f"{d['t']:.2f}, p = {d['p']:.3g}"
        )
    else:
        text += ", no test (fewer than two samples a side)"
    return text


def format_differences(differences: dict[str, dict[str, dict[str, float]]]) -> str:
    """The markdown list of :func:`method_differences` for ``table.md``."""
    lines = [f"{label(METHOD)} − {label(BASELINE)}, sampled actions:", ""]
    for name, parts in differences.items():
        runs, pooled = parts["over_runs"], parts["pooled_episodes"]
        counts = f"{int(runs['n_base'])} vs {int(runs['n_other'])}"
        lines.append(f"- {name}, over runs ({counts}): {describe_difference(runs)}")
        lines.append(
            f"- {name}, pooled episodes ({int(pooled['n_base'])} vs {int(pooled['n_other'])}): "
            f"{describe_difference(pooled)}"
        )
    return "\n".join(lines)


def _cell(mean: float, std: float, digits: int) -> str:
    if not math.isfinite(mean):
        return "—"
    return f"{mean:.{digits}f} ({std:.{digits}f})" if math.isfinite(std) else f"{mean:.{digits}f}"


def _number(value: float, digits: int) -> str:
    return f"{value:.{digits}f}" if math.isfinite(value) else "—"


def _percent(value: float) -> str:
    return f"{value:+.1f} %" if math.isfinite(value) else "—"


def format_table(rows: list[dict[str, Any]], task: str) -> str:
    """The markdown table of ``table.md``: mean (std) over runs, the paper's numbers, the change row."""
    extra = [(c.header, c.key, 2) for c in tasks.get(task).report_columns]
    training = [(header, key, 2) for key, header in TRAINING_FIGURES.items() if f"{key}_mean" in rows[0]]
    columns = [
        ("re", "re", 3),
        ("sm", "sm", 3),
        ("re, mean action", "re_det", 3),
        ("sm, mean action", "sm_det", 3),
        *extra,
        *training,
    ]
    header = ["method", "runs", *(h for h, _, _ in columns), "paper re", "paper sm"]
    lines = ["| " + " | ".join(header) + " |", "|---|" + "---:|" * (len(header) - 1)]
    for row in rows:
        cells = [_cell(row[f"{key}_mean"], row[f"{key}_std"], digits) for _, key, digits in columns]
        paper = [_number(row["paper_re"], 3), _number(row["paper_sm"], 3)]
        lines.append(f"| {label(row['method'])} | {row['runs']} | " + " | ".join(cells + paper) + " |")
    keys = [f"{key}_mean" for _, key, _ in columns] + ["paper_re", "paper_sm"]
    change = change_percent(rows, keys)
    if change is not None:
        cells = [_percent(change[key]) for key in keys]
        lines.append(f"| {label(BASELINE)} → {label(METHOD)} | | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_pooled_table(rows: list[dict[str, Any]]) -> str:
    """re and sm (sampled actions) pooled over every episode of every run of a method."""
    lines = ["| method | episodes | re | sm |", "|---|---:|---:|---:|"]
    for row in rows:
        cells = [_cell(row[f"{key}_pooled_mean"], row[f"{key}_pooled_std"], 3) for key in ("re", "sm")]
        lines.append(f"| {label(row['method'])} | {row['episodes']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_text(rows: list[dict[str, Any]], task: str, protocol: str) -> str:
    """The whole ``table.md``: the table, how its numbers were taken, and the pooled figures."""
    spec = tasks.get(task)
    paper = (
        " The paper's numbers are its Table 4 (Isaac Lab, rl_games PPO; mean over all evaluation episodes "
        "of its seeds)."
        if spec.paper_results
        else " The paper reports no numbers for this task."
    )
    training = (
        " Terrain level (training): the mean level (0 easiest) of the run's training envs at the checkpoint, "
        "where its curriculum had taken them; the evaluation starts on a fresh env's levels."
        if "terrain_level_mean" in rows[0]
        else ""
    )
    methods = {row["method"] for row in rows}
    change = (
        f" The last row is the change from {label(BASELINE)} to {label(METHOD)} in % of "
        f"{label(BASELINE)}'s value (sm: negative is smoother)."
        if {BASELINE, METHOD} <= methods
        else ""
    )
    return (
        f"{format_table(rows, task)}\n\n"
        f"{protocol}. re and sm: sampled actions, the paper's protocol; \"mean action\": the policy's mean. "
        "Each cell is the mean over runs (one seed each) of the run's mean over its episodes, with the "
        f"sample std (ddof 1) over runs in parentheses.{training}{paper}{change}\n\n"
        "Pooled over all episodes of all runs of a method (as the paper's reference evaluation computes it: "
        "mean and population std over the episodes), sampled actions:\n\n"
        f"{format_pooled_table(rows)}\n"
    )


# -------------------------------------------------------------------------------------------------------
# All of it
# -------------------------------------------------------------------------------------------------------


def compare(
    runs: list[str],
    out_dir: str,
    joint: int | None = None,
    iteration: int | None = None,
    num_episodes: int = 10,
    num_envs: int = 1,
    seed: int = 0,
    device: str = "auto",
    observation_noise: bool = True,
    log: Callable[[str], None] = print,
    allow_unequal_iterations: bool = False,
) -> list[dict[str, Any]]:
    """Evaluate ``runs`` at equal iterations, write the table and figures into ``out_dir``, return the rows.

    Args:
        runs: run folders (or, without ``iteration``, checkpoint files).
        joint: action dim of the Δa plot (default: the task's first joint).
        iteration: compare ``model_<iteration>.pt`` of every run instead of the newest checkpoints.
        allow_unequal_iterations: compare checkpoints at different iterations anyway, saying so in every
            output (the table's first line, the figures' protocol, ``compare.json``): for runs whose only
            checkpoints are at different iterations.
        num_episodes, num_envs, seed, device, observation_noise: the evaluation's (see
            :mod:`asap_robotics.evaluate`).
    """
    if not runs:
        raise ValueError("give at least one run folder to compare")
    checkpoints = {run: select_checkpoint(run, iteration) for run in runs}
    run_tasks = {run: read_run_config(path)["task"] for run, path in checkpoints.items()}
    if len(set(run_tasks.values())) > 1:
        found = ", ".join(f"{r}: {t}" for r, t in run_tasks.items())
        raise ValueError(f"runs of different tasks cannot be compared ({found})")
    task = next(iter(run_tasks.values()))
    spec = tasks.get(task)
    check_equal_training({run: read_run_config(path) for run, path in checkpoints.items()})
    if allow_unequal_iterations:
        run_iterations = {run: checkpoint_iterations(path) for run, path in checkpoints.items()}
        unequal = len(set(run_iterations.values())) > 1
    else:
        iterations = check_equal_iterations(checkpoints)
        run_iterations, unequal = dict.fromkeys(checkpoints, iterations), False
    if unequal:
        iterations_text = (
            "UNEQUAL training iterations ("
            + ", ".join(
                f"{read_run_config(path)['algo']}: {run_iterations[run]}" for run, path in checkpoints.items()
            )
            + ")"
        )
        log(f"warning: comparing checkpoints at {iterations_text}")
    else:
        iterations_text = f"{next(iter(run_iterations.values()))} training iterations"
    if joint is None:  # the task's first joint (reach, lift: Franka joint 1, as in the paper's Fig. 3)
        joint = spec.joint_action_dims[0] if spec.joint_action_dims else 0

    results: dict[str, list[RunResult]] = {mode: [] for mode in MODES}
    for run, checkpoint in checkpoints.items():
        for mode in MODES:
            result = evaluate_run(
                run,
                checkpoint,
                run_iterations[run],
                mode == "deterministic",
                num_episodes,
                num_envs,
                seed,
                device,
                observation_noise,
                log,
            )
            results[mode].append(result)
            num_actions = result.actions[0].shape[1]
            if not 0 <= joint < num_actions:  # known after the first evaluation, checked before the others
                raise ValueError(
                    f"--joint {joint} is out of range: {task} has {num_actions} action dims "
                    f"(0..{num_actions - 1})"
                )
    groups = {mode: group_by_method(results[mode]) for mode in MODES}
    protocol = (
        f"{task} ({spec.isaac_lab_id}) after {iterations_text}; the task's training env, "
        f"observation noise {'on' if observation_noise else 'off'}, {num_envs} env(s), {num_episodes} "
        f"episodes per run, eval seed {seed}"
    )

    os.makedirs(out_dir, exist_ok=True)
    sampled = groups["sampled"]
    # The paper's Fig. 3 is PPO against ASAP; with more methods, a second plot has them all.
    pair = {method: sampled[method] for method in (BASELINE, METHOD) if method in sampled}
    delta_a_plots = {"": pair if len(pair) == 2 else sampled}
    if len(pair) == 2 and len(sampled) > 2:
        delta_a_plots["_all"] = sampled
    for suffix, plotted in delta_a_plots.items():
        plot_delta_a(
            plotted,
            joint,
            os.path.join(out_dir, f"delta_a_joint{joint}{suffix}.png"),
            figure_title(
                f"|Δa| of {spec.action_label(joint)} per step, sampled actions; line: median run, band: "
                "min–max over runs",
                protocol,
            ),
            spec.action_label(joint),
        )
    plot_spectra(
        sampled,
        os.path.join(out_dir, "spectra.png"),
        figure_title(
            "action spectra, sampled actions; line: mean over runs, band: min–max over runs", protocol
        ),
    )
    plot_re_sm_scatter(groups, spec.paper_results, os.path.join(out_dir, "re_sm_scatter.png"), protocol)
    rows = table_rows(groups, task)
    differences = method_differences(groups["sampled"])
    with open(os.path.join(out_dir, "table.md"), "w") as f:
        if unequal:
            f.write(f"**Warning: these checkpoints are at {iterations_text}: not an equal comparison.**\n\n")
        f.write(table_text(rows, task, protocol))
        if differences:
            f.write("\n" + format_differences(differences) + "\n")
    with open(os.path.join(out_dir, "table.csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    write_json(
        os.path.join(out_dir, "compare.json"),
        {
            "task": task,
            "iterations": sorted(set(run_iterations.values())),
            "equal_iterations": not unequal,
            "joint": joint,
            "protocol": protocol,
            "observation_noise": observation_noise,
            "num_episodes": num_episodes,
            "num_envs": num_envs,
            "eval_seed": seed,
            "runs": [
                {
                    "run": portable_path(sampled.run),
                    "method": sampled.method,
                    "seed": sampled.seed,
                    "checkpoint": portable_path(sampled.checkpoint),
                    "iterations": sampled.iterations,
                    "trained_on": trained_on(sampled.run),
                    "reports": {mode: portable_path(results[mode][i].report_path) for mode in MODES},
                    "summary": {mode: results[mode][i].report["summary"] for mode in MODES},
                    # World-steps whose physics dropped contacts or rows (None: reports older than the count).
                    "buffer_overflows": {
                        mode: results[mode][i].report.get("buffer_overflows") for mode in MODES
                    },
                }
                for i, sampled in enumerate(results["sampled"])
            ],
            "table": rows,
            "change_percent": change_percent(rows, [key for key in rows[0] if key.endswith("_mean")]),
            "differences": differences,
        },
    )
    log(format_table(rows, task))
    for mode in MODES:
        for result in results[mode]:
            if result.report.get("buffer_overflows"):
                log(
                    f"note: {result.run} ({mode}) was evaluated on physics that dropped what did not fit: "
                    f"{result.report['buffer_overflows']} world-steps"
                )
    return rows
