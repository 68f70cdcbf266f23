"""rsl-rl's on-policy runner with what a long training run needs around it.

- one progress line per iteration instead of rsl-rl's block (the tensorboard scalars are unchanged);
- checkpoints written atomically (temporary file, then rename), carrying the env's progress counters
  and what the checkpoint is for (task, algo, observation and action sizes) so that a resume continues
  the curriculum and a mismatched checkpoint is refused with a clear message; a checkpoint that cannot
  be read is a one-line error naming the newest one beside it that can;
- the env's fault counters (its ``Sim/*`` log entries, e.g. worlds reset for a non-finite state) per
  iteration in the progress line and in the history, each only when not zero (a long run's history would
  otherwise carry a column of zeros per counter), with its ``Curriculum/*`` values (e.g. the mean terrain
  level);
- a graceful stop: after SIGINT the current iteration finishes, a checkpoint is saved, training ends;
- distributed training through torchrun on CUDA (NCCL) and on the CPU (gloo).
"""

from __future__ import annotations

import contextlib
import datetime
import io
import math
import os
import signal
import statistics
from collections.abc import Callable, Iterable
from typing import Any

import torch
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils.logger import Logger

from asap_robotics.cli import first_line
from asap_robotics.env import Env
from asap_robotics.files import atomic_output, checkpoint_names


class TrainingInterrupted(Exception):
    """Raised at the end of the iteration during which SIGINT arrived."""


RECENT_EPISODES = 100
"""How many of the latest finished episodes the mean return and length are taken over (rsl-rl's number)."""

FAULT_PREFIX = "Sim/"
"""The env's log entries that count faults since its previous log (worlds reset for a non-finite or
exploding state, contact-buffer overflows, ...): summed per iteration, never averaged."""
CURRICULUM_PREFIX = "Curriculum/"
"""The env's log entries of curriculum state (the mean terrain level): the newest value per iteration."""

CHECKPOINT_KEYS = ("actor_state_dict", "critic_state_dict", "iter")
"""What every checkpoint holds: the networks and the iteration. One of :meth:`Runner.save` also holds the
optimizer's state (``TRAINING_STATE_KEY``), which a release (:func:`release_checkpoint`) leaves out."""
TRAINING_STATE_KEY = "optimizer_state_dict"
"""What resuming needs beyond the networks: the optimizer's moments, two thirds of a checkpoint."""


