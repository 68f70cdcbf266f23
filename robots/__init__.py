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
import shutil
from types import ModuleType

import mujoco

from robots import allegro, anymal_c, franka, urdf
from robots.urdf import RobotInfo, disable_collisions

__all__ = ["NAMES", "RobotInfo", "disable_collisions", "info", "model", "spec", "stage_robot_data"]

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


def stage_robot_data(dest: pathlib.Path) -> list[pathlib.Path]:
    """Copy the example-robot-data descriptions the robots are built from into ``dest``; return the copies.

    ``dest`` then has the layout ``ASAP_ROBOTICS_ROBOT_DATA`` names (``urdf.robot_data_dir``): the GPU machine
    has no example-robot-data, and the whole distribution is larger than a device call carries. A
    description already in ``dest`` is replaced.
    """
    source = urdf.robot_data_dir()
    folders = sorted({info(name).source_urdf.relative_to(source).parts[0] for name in NAMES})
    dest.mkdir(parents=True, exist_ok=True)
    copies = []
    for folder in folders:
        target = dest / folder
        if target.resolve() == (source / folder).resolve():
            raise ValueError(f"{dest} is example-robot-data's own robots folder; stage into another")
        shutil.rmtree(target, ignore_errors=True)
        shutil.copytree(source / folder, target)
        copies.append(target)
    return copies
