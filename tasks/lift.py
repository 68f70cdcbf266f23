"""Lift-Cube-Franka: grasp a cube from the table and carry it to a commanded position (replica of
Isaac-Lift-Cube-Franka-v0).

The MDP follows Isaac Lab's ``LiftEnvCfg`` / ``FrankaCubeLiftEnvCfg``: 50 Hz control (dt 0.01, decimation 2),
5 s episodes (250 steps); arm joint-position actions of scale 0.5 on the seven arm joints plus a binary
gripper (a < 0 closes both fingers to 0.0, otherwise they open to 0.04 m), 8-D; an object target position
in the robot's base frame (x 0.4–0.6, y ±0.25, z 0.25–0.5 m, identity orientation) resampled every 5 s;
36 observations (joint positions and velocities relative to the default, the cube position in the base
frame, the target pose, the last action); rewards for reaching the cube (1 − tanh(d/0.1), ×1), lifting it
above 4 cm (×15), carrying it to the target while lifted (1 − tanh(d/0.3), ×16; fine-grained 0.05, ×5) and
the action-rate and joint-velocity penalties (−1e-4 each, raised to −0.1 after 10 000 env steps); the
episode ends on time-out or when the cube falls below −0.05 m; each reset puts the arm at its default pose
and the cube at (0.5, 0, ·) + U(±0.1, ±0.25) on the table. PPO as ``LiftCubePPORunnerCfg``.

Scene. The table's top is at z = 0, the height of the robot's base, as in Isaac Lab (whose table is a USD
asset at (0.5, 0, 0)); here a box of 0.9 × 1.2 m centred at x = 0.55. The cube is Isaac Lab's DexCube
(a 6 cm cube) scaled by 0.8: a **4.8 cm** box, density 400 kg/m³ (0.044 kg; the density Isaac Lab gives
the same asset in its repose task, since lift takes the mass from the USD file).

Differences from Isaac Lab, where MuJoCo differs or where this replica adds something:
- Collisions: only the hand, the fingers, the cube and the table collide (Isaac Lab: every link, self-
  collisions on). The arm links pass through the table; a policy that drives the arm into the table is
  not stopped by it, but the hand and fingers are. The two fingers do not collide with each other.
- The cube starts resting on the table (z = 2.4 cm) instead of Isaac Lab's 5.5 cm, from which it drops
  3 cm at every reset.
- Contacts: box–box pairs (finger pads–cube, cube–table) use MuJoCo-Warp's dedicated box collider
  (``native_ccd=False``, up to 8 contacts a pair), which held grasps like C MuJoCo; the hand's mesh
  collides through the convex path. PhysX's friction is the average of the two materials' (0.5 each by
  default); MuJoCo's is the larger of the two geoms', or the one with the higher ``priority``: the cube
  has priority 1, so its friction (1.0, or the randomized value) is that of all its contacts.
- Observation noise (``joint_noise``, on by default): U(±0.01) on the joint positions and velocities,
  as the ASAP paper adds "for realism"; Isaac Lab's lift has none. Only the policy group gets it.
- Domain randomization (``randomize``, on by default), at start-up, per world: cube mass ×U(0.5, 1.5)
  (with its inertia, and MuJoCo's mass-derived constants made per-world) and cube friction U(0.6, 1.2).
  Isaac Lab's lift has none; the paper's point is robustness.
- Isaac Lab's lift logs the command's position error of ``panda_hand``; here the command's metrics
  measure the cube, which is what the command is about (the target in ``ee_pose``'s sense is the cube's).
- Joint velocity limits (Isaac Lab: 2.175–2.61 rad/s, fingers 0.2 m/s) are not modelled (see
  ``robots.franka``).
"""

from __future__ import annotations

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
from asap_robotics.scene import add_free_box, add_ground, add_lights
from asap_robotics.task import ReportColumn, Task
from robots.franka import ARM_JOINTS

FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
CUBE_EDGE = 0.048
"""Isaac Lab's DexCube (6 cm) at its lift scale of 0.8."""
CUBE_DENSITY = 400.0
CUBE_START = (0.5, 0.0, CUBE_EDGE / 2)
CUBE_FRICTION = 1.0
TABLE_HALF_SIZE = (0.45, 0.6, 0.02)
TABLE_CENTER_X = 0.55
GROUND_HEIGHT = -1.05
"""Isaac Lab's ground plane, below the table top at z = 0."""
COLLIDING_ROBOT_BODIES = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
EE_BODY = "panda_hand_tcp"
"""``panda_hand`` + 0.1034 m along its z: Isaac Lab's end-effector frame of the lift task."""


