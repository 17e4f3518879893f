"""MPPI on toy systems with known answers (inline MJCF), plus input validation."""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np
import pytest
from mujoco import rollout as mj_rollout

import gcmpc.mppi
from gcmpc.mppi import (
    BUDGET_MODES,
    DIABLO_SIGMA,
    MARGIN_STEP,
    MPPI,
    MPPIConfig,
    RolloutBatch,
    budget_batch_ends,
    held_controls,
    noise_cost,
    sensor_slice,
    state_layout,
)

FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS
# Batched trajectory costs against a per-sample Python loop of mj_step: the same
# arithmetic in a different order, so only rounding differs.
COST_RTOL = 1e-9

# A frictionless unit mass on a slider, force-controlled, |u| <= 1.
DOUBLE_INTEGRATOR = """
<mujoco>
  <option timestep="0.01" gravity="0 0 0"/>
  <worldbody>
    <body name="cart">
      <joint name="x" type="slide" axis="1 0 0"/>
      <geom type="sphere" size="0.1" mass="1"/>
    </body>
  </worldbody>
  <actuator><motor joint="x" ctrllimited="true" ctrlrange="-1 1"/></actuator>
  <sensor><jointpos name="pos" joint="x"/><jointvel name="vel" joint="x"/></sensor>
</mujoco>
"""

# A pendulum hanging at angle 0 (upright at pi), torque-controlled.
PENDULUM = """
<mujoco>
  <option timestep="0.01"/>
  <worldbody>
    <body name="pole">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.05"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.03" mass="0.5"/>
      <site name="tip" pos="0 0 -0.5"/>
    </body>
  </worldbody>
  <actuator><motor joint="hinge" ctrllimited="true" ctrlrange="-1 1"/></actuator>
  <sensor>
    <jointpos name="angle" joint="hinge"/>
    <jointvel name="angvel" joint="hinge"/>
    <framepos name="tip" objtype="site" objname="tip"/>
  </sensor>
</mujoco>
"""

# A sphere resting on a floor and pushed along x: contacts and friction.
SLIDING_BALL = """
<mujoco>
  <option timestep="0.005"/>
  <worldbody>
    <geom type="plane" size="5 5 0.1"/>
    <body name="ball" pos="0 0 0.1">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <geom type="sphere" size="0.1" mass="1"/>
    </body>
  </worldbody>
  <actuator><motor joint="x" gear="5"/></actuator>
  <sensor><jointpos name="pos" joint="x"/></sensor>
</mujoco>
"""


