"""Play, evaluate and compare trained policies.

  python play.py RUN_OR_CHECKPOINT                   mp4 of one episode -> <run>/videos/<checkpoint>.mp4
  python play.py RUN --steps 120 --video out.mp4     a fixed number of steps (one frame per step)
  python play.py RUN --eval                          10 episodes -> <run>/eval/<checkpoint>_sampled.json
  python play.py RUN --export                        the actor -> <run>/policy.onnx, policy.pt (TorchScript),
                                                     deploy.json + scene.mjb (examples/deploy_mujoco.py)
  python play.py RUN --export --export-dir DIR       the same into DIR
  python play.py RUN --sim2sim --latency-ms 20       the exported policy on C MuJoCo: 10 episodes, with a
                                                     20 ms action delay (--video out.mp4: one episode)
  python play.py compare RUN1 RUN2 ... --out DIR     re/sm table, Δa plot, spectra, re-sm scatter over runs
  python play.py compare RUN1 RUN2 ... --iteration N the same at model_N.pt of every run
  python play.py release RUN --out DIR               DIR/: the newest checkpoint without the optimizer's
                                                     state (a third of the size; plays, cannot resume),
                                                     config.json and metrics.json

RUN is a run folder of train.py (its newest model_*.pt) or a checkpoint file in one; the task, algo and
networks come from the run's config.json. The evaluation is the paper's: the task's training env with its
observation noise on (--no-observation-noise turns the noise off), one env, 10 episodes, actions sampled
from the policy unless --deterministic asks for its mean; compare evaluates both ways. compare refuses runs
whose checkpoints are at different training iterations: --iteration N picks model_N.pt in each.
--sim2sim runs the exported ONNX policy (its mean action) on C MuJoCo with each task's observation rebuilt
by hand (asap_robotics/sim2sim): no torch network and no MuJoCo-Warp in its loop.
(To play a run folder that is literally named "compare" or "release", write ./compare or ./release.)
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import tasks
from asap_robotics import cli
from asap_robotics.files import checkpoint_names, write_json
from asap_robotics.render import RenderError
from asap_robotics.run_folder import RUN_FILES
from asap_robotics.sim2sim import DEFAULT_CUTOFF_HZ
from asap_robotics.sim2sim.delay import latency_seconds

# torch, MuJoCo-Warp and the evaluation load inside the commands, after the arguments are checked, so that
# --help and a bad argument answer at once.
if TYPE_CHECKING:
    from asap_robotics.evaluate import Policy


class ProgressBar:
    """A one-line progress bar on stderr (a line per quarter when stderr is not a terminal)."""

    def __init__(self, total: int, label: str, width: int = 30) -> None:
        self.total, self.label, self.width = max(total, 1), label, width
        self.count = 0
        self.start = time.time()
        self.live = sys.stderr.isatty()
        self._shown = -1.0

    def update(self) -> None:
        self.count += 1
        now = time.time()
        if self.live and now - self._shown < 0.1 and self.count < self.total:
            return
        quarter = 4 * self.count // self.total
        if not self.live and quarter == 4 * (self.count - 1) // self.total:
            return
        self._shown = now
        rate = self.count / max(now - self.start, 1e-9)
        filled = min(self.width, self.width * self.count // self.total)
        bar = "#" * filled + "." * (self.width - filled)
        line = f"{self.label} [{bar}] {self.count}/{self.total} frames  {rate:.1f} fps"
        sys.stderr.write(f"\r{line}" if self.live else f"{line}\n")
        sys.stderr.flush()

    def close(self) -> None:
        if self.live:
            sys.stderr.write("\n")
            sys.stderr.flush()


def common_arguments() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument(
        "--episodes",
        type=int,
        help="episodes to run to their first done (default: 1 for a video, 10 for --eval and compare); "
        "with several envs they run in parallel, world w counting its episodes k with k·num_envs + w < N",
    )
    p.add_argument(
        "--num-envs", type=int, default=1, help="parallel worlds (default 1, the paper's protocol)"
    )
    p.add_argument(
        "--observation-noise",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the task's training observation noise (default: on, the paper's protocol)",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the evaluation env and the action samples (default 0)"
    )
    p.add_argument("--device", default="auto", help=cli.DEVICE_FORMS)
    return p


def parse_play_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        parents=[common_arguments()],
    )
    p.add_argument("checkpoint", metavar="RUN_OR_CHECKPOINT", help="run folder or model_*.pt")
    p.add_argument("--eval", action="store_true", help="evaluate: write the eval JSON (+ npz of actions)")
    p.add_argument("--deterministic", action="store_true", help="act with the policy's mean, not samples")
    p.add_argument(
        "--export",
        action="store_true",
        help="write policy.onnx and policy.pt (TorchScript) of the actor beside the checkpoint: input the "
        "actor's observations, output its mean action; normalizer included, no predictor head. Alone it "
        "writes only these; with --eval, --video or --steps it goes on to them",
    )
    p.add_argument(
        "--export-dir",
        metavar="DIR",
        help="where --export writes, and --sim2sim reads, the exported policy (default: the run folder)",
    )
    p.add_argument(
        "--sim2sim",
        action="store_true",
        help="run the exported policy (policy.onnx, deploy.json) on C MuJoCo, one world at the task's "
        "control rate, the observation rebuilt from MjData; prints re, sm, torque rate, jerk and the "
        "high-frequency share of the actions (JSON with --out)",
    )
    p.add_argument(
        "--latency-ms",
        type=float,
        metavar="L",
        help="--sim2sim: every action reaches the actuators L ms of simulated time late (default 0)",
    )
    p.add_argument(
        "--cutoff-hz",
        type=float,
        metavar="F",
        help=f"--sim2sim: the high-frequency share counts action power above F Hz "
        f"(default {DEFAULT_CUTOFF_HZ:g})",
    )
    p.add_argument(
        "--out",
        help="eval JSON path (default: <run>/eval/<checkpoint>_<sampled|deterministic>[_no_noise].json); "
        "with --sim2sim: its report (default: none written)",
    )
    p.add_argument("--steps", type=int, help="video of this many steps instead of whole episodes")
    p.add_argument("--video", help="mp4 path (default: <run>/videos/<checkpoint>.mp4; with --eval: none)")
    p.add_argument("--width", type=int, default=640, help="video width in pixels, even (default 640)")
    p.add_argument("--height", type=int, default=480, help="video height in pixels, even (default 480)")
    p.add_argument(
        "--video-quality",
        type=float,
        default=7.0,
        metavar="Q",
        help="H.264 quality, 1 (smallest file) to 10 (default 7, near lossless)",
    )
    p.add_argument("--tile", type=int, default=1, help="render the first N worlds in a grid (default 1)")
    p.add_argument(
        "--sub-terrain",
        metavar="NAME",
        help="start every world on tiles of this sub-terrain type (tasks with a terrain, e.g. anymal_rough's "
        "pyramid_stairs_inv: stairs up out of a pit)",
    )
    p.add_argument(
        "--terrain-level",
        type=int,
        metavar="N",
        help="difficulty row of those tiles (default: the highest level training starts at)",
    )
    return p.parse_args(argv)


def parse_compare_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="play.py compare",
        description="Evaluate runs at equal training iterations (method = each run's algo), with sampled "
        "and with mean actions; write a re/sm table beside the paper's, the Δa plot, spectra and an re-sm "
        "scatter.",
        parents=[common_arguments()],
    )
    p.add_argument(
        "runs", nargs="+", metavar="RUN", help="run folders (their newest checkpoint) or checkpoints"
    )
    p.add_argument(
        "--iteration",
        type=int,
        metavar="N",
        help="compare model_N.pt of every run (default: each run's newest; they must be at equal iterations)",
    )
    p.add_argument(
        "--allow-unequal-iterations",
        action="store_true",
        help="compare checkpoints at different training iterations anyway (said in table.md's first line)",
    )
    p.add_argument(
        "--joint",
        type=int,
        help="action dim of the Δa plot (default: the task's first joint, e.g. Franka joint 1)",
    )
    p.add_argument("--out", help="output folder (default: results/compare_<task>)")
    p.add_argument(
        "--broad",
        action="store_true",
        help="also the broad evaluation (broad.md, broad.json): --broad-episodes per run over --broad-envs "
        "envs, on a terrain task per sub-terrain type at the level each run's training reached",
    )
    p.add_argument("--broad-episodes", type=int, default=50, help="episodes per run (and type) (default 50)")
    p.add_argument("--broad-envs", type=int, default=10, help="envs of the broad evaluation (default 10)")
    p.add_argument(
        "--broad-levels",
        choices=("reached", "common"),
        default="reached",
        help="on a terrain task, play each type at the level each run's training reached (default; broad.*) "
        "or at the lowest any of the runs reached, the same tiles for all (broad_common_level.*)",
    )
    return p.parse_args(argv)


def check_positive(name: str, value: int | None) -> None:
    if value is not None and value < 1:
        raise ValueError(f"{name} must be at least 1, got {value}")


MAX_VIDEO_SIDE = 8192
"""The largest frame side asked of the offscreen buffer: OpenGL renderbuffers stop at 8192 or 16384
pixels depending on the driver, and a bigger request failed with a traceback from inside MuJoCo."""


def check_video_size(width: int, height: int) -> None:
    for name, value in (("--width", width), ("--height", height)):
        if value < 2 or value % 2:
            raise ValueError(
                f"{name} {value} must be a positive even number of pixels (H.264 needs even sizes)"
            )
        if value > MAX_VIDEO_SIDE:
            raise ValueError(f"{name} {value} is more than the offscreen buffer's {MAX_VIDEO_SIDE} pixels")


VIDEO_EXTENSIONS = (".mp4", ".mkv", ".mov", ".avi")
"""Containers that take the H.264 stream the video writer makes."""


def check_video_path(path: str | None) -> None:
    if path is None:
        return
    if os.path.splitext(path)[1].lower() not in VIDEO_EXTENSIONS:
        raise ValueError(f"--video {path}: the file must end in one of {', '.join(VIDEO_EXTENSIONS)}")
    if os.path.isdir(path):
        raise ValueError(f"--video {path} is a folder; give a file name")


def default_video_path(checkpoint: str) -> str:
    stem = os.path.splitext(os.path.basename(checkpoint))[0]
    return os.path.join(os.path.dirname(checkpoint), "videos", f"{stem}.mp4")


SIM2SIM_ONLY = ("--latency-ms", "--cutoff-hz")
NOT_FOR_SIM2SIM = {
    "--eval": "it evaluates the torch policy in the training env; --sim2sim is its own evaluation",
    "--deterministic": "the exported policy gives its mean action already",
    "--sub-terrain": "sim2sim starts where the task's curriculum starts a single env",
    "--terrain-level": "sim2sim starts where the task's curriculum starts a single env",
}


def check_sim2sim_args(args: argparse.Namespace) -> None:
    """One-line errors for flags that --sim2sim does not take, or that only it takes."""
    if not args.sim2sim:
        for flag in SIM2SIM_ONLY:
            if getattr(args, flag[2:].replace("-", "_")) is not None:
                raise ValueError(f"{flag} applies to --sim2sim runs only; add --sim2sim")
        return
    if args.latency_ms is not None:
        latency_seconds(args.latency_ms)
    if args.cutoff_hz is not None and not (math.isfinite(args.cutoff_hz) and args.cutoff_hz > 0.0):
        raise ValueError(f"--cutoff-hz must be a frequency above 0 Hz, got {args.cutoff_hz}")
    for flag, why in NOT_FOR_SIM2SIM.items():
        if getattr(args, flag[2:].replace("-", "_")) not in (None, False):
            raise ValueError(f"{flag} does not go with --sim2sim: {why}")
    for flag in ("--num-envs", "--tile"):
        if getattr(args, flag[2:].replace("-", "_")) != 1:
            raise ValueError(f"{flag} does not go with --sim2sim, which runs one world")


def export(policy: Policy, folder: str) -> None:
    """The actor's ONNX and TorchScript files, and deploy.json and scene.mjb, into ``folder``."""
    from asap_robotics.evaluate import file_sha256
    from asap_robotics.export import export_policy
    from asap_robotics.sim2sim.spec import write_deployment

    onnx_path, torchscript_path = export_policy(policy.actor, folder)
    source = {
        "checkpoint": policy.checkpoint,
        "sha256": file_sha256(policy.checkpoint),
        "iterations": policy.iteration,
        "algo": policy.algo,
    }
    spec_path, model_path = write_deployment(
        folder, policy.task, list(policy.actor.obs_groups), policy.env.num_actions, source
    )
    print(
        f"wrote {onnx_path} and {torchscript_path} from {policy.checkpoint}: obs "
        f"(batch, {policy.actor.obs_dim}) = {' + '.join(policy.actor.obs_groups)} -> actions "
        f"(batch, {policy.env.num_actions}); {os.path.basename(spec_path)} and "
        f"{os.path.basename(model_path)} for examples/deploy_mujoco.py"
    )


