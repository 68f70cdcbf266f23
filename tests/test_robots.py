"""The robot models: counts, gains, default pose, agreement with Pinocchio, MuJoCo-Warp, the MJCF cache."""

from __future__ import annotations

import inspect
import pathlib
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import robots
from robots import allegro, anymal_c, franka, urdf

# (kp, kd, effort) of every actuated joint, restated from the task spec rather than read from the modules.
FRANKA_GAINS = {
    **{f"panda_joint{i}": (80.0, 4.0, 87.0) for i in range(1, 5)},
    **{f"panda_joint{i}": (80.0, 4.0, 12.0) for i in range(5, 8)},
    "panda_finger_joint1": (2000.0, 100.0, 200.0),
    "panda_finger_joint2": (2000.0, 100.0, 200.0),
}
EXPECTED = {
    # name: (hinge/slide joints, actuators, free joint?, gains)
    "franka": (9, 9, False, FRANKA_GAINS),
    "allegro": (16, 16, False, dict.fromkeys(allegro.JOINTS, (3.0, 0.1, 0.5))),
    "anymal_c": (12, 12, True, dict.fromkeys(anymal_c.JOINTS, (40.0, 5.0, 80.0))),
}
MODULES = {"franka": franka, "allegro": allegro, "anymal_c": anymal_c}


