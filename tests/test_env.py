"""The env core on the reach task: shapes, noise, time-outs, partial resets, randomization, blow-ups."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import mujoco
import pytest
import torch
from conftest import reach_config_with_nan

import tasks
from asap_robotics import mdp
from asap_robotics.config import EnvConfig, EventTerm, ObservationTerm
from asap_robotics.env import Env
from asap_robotics.env_view import EnvView
from asap_robotics.mdp import Term
from asap_robotics.sim import resolve_device

# Layout of reach's policy vector: joint_pos (9), joint_vel (9), pose_command (7), actions (7).
JOINTS = slice(0, 18)
REST = slice(18, 32)


def test_shapes_match_isaac_lab_reach(reach_env: Env) -> None:
    obs = reach_env.get_observations()
    assert obs["policy"].shape == (8, 32)
    assert obs["critic"].shape == (8, 32)
    assert reach_env.num_actions == 7
    assert reach_env.max_episode_length == 360
    obs, reward, dones, extras = reach_env.step(torch.zeros(8, 7))
    assert reward.shape == (8,) and reward.dtype == torch.float32
    assert dones.shape == (8,) and dones.dtype == torch.bool
    assert extras["time_outs"].shape == (8,)
    assert torch.isfinite(obs["policy"]).all()


def test_noise_only_in_policy_group_and_only_in_training(reach_env: Env, reach_play_env: Env) -> None:
    for _ in range(3):
        obs, *_ = reach_env.step(torch.randn(8, 7) * 0.3)
        diff = (obs["policy"] - obs["critic"]).abs()
        assert 0.0 < diff[:, JOINTS].max() <= 0.01 + 1e-6
        assert diff[:, REST].max() == 0.0
    for _ in range(3):
        obs, *_ = reach_play_env.step(torch.randn(8, 7) * 0.3)
        assert torch.equal(obs["policy"], obs["critic"])


def test_time_out_after_360_steps(reach_env: Env) -> None:
    zeros = torch.zeros(8, 7)
    for _ in range(359):
        _, _, dones, extras = reach_env.step(zeros)
        assert not dones.any()
    _, _, dones, extras = reach_env.step(zeros)
    assert dones.all()
    assert extras["time_outs"].all()
    assert (reach_env.episode_length_buf == 0).all()


def test_resetting_some_worlds_leaves_the_others_untouched(reach_env: Env) -> None:
    env = reach_env
    for _ in range(5):
        env.step(torch.randn(8, 7) * 0.5)
    before = {
        "qpos": env.sim.qpos.clone(),
        "qvel": env.sim.qvel.clone(),
        "ctrl": env.sim.ctrl.clone(),
        "xpos": env.sim.xpos.clone(),
        "command": env.commands["ee_pose"].command.clone(),
        "action": env.action.clone(),
        "length": env.episode_length_buf.clone(),
    }
    mask = torch.tensor([True, False] * 4)
    env._reset(mask)
    keep = ~mask
    for name, value in [
        ("qpos", env.sim.qpos),
        ("qvel", env.sim.qvel),
        ("ctrl", env.sim.ctrl),
        ("xpos", env.sim.xpos),
        ("command", env.commands["ee_pose"].command),
        ("action", env.action),
        ("length", env.episode_length_buf),
    ]:
        assert torch.equal(value[keep], before[name][keep]), name
    assert (env.episode_length_buf[mask] == 0).all()
    assert (env.sim.qvel[mask] == 0).all()
    assert (env.action[mask] == 0).all()
    # Reset by scale (0.5, 1.5) of the default pose: joints whose default is 0 stay at 0.
    q = env.robot.joint_pos[mask]
    default = env.robot.default_joint_pos[mask]
    assert torch.equal(q[:, [0, 2, 4]], torch.zeros_like(q[:, [0, 2, 4]]))
    ratio = q[:, [1, 3, 5, 6]] / default[:, [1, 3, 5, 6]]
    assert ((ratio >= 0.5 - 1e-6) & (ratio <= 1.5 + 1e-6)).all()
    assert not torch.equal(env.sim.qpos[mask], before["qpos"][mask])


def _reach_with_mass_randomization(num_envs: int) -> Env:
    cfg = tasks.get("reach").env_config()
    cfg.events = {
        **cfg.events,
        "link_masses": mdp.randomize(
            "body_mass", (0.2, 3.0), names=("panda_link5", "panda_link6", "panda_link7", "panda_hand")
        ),
        "friction": mdp.randomize("geom_friction", (0.5, 1.5), column=0),
    }
    return Env(cfg, num_envs, device="cpu", seed=5)


def test_randomized_fields_differ_per_world_and_change_the_dynamics() -> None:
    env = _reach_with_mass_randomization(4)
    masses = env.sim.model_fields["body_mass"]
    hand = env.sim.body_id("panda_hand")
    assert masses.shape[0] == 4
    assert len(set(masses[:, hand].tolist())) == 4
    default = env.sim.default_model_fields["body_mass"][0]
    assert torch.equal(masses[:, 0], default[0].expand(4))  # not randomized: unchanged
    friction = env.sim.model_fields["geom_friction"]
    assert len(set(friction[:, 0, 0].tolist())) == 4
    # Same start, same (zero) actions: different masses sag differently under gravity.
    env._reset(torch.ones(4, dtype=torch.bool))
    env.robot.write_joint_state(
        torch.ones(4, dtype=torch.bool), env.robot.default_joint_pos, env.robot.default_joint_vel
    )
    for _ in range(30):
        env.step(torch.zeros(4, 7))
    q = env.robot.joint_pos
    assert (q[1:] - q[0]).abs().max() > 1e-3


def test_blown_up_world_is_reset_and_counted(reach_env: Env) -> None:
    env = reach_env
    env.step(torch.zeros(8, 7))
    env.sim.qvel[2] = float("nan")
    obs, reward, dones, extras = env.step(torch.zeros(8, 7))
    assert dones[2] and not extras["time_outs"][2]
    assert dones.sum() == 1
    assert torch.isfinite(reward).all() and torch.isfinite(obs["policy"]).all()
    assert torch.isfinite(env.sim.qvel).all()
    assert int(env.non_finite_resets) == 1
    env.sim.qvel[5, 0] = 5.0e3  # finite, but no joint of a healthy arm moves at 5000 rad/s
    _, _, dones, _ = env.step(torch.zeros(8, 7))
    assert dones[5] and int(env.non_finite_resets) == 2
    env.check_outputs_finite()  # a blow-up the env resets is no bad output


def test_non_finite_outputs_are_reported_at_the_next_check() -> None:
    def world_1_at_step_3(env: Env) -> torch.Tensor:
        return (torch.arange(env.num_envs) == 1) & (env.episode_length_buf == 3)

    cfg = reach_config_with_nan("critic", world_1_at_step_3)
    env = Env(cfg, 4, device="cpu", seed=0)
    for _ in range(3):
        env.step(torch.zeros(4, 7))
    with pytest.raises(ValueError, match=r"NaN or inf in critic \(1 steps\)"):
        env.check_outputs_finite()
    env.step(torch.zeros(4, 7))
    env.check_outputs_finite()  # the counts start again after a check


def test_episode_log_reports_finished_episodes(reach_env: Env) -> None:
    env = reach_env
    logs = []
    for _ in range(360):
        _, _, _, extras = env.step(torch.zeros(8, 7))
        if "log" in extras:
            logs.append(extras["log"])
    assert len(logs) == 360 // env.cfg.log_interval_steps
    assert torch.isnan(logs[0]["Episode_Reward/action_rate"])  # nothing finished yet
    last = logs[-1]
    assert last["Episode_Termination/time_out"] == 1.0
    assert last["Episode_Reward/end_effector_position_tracking"] < 0.0
    assert last["Sim/non_finite_resets"] == 0.0


def test_curriculum_follows_the_step_counter(reach_env: Env) -> None:
    env = reach_env
    assert env.reward_weights["action_rate"] == -1e-4
    env.load_state_dict({"common_step_counter": 5000})
    assert env.reward_weights["action_rate"] == -0.005
    assert env.reward_weights["joint_vel"] == -0.001
    env.load_state_dict({"common_step_counter": 10})
    assert env.reward_weights["joint_vel"] == -1e-4


def test_reach_play_config_is_its_train_config() -> None:
    # Reach's play variant differs only in the env's observation-noise flag, not in its config.
    train = tasks.get("reach").env_config(play=False)
    play = tasks.get("reach").env_config(play=True)
    for field in dataclasses.fields(train):
        if field.name not in ("scene",):
            assert repr(getattr(train, field.name)) == repr(getattr(play, field.name)), field.name


def test_bad_names_give_one_line_errors() -> None:
    with pytest.raises(
        ValueError, match=r"^unknown task 'nope'; choose one of: anymal_rough, lift, reach, repose$"
    ) as info:
        tasks.make_env("nope", num_envs=1, device="cpu")
    assert "\n" not in str(info.value)
    if not torch.cuda.is_available():
        with pytest.raises(
            ValueError, match=r"device 'cuda:7' is not available here; choose one of: auto, cpu"
        ):
            resolve_device("cuda:7")


def test_a_fixed_base_and_a_missing_sensor_are_named_in_their_errors(reach_env: Env) -> None:
    # A term given the wrong entity or sensor name fails on the name, not deep inside an index expression.
    with pytest.raises(ValueError, match=r"entity 'robot' has no floating root"):
        mdp.base_lin_vel(reach_env, entity="robot")
    with pytest.raises(ValueError, match=r"unknown sensor 'feet_contact'; choose one of: \(none\)"):
        mdp.illegal_contact(reach_env, sensor="feet_contact", threshold=1.0)


def _state_tensors(env: Env) -> dict[str, torch.Tensor]:
    state = {
        "action": env.action,
        "prev_action": env.prev_action,
        "episode_length": env.episode_length_buf,
        "reward": env._reward,
        "dones": env._dones,
        "time_outs": env._time_outs,
        **{f"obs/{k}": v for k, v in env.obs.items()},
        **{f"episode_sum/{k}": v for k, v in env.reward_manager.episode_sums.items()},
        **{f"interval/{k}": v for k, v in env.event_manager.time_left.items()},
    }
    for name, command in env.commands.items():
        state[f"command/{name}"] = command.command
        state[f"command/{name}/time_left"] = command.time_left
    for name, term in env.action_manager.terms.items():
        state[f"action/{name}"] = term.processed
    return state


def test_step_state_keeps_its_memory(reach_env: Env) -> None:
    """A recorded CUDA graph of the step replays on fixed addresses: state must be updated in place."""
    before = {k: v.data_ptr() for k, v in _state_tensors(reach_env).items()}
    for _ in range(3):
        reach_env.step(torch.randn(8, 7))
    after = {k: v.data_ptr() for k, v in _state_tensors(reach_env).items()}
    assert after == before


def test_interval_events_fire_at_their_interval() -> None:
    fired = torch.zeros(4, dtype=torch.long)

    def count(env: Env, mask: torch.Tensor) -> None:
        fired.add_(mask.long())

    cfg = tasks.get("reach").env_config()
    cfg.events = {**cfg.events, "tick": interval_event(count, (0.5, 0.5))}
    env = Env(cfg, 4, device="cpu", seed=1)
    for _ in range(100):  # every 0.5 s at 30 Hz: every 15 steps (16 where float rounding leaves 1e-8 s)
        env.step(torch.zeros(4, 7))
    assert fired.tolist() == [6, 6, 6, 6]
    cfg.events["tick"] = interval_event(count, None)
    with pytest.raises(ValueError, match="interval event 'tick' needs interval_range_s"):
        Env(cfg, 1, device="cpu")


def interval_event(func: Callable[..., None], interval: tuple[float, float] | None) -> EventTerm:
    return EventTerm(func, mode="interval", interval_range_s=interval)


def test_reach_needs_no_kinematics_pass_after_resets() -> None:
    """Reach turns the post-reset pass off: only a term that reads body poses can tell, at a reset."""

    def ee_height(env: Env) -> torch.Tensor:
        return env.sim.xpos[:, env.commands["ee_pose"].body_id, 2:3]

    rollouts = []
    for refresh in (True, False):
        cfg = tasks.get("reach").env_config(play=False)
        cfg = dataclasses.replace(cfg, refresh_frames_after_reset=refresh)
        cfg.observations["critic"].terms["ee_height"] = ObservationTerm(ee_height)
        env = Env(cfg, 4, device="cpu", seed=0)
        generator = torch.Generator().manual_seed(0)
        steps = []
        for _ in range(361):  # the episodes time out at step 360
            obs, reward, dones, _ = env.step(torch.randn(4, 7, generator=generator))
            metrics = torch.stack(list(env.commands["ee_pose"].metrics.values()))
            steps.append((obs["policy"], obs["critic"], reward, dones, metrics))
        rollouts.append(steps)
    time_out = 359
    for i, (with_pass, without) in enumerate(zip(*rollouts, strict=True)):
        policy_a, critic_a, *rest_a = with_pass
        policy_b, critic_b, *rest_b = without
        assert torch.equal(policy_a, policy_b)
        assert all(torch.equal(a, b) for a, b in zip(rest_a, rest_b, strict=True))
        assert torch.equal(critic_a[:, :-1], critic_b[:, :-1])
        if i == time_out:
            assert rest_a[2].all()  # every world was reset in this step...
            assert not torch.equal(critic_a[:, -1], critic_b[:, -1])  # ...and the stale poses show
        else:
            assert torch.equal(critic_a[:, -1], critic_b[:, -1])


def test_solver_options_come_from_the_sim_config() -> None:
    def options(cfg: EnvConfig) -> None:
        cfg.sim = dataclasses.replace(
            cfg.sim,
            cone="elliptic",
            impratio=10.0,
            iterations=7,
            ls_iterations=9,
            ccd_iterations=12,
            native_ccd=False,
        )

    env = tasks.make_env("reach", num_envs=1, device="cpu", configure=options)
    opt = env.sim.mj_model.opt
    assert opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and opt.impratio == 10.0
    assert (opt.iterations, opt.ls_iterations, opt.ccd_iterations) == (7, 9, 12)
    assert opt.disableflags & mujoco.mjtDisableBit.mjDSBL_NATIVECCD
    assert env.sim.wp_model.opt.iterations == 7 and env.sim.wp_model.opt.ccd_iterations == 12


class CountingTerm(Term):
    """Built once per env; counts its calls and the worlds reset since it was built."""

    built = 0

    def __init__(self, env: EnvView, offset: float) -> None:
        super().__init__(env)
        CountingTerm.built += 1
        self.offset = offset
        self.resets = torch.zeros(env.num_envs, dtype=torch.long)
        self.calls = 0

    def __call__(self, env: EnvView) -> torch.Tensor:
        self.calls += 1
        return torch.full((env.num_envs, 1), self.offset)

    def reset(self, mask: torch.Tensor) -> None:
        self.resets += mask.long()


def test_class_terms_are_built_once_and_reset_with_the_episodes() -> None:
    CountingTerm.built = 0

    def with_class_term(cfg: EnvConfig) -> None:
        cfg.observations["critic"].terms["counter"] = ObservationTerm(CountingTerm, params={"offset": 2.5})

    env = tasks.make_env("reach", num_envs=2, device="cpu", configure=with_class_term)
    term = env.observation_manager.term("critic", "counter")
    assert CountingTerm.built == 1 and isinstance(term, CountingTerm)
    assert term.resets.tolist() == [1, 1]  # the first reset starts every episode
    for _ in range(3):
        obs, *_ = env.step(torch.zeros(2, 7))
    assert torch.equal(obs["critic"][:, -1], torch.full((2,), 2.5))
    assert CountingTerm.built == 1
    env._reset(torch.tensor([True, False]))
    assert term.resets.tolist() == [2, 1]


def test_a_class_that_is_no_term_is_refused() -> None:
    def bad(cfg: EnvConfig) -> None:
        # A class that is no Term, on purpose: the env must refuse it at build time.
        cfg.observations["critic"].terms["bad"] = ObservationTerm(dict)  # type: ignore[arg-type]

    with pytest.raises(TypeError, match=r"must subclass asap_robotics\.mdp\.Term"):
        tasks.make_env("reach", num_envs=1, device="cpu", configure=bad)


@pytest.mark.parametrize("task", ["reach", "lift", "repose", "anymal_rough"])
def test_the_step_copies_nothing_from_the_host(task: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A step recorded as a CUDA graph replays device work only: a tensor built from host data inside it
    (``torch.tensor([...], device=...)``) would be baked in at recording or fail it. The step runs its
    reset path on masks every step, so three steps cover it."""
    env = tasks.make_env(task, num_envs=2, device="cpu", seed=0)
    actions = torch.zeros(2, env.num_actions)
    env.step(actions)

    def refuse(*args: object, **kwargs: object) -> torch.Tensor:
        raise AssertionError("a tensor was built from host data inside the step")

    monkeypatch.setattr(torch, "tensor", refuse)
    monkeypatch.setattr(torch, "as_tensor", refuse)
    for _ in range(3):
        env._run_step_core()
