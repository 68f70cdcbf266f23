"""play.py on real MuJoCo and real tiny training runs: videos, eval reports, comparisons, bad input."""

from __future__ import annotations

import copy
import csv
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

# Before mujoco is imported anywhere: mujoco picks its default GL backend at import.
os.environ.setdefault("MUJOCO_GL", "egl")

import imageio.v2 as imageio
import numpy as np
import pytest

import play
import tasks
import train
from asap_robotics import render
from asap_robotics.compare import compare
from asap_robotics.evaluate import load_policy, load_report, rollout
from asap_robotics.rl.runner import latest_checkpoint

ROOT = Path(__file__).resolve().parent.parent
REACH_MAX_EPISODE_LENGTH = 360


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One tiny PPO and one tiny ASAP reach run (2 iterations on 8 envs)."""
    base = tmp_path_factory.mktemp("runs")
    made = {}
    for algo in ("ppo", "asap"):
        run_dir = base / algo
        args = ["--algo", algo, "--num-envs", "8", "--max-iterations", "2", "--device", "cpu", "--seed", "1"]
        assert train.main([*args, "--run-dir", str(run_dir)]) == 0
        made[algo] = run_dir
    return made


def test_video_has_the_requested_frames_and_shows_the_scene(runs: dict[str, Path], tmp_path: Path) -> None:
    path = tmp_path / "clip.mp4"
    argv = [str(runs["asap"]), "--steps", "12", "--width", "160", "--height", "120", "--video", str(path)]
    assert play.main(argv) == 0
    frames = np.stack(imageio.mimread(path))
    assert frames.shape == (12, 120, 160, 3)
    for frame in frames[[0, -1]]:
        assert frame.std() > 10.0
        assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 20


def test_an_interrupted_video_keeps_the_one_it_was_replacing(tmp_path: Path) -> None:
    path = tmp_path / "clip.mp4"
    black = np.zeros((16, 16, 3), np.uint8)
    with render.video_writer(str(path), fps=10) as writer:
        for _ in range(3):
            writer.append_data(black)
    before = path.read_bytes()

    with pytest.raises(RuntimeError, match="stopped"), render.video_writer(str(path), fps=10) as writer:
        writer.append_data(black + 255)
        raise RuntimeError("stopped")

    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["clip.mp4"]
    assert len(imageio.mimread(path)) == 3


def test_video_defaults_to_the_run_folder_and_tiles_worlds(runs: dict[str, Path]) -> None:
    argv = [str(runs["ppo"]), "--steps", "3", "--width", "160", "--height", "120", "--num-envs", "4"]
    assert play.main([*argv, "--tile", "4"]) == 0
    frames = np.stack(imageio.mimread(runs["ppo"] / "videos" / "model_1.mp4"))
    assert frames.shape == (3, 120, 160, 3)
    quadrants = [frames[0, :60, :80], frames[0, :60, 80:], frames[0, 60:, :80], frames[0, 60:, 80:]]
    assert all(q.std() > 10.0 for q in quadrants)


def test_eval_report_fields_and_ranges(runs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "eval.json"
    argv = [str(runs["asap"]), "--eval", "--episodes", "3", "--num-envs", "2", "--out", str(out)]
    assert play.main(argv) == 0
    report, arrays = load_report(str(out))
    assert report["task"] == "reach" and report["algo"] == "asap"
    assert report["actions"] == "sampled" and report["deterministic"] is False
    assert report["observation_noise"] is True and report["env_config"] == "training"
    assert report["buffer_overflows"] == {}  # reach has no contacts; its joint limits fit njmax
    assert report["num_episodes"] == 3 and len(report["episodes"]) == 3
    # World 0 gives its first two episodes, world 1 its first: the set is fixed before the rollout.
    assert [(e["index"], e["world"]) for e in report["episodes"]] == [(0, 0), (0, 1), (1, 0)]
    for episode in report["episodes"]:
        assert math.isfinite(episode["re"])
        assert episode["sm"] >= 0.0
        assert 1 <= episode["length"] <= REACH_MAX_EPISODE_LENGTH
        assert 0.0 <= episode["ee_pose/position_error"] < 2.0
    for name in ("re", "sm", "length", "ee_pose/position_error"):
        assert set(report["summary"][name]) == {"mean", "std"}
        assert math.isfinite(report["summary"][name]["mean"])
    assert arrays["actions"].shape == (3, max(arrays["lengths"]), 7)
    assert arrays["lengths"].tolist() == [e["length"] for e in report["episodes"]]
    assert np.isfinite(arrays["actions"][0, : arrays["lengths"][0]]).all()


def _first_actions(run: Path, deterministic: bool, steps: int = 20) -> np.ndarray:
    """Actions of the first steps of a fresh play env, read back from the env (no episode has to end)."""
    policy = load_policy(str(run), num_envs=1, device="cpu", seed=5)
    applied: list[np.ndarray] = []
    # Before each step the env still holds the previous step's action.
    rollout(
        policy,
        deterministic,
        max_steps=steps,
        on_state=lambda: applied.append(policy.env.action.numpy().copy()),
    )
    return np.concatenate(applied[1:])


def test_evaluation_defaults_to_the_training_env_with_observation_noise(runs: dict[str, Path]) -> None:
    """The paper's protocol: the task's training env, its observation noise on; one switch turns it off."""
    noisy = load_policy(str(runs["ppo"]), num_envs=2, device="cpu", seed=7)
    assert noisy.env.play is False and noisy.env.observation_noise is True
    quiet = load_policy(str(runs["ppo"]), num_envs=2, device="cpu", seed=7, observation_noise=False)
    assert quiet.observation_noise is False and quiet.env.observation_noise is False
    # Same seed, same state: the observations differ by the noise alone (reach: joint pos/vel, U±0.01).
    difference = noisy.env.get_observations()["policy"] - quiet.env.get_observations()["policy"]
    assert 0.0 < difference.abs().max() <= 0.01 + 1e-6
    args = play.parse_play_args([str(runs["ppo"]), "--eval"])
    assert args.observation_noise is True and args.episodes is None
    assert play.parse_play_args([str(runs["ppo"]), "--no-observation-noise"]).observation_noise is False
    compare_args = play.parse_compare_args([str(runs["ppo"])])
    assert compare_args.observation_noise is True and compare_args.num_envs == 1


def test_deterministic_actions_repeat_and_sampled_ones_differ(runs: dict[str, Path]) -> None:
    first, second = _first_actions(runs["ppo"], True), _first_actions(runs["ppo"], True)
    np.testing.assert_array_equal(first, second)
    assert not np.allclose(first, _first_actions(runs["ppo"], False))


def test_evaluation_rewards_use_the_play_envs_initial_weights(runs: dict[str, Path]) -> None:
    policy = load_policy(str(runs["ppo"]), num_envs=1, device="cpu")
    initial = {name: term.weight for name, term in tasks.get("reach").env_config().rewards.items()}
    assert policy.env.reward_weights == initial
    # Just before reach's curriculum step (4500 env steps) a training env would switch its penalties.
    policy.env.common_step_counter = 4499
    rollout(policy, max_steps=3)
    assert policy.env.reward_weights == initial


def test_compare_writes_the_table_and_figures_and_reuses_reports(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "compare"
    argv = ["compare", str(runs["ppo"]), str(runs["asap"]), "--episodes", "2", "--num-envs", "2"]
    assert play.main([*argv, "--out", str(out)]) == 0
    names = (
        "delta_a_joint0.png",
        "spectra.png",
        "re_sm_scatter.png",
        "table.md",
        "table.csv",
        "compare.json",
    )
    for name in names:
        assert (out / name).stat().st_size > 0, name
    for name in ("delta_a_joint0.png", "re_sm_scatter.png"):
        assert imageio.imread(out / name).std() > 5.0, name
    with open(out / "table.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["method"] for r in rows] == ["ppo", "asap"]
    for row in rows:
        assert row["runs"] == "1" and row["episodes"] == "2"
        for key in ("sm_mean", "sm_det_mean", "sm_pooled_mean"):
            assert float(row[key]) >= 0.0, key
        assert math.isfinite(float(row["re_mean"])) and math.isfinite(float(row["re_det_mean"]))
        assert float(row["ee_error_cm_mean"]) > 0.0
        assert math.isnan(float(row["re_std"]))  # one run: no std over runs
    assert [float(rows[0]["paper_re"]), float(rows[0]["paper_sm"])] == [0.380, 0.959]  # the registry's
    table = (out / "table.md").read_text()
    header = "| method | runs | re | sm | re, mean action | sm, mean action | ee error (cm) |"
    assert f"{header} paper re | paper sm |" in table
    assert "| PPO | 1 |" in table and "| ASAP | 1 |" in table
    change = next(line for line in table.splitlines() if line.startswith("| PPO → ASAP |"))
    ppo_re, asap_re = float(rows[0]["re_mean"]), float(rows[1]["re_mean"])
    assert f"{100 * (asap_re - ppo_re) / abs(ppo_re):+.1f} %" in change
    assert "+38.2 % | -31.4 % |" in change  # the paper's 0.380 -> 0.525 and 0.959 -> 0.658
    assert "observation noise on" in table and "after 2 training iterations" in table
    summary = json.loads((out / "compare.json").read_text())
    assert summary["joint"] == 0 and summary["iterations"] == [2] and summary["observation_noise"] is True
    for run in summary["runs"]:  # both modes evaluated, each report stored next to its checkpoint
        assert set(run["reports"]) == {"sampled", "deterministic"}
        assert run["reports"]["sampled"].endswith("model_1_sampled.json")
        assert run["reports"]["deterministic"].endswith("model_1_deterministic.json")
        assert run["trained_on"] == "cpu"  # the device train.py recorded, for tables that name the card
        assert run["buffer_overflows"] == {"sampled": {}, "deterministic": {}}  # counted, none dropped

    lines: list[str] = []
    compare(
        [str(runs["ppo"])], str(tmp_path / "again"), joint=3, num_episodes=2, num_envs=2, log=lines.append
    )
    assert "reused" in lines[0] and "reused" in lines[1]
    assert (tmp_path / "again" / "delta_a_joint3.png").exists()

    # Other settings evaluate anew, and the earlier reports are kept, not overwritten.
    eval_dir = runs["ppo"] / "eval"
    earlier = json.loads((eval_dir / "model_1_sampled.json").read_text())
    lines.clear()
    compare([str(runs["ppo"])], str(tmp_path / "quick"), num_episodes=1, num_envs=1, log=lines.append)
    assert "evaluated" in lines[0]
    kept = sorted(eval_dir.glob("superseded_*/model_1_sampled.json"))
    assert kept and json.loads(kept[-1].read_text()) == earlier
    assert json.loads((eval_dir / "model_1_sampled.json").read_text())["num_episodes"] == 1


def test_compare_broad_evaluates_each_run_over_more_episodes_and_tests_the_differences(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "broad"
    argv = ["compare", str(runs["ppo"]), str(runs["asap"]), "--episodes", "2", "--num-envs", "2"]
    assert play.main([*argv, "--broad", "--broad-episodes", "4", "--broad-envs", "2", "--out", str(out)]) == 0
    broad = json.loads((out / "broad.json").read_text())
    assert [r["method"] for r in broad["runs"]] == ["ppo", "asap"]
    for run in broad["runs"]:
        assert len(run["by_type"]["all"]) == 4 and run["levels"] == {}  # reach has no terrain
    entry = broad["table"]["all"]
    assert entry["methods"]["ppo"]["episodes"] == 4 and entry["methods"]["asap"]["runs"] == 1
    pooled = entry["differences"]["sm"]["pooled_episodes"]
    assert pooled["n_base"] == pooled["n_other"] == 4 and math.isfinite(pooled["p"])
    assert "| all | PPO | 1 | 4 |" in (out / "broad.md").read_text()
    with pytest.raises(ValueError, match="--broad-episodes must be at least 1, got 0"):
        play.main([*argv, "--broad", "--broad-episodes", "0", "--out", str(out)])


def test_compare_refuses_unequal_iterations_and_compares_a_chosen_one(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    behind = tmp_path / "ppo_behind"
    shutil.copytree(runs["ppo"], behind)
    (behind / "model_1.pt").unlink()  # its newest is now model_0.pt, after 1 iteration
    with pytest.raises(ValueError) as error:
        play.main(
            ["compare", str(behind), str(runs["asap"]), "--episodes", "1", "--out", str(tmp_path / "c")]
        )
    message = str(error.value)
    assert "\n" not in message
    assert f"{behind}: model_0.pt after 1 iterations" in message
    assert f"{runs['asap']}: model_1.pt after 2 iterations" in message
    assert "--iteration N (every run has model_N.pt for N in {0})" in message
    with pytest.raises(FileNotFoundError, match=r"has no model_1.pt \(its checkpoints: N = 0\)"):
        play.main(["compare", str(behind), str(runs["asap"]), "--iteration", "1"])

    out = tmp_path / "at_0"
    argv = ["compare", str(behind), str(runs["asap"]), "--iteration", "0", "--episodes", "1"]
    assert play.main([*argv, "--no-observation-noise", "--out", str(out)]) == 0
    summary = json.loads((out / "compare.json").read_text())
    assert summary["iterations"] == [1] and summary["observation_noise"] is False
    assert [os.path.basename(r["checkpoint"]) for r in summary["runs"]] == ["model_0.pt", "model_0.pt"]
    assert summary["runs"][0]["reports"]["sampled"].endswith("model_0_sampled_no_noise.json")
    assert "observation noise off" in (out / "table.md").read_text()

    # Asked for, unequal checkpoints are compared, and every output says so.
    out = tmp_path / "unequal"
    argv = ["compare", str(behind), str(runs["asap"]), "--allow-unequal-iterations", "--episodes", "1"]
    assert play.main([*argv, "--out", str(out)]) == 0
    summary = json.loads((out / "compare.json").read_text())
    assert summary["iterations"] == [1, 2] and summary["equal_iterations"] is False
    assert (out / "table.md").read_text().startswith("**Warning: these checkpoints are at UNEQUAL")


def test_compare_refuses_runs_that_trained_differently(runs: dict[str, Path], tmp_path: Path) -> None:
    """A method's runs may differ in their seed (and speed switches) only; every method's PPO is the same."""
    from asap_robotics.compare import check_equal_training, read_run_config

    configs = {name: read_run_config(latest_checkpoint(str(path))) for name, path in runs.items()}

    def variant(name: str, **algorithm: object) -> dict:
        config = copy.deepcopy(configs[name])
        config["train_cfg"]["algorithm"].update(algorithm)
        return config

    seed_and_speed = {**variant("asap", capture_update=True, compile_smoothness=True), "seed": 7}
    check_equal_training({"ppo": configs["ppo"], "asap": configs["asap"], "asap_s7": seed_and_speed})
    with pytest.raises(
        ValueError, match=r"^the ASAP runs trained differently: asap has lambda_s 1.0, asap_l"
    ):
        check_equal_training({"asap": configs["asap"], "asap_l": variant("asap", lambda_s=0.5)})
    with pytest.raises(
        ValueError, match=r"^the methods trained with different mini_batch_layout: PPO \(ppo\)"
    ):
        layout = variant("asap", mini_batch_layout="trajectories")
        check_equal_training({"ppo": configs["ppo"], "asap": layout})
    more_envs = {**configs["asap"], "num_envs": 2 * configs["asap"]["num_envs"]}
    with pytest.raises(ValueError, match=r"^the methods trained with different num_envs"):
        check_equal_training({"ppo": configs["ppo"], "asap": more_envs})

    # Through play.py compare, before anything is evaluated
    other = tmp_path / "asap_lambda"
    shutil.copytree(runs["asap"], other)
    config = json.loads((other / "config.json").read_text())
    config["train_cfg"]["algorithm"]["lambda_s"] = 0.5
    (other / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match="a method's runs may differ in their seed only") as error:
        play.main(["compare", str(runs["asap"]), str(other), "--out", str(tmp_path / "c")])
    assert "\n" not in str(error.value) and not (tmp_path / "c").exists()


def test_pareto_front_keeps_the_points_no_other_beats() -> None:
    from asap_robotics.compare import pareto_front

    points = [(0.5, 1.0), (0.6, 1.2), (0.4, 0.9), (0.45, 1.1), (0.6, 1.3), (0.3, 0.9)]
    # (0.45, 1.1) loses to (0.5, 1.0); (0.6, 1.3) to (0.6, 1.2); (0.3, 0.9) to (0.4, 0.9)
    assert pareto_front(points) == [2, 0, 1]


def test_render_error_is_one_line_naming_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(render, "BACKENDS", ("no_such_gl",))
    monkeypatch.setattr(render, "_working_backend", None)
    with pytest.raises(render.RenderError) as error:
        render.open_gl_context(64, 48)
    message = str(error.value)
    assert "\n" not in message
    assert message.startswith(render.NO_OPENGL)


def _play_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(ROOT / "play.py"), *args], capture_output=True, text=True, cwd=ROOT, timeout=300
    )


def test_bad_input_exits_2_with_one_line(runs: dict[str, Path], tmp_path: Path) -> None:
    no_config = tmp_path / "no_config"
    no_config.mkdir()
    shutil.copy(runs["ppo"] / "model_1.pt", no_config / "model_1.pt")
    unknown_task = tmp_path / "unknown_task"
    shutil.copytree(runs["ppo"], unknown_task)
    config = json.loads((unknown_task / "config.json").read_text())
    (unknown_task / "config.json").write_text(json.dumps({**config, "task": "juggle"}))

    cases = {
        str(tmp_path / "missing"): "does not exist",
        str(no_config): "has no config.json",
        str(unknown_task): "unknown task 'juggle'; choose one of: anymal_rough, lift, reach, repose",
        str(ROOT / "README.md"): "README.md is not a run folder or a checkpoint",
    }
    for path, expected in cases.items():
        with pytest.raises((ValueError, FileNotFoundError), match=expected):
            play.main([path, "--eval"])
    with pytest.raises(ValueError, match="--width 161 must be a positive even number"):
        play.main([str(runs["ppo"]), "--width", "161"])
    with pytest.raises(ValueError, match="--height 20000 is more than the offscreen buffer's 8192 pixels"):
        play.main([str(runs["ppo"]), "--height", "20000"])
    with pytest.raises(ValueError, match="sub-terrain 'pyramid_stairs' asked for, but this task has no"):
        play.main([str(runs["ppo"]), "--eval", "--sub-terrain", "pyramid_stairs"])
    with pytest.raises(ValueError, match="--terrain-level picks the row of --sub-terrain's tiles"):
        play.main([str(runs["ppo"]), "--terrain-level", "3"])
    with pytest.raises(ValueError, match=r"--video out.txt: the file must end in one of \.mp4, \.mkv"):
        play.main([str(runs["ppo"]), "--video", "out.txt"])
    with pytest.raises(ValueError, match="--terrain-level -1 is off the grid: levels count from 0"):
        play.main([str(runs["ppo"]), "--sub-terrain", "pyramid_stairs", "--terrain-level", "-1"])
    with pytest.raises(ValueError, match="--joint 7 is out of range: reach has 7 action dims"):
        play.main(
            ["compare", str(runs["ppo"]), "--joint", "7", "--episodes", "1", "--out", str(tmp_path / "c")]
        )

    result = _play_cli(str(runs["ppo"]), "--device", "tpu")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1] == (
        "error: unknown --device 'tpu'; choose one of: auto, cpu, cuda, cuda:N"
    )
    # Well formed, but not on this machine: said once torch knows the devices.
    result = _play_cli(str(runs["ppo"]), "--device", "cuda:3")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1].startswith("error: device 'cuda:3' is not available here")
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["release", "{run}", "--out", "{file}"], "--out {file} is a file; give a folder"),
        (["compare", "{run}", "--out", "{file}"], "--out {file} is a file; give a folder"),
        (["{run}", "--export", "--export-dir", "{file}"], "--export-dir {file} is a file; give a folder"),
        (["{run}", "--eval", "--out", "{dir}"], "--out '{dir}' names a folder or nothing"),
        (["{run}", "--video", "{dir}/clip.txt"], "--video {dir}/clip.txt: the file must end in one of"),
        (["{run}", "--height", "20000"], "--height 20000 is more than the offscreen buffer's 8192 pixels"),
    ],
)
def test_paths_of_the_wrong_kind_are_one_line_through_the_cli_and_nothing_is_written(
    runs: dict[str, Path], tmp_path: Path, args: list[str], said: str
) -> None:
    taken = tmp_path / "notes.txt"
    taken.write_text("mine")
    folder = tmp_path / "out"
    folder.mkdir()
    names = {"run": str(runs["ppo"]), "file": str(taken), "dir": str(folder)}
    before = sorted(p.name for p in runs["ppo"].rglob("*"))
    result = _play_cli(*(a.format(**names) for a in args))
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {said.format(**names)}"), result.stderr
    assert taken.read_text() == "mine" and not any(folder.iterdir())
    assert sorted(p.name for p in runs["ppo"].rglob("*")) == before


def test_a_small_object_near_the_camera_is_drawn_in_a_scene_hundreds_of_metres_wide() -> None:
    """MuJoCo's near plane is a fraction of the model's extent (3 m on ANYmal's terrain); the renderer keeps
    it a few centimetres from the camera, so a robot seen from 1.5 m is drawn whole."""
    spec = render.mujoco.MjSpec()
    spec.worldbody.add_geom(type=render.mujoco.mjtGeom.mjGEOM_BOX, size=[150, 150, 0.1], pos=[0, 0, -0.1])
    spec.worldbody.add_geom(
        type=render.mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.1, 0, 0], pos=[0, 0, 0.1], rgba=[1, 0, 0, 1]
    )
    model = spec.compile()
    assert model.stat.extent * model.vis.map.znear > 1.5  # MuJoCo's own near plane would cut the sphere
    data = render.mujoco.MjData(model)
    render.mujoco.mj_forward(model, data)
    renderer = render.SceneRenderer(model, 160, 120)
    try:
        camera = render.Camera(distance=1.5, elevation=-30.0)
        image = renderer.render(data, camera, np.zeros(3))
    finally:
        renderer.close()
    pixels = image.astype(int)
    red = (pixels[..., 0] > 40) & (pixels[..., 0] > 2 * pixels[..., 1:].max(axis=-1))
    assert red[50:70, 70:90].sum() > 100  # the sphere, ~16 pixels wide, in the image's centre


def test_a_view_radius_leaves_far_static_geoms_out_of_the_scene_and_keeps_the_rest() -> None:
    spec = render.mujoco.MjSpec()
    for x in (0.0, 3.0, 40.0):  # two boxes near the look-at point, one 40 m away
        spec.worldbody.add_geom(type=render.mujoco.mjtGeom.mjGEOM_BOX, size=[1, 1, 0.1], pos=[x, 0, 0])
    body = spec.worldbody.add_body(pos=[45.0, 0, 1])  # moving bodies are drawn wherever they are
    body.add_freejoint()
    body.add_geom(type=render.mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.1, 0, 0])
    model = spec.compile()
    data = render.mujoco.MjData(model)
    render.mujoco.mj_forward(model, data)
    camera = render.Camera(distance=5.0)
    drawn = {}
    for radius in (None, 20.0):
        renderer = render.SceneRenderer(model, 64, 48, view_radius=radius)
        try:
            renderer.render(data, camera, np.zeros(3))
            drawn[radius] = sorted(int(g.objid) for g in renderer.scene.geoms[: renderer.scene.ngeom])
        finally:
            renderer.close()
    assert drawn[None] == [0, 1, 2, 3] and drawn[20.0] == [0, 1, 3]
    np.testing.assert_array_equal(model.geom_rgba[:, 3], 1.0)  # the caller's model is untouched


def test_a_release_acts_like_its_run_is_a_third_of_its_size_and_cannot_resume(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    released = tmp_path / "asap_s1"
    assert play.main(["release", str(runs["asap"]), "--out", str(released)]) == 0
    assert sorted(p.name for p in released.iterdir()) == ["config.json", "metrics.json", "model_1.pt"]
    full, slim = (os.path.getsize(run / "model_1.pt") for run in (runs["asap"], released))
    assert slim < 0.5 * full  # Adam's two moments per parameter were two thirds of it
    np.testing.assert_array_equal(_first_actions(released, True), _first_actions(runs["asap"], True))
    assert play.main([str(released), "--export"]) == 0

    with pytest.raises(ValueError, match=r"model_1\.pt is a release \(no optimizer state\): .*cannot resume"):
        train.main(["--resume", str(released), "--max-iterations", "3", "--device", "cpu"])
    with pytest.raises(ValueError, match="is the run's own folder"):
        play.main(["release", str(runs["ppo"]), "--out", str(runs["ppo"])])
    shutil.copy(runs["ppo"] / "model_1.pt", released / "model_0.pt")
    with pytest.raises(ValueError, match=r"already holds model_0\.pt"):
        play.main(["release", str(runs["ppo"]) + "/model_1.pt", "--out", str(released)])


def test_compare_offers_the_broad_level_choices_the_broad_evaluation_knows() -> None:
    """play.py names the choices itself (its parser stays light, without torch); each of the module's must be
    among them (one the module lacks is refused by ``broad_evaluation``)."""
    from asap_robotics.broad_evaluation import LEVEL_CHOICES

    for level in LEVEL_CHOICES:
        assert play.parse_compare_args(["run", "--broad-levels", level]).broad_levels == level
    with pytest.raises(SystemExit):
        play.parse_compare_args(["run", "--broad-levels", "lowest"])
