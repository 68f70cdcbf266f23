"""Compile the tasks' CUDA kernels ahead of time on a machine without a GPU, for the next lease to carry.

A bare GPU machine compiles every Warp kernel a run loads before the run's first step: the first call
of a lease idled 150–165 s of its 440–533 s (``gpu_samples`` in
``results/<task>/campaign_<task>_first_call.json``), a later call of the same lease, its cache warm,
15–30 s. Warp's NVRTC compiles CUDA code for an architecture without a device, so this script builds
each task's env on the CPU, steps it, and compiles every module that the env launched for sm_90 (H100
and H200), at the block size the same launch would have on a card, into the layout of the campaign's
kernel cache:

    python benchmarks/cuda_kernels.py --out runs/campaign/kernels.tar.gz [--tasks lift repose]

The block size matters because a module's cache name hashes it, and Warp runs every CPU launch at one
thread a block: a launch that names no size gets 256 on a card, a tiled one the size it asks for. The
modules the CPU itself loaded (block size 1) have names that no card looks up.
The cache holds a cubin and a PTX file per module: Warp loads cubins when the card's driver is older than
its NVRTC, PTX otherwise (the driver then translates it, which a warm cache does not spare). A chunk call
carries the archive and ``campaign.py next --kernel-cache D`` unpacks it when D is empty. A module is found
by a hash of its source and options; kernels that MuJoCo-Warp builds only on a card (its conditional-graph
solver loop, blocks sized from the card's occupancy) and launches whose CPU path asks for another size are
not covered and compile there as before; a stale or foreign entry is never loaded.
The hashes do not depend on the interpreter: reach's and lift's modules, at the CPU's block size, had the
same names under Python 3.11 (here) and 3.12 (the GPU machine's), each from a fresh Warp cache; nor on the
number of worlds (each task's names the same at 4 and 64).
Torch's compiled env step (Triton) still compiles on the card.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import itertools
import os
import shutil
import tarfile
import tempfile
import time
from collections.abc import Iterator
from typing import Any

import campaign  # benchmarks/campaign.py, beside this file
import torch
import warp
from warp._src import context as warp_context

import tasks
from asap_robotics import cli
from asap_robotics.config import HFIELD_COLLISIONS
from asap_robotics.files import write_tar_gz

ARCH = 90
"""sm_90: the H100's and the H200's."""

STEPS = 8
"""Env steps per task: the first loads the step's kernels, resets included (they run masked every step)."""


CUDA_DEFAULT_BLOCK_DIM = 256
"""The block size Warp gives a CUDA launch that names none or a non-positive one (a CPU launch gets 1)."""

Variant = tuple[warp_context.Module, int]
"""A module and the block size it is compiled for: Warp's unit of compilation and of its kernel cache."""


def cuda_block_dim(requested: int | None) -> int:
    """The block size a launch asking for ``requested`` runs with on a CUDA device."""
    return requested if requested is not None and requested > 0 else CUDA_DEFAULT_BLOCK_DIM


@contextlib.contextmanager
def recording_cuda_variants() -> Iterator[set[Variant]]:
    """Record, for every Warp launch made inside the block, the (module, block size) that the same launch
    would load on a card. The launch itself runs unchanged on its own device."""
    variants: set[Variant] = set()
    originals = (warp_context.launch, warp_context.launch_tiled)
    launch_arguments = inspect.signature(originals[0])
    inside_tiled = False

    def launch(*args, **kwargs):
        if not inside_tiled:
            bound = launch_arguments.bind(*args, **kwargs)
            variants.add((bound.arguments["kernel"].module, cuda_block_dim(bound.arguments.get("block_dim"))))
        return originals[0](*args, **kwargs)

    def launch_tiled(*args, **kwargs):
        nonlocal inside_tiled
        kernel = kwargs["kernel"] if "kernel" in kwargs else args[0]
        variants.add((kernel.module, cuda_block_dim(kwargs.get("block_dim"))))
        inside_tiled = True
        try:
            return originals[1](*args, **kwargs)
        finally:
            inside_tiled = False

    # ``wp.launch`` for callers, the module's own name for ``launch_tiled``'s call into it
    owners: tuple[Any, ...] = (warp, warp_context)

    def install(launch_function: Any, launch_tiled_function: Any) -> None:
        for owner in owners:
            owner.launch, owner.launch_tiled = launch_function, launch_tiled_function

    install(launch, launch_tiled)
    try:
        yield variants
    finally:
        install(*originals)


