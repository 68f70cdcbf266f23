"""What videos draw over a scene: visual geoms that are never part of the physics model.

Commands draw their own (``Command.markers``: a pose goal, a velocity arrow); the renderers and the
sim-to-sim loop add them to MuJoCo's scene.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass
class Marker:
    """A visual geom added to the render scene (never to the physics model)."""

    type: mujoco.mjtGeom
    size: tuple[float, float, float]
    pos: np.ndarray
    mat: np.ndarray
    """(3, 3) orientation; for a connector (``start``/``end`` set) it is ignored."""
    rgba: tuple[float, float, float, float]
    start: np.ndarray | None = None
    end: np.ndarray | None = None
    """Segment ends of a connector (a frame's axis, an arrow), in the world frame."""


GOAL_RGBA = (1.0, 0.55, 0.1, 0.6)
AXIS_RGBA = ((0.9, 0.15, 0.15, 1.0), (0.15, 0.8, 0.15, 1.0), (0.15, 0.35, 0.95, 1.0))
COMMANDED_RGBA = (0.1, 0.8, 0.2, 0.9)
"""A commanded velocity (Isaac Lab draws it green)."""
ACTUAL_RGBA = (0.15, 0.35, 0.95, 0.9)
"""The velocity the robot has (Isaac Lab: blue)."""


def frame_markers(pos: np.ndarray, quat: np.ndarray, length: float, width: float) -> list[Marker]:
    """Three capsules along the x (red), y (green) and z (blue) axes of the pose (pos, quat wxyz)."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=np.float64))
    axes = mat.reshape(3, 3).T  # rows: the frame's axes in the world frame
    return [
        Marker(mujoco.mjtGeom.mjGEOM_CAPSULE, (width, 0, 0), pos, np.eye(3), rgba, pos, pos + length * axis)
        for axis, rgba in zip(axes, AXIS_RGBA, strict=True)
    ]


def goal_markers(position: np.ndarray, quat: np.ndarray, box_half_size: float | None = None) -> list[Marker]:
    """A pose goal: a sphere (or, for an object to turn, a box of its size) and the goal's frame."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=np.float64))
    if box_half_size is None:
        shape = Marker(mujoco.mjtGeom.mjGEOM_SPHERE, (0.025, 0, 0), position, np.eye(3), GOAL_RGBA)
    else:
        size = (box_half_size,) * 3
        shape = Marker(mujoco.mjtGeom.mjGEOM_BOX, size, position, mat.reshape(3, 3), GOAL_RGBA)
    return [shape, *frame_markers(position, quat, length=0.1, width=0.006)]


def velocity_markers(base_pos: np.ndarray, commanded: np.ndarray, actual: np.ndarray) -> list[Marker]:
    """Two arrows from 0.5 m above the base: the commanded planar velocity (green) and the base's own
    (blue), 1 m/s drawn 1 m long (both (2,) or (3,) in the world frame)."""
    start = np.asarray(base_pos, dtype=np.float64) + np.array([0.0, 0.0, 0.5])
    arrows = []
    for velocity, rgba, width in ((commanded, COMMANDED_RGBA, 0.03), (actual, ACTUAL_RGBA, 0.02)):
        planar = np.array([velocity[0], velocity[1], 0.0], dtype=np.float64)
        if np.linalg.norm(planar) < 1e-3:
            continue  # standing still: no arrow to point
        end = start + planar
        arrows.append(Marker(mujoco.mjtGeom.mjGEOM_ARROW, (width, 0, 0), start, np.eye(3), rgba, start, end))
    return arrows
