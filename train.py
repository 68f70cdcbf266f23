"""Train a policy: ``python train.py --task reach --algo asap``.

With no arguments it trains Franka reach with PPO on whatever device is present: the reference setup
(4096 envs, the task's iterations) on a GPU, a small one that finishes in minutes on a CPU.
Several GPUs: ``torchrun --nproc_per_node N train.py ...`` (one env per process, gradients all-reduced).

``--resume RUN`` continues a run as itself: task, algo, seed, env count, λ and PPO settings come from the
run's config.json, iterations and curriculum from the checkpoint. A flag that contradicts the run is an
error; --max-iterations, --save-interval, --device and the speed switches may change.
"""

from __future__ import annotations

import argparse
import copy
import inspect
import os
import sys
import time
from dataclasses import dataclass, field
from dataclasses import fields as dataclass_fields
from datetime import datetime
from typing import TYPE_CHECKING, Any

import tasks
from asap_robotics import cli
from asap_robotics.files import (
    checkpoint_iteration,
    checkpoint_names,
    move_into_superseded,
    read_json,
    write_json,
)
from asap_robotics.rl.config import ALGORITHMS, LAYOUTS, METHODS, TEMPORAL_FORMS, train_cfg
from asap_robotics.run_folder import CONFIG, METRICS, read_config
from asap_robotics.speed import SpeedSwitches

# torch, rsl-rl, MuJoCo-Warp and Warp load only once the arguments have been parsed and checked, so that
# --help and a bad argument answer in well under a second (they are imported inside train()).
if TYPE_CHECKING:
    from asap_robotics.config import EnvConfig
    from asap_robotics.env import Env
    from asap_robotics.rl.runner import Runner
    from asap_robotics.training_video import TrainingVideo

VIDEO_INTERVAL = 100
"""Iterations between the starts of two training videos (Isaac Lab: 2000 env steps, ~83 iterations)."""
VIDEO_LENGTH = 200
"""Env steps per training video (Isaac Lab's default)."""

DEFAULT_TASK = "reach"
DEFAULT_ALGO = "ppo"

# A CPU run is sized to show learning within minutes on two cores.
CPU_NUM_ENVS = 256
CPU_MAX_ITERATIONS = 500

SMOOTHNESS_FLAGS: dict[str, str] = {
    # setting (rl.config.COMMAND_LINE_TERMS) -> what its flag sets; which algos take it comes from their
    # terms dataclasses (rl.config.METHODS)
    "lambda_s": "spatial weight λS (ASAP: alignment with the prediction; CAPS: perturbed-state term)",
    "lambda_p": "predictor weight λP",
    "lambda_t": "temporal weight λT (ASAP, Grad-CAPS: second difference; CAPS: consecutive means)",
    "temporal_form": "form of the Grad-CAPS term L_T",
}

MAX_SMOOTHNESS_WEIGHT = 1e3
"""The largest λ a flag takes: the paper's are at most 1 (temporal 1e-2 or below); beyond 1e3 the term is
all the update sees (a λS of 1e30 gave losses of 7e28 and no learning)."""

MAY_CHANGE_ON_RESUME = "--max-iterations, --save-interval, --device and the speed switches ({})".format(
    ", ".join("--" + f.name.replace("_", "-") for f in dataclass_fields(SpeedSwitches))
)


def flag(name: str) -> str:
    """The command-line flag of an argument name: ``lambda_s`` -> ``--lambda-s``."""
    return "--" + name.replace("_", "-")


def algorithm_defaults(algo: str) -> dict[str, Any]:
    """The keyword arguments of ``algo``'s algorithm class and their defaults, read from its constructor
    (imports the class, and so torch)."""
    from rsl_rl.utils import resolve_callable

    signature = inspect.signature(resolve_callable(METHODS[algo].algorithm))
    return {name: p.default for name, p in signature.parameters.items() if p.kind is not p.VAR_KEYWORD}


