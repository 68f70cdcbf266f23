"""A world of the training env (MuJoCo-Warp) copied into a hand-built deployment (C MuJoCo), for checks: the
tests compare the two pipelines on the same state, and ``benchmarks/sim2sim.py`` the two engines.

Not used by the sim2sim loop itself, which never sees MuJoCo-Warp.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch

from asap_robotics.env import Env
from asap_robotics.mdp.commands import UniformVelocityCommand
from asap_robotics.sensors import ContactSensor
from asap_robotics.sim2sim.deploy import TaskDeploy
from asap_robotics.sim2sim.tasks import AnymalRough, Repose


def _numpy(tensor: torch.Tensor) -> np.ndarray:
    return tensor.detach().cpu().numpy().astype(np.float64)


def _flags(tensor: torch.Tensor) -> np.ndarray:
    return tensor.detach().cpu().numpy().astype(bool)


def mirror_command(env: Env, world: int, deploy: TaskDeploy) -> None:
    """The command of ``world``, with what it follows every step (ANYmal's heading target, standing)."""
    command = env.commands[deploy.command_name]
    deploy.command = _numpy(command.command[world])
    if isinstance(command, UniformVelocityCommand) and isinstance(deploy, AnymalRough):
        deploy.heading_target = float(command.heading_target[world])
        deploy.heading_env = bool(command.is_heading_env[world])
        deploy.standing = bool(command.is_standing_env[world])


def mirror_physics(env: Env, world: int, deploy: TaskDeploy, d: mujoco.MjData) -> None:
    """The physical state of ``world`` into ``d`` (frames recomputed), with what the last physics step left
    beside it (accelerations, actuator forces, sensors: the rewards read them), and its env origin."""
    d.qpos[:] = _numpy(env.sim.qpos[world])
    d.qvel[:] = _numpy(env.sim.qvel[world])
    d.ctrl[:] = _numpy(env.sim.ctrl[world])
    mujoco.mj_kinematics(deploy.model, d)
    d.qacc[:] = _numpy(env.sim.qacc[world])
    d.actuator_force[:] = _numpy(env.sim.actuator_force[world])
    d.sensordata[:] = _numpy(env.sim.sensordata[world])
    deploy.origin = _numpy(env.env_origins[world])


def mirror_episode(env: Env, world: int, deploy: TaskDeploy) -> None:
    """What the episode of ``world`` carries from step to step: the last two actions, the action filters,
    the contact timers, the goals reached."""
    deploy.action = _numpy(env.action[world])
    deploy.prev_action = _numpy(env.prev_action[world])
    for term, env_term in zip(deploy.actions.terms, env.action_manager.terms.values(), strict=True):
        if hasattr(term, "previous"):  # the EMA's state
            term.previous = _numpy(env_term.previous[world])
    if isinstance(deploy, AnymalRough):
        for name, tracker in (("feet_contact", deploy.feet), ("thigh_contact", deploy.thighs)):
            sensor = env.sensor(name, ContactSensor)
            tracker.force = _numpy(sensor.force[world])
            tracker.in_contact = _flags(sensor.in_contact[world])
            tracker.current_air_time = _numpy(sensor.current_air_time[world])
            tracker.last_air_time = _numpy(sensor.last_air_time[world])
            tracker.first_contact = _flags(sensor.first_contact[world])
        trunk = env.sensor("base_contact", ContactSensor)
        deploy.trunk.force = _numpy(trunk.force[world])
        deploy.trunk.in_contact = _flags(trunk.in_contact[world])
    if isinstance(deploy, Repose):
        deploy.successes = int(env.commands[deploy.command_name].metrics["consecutive_success"][world])


def mirror_world(env: Env, world: int, deploy: TaskDeploy, d: mujoco.MjData) -> None:
    """Everything of ``world`` the deployment's next step depends on."""
    mirror_physics(env, world, deploy, d)
    mirror_command(env, world, deploy)
    mirror_episode(env, world, deploy)
