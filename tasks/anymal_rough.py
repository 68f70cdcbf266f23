"""Velocity-Rough-Anymal-C: follow a commanded base velocity over rough terrain (replica of
Isaac-Velocity-Rough-Anymal-C-v0).

The MDP follows Isaac Lab's ``LocomotionVelocityRoughEnvCfg`` / ``AnymalCRoughEnvCfg``: 50 Hz control
(dt 0.005, decimation 4), 20 s episodes (1000 steps); joint-position actions of scale 0.5 on the 12 joints
(DC motors, ``robots.anymal_c``); a velocity command (vx, vy ∈ U(±1) m/s in the base frame, yaw rate from
a heading target by heading control, 2 % standing envs) resampled every 10 s; 235 observations with
Isaac Lab's uniform noise (base linear ±0.1 and angular velocity ±0.2, projected gravity ±0.05, the
command, joint positions ±0.01 and velocities ±1.5 relative to the default, the last action, and a
187-ray height scan ±0.1 clipped to ±1); rewards for tracking the xy velocity (exp(−e²/0.25), ×1) and the
yaw rate (×0.5), penalties on vertical velocity (−2), roll/pitch rates (−0.05), joint torques (−1e-5) and
accelerations (−2.5e-7), the action rate (−0.01) and thigh contacts (−1), a feet-air-time reward
(+0.125, steps longer than 0.5 s); the episode ends on time-out or when the base touches the ground. At
start-up each world gets friction 0.8, base mass + U(±5) kg and a centre-of-mass offset U(±0.05, ±0.05,
±0.01) m; a reset puts the robot U(±0.5 m) around its tile's origin with a random yaw and velocities
U(±0.5), joints at the default × U(0.5, 1.5); every 10–15 s a push adds U(±0.5) m/s to the base's xy
velocity. The terrain (:mod:`asap_robotics.terrain`) is Isaac Lab's 10 × 20 rough grid with its terrain-
level curriculum. PPO as ``AnymalCRoughPPORunnerCfg``.

The play variant (``env_config(play=True)``): Isaac Lab's 5 × 5 grid of random tiles, no pushes, no
curriculum, a camera that follows the robot.

Differences from Isaac Lab, where MuJoCo differs:
- Actuators: Isaac Lab's documented DC-motor alternative to its actuator network (``robots.anymal_c``).
- Terrain: stairs are boxes, grid boxes, noise and slopes a heightfield per tile (see
  :mod:`asap_robotics.terrain`).
- Collisions: only the feet, the lower and upper shanks, the thighs and the trunk's three main boxes collide
  (19 geoms), with the terrain and with each other (Isaac Lab's ``enabled_self_collisions=True``; MuJoCo
  leaves out parent-child pairs). The self pairs add 144 to the 1007 pairs per world that the terrain's
  collision window leaves, at no measurable cost on the CPU (1169 vs 1172 env steps/s of raw physics, 64
  worlds; not measured on a GPU), and 300 steps of random actions in 64 worlds made no self-contact. Each
  world collides only with the terrain around its robot (:mod:`asap_robotics.terrain.collision_window`),
  which touches the same geoms at the same points as the whole terrain would: on an H200 at 4096 worlds
  that trains 1.24x faster (212k against 171k env steps/s, ``results/collision_window_h200.json``); the
  heightfield narrowphase is most of what is left, and the feet run 81 % of its GJK calls, the foot adapters
  the rest (``results/hfield_work_anymal_rough_cpu.json``). So the feet's and the other geoms' heightfield
  contacts come from :mod:`asap_robotics.heightfield_collision`, a GPU thread per prism instead of one per
  geom: the same contacts to the bit (``tests/test_heightfield_collision.py``), placed after the stair boxes'
  in the contact buffer, so where the feet touch both the solver rounds differently and an episode parts
  from there (the released ASAP policy's evaluation: re 19.81 against 19.93, sm 4.481 against 4.480,
  ``results/hfield_collision_eval_anymal_cpu.json``); with each geom type's prisms on a GPU stream of its
  own, one H100 at 4096 worlds steps raw physics at 412k env steps/s against 198k with the whole terrain
  colliding (2.08x), and ``train.py`` trains ASAP at 320k (its last 10 of 150 iterations; 305k over
  iterations 2-150; ``results/hfield_streams_h100.json``). 10 GJK/EPA iterations instead of 35 would step
  the env 12 % faster on an H200 (``results/ccd_iterations_10_h200.json``) with contacts within 0.39 mm;
  the task keeps 35, the count its released policies trained at.
- Friction: Isaac Lab multiplies the terrain's 1.0 by the robot's static 0.8 / dynamic 0.6; MuJoCo has one
  coefficient per contact, the robot's geoms carry 0.8 with a higher priority than the terrain's.
- Contact sensing: MuJoCo contact sensors (net force of each foot's, thigh's and the trunk's contacts),
  computed on the env step's last physics step and read once per env step after its physics; Isaac Lab
  keeps a 3-step history of the net force and takes its maximum for the thigh and base checks.
- Solver: 10 iterations and 20 line-search iterations per physics step (MuJoCo's defaults are 100 / 50;
  the peers on MuJoCo-Warp use these for legged tasks), pyramidal cones.
- Reset velocities: angular velocities are drawn about the base's axes (MuJoCo's free joint), Isaac Lab's
  about the world's; both U(±0.5).
"""