def algos_taking(name: str) -> list[str]:
    """The algos whose algorithm class has the smoothness keyword argument ``name``."""
    return [algo for algo, method in METHODS.items() if name in method.smoothness_flags]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", help=f"one of: {', '.join(tasks.NAMES)} (default: {DEFAULT_TASK})")
    p.add_argument("--algo", help=f"one of: {', '.join(ALGORITHMS)} (default: {DEFAULT_ALGO})")
    p.add_argument("--num-envs", type=int, help="parallel worlds (default: the task's on GPU, 256 on CPU)")
    p.add_argument(
        "--max-iterations", type=int, help="total iterations (default: the task's on GPU, 500 on CPU)"
    )
    p.add_argument(
        "--seed", type=int, help="seed (default: the task's, 42); each torchrun rank adds its rank"
    )
    p.add_argument("--device", default="auto", help=cli.DEVICE_FORMS)
    p.add_argument("--run-dir", help="run folder (default: runs/<task>/<date>_<algo>_s<seed>)")
    p.add_argument(
        "--resume",
        metavar="RUN",
        help="run folder (its newest checkpoint that loads) or checkpoint file to continue, with the run's "
        f"own settings; only {MAY_CHANGE_ON_RESUME} may change",
    )
    p.add_argument("--save-interval", type=int, help="iterations between checkpoints (default: the task's)")
    for name, what in SMOOTHNESS_FLAGS.items():
        takers = ", ".join(algos_taking(name)) or "no algo"
        if name == "temporal_form":
            p.add_argument(flag(name), choices=TEMPORAL_FORMS, help=f"{what}; for {takers}")
        else:
            p.add_argument(
                flag(name), type=float, help=f"{what}; for {takers} (default: the task's, else the algo's)"
            )
    p.add_argument(
        "--mini-batch-layout",
        choices=LAYOUTS,
        help="what a PPO mini-batch holds: shuffled transitions (rsl-rl's; default) or whole env "
        "trajectories, whose earlier rows give ASAP and the baselines s_{t-1}, s_{t-2} without a forward "
        "of their own",
    )
    p.add_argument(
        "--step-graph",
        action=argparse.BooleanOptionalAction,
        help="replay the whole env step from one CUDA graph (default: on with CUDA)",
    )
    p.add_argument(
        "--compile-step",
        action=argparse.BooleanOptionalAction,
        help="torch.compile the env step's torch part (default: on with CUDA and Triton)",
    )
    p.add_argument(
        "--capture-update",
        action=argparse.BooleanOptionalAction,
        help="run each mini-batch step of the PPO update (every algo's) as one recorded CUDA graph, without "
        "a host sync (default: on with CUDA)",
    )
    p.add_argument(
        "--compile-terms",
        action=argparse.BooleanOptionalAction,
        help="torch.compile the smoothness terms (ASAP's, the baselines') into a few fused kernels, inside "
        "the captured update step (default: off there; needs Triton on CUDA)",
    )
    p.add_argument(
        "--video",
        action="store_true",
        help="record world 0 for --video-length steps every --video-interval iterations into "
        "<run>/videos/iteration_<N>.mp4 (only those steps are slower)",
    )
    p.add_argument(
        "--video-interval",
        type=int,
        help=f"iterations between the starts of two videos (default {VIDEO_INTERVAL})",
    )
    p.add_argument("--video-length", type=int, help=f"env steps per video (default {VIDEO_LENGTH})")
    p.add_argument(
        "--verbose",
        action="store_true",
        help="also print what rsl-rl prints as it builds the runner (observation sets, networks)",
    )
    args = p.parse_args(argv)
    for name, default in (("video_interval", VIDEO_INTERVAL), ("video_length", VIDEO_LENGTH)):
        if getattr(args, name) is not None and not args.video:
            raise ValueError(f"{flag(name)} sets up --video; add --video")
        if getattr(args, name) is None:
            setattr(args, name, default)
    return args


