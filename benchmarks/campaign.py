"""The four-task experiment as a campaign of chunks, each trained and landed inside one GPU lease.

A GPU comes in short leases (one command runs 10 minutes at most; the machine goes back ~30 s after the
last one, bare the next time). ``results/campaign.json`` is the committed plan: chunks of runs (task,
algos × seeds, iterations, env count) sized to finish within one lease with the runs side by side on one
card, and each chunk's state (todo, running, done, blocked) with the card and date it trained on.

    python benchmarks/campaign.py status
        the plan: every chunk, its state and its runs' sum of solo GPU-seconds
    python benchmarks/campaign.py next --budget-s 540 --out $OUT [--chunk NAME ... [--together]] [--mps]
                                       [--kernel-cache D]
        on the GPU machine: train the next todo chunk (or the NAMEs in turn, each for what is left of
        --budget-s; with --together all at once, one launcher each, which shares the card among more runs),
        all its runs at once (benchmarks/seeds.py), in --root/NAME (default
        /tmp/campaign/NAME, which back-to-back calls of one lease share; a run goes on from its newest
        checkpoint, and a chunk whose runs are all done only packs again). Writes to --out each chunk's
        archive (NAME.tar.gz: every run's newest checkpoint, config, metrics and log), its launcher log and
        NAME.json (card, wall time, GPU use sampled every 15 s, each run's progress). --mps runs the runs
        under CUDA's multi-process service, so that their kernels share the card instead of taking turns;
        it falls back to taking turns if the daemon does not serve a client.
    python benchmarks/campaign.py finish NAME --archive NAME.tar.gz [--report NAME.json]
        here (the CPU is enough): unpack a finished chunk's archive into runs/campaign/NAME (a run folder
        there from an earlier training of the chunk is moved into NAME/superseded_<date>/), release each run
        (its checkpoint without the optimizer, config, metrics) into results/<task>/<algo>_s<seed>, compare
        every released run of the task's finished chunks at these iterations there (the paper's protocol,
        and with --broad, the default, the broad evaluation: on a terrain task twice, each run at the levels
        its training reached and every run at the lowest any reached), and mark the chunk done in the plan
        with its card, date and each run's contact-buffer overflows. Then ``python benchmarks/table4.py --out
        results/table4.md`` rebuilds the four-task table, and results/<task>/differences.md wants a look.

A chunk whose runs did not all reach their iterations in a lease stays todo; its archive, carried into the
next lease as runs/campaign/NAME.tar.gz, lets the runs go on there. A run a few iterations short can go on
here instead (``next --chunk NAME --root /tmp/campaign_cpu --min-chunk-s 5 --out DIR`` with the archive at
that path; on Warp's CPU device lift's 4096 envs trained at ~2.4k env steps/s): its metrics.json then names
the CPU as its device, and so does the plan's card for the chunk. Each call also writes the kernels its runs
compiled with --kernel-cache D: kernels.tar.gz holds Warp's modules, torch_kernels.tar.gz Triton's and
Inductor's caches (split into torch_kernels.tar.gz.0, .1, ... when it is over the 16 MiB the device tool
brings back a file); carried as runs/campaign/kernels.tar.gz and runs/campaign/torch_kernels.tar.gz (or its
parts), they spare the next lease the compiling. Before any lease has brought one back, ``python
benchmarks/cuda_kernels.py --out runs/campaign/kernels.tar.gz`` compiles the Warp part on the CPU.
"""

from __future__ import annotations

import argparse
import datetime
import io
import os
import shutil
import signal
import subprocess
import sys
import tarfile
import threading
import time
import zlib
from typing import Any

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from asap_robotics.files import atomic_output, portable_path, read_json, write_json, write_tar_gz  # noqa: E402 (light: no torch)
from asap_robotics.run_folder import RUN_FILES, read_metrics  # noqa: E402