from __future__ import annotations

import functools
import math

import mujoco

import robots
from asap_robotics import mdp
from asap_robotics.camera import Camera
from asap_robotics.config import (
    CurriculumTerm,
    EntityConfig,
    EnvConfig,
    EventTerm,
    ObservationGroup,
    ObservationTerm,
    RewardTerm,
    SimConfig,
    TerminationTerm,
    UniformNoise,
)
from asap_robotics.rl.config import AgentConfig, PolicyConfig, PPOConfig
from asap_robotics.scene import add_lights
from asap_robotics.sensors import ContactSensorConfig, HeightScanConfig, add_contact_sensor
from asap_robotics.task import ReportColumn, Task, ThroughputReference
from asap_robotics.terrain import Terrain, TerrainConfig, add_terrain, rough_terrain_config

LEGS = ("LF", "RF", "LH", "RH")
TERRAIN_GROUP = 2
ROBOT_CONTYPE = 2
"""The robot's colliding geoms: type bit 2, affinity bits 1 | 2, so that they touch the terrain (bit 1) and
each other."""
COLLIDING_GEOMS = (
    *(f"{leg}_FOOT" for leg in LEGS),
    *(f"{leg}_FOOT_adapter" for leg in LEGS),
    *(f"{leg}_shank_fixed_1" for leg in LEGS),
    *(f"{leg}_thigh_fixed_1" for leg in LEGS),
    "base_0",
    "face_front_0",
    "face_rear_0",
)
ROBOT_FRICTION = 0.8
FOOT_SENSORS = tuple(f"contact_{leg}_FOOT" for leg in LEGS)
THIGH_SENSORS = tuple(f"contact_{leg}_THIGH" for leg in LEGS)
BASE_SENSORS = ("contact_base",)


def scene(terrain: Terrain) -> mujoco.MjModel:
    spec = robots.spec("anymal_c")
    for geom in spec.geoms:
        if geom.name in COLLIDING_GEOMS:
            geom.contype, geom.conaffinity = ROBOT_CONTYPE, 1 | ROBOT_CONTYPE
            geom.friction = [ROBOT_FRICTION, 0.005, 0.0001]
            geom.priority = 1  # its friction, not the terrain's, is the contact's
        else:
            geom.contype = geom.conaffinity = 0
    for leg in LEGS:
        add_contact_sensor(spec, f"contact_{leg}_FOOT", f"{leg}_FOOT", "geom")
        add_contact_sensor(spec, f"contact_{leg}_THIGH", f"{leg}_THIGH", "body")
    add_contact_sensor(spec, "contact_base", "base", "body")
    add_terrain(spec, terrain)
    add_lights(spec)
    return spec.compile()


