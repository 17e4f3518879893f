"""Leg kinematics: analytic FK/dFK/IK against MuJoCo's own closed chain."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from gcmpc.diablo import kinematics as K
from gcmpc.diablo.model import load_surrogate, plant_spec
from gcmpc.mppi import sensor_slices

#: FK against MuJoCo's solved chain (m)
FK_TOL = 1e-4
#: analytic round trip
IK_TOL = 1e-9
#: connect-anchor distance through random leg commands (m)
LOOP_TOL = 1e-4
SIDES = ("left", "right")


def _welded_plant(z: float = 1.0) -> mujoco.MjModel:
    """The plant with its base fixed in the world (no free joint, no keyframe)."""
    spec = plant_spec()
    base = spec.body("base")
    spec.delete(base.first_joint())
    for key in list(spec.keys):
        spec.delete(key)
    base.pos = [0.0, 0.0, z]
    return spec.compile()


def _set_leg(m, d, side, q0, q1, coupler, knee):
    d.qpos[m.joint(f"{side}_motor0").qposadr[0]] = q0
    d.qpos[m.joint(f"{side}_motor1").qposadr[0]] = q1
    d.qpos[m.joint(f"{side}_coupler").qposadr[0]] = coupler
    d.qpos[m.joint(f"{side}_knee").qposadr[0]] = knee


def _loop_residual(m, d, side) -> np.ndarray:
    a = d.site(f"{side}_coupler_tip").xpos
    b = d.site(f"{side}_shank_coupler").xpos
    return a - b


def _solve_loop(m, d, side, guess) -> None:
    """Gauss-Newton on the passive joints (coupler, knee) until the connect anchors
    meet: MuJoCo's own closure of the chain for given motor angles."""
    dofs = [m.joint(f"{side}_coupler").dofadr[0], m.joint(f"{side}_knee").dofadr[0]]
    adrs = [m.joint(f"{side}_coupler").qposadr[0], m.joint(f"{side}_knee").qposadr[0]]
    d.qpos[adrs] = guess
    ja, jb = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    sa, sb = m.site(f"{side}_coupler_tip").id, m.site(f"{side}_shank_coupler").id
    for _ in range(50):
        mujoco.mj_kinematics(m, d)
        res = _loop_residual(m, d, side)
        if np.linalg.norm(res) < 1e-13:
            break
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, ja, None, sa)
        mujoco.mj_jacSite(m, d, jb, None, sb)
        J = (ja - jb)[:, dofs]
        step, *_ = np.linalg.lstsq(J, -res, rcond=None)
        d.qpos[adrs] += step


def test_fk_matches_mujoco_closed_chain():
    rng = np.random.default_rng(0)
    m = _welded_plant()
    d = mujoco.MjData(m)
    n = 500
    # motor angles inside their ranges, knee bent (q1 - q0 in (0.2, 2.9))
    dd = rng.uniform(0.2, 2.9, n)
    th = rng.uniform(-0.6, 0.6, n)
    q0, q1 = th - dd / 2, th + dd / 2
    ok = (q0 > K.MOTOR0_RANGE[0]) & (q1 < K.MOTOR1_RANGE[1]) & (q1 > K.MOTOR1_RANGE[0])
    q0, q1 = q0[ok], q1[ok]
    assert q0.size >= 500 * 0.9
    r, theta = K.fk(q0, q1)
    worst = 0.0
    for i in range(q0.size):
        side = SIDES[i % 2]
        guess = np.array([q1[i] - q0[i], q0[i] - q1[i]]) + rng.normal(0, 0.05, 2)
        _set_leg(m, d, side, q0[i], q1[i], *guess)
        _solve_loop(m, d, side, guess)
        mujoco.mj_kinematics(m, d)
        assert np.linalg.norm(_loop_residual(m, d, side)) < 1e-10
        rel = d.site(f"{side}_axle").xpos - d.site(f"{side}_hip").xpos
        expect = r[i] * np.array([-np.sin(theta[i]), 0.0, -np.cos(theta[i])])
        assert rel[1] == pytest.approx(0.07 if side == "left" else -0.07, abs=1e-12)
        worst = max(worst, abs(rel[0] - expect[0]), abs(rel[2] - expect[2]))
    assert worst < FK_TOL