def check_values(args: argparse.Namespace) -> None:
    """One-line errors for values no run can take, before anything is built or written."""
    for name in ("num_envs", "max_iterations", "save_interval", "video_interval", "video_length"):
        cli.check_positive(flag(name), getattr(args, name))
    cli.check_device_name("--device", args.device)
    if args.seed is not None and args.seed < 0:
        raise ValueError(f"--seed must be ≥ 0, got {args.seed}")
    for name in SMOOTHNESS_FLAGS:
        if name != "temporal_form":
            cli.check_finite_non_negative(flag(name), getattr(args, name), at_most=MAX_SMOOTHNESS_WEIGHT)
    if args.task is not None:
        tasks.check(args.task)
    cli.check_folder_path("--run-dir", args.run_dir)
    if not args.resume:  # a resume's algo is the run's, read later
        smoothness_overrides(args, args.algo or DEFAULT_ALGO)
    if args.algo is not None and args.algo not in ALGORITHMS:
        raise ValueError(f"unknown algo {args.algo!r}; choose one of: {', '.join(ALGORITHMS)}")


def smoothness_overrides(args: argparse.Namespace, algo: str) -> dict[str, Any]:
    """The smoothness flags given, as keyword arguments of ``algo``; an error for one it does not take."""
    given = {name: getattr(args, name) for name in SMOOTHNESS_FLAGS if getattr(args, name) is not None}
    for name in given:
        if name not in METHODS[algo].smoothness_flags:
            raise ValueError(
                f"{flag(name)} is not used by algo {algo}; it is used by {', '.join(algos_taking(name))}"
            )
    return given


@dataclass
class Session:
    """What may differ between the start of a run and each of its resumes (config.json's ``resumes``)."""

    max_iterations: int
    save_interval: int
    device: str
    speed: SpeedSwitches = field(default_factory=SpeedSwitches)
    """The speed switches as given (None: the device's default, resolved by the env and the algorithm)."""
    checkpoint: str | None = None
    """The file name (in the run folder) of the checkpoint resumed from (None for the run's start)."""
    iteration: int = 0
    """Iterations done when the session began."""
    skipped: list[str] = field(default_factory=list)
    """Newer checkpoints of the run folder that did not load, with why."""

    def record(self) -> dict[str, Any]:
        """The session as config.json records it (the switches flat, as runs have always had them)."""
        fields_ = {k: v for k, v in vars(self).items() if k != "speed"}
        return {**fields_, **self.speed.record()}


def new_run(args: argparse.Namespace, device: str, world_size: int) -> tuple[dict[str, Any], Session]:
    """The config of a new run from the task's defaults and the flags, and its first session."""
    name = args.task or DEFAULT_TASK
    task = tasks.get(name)
    algo = args.algo or DEFAULT_ALGO
    overrides = smoothness_overrides(args, algo)
    on_gpu = device.startswith("cuda")
    agent = task.agent_config()
    if args.save_interval:
        agent.save_interval = args.save_interval
    if args.mini_batch_layout:
        agent.mini_batch_layout = args.mini_batch_layout
    cfg = train_cfg(agent, algo, overrides)
    num_envs = args.num_envs or (task.num_envs if on_gpu else CPU_NUM_ENVS)
    if cfg["algorithm"].get("mini_batch_layout") == "trajectories":
        from asap_robotics.rl.mini_batches import envs_per_trajectory_mini_batch

        envs_per_trajectory_mini_batch(num_envs, cfg["algorithm"]["num_mini_batches"])  # one env at least
    seed = agent.seed if args.seed is None else args.seed
    cfg["task"] = name
    cfg["seed"] = seed
    config = {
        "task": name,
        "algo": algo,
        "num_envs": num_envs,
        "seed": seed,
        "world_size": world_size,
        "algorithm": cfg["algorithm"],
        "train_cfg": cfg,
    }
    session = Session(
        max_iterations=args.max_iterations or (agent.max_iterations if on_gpu else CPU_MAX_ITERATIONS),
        save_interval=agent.save_interval,
        device=device,
        speed=SpeedSwitches.from_args(args),
    )
    return config, session


def last_session(config: dict[str, Any]) -> dict[str, Any]:
    """The settings of the run's latest session: its last resume, or its start."""
    start = {
        "max_iterations": config["max_iterations"],
        "save_interval": config["train_cfg"]["save_interval"],
        **SpeedSwitches.from_record(config).record(),
    }
    return {**start, **(config.get("resumes") or [{}])[-1]}