def _state(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    x = np.empty(mujoco.mj_stateSize(model, FULL))
    mujoco.mj_getState(model, data, x, FULL)
    return x


def _position_cost(model: mujoco.MjModel, target: float, r: float):
    lay = state_layout(model)

    def cost(batch: RolloutBatch) -> np.ndarray:
        x = batch.states[:, :-1, lay["qpos"].start]
        return (x - target) ** 2 + r * batch.controls[..., 0] ** 2

    return cost


def _pendulum_cost(model: mujoco.MjModel):
    angle = sensor_slice(model, "angle").start
    angvel = sensor_slice(model, "angvel").start

    def cost(batch: RolloutBatch) -> np.ndarray:
        th = batch.sensordata[:, :-1, angle]
        dth = batch.sensordata[:, :-1, angvel]
        return 1.0 + np.cos(th) + 0.01 * dth**2 + 0.01 * batch.controls[..., 0] ** 2

    def terminal(batch: RolloutBatch) -> np.ndarray:
        return 5.0 * (1.0 + np.cos(batch.sensordata[:, -1, angle]))

    return cost, terminal


def _closed_loop(model, mppi, data, cycles, goals=None):
    """Apply MPPI's control to the model itself; returns controls, infos, qpos."""
    us, infos, qpos = [], [], []
    for _ in range(cycles):
        u, info = mppi.step(_state(model, data), goals)
        data.ctrl[:] = u
        mujoco.mj_step(model, data, nstep=mppi.hold)
        us.append(u)
        infos.append(info)
        qpos.append(data.qpos.copy())
    return np.array(us), infos, np.array(qpos)


# ----------------------------------------------------------------- known answers
def test_cost_falls_on_double_integrator():
    m = mujoco.MjModel.from_xml_string(DOUBLE_INTEGRATOR)
    d = mujoco.MjData(m)
    cfg = MPPIConfig(
        num_samples=32,
        horizon=30,
        control_period=0.05,
        noise_sigma=0.5,
        temperature=0.05,
        gamma=1.0,
        seed=3,
        nthread=1,
    )
    with MPPI(m, _position_cost(m, 1.0, 0.01), config=cfg) as mppi:
        _, infos, qpos = _closed_loop(m, mppi, d, 60)
    costs = np.array([i.cost for i in infos])
    assert costs[-1] < 0.05 * costs[0]
    assert np.mean(costs[-10:]) < np.mean(costs[:10])
    assert abs(qpos[-1, 0] - 1.0) < 0.05
    for info in infos:
        assert info.weights.shape == (32,) and info.sample_costs.shape == (32,)
        assert math.isclose(info.weights.sum(), 1.0, rel_tol=1e-12)
        assert 1.0 <= info.ess <= 32.0 + 1e-9
        assert info.compute_time >= info.rollout_time > 0.0
        assert np.isclose(info.cost, info.weights @ info.sample_costs)


def test_step_seconds_counts_the_pools_rounds_and_the_steps():
    m = mujoco.MjModel.from_xml_string(DOUBLE_INTEGRATOR)
    cfg = MPPIConfig(
        num_samples=6, horizon=4, control_period=0.05, noise_sigma=0.5, nthread=2
    )
    with MPPI(m, _position_cost(m, 1.0, 0.01), config=cfg) as mppi:
        steps = mppi.nstep
        assert steps == 4 * mppi.hold + 1
        # 5 rows on 2 threads take 3 rounds, 6 rows 3, 1 row 1
        got = mppi.step_seconds(np.array([0.3, 0.3, 0.1]), np.array([5, 6, 1]))
        np.testing.assert_allclose(got, [0.1 / steps, 0.1 / steps, 0.1 / steps])
        assert float(mppi.step_seconds(0.2, 2)) == 0.2 / steps


def test_bounds_hold():
    m = mujoco.MjModel.from_xml_string(DOUBLE_INTEGRATOR)
    d = mujoco.MjData(m)
    cfg = MPPIConfig(
        num_samples=16,
        horizon=10,
        control_period=0.02,
        noise_sigma=4.0,
        temperature=0.005,
        u_min=(-0.3,),
        u_max=(0.5,),
        seed=0,
        nthread=1,
    )
    with MPPI(m, _position_cost(m, 5.0, 0.0), config=cfg) as mppi:
        assert mppi.u_min.tolist() == [-0.3] and mppi.u_max.tolist() == [0.5]
        for _ in range(20):
            u, info = mppi.step(_state(m, d))
            b = mppi.batch
            assert (b.controls >= -0.3).all() and (b.controls <= 0.5).all()
            np.testing.assert_array_equal(b.noise, b.controls - b.nominal)
            assert (info.plan >= -0.3).all() and (info.plan <= 0.5).all()
            assert -0.3 <= u[0] <= 0.5
            d.ctrl[:] = u
            mujoco.mj_step(m, d, nstep=mppi.hold)
        # The target is far ahead: the plan saturates at the upper bound.
        assert u[0] > 0.45
    # Without explicit bounds they come from actuator_ctrlrange.
    with MPPI(
        m,
        _position_cost(m, 0.0, 0.0),
        config=MPPIConfig(
            num_samples=2, horizon=2, control_period=0.01, noise_sigma=1.0, nthread=0
        ),
    ) as mppi:
        assert mppi.u_min.tolist() == [-1.0] and mppi.u_max.tolist() == [1.0]


@pytest.mark.parametrize("xml", [PENDULUM, SLIDING_BALL], ids=["pendulum", "contact"])
def test_same_seed_same_controls_bit_for_bit(xml):
    m = mujoco.MjModel.from_xml_string(xml)

    def run(seed):
        d = mujoco.MjData(m)
        d.qpos[0] = 0.3
        cfg = MPPIConfig(
            num_samples=24,
            horizon=15,
            control_period=0.02,
            noise_sigma=0.5,
            seed=seed,
            nthread=2,
            chunk_size=1,
        )
        with MPPI(m, _position_cost(m, 1.0, 0.01), config=cfg) as mppi:
            us, infos, _ = _closed_loop(m, mppi, d, 15)
        return us, np.array([i.sample_costs for i in infos])

    u1, s1 = run(7)
    u2, s2 = run(7)
    u3, _ = run(8)
    np.testing.assert_array_equal(u1, u2)
    np.testing.assert_array_equal(s1, s2)
    assert not np.array_equal(u1, u3)


def test_reset_reseeds_and_restores_nominal():
    m = mujoco.MjModel.from_xml_string(PENDULUM)
    cost, _ = _pendulum_cost(m)
    cfg = MPPIConfig(
        num_samples=8, horizon=5, control_period=0.01, noise_sigma=0.2, nthread=0
    )
    with MPPI(m, cost, config=cfg) as mppi:
        x = _state(m, mujoco.MjData(m))
        u1, _ = mppi.step(x)
        mppi.reset(seed=0)
        np.testing.assert_array_equal(mppi.U, np.zeros((5, 1)))
        u2, _ = mppi.step(x)
        np.testing.assert_array_equal(u1, u2)
        mppi.reset(np.full((5, 1), 0.25))
        np.testing.assert_array_equal(mppi.U, np.full((5, 1), 0.25))


def test_short_horizon_needs_terminal_cost():
    """A 0.25 s horizon is myopic for reaching x = 1 with |u| <= 1: without a
    terminal cost the cart does not settle at the target in 4 s; with the LQR
    cost-to-go of the same running cost as terminal cost it does."""
    m = mujoco.MjModel.from_xml_string(DOUBLE_INTEGRATOR)
    lay = state_layout(m)
    dt, r, target = 0.05, 0.1, 1.0
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[dt**2 / 2], [dt]])
    Q = np.diag([1.0, 0.0])
    P = Q.copy()
    for _ in range(2000):  # discrete Riccati iteration at the knot period
        P = (
            Q
            + A.T @ P @ A
            - A.T @ P @ B @ np.linalg.solve(r + B.T @ P @ B, B.T @ P @ A)
        )

    def lqr_value(batch: RolloutBatch) -> np.ndarray:
        xH = batch.states[:, -1]
        e = np.stack([xH[:, lay["qpos"].start] - target, xH[:, lay["qvel"].start]], -1)
        return np.einsum("ki,ij,kj->k", e, P, e)

    def run(terminal):
        d = mujoco.MjData(m)
        cfg = MPPIConfig(
            num_samples=64,
            horizon=5,
            control_period=dt,
            noise_sigma=0.5,
            temperature=0.05,
            gamma=1.0,
            seed=0,
            nthread=1,
        )
        with MPPI(
            m, _position_cost(m, target, r), config=cfg, terminal_cost=terminal
        ) as mppi:
            _, _, qpos = _closed_loop(m, mppi, d, 80)
        return qpos[:, 0]

    without = run(None)
    with_value = run(lqr_value)
    assert np.abs(without[-20:] - target).max() > 0.15
    assert np.abs(with_value[-20:] - target).max() < 0.05
    assert with_value.max() < target + 0.1


# ------------------------------------------------------------ fast against slow
def test_batched_cost_equals_per_sample_loop():
    m = mujoco.MjModel.from_xml_string(PENDULUM)
    cost, terminal = _pendulum_cost(m)
    cfg = MPPIConfig(
        num_samples=6,
        horizon=7,
        control_period=0.03,
        noise_sigma=0.3,
        gamma=0.9,
        seed=5,
        nthread=2,
    )
    d0 = mujoco.MjData(m)
    d0.qpos[0], d0.qvel[0] = 0.4, -1.0
    x0 = _state(m, d0)
    goals = np.linspace(0.0, 1.0, cfg.horizon + 1)[:, None]
    with MPPI(m, cost, config=cfg, terminal_cost=terminal) as mppi:
        mppi.reset(np.linspace(-0.5, 0.5, 7)[:, None])
        _, info = mppi.step(x0, goals)
        b = mppi.batch
        controls = b.controls.copy()
        states = b.states.copy()
        sens = b.sensordata.copy()
        hold = mppi.hold
        np.testing.assert_array_equal(b.goals, goals)
    assert hold == 3

    d = mujoco.MjData(m)
    for k in range(cfg.num_samples):
        mujoco.mj_setState(m, d, x0, FULL)
        ref_states, ref_sens = [], []
        for t in range(cfg.horizon + 1):
            mujoco.mj_forward(m, d)
            ref_states.append(_state(m, d))
            ref_sens.append(d.sensordata.copy())
            if t < cfg.horizon:
                d.ctrl[:] = controls[k, t]
                for _ in range(hold):
                    mujoco.mj_step(m, d)
        one = RolloutBatch(
            states=np.array(ref_states)[None],
            sensordata=np.array(ref_sens)[None],
            controls=controls[k : k + 1],
            noise=np.zeros((1, cfg.horizon, 1)),
            nominal=np.zeros((cfg.horizon, 1)),
            goals=goals,
        )
        c = cost(one)[0]
        S = sum(cfg.gamma**t * c[t] for t in range(cfg.horizon))
        S += cfg.gamma**cfg.horizon * terminal(one)[0]
        assert math.isclose(info.sample_costs[k], S, rel_tol=COST_RTOL)
        np.testing.assert_allclose(states[k], np.array(ref_states), rtol=COST_RTOL)
        np.testing.assert_allclose(sens[k], np.array(ref_sens), rtol=COST_RTOL)