def play(args: argparse.Namespace) -> int:
    for name in ("--episodes", "--steps", "--num-envs", "--tile"):
        check_positive(name, getattr(args, name[2:].replace("-", "_")))
    check_sim2sim_args(args)
    cli.check_folder_path("--export-dir", args.export_dir)
    if args.out is not None and (args.out == "" or os.path.isdir(args.out)):
        raise ValueError(f"--out {args.out!r} names a folder or nothing; give the report's file name")
    if args.eval and args.steps is not None:
        raise ValueError("--steps makes a video of fixed length; --eval runs whole episodes (use --episodes)")
    want_video = args.video is not None if args.sim2sim else (not args.eval or args.video is not None)
    if want_video:
        check_video_size(args.width, args.height)
        check_video_path(args.video)
        if not 1.0 <= args.video_quality <= 10.0:
            raise ValueError(f"--video-quality {args.video_quality} must lie between 1 and 10")
    if args.terrain_level is not None and args.sub_terrain is None:
        raise ValueError("--terrain-level picks the row of --sub-terrain's tiles; give --sub-terrain too")
    if args.terrain_level is not None and args.terrain_level < 0:
        raise ValueError(f"--terrain-level {args.terrain_level} is off the grid: levels count from 0")
    if args.sim2sim and not args.export:
        return sim2sim(args)
    from asap_robotics.evaluate import (
        default_report_path,
        evaluate,
        format_summary,
        load_policy,
        rollout,
        save_report,
    )
    from asap_robotics.render import EnvRenderer, video_writer

    policy = load_policy(args.checkpoint, args.num_envs, args.device, args.seed, args.observation_noise)
    env = policy.env
    if args.sub_terrain is not None:
        env.start_on_sub_terrain(args.sub_terrain, args.terrain_level)
    if args.export:
        export(policy, args.export_dir or policy.run_dir)
        if args.sim2sim:
            return sim2sim(args)
        if not (args.eval or args.video or args.steps):
            return 0
    num_episodes = args.episodes or (10 if args.eval else 1)
    mode = "deterministic" if args.deterministic else "sampled"
    noise = "on" if args.observation_noise else "off"
    print(
        f"{policy.task} / {policy.algo}: {policy.checkpoint} (after {policy.iteration} iterations), "
        f"{env.num_envs} env(s) on {env.device}, {mode} actions, observation noise {noise}"
    )

    def run(on_state: Callable[[], None] | None = None) -> None:
        if args.eval:
            report, episodes = evaluate(policy, num_episodes, args.deterministic, on_state=on_state)
            path = args.out or default_report_path(
                policy.checkpoint, args.deterministic, args.observation_noise
            )
            save_report(path, report, episodes)
            print(format_summary(report))
            print(f"wrote {path} and {os.path.splitext(path)[0]}.npz")
        else:
            limit = None if args.steps else num_episodes
            for e in rollout(policy, args.deterministic, limit, args.steps, on_state):
                print(f"  world {e.world} episode {e.index}: length {e.length}  re {e.re:.4f}  sm {e.sm:.4f}")

    if not want_video:
        run()
        return 0

    renderer = EnvRenderer(env, tasks.get(policy.task).camera, args.width, args.height, args.tile)
    video_path = args.video or default_video_path(policy.checkpoint)
    # Episodes can end early, so the bar's total is the most frames the run can take.
    total = args.steps or math.ceil(num_episodes / env.num_envs) * env.max_episode_length
    progress = ProgressBar(total, f"rendering ({renderer.backend})")
    fps = 1.0 / env.step_dt
    try:
        with video_writer(video_path, fps=fps, quality=args.video_quality) as video:

            def record() -> None:
                video.append_data(renderer.frame())
                progress.update()

            run(record)
    finally:
        progress.close()
        renderer.close()
    elapsed = time.time() - progress.start
    print(
        f"wrote {video_path}: {progress.count} frames, {fps:.0f} fps video "
        f"({progress.count / max(elapsed, 1e-9):.1f} frames simulated and rendered per second)"
    )
    return 0