PLAN = os.path.join(ROOT, "results", "campaign.json")
OVERFLOW_PREFIX = "Sim/overflows/"
"""A run's per-kind buffer-overflow counts in its metrics history (asap_robotics.sim.OVERFLOW_LOG_KEYS;
not imported, so that this module stays light)."""
LEGACY_OVERFLOW_KEY = "Sim/contact_overflows"
"""Their sum, as runs trained before the split logged it."""
STATES = ("todo", "running", "done", "blocked")
CARRIED_ARCHIVES = os.path.join(ROOT, "runs", "campaign")
"""Where a lease finds the archive an earlier lease brought back (carry runs/campaign/NAME.tar.gz)."""
KERNEL_CACHE_DIRS = {
    "WARP_CACHE_PATH": "warp",
    "TRITON_CACHE_DIR": "triton",
    "TORCHINDUCTOR_CACHE_DIR": "inductor",
}
"""The environment variable each compiler reads its cache folder from, and that folder in --kernel-cache."""
WARP_SOURCES = (".cu", ".cpp")
"""What Warp writes beside a module's binary when it compiles one. Loading needs only the binary and its
.meta, so the kernel archives leave these out, and a module folder holding one was compiled on the machine."""
KERNELS_ARCHIVE = "kernels.tar.gz"
"""Warp's part of the cache as a call writes it to --out, and as the next lease carries it
(runs/campaign/kernels.tar.gz): a bare machine otherwise compiles every model's kernels again, 2-3 of a
chunk call's first minutes."""
TORCH_KERNELS_ARCHIVE = "torch_kernels.tar.gz"
"""Triton's and Inductor's part (the env step's and the update's compiled torch code), an archive of its
own, which comes back in parts ``torch_kernels.tar.gz.0``, ``.1``, ... when it is over
``RETURNED_FILE_LIMIT``: it came to 20.4 MiB for an ANYmal and a repose chunk. Their lease (2026-12-24, an
H200) had the Warp modules carried in and not the torch caches: its first call's GPU sat idle 75-90 s before
the runs trained, its later calls, which found the torch caches on the machine, 30-45 s and 45-60 s."""
RETURNED_FILE_LIMIT = 16 * 2**20
"""The largest file the device tool brings back from --out; a larger archive never reaches the next lease."""
RETURNED_FILE_COUNT = 8
"""The most files the device tool brings back from --out."""


def load_plan(path: str = PLAN) -> dict[str, Any]:
    plan = read_json(path)
    names = [chunk["name"] for chunk in plan["chunks"]]
    if len(set(names)) != len(names):
        raise ValueError(f"{path}: chunk names repeat: {names}")
    for chunk in plan["chunks"]:
        if chunk["state"] not in STATES:
            raise ValueError(f"{path}: chunk {chunk['name']!r} has state {chunk['state']!r}; one of {STATES}")
    return plan


def find_chunk(plan: dict[str, Any], name: str | None) -> dict[str, Any]:
    """The chunk called ``name``, or the first one still to train."""
    chunks = plan["chunks"]
    if name is None:
        waiting = [c for c in chunks if c["state"] in ("running", "todo")]
        if not waiting:
            raise ValueError("no chunk is left to train: every chunk is done or blocked")
        return waiting[0]
    for chunk in chunks:
        if chunk["name"] == name:
            return chunk
    raise ValueError(f"unknown chunk {name!r}; choose one of: {', '.join(c['name'] for c in chunks)}")


def run_names(chunk: dict[str, Any]) -> list[str]:
    return [f"{algo}_s{seed}" for algo in chunk["algos"] for seed in chunk["seeds"]]


def show_status(plan: dict[str, Any]) -> None:
    width = max(len(chunk["name"]) for chunk in plan["chunks"])
    for chunk in plan["chunks"]:
        runs = len(chunk["algos"]) * len(chunk["seeds"])
        where = f"  {chunk.get('card')}, {chunk.get('date')}" if chunk["state"] == "done" else ""
        print(
            f"{chunk['name']:<{width}} {chunk['state']:<8} {chunk['task']:<13} {runs:>2} runs × "
            f"{chunk['iterations']} it @ {chunk['num_envs']} envs  solo {chunk['solo_gpu_s']:>5} GPU-s{where}"
        )


# On the GPU machine -----------------------------------------------------------------------------------