def test_rollout_sensordata_timing():
    """Rollout.rollout's sensordata[:, j] holds the sensors of physics state j
    (state 0 = the initial state), while state[:, j] is the state after step j."""
    m = mujoco.MjModel.from_xml_string(PENDULUM)
    d = mujoco.MjData(m)
    d.qpos[0], d.qvel[0] = 0.7, 2.0
    x0 = _state(m, d)
    nstep = 6
    u = np.linspace(-1, 1, nstep)[None, :, None]
    with mj_rollout.Rollout(nthread=0) as pool:
        state, sens = pool.rollout(m, [mujoco.MjData(m)], x0[None], u)
    physics_states = np.concatenate([x0[None], state[0]])  # states 0..nstep
    probe = mujoco.MjData(m)
    for j in range(nstep):
        mujoco.mj_setState(m, probe, physics_states[j], FULL)
        mujoco.mj_forward(m, probe)
        np.testing.assert_allclose(sens[0, j], probe.sensordata, rtol=0, atol=1e-12)
        if j + 1 < nstep:  # not the sensors of the state after the step
            assert not np.allclose(sens[0, j + 1], sens[0, j])

    # The MPPI batch therefore pairs batch.sensordata[:, t] with batch.states[:, t].
    cost, _ = _pendulum_cost(m)
    cfg = MPPIConfig(
        num_samples=4, horizon=5, control_period=0.02, noise_sigma=0.5, nthread=0
    )
    with MPPI(m, cost, config=cfg) as mppi:
        mppi.step(x0)
        b = mppi.batch
        lay = state_layout(m)
        angle = sensor_slice(m, "angle")
        np.testing.assert_array_equal(b.states[:, 0], np.broadcast_to(x0, (4, x0.size)))
        np.testing.assert_allclose(
            b.sensordata[..., angle], b.states[..., lay["qpos"]], rtol=0, atol=1e-12
        )


# ------------------------------------------------------------------- the cycle
def test_warm_start_shift_and_nominal_sample():
    m = mujoco.MjModel.from_xml_string(DOUBLE_INTEGRATOR)
    cost = _position_cost(m, 1.0, 0.01)
    base = dict(num_samples=8, horizon=6, control_period=0.01, noise_sigma=0.5)
    x = _state(m, mujoco.MjData(m))
    paper = MPPIConfig(**base, nthread=0, include_nominal=False)
    with MPPI(m, cost, config=paper) as mppi:
        u, info = mppi.step(x)
        np.testing.assert_array_equal(u, info.plan[0])
        np.testing.assert_array_equal(mppi.U[:-1], info.plan[1:])
        np.testing.assert_array_equal(mppi.U[-1], info.plan[-1])  # repeated
        assert info.nominal_cost is None
    cfg = MPPIConfig(**base, nthread=0, u_nominal=(0.1,), include_nominal=True)
    with MPPI(m, cost, config=cfg) as mppi:
        np.testing.assert_array_equal(mppi.U, np.full((6, 1), 0.1))
        _, info = mppi.step(x)
        np.testing.assert_array_equal(mppi.U[-1], [0.1])
        assert (mppi.batch.noise[0] == 0).all()
        assert info.nominal_cost == info.sample_costs[0]
        # A per-cycle nominal replaces U before sampling.
        mppi.step(x, nominal=np.full((6, 1), -0.2))
        np.testing.assert_array_equal(mppi.batch.nominal, np.full((6, 1), -0.2))


def _double_integrator_mppi(**overrides):
    """The double integrator's rest state and an MPPI of 8 samples over 6 knots on
    the calling thread (``overrides`` on top)."""
    m = mujoco.MjModel.from_xml_string(DOUBLE_INTEGRATOR)
    cfg = dict(num_samples=8, horizon=6, control_period=0.01, noise_sigma=0.5)
    cfg.update(nthread=0, **overrides)
    mppi = MPPI(m, _position_cost(m, 1.0, 0.01), config=MPPIConfig(**cfg))
    return _state(m, mujoco.MjData(m)), mppi


@pytest.mark.parametrize("u_nominal", [None, (0.1,)])
def test_elites_are_the_last_cycles_best_sequences_shifted(u_nominal):
    x, mppi = _double_integrator_mppi(elites=3, u_nominal=u_nominal)
    with mppi:
        _, info = mppi.step(x)
        before = mppi.batch.controls.copy()
        best = np.argsort(info.sample_costs)[:3]
        mppi.step(x)
        again = mppi.batch.controls[1:4]  # after the nominal sample
        np.testing.assert_array_equal(again[:, :-1], before[best, 1:])
        last = before[best, -1] if u_nominal is None else np.full((3, 1), 0.1)
        np.testing.assert_array_equal(again[:, -1], last)
        # their noise is what they are off the nominal, for a control cost term
        np.testing.assert_allclose(
            mppi.batch.noise[1:4], again - mppi.batch.nominal, atol=1e-15
        )
        assert (mppi.batch.noise[0] == 0).all()  # the nominal stays sample 0
        mppi.reset()  # forgets them: every sample fresh noise around U
        mppi.step(x)
        rows = mppi.batch.controls[1:4, :-1]
        assert not any(np.array_equal(r, e) for r in rows for e in before[best, 1:])


@pytest.mark.parametrize("noise_knots", [None, 3])
@pytest.mark.parametrize("include_nominal", [True, False])
def test_antithetic_noise_comes_in_mirrored_pairs(noise_knots, include_nominal):
    x, mppi = _double_integrator_mppi(
        noise_sigma=0.2,  # small: no sample reaches the bounds |u| <= 1
        include_nominal=include_nominal,
        noise_knots=noise_knots,
        antithetic=True,
    )
    with mppi:
        mppi.step(x)
        eps = mppi.batch.noise
        a = int(include_nominal)
        pairs = (8 - a) // 2
        np.testing.assert_allclose(
            eps[a + 1 : a + 2 * pairs : 2], -eps[a : a + 2 * pairs : 2], atol=1e-15
        )
        assert np.abs(eps[a:]).min(axis=(1, 2)).min() > 0  # none left zero
        if include_nominal:  # an odd one out: drawn on its own
            assert (eps[0] == 0).all()
            assert not np.allclose(eps[-1], -eps[-2])


