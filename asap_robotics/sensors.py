"""Sensors: state the env derives from the simulation once per step, for terms to read.

A sensor is declared in the env config (``EnvConfig.sensors``, name -> config) and built with the env.
The step updates every sensor once, in the sensor's phase:

- ``"after_physics"``: right after the physics substeps, before terminations and rewards (contacts and
  their timers, which rewards and terminations read);
- ``"before_observations"``: after the resets and the kinematics pass, on the poses the observations
  see (the height scan, which only observations read: a new episode sees the terrain under its own
  start pose, and the rays are cast once per step, not twice).

``reset(mask)`` runs when the worlds in ``mask`` start a new episode. State is updated in place (the
step may be replayed from a recorded CUDA graph).

- :class:`ContactSensor`: MuJoCo contact sensors (``mjSENS_CONTACT``, net force of a geom's or body's
  contacts) on named geoms/bodies, with Isaac Lab's air and contact times;
- :class:`HeightScan`: a yaw-aligned grid of downward rays cast by MuJoCo-Warp onto the geoms of one
  geom group (the terrain), through a BVH.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp
from mujoco_warp._src.types import vec6  # the ray casts' geom-group mask (not re-exported)

from asap_robotics import rotations as rot

if TYPE_CHECKING:
    from asap_robotics.env_view import EnvView

Phase = Literal["after_physics", "before_observations"]


@dataclass
class SensorConfig:
    """Base of sensor configs; subclasses name the class they build in ``build``."""

    def build(self, env: EnvView, name: str) -> Sensor:
        raise NotImplementedError


class Sensor:
    """Base of sensors: ``update`` once per step in the sensor's ``phase``, ``reset`` with the episodes."""

    phase: Phase = "after_physics"

    def update(self, dt: float) -> None:
        raise NotImplementedError

    def reset(self, mask: torch.Tensor) -> None:
        """Forget the state of the worlds where ``mask`` is true."""


# Contacts ---------------------------------------------------------------------------------------------

CONTACT_DATA_FOUND_FORCE = 1 | 2
"""``mjSENS_CONTACT`` data bits: ``found`` (number of matched contacts) and ``force``."""
CONTACT_REDUCE_NETFORCE = 3
"""``mjSENS_CONTACT`` reduction: the net force of all matched contacts (one slot)."""


def add_contact_sensor(spec: mujoco.MjSpec, name: str, target: str, kind: Literal["geom", "body"]) -> None:
    """Add a MuJoCo contact sensor to ``spec``: the net force of every contact of the geom or body ``target``
    (with anything), as ``found`` (count) and ``force`` (3)."""
    objtype = mujoco.mjtObj.mjOBJ_GEOM if kind == "geom" else mujoco.mjtObj.mjOBJ_BODY
    spec.add_sensor(
        name=name,
        type=mujoco.mjtSensor.mjSENS_CONTACT,
        objtype=objtype,
        objname=target,
        intprm=[CONTACT_DATA_FOUND_FORCE, CONTACT_REDUCE_NETFORCE, 1],
    )


@dataclass
class ContactSensorConfig(SensorConfig):
    """Contact forces of named geoms or bodies, each read from a MuJoCo contact sensor the scene declares
    (:func:`add_contact_sensor`), with the time each has been in and out of contact."""

    sensors: tuple[str, ...] = ()
    """Names of the scene's contact sensors, one per tracked geom/body, in the order terms index them."""
    force_threshold: float = 1.0
    """A net force above this (N) counts as contact (Isaac Lab's ``force_threshold``)."""
    track_air_time: bool = False
    """Keep Isaac Lab's ``current_air_time``, ``last_air_time`` and contact times."""

    def build(self, env: EnvView, name: str) -> ContactSensor:
        return ContactSensor(self, env)


