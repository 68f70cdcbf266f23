"""Train methods × seeds of one task side by side on one GPU, within a wall-time budget, resuming each run.

    python benchmarks/seeds.py --task reach --algos ppo asap caps l2c2 gradcaps --seeds 42 43 44 \\
        --root runs/reach_seeds --budget-s 470

Each run is one ``train.py`` process writing ``<root>/<algo>_s<seed>`` (its log in ``train.log`` there).
Up to ``--parallel`` runs train at once (default: all of them); the others wait for a free slot. A run that
has a checkpoint resumes from its newest one; a run whose ``metrics.json`` says it has done
``--max-iterations`` is not started again. When the budget is spent (or the launcher gets SIGINT or
SIGTERM), the running ones get SIGINT, finish their iteration and save a checkpoint within ``--grace-s``;
a run still starting up stops without one. Calling the script again with the same root goes on where each
run stopped. ``<root>/status.json`` lists every run's progress; the exit code is 0 when no run failed.

Between machines (each GPU call may start on a bare one), the runs travel as one archive of what resuming
and evaluating need, the newest checkpoint, ``config.json``, ``metrics.json`` and ``train.log`` of every run
and ``status.json``: ``--archive-out FILE`` writes it at the end, ``--archive-in FILE`` unpacks it into the
root first (each run whose copy in the root is not already as far). One GPU call of ~9 minutes that
continues the reach runs and brings them back (the wheels staged as for any call)::

    python benchmarks/seeds.py --task reach --algos ppo asap caps l2c2 gradcaps --seeds 42 43 44 \\
        --root /tmp/reach_seeds --archive-in runs/reach_seeds.tar.gz --archive-out $OUT/reach_seeds.tar.gz \\
        --budget-s 470 > $OUT/seeds.log 2>&1; tail -n 30 $OUT/seeds.log

(with ``runs/reach_seeds.tar.gz``, the archive the previous call brought back, in ``carry``; the first call
has none; the archive's run folders are at its top). Then, on this machine, the comparison with the paper's
protocol::

    mkdir -p runs/reach_seeds && tar -xzf reach_seeds.tar.gz -C runs/reach_seeds
    python play.py compare runs/reach_seeds/*_s* --out results/reach
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import tarfile
import time
from dataclasses import dataclass, field
from typing import IO, Any

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from asap_robotics.files import (  # noqa: E402 (light: no torch, no MuJoCo)
    checkpoint_iteration,
    checkpoint_names,
    move_into_superseded,
    write_json,
    write_tar_gz,
)
from asap_robotics.rl.config import ALGORITHMS  # noqa: E402
from asap_robotics.run_folder import RUN_FILES, read_metrics  # noqa: E402

POLL_S = 2.0
ARCHIVED_FILES = (*RUN_FILES, "train.log")
"""What travels of a run besides its newest checkpoint."""


def newest_checkpoint(run_dir: str) -> tuple[int, str] | None:
    """(N, file name) of the run folder's newest ``model_N.pt``, or None."""
    found = checkpoint_names(run_dir)
    return max(found.items()) if found else None


@dataclass
class Run:
    """One algo × seed and its train.py process, if it has one."""

    algo: str
    seed: int
    directory: str
    process: subprocess.Popen | None = None
    log: IO[str] | None = None
    started_at: float | None = None
    stopped: bool = False
    """Sent SIGINT by the launcher (budget spent, or the launcher itself stopped)."""
    killed: bool = False
    """Still running after the grace period, killed."""
    notes: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return f"{self.algo}_s{self.seed}"

    @property
    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def iterations_done(self) -> int:
        return int(read_metrics(self.directory).get("iterations_done") or 0)

    def state(self, target: int) -> str:
        if self.iterations_done() >= target:
            return "done"
        if self.process is None:
            return "pending"
        if self.running:
            return "running"
        if self.stopped or self.process.returncode == 130:
            return "stopped"
        return "failed"


