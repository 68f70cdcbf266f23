"""``deploy.json``: what a deployment needs to know beside ``policy.onnx``, written by ``play.py --export``.

The exported network maps an observation vector to an action vector; this file says how to build the one
and apply the other on a MuJoCo model, with names rather than indices, so that a script with no access to
this project (``examples/deploy_mujoco.py``) can run the policy:

- ``timing``: physics timestep, decimation, control period, episode length;
- ``entities``: the robot's joints (observation order), default pose and soft limits, its root body and
  free joint; free objects' bodies and free joints; their default root poses;
- ``observation``: the terms in the network's input order, each with its ``kind`` (the training term
  function's name, e.g. ``joint_pos_rel``), ``dim``, the names it reads, and the training pipeline's
  ``noise`` (for reference: a robot's sensors bring their own), ``clip`` and ``scale``;
- ``actions``: the action terms in output order: ``joint_position`` (target = offset + scale · a),
  ``binary`` (a < 0 closes), ``ema_to_limits`` (a ∈ [−1, 1] across the limits, smoothed by alpha);
- ``commands``: each command's ``dim`` and an ``example`` value;
- ``origin``: where the robot's default root pose is placed in the model (a terrain tile's origin);
- ``model``: ``scene.mjb``, the task's compiled MuJoCo model, written beside it.

Angles in radians, lengths in metres, quaternions (w, x, y, z), velocities of free joints as MuJoCo's
``qvel`` (linear in the world frame, angular in the body frame).
"""

from __future__ import annotations

import math
import os
from typing import Any

import mujoco
import numpy as np

import tasks
from asap_robotics import mdp
from asap_robotics.config import EnvConfig, GaussianNoise, UniformNoise
from asap_robotics.files import atomic_output, write_json
from asap_robotics.sensors import HeightScanConfig
from asap_robotics.sim2sim.deploy import (
    BinaryJointPositionTerm,
    EMAJointPositionToLimitsTerm,
    HeightScanner,
    JointPositionTerm,
    TaskDeploy,
    build_model,
    quat_from_euler_xyz,
    sensor_config,
    term_params,
)
from asap_robotics.sim2sim.tasks import deploy_class

SPEC_NAME = "deploy.json"
MODEL_NAME = "scene.mjb"
SPEC_FORMAT = "asap-robotics deploy spec"
SPEC_VERSION = 1

OBSERVATION_KINDS = {
    mdp.joint_pos_rel: ("entity",),
    mdp.joint_vel_rel: ("entity",),
    mdp.joint_pos_limit_normalized: ("entity",),
    mdp.last_action: (),
    mdp.generated_commands: ("command",),
    mdp.entity_position_in_root_frame: ("entity", "frame"),
    mdp.root_pos_env: ("entity",),
    mdp.root_quat_w: ("entity",),
    mdp.root_lin_vel_w: ("entity",),
    mdp.root_ang_vel_w: ("entity",),
    mdp.goal_quat_diff: ("command", "entity"),
    mdp.base_lin_vel: ("entity",),
    mdp.base_ang_vel: ("entity",),
    mdp.projected_gravity: ("entity",),
    mdp.height_scan: ("offset",),
}
"""The training observation terms a spec can describe, with the parameters the spec carries."""


