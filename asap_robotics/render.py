"""Offscreen rendering of an env's worlds: OpenGL context, per-task cameras, goal markers, mp4 writer.

The renderer draws the state of world ``i`` by copying its ``qpos`` / ``qvel`` from the simulation's torch
views into a CPU ``mujoco.MjData`` of the env's model, so the batched Warp simulation is never touched.
Markers (command goals) are visual geoms added to the render scene only; the physics model is unchanged.

OpenGL: EGL (headless, GPU or software) by default, OSMesa as the fallback. The backend is picked here
rather than through ``MUJOCO_GL``, because ``mujoco`` reads that variable once at import, which in this
project happens long before anything is rendered. ``MUJOCO_GL=egl`` or ``osmesa`` still chooses which
backend is tried first.
"""

from __future__ import annotations

import contextlib
import copy
import importlib
import math
import os
import sys
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Any

import imageio.v2 as imageio
import mujoco
import numpy as np

from asap_robotics.camera import Camera
from asap_robotics.cli import first_line
from asap_robotics.files import atomic_output
from asap_robotics.markers import Marker

if TYPE_CHECKING:
    from asap_robotics.env import Env

BACKENDS = ("egl", "osmesa")
NO_OPENGL = "no OpenGL for offscreen rendering: install libegl1 (EGL) or libosmesa6 (OSMesa)"


TERRAIN_VIEW_RADIUS_M = 20.0
"""How far around the look-at point a tiled terrain is drawn: the ground the camera shows near the robot
and a horizon beyond, five of the 8 m tiles each way."""


class RenderError(RuntimeError):
    """Offscreen rendering is not possible on this machine (one line saying what to install)."""


# Markers ---------------------------------------------------------------------------------------------


def command_markers(env: Env, world: int, data: mujoco.MjData) -> list[Marker]:
    """What the env's commands draw in one world (``Command.markers``), whose state ``data`` holds."""
    return [marker for command in env.commands.values() for marker in command.markers(world, data)]


# OpenGL context -----------------------------------------------------------------------------------


_working_backend: str | None = None


def _backend_order() -> list[str]:
    preferred = _working_backend or os.environ.get("MUJOCO_GL", "").lower()
    return sorted(BACKENDS, key=lambda b: b != preferred)


def _forget_failed_import(platform_was_set: bool) -> None:
    # PyOpenGL binds its platform (EGL or OSMesa) when it is first imported, and mujoco's backend module sets
    # PYOPENGL_PLATFORM before importing it: for the next backend to get a fresh PyOpenGL, both go.
    if not platform_was_set:
        os.environ.pop("PYOPENGL_PLATFORM", None)
    stale = [
        m for m in sys.modules if m == "OpenGL" or m.startswith(("OpenGL.", "mujoco.egl", "mujoco.osmesa"))
    ]
    for name in stale:
        del sys.modules[name]


def open_gl_context(width: int, height: int) -> tuple[str, Any]:
    """A current offscreen GL context of at least ``width`` x ``height``, and its backend's name."""
    global _working_backend
    failures = []
    for backend in _backend_order():
        platform_was_set = "PYOPENGL_PLATFORM" in os.environ
        opengl_was_loaded = "OpenGL" in sys.modules
        try:
            module = importlib.import_module(f"mujoco.{backend}")
            context = module.GLContext(width, height)
            context.make_current()
        except Exception as error:  # a missing library shows up as ImportError, OSError, RuntimeError, ...
            failures.append(f"{backend}: {first_line(error)}")
            # A PyOpenGL that was loaded before (by a context that works) must stay: unloading it would
            # pull it from under that context.
            if not opengl_was_loaded:
                _forget_failed_import(platform_was_set)
            continue
        _working_backend = backend
        return backend, context
    raise RenderError(f"{NO_OPENGL} ({'; '.join(failures)})")


# Renderer -----------------------------------------------------------------------------------------


NEAR_PLANE_M = 0.02
"""Distance of the renderer's near clipping plane from the camera at most, m."""