@functools.cache
def _terrain_config(play: bool) -> TerrainConfig:
    # One config object per variant: the env generates the terrain from it (seeded, reproducible).
    return rough_terrain_config(play=play)


def observation_terms(noise: bool) -> dict[str, ObservationTerm]:
    def uniform(bound: float) -> UniformNoise | None:
        return UniformNoise(-bound, bound) if noise else None

    return {
        "base_lin_vel": ObservationTerm(mdp.base_lin_vel, noise=uniform(0.1)),
        "base_ang_vel": ObservationTerm(mdp.base_ang_vel, noise=uniform(0.2)),
        "projected_gravity": ObservationTerm(mdp.projected_gravity, noise=uniform(0.05)),
        "velocity_commands": ObservationTerm(mdp.generated_commands, params={"command": "base_velocity"}),
        "joint_pos": ObservationTerm(mdp.joint_pos_rel, noise=uniform(0.01)),
        "joint_vel": ObservationTerm(mdp.joint_vel_rel, noise=uniform(1.5)),
        "actions": ObservationTerm(mdp.last_action),
        "height_scan": ObservationTerm(mdp.height_scan, noise=uniform(0.1), clip=(-1.0, 1.0)),
    }


def env_config(play: bool = False) -> EnvConfig:
    """The rough-terrain MDP; ``play``: a small grid of random tiles, no pushes, no curriculum."""
    info = robots.info("anymal_c")
    events: dict[str, EventTerm] = {
        "add_base_mass": mdp.randomize_mass(names=("base",), value_range=(-5.0, 5.0), operation="add"),
        "base_com": mdp.randomize_center_of_mass(
            names=("base",), offset_range={"x": (-0.05, 0.05), "y": (-0.05, 0.05), "z": (-0.01, 0.01)}
        ),
        "reset_base": EventTerm(
            mdp.reset_root_state_uniform,
            mode="reset",
            params={
                "pose_range": {"x": (-0.5, 0.5), "y": (-0.5, 0.5), "yaw": (-math.pi, math.pi)},
                "velocity_range": dict.fromkeys(("x", "y", "z", "roll", "pitch", "yaw"), (-0.5, 0.5)),
                "entity": "robot",
            },
        ),
        "reset_robot_joints": EventTerm(
            mdp.reset_joints_by_scale, mode="reset", params={"position_range": (0.5, 1.5)}
        ),
    }
    if not play:
        events["push_robot"] = EventTerm(
            mdp.push_by_setting_velocity,
            mode="interval",
            interval_range_s=(10.0, 15.0),
            params={"velocity_range": {"x": (-0.5, 0.5), "y": (-0.5, 0.5)}},
        )
    return EnvConfig(
        scene=scene,
        terrain=_terrain_config(play),
        entities={"robot": EntityConfig.of_robot(info, soft_joint_limit_factor=0.95)},
        # Measured by benchmarks/contact_budget.py (64 worlds on the rough grid, random actions, std 0.5;
        # with the collision window and self-collisions, 300 steps): 5.7 contacts per world on average, 14
        # at the 99.9th percentile and 24 at most, at most 66 constraint rows, and 6.2 broadphase
        # candidates per world on average (the window's slots and the self pairs together). Candidates and
        # contacts share the buffer of nconmax × worlds; the row limit is per world. (Before the window,
        # over 1000 steps: 45 contacts and 89 rows at most.)
        sim=SimConfig(
            dt=0.005,
            decimation=4,
            nconmax=32,
            njmax=128,
            iterations=10,
            ls_iterations=20,
            hfield_collision="per_prism",
        ),
        episode_length_s=20.0,
        actions={"joint_pos": mdp.JointPositionActionConfig(scale=0.5, use_default_offset=True)},
        commands={
            "base_velocity": mdp.UniformVelocityCommandConfig(
                resampling_time_range=(10.0, 10.0),
                lin_vel_x=(-1.0, 1.0),
                lin_vel_y=(-1.0, 1.0),
                ang_vel_z=(-1.0, 1.0),
                heading=(-math.pi, math.pi),
            )
        },
        sensors={
            "height_scanner": HeightScanConfig(geom_group=TERRAIN_GROUP),
            "feet_contact": ContactSensorConfig(sensors=FOOT_SENSORS, track_air_time=True),
            "thigh_contact": ContactSensorConfig(sensors=THIGH_SENSORS),
            "base_contact": ContactSensorConfig(sensors=BASE_SENSORS),
        },
        observations={
            "policy": ObservationGroup(observation_terms(noise=True), enable_corruption=True),
            "critic": ObservationGroup(observation_terms(noise=False)),
        },
        rewards={
            "track_lin_vel_xy_exp": RewardTerm(
                mdp.track_lin_vel_xy_exp, weight=1.0, params={"std": 0.5, "command": "base_velocity"}
            ),
            "track_ang_vel_z_exp": RewardTerm(
                mdp.track_ang_vel_z_exp, weight=0.5, params={"std": 0.5, "command": "base_velocity"}
            ),
            "lin_vel_z_l2": RewardTerm(mdp.lin_vel_z_l2, weight=-2.0),
            "ang_vel_xy_l2": RewardTerm(mdp.ang_vel_xy_l2, weight=-0.05),
            "dof_torques_l2": RewardTerm(mdp.joint_torques_l2, weight=-1.0e-5),
            "dof_acc_l2": RewardTerm(mdp.joint_acc_l2, weight=-2.5e-7),
            "action_rate_l2": RewardTerm(mdp.action_rate_l2, weight=-0.01),
            "feet_air_time": RewardTerm(
                mdp.feet_air_time,
                weight=0.125,
                params={"sensor": "feet_contact", "command": "base_velocity", "threshold": 0.5},
            ),
            "undesired_contacts": RewardTerm(
                mdp.undesired_contacts, weight=-1.0, params={"sensor": "thigh_contact", "threshold": 1.0}
            ),
        },
        terminations={
            "time_out": TerminationTerm(mdp.time_out, time_out=True),
            "base_contact": TerminationTerm(
                mdp.illegal_contact, params={"sensor": "base_contact", "threshold": 1.0}
            ),
        },
        events=events,
        curriculum={
            "terrain_levels": CurriculumTerm(
                mdp.terrain_levels_vel, mode="episode_end", params={"command": "base_velocity"}
            )
        },
    )