@pytest.fixture(autouse=True)
def _cache_dir(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    # One cache for the whole session, away from the user's ~/.cache.
    monkeypatch.setenv(urdf.CACHE_ENV_VAR, str(tmp_path_factory.getbasetemp() / "robot_cache"))


def test_names() -> None:
    assert robots.NAMES == ("franka", "allegro", "anymal_c")


@pytest.mark.parametrize("call", [robots.spec, robots.model, robots.info])
def test_unknown_name(call) -> None:
    with pytest.raises(ValueError) as excinfo:
        call("pandaa")
    assert str(excinfo.value) == "unknown robot 'pandaa'; choose one of: franka, allegro, anymal_c"


@pytest.mark.parametrize("name", robots.NAMES)
def test_joints_actuators_and_gains(name: str) -> None:
    n_joints, n_actuators, floating, gains = EXPECTED[name]
    model = robots.model(name)
    info = robots.info(name)
    hinges = [j for j in range(model.njnt) if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE]
    assert len(hinges) == n_joints
    assert model.nu == n_actuators == len(info.joint_names)
    assert (model.njnt - len(hinges) == 1) == floating == info.floating_base
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    for i, joint in enumerate(info.joint_names):
        kp, kd, effort = gains[joint]
        assert model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
        assert model.joint(model.actuator_trnid[i, 0]).name == joint
        if name == "anymal_c":  # MuJoCo's dcmotor: gainprm = (R, K, ., ., kp, ki, kd, Vmax)
            assert model.actuator_gaintype[i] == mujoco.mjtGain.mjGAIN_DCMOTOR
            assert model.actuator_ctrlspec[i] == mujoco.mjtCtrlInput.mjINPUT_POS
            np.testing.assert_array_equal(model.actuator_gainprm[i, 4:7], [kp, 0, kd])
        else:
            np.testing.assert_array_equal(model.actuator_gainprm[i, :3], [kp, 0, 0])
            np.testing.assert_array_equal(model.actuator_biasprm[i, :3], [0, -kp, -kd])
        assert not model.actuator_ctrllimited[i]
        assert model.actuator_forcelimited[i]
        np.testing.assert_array_equal(model.actuator_forcerange[i], [-effort, effort])
        # The actuator's kd and effort are the joint's only damping and force limit.
        jnt = model.joint(joint)
        assert jnt.limited[0] and not model.jnt_actfrclimited[jnt.id]
        assert model.dof_damping[jnt.dofadr[0]] == 0.0
        assert model.dof_frictionloss[jnt.dofadr[0]] == (0.01 if name == "allegro" else 0.0)
    # Actuated joints are the model's hinge/slide joints, in model order.
    assert [model.joint(j).name for j in hinges] == list(info.joint_names)


@pytest.mark.parametrize("name", robots.NAMES)
def test_info_names_exist(name: str) -> None:
    model = robots.model(name)
    info = robots.info(name)
    assert set(info.default_joint_pos) == set(info.joint_names)
    for body in (info.base_body, *info.frames.values(), *info.thighs):
        model.body(body)
    for foot in info.feet:
        assert model.geom(foot).type == mujoco.mjtGeom.mjGEOM_SPHERE
        model.site(foot)
    for group in info.joint_groups.values():
        assert set(group) <= set(info.joint_names)
    assert info.source_urdf.is_file()
    if info.floating_base:
        assert model.joint(info.free_joint).type == mujoco.mjtJoint.mjJNT_FREE
        assert model.body(info.base_body).id == model.jnt_bodyid[model.joint(info.free_joint).id]


def test_default_poses() -> None:
    q0 = robots.info("franka").default_joint_pos
    assert [q0[f"panda_joint{i}"] for i in range(1, 8)] == [0.0, -0.569, 0.0, -2.810, 0.0, 3.037, 0.741]
    assert q0["panda_finger_joint1"] == q0["panda_finger_joint2"] == 0.04
    q0 = robots.info("allegro").default_joint_pos
    assert {j: v for j, v in q0.items() if v != 0.0} == {"joint_12.0": 0.28}
    assert allegro.ISAAC_LAB_NAMES["joint_12.0"] == "thumb_joint_0"
    q0 = robots.info("anymal_c").default_joint_pos
    assert q0["LF_HAA"] == q0["RH_HAA"] == 0.0
    assert q0["LF_HFE"] == q0["RF_HFE"] == 0.4 and q0["LH_HFE"] == q0["RH_HFE"] == -0.4
    assert q0["LF_KFE"] == q0["RF_KFE"] == -0.8 and q0["LH_KFE"] == q0["RH_KFE"] == 0.8


@pytest.mark.parametrize("name", robots.NAMES)
def test_home_keyframe(name: str) -> None:
    model = robots.model(name)
    info = robots.info(name)
    key = model.key("home")
    for i, joint in enumerate(info.joint_names):
        assert key.qpos[model.joint(joint).qposadr[0]] == info.default_joint_pos[joint]
        assert key.ctrl[i] == info.default_joint_pos[joint]
    if info.floating_base:
        adr = model.joint(info.free_joint).qposadr[0]
        np.testing.assert_array_equal(key.qpos[adr : adr + 7], [0, 0, 0.6, 1, 0, 0, 0])


def test_allegro_hand_has_no_gravity() -> None:
    model = robots.model("allegro")
    np.testing.assert_array_equal(model.body_gravcomp[1:], 1.0)


def test_allegro_palm_up() -> None:
    spec = robots.spec("allegro")
    spec.body("palm_link").quat = allegro.PALM_UP_QUAT
    model = spec.compile()
    data = mujoco.MjData(model)
    tip = model.body("link_7.0_tip").id
    mujoco.mj_forward(model, data)
    straight = data.xpos[tip].copy()
    data.qpos[model.joint("joint_5.0").qposadr[0]] = 0.05  # middle finger closes a little
    mujoco.mj_forward(model, data)
    closing = data.xpos[tip] - straight
    np.testing.assert_allclose(straight / np.linalg.norm(straight), [0, -1, 0], atol=1e-9)
    np.testing.assert_allclose(closing / np.linalg.norm(closing), [0, 0, 1], atol=0.05)


@pytest.mark.parametrize("name", robots.NAMES)
def test_home_is_held(name: str) -> None:
    """A short simulation at the home pose stays finite and settles (each task's timestep)."""
    spec = robots.spec(name)
    if name == "anymal_c":
        spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1])
    model = spec.compile()
    model.opt.timestep = {"franka": 0.01, "allegro": 1 / 120, "anymal_c": 0.005}[name]
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    for _ in range(round(2.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert np.isfinite(data.qpos).all()
    assert np.abs(data.qvel).max() < 0.5
    if name == "anymal_c":
        assert data.qpos[2] > 0.35  # standing (kp 40 lets the knees give ~0.6 rad under 52 kg)


@pytest.mark.parametrize("name", robots.NAMES)
def test_mujoco_warp_put_model(name: str) -> None:
    import mujoco_warp
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    model = robots.model(name)
    with wp.ScopedDevice("cpu"):
        warp_model = mujoco_warp.put_model(model)
    assert warp_model.nu == model.nu


# ANYmal C's DC motor ----------------------------------------------------------------------------------

# Isaac Lab's DCMotorCfg for ANYmal C, restated: kp, kd, saturation, effort, velocity limit.
DC_KP, DC_KD, DC_SATURATION, DC_EFFORT, DC_VELOCITY_LIMIT = 40.0, 5.0, 120.0, 80.0, 7.5


def _isaac_lab_dc_motor(error: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Isaac Lab's DCMotor: the PD torque clipped to its torque-speed envelope (``_clip_effort``)."""
    torque = DC_KP * error - DC_KD * speed
    ratio = speed / DC_VELOCITY_LIMIT
    upper = np.clip(DC_SATURATION * (1 - ratio), 0, DC_EFFORT)
    lower = np.clip(DC_SATURATION * (-1 - ratio), -DC_EFFORT, 0)
    return np.clip(torque, lower, upper)


def _back_emf_dc_motor(error: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """The same envelope without Isaac Lab's clamp at 0: past the no-load speed the bound brakes."""
    torque = DC_KP * error - DC_KD * speed
    ratio = speed / DC_VELOCITY_LIMIT
    bounded = np.clip(torque, DC_SATURATION * (-1 - ratio), DC_SATURATION * (1 - ratio))
    return np.clip(bounded, -DC_EFFORT, DC_EFFORT)


# Joint speeds (rad/s) and position errors (rad) spanning the envelope: inside it, on its sloped edges,
# at the effort cap, and past the velocity limit in both directions.
SPEEDS = np.array([-12.0, -9.0, -7.5, -6.0, -4.0, -1.5, 0.0, 0.7, 2.5, 5.0, 7.0, 7.5, 8.5, 12.0])
ERRORS = np.array([-2.0, -1.0, -0.4, -0.1, 0.0, 0.05, 0.3, 1.0, 2.0])


def _envelope_grid() -> tuple[np.ndarray, np.ndarray]:
    speed, error = np.meshgrid(SPEEDS, ERRORS, indexing="ij")
    return speed.ravel(), error.ravel()


def _anymal_states(model: mujoco.MjModel, speed: np.ndarray, error: np.ndarray) -> tuple:
    """(qpos, qvel, ctrl) rows that put sample k on joint k % 12 of row k // 12, at the home pose."""
    key = model.key("home")
    rows = -(-len(speed) // model.nu)
    pad = rows * model.nu - len(speed)
    speed, error = np.pad(speed, (0, pad)), np.pad(error, (0, pad))
    qpos = np.tile(key.qpos, (rows, 1))
    qvel = np.zeros((rows, model.nv))
    qvel[:, 6:] = speed.reshape(rows, model.nu)
    ctrl = key.ctrl + error.reshape(rows, model.nu)
    return qpos, qvel, ctrl


def test_anymal_dc_motor_follows_the_torque_speed_envelope() -> None:
    """C MuJoCo's dcmotor gives Isaac Lab's DC-motor torque within 7.5 rad/s, and back-EMF braking past it."""
    model = robots.model("anymal_c")
    data = mujoco.MjData(model)
    speed, error = _envelope_grid()
    qpos, qvel, ctrl = _anymal_states(model, speed, error)
    forces = []
    for q, v, u in zip(qpos, qvel, ctrl, strict=True):
        data.qpos, data.qvel, data.ctrl = q, v, u
        mujoco.mj_forward(model, data)
        forces.append(data.actuator_force.copy())
    force = np.concatenate(forces)[: len(speed)]
    within = np.abs(speed) <= DC_VELOCITY_LIMIT
    np.testing.assert_allclose(force[within], _isaac_lab_dc_motor(error, speed)[within], rtol=0, atol=1e-9)
    np.testing.assert_allclose(force, _back_emf_dc_motor(error, speed), rtol=0, atol=1e-9)
    # The documented difference: past 7.5 rad/s, pushing along the motion brakes instead of giving 0.
    differs = ~np.isclose(force, _isaac_lab_dc_motor(error, speed))
    assert differs.any() and (np.abs(speed[differs]) > DC_VELOCITY_LIMIT).all()
    # The samples reach every regime: free PD, the sloped edges, the effort cap.
    torque = DC_KP * error - DC_KD * speed
    assert np.isclose(force, torque).any() and (np.abs(force) == DC_EFFORT).any()
    assert (~np.isclose(force, torque) & (np.abs(force) < DC_EFFORT)).any()


def test_anymal_dc_motor_damping_is_implicit() -> None:
    """``implicitfast`` gets the exact velocity slope: -kd inside, -120/7.5 on the sloped edge, 0 capped."""
    model = robots.model("anymal_c")
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    cases = {0: (0.5, 0.05, -DC_KD), 1: (5.0, 2.0, -DC_SATURATION / DC_VELOCITY_LIMIT), 2: (0.0, 3.0, 0.0)}
    for joint, (speed, error, _) in cases.items():
        data.qvel[6 + joint] = speed
        data.ctrl[joint] += error
    mujoco.mj_step(model, data)  # fills qDeriv at the state before the step
    rowadr, colind = model.D_rowadr, model.D_colind
    for joint, (_, _, slope) in cases.items():
        dof = 6 + joint
        row = colind[rowadr[dof] : rowadr[dof] + model.D_rownnz[dof]]
        diagonal = data.qDeriv[rowadr[dof] + np.flatnonzero(row == dof)[0]]
        assert diagonal == pytest.approx(slope), f"joint {joint}"


def test_anymal_dc_motor_in_mujoco_warp() -> None:
    """MuJoCo-Warp's forward gives the C model's DC-motor torques (one world per row of samples)."""
    import mujoco_warp
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    spec = robots.spec("anymal_c")
    robots.disable_collisions(spec)  # actuation only: no contact kernels to compile
    model = spec.compile()
    speed, error = _envelope_grid()
    qpos, qvel, ctrl = _anymal_states(model, speed, error)
    with wp.ScopedDevice("cpu"):
        warp_model = mujoco_warp.put_model(model)
        warp_data = mujoco_warp.make_data(model, nworld=len(qpos))
        warp_data.qpos.assign(qpos.astype(np.float32))
        warp_data.qvel.assign(qvel.astype(np.float32))
        warp_data.ctrl.assign(ctrl.astype(np.float32))
        mujoco_warp.forward(warp_model, warp_data)
        force = warp_data.actuator_force.numpy().ravel()[: len(speed)]
    # float32 on the device: tau -> V = R/K tau + K w -> K/R (V - K w) rounds by ~2e-6 N·m.
    np.testing.assert_allclose(force, _back_emf_dc_motor(error, speed), rtol=0, atol=1e-4)


def _pinocchio_model(info: robots.RobotInfo) -> pin.Model:
    if info.floating_base:
        return pin.buildModelFromUrdf(str(info.source_urdf), pin.JointModelFreeFlyer())
    return pin.buildModelFromUrdf(str(info.source_urdf))


@pytest.mark.parametrize("name", robots.NAMES)
def test_kinematics_and_mass_match_pinocchio(name: str) -> None:
    """Every body or site named after a URDF link sits where Pinocchio puts that link, for random poses."""
    model = robots.model(name)
    info = robots.info(name)
    pin_model = _pinocchio_model(info)
    pin_data = pin_model.createData()

    links = {f.name for f in pin_model.frames if f.type == pin.FrameType.BODY}
    bodies = [b for b in range(1, model.nbody) if model.body(b).name in links]
    sites = [s for s in range(model.nsite) if model.site(s).name in links]
    # Franka and Allegro keep every link as a body; ANYmal keeps the moving ones and marks the feet.
    assert len(bodies) == {"franka": 13, "allegro": 21, "anymal_c": 13}[name]
    assert len(sites) == len(info.feet)

    # computeTotalMass leaves out the links welded to the world (Franka's panda_link0, Allegro's palm),
    # which Pinocchio keeps in inertias[0].
    moving = [b for b in range(model.nbody) if model.body_weldid[b] != 0]
    np.testing.assert_allclose(sum(model.body_mass[moving]), pin.computeTotalMass(pin_model), rtol=1e-6)
    np.testing.assert_allclose(sum(model.body_mass), sum(i.mass for i in pin_model.inertias), rtol=1e-6)

    rng = np.random.default_rng(0)
    data = mujoco.MjData(model)
    for _ in range(20):
        q = pin.neutral(pin_model)
        for joint in info.joint_names:
            jnt = model.joint(joint)
            value = rng.uniform(*model.jnt_range[jnt.id])
            data.qpos[jnt.qposadr[0]] = value
            q[pin_model.joints[pin_model.getJointId(joint)].idx_q] = value
        if info.floating_base:
            pos = rng.uniform(-1, 1, 3)
            quat_wxyz = rng.normal(size=4)
            quat_wxyz /= np.linalg.norm(quat_wxyz)
            adr = model.joint(info.free_joint).qposadr[0]
            data.qpos[adr : adr + 7] = (*pos, *quat_wxyz)
            q[:7] = (*pos, *quat_wxyz[1:], quat_wxyz[0])  # Pinocchio: x, y, z, qx, qy, qz, qw
        mujoco.mj_kinematics(model, data)
        pin.framesForwardKinematics(pin_model, pin_data, q)

        def placement(link: str) -> pin.SE3:
            return pin_data.oMf[pin_model.getFrameId(link, pin.FrameType.BODY)]

        for b in bodies:
            expected = placement(model.body(b).name)
            np.testing.assert_allclose(data.xpos[b], expected.translation, atol=1e-6)
            np.testing.assert_allclose(data.xmat[b].reshape(3, 3), expected.rotation, atol=1e-6)
        for s in sites:
            expected = placement(model.site(s).name)
            np.testing.assert_allclose(data.site_xpos[s], expected.translation, atol=1e-6)
            np.testing.assert_allclose(data.site_xmat[s].reshape(3, 3), expected.rotation, atol=1e-6)


def test_masses() -> None:
    masses = {name: sum(robots.model(name).body_mass) for name in robots.NAMES}
    assert masses["anymal_c"] == pytest.approx(52.13, abs=0.01)  # not 81.5: no mass from collision geoms
    assert masses["franka"] == pytest.approx(17.45, abs=0.01)
    assert masses["allegro"] == pytest.approx(0.955, abs=0.001)


# The MJCF cache ---------------------------------------------------------------------------------------


def _arrays(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    return {
        name: value
        for name in dir(model)
        if not name.startswith("_") and isinstance(value := getattr(model, name), np.ndarray)
    }


@pytest.mark.parametrize("name", robots.NAMES)
def test_cached_model_is_the_built_model(name: str) -> None:
    built = MODULES[name].build().compile()
    robots.spec(name)  # make sure the next call reads the cache
    cached = robots.model(name)
    built_arrays, cached_arrays = _arrays(built), _arrays(cached)
    assert built_arrays.keys() == cached_arrays.keys()
    for field, value in built_arrays.items():
        np.testing.assert_allclose(cached_arrays[field], value, rtol=0, atol=1e-12, err_msg=field)


def test_cache_hit_and_rebuild(tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(urdf.CACHE_ENV_VAR, str(tmp_path))
    builds: list[str] = []
    real_build = franka.build

    def counting_build() -> mujoco.MjSpec:
        builds.append("franka")
        return real_build()

    monkeypatch.setattr(franka, "build", counting_build)

    first = robots.model("franka")
    assert len(builds) == 1
    assert [p.name for p in tmp_path.iterdir()] == [f"franka-{urdf.cache_key(_sources('franka'))}.xml"]
    second = robots.model("franka")
    assert len(builds) == 1  # read from the cache
    np.testing.assert_array_equal(first.body_pos, second.body_pos)

    real_key = urdf.cache_key
    monkeypatch.setattr(urdf, "cache_key", lambda sources: real_key(sources) + "-changed")
    robots.model("franka")
    assert len(builds) == 2  # a new key rebuilds
    assert len(list(tmp_path.glob("franka-*.xml"))) == 2
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_cache_key_follows_sources(tmp_path: pathlib.Path) -> None:
    source = tmp_path / "robot.urdf"
    source.write_text("<robot/>")
    key = urdf.cache_key([source])
    assert urdf.cache_key([source]) == key
    source.write_text("<robot name='changed'/>")
    assert urdf.cache_key([source]) != key


def test_spec_is_fresh_and_editable() -> None:
    spec = robots.spec("franka")
    body = spec.worldbody.add_body(name="cube", pos=[0.5, 0, 0.05])
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.024] * 3)
    model = spec.compile()
    # The cube gets its mass from its geom (density 1000) although the robot's inertials are explicit.
    assert model.body("cube").mass[0] == pytest.approx(1000 * 0.048**3)
    assert model.nkey == 1  # the home keyframe stretches over the new free joint
    assert "cube" not in [b.name for b in robots.spec("franka").bodies]


def test_disable_collisions() -> None:
    spec = robots.spec("franka")
    urdf.disable_collisions(spec, ["panda_leftfinger"])
    model = spec.compile()
    finger = model.body("panda_leftfinger").id
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == finger]
    assert len(geoms) == 4
    assert all(model.geom_contype[g] == model.geom_conaffinity[g] == 0 for g in geoms)
    assert model.geom_contype[model.geom("panda_hand").id] == 1
    robots.disable_collisions(spec)
    assert not spec.compile().geom_contype.any()


def _sources(name: str) -> tuple[pathlib.Path, ...]:
    # The files robots.spec keys its cache on, found the same way.
    return (pathlib.Path(inspect.getfile(MODULES[name])), robots.info(name).source_urdf)


def test_staged_robot_data_builds_every_robot(
    tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # What a GPU machine gets instead of example-robot-data: the staged folders, read through the override.
    copies = robots.stage_robot_data(tmp_path / "staged")
    expected = {"panda_description", "allegro_hand_description", "anymal_c_simple_description"}
    assert {copy.name for copy in copies} == expected
    monkeypatch.setenv("ASAP_ROBOTICS_ROBOT_DATA", str(tmp_path / "staged"))
    urdf.robot_data_dir.cache_clear()
    try:
        assert urdf.robot_data_dir() == (tmp_path / "staged").resolve()
        for name, module in MODULES.items():
            assert module.info().source_urdf.is_relative_to(tmp_path), name
            meshes = [
                m.get("filename", "")
                for m in ET.fromstring(urdf.urdf_text(module.info().source_urdf)).iter("mesh")
            ]
            assert meshes and all(pathlib.Path(m).is_relative_to(tmp_path) for m in meshes), name
            assert all(pathlib.Path(m).is_file() for m in meshes), name
            staged = module.build().compile()  # reads every mesh from the staged copy
            assert staged.nmeshvert == robots.model(name).nmeshvert, name
        with pytest.raises(ValueError, match="own robots folder"):
            robots.stage_robot_data(tmp_path / "staged")  # now the source itself: nothing is deleted
        assert all(copy.is_dir() for copy in copies)
    finally:
        urdf.robot_data_dir.cache_clear()