class ProgressLogger(Logger):
    """rsl-rl's logger, printing one line per iteration and keeping a history of the key figures.

    It also keeps the returns and lengths of the latest episodes on the device: rsl-rl's logger gathers
    them on the host after every env step (``nonzero()`` and ``.cpu()``), which makes the CPU wait for
    the GPU once per step. Here they go into a ring buffer by masked scatter, and cross to the host once
    per iteration, when the line is printed.
    """

    def __init__(
        self, *args: Any, end_of_iteration_check: Callable[[], None] | None = None, **kwargs: Any
    ) -> None:
        super().__init__(*args, **kwargs)
        self.end_of_iteration_check = end_of_iteration_check
        """Called first in every :meth:`log`, on every rank (the env's deferred check of its outputs)."""
        self.history: list[dict[str, float]] = []
        self.stop_requested = False
        # One spare slot at the end takes the writes of the envs that did not finish.
        self._recent_returns = torch.zeros(RECENT_EPISODES + 1, device=self.device)
        self._recent_lengths = torch.zeros(RECENT_EPISODES + 1, device=self.device)
        self._episodes_done = torch.zeros((), dtype=torch.long, device=self.device)

    def _store_code_state(self) -> list[str]:
        # rsl-rl announces each git diff it stores in the run folder (and each checkout it finds none
        # in); the files say it, and the line broke into the progress output.
        with contextlib.redirect_stdout(io.StringIO()):
            return super()._store_code_state()

    def process_env_step(
        self,
        rewards: torch.Tensor,
        dones: torch.Tensor,
        extras: dict,
        intrinsic_rewards: torch.Tensor | None = None,
    ) -> None:
        """rsl-rl's bookkeeping of the step, without waiting for the device."""
        if self.writer is None:
            return
        if intrinsic_rewards is not None:  # RND's split returns: rsl-rl's own (synchronizing) bookkeeping
            super().process_env_step(rewards, dones, extras, intrinsic_rewards)
            return
        if "episode" in extras:
            self.ep_extras.append(extras["episode"])
        elif "log" in extras:
            self.ep_extras.append(extras["log"])
        self.cur_reward_sum += rewards
        self.cur_episode_length += 1

        done = dones.view(-1) > 0
        rank = torch.cumsum(done, 0) - 1  # order of the finished envs, as rsl-rl's nonzero() lists them
        finished = rank[-1] + 1
        # When more than RECENT_EPISODES finish at once, rsl-rl's deque keeps the last of them; keeping
        # only those also makes the slots unique (the order of colliding writes is undefined on a GPU).
        keep = done & (rank >= finished - RECENT_EPISODES)
        slot = torch.where(keep, (self._episodes_done + rank) % RECENT_EPISODES, RECENT_EPISODES)
        self._recent_returns.scatter_(0, slot, self.cur_reward_sum)
        self._recent_lengths.scatter_(0, slot, self.cur_episode_length)
        self._episodes_done += finished
        self.cur_reward_sum.masked_fill_(done, 0.0)
        self.cur_episode_length.masked_fill_(done, 0.0)

    def stop_logging_writer(self) -> None:
        """rsl-rl's stop, and a tensorboard writer closed too: its flush thread would otherwise go on writing
        into the run folder after ``learn`` returns (and race whoever removes or copies the folder)."""
        super().stop_logging_writer()
        close = getattr(self.writer, "close", None)
        if callable(close):
            close()

    def _gather_recent_episodes(self) -> None:
        """Fill rsl-rl's host-side deques from the device ring buffer (one transfer per iteration)."""
        if self.cfg["algorithm"].get("rnd_cfg"):
            return
        filled = min(int(self._episodes_done), RECENT_EPISODES)
        self.rewbuffer.clear()
        self.lenbuffer.clear()
        self.rewbuffer.extend(self._recent_returns[:filled].tolist())
        self.lenbuffer.extend(self._recent_lengths[:filled].tolist())

    def _iteration_figures(self) -> tuple[dict[str, int], dict[str, float]]:
        """From the env's log dicts of this iteration, in one transfer: each ``Sim/*`` fault counter summed,
        each ``Curriculum/*`` value (e.g. the mean terrain level) at its newest log."""
        logs = self.ep_extras
        faults = list(dict.fromkeys(k for log in logs for k in log if k.startswith(FAULT_PREFIX)))
        curricula = list(dict.fromkeys(k for log in logs for k in log if k.startswith(CURRICULUM_PREFIX)))
        if not faults and not curricula:
            return {}, {}

        def value(x: Any) -> torch.Tensor:
            return torch.as_tensor(x, dtype=torch.float32, device=self.device).sum()

        zero = torch.zeros((), device=self.device)
        sums = [sum((value(log.get(k, 0.0)) for log in logs), zero) for k in faults]
        newest = [value(next(log[k] for log in reversed(logs) if k in log)) for k in curricula]
        values = torch.stack([*sums, *newest]).tolist()
        return (
            {k: round(v) for k, v in zip(faults, values[: len(faults)], strict=True)},
            dict(zip(curricula, values[len(faults) :], strict=True)),
        )

    def log(
        self,
        it: int,
        start_it: int,
        total_it: int,
        collect_time: float,
        learn_time: float,
        loss_dict: dict,
        learning_rate: float,
        action_std: torch.Tensor,
        rnd_weight: float | None,
        **kwargs: Any,
    ) -> None:
        if self.end_of_iteration_check is not None:
            self.end_of_iteration_check()
        faults: dict[str, int] = {}
        curricula: dict[str, float] = {}
        if self.writer is not None:
            self._gather_recent_episodes()
            faults, curricula = self._iteration_figures()  # before rsl-rl's log clears the env's log dicts
        with contextlib.redirect_stdout(io.StringIO()):
            super().log(
                it,
                start_it,
                total_it,
                collect_time,
                learn_time,
                loss_dict,
                learning_rate,
                action_std,
                rnd_weight,
                **kwargs,
            )
        if self.writer is not None:
            steps = self.cfg["num_steps_per_env"] * self.num_envs * self.gpu_world_size
            mean_return = statistics.mean(self.rewbuffer) if self.rewbuffer else math.nan
            mean_length = statistics.mean(self.lenbuffer) if self.lenbuffer else math.nan
            done = it + 1 - start_it
            eta = self.tot_time / done * (total_it - it - 1)
            record = {
                "iteration": it + 1,
                "mean_return": mean_return,
                "mean_episode_length": mean_length,
                "steps_per_s": steps / (collect_time + learn_time),
                "collect_steps_per_s": steps / collect_time,
                "collect_time_s": collect_time,
                "learn_time_s": learn_time,
                **{f"loss/{k}": float(v) for k, v in loss_dict.items()},
                **{k: v for k, v in faults.items() if v},  # absent: none that iteration
                **curricula,
            }
            self.history.append(record)
            happened = ", ".join(f"{k.removeprefix(FAULT_PREFIX)} {v}" for k, v in faults.items() if v)
            print(
                f"it {it + 1:>5}/{total_it}  steps/s {record['steps_per_s']:>9,.0f} "
                f"(collect {record['collect_steps_per_s']:,.0f})  return {shown(mean_return, 8, 3)}  "
                f"ep_len {shown(mean_length, 6, 1)}  ETA {datetime.timedelta(seconds=int(eta))}"
                + (f"  faults: {happened}" if happened else ""),
                flush=True,
            )
        if self.stop_requested:
            raise TrainingInterrupted