def agent_config() -> AgentConfig:
    """Isaac Lab's ``AnymalCRoughPPORunnerCfg`` and the ASAP reference λ for ANYmal rough."""
    return AgentConfig(
        experiment_name="anymal_rough",
        max_iterations=1500,
        num_steps_per_env=24,
        save_interval=50,
        seed=42,
        policy=PolicyConfig(actor_hidden_dims=(512, 256, 128), critic_hidden_dims=(512, 256, 128)),
        ppo=PPOConfig(entropy_coef=0.005, num_learning_epochs=5, learning_rate=1.0e-3, gamma=0.99),
        smoothness={"asap": {"lambda_s": 0.3, "lambda_p": 0.02, "lambda_t": 0.05}},
    )


TASK = Task(
    "anymal_rough",
    "Isaac-Velocity-Rough-Anymal-C-v0",
    4096,
    env_config,
    agent_config,
    camera=Camera(distance=3.0, azimuth=135.0, elevation=-25.0, follow_robot=True),
    report_columns=(
        ReportColumn("xy velocity error (m/s)", "vel_xy_error", "base_velocity/error_vel_xy"),
        ReportColumn("yaw rate error (rad/s)", "vel_yaw_error", "base_velocity/error_vel_yaw"),
    ),
    joint_action_dims=tuple(range(12)),
    action_labels=robots.anymal_c.JOINTS,
    paper_results={"ppo": (16.69, 3.502), "asap": (16.09, 2.861)},
    paper_order=3,
    throughput_references=(
        ThroughputReference("Isaac Lab G1 rough, rsl-rl", 4096, "RTX 4090", None, 82e3, "published"),
        ThroughputReference(
            "mjlab 1.6.0 Go1 rough terrain", 4096, "H100", 82e3, 73e3, "measured here by an earlier session"
        ),
    ),
)
