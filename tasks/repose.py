"""Repose-Cube-Allegro: turn a cube in the palm of an Allegro hand to commanded orientations (replica of
Isaac-Repose-Cube-Allegro-v0).

The MDP follows Isaac Lab's ``InHandObjectEnvCfg`` / ``AllegroCubeEnvCfg``: 30 Hz control (dt 1/120,
decimation 4), 20 s episodes (600 steps); absolute joint targets for the 16 joints, a ∈ [−1, 1] spanning
each joint's limits, smoothed by an exponential moving average (α 0.95) that restarts at the joints'
position on reset; a goal orientation rot_x(u₁π) ⊗ rot_y(u₂π) redrawn only when reached (error < 0.1 rad),
at a fixed goal position; 72 observations with Isaac Lab's Gaussian noise (joint positions normalized to
their limits σ 0.005, joint velocities ×0.2 σ 0.01, cube position, orientation, linear velocity σ 0.002
and angular velocity ×0.2 σ 0.002, the goal pose, q_cube ⊗ conj(q_goal), the last action); rewards
1/(dθ + 0.1) ×1, success (dθ ≤ 0.1) ×250, joint velocity² −2.5e-5, action² −1e-4, action rate −0.01;
the episode ends after 50 goals reached, when the cube is 0.3 m from the hand, or after 20 s. At
start-up each world draws its friction (hand and cube, U(0.7, 1.3)), masses (hand ×U(0.95, 1.05), cube
×U(0.4, 1.6)) and gains (kp ×logU(0.3, 3), kd ×logU(0.75, 1.5)); each reset moves the cube by U(±0.01 m)
and the joints to q0 + U(0.2·lower, 0.2·upper). PPO as ``AllegroCubePPORunnerCfg`` (8192 envs, empirical
observation normalization).

The hand's root orientation. Isaac Lab places its Allegro USD at (0, 0, 0.5) with the quaternion
(0.2576, 0.2830, 0.6833, −0.6218) and the cube at (0, −0.19, 0.56). Checked here: that quaternion applied
to the URDF's ``palm_link`` points the fingers along world −y (as Isaac Lab's cube offset along −y
suggests) but turns the palm's normal to (−0.71, 0.09, −0.70), face down; the USD's root frame is thus
not the URDF's, and Isaac Lab's numbers cannot be taken over. What is kept is what they describe: the
palm faces up (+z), the fingers point along −y, the cube rests in the palm. ``robots.allegro.PALM_UP_QUAT``
does that (the test suite checks the palm normal and finger direction), with ``palm_link`` at
(0, 0, 0.5): the palm's top is at z = 0.511 m, its centre at y = 0.048 m, where the cube rests.

Differences from Isaac Lab, where MuJoCo differs or the assets do:
- The cube (Isaac Lab's DexCube: 6 cm, density 400 kg/m³, 0.086 kg) starts 1 cm above the palm, so that
  the reset's z offset of ±0.01 m never starts it inside the palm (Isaac Lab's start is in its USD frame).
  The 0.3 m "out of reach" distance is measured from ``palm_link``, 0.07 m from the cube's start (Isaac
  Lab: from its USD root, 0.2 m away); a cube that falls off the hand crosses it either way.
- The goal position is the cube's start + (0, 0, −0.04), as in Isaac Lab; it is observed, not rewarded.
- "Gravity off for the hand" is ``gravcomp`` on the hand's bodies (``robots.allegro``); the cube falls.
- No self-collisions between the fingers (Isaac Lab: on): only hand–cube contacts are computed, which
  keeps the broadphase at the hand's 22 geoms against one, instead of all pairs of the hand's geoms.
- Friction: MuJoCo takes the larger of the two geoms' coefficients (PhysX averages them), so with both
  randomized U(0.7, 1.3) a contact's friction is their maximum.
- Joint order: the URDF's (finger by finger), not Isaac Lab's breadth-first USD order; see
  ``robots.allegro.ISAAC_LAB_NAMES`` for the names.
- The critic gets a noise-free copy of the policy's terms (Isaac Lab's critic reads the policy group).
"""

from __future__ import annotations

import mujoco