def resumed_run(
    args: argparse.Namespace, run_dir: str, world_size: int, device: str, iteration: int
) -> tuple[dict[str, Any], Session]:
    """The config of the run in ``run_dir`` and the session that resumes it at ``iteration``.

    Flags that fix the run (task, algo, seed, env count, λ) must agree with it; the others default to
    the run's latest session.
    """
    config = read_config(run_dir, "a resume")
    algo = config["algo"]
    fixed = {
        "task": (args.task, config["task"]),
        "algo": (args.algo, algo),
        "seed": (args.seed, config["seed"]),
        "num_envs": (args.num_envs, config["num_envs"]),
    }
    defaults = algorithm_defaults(algo)
    for name, given in smoothness_overrides(args, algo).items():  # after --algo: it decides which apply
        fixed[name] = (given, config["train_cfg"]["algorithm"].get(name, defaults[name]))
    saved_layout = config["train_cfg"]["algorithm"].get(
        "mini_batch_layout", defaults.get("mini_batch_layout")
    )
    fixed["mini_batch_layout"] = (args.mini_batch_layout, saved_layout)
    for name, (given, saved) in fixed.items():
        if given is not None and given != saved:
            raise ValueError(
                f"{flag(name)} {given} contradicts the run in {run_dir}, which has {saved}; a resume keeps "
                f"the run's settings (only {MAY_CHANGE_ON_RESUME} may change)"
            )
    if world_size != config.get("world_size", 1):
        raise ValueError(
            f"{world_size} process(es) contradict the run in {run_dir}, which ran on "
            f"{config.get('world_size', 1)} (torchrun --nproc_per_node)"
        )
    latest = last_session(config)
    session = Session(
        max_iterations=args.max_iterations or latest["max_iterations"],
        save_interval=args.save_interval or latest["save_interval"],
        device=device,
        speed=SpeedSwitches.from_args(args).over(SpeedSwitches.from_record(latest)),
        iteration=iteration,
    )
    if session.max_iterations <= iteration:
        if args.max_iterations is None:
            raise ValueError(
                f"the run in {run_dir} is complete ({iteration} of {session.max_iterations} iterations "
                f"done); give --max-iterations above {iteration} to train it further"
            )
        raise ValueError(
            f"--max-iterations {args.max_iterations} leaves nothing to do: the checkpoint has {iteration} "
            "iterations done; give a larger total"
        )
    return config, session


def new_run_dir(args: argparse.Namespace, config: dict[str, Any]) -> str:
    """The folder of a new run; an error if it already holds another run's checkpoints."""
    if args.run_dir:
        run_dir = args.run_dir
    else:
        stamp = datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
        run_dir = os.path.join("runs", config["task"], f"{stamp}_{config['algo']}_s{config['seed']}")
    if checkpoint_names(run_dir):
        raise ValueError(
            f"run folder {run_dir} already holds checkpoints; continue that run with --resume {run_dir}, "
            "or choose another --run-dir"
        )
    return run_dir


@dataclass
class MetricsFile:
    """``metrics.json``: the run's summary and per-iteration history, rewritten atomically at every
    checkpoint and at the end, so that a killed run keeps its history up to its newest checkpoint."""

    path: str
    fields: dict[str, Any]
    """Fixed entries (task, algo, ...)."""
    earlier_history: list[dict[str, float]]
    """Iterations of earlier sessions, up to the checkpoint this session resumed from."""
    earlier_wall_s: float
    """Training wall time of earlier sessions."""

    @classmethod
    def for_session(cls, run_dir: str, fields: dict[str, Any], resumed_at: int | None) -> MetricsFile:
        """The run's metrics file; a resume keeps the history up to its checkpoint's iteration."""
        path = os.path.join(run_dir, METRICS)
        earlier = read_json(path) if resumed_at is not None and os.path.exists(path) else {}
        history = [h for h in earlier.get("history", []) if h["iteration"] <= (resumed_at or 0)]
        return cls(path, fields, history, earlier.get("train_wall_time_s", 0.0))

    def write(self, runner: Runner, wall_s: float, finished: bool = False) -> None:
        history = self.earlier_history + runner.logger.history
        steps = [h["steps_per_s"] for h in history]
        write_json(
            self.path,
            {
                **self.fields,
                "iterations_done": runner.iterations_done,
                "finished": finished,
                "interrupted": runner.interrupted,
                "train_wall_time_s": self.earlier_wall_s + wall_s,
                "first": history[0] if history else None,
                "last": history[-1] if history else None,
                "mean_steps_per_s": sum(steps) / max(len(steps), 1),
                "history": history,
            },
        )