def _limit(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _noise(noise: UniformNoise | GaussianNoise | None) -> dict[str, Any] | None:
    if isinstance(noise, UniformNoise):
        return {"type": "uniform", "low": noise.low, "high": noise.high}
    if isinstance(noise, GaussianNoise):
        return {"type": "gaussian", "mean": noise.mean, "std": noise.std}
    return None


def _entities(cfg: EnvConfig, deploy: TaskDeploy) -> dict[str, Any]:
    robot = deploy.robot
    out: dict[str, Any] = {}
    for name, entity in cfg.entities.items():
        entry: dict[str, Any] = {
            "root_body": entity.root_body,
            "free_joint": entity.free_joint,
            "default_root_pose": [float(x) for x in deploy.bodies[name].default_pose],
        }
        if name == "robot":
            entry["joints"] = list(robot.names)
            entry["default_joint_pos"] = robot.default.tolist()
            entry["soft_joint_limits"] = [
                [_limit(lo), _limit(hi)] for lo, hi in zip(robot.low, robot.high, strict=True)
            ]
        elif entity.joints:
            raise ValueError(f"entity {name!r} has joints; a spec describes the robot's joints only")
        out[name] = entry
    return out


def _actions(deploy: TaskDeploy) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for term in deploy.actions.terms:
        joints = [deploy.robot.names[i] for i in term.joint_index]
        if isinstance(term, JointPositionTerm):
            out.append(
                {
                    "type": "joint_position",
                    "joints": joints,
                    "scale": term.scale,
                    "offset": term.offset.tolist(),
                }
            )
        elif isinstance(term, BinaryJointPositionTerm):
            out.append({"type": "binary", "joints": joints, "open": term.open, "close": term.close})
        elif isinstance(term, EMAJointPositionToLimitsTerm):
            out.append(
                {
                    "type": "ema_to_limits",
                    "joints": joints,
                    "scale": term.scale,
                    "alpha": term.alpha,
                    "low": term.low.tolist(),
                    "high": term.high.tolist(),
                }
            )
        else:
            raise ValueError(f"no spec for action term {type(term).__name__}")
    return out


def _example_command(command: Any, deploy: TaskDeploy) -> list[float]:
    """A command to run the example with: the middle of a pose command's ranges, a fixed goal with the
    identity orientation, or half the top forward speed."""
    if isinstance(command, mdp.UniformPoseCommandConfig):
        mid = [0.5 * (lo + hi) for lo, hi in (command.pos_x, command.pos_y, command.pos_z)]
        angles = [0.5 * (lo + hi) for lo, hi in (command.roll, command.pitch, command.yaw)]
        return [*mid, *quat_from_euler_xyz(*angles).tolist()]
    if isinstance(command, mdp.InHandReOrientationCommandConfig):
        goal = deploy.bodies[command.entity].default_pose[:3] + np.array(command.position_offset)
        return [*goal.tolist(), 1.0, 0.0, 0.0, 0.0]
    if isinstance(command, mdp.UniformVelocityCommandConfig):
        return [0.5 * command.lin_vel_x[1], 0.0, 0.0]
    raise ValueError(f"no example for a {type(command).__name__}")


def _observation(
    cfg: EnvConfig, deploy: TaskDeploy, groups: list[str], model: mujoco.MjModel
) -> list[dict[str, Any]]:
    d = mujoco.MjData(model)
    deploy.start_episode(d, np.random.default_rng(0))
    values = deploy.observation_terms(d)
    out: list[dict[str, Any]] = []
    for group_name in groups:
        group = cfg.observations[group_name]
        for name, term in group.terms.items():
            if isinstance(term.func, type) or term.func not in OBSERVATION_KINDS:
                raise ValueError(f"observation term {name!r} ({term.func}) has no spec kind")
            params = term_params(term.func, term.params)
            entry: dict[str, Any] = {
                "name": name,
                "kind": term.func.__name__,
                "dim": int(np.size(values[name])),
            }
            entry.update({key: params[key] for key in OBSERVATION_KINDS[term.func]})
            entry["noise"] = _noise(term.noise) if group.enable_corruption else None
            entry["clip"] = list(term.clip) if term.clip is not None else None
            entry["scale"] = term.scale
            if term.func is mdp.height_scan:
                scan = sensor_config(cfg, params["sensor"], HeightScanConfig)
                entry.update(
                    entity=scan.entity,
                    grid=HeightScanner(scan, model).grid.tolist(),
                    start_height=scan.start_height,
                    geom_group=scan.geom_group,
                    miss_depth=scan.miss_depth,
                )
            out.append(entry)
    return out


def deploy_spec(
    task: str, obs_groups: list[str], num_actions: int | None = None
) -> tuple[dict[str, Any], mujoco.MjModel]:
    """The spec of ``task``'s policy input ``obs_groups`` (the actor's), and the model it refers to."""
    cfg = tasks.get(task).env_config(play=False)
    model, terrain = build_model(cfg)
    deploy = deploy_class(task)(cfg, model, terrain)
    if num_actions is not None and num_actions != deploy.actions.dim:
        raise ValueError(f"the policy has {num_actions} actions, the task {task} {deploy.actions.dim}")
    observation = _observation(cfg, deploy, obs_groups, model)
    origin = np.zeros(3) if terrain is None else terrain.origins[0, 0]
    spec = {
        "format": SPEC_FORMAT,
        "version": SPEC_VERSION,
        "task": task,
        "model": MODEL_NAME,
        "policy": "policy.onnx",
        "obs_groups": list(obs_groups),
        "obs_dim": sum(entry["dim"] for entry in observation),
        "num_actions": deploy.actions.dim,
        "timing": {
            "physics_dt": cfg.sim.dt,
            "decimation": cfg.sim.decimation,
            "control_dt": cfg.sim.dt * cfg.sim.decimation,
            "episode_length_s": cfg.episode_length_s,
        },
        "origin": [float(x) for x in origin],
        "entities": _entities(cfg, deploy),
        "observation": observation,
        "actions": _actions(deploy),
        "commands": {
            name: {"dim": int(np.size(deploy.command)), "example": _example_command(command, deploy)}
            for name, command in cfg.commands.items()
        },
    }
    return spec, model


def write_deployment(
    folder: str, task: str, obs_groups: list[str], num_actions: int, source: dict[str, Any]
) -> tuple[str, str]:
    """Write ``deploy.json`` and ``scene.mjb`` into ``folder``; ``source`` (the checkpoint and its hash)
    goes into the spec. Returns their paths."""
    spec, model = deploy_spec(task, obs_groups, num_actions)
    spec["source"] = source
    os.makedirs(folder, exist_ok=True)
    model_path = os.path.join(folder, MODEL_NAME)
    with atomic_output(model_path) as tmp:
        mujoco.mj_saveModel(model, tmp, None)
    spec_path = os.path.join(folder, SPEC_NAME)
    write_json(spec_path, spec)
    return spec_path, model_path