def sim2sim(args: argparse.Namespace) -> int:
    """``--sim2sim``: the exported policy on C MuJoCo; a summary, and with ``--video`` an mp4 of it."""
    import mujoco
    import numpy as np

    from asap_robotics.evaluate import read_run_config
    from asap_robotics.render import TERRAIN_VIEW_RADIUS_M, SceneRenderer, video_writer
    from asap_robotics.rl.runner import latest_checkpoint
    from asap_robotics.sim2sim.loop import format_sim2sim_summary, open_exported, run_episodes

    checkpoint = os.path.abspath(latest_checkpoint(args.checkpoint))
    config = read_run_config(checkpoint)
    folder = args.export_dir or os.path.dirname(checkpoint)
    latency = args.latency_ms or 0.0
    sim = open_exported(folder, checkpoint, config["task"], latency, args.observation_noise, args.seed)
    num_episodes = args.episodes or (1 if args.video else 10)
    noise = "on" if args.observation_noise else "off"
    print(
        f"{config['task']} / {config['algo']}: {folder}/policy.onnx on C MuJoCo {mujoco.__version__}, "
        f"{num_episodes} episode(s), latency {latency:g} ms, observation noise {noise}"
    )
    cutoff = DEFAULT_CUTOFF_HZ if args.cutoff_hz is None else args.cutoff_hz
    if args.video is None:
        report = run_episodes(sim, num_episodes, cutoff, args.steps)
    else:
        view_radius = TERRAIN_VIEW_RADIUS_M if sim.deploy.terrain is not None else None
        renderer = SceneRenderer(sim.model, args.width, args.height, view_radius=view_radius)
        camera = tasks.get(config["task"]).camera
        base = sim.deploy.base.id
        fps = 1.0 / float(sim.control_dt)
        progress = ProgressBar(num_episodes * (args.steps or sim.deploy.max_episode_length), "rendering")
        try:
            with video_writer(args.video, fps=fps, quality=args.video_quality) as video:

                def record(d: mujoco.MjData) -> None:
                    lookat = np.asarray(camera.lookat) + (d.xpos[base] if camera.follow_robot else 0.0)
                    video.append_data(renderer.render(d, camera, lookat, sim.deploy.markers(d)))
                    progress.update()

                report = run_episodes(sim, num_episodes, cutoff, args.steps, record)
        finally:
            progress.close()
            renderer.close()
        print(f"wrote {args.video}: {progress.count} frames, {fps:.0f} fps")
    report.update(checkpoint=checkpoint, algo=config["algo"], export=os.path.abspath(folder))
    print(format_sim2sim_summary(report))
    if args.out:
        write_json(args.out, report)
        print(f"wrote {args.out}")
    return 0


