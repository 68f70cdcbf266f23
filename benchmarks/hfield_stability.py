"""Does a heightfield keep ANYmal stable? ``python benchmarks/hfield_stability.py``.

ANYmal C under random joint targets (default pose + N(0, 0.5²) rad, 200 env steps of 4 × 5 ms, 16
worlds) stands on a flat heightfield, and the script counts the world-steps in which some joint or the base
moves faster than 30 rad/s or m/s, a blow-up in the making (C MuJoCo on the rough-terrain scene stays below
30 everywhere). Cases: MuJoCo-Warp on flat heightfields whose prisms are short or tall (the prisms of a
heightfield reach from its base to each vertex: a flat patch at 0 in a field whose range spans 2.3 m has
prisms as tall as a flat one of elevation 2.3 at the top), on a plane, and C MuJoCo on the task's terrain.

Measured on the Warp CPU device (MuJoCo-Warp 4.0.0): the plane and 0.1 m prisms stay below 30 rad/s;
1.2 m prisms gave 4 world-steps of 3200 above it (up to 33 rad/s), 1.6 m 12 (up to 43); the rough
terrain's single heightfield itself, 43 (up to 97), where C MuJoCo on the same scene gave none (27 at
most). This is what broke ANYmal's first GPU trainings (~100 worlds reset per iteration for a blown-up
state, episode returns down to −2800 from the joint-acceleration penalty of the near-blow-ups).

The terrain now has one heightfield per tile, each spanning only its tile's heights (0.75 m at most) over
a 0.1 m base, pits on a flat floor inside a frame of boxes, and a border of boxes. The training env itself
under random actions (64 worlds × 300 env steps, Warp CPU device): non-finite states 9 → 0, world-steps
above 30 rad/s 283 → 3, fastest joint 833 → 44 rad/s (``tests/test_anymal.py`` keeps a smaller version).
"""

from __future__ import annotations

import argparse

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

import robots
from asap_robotics import sim  # noqa: F401 (initializes Warp without the no-GPU warning)

wp.config.log_level = wp.LOG_WARNING


def scene(kind: str, elevation: float = 0.1, level: float = 0.0) -> mujoco.MjModel:
    """ANYmal on a plane, or on a flat 8 × 8 m heightfield of ``elevation``, surface at ``level`` (0-1)."""
    spec = robots.spec("anymal_c")
    if kind == "plane":
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[20, 20, 0.1])
    else:
        cells = 81
        spec.add_hfield(
            name="h", nrow=cells, ncol=cells, size=[4.0, 4.0, elevation, 0.5], userdata=[level] * cells**2
        )
        spec.worldbody.add_geom(
            type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="h", pos=[0.0, 0.0, -elevation * level]
        )
    model = spec.compile()
    model.opt.timestep = 0.005
    model.opt.iterations, model.opt.ls_iterations = 10, 20
    return model


def warp_blowups(model: mujoco.MjModel, worlds: int = 16, steps: int = 200) -> tuple[int, float]:
    """(world-steps faster than 30, the fastest |q̇|) of MuJoCo-Warp under random targets."""
    m = mjw.put_model(model)
    m.opt.warn_overflow = 0
    d = mjw.make_data(model, nworld=worlds, nconmax=64, njmax=256)
    start = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, start, 0)
    qpos = np.tile(start.qpos, (worlds, 1))
    qpos[:, 1] = (np.arange(worlds) - worlds / 2) * 0.4
    wp.to_torch(d.qpos).copy_(torch.tensor(qpos))
    q0 = start.ctrl.copy()
    rng = np.random.default_rng(0)
    ctrl, qvel = wp.to_torch(d.ctrl), wp.to_torch(d.qvel)
    fast, fastest = 0, 0.0
    for _ in range(steps):
        ctrl.copy_(torch.tensor(q0 + 0.5 * rng.normal(size=(worlds, q0.size)), dtype=torch.float32))
        for _ in range(4):
            mjw.step(m, d)
        speed = qvel.abs().max(-1).values
        fast += int((speed > 30).sum())
        fastest = max(fastest, float(speed.max()))
    return fast, fastest


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    ).parse_args(argv)
    cases = {
        "plane": scene("plane"),
        "heightfield, prisms 0.1 m": scene("hfield", 0.1, 1.0),
        "heightfield, prisms 1.2 m": scene("hfield", 1.2, 1.0),
        "heightfield, prisms 1.6 m (the rough grid's border)": scene("hfield", 2.3, 0.68),
    }
    for name, model in cases.items():
        fast, fastest = warp_blowups(model)
        print(f"MuJoCo-Warp, {name}: {fast} of 3200 world-steps above 30 (fastest {fastest:.1f})", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