def test_without_elites_the_cycles_are_as_before():
    m = mujoco.MjModel.from_xml_string(PENDULUM)
    cost, _ = _pendulum_cost(m)
    base = dict(num_samples=6, horizon=5, control_period=0.01, noise_sigma=0.3)
    x = _state(m, mujoco.MjData(m))
    runs = []
    for extra in ({}, {"elites": 0}, {"elites": 2}):
        with MPPI(m, cost, config=MPPIConfig(**base, nthread=0, **extra)) as mppi:
            runs.append(np.array([mppi.step(x)[0] for _ in range(4)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    # the first cycle has none to reuse; later ones sample them
    np.testing.assert_array_equal(runs[0][0], runs[2][0])
    assert not np.array_equal(runs[0][1:], runs[2][1:])


def test_goals_vary_over_horizon_and_full_covariance():
    m = mujoco.MjModel.from_xml_string(DOUBLE_INTEGRATOR)
    lay = state_layout(m)
    seen = {}

    def tracking(batch: RolloutBatch) -> np.ndarray:
        seen["goals"] = batch.goals
        x = batch.states[:, :-1, lay["qpos"].start]
        return (x - batch.goals[None, :-1, 0]) ** 2 + noise_cost(
            batch.noise, mppi.noise_precision
        ) * 1e-3

    cfg = MPPIConfig(
        num_samples=16,
        horizon=10,
        control_period=0.05,
        noise_sigma=((0.3,),),
        seed=1,
        nthread=1,
    )
    goals = np.linspace(0.0, 0.5, 11)[:, None]
    with MPPI(m, tracking, config=cfg) as mppi:
        np.testing.assert_allclose(mppi.noise_covariance, [[0.3]])
        mppi.step(_state(m, mujoco.MjData(m)), goals)
        np.testing.assert_array_equal(seen["goals"], goals)
        mppi.step(_state(m, mujoco.MjData(m)), np.array([0.2]))  # constant goal
        assert seen["goals"].shape == (11, 1) and (seen["goals"] == 0.2).all()
        with pytest.raises(ValueError, match=r"goals must have shape \(H \+ 1"):
            mppi.step(_state(m, mujoco.MjData(m)), np.zeros((10, 1)))


def test_the_diablo_controller_builds_its_mppi_from_its_defaults():
    """``DiabloMPC(ControllerConfig())`` is the controller that train, track and
    reproduce run: every MPPI setting of its config must reach the MPPI it builds
    (the paper's K = 30, H = 40 knots of 10 ms, Sigma, gamma = 0.99)."""
    from gcmpc.diablo.controller import ControllerConfig, DiabloMPC

    cc = ControllerConfig(nthread=0)
    mpc = DiabloMPC(cc)
    try:
        m = mpc.mppi
        assert (m.K, m.H, m.nu) == (30, 40, 6)
        assert m.model_dt == 0.005 and m.hold == 2
        np.testing.assert_array_equal(
            m.noise_covariance, np.diag((16.0, 16.0, 1e-5, 1e-5, 1e-5, 1e-5))
        )
        np.testing.assert_allclose(m.discount, 0.99 ** np.arange(40), rtol=1e-12)
        assert m.terminal_discount == pytest.approx(0.99**40, rel=1e-12)
        assert m.terminal_cost is None  # no value given
        c = m.config
        assert (c.temperature, c.seed) == (cc.temperature, cc.seed) == (10.0, 0)
        assert c.include_nominal is True and c.noise_knots == 3
        assert tuple(cc.sigma) == DIABLO_SIGMA
    finally:
        mpc.close()


# ------------------------------------------------------------------- bad input
def _pendulum_mppi(**overrides) -> MPPI:
    m = mujoco.MjModel.from_xml_string(PENDULUM)
    cost, _ = _pendulum_cost(m)
    base = dict(
        num_samples=4, horizon=3, control_period=0.01, noise_sigma=0.1, nthread=0
    )
    base.update(overrides)
    return MPPI(m, cost, config=MPPIConfig(**base))


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"noise_sigma": (1.0, 1.0)}, r"noise_sigma has 2 variances .* nu = 1"),
        ({"noise_sigma": np.eye(2)}, r"noise_sigma covariance has shape \(2, 2\)"),
        ({"u_min": (0.0, 0.0)}, r"u_min has 2 entries .* nu = 1"),
        ({"u_nominal": (0.0, 1.0)}, r"u_nominal has 2 entries"),
        ({"control_period": 0.025}, r"not a whole multiple of the model timestep"),
        ({"model_dt": 0.003}, r"not a whole multiple of the model timestep"),
        ({"temperature": -0.1}, r"temperature \(beta\) must be > 0"),
        ({"temperature": 0.0}, r"temperature \(beta\) must be > 0"),
        ({"gamma": 0.0}, r"gamma must lie in \(0, 1\]"),
        ({"gamma": 1.5}, r"gamma must lie in \(0, 1\]"),
        ({"num_samples": 0}, r"num_samples must be an integer >= 1"),
        ({"horizon": 0}, r"horizon must be an integer >= 1"),
        ({"noise_sigma": (-1.0,)}, r"variances must be > 0"),
        ({"noise_sigma": ((0.0,),)}, r"positive definite"),
        ({"noise_sigma": np.ones((1, 2, 2))}, r"noise_sigma must be a scalar"),
        ({"u_min": (1.0,), "u_max": (0.0,)}, r"u_min > u_max"),
        ({"nthread": -1}, r"nthread must be an integer >= 0"),
        ({"noise_knots": 1}, r"noise_knots must be None or an integer >= 2"),
        ({"noise_knots": True}, r"noise_knots must be None or an integer >= 2"),
        ({"time_budget": 0.0}, r"time_budget must be a positive number of seconds"),
        ({"budget_batches": 0}, r"budget_batches must be an integer >= 1"),
        ({"budget_mode": "late"}, r"budget_mode must be one of"),
        ({"budget_least": 0}, r"budget_least must be an integer >= 1"),
        ({"budget_least": True}, r"budget_least must be an integer >= 1"),
        ({"budget_miss_rate": 0.0}, r"budget_miss_rate must be a share in \(0, 1\)"),
        ({"budget_miss_rate": 1.0}, r"budget_miss_rate must be a share in \(0, 1\)"),
        ({"elites": 3}, r"elites must be 0 or an integer below 3"),
        ({"elites": -1}, r"elites must be 0 or an integer below 3"),
    ],
)
def test_bad_config_is_a_clear_value_error(overrides, match):
    with pytest.raises(ValueError, match=match):
        _pendulum_mppi(**overrides)


