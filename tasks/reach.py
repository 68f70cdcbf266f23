"""Reach-Franka: move the Panda hand to a commanded pose (replica of Isaac-Reach-Franka-v0).

The MDP follows Isaac Lab's ``ReachEnvCfg`` / ``FrankaReachEnvCfg``: 30 Hz control (dt 1/60, decimation 2),
12 s episodes (360 steps), a hand pose command resampled every 4 s, joint-position actions of scale 0.5 on
the seven arm joints, and rewards on position/orientation error with an action-rate and joint-velocity
penalty that a curriculum raises after 4500 steps.

Differences from Isaac Lab, where MuJoCo differs:
- PhysX's implicit PD drives are MuJoCo position actuators integrated with ``implicitfast`` (actuator
  damping implicit), same kp/kd/effort limits.
- Isaac Lab's reach scene has a table that the arm never touches, and its robot has self-collisions
  on; here collisions are off entirely (no contact can occur in reach), which keeps the step cheap.
- Isaac Lab gives the critic the policy group (with its noise); here the critic has its own,
  noise-free copy of the same terms, so only the policy sees noise.
"""

from __future__ import annotations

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
from asap_robotics.scene import add_ground, add_lights
from asap_robotics.task import ReportColumn, Task
from robots.franka import ARM_JOINTS


def scene() -> mujoco.MjModel:
    spec = robots.spec("franka")
    for geom in spec.geoms:
        geom.contype = 0
        geom.conaffinity = 0
    add_ground(spec)
    add_lights(spec)
    return spec.compile()


def observation_terms(noise: bool) -> dict[str, ObservationTerm]:
    joint_noise = UniformNoise(-0.01, 0.01) if noise else None
    return {
        "joint_pos": ObservationTerm(mdp.joint_pos_rel, noise=joint_noise),
        "joint_vel": ObservationTerm(mdp.joint_vel_rel, noise=joint_noise),
        "pose_command": ObservationTerm(mdp.generated_commands, params={"command": "ee_pose"}),
        "actions": ObservationTerm(mdp.last_action),
    }


def env_config(play: bool = False) -> EnvConfig:
    """The reach MDP; ``play`` only turns the observation noise off (``Env`` does that from its flag)."""
    info = robots.info("franka")
    return EnvConfig(
        scene=scene,
        entities={"robot": EntityConfig.of_robot(info)},
        sim=SimConfig(dt=1.0 / 60.0, decimation=2, nconmax=0, njmax=16),
        episode_length_s=12.0,
        actions={"arm": mdp.JointPositionActionConfig(joints=ARM_JOINTS, scale=0.5, use_default_offset=True)},
        commands={
            "ee_pose": mdp.UniformPoseCommandConfig(
                body=info.frames["ee"],
                resampling_time_range=(4.0, 4.0),
                pos_x=(0.35, 0.65),
                pos_y=(-0.2, 0.2),
                pos_z=(0.15, 0.5),
                roll=(0.0, 0.0),
                pitch=(math.pi, math.pi),
                yaw=(-math.pi, math.pi),
            )
        },
        observations={
            "policy": ObservationGroup(observation_terms(noise=True), enable_corruption=True),
            "critic": ObservationGroup(observation_terms(noise=False)),
        },
        rewards={
            "end_effector_position_tracking": RewardTerm(
                mdp.position_command_error, weight=-0.2, params={"command": "ee_pose"}
            ),
            "end_effector_position_tracking_fine_grained": RewardTerm(
                mdp.position_command_error_tanh, weight=0.1, params={"command": "ee_pose", "std": 0.1}
            ),
            "end_effector_orientation_tracking": RewardTerm(
                mdp.orientation_command_error, weight=-0.1, params={"command": "ee_pose"}
            ),
            "action_rate": RewardTerm(mdp.action_rate_l2, weight=-1e-4),
            "joint_vel": RewardTerm(mdp.joint_vel_l2, weight=-1e-4),
        },
        terminations={"time_out": TerminationTerm(mdp.time_out, time_out=True)},
        events={
            "reset_robot_joints": EventTerm(
                mdp.reset_joints_by_scale, mode="reset", params={"position_range": (0.5, 1.5)}
            )
        },
        curriculum={
            "action_rate": CurriculumTerm(
                mdp.modify_reward_weight, params={"term": "action_rate", "weight": -0.005, "num_steps": 4500}
            ),
            "joint_vel": CurriculumTerm(
                mdp.modify_reward_weight, params={"term": "joint_vel", "weight": -0.001, "num_steps": 4500}
            ),
        },
        # The observations are joint states, the command (in the fixed base's frame) and the last action:
        # none reads a body pose, so the resets need no kinematics pass of their own.
        refresh_frames_after_reset=False,
    )


def agent_config() -> AgentConfig:
    """Isaac Lab's ``FrankaReachPPORunnerCfg`` and the ASAP reference λ for Reach."""
    return AgentConfig(
        experiment_name="reach",
        max_iterations=1000,
        num_steps_per_env=24,
        save_interval=50,
        seed=42,
        policy=PolicyConfig(actor_hidden_dims=(64, 64), critic_hidden_dims=(64, 64)),
        ppo=PPOConfig(entropy_coef=0.001, num_learning_epochs=8, learning_rate=1.0e-3, gamma=0.99),
        smoothness={"asap": {"lambda_s": 1.0, "lambda_p": 0.02, "lambda_t": 0.1}},
    )


TASK = Task(
    "reach",
    "Isaac-Reach-Franka-v0",
    4096,
    env_config,
    agent_config,
    # The arm from the front right, framing its base and the whole command box (x 0.35-0.65, y ±0.2,
    # z 0.15-0.5 m in the base frame).
    camera=Camera(lookat=(0.35, 0.0, 0.4), distance=1.5, azimuth=120.0, elevation=-20.0),
    report_columns=(ReportColumn("ee error (cm)", "ee_error_cm", "ee_pose/position_error", 100.0),),
    joint_action_dims=tuple(range(7)),
    action_labels=ARM_JOINTS,
    paper_results={"ppo": (0.380, 0.959), "asap": (0.525, 0.658)},
    paper_order=0,
)
