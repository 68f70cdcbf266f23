"""One call on the GPU machine: a named profile of commands, run in turn within a wall-time budget.

The GPU machine (the device tool) comes bare, for one command of at most 10 minutes at a time, and goes
back ~30 s after the last one. After its wheels are staged (``../shared/tools/device-wheels``: the calls it
prints put them in /tmp/site), one call runs one profile:

    python benchmarks/device_session.py check                 # the card, the stack, a 64-world step per task
    python benchmarks/device_session.py window --budget-s 560  # ANYmal's collision window on and off
    python benchmarks/device_session.py ccd --budget-s 560     # ANYmal's physics at fewer GJK/EPA iterations
    python benchmarks/device_session.py trace --kernel-cache /tmp/kc  # kernel by kernel: ANYmal, reach update
    python benchmarks/device_session.py hfield --kernel-cache /tmp/kc  # per-prism hfield collision vs MJW
    python benchmarks/device_session.py chunk --budget-s 560   # the next todo chunk of results/campaign.json
    python benchmarks/device_session.py training --budget-s 560  # training throughput and update layouts
    python benchmarks/device_session.py gpu-tests              # the suite's CUDA-graph tests (-m gpu)

Each step of a profile gets its share of what is left of the budget (a step that ends early leaves the
rest to the next), runs with /tmp/site and the checkout on its Python path (and example-robot-data from
``.device_robots`` when the call carried it), and writes its log and results into ``--out`` (default
``$OUT``, which comes back from the machine). The last lines of each step's log are printed.

Every call carries the tracked tree, and all it carries must fit 64 MiB: a wheel part (~58 MB), or
example-robot-data's three robots (``.device_robots``, 20 MB, staged by ``python
benchmarks/stage_robot_data.py``). ``results/`` (28 MB now, and each finished
chunk adds its released runs) is therefore left out of the tree for the whole lease (``git rm -r --cached
results`` and ``/results/`` in ``.git/info/exclude``, undone with ``git reset -- results`` after the lease);
a chunk call carries ``results/campaign.json``, the only file of it the machine reads, as an ignored path,
and ``runs/campaign/kernels.tar.gz`` and ``runs/campaign/torch_kernels.tar.gz`` (or its parts ``.0``,
``.1``, ...) when an earlier lease brought its compiled kernels back.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from dataclasses import dataclass

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PYTHON = sys.executable
WHEELS = "/tmp/site"
"""Where the device-wheels calls installed the GPU machine's packages."""


@dataclass(frozen=True)
class Step:
    """One command of a profile; ``{out}`` and ``{budget}`` (its seconds) are filled in when it runs."""

    name: str
    command: tuple[str, ...]
    share: float
    """Its part of the budget still left when it starts."""


SMOKE = (
    "import torch, tasks\n"
    "for name in tasks.NAMES:\n"
    "    env = tasks.make_env(name, 64, device='cuda', compile_step=False)\n"
    "    for _ in range(6):\n"
    "        env.step(torch.zeros(64, env.num_actions, device='cuda'))\n"
    "    torch.cuda.synchronize()\n"
    "    print(name, 'steps as a CUDA graph at 64 worlds', flush=True)\n"
)