def test_bad_step_input_is_a_clear_value_error():
    with _pendulum_mppi() as mppi:
        x = np.zeros(mppi.nstate)
        bad = x.copy()
        bad[1] = np.nan
        with pytest.raises(ValueError, match=r"state has non-finite entries"):
            mppi.step(bad)
        with pytest.raises(
            ValueError, match=r"full physics state of length .* = 3, got shape \(2,\)"
        ):
            mppi.step(np.zeros(2))
        with pytest.raises(ValueError, match=r"U must have shape \(H, nu\) = \(3, 1\)"):
            mppi.reset(np.zeros((3, 2)))
        with pytest.raises(ValueError, match=r"nominal must have shape"):
            mppi.step(x, nominal=np.zeros((2, 1)))

    m = mujoco.MjModel.from_xml_string(PENDULUM)
    cfg = MPPIConfig(
        num_samples=4, horizon=3, control_period=0.01, noise_sigma=0.1, nthread=0
    )
    with MPPI(m, lambda b: np.zeros(4), config=cfg) as mppi:
        with pytest.raises(ValueError, match=r"running_cost must return shape"):
            mppi.step(np.zeros(mppi.nstate))


def test_diverged_rollouts_get_zero_weight():
    m = mujoco.MjModel.from_xml_string(DOUBLE_INTEGRATOR)

    def cost(batch: RolloutBatch) -> np.ndarray:
        c = np.zeros((4, 3))
        c[1] = np.nan
        c[2] = np.inf
        return c

    cfg = MPPIConfig(
        num_samples=4, horizon=3, control_period=0.01, noise_sigma=0.1, nthread=0
    )
    with MPPI(m, cost, config=cfg) as mppi:
        u, info = mppi.step(np.zeros(mppi.nstate))
    assert info.weights[1] == 0 and info.weights[2] == 0
    assert math.isclose(info.weights.sum(), 1.0) and math.isfinite(info.cost)
    assert np.isfinite(u).all()