def test_ik_inverts_fk():
    rng = np.random.default_rng(1)
    r = rng.uniform(K.R_MIN, K.R_MAX, 2000)
    th = rng.uniform(-K.THETA_MAX, K.THETA_MAX, 2000)
    q0, q1 = K.ik(r, th)
    # inside the box both motors are inside their joint ranges
    assert np.all((q0 >= K.MOTOR0_RANGE[0]) & (q0 <= K.MOTOR0_RANGE[1]))
    assert np.all((q1 >= K.MOTOR1_RANGE[0]) & (q1 <= K.MOTOR1_RANGE[1]))
    r2, th2 = K.fk(q0, q1)
    np.testing.assert_allclose(r2, r, atol=IK_TOL)
    np.testing.assert_allclose(th2, th, atol=IK_TOL)
    q0b, q1b = K.ik(r2, th2)
    np.testing.assert_allclose(q0b, q0, atol=IK_TOL)
    np.testing.assert_allclose(q1b, q1, atol=IK_TOL)


def test_ik_clamps_and_rejects_nonfinite():
    q0, q1 = K.ik(np.array([0.01, 0.5]), np.array([-3.0, 3.0]))
    r, th = K.fk(q0, q1)
    np.testing.assert_allclose(r, [K.R_MIN, K.R_MAX], atol=1e-12)
    np.testing.assert_allclose(th, [-K.THETA_MAX, K.THETA_MAX], atol=1e-12)
    with pytest.raises(ValueError, match="NaN or inf"):
        K.ik(np.array([0.2, np.nan]), 0.0)
    with pytest.raises(ValueError, match="NaN or inf"):
        K.fk(np.inf, 0.0)


def test_nominal_stance():
    q0, q1 = K.ik(*K.NOMINAL_STANCE)
    assert q0 == pytest.approx(-0.7751933733, abs=1e-9)
    assert q1 == pytest.approx(0.7751933733, abs=1e-9)


def test_dfk_matches_finite_differences():
    rng = np.random.default_rng(2)
    n = 1000
    r = rng.uniform(K.R_MIN, K.R_MAX, n)
    th = rng.uniform(-K.THETA_MAX, K.THETA_MAX, n)
    q0, q1 = K.ik(r, th)
    dq0, dq1 = rng.normal(0, 3, n), rng.normal(0, 3, n)
    h = 1e-6
    rp, tp = K.fk(q0 + h * dq0, q1 + h * dq1)
    rm, tm = K.fk(q0 - h * dq0, q1 - h * dq1)
    dr, dth = K.dfk(q0, q1, dq0, dq1)
    np.testing.assert_allclose(dr, (rp - rm) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(dth, (tp - tm) / (2 * h), atol=1e-7)


def test_ctrl_conversions_round_trip():
    rng = np.random.default_rng(3)
    u = np.column_stack(
        [
            rng.normal(0, 4, 50),
            rng.normal(0, 4, 50),
            rng.uniform(K.R_MIN, K.R_MAX, 50),
            rng.uniform(-K.THETA_MAX, K.THETA_MAX, 50),
            rng.uniform(K.R_MIN, K.R_MAX, 50),
            rng.uniform(-K.THETA_MAX, K.THETA_MAX, 50),
        ]
    )
    up = K.surrogate_to_plant_ctrl(u)
    np.testing.assert_array_equal(up[:, :2], u[:, :2])
    np.testing.assert_allclose(K.surrogate_ctrl_from_plant(up), u, atol=IK_TOL)
    with pytest.raises(ValueError, match="6 entries"):
        K.surrogate_to_plant_ctrl(np.zeros(5))


def test_loop_stays_closed_under_random_leg_commands():
    """5 s of random leg targets (new every 0.25 s, ramped over 0.1 s) and wheel
    speeds, base welded in the air: the connect anchors stay together."""
    rng = np.random.default_rng(4)
    m = _welded_plant()
    d = mujoco.MjData(m)
    q0, q1 = K.ik(*K.NOMINAL_STANCE)
    for side in SIDES:
        _set_leg(m, d, side, q0, q1, q1 - q0, q0 - q1)
    mujoco.mj_forward(m, d)
    prev = K.nominal_surrogate_ctrl()
    hold, ramp = 250, 100
    worst = 0.0
    for _ in range(20):
        u = np.array(
            [
                rng.uniform(-20, 20),
                rng.uniform(-20, 20),
                rng.uniform(K.R_MIN, K.R_MAX),
                rng.uniform(-K.THETA_MAX, K.THETA_MAX),
                rng.uniform(K.R_MIN, K.R_MAX),
                rng.uniform(-K.THETA_MAX, K.THETA_MAX),
            ]
        )
        for i in range(hold):
            a = min(1.0, (i + 1) / ramp)
            d.ctrl[:] = K.surrogate_to_plant_ctrl(prev + a * (u - prev))
            mujoco.mj_step(m, d)
            for side in SIDES:
                worst = max(worst, float(np.linalg.norm(_loop_residual(m, d, side))))
        prev = u
    assert np.all(np.isfinite(d.qpos))
    assert worst < LOOP_TOL


def _random_plant_state(m, d, rng):
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    d.qpos[0:3] = rng.normal(0, 0.5, 3) + [0, 0, 0.3]
    quat = rng.normal(0, 1, 4)
    d.qpos[3:7] = quat / np.linalg.norm(quat)
    d.qvel[0:6] = rng.normal(0, 1, 6)
    for side in SIDES:
        r = rng.uniform(K.R_MIN, K.R_MAX)
        th = rng.uniform(-K.THETA_MAX, K.THETA_MAX)
        q0, q1 = K.ik(r, th)
        dq0, dq1 = rng.normal(0, 2, 2)
        _set_leg(m, d, side, q0, q1, q1 - q0, q0 - q1)
        for j, v in (
            ("motor0", dq0),
            ("motor1", dq1),
            ("coupler", dq1 - dq0),
            ("knee", dq0 - dq1),
        ):
            d.qvel[m.joint(f"{side}_{j}").dofadr[0]] = v
        d.qpos[m.joint(f"{side}_wheel").qposadr[0]] = rng.uniform(-10, 10)
        d.qvel[m.joint(f"{side}_wheel").dofadr[0]] = rng.normal(0, 10)
    d.time = 1.25
    mujoco.mj_forward(m, d)


def _wheel_rel_base(m, d, side) -> tuple[np.ndarray, np.ndarray]:
    """Wheel orientation relative to the base and its angular velocity (world)."""
    b = m.body("base").id
    w = m.body(f"{side}_wheel").id
    rb, rw = d.xmat[b].reshape(3, 3), d.xmat[w].reshape(3, 3)
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, w, vel, 0)
    velb = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, b, velb, 0)
    return rb.T @ rw, vel[:3] - velb[:3]