class SceneRenderer:
    """Renders MuJoCo states of one model offscreen into (height, width, 3) uint8 images."""

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int,
        height: int,
        max_markers: int = 64,
        view_radius: float | None = None,
    ) -> None:
        """``view_radius``: draw only the static (world-body) geoms within this many metres (xy) of the
        look-at point; None draws all. A tiled terrain has hundreds of them, and software OpenGL drew
        ANYmal's at 2.8 frames a second."""
        # The offscreen buffer is sized from the model's visual settings; a copy keeps the env's model as is.
        self.model = copy.copy(model)
        self.model.vis.global_.offwidth = max(width, self.model.vis.global_.offwidth)
        self.model.vis.global_.offheight = max(height, self.model.vis.global_.offheight)
        # MuJoCo's near clipping plane is a fraction of the model's extent: on a 120 m terrain that is
        # over a metre, and the camera near the robot would cut it and the ground in front apart.
        self.model.vis.map.znear = min(
            self.model.vis.map.znear, NEAR_PLANE_M / max(self.model.stat.extent, 1e-9)
        )
        self.width, self.height = width, height
        self.backend, self._gl = open_gl_context(
            self.model.vis.global_.offwidth, self.model.vis.global_.offheight
        )
        self.scene = mujoco.MjvScene(self.model, maxgeom=self.model.ngeom + max_markers + 100)
        # Shadows and reflections cost about half the frame rate of software OpenGL and show little here.
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self.option = mujoco.MjvOption()
        self.perturb = mujoco.MjvPerturb()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.context = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.context)
        self.viewport = mujoco.MjrRect(0, 0, width, height)
        self._pixels = np.empty((height, width, 3), dtype=np.uint8)
        self.view_radius = view_radius
        self._alpha = self.model.geom_rgba[:, 3].copy()
        self._static = self.model.geom_bodyid == 0

    def render(
        self, data: mujoco.MjData, camera: Camera, lookat: np.ndarray, markers: Sequence[Marker] = ()
    ) -> np.ndarray:
        """The image of ``data`` (kinematics already computed) seen from ``camera`` aimed at ``lookat``."""
        self._gl.make_current()
        self.camera.lookat[:] = lookat
        self.camera.distance = camera.distance
        self.camera.azimuth = camera.azimuth
        self.camera.elevation = camera.elevation
        if self.view_radius is not None:
            # MuJoCo leaves geoms of alpha 0 out of the scene: the far terrain costs nothing.
            reach = np.linalg.norm(data.geom_xpos[:, :2] - lookat[:2], axis=1) - self.model.geom_rbound
            far = self._static & (reach > self.view_radius)
            self.model.geom_rgba[:, 3] = np.where(far, 0.0, self._alpha)
        mujoco.mjv_updateScene(
            self.model, data, self.option, self.perturb, self.camera, mujoco.mjtCatBit.mjCAT_ALL, self.scene
        )
        for marker in markers:
            self._add_marker(marker)
        mujoco.mjr_render(self.viewport, self.scene, self.context)
        mujoco.mjr_readPixels(self._pixels, None, self.viewport, self.context)
        return np.flipud(self._pixels).copy()  # OpenGL's rows start at the bottom

    def _add_marker(self, marker: Marker) -> None:
        if self.scene.ngeom >= self.scene.maxgeom:
            return
        geom = self.scene.geoms[self.scene.ngeom]
        mujoco.mjv_initGeom(
            geom,
            marker.type,
            np.asarray(marker.size, dtype=np.float64),
            np.asarray(marker.pos, dtype=np.float64),
            np.asarray(marker.mat, dtype=np.float64).reshape(9),
            np.asarray(marker.rgba, dtype=np.float32),
        )
        if marker.start is not None and marker.end is not None:
            mujoco.mjv_connector(geom, marker.type, marker.size[0], marker.start, marker.end)
        geom.category = mujoco.mjtCatBit.mjCAT_DECOR
        self.scene.ngeom += 1

    def close(self) -> None:
        if self.context is not None:
            self._gl.make_current()
            self.context.free()
            self.context = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()


def grid_shape(count: int) -> tuple[int, int]:
    """(rows, cols) of the most square grid holding ``count`` tiles."""
    cols = math.ceil(math.sqrt(count))
    return math.ceil(count / cols), cols


class EnvRenderer:
    """Images of the first ``worlds`` worlds of an env, tiled in a grid, seen from ``camera`` (the task's,
    from its registry entry)."""

    def __init__(
        self, env: Env, camera: Camera, width: int = 640, height: int = 480, worlds: int = 1
    ) -> None:
        if not 1 <= worlds <= env.num_envs:
            raise ValueError(
                f"cannot render {worlds} worlds of an env with {env.num_envs}; choose 1..{env.num_envs}"
            )
        self.env = env
        self.camera = camera
        self.width, self.height = width, height
        self.rows, self.cols = grid_shape(worlds)
        self.worlds = worlds
        self.tile_width, self.tile_height = width // self.cols, height // self.rows
        view_radius = TERRAIN_VIEW_RADIUS_M if env.terrain is not None else None
        self.renderer = SceneRenderer(
            env.sim.mj_model, self.tile_width, self.tile_height, view_radius=view_radius
        )
        self.data = [mujoco.MjData(env.sim.mj_model) for _ in range(worlds)]
        self.root_body = env.entities["robot"].root_body_id

    @property
    def backend(self) -> str:
        return self.renderer.backend

    def frame(self) -> np.ndarray:
        """The current state of the rendered worlds as one (height, width, 3) uint8 image."""
        image = np.zeros((self.height, self.width, 3), dtype=np.uint8)
        qpos = self.env.sim.qpos[: self.worlds].detach().cpu().numpy()
        qvel = self.env.sim.qvel[: self.worlds].detach().cpu().numpy()
        for world, data in enumerate(self.data):
            data.qpos[:] = qpos[world]
            data.qvel[:] = qvel[world]
            mujoco.mj_forward(self.renderer.model, data)
            lookat = np.asarray(self.camera.lookat, dtype=np.float64)
            if self.camera.follow_robot:
                lookat = lookat + data.xpos[self.root_body]
            tile = self.renderer.render(data, self.camera, lookat, command_markers(self.env, world, data))
            row, col = divmod(world, self.cols)
            y, x = row * self.tile_height, col * self.tile_width
            image[y : y + self.tile_height, x : x + self.tile_width] = tile
        return image

    def close(self) -> None:
        self.renderer.close()


# Video ---------------------------------------------------------------------------------------------


@contextlib.contextmanager
def video_writer(path: str, fps: float, quality: float = 7.0) -> Iterator[Any]:
    """An mp4 (H.264) writer taking (height, width, 3) uint8 frames through ``append_data``.

    Frame sizes must be even (yuv420p); imageio's default would otherwise rescale them to multiples of 16.
    ``quality``: imageio's 1-10 (H.264 constant rate factor 51·(1 − quality/10): 7 is 15, near lossless;
    4 is 30, a small file for a check by eye).
    """
    if not 1.0 <= quality <= 10.0:
        raise ValueError(f"video quality {quality} must lie between 1 and 10")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    # Atomic, so that an interrupted render keeps the video it was replacing; imageio picks the container
    # from the suffix.
    with atomic_output(path, suffix=os.path.splitext(path)[1]) as tmp:
        writer = imageio.get_writer(tmp, fps=fps, codec="libx264", quality=quality, macro_block_size=2)
        try:
            yield writer
        finally:
            writer.close()