def compare_command(args: argparse.Namespace) -> int:
    for name in ("--episodes", "--num-envs", "--broad-episodes", "--broad-envs"):
        check_positive(name, getattr(args, name[2:].replace("-", "_")))
    if args.iteration is not None and args.iteration < 0:
        raise ValueError(f"--iteration must be at least 0, got {args.iteration}")
    cli.check_folder_path("--out", args.out)
    from asap_robotics.broad_evaluation import REPORT_NAMES, broad_evaluation
    from asap_robotics.compare import compare
    from asap_robotics.evaluate import read_run_config
    from asap_robotics.rl.runner import latest_checkpoint

    out = args.out or os.path.join(
        "results", f"compare_{read_run_config(latest_checkpoint(args.runs[0]))['task']}"
    )
    compare(
        args.runs,
        out,
        joint=args.joint,
        iteration=args.iteration,
        allow_unequal_iterations=args.allow_unequal_iterations,
        num_episodes=args.episodes or 10,
        num_envs=args.num_envs,
        seed=args.seed,
        device=args.device,
        observation_noise=args.observation_noise,
    )
    written = "table.md, table.csv, delta_a_joint<k>.png, spectra.png, re_sm_scatter.png, compare.json"
    if args.broad:
        broad_evaluation(
            args.runs,
            out,
            iteration=args.iteration,
            episodes=args.broad_episodes,
            num_envs=args.broad_envs,
            seed=args.seed,
            device=args.device,
            observation_noise=args.observation_noise,
            levels=args.broad_levels,
        )
        name = REPORT_NAMES[args.broad_levels]
        written += f", {name}.md, {name}.json"
    print(f"wrote {out}/: {written}")
    return 0


