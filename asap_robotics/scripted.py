"""Scripted controllers for checks and measurements: no learning, only kinematics.

- :func:`franka_joint_targets`: joint-position targets that put the Panda's tool frame at a pose, from
  mink's differential IK on the robot's own model, with static gravity compensation (the arm's PD gains
  are Isaac Lab's kp 80, under which gravity alone sags joint 4 by ~0.2 rad);
- :class:`PickAndLift`: the lift task's grasp as a sequence of such targets (above the cube, down,
  close, up), as policy actions of the lift env.

Tests use them to show that the physics can do what the task rewards (a grasp lifts the cube); the
contact-budget benchmark uses them to find how many contacts a grasp makes.
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np
import torch

import robots

# The tool pointing down: the hand's z axis along world −z, its fingers (y axis) along world y.
TOOL_DOWN_QUAT = np.array([0.0, 1.0, 0.0, 0.0])


def franka_joint_targets(
    tool_pos: np.ndarray,
    q_start: np.ndarray,
    tool_quat: np.ndarray = TOOL_DOWN_QUAT,
    tool_body: str = "panda_hand_tcp",
    iterations: int = 200,
) -> np.ndarray:
    """Arm joint targets (7) whose static equilibrium under the PD actuators puts ``tool_body`` at the pose.

    IK (mink, on the Franka model alone; base at the origin) gives the joint angles q of the pose,
    starting from ``q_start`` (9 joints: arm and fingers). A position actuator at rest exerts
    kp·(target − q), so holding q against gravity needs target = q + g(q)/kp, with g(q) MuJoCo's bias
    force at rest.
    """
    model = robots.model("franka")
    configuration = mink.Configuration(model, q_start.astype(np.float64))
    task = mink.FrameTask(tool_body, "body", position_cost=1.0, orientation_cost=1.0)
    task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(tool_quat), tool_pos))
    posture = mink.PostureTask(model, cost=1e-3)
    posture.set_target(q_start.astype(np.float64))
    limits = [mink.ConfigurationLimit(model)]
    for _ in range(iterations):
        velocity = mink.solve_ik(configuration, [task, posture], 0.02, "daqp", damping=1e-3, limits=limits)
        configuration.integrate_inplace(velocity, 0.02)
    q = configuration.q.copy()
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    kp = model.actuator_gainprm[:7, 0]
    return q[:7] + data.qfrc_bias[:7] / kp


@dataclass
class PickAndLift:
    """The lift env's actions that grasp each world's cube and lift it ``lift_height`` above the table.

    Phases, in env steps: move above the cube (``hover`` m over it), descend to grasp height, close the
    gripper, lift. Targets are computed per world from the cube's position when the script starts; within
    a phase the joint targets move from the previous phase's to the new ones along a cosine ramp over its
    first ``ramp`` fraction, then hold: a jump of the targets would swing the lightly damped arm (kd 4).
    """

    hover: float = 0.1
    """Height of the tool above the cube's centre before the descent (m)."""
    grasp_height: float = 0.0
    """Tool height relative to the cube's centre when closing (m)."""
    lift_height: float = 0.2
    """Tool height above the table at the end (m)."""
    steps_per_phase: tuple[int, int, int, int] = (150, 100, 50, 150)
    """Env steps of: move above, descend, close, lift. The arm under Isaac Lab's gains (kp 80, kd 4) is
    lightly damped and settles in ~2 s, so the script is longer than lift's 5 s episode: run it in an env
    whose episodes are longer."""
    ramp: float = 0.7
    """Fraction of a phase over which its targets are approached."""

    def actions(self, env) -> list[torch.Tensor]:
        """The whole script for the env's current cube positions: one (num_envs, 8) action per step."""
        robot, cube = env.entities["robot"], env.entities["object"]
        default = robot.default_joint_pos[:, :7].cpu().numpy()
        q_now = robot.joint_pos.cpu().numpy()
        cube_pos = cube.root_pos_w.cpu().numpy()
        scale = env.action_manager.terms["arm"].cfg.scale
        waypoints = []
        for world in range(env.num_envs):
            above = cube_pos[world] + [0.0, 0.0, self.hover]
            at = cube_pos[world] + [0.0, 0.0, self.grasp_height]
            up = np.array([*cube_pos[world][:2], self.lift_height])
            targets = []
            q_seed = q_now[world]
            for pos in (above, at, at, up):
                arm_q = franka_joint_targets(pos, q_seed)
                q_seed = np.concatenate((arm_q, q_seed[7:]))  # the next IK starts near this solution
                targets.append((arm_q - default[world]) / scale)
            waypoints.append(targets)
        script = []
        previous = torch.zeros(env.num_envs, 7, device=env.device)  # a zero action holds the default pose
        for phase, steps in enumerate(self.steps_per_phase):
            arm = torch.tensor(
                np.stack([w[phase] for w in waypoints]), dtype=torch.float32, device=env.device
            )
            gripper = torch.full((env.num_envs, 1), -1.0 if phase >= 2 else 1.0, device=env.device)
            for step in range(steps):
                progress = min(1.0, (step + 1) / (self.ramp * steps))
                blend = 0.5 - 0.5 * np.cos(np.pi * progress)
                script.append(torch.cat((previous + blend * (arm - previous), gripper), dim=-1))
            previous = arm
        return script