def main(argv: list[str] | None = None) -> int:
    """Train as the command line says; the exit code is 0, or 130 after an interrupt."""
    runner = train(parse_args(argv))
    import torch

    if runner.is_distributed and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()
    return 130 if runner.interrupted else 0


def move_newer_checkpoints_aside(run_dir: str, resumed: str) -> str | None:
    """Move the checkpoints newer than ``resumed`` into a ``superseded_<date>`` folder of the run.

    Resuming from an older checkpoint starts a new branch; the old branch's newer ``model_N.pt`` files
    would otherwise sit beside the new ones (where ``compare --iteration N`` picks them up) until the new
    branch overwrites them. Returns the folder, None when there was nothing newer.
    """
    number = checkpoint_iteration(os.path.basename(resumed))
    newer = [
        os.path.join(run_dir, name)
        for n, name in sorted(checkpoint_names(run_dir).items(), reverse=True)
        if number is not None and n > number
    ]
    if not newer:
        return None
    folder = move_into_superseded(newer, run_dir)
    names = ", ".join(os.path.basename(p) for p in reversed(newer))
    print(
        f"note: moved {names} (newer than {os.path.basename(resumed)}, the old branch) to {folder}",
        file=sys.stderr,
    )
    return folder


def train(args: argparse.Namespace) -> Runner:
    """Check the arguments, build the env and the runner, train, and write the run folder."""
    check_values(args)
    import torch

    from asap_robotics.config import to_jsonable
    from asap_robotics.rl.runner import Runner, resume_checkpoint
    from asap_robotics.sim import resolve_device, use_cpu_threads

    world_size = int(os.getenv("WORLD_SIZE", "1"))
    rank = int(os.getenv("RANK", "0"))
    device = resolve_device(args.device)
    use_cpu_threads(device)
    if world_size > 1 and device.startswith("cuda"):
        device = f"cuda:{int(os.getenv('LOCAL_RANK', '0'))}"
        torch.cuda.set_device(device)

    resume: str | None = None
    if args.resume:
        resume, loaded, skipped = resume_checkpoint(args.resume)
        run_dir = os.path.dirname(resume) or "."
        if args.run_dir and os.path.abspath(args.run_dir) != os.path.abspath(run_dir):
            raise ValueError(f"--run-dir {args.run_dir} contradicts --resume: that run's folder is {run_dir}")
        config, session = resumed_run(args, run_dir, world_size, device, loaded["iter"])
        # Names in the run folder, not paths: the run folder travels (device archives, releases).
        session.checkpoint = os.path.basename(resume)
        session.skipped = [f"{os.path.basename(path)}: {reason}" for path, reason in skipped]
        if rank == 0:
            for path, reason in skipped:
                print(f"warning: skipping {path}, it could not be loaded ({reason})", file=sys.stderr)
            move_newer_checkpoints_aside(run_dir, resume)
    else:
        config, session = new_run(args, device, world_size)
        run_dir = new_run_dir(args, config)
    cfg = copy.deepcopy(config["train_cfg"])
    cfg["save_interval"] = session.save_interval
    if session.speed.capture_update is not None:
        cfg["algorithm"]["capture_update"] = session.speed.capture_update
    if session.speed.compile_terms is not None:
        cfg["algorithm"]["compile_smoothness"] = session.speed.compile_terms
    seed = config["seed"] + rank

    torch.manual_seed(seed)
    print(
        f"task {config['task']} ({tasks.get(config['task']).isaac_lab_id}), algo {config['algo']}, "
        f"{config['num_envs']} envs on {device}, seed {seed}, {session.max_iterations} iterations "
        f"-> {run_dir}",
        flush=True,
    )
    start = time.time()

    def log_once_per_rollout(env_cfg: EnvConfig) -> None:
        env_cfg.log_interval_steps = cfg["num_steps_per_env"]

    env = tasks.make_env(
        config["task"],
        config["num_envs"],
        device=device,
        seed=seed,
        capture_step=session.speed.step_graph,
        compile_step=session.speed.compile_step,
        configure=log_once_per_rollout,
    )
    print(f"env ready in {time.time() - start:.1f} s (first use of a model compiles its kernels)", flush=True)

    runner = Runner(env, cfg, log_dir=run_dir if rank == 0 else None, device=device, verbose=args.verbose)
    if resume:
        runner.load(resume)
        print(f"resumed from {resume} at iteration {runner.current_learning_iteration}", flush=True)

    metrics: MetricsFile | None = None
    if rank == 0:
        os.makedirs(run_dir, exist_ok=True)
        if resume:
            config["resumes"] = [
                *config.get("resumes", []),
                {**session.record(), "time": datetime.now().isoformat()},
            ]
        else:
            config.update(
                device=device,
                max_iterations=session.max_iterations,
                **session.speed.record(),
                env=to_jsonable(env.cfg),
                resumes=[],
            )
        write_json(os.path.join(run_dir, CONFIG), config)
        fields = {
            "task": config["task"],
            "algo": config["algo"],
            "num_envs": config["num_envs"],
            "device": device,
            "device_name": torch.cuda.get_device_name(device) if device.startswith("cuda") else "cpu",
            "seed": config["seed"],
            "world_size": world_size,
            "max_iterations": session.max_iterations,
        }
        metrics = MetricsFile.for_session(run_dir, fields, session.iteration if resume else None)

    video = training_video(args, env, runner, config["task"], run_dir, session.iteration)
    train_start = time.time()
    if metrics is not None:
        runner.on_checkpoint = lambda: metrics.write(runner, time.time() - train_start)
    try:
        runner.learn_until(session.max_iterations)
    finally:
        if video is not None:
            video.close()
    wall = time.time() - train_start

    if metrics is not None:
        metrics.write(runner, wall, finished=not runner.interrupted)
        if video is not None and video.written:
            print(f"wrote {len(video.written)} video(s) to {os.path.dirname(video.written[0])}")
        print(f"{'stopped' if runner.interrupted else 'done'} after {wall:.0f} s; run folder {run_dir}")
    return runner