def test_rollouts_that_mujoco_reset_get_zero_weight():
    """MuJoCo resets a diverging rollout to qpos0 (time 0) and goes on; such a
    sample must not win because its reset state happens to be cheap."""
    xml = """
    <mujoco>
      <option timestep="0.01" gravity="0 0 0"/>
      <worldbody><body>
        <joint name="x" type="slide" axis="1 0 0"/><geom size="0.1" mass="1"/>
      </body></worldbody>
      <actuator><motor joint="x" gear="1e12"/></actuator>
    </mujoco>
    """
    m = mujoco.MjModel.from_xml_string(xml)
    lay = state_layout(m)

    def cost(batch: RolloutBatch) -> np.ndarray:  # cheapest at x = 0 = qpos0
        return batch.states[:, :-1, lay["qpos"].start] ** 2

    cfg = MPPIConfig(
        num_samples=4,
        horizon=4,
        control_period=0.01,
        noise_sigma=1.0,
        gamma=1.0,
        include_nominal=True,  # sample 0: U = 0, no force, no divergence
        nthread=0,
    )
    d = mujoco.MjData(m)
    d.time, d.qpos[0] = 2.0, 0.5
    with MPPI(m, cost, config=cfg) as mppi:
        u, info = mppi.step(_state(m, d))
    assert math.isclose(info.sample_costs[0], 4 * 0.5**2)
    assert np.isinf(info.sample_costs[1:]).all()
    np.testing.assert_array_equal(info.weights, [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(u, [0.0])


def test_model_dt_sets_the_internal_timestep_and_hold():
    m = mujoco.MjModel.from_xml_string(PENDULUM)
    cost, _ = _pendulum_cost(m)
    for dt, hold in ((0.0025, 4), (0.005, 2), (0.01, 1), (None, 1)):
        cfg = MPPIConfig(
            num_samples=2,
            horizon=3,
            control_period=0.01,
            model_dt=dt,
            noise_sigma=0.1,
            nthread=0,
        )
        with MPPI(m, cost, config=cfg) as mppi:
            assert mppi.hold == hold and mppi.nstep == 3 * hold + 1
            assert mppi.model.opt.timestep == (dt or 0.01)
            _, info = mppi.step(_state(m, mujoco.MjData(m)))
            assert np.isfinite(info.sample_costs).all()
    assert m.opt.timestep == 0.01  # the caller's model is not touched


def test_interpolated_noise_knots():
    from gcmpc.mppi import _interpolation_matrix

    W = _interpolation_matrix(10, 4)
    np.testing.assert_allclose(W.sum(axis=1), 1.0)
    # the knots themselves are reproduced exactly, at steps 0, 3, 6, 9
    np.testing.assert_allclose(W[[0, 3, 6, 9]], np.eye(4))
    mppi = _pendulum_mppi(
        horizon=10, num_samples=6, noise_knots=4, seed=3, noise_sigma=1e-4
    )
    d = mujoco.MjData(mppi.model)
    x = _state(mppi.model, d)
    mppi.step(x)
    eps = mppi.batch.noise[:, :, 0]
    # piecewise linear between knots (small noise: no clipping), so second
    # differences vanish inside segments
    second = eps[:, 2:] - 2 * eps[:, 1:-1] + eps[:, :-2]
    inner = [t - 1 for t in range(1, 9) if t not in (3, 6)]
    np.testing.assert_allclose(second[:, inner], 0.0, atol=1e-12)
    again = _pendulum_mppi(
        horizon=10, num_samples=6, noise_knots=4, seed=3, noise_sigma=1e-4
    )
    again.step(x)
    np.testing.assert_array_equal(again.batch.noise, mppi.batch.noise)
    mppi.close()
    again.close()


def test_noise_knots_beyond_the_horizon_mean_noise_at_every_knot():
    # the default of 3 knots also serves horizons of 1 and 2 knots: one knot each
    m = mujoco.MjModel.from_xml_string(DOUBLE_INTEGRATOR)
    cost = _position_cost(m, 1.0, 0.01)
    x = _state(m, mujoco.MjData(m))
    for H in (1, 2, 3):
        cfg = MPPIConfig(
            num_samples=64, horizon=H, control_period=0.01, noise_sigma=0.5, seed=2
        )
        with MPPI(m, cost, config=cfg) as mppi:
            mppi.step(x)
            eps = mppi.batch.noise[1:]  # sample 0 is the nominal (no noise)
            assert eps.shape == (63, H, 1)
            # independent per knot: no knot is a copy or a blend of another
            if H > 1:
                c = np.corrcoef(eps[:, 0, 0], eps[:, 1, 0])[0, 1]
                assert abs(c) < 0.5
            assert np.std(eps) == pytest.approx(np.sqrt(0.5), rel=0.25)


# ---------------------------------------------------------------- time budget
def _ball_mppi(**overrides) -> MPPI:
    """MPPI on the contact model, 30 rollouts unless ``overrides`` say otherwise."""
    m = mujoco.MjModel.from_xml_string(SLIDING_BALL)
    base = dict(
        num_samples=30, horizon=12, control_period=0.02, noise_sigma=0.5, seed=3,
        nthread=2,
    )  # fmt: skip
    base.update(overrides)
    return MPPI(m, _position_cost(m, 1.0, 0.01), config=MPPIConfig(**base))


def _budget_pair(budget, batches=3, mode="sized", miss_rate=None):
    """A plain MPPI and one with ``time_budget`` on the contact model, same seed."""
    plain = _ball_mppi()
    timed = _ball_mppi(
        time_budget=budget,
        budget_batches=batches,
        budget_mode=mode,
        budget_miss_rate=miss_rate,
    )
    return plain.model, plain, timed


@pytest.mark.parametrize("miss_rate", [None, 0.01])
@pytest.mark.parametrize("mode", BUDGET_MODES)
def test_a_budget_that_is_never_reached_changes_nothing(mode, miss_rate):
    m, plain, timed = _budget_pair(1e6, mode=mode, miss_rate=miss_rate)
    with plain, timed:
        d1, d2 = mujoco.MjData(m), mujoco.MjData(m)
        u1, i1, q1 = _closed_loop(m, plain, d1, 8)
        u2, i2, q2 = _closed_loop(m, timed, d2, 8)
    np.testing.assert_array_equal(u1, u2)
    np.testing.assert_array_equal(q1, q2)
    assert [i.samples for i in i1] == [i.samples for i in i2] == [30] * 8
    assert timed.budget_margin == 0.0  # no overrun: no margin
    for a, b in zip(i1, i2, strict=True):
        np.testing.assert_array_equal(a.weights, b.weights)


@pytest.mark.parametrize("mode", BUDGET_MODES)
def test_a_budget_already_spent_keeps_the_first_batch(mode):
    # a budget far below one batch's time: every cycle stops after the first batch
    m, plain, timed = _budget_pair(1e-9, batches=3, mode=mode)
    with plain, timed:
        x = _state(m, mujoco.MjData(m))
        _, full = plain.step(x)
        controls = plain.batch.controls.copy()
        timed.step(x)  # measured: the second cycle is sized
        timed.reset(seed=3)
        _, part = timed.step(x)
    assert part.samples == 10 and part.sample_costs.shape == (10,)
    # the same rollouts as the first ten of the full cycle, weighted among
    # themselves only
    np.testing.assert_allclose(part.sample_costs, full.sample_costs[:10], rtol=1e-12)
    s = part.sample_costs
    w = np.exp(-(s - s.min()) / timed.config.temperature)
    w /= w.sum()
    np.testing.assert_allclose(part.weights, w, rtol=1e-9)
    np.testing.assert_allclose(part.plan, np.einsum("k,khu->hu", w, controls[:10]))
    assert part.nominal_cost == full.nominal_cost  # sample 0 is in the first batch
    assert not np.allclose(part.plan, full.plan)


def test_budget_batch_ends_are_the_rows_each_batch_ends_at():
    assert budget_batch_ends(30, 3) == [10, 20, 30]
    assert budget_batch_ends(7, 3) == [2, 5, 7]
    assert budget_batch_ends(4, 9) == [1, 2, 3, 4]  # no more batches than rollouts
    assert budget_batch_ends(5, 1) == [5]


@pytest.mark.parametrize("mode", BUDGET_MODES)
def test_budget_batches_split_k_evenly(mode):
    for k, n, first in ((30, 3, 10), (7, 3, 2), (4, 9, 1), (5, 1, 5)):
        kw = dict(num_samples=k, horizon=4, nthread=0, budget_mode=mode)
        with _ball_mppi(**kw, time_budget=1e-9, budget_batches=n) as mppi:
            x = _state(mppi.model, mujoco.MjData(mppi.model))
            infos = [mppi.step(x)[1] for _ in range(2)]
        assert [i.samples for i in infos] == [first, first], (k, n)
        assert infos[1].weights.sum() == pytest.approx(1.0)


def test_a_sized_budget_measures_with_batches_then_sizes_one_call():
    # nothing measured yet: the batches, each measured; then one sized call
    with _ball_mppi(time_budget=1e6, budget_mode="sized") as mppi:
        x = _state(mppi.model, mujoco.MjData(mppi.model))
        mppi.step(x)
        assert len(mppi._per_round) == 3  # one per batch
        mppi.step(x)
        assert len(mppi._per_round) == 4  # one call
    with _ball_mppi(time_budget=1e6, budget_mode="batches") as mppi:
        mppi.step(_state(mppi.model, mujoco.MjData(mppi.model)))
        assert not mppi._per_round  # the batches mode keeps no estimate


def test_a_sized_budget_fits_whole_rounds_of_rollouts_per_thread():
    # one rollout per thread said to take 1 s, 7.5 s left: 7 rounds of 2 threads
    with _ball_mppi(time_budget=1.0, budget_mode="sized") as mppi:
        mppi._x0[...] = _state(mppi.model, mujoco.MjData(mppi.model))
        mppi._post_s = 0.0
        mppi._per_round.append(1.0)
        assert mppi._rollout_sized(time.perf_counter() + 7.5) == 14
        mppi._per_round.append(10.0)  # the slowest recent round sizes the next
        assert mppi._rollout_sized(time.perf_counter() + 7.5) == 10  # first batch
        mppi._per_round.clear()
        mppi._per_round.append(0.1)
        assert mppi._rollout_sized(time.perf_counter() + 7.5) == 30  # at most K


def test_a_refined_budget_sizes_its_second_call_by_the_first_calls_speed():
    with _ball_mppi(time_budget=1.0, budget_mode="refined") as mppi:
        mppi._x0[...] = _state(mppi.model, mujoco.MjData(mppi.model))
        mppi._post_s = 0.0
        # recent calls said 1 s a round: "sized" would run 14 of 7.5 s, "refined"
        # sizes its first call to half of that (3 rounds, floored at the first
        # batch, 10), which measures milliseconds: the second call runs the rest
        mppi._per_round.append(1.0)
        assert mppi._rollout_sized(time.perf_counter() + 7.5, refine=True) == 30
        assert len(mppi._per_round) == 3  # both calls measured
        # no time left after the first call: the first batch alone
        mppi._per_round.clear()
        mppi._per_round.append(1.0)
        assert mppi._rollout_sized(time.perf_counter(), refine=True) == 10
        assert len(mppi._per_round) == 2


class _RolloutClock:
    """A fake clock for ``gcmpc.mppi``: a rollout call takes one second per round
    of one rollout per thread, and records its rows."""

    def __init__(self, mppi: MPPI) -> None:
        self.now = 0.0
        self.calls: list[tuple[int, int]] = []
        self.threads = mppi.nthread

    def perf_counter(self) -> float:
        return self.now

    def rollout(self, a: int = 0, e: int | None = None) -> None:
        self.calls.append((a, e))
        self.now += -(-(e - a) // self.threads)


def test_a_filled_budget_halves_its_calls_down_to_single_rounds(monkeypatch):
    # K = 60 on 2 threads, the recent calls at 1 s a round, 16 s left: the first
    # call is half the 16 rounds, floored at the first batch (20 rows, 10 rounds);
    # then half of what still fits, at the speed just measured, down to single
    # rounds, and none that would end past the deadline
    import gcmpc.mppi as mppi_module

    with _ball_mppi(num_samples=60, time_budget=1.0, budget_mode="filled") as mppi:
        clock = _RolloutClock(mppi)
        monkeypatch.setattr(mppi_module, "time", clock)
        monkeypatch.setattr(mppi, "_rollout", clock.rollout)
        mppi._post_s = 0.0
        mppi._per_round.append(1.0)
        assert mppi._rollout_filled(16.0) == 32
        assert clock.calls == [(0, 20), (20, 26), (26, 28), (28, 30), (30, 32)]
        assert clock.now == 16.0
        assert list(mppi._per_round) == [1.0, 1.0]  # the first call sizes the next
        # the cost evaluation's time counts against the deadline
        clock.calls.clear()
        clock.now, mppi._post_s = 0.0, 6.0
        assert mppi._rollout_filled(16.0) == 20  # the first batch alone
        assert clock.calls == [(0, 20)]
        # time for twice K: all K in one call, as "sized" would run them
        clock.calls.clear()
        clock.now, mppi._post_s = 0.0, 0.0
        assert mppi._rollout_filled(60.0) == 60
        assert clock.calls == [(0, 60)]


@pytest.mark.parametrize("least", [None, 2, 4])
def test_a_floor_that_yields_runs_the_rounds_that_fit(least, monkeypatch):
    # K = 30 on 2 threads, first batch 10, the recent calls at 1 s a round: with
    # 7.5 s left the first batch fits and the floor is as ever (14 rows); with
    # 3.5 s, 3 rounds (6 rows) fit, and a floor that yields runs those, at least
    # budget_least; with nothing left, budget_least; None: the first batch always
    import gcmpc.mppi as mppi_module

    kw = dict(time_budget=1.0, budget_least=least)
    for mode in ("sized", "refined"):
        with _ball_mppi(**kw, budget_mode=mode) as mppi:
            clock = _RolloutClock(mppi)
            monkeypatch.setattr(mppi_module, "time", clock)
            monkeypatch.setattr(mppi, "_rollout", clock.rollout)
            mppi._post_s = 0.0
            mppi._per_round.append(1.0)
            refine = mode == "refined"
            got = []
            for left in (7.5, 3.5, 0.0):
                end = clock.now + left
                got.append(mppi._rollout_sized(end, refine=refine))
            # judged at the budget itself, not less the margin, and at the
            # recent calls' median speed, not the odd slow call's
            end = clock.now + 3.5
            mppi.budget_margin = 3.0
            got.append(mppi._rollout_sized(end - 3.0, refine=refine))
            mppi.budget_margin = 0.0
            mppi._per_round.extend([1.0, 1.0, 10.0])
            end = clock.now + 7.5  # the slowest says the first batch does not fit
            got.append(mppi._rollout_sized(end, refine=refine))
        fits = 6 if least else 10
        floor = least or 10
        # (refined's second call then sizes by the first's speed: 4 more)
        assert got == [14, fits, floor, fits, 10 if mode == "sized" else 14], mode
    with _ball_mppi(**kw, num_samples=60, budget_mode="filled") as mppi:
        # first batch 20: with 16 s left as ever; with 4 s, 4 rounds (8 rows)
        clock = _RolloutClock(mppi)
        monkeypatch.setattr(mppi_module, "time", clock)
        monkeypatch.setattr(mppi, "_rollout", clock.rollout)
        mppi._post_s = 0.0
        mppi._per_round.append(1.0)
        got = []
        for left in (16.0, 4.0, 0.0):
            clock.now, clock.calls = 0.0, []
            got.append((mppi._rollout_filled(left), clock.calls))
            mppi._per_round.clear()
            mppi._per_round.append(1.0)
    clock.now, clock.calls, mppi.budget_margin = 0.0, [], 18.0
    assert mppi._rollout_filled(-2.0) == 20  # the margin yields nothing
    assert got[0] == (32, [(0, 20), (20, 26), (26, 28), (28, 30), (30, 32)])
    if least is None:
        assert got[1] == (20, [(0, 20)]) and got[2] == (20, [(0, 20)])
    else:
        assert got[1] == (8, [(0, 8)])  # the rounds that fit, in one call
        assert got[2] == (least, [(0, least)])


@pytest.mark.parametrize("mode", BUDGET_MODES)
def test_a_cycle_begun_past_its_budget_yields_to_the_least(mode):
    # a cycle begun 10 s before a 1 s budget: the first batch (10) where the
    # floor does not yield or nothing sizes the cycle ("batches"), else 3
    with _ball_mppi(time_budget=1.0, budget_mode=mode, budget_least=3) as mppi:
        x = _state(mppi.model, mujoco.MjData(mppi.model))
        assert mppi.step(x)[1].samples == 30
        late = mppi.step(x, started=time.perf_counter() - 10.0)[1]
        assert late.samples == (10 if mode == "batches" else 3)
        assert late.weights.shape == (late.samples,)
        assert late.weights.sum() == pytest.approx(1.0)
        assert late.nominal_cost == late.sample_costs[0]  # the nominal is in
        assert mppi.step(x)[1].samples == 30  # on time again: all of them


@pytest.mark.parametrize("mode", BUDGET_MODES)
def test_a_budget_counts_from_the_cycle_start(mode):
    # a 1 s budget is never reached from this call, but is spent from a cycle
    # that began 10 s ago
    with _ball_mppi(time_budget=1.0, budget_mode=mode) as mppi:
        x = _state(mppi.model, mujoco.MjData(mppi.model))
        assert mppi.step(x)[1].samples == 30
        late = mppi.step(x, started=time.perf_counter() - 10.0)[1]
    assert late.samples == 10


def _overrun_whole(mppi, x):
    """A cycle of all K rollouts that ends past its budget: sized as if a rollout
    and the cost evaluation took no time, begun so that the budget less the
    margin leaves 20 ms, and its rollouts held up until 1 ms past the budget."""
    budget = mppi.config.time_budget
    started = time.perf_counter() - budget + mppi.budget_margin + 0.02

    def held_up(a=0, e=None):
        MPPI._rollout(mppi, a, e)
        time.sleep(max(0.0, started + budget - time.perf_counter()) + 0.001)

    mppi._rollout = held_up
    mppi._per_round.clear()
    mppi._per_round.append(1e-12)
    mppi._post_s = 0.0
    try:
        return mppi.step(x, started=started)[1]
    finally:
        del mppi._rollout


@pytest.mark.parametrize("mode", ["sized", "refined", "filled"])
def test_overruns_teach_a_margin_that_shrinks_the_next_cycles(mode):
    # a 0.1 s budget overrun by a cycle of all 30 rollouts: the overrun widens
    # the margin by MARGIN_STEP of the budget (less the rate), at most to the
    # budget; then a cycle begun now, well on time, is cut to the first batch
    # by the margin alone, and narrows it by MARGIN_STEP x the rate
    rate, budget = 0.01, 0.1
    step = MARGIN_STEP * budget
    with _ball_mppi(time_budget=budget, budget_mode=mode, budget_miss_rate=rate) as m:
        x = _state(m.model, mujoco.MjData(m.model))
        assert m.step(x)[1].samples == 30 and m.budget_margin == 0.0
        assert _overrun_whole(m, x).samples == 30
        assert m.budget_margin == pytest.approx(step * (1 - rate))
        m.budget_margin = budget - 0.5 * step
        assert _overrun_whole(m, x).samples == 30
        assert m.budget_margin == budget  # at most the budget
        assert m.step(x)[1].samples == 10
        assert m.budget_margin == pytest.approx(budget - step * rate)
    # without a rate the same overruns leave the next cycle whole
    with _ball_mppi(time_budget=budget, budget_mode=mode) as m:
        x = _state(m.model, mujoco.MjData(m.model))
        m.step(x)
        for _ in range(3):
            assert _overrun_whole(m, x).samples == 30
        assert m.step(x)[1].samples == 30 and m.budget_margin == 0.0


@pytest.mark.parametrize("mode", BUDGET_MODES)
def test_overruns_of_the_first_batch_alone_leave_the_margin(mode, monkeypatch):
    # cycles begun 10 s before a 1 s budget run their first batch only and end
    # past it: no margin could have cut them, so the margin stays 0 and the next
    # cycle on time runs all 30; counting them (MARGIN_FLOOR_OVERRUNS) widens it
    rate = 0.01
    with _ball_mppi(time_budget=1.0, budget_mode=mode, budget_miss_rate=rate) as mppi:
        x = _state(mppi.model, mujoco.MjData(mppi.model))
        mppi.step(x)
        for _ in range(3):
            assert mppi.step(x, started=time.perf_counter() - 10.0)[1].samples == 10
        assert mppi.budget_margin == 0.0
        assert mppi.step(x)[1].samples == 30
    # with a floor that yields, the overruns of cycles at its least alike
    kw = dict(time_budget=1.0, budget_mode=mode, budget_miss_rate=rate)
    with _ball_mppi(**kw, budget_least=2) as mppi:
        x = _state(mppi.model, mujoco.MjData(mppi.model))
        mppi.step(x)
        for _ in range(3):
            late = mppi.step(x, started=time.perf_counter() - 10.0)[1]
            assert late.samples == (10 if mode == "batches" else 2)
        assert mppi.budget_margin == 0.0
    monkeypatch.setattr(gcmpc.mppi, "MARGIN_FLOOR_OVERRUNS", True)
    with _ball_mppi(time_budget=1.0, budget_mode=mode, budget_miss_rate=rate) as mppi:
        x = _state(mppi.model, mujoco.MjData(mppi.model))
        mppi.step(x)
        for _ in range(3):
            mppi.step(x, started=time.perf_counter() - 10.0)
        assert mppi.budget_margin == pytest.approx(3 * MARGIN_STEP * (1 - rate))


def test_held_controls_are_the_controls_the_cycle_rolls_out():
    m = mujoco.MjModel.from_xml_string(DOUBLE_INTEGRATOR)
    cfg = MPPIConfig(num_samples=8, horizon=5, control_period=0.05, noise_sigma=0.5)
    with MPPI(m, _position_cost(m, 1.0, 0.01), config=cfg) as mppi:
        mppi.step(_state(m, mujoco.MjData(m)))
        assert mppi.hold > 1  # knots held for several physics steps
        np.testing.assert_array_equal(
            held_controls(mppi._controls, mppi.hold), mppi._ctrl
        )


@pytest.mark.parametrize("elites", [0, 2])
def test_cycles_in_a_trial_leave_nothing_but_the_budgets_timings(elites):
    # the same cycles with and without trial cycles before them, bit for bit
    tried = _ball_mppi(time_budget=1e6, elites=elites)
    fresh = _ball_mppi(time_budget=1e6, elites=elites)
    m = tried.model
    with tried, fresh:
        x = _state(m, mujoco.MjData(m))
        tried.step(x)  # a plan, elites and a margin of its own before the trial
        fresh.step(x)
        tried.budget_margin = fresh.budget_margin = 1e-4
        with tried.trial():
            for _ in range(3):
                tried.step(x + 0.01)
            assert not np.array_equal(tried.U, fresh.U)
        assert tried.budget_margin == 1e-4
        np.testing.assert_array_equal(tried.U, fresh.U)
        # what it measured of the machine stays
        assert len(tried._per_round) > len(fresh._per_round)
        d1, d2 = mujoco.MjData(m), mujoco.MjData(m)
        u1, i1, q1 = _closed_loop(m, tried, d1, 4)
        u2, i2, q2 = _closed_loop(m, fresh, d2, 4)
    np.testing.assert_array_equal(u1, u2)
    np.testing.assert_array_equal(q1, q2)
    for a, b in zip(i1, i2, strict=True):
        np.testing.assert_array_equal(a.weights, b.weights)