def parse_release_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="play.py release",
        description="Write a run's checkpoint without the optimizer's state, with config.json and "
        "metrics.json, into a folder: a policy to publish, which plays, evaluates and exports like the run.",
    )
    p.add_argument(
        "run", metavar="RUN_OR_CHECKPOINT", help="run folder (its newest checkpoint) or checkpoint"
    )
    p.add_argument("--out", required=True, help="folder to write (created; it must hold no other checkpoint)")
    return p.parse_args(argv)


def release_command(args: argparse.Namespace) -> int:
    cli.check_folder_path("--out", args.out)
    from asap_robotics.evaluate import read_run_config
    from asap_robotics.rl.runner import latest_checkpoint, release_checkpoint

    checkpoint = latest_checkpoint(args.run)
    run_dir = os.path.dirname(os.path.abspath(checkpoint))
    read_run_config(checkpoint)  # a checkpoint outside a train.py run folder fails here, in one line
    target = os.path.join(args.out, os.path.basename(checkpoint))
    if os.path.abspath(args.out) == run_dir:
        raise ValueError(
            f"--out {args.out} is the run's own folder: a release there would replace its checkpoint"
        )
    if os.path.isdir(args.out):
        others = [name for _, name in sorted(checkpoint_names(args.out).items(), reverse=True)]
        others = [name for name in others if name != os.path.basename(target)]
        if others:
            raise ValueError(
                f"--out {args.out} already holds {others[0]}: play would pick the newest "
                "checkpoint there; give a folder without other checkpoints"
            )
    os.makedirs(args.out, exist_ok=True)
    release_checkpoint(checkpoint, target)
    for name in RUN_FILES:
        if os.path.isfile(os.path.join(run_dir, name)):
            shutil.copyfile(os.path.join(run_dir, name), os.path.join(args.out, name))
    size = os.path.getsize(target) / 1e6
    print(
        f"released {checkpoint} -> {target} ({size:.1f} MB, from {os.path.getsize(checkpoint) / 1e6:.1f} MB)"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "compare":
        args = parse_compare_args(argv[1:])
        command = compare_command
    elif argv and argv[0] == "release":
        args = parse_release_args(argv[1:])
        command = release_command
    else:
        args = parse_play_args(argv)
        command = play
    cli.check_device_name("--device", getattr(args, "device", None))
    return command(args)


if __name__ == "__main__":
    cli.run(main, {RenderError: 1})
