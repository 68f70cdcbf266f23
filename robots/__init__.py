"""The robots of the tasks, as MuJoCo models built from example-robot-data's URDFs.

    robots.spec("franka")   # a fresh, editable mujoco.MjSpec (tasks add tables, cubes, floors to it)
    robots.model("franka")  # robots.spec("franka").compile()
    robots.info("franka")   # RobotInfo: actuated joints in actuator order, default pose, named frames

Every model has one actuator per actuated joint (named after the joint: PD position actuators, DC motors
for ANYmal), the URDF joint
limits, ``implicitfast`` integration, the keyframe ``home`` (default pose, actuator targets at it) and
collision geoms named after their links. The timestep and contacts with the world are the task's.
How each robot differs from its URDF is in its module's docstring (``robots.franka``, ``robots.allegro``,
``robots.anymal_c``); the loader and its cache are in ``robots.urdf``.
"""

from __future__ import annotations

import inspect
import pathlib
from types import ModuleType

import mujoco

from robots import allegro, anymal_c, franka, urdf
from robots.urdf import RobotInfo, disable_collisions

__all__ = ["NAMES", "RobotInfo", "disable_collisions", "info", "model", "spec"]

_MODULES: dict[str, ModuleType] = {"franka": franka, "allegro": allegro, "anymal_c": anymal_c}
NAMES: tuple[str, ...] = tuple(_MODULES)


def _module(name: str) -> ModuleType:
    if name not in _MODULES:
        raise ValueError(f"unknown robot {name!r}; choose one of: {', '.join(NAMES)}")
    return _MODULES[name]


def spec(name: str) -> mujoco.MjSpec:
    """A new spec of robot ``name``, from the MJCF cache (built on first use or when a source changes)."""
    module = _module(name)
    sources = (pathlib.Path(inspect.getfile(module)), module.info().source_urdf)
    return urdf.cached_spec(name, sources, module.build)


def model(name: str) -> mujoco.MjModel:
    """The compiled model of robot ``name`` alone."""
    return spec(name).compile()


def info(name: str) -> RobotInfo:
    """Joint names, default pose and named frames of robot ``name`` (a new object each call)."""
    return _module(name).info()