def scene() -> mujoco.MjModel:
    spec = robots.spec("franka")
    for body in spec.bodies:
        if body.name not in COLLIDING_ROBOT_BODIES:
            for geom in body.geoms:
                geom.contype = geom.conaffinity = 0
    # Sibling bodies are not filtered like parent and child: closed on nothing, the pads would press on
    # each other and cost contacts every step.
    spec.add_exclude(bodyname1="panda_leftfinger", bodyname2="panda_rightfinger")

    spec.worldbody.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=TABLE_HALF_SIZE,
        pos=(TABLE_CENTER_X, 0.0, -TABLE_HALF_SIZE[2]),
        rgba=(0.55, 0.42, 0.30, 1.0),
    )
    add_free_box(
        spec,
        "object",
        CUBE_EDGE,
        CUBE_START,
        CUBE_DENSITY,
        friction=(CUBE_FRICTION, 0.005, 0.0001),
        # Its friction and softness are those of all its contacts (so that the randomized friction takes
        # effect); stiffer than MuJoCo's default (0.9, 0.95), so that the fingers' squeeze sinks ~1 mm
        # into it rather than ~5.
        priority=1,
        solimp=(0.95, 0.99, 0.001, 0.5, 2.0),
        rgba=(0.85, 0.2, 0.2, 1.0),
    )
    add_table_stand(spec)
    add_ground(spec, height=GROUND_HEIGHT)
    add_lights(spec)
    return spec.compile()


def add_table_stand(spec: mujoco.MjSpec) -> None:
    """What holds the robot and the table up to z = 0 from the floor, drawn only: the pedestal the arm's
    base stands on (Isaac Lab mounts the arm at the table's edge) and the table's four legs. They take no
    part in contacts, so the physics is the same with them as without."""
    colour = (0.35, 0.35, 0.38, 1.0)
    half_height = -GROUND_HEIGHT / 2
    spec.worldbody.add_geom(
        name="robot_pedestal",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=(0.13, 0.13, half_height),
        pos=(-0.03, 0.0, -half_height),
        contype=0,
        conaffinity=0,
        rgba=colour,
    )
    leg_half_height = (-GROUND_HEIGHT - 2 * TABLE_HALF_SIZE[2]) / 2
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        spec.worldbody.add_geom(
            name=f"table_leg_{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=(0.025, 0.025, leg_half_height),
            pos=(
                TABLE_CENTER_X + sx * (TABLE_HALF_SIZE[0] - 0.05),
                sy * (TABLE_HALF_SIZE[1] - 0.05),
                GROUND_HEIGHT + leg_half_height,
            ),
            contype=0,
            conaffinity=0,
            rgba=colour,
        )


def observation_terms(noise: bool) -> dict[str, ObservationTerm]:
    joint_noise = UniformNoise(-0.01, 0.01) if noise else None
    return {
        "joint_pos": ObservationTerm(mdp.joint_pos_rel, noise=joint_noise),
        "joint_vel": ObservationTerm(mdp.joint_vel_rel, noise=joint_noise),
        "object_position": ObservationTerm(mdp.entity_position_in_root_frame),
        "target_object_position": ObservationTerm(mdp.generated_commands, params={"command": "object_pose"}),
        "actions": ObservationTerm(mdp.last_action),
    }