@pytest.mark.parametrize("dt", [0.005, 0.0025])
def test_plant_to_surrogate_agrees(dt):
    rng = np.random.default_rng(5)
    pm = _plant()
    sm = load_surrogate(timestep=dt)
    pd, sd = mujoco.MjData(pm), mujoco.MjData(sm)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    ps, ss = sensor_slices(pm), sensor_slices(sm)
    for _ in range(20):
        _random_plant_state(pm, pd, rng)
        state = K.plant_to_surrogate(pm, pd, sm)
        assert state.shape == (mujoco.mj_stateSize(sm, spec),)
        mujoco.mj_setState(sm, sd, state, spec)
        mujoco.mj_forward(sm, sd)
        assert sd.time == pd.time
        for name in (
            "base_pos",
            "base_quat",
            "base_linvel",
            "base_gyro",
            "left_axle_pos",
            "right_axle_pos",
            "left_axle_linvel",
            "right_axle_linvel",
        ):
            np.testing.assert_allclose(
                sd.sensordata[ss[name]], pd.sensordata[ps[name]], atol=1e-9
            )
        for side in SIDES:
            got = [
                sd.sensordata[ss[f"{side}_{q}"]][0]
                for q in ("r", "theta", "r_vel", "theta_vel")
            ]
            m0, m1 = pm.joint(f"{side}_motor0"), pm.joint(f"{side}_motor1")
            q0, q1 = pd.qpos[m0.qposadr[0]], pd.qpos[m1.qposadr[0]]
            dq0, dq1 = pd.qvel[m0.dofadr[0]], pd.qvel[m1.dofadr[0]]
            want = [*K.fk(q0, q1), *K.dfk(q0, q1, dq0, dq1)]
            np.testing.assert_allclose(got, want, atol=1e-12)
            # the wheel's rotation and spin relative to the base agree
            rp, wp = _wheel_rel_base(pm, pd, side)
            rs, ws = _wheel_rel_base(sm, sd, side)
            np.testing.assert_allclose(rs, rp, atol=1e-9)
            np.testing.assert_allclose(ws, wp, atol=1e-9)
        # into a caller's buffer: the same state, no new array
        buf = np.full_like(state, np.nan)
        assert K.plant_to_surrogate(pm, pd, sm, out=buf) is buf
        np.testing.assert_array_equal(buf, state)


def test_plant_to_surrogate_rejects_a_diverged_plant():
    pm, sm = _plant(), load_surrogate()
    pd = mujoco.MjData(pm)
    mujoco.mj_resetDataKeyframe(pm, pd, 0)
    pd.qvel[pm.joint("right_motor1").dofadr[0]] = np.nan
    with pytest.raises(ValueError, match="plant_to_surrogate: input contains NaN"):
        K.plant_to_surrogate(pm, pd, sm)


def _plant() -> mujoco.MjModel:
    return plant_spec().compile()