def train_command(args: argparse.Namespace, run: Run, max_iterations: int) -> list[str]:
    command = [
        sys.executable,
        os.path.join(ROOT, "train.py"),
        "--task",
        args.task,
        "--algo",
        run.algo,
        "--seed",
        str(run.seed),
        "--num-envs",
        str(args.num_envs),
        "--max-iterations",
        str(max_iterations),
        "--device",
        args.device,
        "--run-dir",
        run.directory,
        *args.train_args,
    ]
    if newest_checkpoint(run.directory) is not None:
        command += ["--resume", run.directory]
    return command


def run_environment(parallel: int) -> dict[str, str]:
    """A run's environment: unbuffered output, and the cores shared among the runs rather than each run
    taking them all (torch's intra-op threads; inductor's compile workers, 15 runs × 16 of them at start-up
    otherwise). Values the caller has set are kept."""
    environment = {**os.environ, "PYTHONUNBUFFERED": "1"}
    environment.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // parallel)))
    environment.setdefault("TORCHINDUCTOR_COMPILE_THREADS", "1")
    return environment


def start(args: argparse.Namespace, run: Run, max_iterations: int, parallel: int) -> None:
    os.makedirs(run.directory, exist_ok=True)
    command = train_command(args, run, max_iterations)
    run.log = open(os.path.join(run.directory, "train.log"), "a")  # noqa: SIM115 (closed in finish())
    # Its own session: a Ctrl-C in the terminal reaches the launcher only, which stops the runs in order.
    run.process = subprocess.Popen(
        command,
        cwd=ROOT,
        stdout=run.log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        env=run_environment(parallel),
    )
    run.started_at = time.time()
    resumed = "resuming" if "--resume" in command else "starting"
    print(f"{resumed} {run.name} at {run.iterations_done()} of {max_iterations} iterations", flush=True)


def finish(run: Run) -> None:
    if run.log is not None:
        run.log.close()
        run.log = None


def stop(runs: list[Run], grace_s: float) -> None:
    """SIGINT to every running run, then SIGKILL to its process group after ``grace_s``."""
    running = [run for run in runs if run.running]
    for run in running:
        run.stopped = True
        run.process.send_signal(signal.SIGINT)  # type: ignore[union-attr]
    deadline = time.time() + grace_s
    for run in running:
        try:
            run.process.wait(timeout=max(0.1, deadline - time.time()))  # type: ignore[union-attr]
        except subprocess.TimeoutExpired:
            run.killed = True
            os.killpg(run.process.pid, signal.SIGKILL)  # type: ignore[union-attr]
            run.process.wait()  # type: ignore[union-attr]
        finish(run)


def status(runs: list[Run], target: int, wall_s: float) -> dict[str, Any]:
    rows = {}
    for run in runs:
        metrics = read_metrics(run.directory)
        last = metrics.get("last") or {}
        newest = newest_checkpoint(run.directory)
        rows[run.name] = {
            "algo": run.algo,
            "seed": run.seed,
            "state": run.state(target),
            "iterations_done": metrics.get("iterations_done", 0),
            "max_iterations": target,
            "newest_checkpoint": newest[1] if newest else None,
            "returncode": run.process.returncode if run.process else None,
            "stopped_by_launcher": run.stopped,
            "killed_after_grace": run.killed,
            "last_mean_return": last.get("mean_return"),
            "mean_steps_per_s": metrics.get("mean_steps_per_s"),
            "train_wall_time_s": metrics.get("train_wall_time_s"),
        }
    return {"wall_s": wall_s, "runs": rows}