PROFILES: dict[str, tuple[Step, ...]] = {
    "check": (
        Step("gpu", ("nvidia-smi", "--query-gpu=name,memory.total,driver_version", "--format=csv"), 0.05),
        Step(
            "stack",
            (PYTHON, "-c", "import torch, warp, mujoco, mujoco_warp, rsl_rl; print(torch.__version__, "
             "warp.__version__, mujoco.__version__, torch.cuda.get_device_name())"),
            0.1,
        ),
        Step("smoke", (PYTHON, "-c", SMOKE), 1.0),
    ),
    "window": (
        Step(
            "collision_window",
            (PYTHON, "benchmarks/collision_window.py", "--num-envs", "4096", "8192", "16384",
             "--train-iterations", "10", "--repeats", "30", "--out", "{out}/collision_window_gpu.json"),
            1.0,
        ),
    ),
    "hfield": (
        # 2026-12-25 on one H100 with the CPU-compiled kernel cache: 87 s, 305 s and 45 s
        Step(
            "whole_terrain",
            (PYTHON, "benchmarks/collision_window.py", "--paths", "off", "--hfield-collision", "mujoco_warp",
             "--num-envs", "4096", "--train-iterations", "10", "--repeats", "20",
             "--out", "{out}/hfield_collision_whole_terrain_gpu.json"),
            0.25,
        ),
        Step(
            "hfield_collision",
            (PYTHON, "benchmarks/collision_window.py", "--paths", "on", "--hfield-collision", "per_prism",
             "mujoco_warp", "--num-envs", "4096", "8192", "16384", "--train-iterations", "10", "--repeats",
             "20", "--out", "{out}/hfield_collision_gpu.json"),
            0.85,
        ),
        Step(
            "update_layouts",
            (PYTHON, "benchmarks/update_layouts.py", "--task", "reach", "--num-envs", "4096", "--device",
             "cuda", "--repeats", "10", "--compiled-terms", "--out", "{out}/update_layouts_reach_4096.json"),
            1.0,
        ),
    ),
    "trace": (
        # Where the time still goes: ANYmal's physics and env step kernel by kernel at 4096 worlds, and
        # reach's captured PPO and ASAP updates with trajectory mini-batches
        Step(
            "anymal_kernels",
            (PYTHON, "benchmarks/profile_step.py", "--task", "anymal_rough", "--num-envs", "4096",
             "--skip-updates", "--variants", "graph_eager", "--repeats", "50", "--top", "45",
             "--out", "{out}/profile_anymal_rough_4096.json"),
            0.5,
        ),
        Step(
            "reach_update_kernels",
            (PYTHON, "benchmarks/profile_step.py", "--task", "reach", "--num-envs", "4096", "--variants",
             "graph_eager", "--compiled-terms", "--update-variants", "ppo_captured_trajectories",
             "asap_captured_trajectories", "asap_captured_compiled_terms_trajectories", "--top", "40",
             "--out", "{out}/profile_update_reach_4096.json"),
            1.0,
        ),
    ),
    "ccd": (
        Step(
            "ccd_iterations",
            (PYTHON, "benchmarks/collision_window.py", "--paths", "on", "--num-envs", "4096",
             "--ccd-iterations", "35", "20", "10", "--train-iterations", "0", "--repeats", "30",
             "--out", "{out}/ccd_iterations_gpu.json"),
            1.0,
        ),
    ),
    "chunk": (
        Step(
            "campaign",
            (PYTHON, "benchmarks/campaign.py", "next", "--budget-s", "{budget}", "--grace-s", "30", "--mps",
             "--kernel-cache", "/tmp/kernel_cache", "--out", "{out}"),
            1.0,
        ),
    ),
    "training": (
        Step(
            "bench",
            (PYTHON, "-m", "asap_robotics.bench", "--step-graph", "--compile-step", "--no-step-check",
             "--tasks", "reach", "lift", "repose", "anymal_rough", "--repeats", "30",
             "--train-iterations", "15", "--out", "{out}/bench_training.json"),
            0.8,
        ),
        Step(
            "update_layouts",
            (PYTHON, "benchmarks/update_layouts.py", "--task", "reach", "--num-envs", "4096", "--device",
             "cuda", "--out", "{out}/update_layouts_reach_4096.json"),
            1.0,
        ),
    ),
    "gpu-tests": (
        # pytest comes with the wheels: ../shared/tools/device-wheels pytest==9.2.0 pluggy==1.7.0
        # iniconfig==2.3.1 packaging==26.4 pygments==2.21.0; not pytest-xdist, so the CPU suite's
        # parallel workers (addopts) are replaced: one process, the tests sharing one card in turn
        Step(
            "pytest",
            (PYTHON, "-m", "pytest", "-o", "addopts=-ra", "-m", "gpu", "-p", "no:cacheprovider", "-q",
             "--junitxml={out}/gpu_tests.xml"),
            1.0,
        ),
    ),
}  # fmt: skip


def child_environment() -> dict[str, str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (WHEELS, ROOT, env.get("PYTHONPATH")) if p)
    robots = os.path.join(ROOT, ".device_robots")
    if os.path.isdir(robots):
        env.setdefault("ASAP_ROBOTICS_ROBOT_DATA", robots)
    return env


def run_profile(name: str, budget_s: float, out: str, tail: int = 12) -> int:
    """Run the profile's steps in turn; the exit code is the first failing step's, else 0."""
    os.makedirs(out, exist_ok=True)
    deadline = time.time() + budget_s
    first_failure = 0
    for step in PROFILES[name]:
        left = deadline - time.time()
        if left < 10:
            print(f"== {step.name}: skipped, {left:.0f} s of the budget left", flush=True)
            continue
        seconds = max(10, int(left * step.share))
        # A step that stops itself at {budget} gets a minute to save and pack before its timeout.
        command = [part.format(out=out, budget=max(1, seconds - 60)) for part in step.command]
        log = os.path.join(out, f"{name}_{step.name}.log")
        print(f"== {step.name} ({seconds} s): {' '.join(command)}", flush=True)
        started = time.time()
        with open(log, "w") as f:
            try:
                code = subprocess.run(
                    command,
                    cwd=ROOT,
                    env=child_environment(),
                    stdout=f,
                    stderr=subprocess.STDOUT,
                    timeout=seconds,
                ).returncode
            except subprocess.TimeoutExpired:
                code = 124
        with open(log) as f:
            lines = f.read().splitlines()
        print("\n".join(line[:300] for line in lines[-tail:]), flush=True)
        print(f"== {step.name}: exit {code} after {time.time() - started:.0f} s", flush=True)
        first_failure = first_failure or code
    return first_failure


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("profile", choices=sorted(PROFILES), help="what to run")
    p.add_argument(
        "--budget-s", type=float, default=560.0, help="wall time of the whole profile (default 560)"
    )
    p.add_argument("--out", default=os.environ.get("OUT", os.path.join(ROOT, "runs", "device_out")))
    p.add_argument(
        "--kernel-cache",
        metavar="DIR",
        help="compile into DIR, filled first from runs/campaign/kernels.tar.gz and torch_kernels.tar.gz "
        "when the call carried them and DIR is empty (the chunk profile passes its own to campaign.py)",
    )
    args = p.parse_args(argv)
    if args.budget_s <= 0:
        p.error(f"--budget-s must be > 0, got {args.budget_s}")
    if args.kernel_cache:
        from campaign import KERNELS_ARCHIVE, TORCH_KERNELS_ARCHIVE, use_kernel_cache

        carried = os.path.join(ROOT, "runs", "campaign")
        use_kernel_cache(
            args.kernel_cache,
            os.path.join(carried, KERNELS_ARCHIVE),
            os.path.join(carried, TORCH_KERNELS_ARCHIVE),
        )
    return run_profile(args.profile, args.budget_s, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