import robots
from asap_robotics import mdp
from asap_robotics.camera import Camera
from asap_robotics.config import (
    EntityConfig,
    EnvConfig,
    EventTerm,
    GaussianNoise,
    ObservationGroup,
    ObservationTerm,
    RewardTerm,
    SimConfig,
    TerminationTerm,
)
from asap_robotics.rl.config import AgentConfig, PolicyConfig, PPOConfig
from asap_robotics.scene import add_free_box, add_ground, add_lights
from asap_robotics.task import ReportColumn, Task, ThroughputReference
from robots import allegro

HAND_POS = (0.0, 0.0, 0.5)
CUBE_EDGE = 0.06
CUBE_DENSITY = 400.0
PALM_TOP = (0.0, 0.048, 0.511)
"""Centre of the palm's upper face with the hand at ``HAND_POS``, palm up (measured on the model)."""
CUBE_START = (PALM_TOP[0], PALM_TOP[1], PALM_TOP[2] + CUBE_EDGE / 2 + 0.01)
HAND_CONTYPE, CUBE_CONTYPE = 2, 1
"""Collision bits: the hand's geoms touch the cube, not each other."""


def scene() -> mujoco.MjModel:
    spec = robots.spec("allegro")
    palm = spec.body(robots.info("allegro").base_body)
    palm.pos, palm.quat = HAND_POS, allegro.PALM_UP_QUAT
    for geom in spec.geoms:
        geom.contype, geom.conaffinity = HAND_CONTYPE, CUBE_CONTYPE
    add_free_box(
        spec,
        "object",
        CUBE_EDGE,
        CUBE_START,
        CUBE_DENSITY,
        contype=CUBE_CONTYPE,
        conaffinity=HAND_CONTYPE,
        rgba=(0.85, 0.6, 0.15, 1.0),
    )
    add_ground(spec)
    add_lights(spec)
    return spec.compile()


def observation_terms(noise: bool) -> dict[str, ObservationTerm]:
    def gaussian(std: float) -> GaussianNoise | None:
        return GaussianNoise(std) if noise else None

    return {
        "joint_pos": ObservationTerm(mdp.joint_pos_limit_normalized, noise=gaussian(0.005)),
        "joint_vel": ObservationTerm(mdp.joint_vel_rel, noise=gaussian(0.01), scale=0.2),
        "object_pos": ObservationTerm(mdp.root_pos_env, noise=gaussian(0.002)),
        "object_quat": ObservationTerm(mdp.root_quat_w),
        "object_lin_vel": ObservationTerm(mdp.root_lin_vel_w, noise=gaussian(0.002)),
        "object_ang_vel": ObservationTerm(mdp.root_ang_vel_w, noise=gaussian(0.002), scale=0.2),
        "goal_pose": ObservationTerm(mdp.generated_commands, params={"command": "object_pose"}),
        "goal_quat_diff": ObservationTerm(mdp.goal_quat_diff, params={"command": "object_pose"}),
        "last_action": ObservationTerm(mdp.last_action),
    }