def env_config(play: bool = False, joint_noise: bool = True, randomize: bool = True) -> EnvConfig:
    """The lift MDP.

    Args:
        play: The evaluation variant; the same MDP (the env turns noise on or off itself).
        joint_noise: U(±0.01) on the policy's joint observations (the ASAP paper's addition).
        randomize: Per-world cube mass and friction at start-up (this replica's addition).
    """
    info = robots.info("franka")
    events: dict[str, EventTerm] = {
        "reset_object_position": EventTerm(
            mdp.reset_root_state_uniform,
            mode="reset",
            params={"pose_range": {"x": (-0.1, 0.1), "y": (-0.25, 0.25)}, "entity": "object"},
        )
    }
    if randomize:
        events["object_mass"] = mdp.randomize_mass(names=("object",), value_range=(0.5, 1.5))
        events["object_friction"] = mdp.randomize(
            "geom_friction", (0.6, 1.2), operation="abs", names=("object",), kind="geom", column=0
        )
    return EnvConfig(
        scene=scene,
        entities={
            "robot": EntityConfig.of_robot(info),
            "object": EntityConfig.free_body("object", "object_joint", CUBE_START),
        },
        # Measured by benchmarks/contact_budget.py (64 worlds, the scripted grasp, then 550 steps of random
        # actions): at most 14 contacts (mean 4.9) and 57 constraint rows in a world. The contact buffer
        # is shared by the worlds, the row buffer is a per-world limit. 16 contacts a world were enough
        # for those, not for trained policies on an H100, whose grasps overflowed 1-1.4 % of world-steps.
        # 80 rows were too few as well: the campaign's first lift runs (H100, 4096 worlds) dropped rows in
        # 1-1.9 % of their world-steps, 3-4 % early in training; the final policies reach 118 rows, 134
        # with rsl-rl's initial action noise (contact_budget.py --checkpoint [--action-std 1]). 192 holds
        # four pyramidal rows for each of a world's 32 contacts and the arm's 9 limits, with room for a
        # world that holds more than its share of the shared contact buffer.
        sim=SimConfig(dt=0.01, decimation=2, nconmax=32, njmax=192, native_ccd=False),
        episode_length_s=5.0,
        actions={
            "arm": mdp.JointPositionActionConfig(joints=ARM_JOINTS, scale=0.5, use_default_offset=True),
            "gripper": mdp.BinaryJointPositionActionConfig(
                joints=FINGER_JOINTS, open_position=0.04, close_position=0.0
            ),
        },
        commands={
            "object_pose": mdp.UniformPoseCommandConfig(
                body="object",
                resampling_time_range=(5.0, 5.0),
                pos_x=(0.4, 0.6),
                pos_y=(-0.25, 0.25),
                pos_z=(0.25, 0.5),
                track_orientation=False,
            )
        },
        observations={
            "policy": ObservationGroup(observation_terms(noise=joint_noise), enable_corruption=True),
            "critic": ObservationGroup(observation_terms(noise=False)),
        },
        rewards={
            "reaching_object": RewardTerm(
                mdp.object_ee_distance, weight=1.0, params={"std": 0.1, "ee_body": EE_BODY}
            ),
            "lifting_object": RewardTerm(mdp.object_is_lifted, weight=15.0, params={"minimal_height": 0.04}),
            "object_goal_tracking": RewardTerm(
                mdp.object_goal_distance,
                weight=16.0,
                params={"std": 0.3, "minimal_height": 0.04, "command": "object_pose"},
            ),
            "object_goal_tracking_fine_grained": RewardTerm(
                mdp.object_goal_distance,
                weight=5.0,
                params={"std": 0.05, "minimal_height": 0.04, "command": "object_pose"},
            ),
            "action_rate": RewardTerm(mdp.action_rate_l2, weight=-1e-4),
            "joint_vel": RewardTerm(mdp.joint_vel_l2, weight=-1e-4),
        },
        terminations={
            "time_out": TerminationTerm(mdp.time_out, time_out=True),
            "object_dropping": TerminationTerm(
                mdp.root_height_below_minimum, params={"minimum_height": -0.05, "entity": "object"}
            ),
        },
        events=events,
        curriculum={
            "action_rate": CurriculumTerm(
                mdp.modify_reward_weight, params={"term": "action_rate", "weight": -1e-1, "num_steps": 10000}
            ),
            "joint_vel": CurriculumTerm(
                mdp.modify_reward_weight, params={"term": "joint_vel", "weight": -1e-1, "num_steps": 10000}
            ),
        },
    )


def agent_config() -> AgentConfig:
    """Isaac Lab's ``LiftCubePPORunnerCfg`` and the ASAP reference λ for Lift."""
    return AgentConfig(
        experiment_name="lift",
        max_iterations=1500,
        num_steps_per_env=24,
        save_interval=50,
        seed=42,
        policy=PolicyConfig(actor_hidden_dims=(256, 128, 64), critic_hidden_dims=(256, 128, 64)),
        ppo=PPOConfig(entropy_coef=0.006, num_learning_epochs=5, learning_rate=1.0e-4, gamma=0.98),
        smoothness={"asap": {"lambda_s": 0.3, "lambda_p": 0.02, "lambda_t": 0.05}},
    )


TASK = Task(
    "lift",
    "Isaac-Lift-Cube-Franka-v0",
    4096,
    env_config,
    agent_config,
    # The table from the front right: the cube's start area (x 0.4-0.6, y ±0.25) and the targets above.
    camera=Camera(lookat=(0.45, 0.0, 0.2), distance=1.6, azimuth=140.0, elevation=-22.0),
    report_columns=(
        ReportColumn("cube–goal error (cm)", "goal_error_cm", "object_pose/position_error", 100.0),
    ),
    joint_action_dims=tuple(range(7)),
    action_labels=(*ARM_JOINTS, "gripper"),
    paper_results={"ppo": (136.1, 2.315), "asap": (134.0, 0.926)},
    paper_order=1,
)