def shown(value: float, width: int, decimals: int) -> str:
    """A progress-line figure; "—" until it exists (no episode has ended yet), so that it does not read
    as a diverged NaN."""
    return f"{value:{width}.{decimals}f}" if math.isfinite(value) else f"{'—':>{width}}"


class Runner(OnPolicyRunner):
    """OnPolicyRunner with atomic checkpoints, resumable env progress and CPU/gloo distributed support."""

    env: Env

    def __init__(
        self,
        env: Env,
        train_cfg: dict,
        log_dir: str | None = None,
        device: str | None = None,
        on_checkpoint: Callable[[], None] | None = None,
        verbose: bool = False,
    ) -> None:
        """rsl-rl's runner; ``on_checkpoint`` is called at every checkpoint, just before its file is
        written (train.py writes ``metrics.json`` there: the history never lags behind the checkpoints).

        ``device`` defaults to the env's: rsl-rl's own default ("cpu") put a CUDA env's policy and update
        on the CPU, one transfer per step, and made a benchmark's training figure 15x too slow.
        ``verbose``: let rsl-rl print the observation sets and the networks as it builds them (twice
        each, ~40 lines); by default they stay out of the progress output."""
        with contextlib.nullcontext() if verbose else contextlib.redirect_stdout(io.StringIO()):
            super().__init__(env, train_cfg, log_dir=log_dir, device=device or env.device)
        self.on_checkpoint = on_checkpoint
        # rsl-rl checks the env's outputs for NaN after every step, a host synchronization each time; the
        # env counts them on the device instead, and the logger checks the counts once per iteration.
        self.cfg["check_for_nan"] = False
        self.interrupted = False
        # rsl-rl's learn() sets the counter to the index of the running iteration; outside it, this runner
        # keeps it at the number of completed iterations (what a checkpoint's "iter" stores).
        self._learning = False
        self.logger = ProgressLogger(
            log_dir=log_dir,
            cfg=self.cfg,
            env_cfg=env.cfg,
            num_envs=env.num_envs,
            is_distributed=self.is_distributed,
            gpu_world_size=self.gpu_world_size,
            gpu_global_rank=self.gpu_global_rank,
            device=self.device,
            end_of_iteration_check=env.end_of_iteration_check,
        )

    @property
    def is_main_process(self) -> bool:
        return self.gpu_global_rank == 0

    @property
    def iterations_done(self) -> int:
        """Completed iterations, also while :meth:`learn` runs (what a checkpoint's ``iter`` holds)."""
        return self.current_learning_iteration + int(self._learning)

    def checkpoint_info(self) -> dict[str, Any]:
        """What a checkpoint must match to be loaded into an env."""
        obs = self.env.get_observations()
        return {
            "task": self.cfg.get("task"),
            "algo": self.cfg.get("algo"),
            "obs_dims": {k: int(v.shape[-1]) for k, v in obs.items()},
            "num_actions": self.env.num_actions,
        }

    def save(self, path: str, infos: dict | None = None) -> None:
        """Write the checkpoint atomically; ``iter`` counts completed iterations."""
        if not self.is_main_process:
            return
        if self.on_checkpoint is not None:
            self.on_checkpoint()
        saved = self.alg.save()
        saved["iter"] = self.iterations_done
        saved["infos"] = {**(infos or {}), "env": self.env.state_dict(), **self.checkpoint_info()}
        save_checkpoint(saved, path)
        self.logger.save_model(path, self.current_learning_iteration)

    def load(
        self, path: str, load_cfg: dict | None = None, strict: bool = True, map_location: str | None = None
    ) -> dict:
        """Load a checkpoint saved by :meth:`save`, check it fits this env and restore the env's counters.

        A file that is no checkpoint (truncated, other content) or does not fit the networks is a one-line
        ``ValueError`` that names the newest checkpoint in its folder that can be read.
        """
        loaded = read_checkpoint(path, map_location or self.device)
        infos = loaded.get("infos") or {}
        check_compatible(infos, self.checkpoint_info(), path)
        if is_release(loaded):  # plays and evaluates; train.py refuses to resume from it (resume_checkpoint)
            load_cfg = {
                **(load_cfg or {"actor": True, "critic": True, "iteration": True}),
                "optimizer": False,
            }
        try:
            load_iteration = self.alg.load(loaded, load_cfg, strict)
        except (RuntimeError, KeyError, ValueError) as error:  # state_dict keys or shapes that do not fit
            raise ValueError(unloadable_message(path, first_line(error))) from None
        if load_iteration:
            self.current_learning_iteration = loaded["iter"]
        if "env" in infos:
            self.env.load_state_dict(infos["env"])
        return infos

    def learn_until(self, max_iterations: int) -> None:
        """Train until ``max_iterations`` iterations are done in total.

        SIGINT stops training at the end of the running iteration, after saving a checkpoint; then
        ``interrupted`` is set.
        """
        remaining = max_iterations - self.current_learning_iteration
        if remaining <= 0:
            print(f"nothing to do: {self.current_learning_iteration} of {max_iterations} iterations are done")
            return
        previous = signal.getsignal(signal.SIGINT)

        def request_stop(signum: int, frame: Any) -> None:
            print("\ninterrupt: finishing this iteration, then saving a checkpoint", flush=True)
            self.logger.stop_requested = True

        signal.signal(signal.SIGINT, request_stop)
        self._learning = True
        try:
            self.learn(remaining, init_at_random_ep_len=True)
        except TrainingInterrupted:
            self.interrupted = True
            if self.logger.log_dir is not None:
                self.save(os.path.join(self.logger.log_dir, f"model_{self.current_learning_iteration}.pt"))
                self.logger.stop_logging_writer()
        finally:
            self.current_learning_iteration += 1
            self._learning = False
            signal.signal(signal.SIGINT, previous)

    def _configure_multi_gpu(self) -> None:
        """rsl-rl's multi-GPU set-up, extended to CPU processes (gloo), one env per process."""
        if int(os.getenv("WORLD_SIZE", "1")) > 1 and torch.device(self.device).type == "cpu":
            self.gpu_world_size = int(os.environ["WORLD_SIZE"])
            self.gpu_local_rank = int(os.getenv("LOCAL_RANK", "0"))
            self.gpu_global_rank = int(os.getenv("RANK", "0"))
            self.is_distributed = True
            self.cfg["multi_gpu"] = {
                "global_rank": self.gpu_global_rank,
                "local_rank": self.gpu_local_rank,
                "world_size": self.gpu_world_size,
            }
            if not torch.distributed.is_initialized():
                torch.distributed.init_process_group(
                    backend="gloo", rank=self.gpu_global_rank, world_size=self.gpu_world_size
                )
            return
        super()._configure_multi_gpu()