def load_task_kernels(task: str, num_envs: int, hfield_collision: str | None = None) -> set[Variant]:
    """Build ``task``'s training env on the CPU and step it with random actions, so that Warp launches every
    kernel of its physics, sensors, terrain and resets; return the variants those launches load on a card.
    ``hfield_collision`` overrides the task's ``SimConfig.hfield_collision``."""

    def configure(cfg: Any) -> None:
        if hfield_collision is not None and cfg.terrain is not None:  # the others have no heightfield
            cfg.sim.hfield_collision = hfield_collision

    with recording_cuda_variants() as variants:
        env = tasks.make_env(task, num_envs, device="cpu", seed=0, configure=configure)
        generator = torch.Generator().manual_seed(0)
        for _ in range(STEPS):
            env.step(torch.randn(num_envs, env.num_actions, generator=generator))
    return variants


def compile_for_cuda(module: warp_context.Module, block_dim: int, cache: str) -> list[str]:
    """Compile one module for sm_90 as cubin and PTX into ``cache`` as Warp's kernel cache lays it out;
    return the formats that NVRTC refused (none for the four tasks at their card block sizes)."""
    folder = os.path.join(cache, module.get_module_identifier(block_dim=block_dim))
    failed = []
    for use_ptx in (False, True):
        try:
            module._compile(
                None, folder, output_arch=ARCH, use_ptx=use_ptx, options=module.resolved_options[block_dim]
            )
        except Exception:
            failed.append("ptx" if use_ptx else "cubin")
    return failed


def pack(cache: str, path: str, merge: bool) -> None:
    """Write ``cache`` as the campaign's kernels archive, sources left out, keeping the other entries of an
    archive already at ``path`` when ``merge``. Its entries are ``warp/<Warp's version>/<module>/<files>``:
    Warp keeps its cache in a folder of its version under ``WARP_CACHE_PATH``."""
    with tempfile.TemporaryDirectory() as staging:
        if merge and os.path.isfile(path):
            with tarfile.open(path) as archive:
                archive.extractall(staging, filter="data")
        target = os.path.join(staging, "warp", warp.config.version)
        for name in os.listdir(cache):
            for file in os.listdir(os.path.join(cache, name)):
                if not file.endswith(campaign.WARP_SOURCES):
                    os.makedirs(os.path.join(target, name), exist_ok=True)
                    shutil.copy2(os.path.join(cache, name, file), os.path.join(target, name, file))
        folders = sorted(os.listdir(staging))
        write_tar_gz(path, [(os.path.join(staging, folder), folder) for folder in folders])


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=list(tasks.NAMES), help="registered tasks to compile")
    p.add_argument("--out", required=True, help="the archive to write (e.g. runs/campaign/kernels.tar.gz)")
    p.add_argument(
        "--num-envs", type=int, default=4, help="worlds of each CPU env (kernels do not depend on it)"
    )
    p.add_argument("--merge", action="store_true", help="keep the entries of an archive already at --out")
    p.add_argument(
        "--hfield-collision",
        nargs="+",
        choices=HFIELD_COLLISIONS,
        default=[None],
        help="heightfield collisions to compile each task with (default: the task's)",
    )
    args = p.parse_args(argv)
    for name in args.tasks:
        tasks.check(name)
    cli.check_positive("--num-envs", args.num_envs)
    with tempfile.TemporaryDirectory() as cache:
        done: set[str] = set()
        for task, hfield_collision in itertools.product(args.tasks, args.hfield_collision):
            start = time.time()
            variants = load_task_kernels(task, args.num_envs, hfield_collision)
            fresh = [(m, b) for m, b in variants if m.get_module_identifier(block_dim=b) not in done]
            refused = 0
            for module, block_dim in fresh:
                refused += bool(compile_for_cuda(module, block_dim, cache))
                done.add(module.get_module_identifier(block_dim=block_dim))
            print(
                f"{task}: {len(fresh)} modules compiled for sm_{ARCH} ({refused} left to the GPU) in "
                f"{time.time() - start:.0f} s",
                flush=True,
            )
            # After every task, so that a later one failing keeps the minutes this one compiled
            pack(cache, args.out, args.merge)
    print(f"wrote {args.out} ({os.path.getsize(args.out) / 2**20:.1f} MiB, {len(done)} modules)")
    return 0


if __name__ == "__main__":
    cli.run(main)
