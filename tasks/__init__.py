"""Task registry: one file per task under ``tasks/``, each ending with ``TASK = Task(...)``.

A task file defines ``env_config(play)`` (its MDP, built from the shared terms in ``asap_robotics.mdp``),
``agent_config()`` (its PPO settings and smoothness λ) and registers both with what the tools around training
need to know about the task (:class:`asap_robotics.task.Task`: camera, extra columns of the comparison
table, which action dims drive joints, the paper's numbers). Adding a task is adding its file.

:data:`NAMES` lists the tasks from the files' names without importing them, so that the command lines parse
and check ``--task`` in well under a second; :func:`get` imports one (and with it torch and MuJoCo-Warp).
:func:`make_env` is the one way an env of a registered task is built: train, play, evaluation and the
benchmark all go through it.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from typing import TYPE_CHECKING

from asap_robotics.task import Task

if TYPE_CHECKING:
    from asap_robotics.config import EnvConfig
    from asap_robotics.env import Env

NAMES: tuple[str, ...] = tuple(
    sorted(module.name for module in pkgutil.iter_modules(__path__) if not module.name.startswith("_"))
)
"""The registered tasks: the modules of this package."""


def check(name: str) -> None:
    """A one-line error naming the choices for a task that is not registered."""
    if name not in NAMES:
        raise ValueError(f"unknown task {name!r}; choose one of: {', '.join(NAMES)}")


def get(name: str) -> Task:
    """The task registered as ``name`` (its file's ``TASK``); a one-line error naming the choices if none."""
    check(name)
    task = importlib.import_module(f"{__name__}.{name}").TASK
    if not isinstance(task, Task) or task.name != name:
        raise TypeError(f"tasks/{name}.py must end with TASK = Task({name!r}, ...)")
    return task


def in_paper_order() -> list[Task]:
    """Every registered task, in the order of the paper's Table 4 (imports them all)."""
    return sorted((get(name) for name in NAMES), key=lambda task: (task.paper_order, task.name))


def make_env(
    task: str,
    num_envs: int | None = None,
    device: str = "auto",
    seed: int = 0,
    play: bool = False,
    observation_noise: bool | None = None,
    capture_step: bool | None = None,
    compile_step: bool | None = None,
    configure: Callable[[EnvConfig], None] | None = None,
    evaluation: bool = False,
) -> Env:
    """Build the env of a registered task.

    Args:
        task: Registry name (``"reach"``).
        num_envs: Parallel worlds; the task's reference count when ``None``.
        device: ``"auto"`` (CUDA when present), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
        seed: Seed of the env's random draws.
        play: Evaluation variant of the task (the task's play config, e.g. no pushes).
        observation_noise: Force policy observation noise on or off (default: off in play, on otherwise).
        capture_step: Replay the whole env step from one CUDA graph (default: on CUDA).
        compile_step: ``torch.compile`` the step's torch part (default: on CUDA with Triton).
        configure: Edits the task's env config in place before the env is built (e.g. train.py sets the
            log interval to the rollout length; tests shrink buffers).
        evaluation: Every curriculum frozen at its start (see :class:`Env`).
    """
    from asap_robotics.env import Env  # the simulator stack: not needed to name, list or describe tasks

    spec = get(task)
    cfg = spec.env_config(play=play)
    if configure is not None:
        configure(cfg)
    return Env(
        cfg,
        num_envs or spec.num_envs,
        device=device,
        seed=seed,
        play=play,
        observation_noise=observation_noise,
        capture_step=capture_step,
        compile_step=compile_step,
        evaluation=evaluation,
    )
