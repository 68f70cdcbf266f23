"""N MuJoCo worlds stepped together by MuJoCo-Warp, seen from torch without copies.

The simulation owns the Warp model and data. Every state array a task reads or writes is exposed as a
torch tensor that *is* the Warp array (``wp.to_torch`` shares the memory), so terms written in torch run
unchanged on the Warp CPU device and on CUDA. The physics substeps of one env step, the reset of a subset
of worlds and the kinematics refresh are each recorded once as a graph (a CUDA graph on the GPU, Warp's
recorded launch list on the CPU) and replayed, which removes the per-kernel launch cost.

Model fields a task randomizes per world (friction, masses, gains, ...) are the only ones given a
leading world dimension (``put_model(batch_sizes=...)``); every other field stays shared by all worlds.
"""

from __future__ import annotations

import gc
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING

import mujoco
import mujoco_warp as mjw
import torch
import warp as wp
from mujoco_warp import DisableBit

from asap_robotics.cli import first_line
from asap_robotics.heightfield_collision import PRISM_BUFFER_OVERFLOW, HeightfieldCollision

if TYPE_CHECKING:
    from asap_robotics.terrain.collision_window import WindowLayout
    from asap_robotics.terrain.window_refill import WindowRefill

# Kernel loads and compilations are logged at INFO; keep training output readable.
wp.config.log_level = wp.LOG_WARNING


def _init_warp() -> None:
    """Initialize Warp; on machines without a GPU, without its "no CUDA driver" warning on stderr.

    CPU-only is a supported set-up here, and the warning (printed by Warp's native code, so only a
    redirect of the file descriptor silences it) would precede every one-line error message.
    """
    if torch.cuda.is_available():
        wp.init()
        return
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(devnull)
        os.close(saved)


_init_warp()


OverflowType = mjw.OverflowType

BUFFER_OVERFLOWS: dict[str, tuple[int, str]] = {
    # kind -> (MuJoCo-Warp's overflow bits, what to enlarge)
    "contacts": (int(OverflowType.BROADPHASE | OverflowType.NARROWPHASE), "SimConfig.nconmax"),
    "constraint rows": (int(OverflowType.NEFC | OverflowType.NJMAX_NNZ), "SimConfig.njmax"),
    "convex-collision contacts": (int(OverflowType.CCD), "SimConfig.nconmax"),
    # Not a buffer: EPA gave up on a degenerate penetration (its horizon holds MJ_MAX_EPAHORIZON edges)
    # and that contact was dropped; no setting of ours enlarges it.
    "EPA horizon": (int(OverflowType.EPA_HORIZON), "nothing: MuJoCo-Warp's MJ_MAX_EPAHORIZON"),
    "height-field prisms": (int(OverflowType.HFIELD), "the height field's cell size"),
    "height-field prism buffer": (PRISM_BUFFER_OVERFLOW, "SimConfig.hfield_prisms_per_world"),
    "contact-sensor matches": (int(OverflowType.CONTACT_MATCH), "the contact sensors' match limit"),
}
"""Buffers whose overflow drops contacts or constraints. MuJoCo-Warp marks an overflow in a per-world
bitmask and goes on without what did not fit; the solver's iteration limits (also in that mask) are not
overflows and are not counted."""

OVERFLOW_LOG_KEYS = tuple(
    "Sim/overflows/" + kind.lower().replace(" ", "_").replace("-", "_") for kind in BUFFER_OVERFLOWS
)
"""Each kind's per-iteration log key (world-steps in which it overflowed), so that a run's metrics say which
buffer to enlarge. (Runs trained before the split logged their sum as ``Sim/contact_overflows``.)"""


CPU_TORCH_THREADS = 1
"""torch's threads on the CPU path when ``OMP_NUM_THREADS`` does not say. The networks are small and
Warp's CPU device steps on one core; on the 2-core machine, with another job on the other core, reach
trained at 0.65 s an iteration with one thread and 1.87 s with torch's default of two."""


def use_cpu_threads(device: str) -> None:
    """On the CPU, run torch on :data:`CPU_TORCH_THREADS` threads unless ``OMP_NUM_THREADS`` is set."""
    if device == "cpu" and "OMP_NUM_THREADS" not in os.environ:
        torch.set_num_threads(CPU_TORCH_THREADS)