def check_compatible(saved: dict[str, Any], current: dict[str, Any], path: str) -> None:
    """Raise a one-line error when a checkpoint was trained for another task, algo or other sizes."""
    for key in ("task", "algo", "obs_dims", "num_actions"):
        if key in saved and saved[key] != current[key]:
            raise ValueError(
                f"checkpoint {path} is incompatible: its {key} is {saved[key]!r}, "
                f"this run has {current[key]!r}"
            )


def checkpoints_newest_first(folder: str) -> list[str]:
    """The ``model_N.pt`` files of a run folder, highest N first."""
    return [os.path.join(folder, f) for _, f in sorted(checkpoint_names(folder).items(), reverse=True)]


def try_read_checkpoint(path: str, map_location: str = "cpu") -> tuple[dict | None, str]:
    """``(checkpoint, "")`` if ``path`` reads as a checkpoint of :meth:`Runner.save`, else ``(None, why)``."""
    try:
        loaded = torch.load(path, weights_only=False, map_location=map_location)
    # A torn or foreign file fails in many ways (zip reader, unpickler, EOF, missing classes): each is an
    # answer to "does it load", with its reason.
    except Exception as error:
        return None, first_line(error).split(". ")[0]  # torch's zip reader adds a paragraph of advice
    if not isinstance(loaded, dict):
        return None, f"it holds a {type(loaded).__name__}, not a training checkpoint"
    missing = [key for key in CHECKPOINT_KEYS if key not in loaded]
    if missing:
        return None, f"not a training checkpoint: it lacks {', '.join(missing)}"
    return loaded, ""