def env_config(play: bool = False) -> EnvConfig:
    """The repose MDP; ``play`` changes nothing (the env turns the observation noise on or off itself)."""
    info = robots.info("allegro")
    hand = robots.spec("allegro")
    hand_bodies = tuple(body.name for body in hand.bodies if body.name != "world")
    hand_geoms = tuple(geom.name for geom in hand.geoms)
    return EnvConfig(
        scene=scene,
        entities={
            "robot": EntityConfig.of_robot(info),
            "object": EntityConfig.free_body("object", "object_joint", CUBE_START),
        },
        # Measured by benchmarks/contact_budget.py (64 worlds, 1000 steps of random actions): at most 21
        # contacts and 100 constraint rows in a world (16 of them the joints' friction), 2.7 contacts on
        # average, since random fingers soon drop the cube. A policy that keeps the cube in the hand
        # touches it more often: the shared contact buffer allows 32 per world on average, the per-world
        # row limit 160. Training reports any overflow once per iteration.
        sim=SimConfig(dt=1.0 / 120.0, decimation=4, nconmax=32, njmax=160, native_ccd=False),
        episode_length_s=20.0,
        actions={"joint_pos": mdp.EMAJointPositionToLimitsActionConfig(alpha=0.95)},
        commands={"object_pose": mdp.InHandReOrientationCommandConfig(marker_half_size=CUBE_EDGE / 2)},
        observations={
            "policy": ObservationGroup(observation_terms(noise=True), enable_corruption=True),
            "critic": ObservationGroup(observation_terms(noise=False)),
        },
        rewards={
            "track_orientation_inv_l2": RewardTerm(
                mdp.track_orientation_inv_l2, weight=1.0, params={"command": "object_pose", "rot_eps": 0.1}
            ),
            "success_bonus": RewardTerm(mdp.success_bonus, weight=250.0, params={"command": "object_pose"}),
            "joint_vel_l2": RewardTerm(mdp.joint_vel_l2, weight=-2.5e-5),
            "action_l2": RewardTerm(mdp.action_l2, weight=-1e-4),
            "action_rate_l2": RewardTerm(mdp.action_rate_l2, weight=-0.01),
        },
        terminations={
            "time_out": TerminationTerm(mdp.time_out, time_out=True),
            "max_consecutive_success": TerminationTerm(
                mdp.max_consecutive_success, params={"command": "object_pose", "num_success": 50}
            ),
            "object_out_of_reach": TerminationTerm(mdp.entity_away_from, params={"threshold": 0.3}),
        },
        events={
            "robot_friction": mdp.randomize(
                "geom_friction", (0.7, 1.3), operation="abs", names=hand_geoms, kind="geom", column=0
            ),
            "object_friction": mdp.randomize(
                "geom_friction", (0.7, 1.3), operation="abs", names=("object",), kind="geom", column=0
            ),
            "robot_mass": mdp.randomize_mass(names=hand_bodies, value_range=(0.95, 1.05)),
            "object_mass": mdp.randomize_mass(names=("object",), value_range=(0.4, 1.6)),
            "robot_gains": mdp.randomize_actuator_gains(
                stiffness_range=(0.3, 3.0), damping_range=(0.75, 1.5)
            ),
            "reset_object": EventTerm(
                mdp.reset_root_state_uniform,
                mode="reset",
                params={"pose_range": {"x": (-0.01, 0.01), "y": (-0.01, 0.01), "z": (-0.01, 0.01)}},
            ),
            "reset_robot_joints": EventTerm(
                mdp.reset_joints_within_limits_range, mode="reset", params={"position_fraction": (0.2, 0.2)}
            ),
        },
    )


def agent_config() -> AgentConfig:
    """Isaac Lab's ``AllegroCubePPORunnerCfg`` and the ASAP reference λ for Repose."""
    return AgentConfig(
        experiment_name="repose",
        max_iterations=5000,
        num_steps_per_env=24,
        save_interval=50,
        seed=42,
        policy=PolicyConfig(
            actor_hidden_dims=(512, 256, 128),
            critic_hidden_dims=(512, 256, 128),
            actor_obs_normalization=True,
            critic_obs_normalization=True,
        ),
        ppo=PPOConfig(entropy_coef=0.002, num_learning_epochs=5, learning_rate=1.0e-3, gamma=0.998),
        smoothness={"asap": {"lambda_s": 0.1, "lambda_p": 0.02, "lambda_t": 0.01}},
    )


TASK = Task(
    "repose",
    "Isaac-Repose-Cube-Allegro-v0",
    8192,
    env_config,
    agent_config,
    # The palm from the side, with the goal marker beside the hand (at -x).
    camera=Camera(lookat=(-0.08, 0.02, 0.53), distance=0.75, azimuth=200.0, elevation=-35.0),
    report_columns=(
        ReportColumn("orientation error (rad)", "orientation_error", "object_pose/orientation_error"),
        ReportColumn("goals reached", "consecutive_success", "object_pose/consecutive_success"),
    ),
    joint_action_dims=tuple(range(16)),
    action_labels=tuple(f"{name} ({joint})" for joint, name in allegro.ISAAC_LAB_NAMES.items()),
    paper_results={"ppo": (31.90, 2.658), "asap": (32.82, 2.363)},
    paper_order=2,
    throughput_references=(
        ThroughputReference(
            "Isaac Lab Shadow-hand repose, rsl-rl", 8192, "RTX 4090", None, 170e3, "published"
        ),
    ),
)