def unpack(archive: str, root: str, replace: bool = False) -> None:
    """Extract the runs of ``archive`` (made by :func:`pack`) that ``root`` has not got as far.

    With ``replace`` the archive is the record of the runs (a finished chunk): a run folder in ``root``
    that holds another training of the same algo and seed (a chunk trained again, its newest checkpoint
    not the archive's) is moved into a ``superseded_<date>`` folder of ``root`` rather than kept because it
    got as far."""
    with tarfile.open(archive) as tar:
        members = [m for m in tar.getmembers() if m.isfile()]
        by_run: dict[str, list[tarfile.TarInfo]] = {}
        for member in members:
            parts = member.name.split("/")
            if len(parts) == 2:
                by_run.setdefault(parts[0], []).append(member)
        for name, files in sorted(by_run.items()):
            numbered = ((checkpoint_iteration(m.name.split("/")[1]), m) for m in files)
            checkpoints = {n: m for n, m in numbered if n is not None}
            here = newest_checkpoint(os.path.join(root, name))
            if here is not None and checkpoints:
                archived = max(checkpoints)
                same = here[0] == archived and same_bytes(
                    tar, checkpoints[archived], os.path.join(root, name, here[1])
                )
                if same:
                    print(f"{name}: the root's model_{here[0]}.pt is the archive's; kept", flush=True)
                    continue
                if replace:
                    aside = move_into_superseded([os.path.join(root, name)], root)
                    print(f"{name}: the root held another training of it, moved into {aside}", flush=True)
                elif here[0] >= archived:
                    kept = f"{name}: the root's model_{here[0]}.pt is as far as the archive's; kept"
                    print(kept, flush=True)
                    continue
            tar.extractall(root, members=files, filter="data")
            print(f"{name}: unpacked from {archive}", flush=True)


def same_bytes(tar: tarfile.TarFile, member: tarfile.TarInfo, path: str) -> bool:
    """Whether the file at ``path`` holds exactly the archive member's bytes."""
    if os.path.getsize(path) != member.size:
        return False
    archived = tar.extractfile(member)
    assert archived is not None  # a regular file's member
    with archived, open(path, "rb") as here:
        while block := here.read(1 << 20):
            if archived.read(len(block)) != block:
                return False
    return True


def pack(root: str, runs: list[Run], archive: str) -> None:
    """Write ``archive`` (tar.gz, run folders at its top): each run's newest checkpoint and ARCHIVED_FILES."""
    members = []
    for run in runs:
        newest = newest_checkpoint(run.directory)
        names = [newest[1]] if newest else []
        names += [name for name in ARCHIVED_FILES if os.path.isfile(os.path.join(run.directory, name))]
        members += [(os.path.join(run.directory, name), f"{run.name}/{name}") for name in names]
    members.append((os.path.join(root, "status.json"), "status.json"))
    write_tar_gz(archive, members)
    print(f"wrote {archive} ({os.path.getsize(archive) / 1e6:.1f} MB)", flush=True)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="reach", help="task of every run (default reach)")
    p.add_argument(
        "--algos", nargs="+", default=list(ALGORITHMS), help=f"algos (default: {' '.join(ALGORITHMS)})"
    )
    p.add_argument("--seeds", nargs="+", type=int, default=[42, 43, 44], help="seeds (default: 42 43 44)")
    p.add_argument("--root", default="runs/seeds", help="folder of the run folders (default runs/seeds)")
    p.add_argument("--num-envs", type=int, default=4096, help="envs per run (default 4096)")
    p.add_argument("--max-iterations", type=int, help="iterations per run (default: the task's)")
    p.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N (default auto)")
    p.add_argument("--parallel", type=int, help="runs training at once (default: all)")
    p.add_argument(
        "--budget-s", type=float, default=470.0, help="wall time before the runs are stopped (default 470)"
    )
    p.add_argument("--grace-s", type=float, default=45.0, help="time a stopped run gets to save (default 45)")
    p.add_argument(
        "--min-start-s",
        type=float,
        default=120.0,
        help="start no run with less budget left than this (default 120; a run's start-up takes a minute)",
    )
    p.add_argument("--archive-in", help="archive of an earlier call to unpack into the root first")
    p.add_argument("--archive-out", help="tar.gz to write at the end: each run's newest checkpoint and files")
    p.add_argument("train_args", nargs=argparse.REMAINDER, help="after --: more train.py arguments")
    args = p.parse_args(argv)
    args.train_args = [a for a in args.train_args if a != "--"]
    for name in ("num_envs", "parallel", "max_iterations"):
        value = getattr(args, name)
        if value is not None and value < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1, got {value}")
    if args.budget_s <= 0 or args.grace_s < 0:
        p.error(f"--budget-s must be > 0 and --grace-s >= 0, got {args.budget_s} and {args.grace_s}")
    unknown = [algo for algo in args.algos if algo not in ALGORITHMS]
    if unknown:
        p.error(f"unknown algo {unknown[0]!r}; choose from: {', '.join(ALGORITHMS)}")
    if args.archive_in and not os.path.isfile(args.archive_in):
        print(f"no archive {args.archive_in}: starting from what {args.root} holds", flush=True)
        args.archive_in = None
    return args