def resolve_device(device: str) -> str:
    """Map ``"auto"`` / ``"cpu"`` / ``"cuda"`` / ``"cuda:N"`` to a concrete torch device string.

    Raises a one-line ``ValueError`` that names the bad value and the choices.
    """
    num_gpus = torch.cuda.device_count()
    choices = ["auto", "cpu"] + (["cuda"] + [f"cuda:{i}" for i in range(num_gpus)] if num_gpus else [])
    if device == "auto":
        return "cuda:0" if num_gpus else "cpu"
    if device == "cpu":
        return "cpu"
    if device == "cuda" and num_gpus:
        return "cuda:0"
    if device in choices:
        return device
    raise ValueError(f"device {device!r} is not available here; choose one of: {', '.join(choices)}")


@contextmanager
def _collisions_moved(model: mujoco.MjModel, layout: WindowLayout | None) -> Iterator[None]:
    """Inside the block, the collision window's slots collide as the terrain did, and the terrain geoms they
    stand for do not (C MuJoCo's model, outside the block, has it the other way round)."""
    if layout is None:
        yield
        return
    terrain, slots = list(layout.windowed), list(layout.slots)
    saved = {name: getattr(model, name).copy() for name in ("geom_contype", "geom_conaffinity")}
    for name, values in saved.items():
        getattr(model, name)[slots] = values[terrain[0]]
        getattr(model, name)[terrain] = 0
    try:
        yield
    finally:
        for name, values in saved.items():
            getattr(model, name)[:] = values


@contextmanager
def _no_gc() -> Iterator[None]:
    # A Warp object finalized by the garbage collector during a capture would record its free into the
    # graph and corrupt later replays.
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