class ContactSensor(Sensor):
    """``force`` (num_envs, n, 3) net contact force and ``in_contact`` (num_envs, n) per tracked item.

    With ``track_air_time``: ``current_air_time`` / ``current_contact_time`` (s since the last change),
    ``last_air_time`` / ``last_contact_time`` (the length of the phase that just ended), and
    ``first_contact`` (touched down in the last step): what Isaac Lab's feet-air-time reward reads.
    The times advance by the env step: contact is sampled once per env step, after its physics.
    """

    phase: Phase = "after_physics"

    def __init__(self, cfg: ContactSensorConfig, env: EnvView) -> None:
        self.cfg = cfg
        self.env = env
        m = env.sim.mj_model
        columns = []
        for sensor in cfg.sensors:
            sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, sensor)
            if sid < 0 or m.sensor_type[sid] != mujoco.mjtSensor.mjSENS_CONTACT:
                raise ValueError(f"the scene has no contact sensor named {sensor!r}")
            adr = int(m.sensor_adr[sid])
            columns.append([adr + 1, adr + 2, adr + 3])  # after "found"
        self._force_columns = torch.tensor(columns, dtype=torch.long, device=env.device)
        n, count = env.num_envs, len(cfg.sensors)
        zeros = torch.zeros(n, count, device=env.device)
        self.force = torch.zeros(n, count, 3, device=env.device)
        self.in_contact = torch.zeros(n, count, dtype=torch.bool, device=env.device)
        self.current_air_time = zeros.clone()
        self.current_contact_time = zeros.clone()
        self.last_air_time = zeros.clone()
        self.last_contact_time = zeros.clone()
        self.first_contact = torch.zeros_like(self.in_contact)

    def update(self, dt: float) -> None:
        self.force.copy_(self.env.sim.sensordata[:, self._force_columns])
        contact = self.force.norm(dim=-1) > self.cfg.force_threshold
        if self.cfg.track_air_time:
            touched_down = contact & ~self.in_contact
            lifted_off = ~contact & self.in_contact
            # The phase that just ended is recorded before its timer restarts.
            self.last_air_time.copy_(
                torch.where(touched_down, self.current_air_time + dt, self.last_air_time)
            )
            self.last_contact_time.copy_(
                torch.where(lifted_off, self.current_contact_time + dt, self.last_contact_time)
            )
            self.current_air_time.copy_(torch.where(contact, 0.0, self.current_air_time + dt))
            self.current_contact_time.copy_(torch.where(contact, self.current_contact_time + dt, 0.0))
            self.first_contact.copy_(touched_down)
        self.in_contact.copy_(contact)

    def reset(self, mask: torch.Tensor) -> None:
        m = mask.unsqueeze(-1)
        for buffer in (
            self.current_air_time,
            self.current_contact_time,
            self.last_air_time,
            self.last_contact_time,
        ):
            buffer.masked_fill_(m, 0.0)
        self.first_contact.masked_fill_(m, False)
        self.in_contact.masked_fill_(m, False)
        self.force.masked_fill_(m.unsqueeze(-1), 0.0)


# Height scan ------------------------------------------------------------------------------------------


@dataclass
class HeightScanConfig(SensorConfig):
    """Isaac Lab's height scanner: a grid of rays cast straight down from above a body, the grid turned with
    the body's yaw only, hitting only the geoms of one geom group."""

    entity: str = "robot"
    """The entity whose root body carries the scanner."""
    size: tuple[float, float] = (1.6, 1.0)
    """Grid extent along the body's x and y (m)."""
    resolution: float = 0.1
    """Grid spacing (m): (1.6 / 0.1 + 1) × (1.0 / 0.1 + 1) = 187 rays."""
    start_height: float = 20.0
    """Rays start this far above the body (Isaac Lab's offset), far above any terrain."""
    geom_group: int = 2
    """The geom group rays can hit (the terrain's)."""
    jitter: float = 1e-3
    """The grid is shifted by this (m) along x and y: a vertical ray that starts exactly on a box's face can
    pass by it in MuJoCo-Warp's BVH traversal."""
    miss_depth: float = 100.0
    """A ray that hits nothing reads as a hit this far below its start."""

    def build(self, env: EnvView, name: str) -> HeightScan:
        return HeightScan(self, env)


