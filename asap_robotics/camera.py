"""How a task's videos frame its scene; a plain description that the task registry holds without loading
the renderer (``asap_robotics.render`` draws with it)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Camera:
    """How a task's video frames its scene: MuJoCo's free camera around a look-at point."""

    lookat: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Point looked at, in the world frame; with ``follow_robot`` an offset from the robot's root body."""
    distance: float = 2.5
    """Distance of the camera from the look-at point (m)."""
    azimuth: float = 135.0
    """Horizontal angle (deg); 180 looks along -x, i.e. at the front of a robot facing +x."""
    elevation: float = -20.0
    """Vertical angle (deg); negative looks down."""
    follow_robot: bool = False
    """Move the look-at point with the robot's root body every frame (angles stay fixed in the world), for
    robots that walk out of a fixed view."""