class Simulation:
    """A batch of ``num_worlds`` copies of one MuJoCo model on one device."""

    def __init__(
        self,
        model: mujoco.MjModel,
        num_worlds: int,
        device: str,
        *,
        substeps: int,
        nconmax: int,
        njmax: int,
        randomized_fields: Sequence[str] = (),
        collision_window: WindowRefill | None = None,
        hfield_collision: HeightfieldCollision | None = None,
    ) -> None:
        """Upload ``model`` for ``num_worlds`` worlds and record the step, reset and kinematics graphs.

        Args:
            model: The compiled scene (robot, objects, floor), with ``opt.timestep`` already set.
            num_worlds: Number of parallel worlds.
            device: A torch device string, ``"cpu"`` or ``"cuda:N"`` (see :func:`resolve_device`).
            substeps: Physics steps per :meth:`step` call (the env's decimation).
            nconmax: Contacts allocated per world (keep it tight: oversizing slows every step).
            njmax: Constraint rows allocated per world (joint limits, contacts, friction).
            randomized_fields: ``mjw.Model`` field names that get one value per world.
            collision_window: Slots that let each world collide only with the terrain near its robot
                (:mod:`asap_robotics.terrain.collision_window`), filled before every physics step. The
                MuJoCo-Warp model then has the terrain geoms the slots stand for non-colliding; ``model``
                itself (C MuJoCo's: the renderer's) keeps them.
            hfield_collision: Takes the geom-heightfield pairs from MuJoCo-Warp's collision pass and
                collides them with a thread per prism (:mod:`asap_robotics.heightfield_collision`).
        """
        self.mj_model = model
        self._names = name_tables(model)
        self.num_worlds = num_worlds
        self.device = torch.device(device)
        self.substeps = substeps
        self.randomized_fields = tuple(dict.fromkeys(randomized_fields))
        self.wp_device = wp.get_device(
            "cpu" if self.device.type == "cpu" else f"cuda:{self.device.index or 0}"
        )
        unknown = [f for f in self.randomized_fields if not hasattr(model, f)]
        if unknown:
            raise ValueError(f"cannot randomize unknown model fields {unknown}")

        self.collision_window = collision_window
        batched = list(self.randomized_fields)
        if collision_window is not None:
            from asap_robotics.terrain.window_refill import BATCHED_FIELDS

            batched += [f for f in BATCHED_FIELDS if f not in batched]
        with wp.ScopedDevice(self.wp_device):
            try:
                with _collisions_moved(model, collision_window.layout if collision_window else None):
                    self.wp_model = mjw.put_model(model, batch_sizes=dict.fromkeys(batched, num_worlds))
                self.wp_data = mjw.make_data(model, nworld=num_worlds, nconmax=nconmax, njmax=njmax)
            except (RuntimeError, MemoryError) as error:
                if isinstance(error, RuntimeError) and "Failed to allocate" not in str(error):
                    raise
                raise ValueError(
                    f"{num_worlds} worlds do not fit the memory of {self.wp_device} ({first_line(error)}); "
                    "lower --num-envs"
                ) from None
            if collision_window is not None:
                collision_window.bind(self.wp_model, self.wp_data)
            if hfield_collision is not None:
                hfield_collision.bind(self.wp_model, self.wp_data)
            self.hfield_collision = hfield_collision
            # The device would print a line per overflowing world and substep; the env counts the
            # overflows instead and reports them once per training iteration.
            self.wp_model.opt.warn_overflow = 0
            self._reset_mask_wp = wp.zeros(num_worlds, dtype=bool)

        view = wp.to_torch
        d = self.wp_data
        self.reset_mask = view(self._reset_mask_wp)
        # Generalized state and controls.
        self.qpos = view(d.qpos)
        self.qvel = view(d.qvel)
        self.qacc = view(d.qacc)
        self.ctrl = view(d.ctrl)
        self.qfrc_applied = view(d.qfrc_applied)
        self.actuator_force = view(d.actuator_force)
        # Cartesian frames, valid after the last kinematics pass.
        self.xpos = view(d.xpos)
        self.xquat = view(d.xquat)
        self.site_xpos = view(d.site_xpos)
        self.xfrc_applied = view(d.xfrc_applied)
        self.cfrc_ext = view(d.cfrc_ext)
        self.sensordata = view(d.sensordata)
        self.time = view(d.time)
        self.overflow = view(d.overflow)
        """Per-world bitmask of MuJoCo-Warp's overflows (:data:`BUFFER_OVERFLOWS`), sticky until cleared."""

        # Per-world model fields, and the values the compiled model had, for randomization relative to them.
        self.model_fields = {f: view(getattr(self.wp_model, f)) for f in self.randomized_fields}
        self.default_model_fields = {f: t.clone() for f, t in self.model_fields.items()}

        self._graphs: dict[str, wp.Graph] = {}
        self._inside_torch_capture = False
        self._capture_stream: torch.cuda.Stream | None = None
        self._external_captures: list[wp.Graph] = []
        self._capture()

    # Graph capture -----------------------------------------------------------------------------------

    def _step_once(self) -> None:
        self.physics_steps()
        # mj_step leaves the frames at the state before its last integration: bring them up to date so
        # that rewards and observations see the poses of the new state.
        mjw.kinematics(self.wp_model, self.wp_data)

    def physics_steps(self) -> None:
        """The ``substeps`` physics steps of one env step (Warp launches, no graph), sensors on the last only.

        What an env reads of ``sensordata`` is the last physics step's (MuJoCo computes sensors in
        ``mj_step`` from the state before it integrates, and the next step overwrites them), and sensors
        feed nothing back into the dynamics: the steps before it compute theirs for nobody. Skipping them
        leaves every state and the last step's ``sensordata`` as they were, to the bit, and saves ANYmal's
        nine contact sensors (a match buffer filled and sorted per world and sensor) three times in four.
        """
        opt = self.wp_model.opt
        flags = opt.disableflags
        opt.disableflags = flags | int(DisableBit.SENSOR)
        try:
            for _ in range(self.substeps - 1):
                self.physics_step()
        finally:
            opt.disableflags = flags
        self.physics_step()

    def physics_step(self) -> None:
        """One MuJoCo-Warp physics step (Warp launches, no graph), the collision window filled first."""
        if self.collision_window is not None:
            self.collision_window.fill()
        mjw.step(self.wp_model, self.wp_data)

    def _reset_once(self) -> None:
        mjw.reset_data(self.wp_model, self.wp_data, reset=self._reset_mask_wp)

    def _kinematics_once(self) -> None:
        mjw.kinematics(self.wp_model, self.wp_data)

    def _capture(self) -> None:
        """Record each operation as a graph; the first run also JIT-compiles (or cache-loads) its kernels."""
        ops = {"step": self._step_once, "reset": self._reset_once, "kinematics": self._kinematics_once}
        can_capture = self.wp_device.is_cpu or wp.is_mempool_enabled(self.wp_device)
        with wp.ScopedDevice(self.wp_device):
            # Running every op once first loads the kernel modules outside of the capture.
            saved = (self.qpos.clone(), self.qvel.clone(), self.time.clone())
            for op in ops.values():
                op()
            if can_capture:
                with _no_gc():
                    for name, op in ops.items():
                        with wp.ScopedCapture() as capture:
                            op()
                        self._graphs[name] = capture.graph
            self.qpos.copy_(saved[0])
            self.qvel.copy_(saved[1])
            self.time.copy_(saved[2])
        self._ops = ops

    def _run(self, name: str) -> None:
        if self._inside_torch_capture:
            # The kernels themselves are recorded into the torch graph being captured (see below).
            self._ops[name]()
            return
        with wp.ScopedDevice(self.wp_device):
            graph = self._graphs.get(name)
            if graph is not None:
                wp.capture_launch(graph)
            else:
                self._ops[name]()

    @contextmanager
    def torch_graph_capture(self, graph: torch.cuda.CUDAGraph) -> Iterator[None]:
        """Record the torch and Warp work issued inside the block into one ``torch.cuda.CUDAGraph``.

        The pattern of Warp's own torch-interop test: a dedicated torch stream that Warp also launches on,
        entered as Warp's current stream *before* torch begins capturing (so that joining Warp's previous
        stream happens outside the capture: on an H100, joining it inside invalidated the capture, CUDA
        error 905), then a Warp capture registered as external, so that Warp's own allocations during
        the step (MuJoCo-Warp's scratch arrays) become part of the graph.
        """
        if self._capture_stream is None:
            self._capture_stream = torch.cuda.Stream(device=self.device)
        torch_stream = self._capture_stream
        warp_stream = wp.stream_from_torch(torch_stream)
        with (
            wp.ScopedDevice(self.wp_device),
            wp.ScopedStream(warp_stream),
            _no_gc(),
            torch.cuda.graph(graph, stream=torch_stream),
        ):
            wp.capture_begin(stream=warp_stream, force_module_load=False, external=True)
            self._inside_torch_capture = True
            try:
                yield
            finally:
                self._inside_torch_capture = False
                # Warp's record of the capture owns what Warp allocated in it: it lives as long as the graph.
                self._external_captures.append(wp.capture_end(stream=warp_stream))

    # Public operations -------------------------------------------------------------------------------

    @torch.compiler.disable  # Warp launches: opaque to torch.compile, which compiles around them
    def step(self) -> None:
        """Advance every world by ``substeps`` physics steps and refresh the Cartesian frames."""
        self._run("step")

    @torch.compiler.disable  # Warp launches: opaque to torch.compile, which compiles around them
    def reset(self, mask: torch.Tensor) -> None:
        """Return the worlds where ``mask`` is true to the model's defaults (qpos0, zero velocity, ctrl 0)."""
        self.reset_mask.copy_(mask)
        self._run("reset")

    @torch.compiler.disable  # Warp launches: opaque to torch.compile, which compiles around them
    def kinematics(self) -> None:
        """Recompute the Cartesian frames (body and site poses) from the current ``qpos``."""
        self._run("kinematics")

    @torch.compiler.disable  # Warp launches: opaque to torch.compile, which compiles around them
    def launch(self, work: Callable[[], None]) -> None:
        """Run Warp launches that are not one of the recorded operations (a sensor's ray cast) on the
        simulation's device, and, inside :meth:`torch_graph_capture`, into the graph being recorded."""
        if self._inside_torch_capture:
            work()
            return
        with wp.ScopedDevice(self.wp_device):
            work()

    def recompute_constants(self) -> None:
        """Refresh the model constants derived from masses and inertias after they were randomized."""
        with wp.ScopedDevice(self.wp_device):
            mjw.set_const(self.wp_model, self.wp_data)
            if self.collision_window is not None:
                self.collision_window.read_sources()

    # Name lookup -------------------------------------------------------------------------------------

    # Plain dict lookups: terms may look names up inside the compiled step, and torch.compile traces a dict
    # of constants where it would break its graph at MuJoCo's C function.

    def body_id(self, name: str) -> int:
        return _lookup(self._names, "body", name)

    def geom_id(self, name: str) -> int:
        return _lookup(self._names, "geom", name)

    def site_id(self, name: str) -> int:
        return _lookup(self._names, "site", name)

    def joint_id(self, name: str) -> int:
        return _lookup(self._names, "joint", name)

    def actuator_id(self, name: str) -> int:
        return _lookup(self._names, "actuator", name)


_NAMED = {
    "body": (mujoco.mjtObj.mjOBJ_BODY, "nbody"),
    "geom": (mujoco.mjtObj.mjOBJ_GEOM, "ngeom"),
    "site": (mujoco.mjtObj.mjOBJ_SITE, "nsite"),
    "joint": (mujoco.mjtObj.mjOBJ_JOINT, "njnt"),
    "actuator": (mujoco.mjtObj.mjOBJ_ACTUATOR, "nu"),
}


def name_tables(model: mujoco.MjModel) -> dict[str, dict[str, int]]:
    """Name -> index of every named body, geom, site, joint and actuator of ``model``."""
    tables: dict[str, dict[str, int]] = {}
    for kind, (obj, count) in _NAMED.items():
        names = (mujoco.mj_id2name(model, obj, i) for i in range(getattr(model, count)))
        tables[kind] = {name: i for i, name in enumerate(names) if name}
    return tables


def _lookup(tables: dict[str, dict[str, int]], kind: str, name: str) -> int:
    index = tables[kind].get(name)
    if index is None:
        raise ValueError(f"the model has no {kind} named {name!r}")
    return index
