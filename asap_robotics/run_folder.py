"""The run folder ``train.py`` writes, and the one way to read it.

A run folder holds:

- ``config.json``: the resolved run, written once at the start (task, algo, seed, env count, iterations,
  ``train_cfg`` for rsl-rl's runner, the env config) and extended by each resume (``resumes``);
- ``metrics.json``: the run's summary and per-iteration history, rewritten atomically at every
  checkpoint;
- ``model_N.pt``: rsl-rl's checkpoints, the policy after N + 1 iterations
  (:func:`~asap_robotics.files.checkpoint_iteration`);
- ``videos/``, ``eval/`` and tensorboard's event files, as play and training add them.

Light (no torch): the launchers and the campaign scripts read it too.
"""

from __future__ import annotations

import os
from typing import Any

from asap_robotics.files import read_json

CONFIG = "config.json"
METRICS = "metrics.json"
RUN_FILES = (CONFIG, METRICS)
"""What travels with a run's checkpoint (a release, a device archive): play needs the config."""

CONFIG_KEYS = ("task", "algo", "seed", "num_envs", "max_iterations", "train_cfg")
"""What every ``config.json`` that train.py writes has."""


def read_config(run_dir: str, needed_by: str = "play", keys: tuple[str, ...] = CONFIG_KEYS) -> dict[str, Any]:
    """The run's ``config.json``; one-line errors for a folder without one, one that is not JSON, or one
    that lacks ``keys``. ``needed_by`` names what asked (in the error)."""
    path = os.path.join(run_dir, CONFIG)
    if not os.path.isfile(path):
        raise FileNotFoundError(
            f"run folder {run_dir} has no {CONFIG} ({needed_by} needs the one train.py writes)"
        )
    config = read_json(path)  # a one-line error if it does not parse
    missing = [key for key in keys if key not in config]
    if missing:
        raise ValueError(f"{path} lacks {', '.join(missing)}; was it written by train.py?")
    return config


def read_metrics(run_dir: str) -> dict[str, Any]:
    """The run's ``metrics.json``, or ``{}`` before its first checkpoint (or when unreadable)."""
    path = os.path.join(run_dir, METRICS)
    try:
        return read_json(path)
    except (OSError, ValueError):
        return {}