class HeightScan(Sensor):
    """``hit_z`` (num_envs, num_rays): world height of each ray's hit; ``pos_w`` the scanned body's position.

    Rays go through a MuJoCo-Warp render context holding a BVH over the terrain's geom group (built and
    fitted once: the terrain is static), which makes them ~4× cheaper than testing every geom.
    """

    phase: Phase = "before_observations"

    def __init__(self, cfg: HeightScanConfig, env: EnvView) -> None:
        self.cfg = cfg
        self.env = env
        self.entity = env.entities[cfg.entity]
        sim = env.sim
        nx = round(cfg.size[0] / cfg.resolution) + 1
        ny = round(cfg.size[1] / cfg.resolution) + 1
        xs = torch.linspace(-cfg.size[0] / 2, cfg.size[0] / 2, nx) + cfg.jitter
        ys = torch.linspace(-cfg.size[1] / 2, cfg.size[1] / 2, ny) + cfg.jitter
        grid_x, grid_y = torch.meshgrid(xs, ys, indexing="xy")  # x varies fastest, as Isaac Lab's grid
        self.num_rays = nx * ny
        self._grid = torch.stack(
            (grid_x.reshape(-1), grid_y.reshape(-1), torch.full((self.num_rays,), cfg.start_height)), dim=-1
        ).to(env.device)
        n = env.num_envs
        with wp.ScopedDevice(sim.wp_device):
            self._points = wp.zeros((n, self.num_rays), dtype=wp.vec3)
            self._directions = wp.zeros((n, self.num_rays), dtype=wp.vec3)
            self._distance = wp.zeros((n, self.num_rays), dtype=float)
            self._geom = wp.zeros((n, self.num_rays), dtype=int)
            self._normal = wp.zeros((n, self.num_rays), dtype=wp.vec3)
            self._body_exclude = wp.full(self.num_rays, -1, dtype=int)
            self._context = mjw.create_render_context(
                sim.mj_model,
                nworld=n,
                render_rgb=False,
                render_depth=False,
                enabled_geom_groups=[cfg.geom_group],
            )
            mjw.refit_bvh(sim.wp_model, sim.wp_data, self._context)
        self.points = wp.to_torch(self._points)
        self.distance = wp.to_torch(self._distance)
        wp.to_torch(self._directions)[..., 2] = -1.0
        groups = [0] * 6
        groups[cfg.geom_group] = 1
        self._groups = vec6(*groups)
        self.hit_z = torch.zeros(n, self.num_rays, device=env.device)
        self.pos_w = torch.zeros(n, 3, device=env.device)

    def update(self, dt: float) -> None:
        base = self.entity.root_pos_w
        yaw = rot.yaw_quat(self.entity.root_quat_w).unsqueeze(1).expand(-1, self.num_rays, -1)
        starts = base.unsqueeze(1) + rot.quat_apply(yaw, self._grid.expand(base.shape[0], -1, -1))
        self.points.copy_(starts)
        self._cast()
        missed = self.distance < 0.0
        depth = torch.where(missed, self.cfg.miss_depth, self.distance)
        self.hit_z.copy_(starts[..., 2] - depth)
        self.pos_w.copy_(base)

    def _cast(self) -> None:
        sim = self.env.sim
        sim.launch(
            lambda: mjw.rays(
                sim.wp_model,
                sim.wp_data,
                self._points,
                self._directions,
                self._groups,
                True,  # the terrain is static: keep static geoms
                self._body_exclude,
                self._distance,
                self._geom,
                self._normal,
                self._context,
            )
        )

    @property
    def grid_points_b(self) -> np.ndarray:
        """(num_rays, 2) the grid's x, y in the body's yaw frame (jitter included)."""
        return self._grid[:, :2].cpu().numpy()