def newest_readable_checkpoint(folder: str, skip: Iterable[str] = ()) -> str | None:
    """The newest ``model_N.pt`` of ``folder`` that reads as a checkpoint, other than those in ``skip``."""
    skipped = {os.path.abspath(p) for p in skip}
    for path in checkpoints_newest_first(folder):
        if os.path.abspath(path) not in skipped and try_read_checkpoint(path)[0] is not None:
            return path
    return None


def unloadable_message(path: str, reason: str) -> str:
    """One line: why ``path`` does not load, and the newest checkpoint beside it that does."""
    folder = os.path.dirname(os.path.abspath(path))
    good = newest_readable_checkpoint(folder, skip=[path])
    instead = (
        f"the newest checkpoint there that loads is {good}" if good else f"no checkpoint in {folder} loads"
    )
    return f"checkpoint {path} could not be loaded ({reason}); {instead}"


def is_release(checkpoint: dict) -> bool:
    """Whether a read checkpoint is a release: the networks without the optimizer's state."""
    return TRAINING_STATE_KEY not in checkpoint


def release_checkpoint(source: str, target: str) -> None:
    """Write checkpoint ``source`` to ``target`` (atomically) without the optimizer's state: a third of the
    size, enough to play, evaluate, compare and export the policy, not to resume its training."""
    loaded = read_checkpoint(source)
    loaded.pop(TRAINING_STATE_KEY, None)
    save_checkpoint(loaded, target)


def save_checkpoint(checkpoint: dict, path: str) -> None:
    """``torch.save`` through a temporary file and a rename: a reader never finds half a checkpoint."""
    with atomic_output(path) as tmp:
        torch.save(checkpoint, tmp)


def read_checkpoint(path: str, map_location: str = "cpu") -> dict:
    """A checkpoint of :meth:`Runner.save`, read; a one-line ``ValueError`` (:func:`unloadable_message`)
    if the file does not read as one."""
    loaded, reason = try_read_checkpoint(path, map_location)
    if loaded is None:
        raise ValueError(unloadable_message(path, reason))
    return loaded


def latest_checkpoint(path: str) -> str:
    """A checkpoint file, or the newest ``model_*.pt`` of a run folder; one-line errors otherwise."""
    if os.path.isfile(path):
        if not path.endswith(".pt"):
            raise FileNotFoundError(
                f"{path} is not a run folder or a checkpoint (model_*.pt); give one that train.py wrote"
            )
        return path
    if os.path.isdir(path):
        found = checkpoints_newest_first(path)
        if not found:
            raise FileNotFoundError(f"no checkpoint (model_*.pt) in run folder {path}")
        return found[0]
    raise FileNotFoundError(f"checkpoint {path} does not exist (give a model_*.pt file or a run folder)")


def refuse_release(path: str, checkpoint: dict) -> dict:
    """``checkpoint`` if training can resume from it; a one-line ``ValueError`` for a release."""
    if is_release(checkpoint):
        raise ValueError(
            f"checkpoint {path} is a release (no optimizer state): it plays and evaluates but cannot resume "
            "training; resume from the run's own checkpoints, or train anew"
        )
    return checkpoint


def resume_checkpoint(path: str) -> tuple[str, dict, list[tuple[str, str]]]:
    """What ``--resume path`` continues from: ``(checkpoint, its contents, skipped)``.

    A file must load (one-line error otherwise, naming the newest one beside it that does). A run folder
    means its newest checkpoint that loads; newer ones that do not (a torn copy, a full disk) are skipped
    and returned with their reason in ``skipped``.
    """
    if not os.path.isdir(path):
        checkpoint = latest_checkpoint(path)
        return checkpoint, refuse_release(checkpoint, read_checkpoint(checkpoint)), []
    skipped: list[tuple[str, str]] = []
    for checkpoint in checkpoints_newest_first(path):
        loaded, reason = try_read_checkpoint(checkpoint)
        if loaded is not None:
            return checkpoint, refuse_release(checkpoint, loaded), skipped
        skipped.append((checkpoint, reason))
    if skipped:
        raise ValueError(f"no checkpoint in run folder {path} loads (the newest: {skipped[0][1]})")
    raise FileNotFoundError(f"no checkpoint (model_*.pt) in run folder {path}")