def nvidia_smi(*query: str) -> str | None:
    """nvidia-smi's first line for ``query``, or None on a machine without it."""
    try:
        result = subprocess.run(["nvidia-smi", *query], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    lines = result.stdout.strip().splitlines()
    return lines[0] if result.returncode == 0 and lines else None


def gpu_name() -> str:
    return nvidia_smi("--query-gpu=name", "--format=csv,noheader") or "no GPU"


def start_mps() -> bool:
    """Start CUDA's multi-process service; True when a CUDA client then works under it."""
    try:
        started = subprocess.run(["nvidia-cuda-mps-control", "-d"], capture_output=True).returncode == 0
    except OSError:
        started = False
    if not started:
        print("MPS: the daemon did not start; the runs take turns on the GPU", flush=True)
        return False
    probe = [sys.executable, "-c", "import torch; torch.ones(1, device='cuda').sum().item()"]
    try:
        served = subprocess.run(probe, capture_output=True, timeout=90).returncode == 0
    except subprocess.TimeoutExpired:
        served = False
    if not served:
        stop_mps()
        print("MPS: the daemon does not serve a CUDA client; the runs take turns on the GPU", flush=True)
    return served


def stop_mps() -> None:
    subprocess.run(["nvidia-cuda-mps-control"], input=b"quit\n", capture_output=True)


class GpuSampler(threading.Thread):
    """nvidia-smi's utilization and memory every ``period_s``, while the runs train."""

    def __init__(self, period_s: float = 15.0) -> None:
        super().__init__(daemon=True)
        self.period_s = period_s
        self.samples: list[dict[str, float]] = []
        self.start_time = time.time()
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.wait(self.period_s):
            line = nvidia_smi("--query-gpu=utilization.gpu,memory.used", "--format=csv,noheader,nounits")
            if line is not None:
                utilization, memory = (float(v) for v in line.split(","))
                self.samples.append(
                    {"t_s": round(time.time() - self.start_time), "util_pct": utilization, "mem_mib": memory}
                )

    def halt(self) -> None:
        self._halt.set()


def use_kernel_cache(root: str, *carried: str) -> None:
    """Point the runs' compilers at ``root`` (their children inherit it); fill it from the ``carried``
    archives of an earlier lease that exist, whole or in parts (``archive_parts``), when it is empty (a
    later call of the same lease has it)."""
    fresh = not os.path.isdir(root) or not os.listdir(root)
    for variable, folder in KERNEL_CACHE_DIRS.items():
        os.environ[variable] = os.path.join(root, folder)
        os.makedirs(os.environ[variable], exist_ok=True)
    if not fresh:
        return
    for path in carried:
        parts = archive_parts(path)
        if not parts:
            continue
        joined = io.BytesIO()
        for part in parts:
            with open(part, "rb") as f:
                shutil.copyfileobj(f, joined)
        joined.seek(0)
        # Unpacked beside the cache and moved in only whole: an archive missing a part (one not carried)
        # would leave a half-written kernel that a compiler could load; without it, it compiles again.
        incoming = f"{root}.incoming"
        shutil.rmtree(incoming, ignore_errors=True)
        try:
            with tarfile.open(fileobj=joined) as archive:
                archive.extractall(incoming, filter="data")
        except (tarfile.TarError, EOFError, zlib.error) as error:
            shutil.rmtree(incoming, ignore_errors=True)
            print(
                f"kernel cache: {', '.join(parts)} did not unpack ({error}); what it held compiles again",
                flush=True,
            )
            continue
        shutil.copytree(incoming, root, dirs_exist_ok=True)
        shutil.rmtree(incoming)
        print(f"kernel cache: {', '.join(parts)} unpacked into {root}", flush=True)


def archive_parts(path: str) -> list[str]:
    """The files an archive came back as: ``path`` itself, or its parts ``path.0``, ``path.1``, ... in order
    (none if neither is there)."""
    if os.path.isfile(path):
        return [path]
    parts: list[str] = []
    while os.path.isfile(f"{path}.{len(parts)}"):
        parts.append(f"{path}.{len(parts)}")
    return parts


def split_file(path: str, size: int) -> list[str]:
    """Cut ``path`` into ``path.0``, ``path.1``, ... of at most ``size`` bytes each (each written through a
    temporary name), remove it, and return the parts."""
    parts: list[str] = []
    with open(path, "rb") as whole:
        while block := whole.read(size):
            part = f"{path}.{len(parts)}"
            with atomic_output(part) as tmp, open(tmp, "wb") as f:
                f.write(block)
            parts.append(part)
    os.remove(path)
    return parts


def pack_kernel_cache(
    root: str, out: str, limit: int = RETURNED_FILE_LIMIT, max_files: int = RETURNED_FILE_COUNT
) -> list[str]:
    """Write the kernel cache to ``out``: Warp's modules to ``kernels.tar.gz``, Triton's and Inductor's
    caches to ``torch_kernels.tar.gz`` (each through a temporary name); say their sizes; return their paths.

    Warp's modules are what a bare machine spends its minutes compiling, so their archive is written
    whatever its size. The torch archive, when it is over ``limit`` (the largest file that comes back from
    the machine), is cut into parts of ``limit`` bytes; it is left out, with a line saying so, when its
    parts and what ``out`` already holds would be more than ``max_files`` (the most that come back)."""
    warp_folder = KERNEL_CACHE_DIRS["WARP_CACHE_PATH"]

    def without_warp_sources(member: tarfile.TarInfo) -> tarfile.TarInfo | None:
        source = member.name.startswith(warp_folder + "/") and member.name.endswith(WARP_SOURCES)
        return None if source else member

    present = [name for name in KERNEL_CACHE_DIRS.values() if os.path.isdir(os.path.join(root, name))]
    torch_folders = [name for name in present if name != warp_folder]
    warp_path = os.path.join(out, KERNELS_ARCHIVE)
    warp_members = [(os.path.join(root, warp_folder), warp_folder)] if warp_folder in present else []
    write_tar_gz(warp_path, warp_members, keep=without_warp_sources)
    written = [warp_path]
    carried, compiled = warp_module_census(os.path.join(root, warp_folder))
    print(
        f"kernel cache: wrote {warp_path} ({os.path.getsize(warp_path) / 2**20:.1f} MiB); Warp modules "
        f"compiled on this machine: {compiled}, carried in and not compiled again: {carried}",
        flush=True,
    )
    if not torch_folders:
        return written
    torch_path = os.path.join(out, TORCH_KERNELS_ARCHIVE)
    for stale in archive_parts(torch_path):  # an earlier pack into the same folder, whole or in parts
        os.remove(stale)
    write_tar_gz(torch_path, [(os.path.join(root, name), name) for name in torch_folders])
    size = os.path.getsize(torch_path)
    parts_needed = -(-size // limit)
    other_files = len(os.listdir(out)) - 1
    if other_files + parts_needed > max_files:
        os.remove(torch_path)
        print(
            f"kernel cache: Triton's and Inductor's caches came to {size / 2**20:.1f} MiB, "
            f"{parts_needed} part(s) of {limit / 2**20:.0f} MiB beside {other_files} other file(s), over the "
            f"{max_files} files the device tool brings back; left on the machine",
            flush=True,
        )
        return written
    parts = split_file(torch_path, limit) if parts_needed > 1 else [torch_path]
    written += parts
    print(
        f"kernel cache: wrote {', '.join(parts)} ({size / 2**20:.1f} MiB in {len(parts)} file(s))",
        flush=True,
    )
    return written


def warp_module_census(warp_cache: str) -> tuple[int, int]:
    """(carried, compiled) Warp modules under ``warp_cache``: a folder with a source beside its binary was
    compiled here (the archives carry none, ``WARP_SOURCES``), one without was loaded as it came."""
    carried = compiled = 0
    for _, _, files in os.walk(warp_cache):
        if any(file.endswith((".cubin", ".ptx")) for file in files):
            if any(file.endswith(WARP_SOURCES) for file in files):
                compiled += 1
            else:
                carried += 1
    return carried, compiled


def train_chunks(args: argparse.Namespace) -> int:
    """Train the chunks named (or the next todo one) in turn, each with what is left of the budget, or with
    ``--together`` all at once, each its own launcher, for the whole budget.

    A lease's later call names the chunk it went on with first and the next after it: a chunk whose runs
    are all done packs again at once and hands the rest of the call to the next one."""
    plan = load_plan(args.plan)
    chunks = [find_chunk(plan, name) for name in args.chunk] if args.chunk else [find_chunk(plan, None)]
    for chunk in chunks:
        if chunk["state"] == "blocked":
            raise ValueError(f"chunk {chunk['name']} is blocked: {chunk.get('blocked_by', 'see the plan')}")
    os.makedirs(args.out, exist_ok=True)
    if args.kernel_cache:
        use_kernel_cache(
            args.kernel_cache,
            os.path.join(CARRIED_ARCHIVES, KERNELS_ARCHIVE),
            os.path.join(CARRIED_ARCHIVES, TORCH_KERNELS_ARCHIVE),
        )
    mps = start_mps() if args.mps else False
    deadline = time.time() + args.budget_s
    code = 0
    try:
        if args.together:
            code = train_together(chunks, args, args.budget_s, mps)
        else:
            for chunk in chunks:
                left = deadline - time.time()
                if left < args.min_chunk_s:
                    print(f"chunk {chunk['name']}: not started, {left:.0f} s of the budget left", flush=True)
                    continue
                code = train_chunk(chunk, args, left, mps) or code
    finally:
        if mps:
            stop_mps()
        if args.kernel_cache:
            pack_kernel_cache(args.kernel_cache, args.out)
    return code


def chunk_root(chunk: dict[str, Any], args: argparse.Namespace) -> str:
    """The chunk's run folder on this machine, which back-to-back calls of a lease share."""
    return os.path.join(args.root, chunk["name"]) if args.root else f"/tmp/campaign/{chunk['name']}"


def launcher_argv(chunk: dict[str, Any], args: argparse.Namespace, budget_s: float) -> list[str]:
    """benchmarks/seeds.py's arguments for the chunk's runs side by side, resumed from a carried archive."""
    name = chunk["name"]
    seeds_argv = [
        "--task", chunk["task"],
        "--algos", *chunk["algos"],
        "--seeds", *map(str, chunk["seeds"]),
        "--num-envs", str(chunk["num_envs"]),
        "--max-iterations", str(chunk["iterations"]),
        "--root", chunk_root(chunk, args),
        "--budget-s", str(round(budget_s)),
        "--grace-s", str(args.grace_s),
        "--archive-out", os.path.join(args.out, f"{name}.tar.gz"),
    ]  # fmt: skip
    carried = os.path.join(CARRIED_ARCHIVES, f"{name}.tar.gz")
    if os.path.isfile(carried):  # unpack keeps a run the root already has as far
        seeds_argv += ["--archive-in", carried]
    print(f"chunk {name}: {' '.join(seeds_argv)}", flush=True)
    return seeds_argv


def train_chunk(chunk: dict[str, Any], args: argparse.Namespace, budget_s: float, mps: bool) -> int:
    """Train one chunk's runs side by side for ``budget_s``; write its archive and report to ``args.out``."""
    import seeds  # benchmarks/seeds.py, beside this file

    seeds_argv = launcher_argv(chunk, args, budget_s)
    sampler = GpuSampler()
    sampler.start()
    started = time.time()
    try:
        code = seeds.main(seeds_argv)
    finally:
        sampler.halt()
    write_chunk_report(chunk, args, mps, time.time() - started, sampler.samples)
    return code


def train_together(chunks: list[dict[str, Any]], args: argparse.Namespace, budget_s: float, mps: bool) -> int:
    """Train every chunk's runs at once for ``budget_s``, one launcher process per chunk (each writes its own
    archive; their lines are prefixed by the chunk's name, as run names repeat across chunks)."""
    sampler = GpuSampler()
    sampler.start()
    started = time.time()
    launchers: list[tuple[dict[str, Any], subprocess.Popen[str], threading.Thread]] = []
    try:
        for chunk in chunks:
            command = [sys.executable, os.path.join(HERE, "seeds.py"), *launcher_argv(chunk, args, budget_s)]
            process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            relay = threading.Thread(target=prefix_lines, args=(process, f"[{chunk['name']}] "), daemon=True)
            relay.start()
            launchers.append((chunk, process, relay))
        codes = [process.wait() for _, process, _ in launchers]
        for _, _, relay in launchers:
            relay.join(timeout=5)
    finally:
        for _, process, _ in launchers:
            if process.poll() is None:  # this call was stopped: the launchers stop their runs themselves
                process.send_signal(signal.SIGTERM)
                process.wait()
        sampler.halt()
    for chunk, _, _ in launchers:
        write_chunk_report(chunk, args, mps, time.time() - started, sampler.samples)
    return next((code for code in codes if code), 0)


def prefix_lines(process: subprocess.Popen[str], prefix: str) -> None:
    assert process.stdout is not None
    for line in process.stdout:
        print(prefix + line, end="", flush=True)


def write_chunk_report(
    chunk: dict[str, Any], args: argparse.Namespace, mps: bool, wall_s: float, samples: list[dict[str, float]]
) -> None:
    """``args.out``/NAME.json: the card, the call's wall time and GPU samples, each run's progress and
    overflows."""
    root = chunk_root(chunk, args)
    report = read_json(os.path.join(root, "status.json"))
    runs = {run: overflow_and_progress(os.path.join(root, run)) for run in run_names(chunk)}
    write_json(
        os.path.join(args.out, f"{chunk['name']}.json"),
        {
            "chunk": chunk["name"],
            "card": gpu_name(),
            "mps": mps,
            "call_wall_s": round(wall_s, 1),
            "trained_with": list(args.chunk or [chunk["name"]]) if args.together else [chunk["name"]],
            "finished": all(row["state"] == "done" for row in report["runs"].values()),
            "gpu_samples": samples,
            "runs": {run: {**report["runs"][run], **runs[run]} for run in runs},
        },
    )
    for run, row in runs.items():
        print(f"{run:>12}: {row}", flush=True)


def overflow_and_progress(run_dir: str) -> dict[str, Any]:
    """A run's buffer overflows (world-steps over its whole history: in all and per kind) and its card."""
    metrics = read_metrics(run_dir)
    if not metrics:
        return {"overflowed_world_steps": None}
    history = metrics.get("history", [])
    overflows: dict[str, int] = {}
    for record in history:
        for key, count in record.items():
            if key.startswith(OVERFLOW_PREFIX) or key == LEGACY_OVERFLOW_KEY:
                kind = key.removeprefix(OVERFLOW_PREFIX).removeprefix("Sim/")
                overflows[kind] = overflows.get(kind, 0) + int(count)
    return {
        "overflowed_world_steps": int(sum(overflows.values())),
        "overflowed_world_steps_by_kind": overflows,
        "non_finite_resets": int(sum(h.get("Sim/non_finite_resets", 0) for h in history)),
        "device_name": metrics.get("device_name"),
    }


# Here, on the CPU -------------------------------------------------------------------------------------


def mark(plan_path: str, name: str, **fields: Any) -> None:
    plan = load_plan(plan_path)
    find_chunk(plan, name).update(fields)
    write_json(plan_path, plan)


def today() -> str:
    return datetime.date.today().isoformat()


def finish_chunk(args: argparse.Namespace) -> int:
    """Unpack a chunk's archive, release its runs into results/<task>/, compare every run of the task's
    finished chunks at these iterations there (and broadly), and mark the chunk done."""
    import seeds

    from asap_robotics.broad_evaluation import broad_evaluation, common_levels
    from asap_robotics.compare import compare
    from asap_robotics.rl.runner import latest_checkpoint, release_checkpoint

    plan = load_plan(args.plan)
    chunk = find_chunk(plan, args.chunk)
    name, task, target = chunk["name"], chunk["task"], chunk["iterations"]
    if not os.path.isfile(args.archive):
        raise ValueError(f"no archive {args.archive}; give the NAME.tar.gz a 'next' call wrote")
    root = args.root or os.path.join(ROOT, "runs", "campaign", name)
    os.makedirs(root, exist_ok=True)
    seeds.unpack(args.archive, root, replace=True)
    short = {
        run: read_metrics(os.path.join(root, run)).get("iterations_done", 0)
        for run in run_names(chunk)
        if read_metrics(os.path.join(root, run)).get("iterations_done", 0) < target
    }
    if short:
        found = ", ".join(f"{run} at {done}" for run, done in short.items())
        raise ValueError(f"chunk {name} is not finished ({found} of {target} iterations); train it on")

    task_dir = os.path.join(args.results, task)
    runs = {}
    for run in run_names(chunk):
        source = latest_checkpoint(os.path.join(root, run))
        release = os.path.join(task_dir, run)
        shutil.rmtree(release, ignore_errors=True)  # an earlier release of this algo and seed
        os.makedirs(release)
        release_checkpoint(source, os.path.join(release, os.path.basename(source)))
        for file in RUN_FILES:
            shutil.copyfile(os.path.join(root, run, file), os.path.join(release, file))
        runs[run] = {**overflow_and_progress(os.path.join(root, run)), "iterations": target}
        print(f"released {run} -> {portable_path(release)}", flush=True)
    if args.report:
        shutil.copyfile(args.report, os.path.join(task_dir, f"campaign_{name}.json"))
    cards = sorted({row["device_name"] or "unknown" for row in runs.values()})
    mark(args.plan, name, state="done", card=", ".join(cards), date=today(), runs=runs)

    # Every finished chunk of this task at these iterations goes into its table.
    done = [c for c in load_plan(args.plan)["chunks"] if c["task"] == task and c["state"] == "done"]
    members = [os.path.join(task_dir, run) for c in done if c["iterations"] == target for run in run_names(c)]
    compare(members, task_dir, device=args.device)
    if args.broad:
        broad_evaluation(
            members, task_dir, episodes=args.broad_episodes, num_envs=args.broad_envs, device=args.device
        )
        # On a terrain, again with every run on the same tiles: per type, the lowest level any run reached.
        if common_levels([latest_checkpoint(run) for run in members]):
            broad_evaluation(
                members,
                task_dir,
                episodes=args.broad_episodes,
                num_envs=args.broad_envs,
                device=args.device,
                levels="common",
            )
    print(
        f"chunk {name} done; results/{task}/ holds its runs and the comparison of {len(members)} runs",
        flush=True,
    )
    return 0


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--plan", default=PLAN, help="the plan (default results/campaign.json)")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("status", help="the plan and each chunk's state")
    train = sub.add_parser("next", help="on the GPU machine: train the next todo chunk within a budget")
    train.add_argument("--chunk", nargs="+", help="the chunks to train in turn (default: the first todo one)")
    train.add_argument("--budget-s", type=float, default=540.0, help="training wall time (default 540)")
    train.add_argument("--grace-s", type=float, default=30.0, help="time a stopped run gets to save")
    train.add_argument("--root", help="where each chunk's run folder goes (default /tmp/campaign)")
    train.add_argument(
        "--min-chunk-s", type=float, default=150.0, help="start no chunk with less budget left (default 150)"
    )
    train.add_argument("--out", default=os.environ.get("OUT", "runs/campaign_out"), help="where results go")
    train.add_argument("--mps", action="store_true", help="run the runs under CUDA's multi-process service")
    train.add_argument(
        "--together",
        action="store_true",
        help="train the --chunk NAMEs at once, each for the whole budget, instead of in turn",
    )
    train.add_argument(
        "--kernel-cache",
        metavar="DIR",
        help="compile the runs' kernels into DIR (a lease's calls share it, e.g. /tmp/kernel_cache), fill it "
        f"from runs/campaign/{KERNELS_ARCHIVE} and {TORCH_KERNELS_ARCHIVE} (or its parts .0, .1, ...) if "
        "carried, and write both back to --out",
    )
    land = sub.add_parser("finish", help="here: land a trained chunk's archive in results/ and mark it done")
    land.add_argument("chunk", help="the chunk's name")
    land.add_argument("--archive", required=True, help="the NAME.tar.gz the 'next' call wrote")
    land.add_argument("--root", help="where to unpack its runs (default runs/campaign/<chunk>)")
    land.add_argument(
        "--report", help="the NAME.json the 'next' call wrote (kept as results/<task>/campaign_NAME.json)"
    )
    land.add_argument("--device", default="cpu", help="evaluation device (default cpu)")
    land.add_argument(
        "--results", default=os.path.join(ROOT, "results"), help="results folder (default results/)"
    )
    land.add_argument(
        "--broad", action=argparse.BooleanOptionalAction, default=True, help="the broad evaluation too"
    )
    land.add_argument(
        "--broad-episodes", type=int, default=50, help="broad episodes per run (and terrain type)"
    )
    land.add_argument("--broad-envs", type=int, default=10, help="envs of the broad evaluation")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        if args.command == "status":
            show_status(load_plan(args.plan))
            return 0
        if args.command == "next":
            return train_chunks(args)
        if args.command == "finish":
            return finish_chunk(args)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    raise AssertionError(args.command)


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    raise SystemExit(main())
