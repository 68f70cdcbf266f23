"""The paper's Table 4 on our replicas: ``python benchmarks/table4.py --out results/table4.md``.

Reads ``<results>/<task>/compare.json`` of every registered task that has one (written by
``python play.py compare ... --out results/<task>``) and writes one markdown table: per task, PPO's and
ASAP's re and sm (sampled actions, mean (std) over seeds), the PPO → ASAP change, the training iterations
compared, the card the runs trained on and the paper's numbers beside them. Tasks without a comparison yet
are listed as such. With ``--out``, each task's ``<results>/<task>/differences.md`` (a few hand-written
sentences: where our numbers differ from the paper's and why) follows the table.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import tasks  # noqa: E402
from asap_robotics.compare import trained_on  # noqa: E402


def _cell(row: dict, key: str) -> str:
    mean, std = row.get(f"{key}_mean", math.nan), row.get(f"{key}_std", math.nan)
    if not math.isfinite(mean):
        return "—"
    return f"{mean:.3f} ({std:.3f})" if math.isfinite(std) else f"{mean:.3f}"


def _change(base: float, other: float, tested: dict | None = None) -> str:
    """The change in % of ``base``; with ``tested`` (compare.json's difference over runs), its 95 % CI in %
    of ``base`` and Welch's p, or "1 seed" where there was no test."""
    if not (math.isfinite(base) and math.isfinite(other)) or base == 0:
        return "—"
    text = f"{100.0 * (other - base) / abs(base):+.1f} %"
    if tested is None:
        return text
    if not math.isfinite(tested.get("p", math.nan)):
        return f"{text} (no test: 1 seed)"
    low, high = (100.0 * tested[k] / abs(base) for k in ("ci_low", "ci_high"))
    return f"{text} [{low:+.0f}, {high:+.0f}] p {tested['p']:.2g}"


def table4(results: str, folders: dict[str, str] | None = None) -> str:
    """The markdown table; ``folders`` maps a task to its comparison folder if not ``<results>/<task>``."""
    folders = folders or {}
    lines = [
        "| task | iterations | seeds | PPO re | PPO sm | ASAP re | ASAP sm | Δre | Δsm "
        "| paper PPO re / sm | paper ASAP re / sm | trained on |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for spec in tasks.in_paper_order():
        name = spec.name
        paper = spec.paper_results
        paper_cells = [
            f"{paper[m][0]:.3f} / {paper[m][1]:.3f}" if m in paper else "—" for m in ("ppo", "asap")
        ]
        task_dir = folders.get(name, os.path.join(results, name))
        path = os.path.join(task_dir, "compare.json")
        if not os.path.isfile(path):
            blank = " | " * 6  # seven empty cells: seeds, re and sm of both methods, both changes
            lines.append(f"| {name} | not compared yet |{blank}| {paper_cells[0]} | {paper_cells[1]} | |")
            continue
        with open(path) as f:
            report = json.load(f)
        rows = {row["method"]: row for row in report["table"]}
        ppo, asap = rows.get("ppo", {}), rows.get("asap", {})
        iterations = sorted({r["iterations"] for r in report["runs"]})
        seeds = sorted({str(row.get("runs", "—")) for row in (ppo, asap) if row})
        cells = ["/".join(seeds), _cell(ppo, "re"), _cell(ppo, "sm"), _cell(asap, "re"), _cell(asap, "sm")]
        tested = report.get("differences") or {}
        changes = [
            _change(
                ppo.get(f"{k}_mean", math.nan),
                asap.get(f"{k}_mean", math.nan),
                tested[k]["over_runs"] if k in tested else None,
            )
            for k in ("re", "sm")
        ]
        lines.append(
            f"| {name} | {', '.join(map(str, iterations))} | "
            + " | ".join(cells + changes + paper_cells + [_cards(task_dir, report["runs"])])
            + " |"
        )
    return "\n".join(lines)


TABLE_METHODS = ("ppo", "asap")
"""The methods a Table 4 row compares; a task's baselines may have trained on other devices."""


def _cards(task_dir: str, runs: list[dict]) -> str:
    """The devices the row's PPO and ASAP runs trained on: as ``compare.json`` records them, or else from
    the ``metrics.json`` of those runs released in the task's folder."""
    # A run without a method is from a compare.json written before runs recorded theirs: the row's own.
    names = {
        run["trained_on"]
        for run in runs
        if run.get("trained_on") and run.get("method") in (None, *TABLE_METHODS)
    }
    if not names and os.path.isdir(task_dir):
        entries = [e for e in sorted(os.listdir(task_dir)) if e.split("_s")[0] in TABLE_METHODS]
        released = (trained_on(os.path.join(task_dir, entry)) for entry in entries)
        names = {name for name in released if name}
    return ", ".join(sorted(names)) or "—"


def differences(results: str, folders: dict[str, str] | None = None) -> str:
    """Each compared task's hand-written note on where it differs from the paper, as a markdown list."""
    notes = []
    for name in (spec.name for spec in tasks.in_paper_order()):
        path = os.path.join((folders or {}).get(name, os.path.join(results, name)), "differences.md")
        if os.path.isfile(path):
            with open(path) as f:
                notes.append(f"- **{name}**: " + " ".join(f.read().split()))
    return "\n".join(notes)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", default=os.path.join(ROOT, "results"))
    p.add_argument("--out", help="markdown file to write (default: print only)")
    p.add_argument(
        "--compare",
        nargs="*",
        default=[],
        metavar="TASK=DIR",
        help="a task's comparison folder where it is not <results>/<task> (e.g. reach=results/reach_cpu)",
    )
    args = p.parse_args(argv)
    folders = {}
    for item in args.compare:
        task, _, folder = item.partition("=")
        if task not in tasks.NAMES or not folder:
            p.error(f"--compare {item!r}: expected TASK=DIR with TASK one of {', '.join(tasks.NAMES)}")
        folders[task] = folder
    text = table4(args.results, folders)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(
                text + "\n\nre and sm: the paper's evaluation protocol (training env with observation noise, "
                "sampled actions, 10 episodes per seed); mean (std) over seeds; Δ from PPO to ASAP in % of "
                "PPO's value (sm: negative is smoother), with the 95 % confidence interval of the difference "
                "over seeds in % of PPO's value and Welch's p where there are two seeds or more a method. "
                "The paper's numbers: its Table 4 (Isaac Lab, rl_games PPO).\n"
            )
            notes = differences(args.results, folders)
            if notes:
                f.write("\nWhere ours differs from the paper, and why:\n\n" + notes + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
