"""Run an exported asap-robotics policy on MuJoCo: ONNX in, MuJoCo out. Copy this file to your robot stack.

    python play.py results/anymal_rough/asap_s42 --export --export-dir runs/export/anymal   # in the project
    python examples/deploy_mujoco.py runs/export/anymal --seconds 10 --command 0.5 0 0        # anywhere

Needs only numpy, mujoco and onnxruntime, and the three files the export writes into one folder:

- ``policy.onnx``: the actor, observation normalizer included: ``obs`` (batch, obs_dim) -> ``actions``;
- ``deploy.json``: how to build ``obs`` and apply ``actions`` (its layout is documented in the project's
  ``asap_robotics/sim2sim/spec.py``; this file reads every field it uses in :class:`Deployment`);
- ``scene.mjb``: the task's MuJoCo model (your own MJCF works too if it has the joints and bodies named
  in the spec: ``--model robot.xml``).

The loop, every control period (``timing.control_dt``): build the observation from ``MjData`` (joint
positions relative to the default pose, velocities, the previous action, the command, base velocities and
gravity, the height scan by ``mj_ray``), run the network, turn its action into joint targets (scale and
offset, a gripper switch, an EMA filter), write them to ``ctrl`` and step the physics ``decimation`` times.
The policy's own input noise (``noise`` in the spec) is not added: a robot's sensors bring theirs.
On a robot, replace ``mj_step`` with sending the targets to the drives and ``MjData`` with the state
estimate.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import Any

import mujoco
import numpy as np
import onnxruntime


def rotate_inverse(quat: np.ndarray, vector: np.ndarray) -> np.ndarray:
    """``vector`` in the frame of orientation ``quat`` (w, x, y, z): world -> body."""
    inverse = np.array([quat[0], -quat[1], -quat[2], -quat[3]])
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, vector, inverse)
    return out


def rotate(quat: np.ndarray, vector: np.ndarray) -> np.ndarray:
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, vector, quat)
    return out


class Deployment:
    """A policy's observation and action layout (``deploy.json``) resolved on a MuJoCo model."""

    def __init__(self, spec: dict[str, Any], model: mujoco.MjModel) -> None:
        self.spec, self.model = spec, model
        self.decimation = int(spec["timing"]["decimation"])
        self.origin = np.array(spec["origin"], dtype=np.float64)
        robot = spec["entities"]["robot"]
        self.joint_names = list(robot["joints"])
        self.joint_ids = [self._id(mujoco.mjtObj.mjOBJ_JOINT, name) for name in self.joint_names]
        self.qpos_adr = model.jnt_qposadr[self.joint_ids]
        self.dof_adr = model.jnt_dofadr[self.joint_ids]
        self.default_joint_pos = np.array(robot["default_joint_pos"], dtype=np.float64)
        limits = np.array([[np.nan if x is None else x for x in pair] for pair in robot["soft_joint_limits"]])
        self.low, self.high = limits[:, 0], limits[:, 1]
        actuator_of = {  # joint id -> the actuator driving it
            int(model.actuator_trnid[a, 0]): a
            for a in range(model.nu)
            if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
        }
        self.actuated = [(i, actuator_of[j]) for i, j in enumerate(self.joint_ids) if j in actuator_of]
        """(joint index, actuator) of every actuated robot joint."""
        self.action_joints = [[self.joint_names.index(j) for j in term["joints"]] for term in spec["actions"]]
        """The robot joints (indices) each action term drives."""
        self.action_actuators = [
            np.array([actuator_of[self.joint_ids[i]] for i in joints], dtype=np.int64)
            for joints in self.action_joints
        ]
        self.bodies = {
            name: self._id(mujoco.mjtObj.mjOBJ_BODY, entity["root_body"])
            for name, entity in spec["entities"].items()
        }
        self.free_joints = {
            name: self._id(mujoco.mjtObj.mjOBJ_JOINT, entity["free_joint"])
            for name, entity in spec["entities"].items()
            if entity["free_joint"] is not None
        }
        self.commands = {
            name: np.array(c["example"], dtype=np.float64) for name, c in spec["commands"].items()
        }
        """The commands the policy follows: set these from a joystick, a planner, a goal."""
        self.last_action = np.zeros(int(spec["num_actions"]))
        self.ema_state: dict[int, np.ndarray] = {}
        self.groups = np.zeros(6, dtype=np.uint8)

    def _id(self, kind: mujoco.mjtObj, name: str) -> int:
        index = mujoco.mj_name2id(self.model, kind, name)
        if index < 0:
            raise SystemExit(f"error: the model has no {kind.name[6:].lower()} named {name!r}")
        return index

    # State ------------------------------------------------------------------------------------------

    def reset(self, d: mujoco.MjData) -> None:
        """The default pose: joints at their defaults, free bodies at their default root poses (at the
        spec's origin), targets at the default joint positions, filters restarted."""
        mujoco.mj_resetData(self.model, d)
        d.qpos[self.qpos_adr] = self.default_joint_pos
        for name, joint in self.free_joints.items():
            pose = np.array(self.spec["entities"][name]["default_root_pose"], dtype=np.float64)
            pose[:3] += self.origin
            d.qpos[self.model.jnt_qposadr[joint] : self.model.jnt_qposadr[joint] + 7] = pose
        for joint, actuator in self.actuated:
            d.ctrl[actuator] = self.default_joint_pos[joint]
        self.last_action[:] = 0.0
        self.ema_state = {
            k: d.qpos[self.qpos_adr[self.action_joints[k]]].copy()
            for k, term in enumerate(self.spec["actions"])
            if term["type"] == "ema_to_limits"
        }
        mujoco.mj_forward(self.model, d)

    # Observation ------------------------------------------------------------------------------------

    def _free_velocity(self, d: mujoco.MjData, entity: str) -> tuple[np.ndarray, np.ndarray]:
        """Linear velocity (world frame) and angular velocity (body frame) of an entity's free joint."""
        adr = self.model.jnt_dofadr[self.free_joints[entity]]
        return d.qvel[adr : adr + 3].copy(), d.qvel[adr + 3 : adr + 6].copy()

    def term(self, d: mujoco.MjData, term: dict[str, Any]) -> np.ndarray:
        """One observation term, before the training pipeline's clip and scale."""
        kind = term["kind"]
        q, qd = d.qpos[self.qpos_adr], d.qvel[self.dof_adr]
        if kind == "joint_pos_rel":
            return q - self.default_joint_pos
        if kind == "joint_vel_rel":
            return qd.copy()
        if kind == "joint_pos_limit_normalized":
            return 2.0 * (q - self.low) / (self.high - self.low) - 1.0
        if kind == "last_action":
            return self.last_action.copy()
        if kind == "generated_commands":
            return self.commands[term["command"]].copy()
        body = self.bodies[term.get("entity", "robot")]
        if kind == "entity_position_in_root_frame":
            frame = self.bodies[term["frame"]]
            return rotate_inverse(d.xquat[frame], d.xpos[body] - d.xpos[frame])
        if kind == "root_pos_env":
            return d.xpos[body] - self.origin
        if kind == "root_quat_w":
            return d.xquat[body].copy()
        if kind == "root_lin_vel_w":
            return self._free_velocity(d, term["entity"])[0]
        if kind == "root_ang_vel_w":
            return rotate(d.xquat[body], self._free_velocity(d, term["entity"])[1])
        if kind == "goal_quat_diff":
            goal = self.commands[term["command"]][3:7]
            out = np.zeros(4)
            mujoco.mju_mulQuat(out, d.xquat[body], np.array([goal[0], -goal[1], -goal[2], -goal[3]]))
            return out
        if kind == "base_lin_vel":
            return rotate_inverse(d.xquat[body], self._free_velocity(d, term["entity"])[0])
        if kind == "base_ang_vel":
            return self._free_velocity(d, term["entity"])[1]
        if kind == "projected_gravity":
            return rotate_inverse(d.xquat[body], np.array([0.0, 0.0, -1.0]))
        if kind == "height_scan":
            return self.height_scan(d, body, term)
        raise SystemExit(f"error: observation kind {kind!r} is not known to this script")

    def height_scan(self, d: mujoco.MjData, body: int, term: dict[str, Any]) -> np.ndarray:
        """Base height above the terrain under a yaw-aligned grid, minus ``offset``: rays cast straight down
        from ``start_height`` above the base onto geom group ``geom_group`` only."""
        w, x, y, z = d.xquat[body]
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        c, s = math.cos(yaw), math.sin(yaw)
        base = d.xpos[body]
        self.groups[:] = 0
        self.groups[term["geom_group"]] = 1
        geom = np.zeros(1, dtype=np.int32)
        heights = []
        for gx, gy in term["grid"]:
            start = np.array(
                [base[0] + c * gx - s * gy, base[1] + s * gx + c * gy, base[2] + term["start_height"]]
            )
            depth = mujoco.mj_ray(self.model, d, start, np.array([0.0, 0.0, -1.0]), self.groups, 1, -1, geom)
            heights.append(start[2] - (term["miss_depth"] if depth < 0.0 else depth))
        return base[2] - np.array(heights) - term["offset"]

    def observe(self, d: mujoco.MjData) -> np.ndarray:
        """The network's input: every term, clipped and scaled as in training, concatenated."""
        parts = []
        for term in self.spec["observation"]:
            value = np.atleast_1d(np.asarray(self.term(d, term), dtype=np.float64))
            if term["clip"] is not None:
                value = np.clip(value, *term["clip"])
            if term["scale"] is not None:
                value = value * term["scale"]
            parts.append(value)
        return np.concatenate(parts)

    # Action -----------------------------------------------------------------------------------------

    def targets(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The actuators the action drives and their position targets."""
        targets, start = [], 0
        for k, term in enumerate(self.spec["actions"]):
            joints = self.action_joints[k]
            dim = 1 if term["type"] == "binary" else len(joints)
            a = action[start : start + dim]
            start += dim
            if term["type"] == "joint_position":
                target = np.array(term["offset"]) + term["scale"] * a
            elif term["type"] == "binary":
                target = np.full(len(joints), term["close"] if a[0] < 0.0 else term["open"])
            elif term["type"] == "ema_to_limits":
                low, high = np.array(term["low"]), np.array(term["high"])
                unit = np.clip(a * term["scale"], -1.0, 1.0)
                new = low + 0.5 * (unit + 1.0) * (high - low)
                self.ema_state[k] = np.clip(
                    term["alpha"] * new + (1 - term["alpha"]) * self.ema_state[k], low, high
                )
                target = self.ema_state[k].copy()
            else:
                raise SystemExit(f"error: action type {term['type']!r} is not known to this script")
            targets.append(target)
        return np.concatenate(self.action_actuators), np.concatenate(targets)

    def act(self, d: mujoco.MjData, action: np.ndarray) -> None:
        """Apply the policy's action: its targets into ``ctrl``; it is the next observation's last action."""
        actuators, targets = self.targets(action)
        d.ctrl[actuators] = targets
        self.last_action = np.asarray(action, dtype=np.float64).copy()


def load(folder: str, model_path: str | None = None) -> tuple[Deployment, onnxruntime.InferenceSession]:
    spec_path = os.path.join(folder, "deploy.json")
    if not os.path.isfile(spec_path):
        raise SystemExit(f"error: {folder} has no deploy.json; export the policy with play.py --export")
    with open(spec_path) as f:
        spec = json.load(f)
    if spec.get("version") != 1:
        raise SystemExit(f"error: {spec_path} is spec version {spec.get('version')}, this script reads 1")
    path = model_path or os.path.join(folder, spec["model"])
    model = (
        mujoco.MjModel.from_binary_path(path) if path.endswith(".mjb") else mujoco.MjModel.from_xml_path(path)
    )
    model.opt.timestep = spec["timing"]["physics_dt"]
    session = onnxruntime.InferenceSession(
        os.path.join(folder, spec["policy"]), providers=["CPUExecutionProvider"]
    )
    return Deployment(spec, model), session


def run(
    deployment: Deployment,
    session: onnxruntime.InferenceSession,
    d: mujoco.MjData,
    steps: int,
    viewer: Any = None,
) -> list[np.ndarray]:
    """``steps`` control steps of ``d`` from the default pose; returns the observations the policy saw."""
    model = deployment.model
    deployment.reset(d)
    input_name = session.get_inputs()[0].name
    seen = []
    for step in range(steps):
        obs = deployment.observe(d)
        seen.append(obs)
        (action,) = session.run(None, {input_name: obs[None].astype(np.float32)})
        deployment.act(d, action[0].astype(np.float64))
        for _ in range(deployment.decimation):
            mujoco.mj_step(model, d)
        mujoco.mj_kinematics(model, d)  # mj_step leaves the frames of the state before its last integration
        if viewer is not None:
            viewer.sync()
        if (step + 1) % round(1.0 / deployment.spec["timing"]["control_dt"]) == 0:
            offset = np.abs(d.qpos[deployment.qpos_adr] - deployment.default_joint_pos).max()
            base = np.round(d.xpos[deployment.bodies["robot"]], 3)
            size = np.linalg.norm(action)
            print(f"t {d.time:6.2f} s  |action| {size:6.3f}  max |q - q0| {offset:5.3f}  base {base}")
    return seen


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", help="the export folder: policy.onnx, deploy.json, scene.mjb")
    p.add_argument("--seconds", type=float, default=5.0, help="simulated time (default 5)")
    p.add_argument(
        "--command", type=float, nargs="+", help="the command's values (default: the spec's example)"
    )
    p.add_argument("--model", help="another MuJoCo model (MJCF or .mjb) with the spec's joint and body names")
    p.add_argument("--viewer", action="store_true", help="show MuJoCo's interactive viewer")
    args = p.parse_args(argv)
    deployment, session = load(args.folder, args.model)
    if args.command is not None:
        ((name, value),) = deployment.commands.items()
        if len(args.command) != len(value):
            raise SystemExit(f"error: the command {name!r} has {len(value)} values, got {len(args.command)}")
        deployment.commands[name] = np.array(args.command, dtype=np.float64)
    steps = max(1, round(args.seconds / deployment.spec["timing"]["control_dt"]))
    print(
        f"{deployment.spec['task']}: {steps} control steps of {deployment.spec['timing']['control_dt']:.4f} s"
    )
    d = mujoco.MjData(deployment.model)
    if args.viewer:
        from mujoco import viewer  # needs a display

        with viewer.launch_passive(deployment.model, d) as window:
            run(deployment, session, d, steps, window)
    else:
        run(deployment, session, d, steps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