def task_max_iterations(task: str) -> int:
    import tasks  # the registry imports torch and MuJoCo: only when the target is not given

    try:
        return tasks.get(task).agent_config().max_iterations
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None


def train_within_budget(
    args: argparse.Namespace,
    runs: list[Run],
    queue: list[Run],
    target: int,
    parallel: int,
    start_time: float,
    interrupted: list[int],
) -> None:
    """Start queued runs while slots and budget allow; at the budget's end (or a signal), stop them all."""
    while not interrupted:
        left = args.budget_s - (time.time() - start_time)
        for run in runs:
            if run.process is not None and not run.running and run.log is not None:
                finish(run)
                code = run.process.returncode
                print(
                    f"{run.name}: exited {code} at {run.iterations_done()} of {target} iterations", flush=True
                )
        while queue and sum(run.running for run in runs) < parallel and left >= args.min_start_s:
            start(args, queue.pop(0), target, parallel)
        if left <= 0 or not any(run.running for run in runs):
            break
        time.sleep(min(POLL_S, max(left, 0.01)))
    if interrupted:
        print(f"launcher got signal {interrupted[0]}: stopping the runs", flush=True)
    stop(runs, args.grace_s)
    for run in runs:
        finish(run)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    start_time = time.time()
    target = args.max_iterations or task_max_iterations(args.task)
    os.makedirs(args.root, exist_ok=True)
    if args.archive_in:
        unpack(args.archive_in, args.root)
    runs = [
        Run(algo, seed, os.path.join(args.root, f"{algo}_s{seed}"))
        for algo in args.algos
        for seed in args.seeds
    ]
    queue = [run for run in runs if run.iterations_done() < target]
    for run in runs:
        if run not in queue:
            print(f"{run.name}: done ({run.iterations_done()} of {target} iterations)", flush=True)
    parallel = args.parallel or len(runs)

    interrupted: list[int] = []

    def request_stop(signum: int, frame: Any) -> None:
        interrupted.append(signum)

    previous = {signum: signal.signal(signum, request_stop) for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        train_within_budget(args, runs, queue, target, parallel, start_time, interrupted)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)

    report = status(runs, target, time.time() - start_time)
    write_json(os.path.join(args.root, "status.json"), report)
    for name, row in report["runs"].items():
        last = row["last_mean_return"]
        shown = f"{last:.3f}" if last is not None and math.isfinite(last) else "—"  # no episode ended yet
        print(
            f"{name:>14}  {row['state']:<8} {row['iterations_done']:>5}/{target} it  "
            f"return {shown}  newest {row['newest_checkpoint']}",
            flush=True,
        )
    if args.archive_out:
        pack(args.root, runs, args.archive_out)
    failed = [name for name, row in report["runs"].items() if row["state"] == "failed"]
    for name in failed:
        print(f"{name} failed; the end of its train.log:", flush=True)
        with open(os.path.join(args.root, name, "train.log")) as f:
            print("".join(f.readlines()[-5:]), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