def training_video(
    args: argparse.Namespace, env: Env, runner: Runner, task: str, run_dir: str, iteration: int
) -> TrainingVideo | None:
    """``--video``: world 0 recorded every ``--video-interval`` iterations (the main process only), each
    recording also sent to the run's tensorboard log."""
    if not args.video or int(os.getenv("RANK", "0")) != 0:
        return None
    from asap_robotics.render import RenderError
    from asap_robotics.training_video import TrainingVideo, tensorboard_gif

    def to_tensorboard(path: str, started_at: int) -> None:
        writer = runner.logger.writer  # made when training starts; a tensorboard SummaryWriter by default
        if hasattr(writer, "_get_file_writer"):
            tag = f"videos/{os.path.splitext(os.path.basename(path))[0]}"
            tensorboard_gif(writer, tag, path, started_at, fps=1.0 / env.step_dt)

    try:
        return TrainingVideo(
            env,
            tasks.get(task).camera,
            os.path.join(run_dir, "videos"),
            args.video_interval,
            args.video_length,
            runner.cfg["num_steps_per_env"],
            first_iteration=iteration,
            on_written=to_tensorboard,
        )
    except RenderError as error:
        raise ValueError(f"--video: {error}") from None


if __name__ == "__main__":
    cli.run(main)
