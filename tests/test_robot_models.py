"""Plant and surrogate MJCF: sizes, named elements, keyframes, finite standing."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from gcmpc.diablo import kinematics as K
from gcmpc.diablo.model import (
    COMMON_SENSORS,
    PLANT_ACTUATORS,
    SURROGATE_ACTUATORS,
    SURROGATE_SENSORS,
    load_plant,
    load_surrogate,
    plant_spec,
    surrogate_spec,
)
from gcmpc.mppi import sensor_slice, sensor_slices

SIDES = ("left", "right")
MODELS = {
    "plant": lambda: load_plant(),
    "surrogate_5ms": lambda: load_surrogate(),
    "surrogate_2.5ms": lambda: load_surrogate(timestep=0.0025),
}
SIZES = {"plant": (17, 16, 6, 2), "surrogate": (13, 12, 6, 0)}


def _kind(name: str) -> str:
    return name.split("_")[0]


@pytest.fixture(params=list(MODELS))
def named_model(request):
    return request.param, MODELS[request.param]()


def test_sizes_and_timestep(named_model):
    name, m = named_model
    assert (m.nq, m.nv, m.nu, m.neq) == SIZES[_kind(name)]
    assert m.opt.timestep == {"plant": 0.001, "surrogate_5ms": 0.005}.get(name, 0.0025)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert sum(m.body_mass) == pytest.approx(19.662, abs=1e-9)


def test_named_elements(named_model):
    name, m = named_model
    sensors = dict(COMMON_SENSORS)
    if _kind(name) == "surrogate":
        sensors.update(SURROGATE_SENSORS)
        joints = [f"{s}_{j}" for s in SIDES for j in ("hip", "leg", "wheel")]
        actuators = SURROGATE_ACTUATORS
    else:
        joints = [
            f"{s}_{j}"
            for s in SIDES
            for j in ("motor0", "motor1", "coupler", "knee", "wheel")
        ]
        actuators = PLANT_ACTUATORS
    sl = sensor_slices(m)
    for s, dim in sensors.items():
        assert sl[s].stop - sl[s].start == dim, s
        assert sensor_slice(m, s) == sl[s]
    for j in joints:
        m.joint(j)
    assert [m.actuator(i).name for i in range(m.nu)] == list(actuators)
    for site in ("base", "left_hip", "right_hip", "left_axle", "right_axle"):
        m.site(site)
    with pytest.raises(ValueError, match="no sensor"):
        sensor_slice(m, "nope")


def test_stand_keyframe_is_the_nominal_stance(named_model):
    name, m = named_model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    mujoco.mj_forward(m, d)
    sl = sensor_slices(m)
    np.testing.assert_allclose(d.sensordata[sl["base_quat"]], [1, 0, 0, 0])
    assert np.all(d.qvel == 0)
    for side in SIDES:
        axle = d.sensordata[sl[f"{side}_axle_pos"]]
        hip = d.site(f"{side}_hip").xpos
        # wheel resting on z = 0 (settled contact penetration below 1 mm)
        assert axle[2] - K.WHEEL_RADIUS == pytest.approx(0.0, abs=1e-3)
        np.testing.assert_allclose(
            axle[[0, 2]] - hip[[0, 2]], [0, -K.NOMINAL_R], atol=1e-9
        )
    if _kind(name) == "plant":
        # loop closed in the keyframe
        for side in SIDES:
            a = d.site(f"{side}_coupler_tip").xpos
            b = d.site(f"{side}_shank_coupler").xpos
            assert np.linalg.norm(a - b) < 1e-9


@pytest.mark.parametrize("kind", ["plant", "surrogate"])
def test_keyframe_ctrl_holds_the_stance(kind):
    """With the base on a vertical slide (it cannot tip) the keyframe ctrl keeps the
    legs at the nominal stance on the ground."""
    spec = plant_spec() if kind == "plant" else surrogate_spec()
    m0 = spec.compile()
    ctrl = m0.key("stand").ctrl.copy()
    base = spec.body("base")
    spec.delete(base.first_joint())
    for key in list(spec.keys):
        spec.delete(key)
    base.add_joint(name="z", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1])
    m = spec.compile()
    d = mujoco.MjData(m)
    q0, q1 = K.ik(*K.NOMINAL_STANCE)
    for side in SIDES:
        if kind == "plant":
            for j, v in (
                ("motor0", q0),
                ("motor1", q1),
                ("coupler", q1 - q0),
                ("knee", q0 - q1),
            ):
                d.qpos[m.joint(f"{side}_{j}").qposadr[0]] = v
        else:
            d.qpos[m.joint(f"{side}_leg").qposadr[0]] = K.NOMINAL_R
    d.ctrl[:] = ctrl
    mujoco.mj_step(m, d, nstep=int(2.0 / m.opt.timestep))
    for side in SIDES:
        if kind == "plant":
            r, th = K.fk(
                d.qpos[m.joint(f"{side}_motor0").qposadr[0]],
                d.qpos[m.joint(f"{side}_motor1").qposadr[0]],
            )
        else:
            r = d.qpos[m.joint(f"{side}_leg").qposadr[0]]
            th = d.qpos[m.joint(f"{side}_hip").qposadr[0]]
        assert r == pytest.approx(K.NOMINAL_R, abs=2e-4)
        assert th == pytest.approx(K.NOMINAL_THETA, abs=2e-4)
    assert np.abs(d.qvel).max() < 1e-3


def test_standing_one_second_stays_finite(named_model):
    """The keyframe ctrl alone: an inverted pendulum, so it may tip, but nothing
    explodes and (plant) the loop stays closed."""
    name, m = named_model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    worst = 0.0
    n = int(round(1.0 / m.opt.timestep))
    for _ in range(n):
        mujoco.mj_step(m, d)
        if _kind(name) == "plant":
            for side in SIDES:
                a = d.site(f"{side}_coupler_tip").xpos
                b = d.site(f"{side}_shank_coupler").xpos
                worst = max(worst, float(np.linalg.norm(a - b)))
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    assert np.all(np.isfinite(d.sensordata))
    assert np.abs(d.qvel).max() < 50.0
    assert worst < 1e-4
    # after 0.1 s it is still upright (the tip-over is slow)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    mujoco.mj_step(m, d, nstep=int(round(0.1 / m.opt.timestep)))
    assert d.qpos[2] == pytest.approx(0.293, abs=0.005)


@pytest.mark.parametrize("bad", [0.0, -0.001, float("nan"), float("inf")])
def test_timestep_validation(bad):
    with pytest.raises(ValueError, match="timestep"):
        load_plant(timestep=bad)
    with pytest.raises(ValueError, match="timestep"):
        load_surrogate(timestep=bad)


def test_only_wheels_collide_in_the_surrogate():
    m = load_surrogate()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    mujoco.mj_forward(m, d)
    wheels = {m.geom("left_wheel").id, m.geom("right_wheel").id}
    ground = m.geom("ground").id
    assert d.ncon == 2
    for c in d.contact[: d.ncon]:
        assert {int(c.geom[0]), int(c.geom[1])} - wheels == {ground}


def _islands(model: mujoco.MjModel, on: bool) -> mujoco.MjModel:
    bit = int(mujoco.mjtDisableBit.mjDSBL_ISLAND)
    model.opt.disableflags = (
        model.opt.disableflags & ~bit if on else model.opt.disableflags | bit
    )
    return model


@pytest.mark.parametrize("field", [False, True])
def test_the_mpcs_copy_rolls_out_as_the_drawn_surrogate_with_islands(field):
    # the MPC's model drops the geoms that only draw the robot and island
    # discovery; neither may change a rollout (on flat ground and on the sloped
    # field's heightfield, where the wheels make and break contact)
    from mujoco import rollout

    from gcmpc.diablo.terrain import SlopedField

    terrain = SlopedField() if field else None
    drawn = _islands(load_surrogate(terrain), on=True)
    mpc = load_surrogate(terrain, visual=False)
    assert mpc.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_ISLAND)
    assert mpc.ngeom == drawn.ngeom - 5  # base and four links
    assert {mpc.geom(w).id for w in ("left_wheel", "right_wheel")}
    rng = np.random.default_rng(3)
    d = mujoco.MjData(drawn)
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    states = np.empty((6, mujoco.mj_stateSize(drawn, full)))
    for k in range(len(states)):
        mujoco.mj_resetDataKeyframe(drawn, d, drawn.key("stand").id)
        d.qpos[:2] = rng.uniform(-1.0, 1.0, 2)
        if field:
            d.qpos[2] += float(
                terrain.height(d.qpos[0], d.qpos[1] + [-0.25, 0.25]).max()
            )
        d.qvel[:] += rng.normal(0.0, 0.3, drawn.nv)
        mujoco.mj_forward(drawn, d)
        mujoco.mj_getState(drawn, d, states[k], full)
    ctrl = drawn.key_ctrl[0] + rng.normal(0.0, 1.0, (len(states), 120, drawn.nu))
    a, sa = rollout.rollout(drawn, mujoco.MjData(drawn), states, ctrl)
    b, sb = rollout.rollout(mpc, mujoco.MjData(mpc), states, ctrl)
    assert np.abs(a[:, -1] - a[:, 0]).max() > 0.1  # the rollouts went somewhere
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(sa, sb)


def test_the_plant_without_island_discovery_steps_as_with_it():
    a, b = load_plant(), _islands(load_plant(), on=True)
    assert a.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_ISLAND)
    da, db = mujoco.MjData(a), mujoco.MjData(b)
    for m, d in ((a, da), (b, db)):
        mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    rng = np.random.default_rng(4)
    for _ in range(50):  # 0.5 s of random servo targets: contacts and the chains
        da.ctrl[:] = db.ctrl[:] = a.key_ctrl[0] + rng.normal(0.0, 0.05, a.nu)
        mujoco.mj_step(a, da, nstep=10)
        mujoco.mj_step(b, db, nstep=10)
    assert da.nefc > 0
    np.testing.assert_array_equal(da.qpos, db.qpos)
    np.testing.assert_array_equal(da.qvel, db.qvel)
