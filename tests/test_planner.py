"""Upper layer: references, Kanayama control, goal sequences, unicycle simulation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcmpc.diablo.planner import (
    ConstantVelocity,
    GoalPlanner,
    Kanayama,
    Lemniscate,
    RefPoint,
    StraightLine,
    simulate_unicycle,
    unicycle_step,
    wrap_angle,
)

DT = 0.01  # the MPC's knot interval used below (s)


def _ref_row(ref, t: float) -> np.ndarray:
    return ref.sample(t).as_array()


# --- Lemniscate


def test_lemniscate_matches_paper_equations():
    r, T = 1.5, 30.0
    ref = Lemniscate(r=r, T=T)
    t = np.linspace(0.0, T, 301)
    x, y, psi, v, w = ref.at(t)
    np.testing.assert_allclose(x, r * np.sin(4 * np.pi * t / T), atol=1e-12)
    np.testing.assert_allclose(y, r * np.cos(2 * np.pi * t / T) - r, atol=1e-12)
    # Starts at the origin heading along +x, and the period is one episode.
    p0 = ref.sample(0.0)
    assert (p0.x, p0.y, p0.psi) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert ref.duration == T
    # Heading is the tangent direction (numerical derivative of the position).
    h = 1e-6
    xp, yp = ref.position(t + h)
    xm, ym = ref.position(t - h)
    np.testing.assert_allclose(
        wrap_angle(np.arctan2(yp - ym, xp - xm) - psi), 0.0, atol=1e-6
    )


def test_lemniscate_heading_is_continuous_and_speed_positive():
    ref = Lemniscate()
    t = np.linspace(0.0, 2 * ref.T, 20001)
    _, _, psi, v, w = ref.at(t)
    step = np.diff(t)[0]
    assert np.abs(np.diff(psi)).max() < 1.5 * np.abs(w).max() * step
    assert v.min() > 0.0
    # The paper's goal ranges: v in (0, 1) m/s, w in (-1.2, 1.2) rad/s.
    assert v.max() < 1.0 and np.abs(w).max() < 1.2


def test_lemniscate_analytic_rates_match_numerical_derivatives():
    ref = Lemniscate(r=2.0, T=40.0)
    t = np.linspace(0.0, 40.0, 401)
    _, _, _, v, w = ref.at(t)
    h = 1e-5
    xp, yp, pp, _, _ = ref.at(t + h)
    xm, ym, pm, _, _ = ref.at(t - h)
    np.testing.assert_allclose(v, np.hypot(xp - xm, yp - ym) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(w, wrap_angle(pp - pm) / (2 * h), atol=1e-6)


def test_lemniscate_finite_difference_agrees_to_first_order():
    analytic = Lemniscate()
    t = np.linspace(0.0, 40.0, 801)
    _, _, _, v, w = analytic.at(t)
    # Forward differences are off by about dt/2 times the rate of change.
    _, _, _, vp, wp = analytic.at(t + 1e-6)
    slope = max(np.abs(vp - v).max(), np.abs(wp - w).max()) / 1e-6
    errs = []
    for h in (1e-2, 1e-3):
        fd = Lemniscate(finite_difference=True, fd_dt=h)
        x, y, psi, vf, wf = fd.at(t)
        # Position and heading are the same; only v and w are differenced.
        np.testing.assert_array_equal(psi, analytic.at(t)[2])
        err = max(np.abs(vf - v).max(), np.abs(wf - w).max())
        errs.append(err)
        assert err < 0.55 * slope * h
    assert errs[0] / errs[1] == pytest.approx(10.0, rel=0.1)  # O(dt)


# --- other references


def test_constant_velocity_reference_is_the_unicycle_arc():
    ref = ConstantVelocity(v=0.6, w=-0.8, x0=1.0, y0=-2.0, psi0=0.3)
    t = np.linspace(0.0, 10.0, 101)
    x, y, psi, v, w = ref.at(t)
    radius = 0.6 / 0.8
    # Centre of the circle to the right of the start heading (w < 0).
    cx, cy = 1.0 + radius * math.sin(0.3), -2.0 - radius * math.cos(0.3)
    np.testing.assert_allclose(np.hypot(x - cx, y - cy), radius, atol=1e-12)
    np.testing.assert_allclose(psi, 0.3 - 0.8 * t, atol=1e-12)
    np.testing.assert_allclose(v, 0.6)
    np.testing.assert_allclose(w, -0.8)
    # Stepping the exact arc reproduces the reference.
    pose = (1.0, -2.0, 0.3)
    for _ in range(100):
        pose = unicycle_step(pose, 0.6, -0.8, 0.1)
    assert pose == pytest.approx((x[-1], y[-1], psi[-1]), abs=1e-12)


def test_straight_line_and_zero_rate_limit():
    ref = StraightLine(v=1.0, length_s=12.0)
    x, y, psi, v, w = ref.at(np.array([0.0, 2.5]))
    np.testing.assert_allclose(x, [0.0, 2.5])
    np.testing.assert_allclose(y, 0.0)
    np.testing.assert_allclose(psi, 0.0)
    assert ref.duration == 12.0
    a = ConstantVelocity(v=1.0, w=1e-9).at(np.array([3.0]))
    np.testing.assert_allclose(a[0], 3.0, atol=1e-8)
    np.testing.assert_allclose(a[1], 4.5e-9, rtol=1e-6)


def test_straight_line_starts_from_rest_at_constant_acceleration():
    ref = StraightLine(v=1.2, start_s=2.0, psi0=0.5)
    t = np.array([-1.0, 0.0, 1.0, 2.0, 3.0])
    x, y, psi, v, w = ref.at(t)
    d = np.array([0.0, 0.0, 1.2 * 1.0 / 4.0, 1.2, 1.2 * 2.0])  # v t^2/(2 ta), then v
    np.testing.assert_allclose(x, d * np.cos(0.5), atol=1e-12)
    np.testing.assert_allclose(y, d * np.sin(0.5), atol=1e-12)
    np.testing.assert_allclose(v, [0.0, 0.0, 0.6, 1.2, 1.2])
    np.testing.assert_allclose(psi, 0.5)
    np.testing.assert_allclose(w, 0.0)
    # the speed is the derivative of the distance
    tt = np.linspace(0.1, 4.0, 40)
    h = 1e-6
    num = (ref.at(tt + h)[0] - ref.at(tt - h)[0]) / (2 * h) / np.cos(0.5)
    np.testing.assert_allclose(num, ref.at(tt)[3], atol=1e-5)
    with pytest.raises(ValueError, match="start_s must be >= 0"):
        StraightLine(start_s=-1.0)


@pytest.mark.parametrize("finite_difference", [False, True])
def test_lemniscate_from_rest_runs_the_same_curve_later(finite_difference):
    paper = Lemniscate(r=1.5, T=30.0, finite_difference=finite_difference)
    ref = Lemniscate(r=1.5, T=30.0, finite_difference=finite_difference, start_s=2.0)
    assert ref.duration == 31.0  # the period and half the start
    # at rest at t = 0, where the paper's curve is at speed 2 pi r / T x 2
    x, y, psi, v, w = ref.at(np.array([0.0]))
    np.testing.assert_allclose([x[0], y[0], psi[0], v[0], w[0]], 0.0, atol=1e-12)
    assert paper.at(np.array([0.0]))[3][0] > 0.6
    # after the start: the paper's curve one second (start_s / 2) later
    t = np.linspace(2.0, 31.0, 59)
    for a, b in zip(ref.at(t), paper.at(t - 1.0), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)
    # while starting: the curve's point at t^2 / (2 start_s), at rate t / start_s
    t = np.array([0.5, 1.0, 1.5])
    got, want = ref.at(t), paper.at(t * t / 4.0)
    np.testing.assert_allclose(got[:3], want[:3], atol=1e-12)
    np.testing.assert_allclose(got[3], want[3] * t / 2.0, atol=1e-12)
    np.testing.assert_allclose(got[4], want[4] * t / 2.0, atol=1e-12)
    np.testing.assert_allclose(ref.position(t), want[:2], atol=1e-12)
    np.testing.assert_allclose(ref.heading(t), want[2], atol=1e-12)
    if not finite_difference:  # the speed is the path's derivative
        tt, h = np.linspace(0.2, 3.0, 15), 1e-6
        x1, y1 = ref.position(tt + h)
        x0, y0 = ref.position(tt - h)
        num = np.hypot(x1 - x0, y1 - y0) / (2 * h)
        np.testing.assert_allclose(num, ref.at(tt)[3], atol=1e-5)
    with pytest.raises(ValueError, match="Lemniscate start_s must be >= 0"):
        Lemniscate(start_s=-0.5)


@pytest.mark.parametrize(
    "ref",
    [
        Lemniscate(r=1.0, T=20.0, x0=0.5, finite_difference=True, fd_dt=0.005),
        Lemniscate(r=1.0, T=20.0, start_s=1.0),
        ConstantVelocity(v=0.4, w=0.5, psi0=1.0),
        StraightLine(v=0.8, length_s=5.0),
        StraightLine(v=0.8, length_s=5.0, start_s=1.5),
    ],
)
def test_reference_sample_matches_at(ref):
    t = np.array([0.0, 1.3, 7.1])
    cols = ref.at(t)
    for i, ti in enumerate(t):
        p = ref.sample(float(ti))
        assert isinstance(p, RefPoint)
        np.testing.assert_allclose(p.as_array(), [c[i] for c in cols])


def test_reference_validation():
    with pytest.raises(ValueError, match="Lemniscate T"):
        Lemniscate(T=0.0)
    with pytest.raises(ValueError, match="Lemniscate r"):
        Lemniscate(r=-1.0)


# --- Kanayama


def test_kanayama_on_reference_gives_feedforward():
    k = Kanayama()
    ref = np.array([1.0, 2.0, 0.7, 0.5, -0.3])
    v, w = k.control(ref[:3], ref)
    assert (float(v), float(w)) == pytest.approx((0.5, -0.3), abs=1e-12)


def test_kanayama_errors_in_robot_frame():
    k = Kanayama(Kx=3.0, Ky=3.0, Kpsi=2.0)
    # Robot at the origin facing +y; reference 1 m ahead and 0.5 m to its left.
    pose = np.array([0.0, 0.0, np.pi / 2])
    ref = np.array([-0.5, 1.0, np.pi / 2, 0.4, 0.1])
    e_x, e_y, e_psi = k.errors(pose, ref)
    assert (float(e_x), float(e_y), float(e_psi)) == pytest.approx(
        (1.0, 0.5, 0.0), abs=1e-12
    )
    v, w = k.control(pose, ref)
    assert float(v) == pytest.approx(0.4 + 3.0 * 1.0)
    assert float(w) == pytest.approx(0.1 + 0.4 * (3.0 * 0.5))


def test_kanayama_heading_wraparound():
    k = Kanayama()
    pose = np.array([0.0, 0.0, math.pi - 0.01])
    ref = np.array([0.0, 0.0, -math.pi + 0.01, 0.5, 0.0])
    _, _, e_psi = k.errors(pose, ref)
    assert float(e_psi) == pytest.approx(0.02, abs=1e-12)
    v, w = k.control(pose, ref)
    assert float(w) == pytest.approx(0.5 * 2.0 * math.sin(0.02), abs=1e-12)
    # Unwrapped yaw (several turns) gives the same command.
    v2, w2 = k.control(pose + [0.0, 0.0, 6 * math.pi], ref)
    assert (float(v2), float(w2)) == pytest.approx((float(v), float(w)), abs=1e-12)


def test_kanayama_is_vectorised_against_a_scalar_loop():
    rng = np.random.default_rng(0)
    poses = rng.normal(size=(7, 4, 3))
    refs = rng.normal(size=(7, 4, 5))
    v, w = Kanayama().control(poses, refs)
    assert v.shape == w.shape == (7, 4)
    for i in range(7):
        for j in range(4):
            vi, wi = Kanayama().control(poses[i, j], refs[i, j])
            assert (v[i, j], w[i, j]) == pytest.approx((float(vi), float(wi)))


def test_kanayama_clipping():
    k = Kanayama(v_range=(0.0, 1.0), w_range=(-1.2, 1.2))
    v, w = k.control(
        np.zeros((2, 3)), np.array([[5, 5, 0, 0.5, 0], [-5, -5, 0, 0.5, 0]])
    )
    assert v.tolist() == [1.0, 0.0]
    assert w.tolist() == [1.2, -1.2]
    with pytest.raises(ValueError, match="v_range"):
        Kanayama(v_range=(1.0, 0.0))
    with pytest.raises(ValueError, match="gain Kx"):
        Kanayama(Kx=0.0)


def test_kanayama_converges_onto_lemniscate_from_offset():
    ref = Lemniscate()
    # 0.5 m off the start point and 30 deg of heading error.
    pose0 = (0.3, -0.4, math.radians(30.0))
    run = simulate_unicycle(Kanayama(), ref, pose0, ref.T, DT)
    assert run.position_error[0] == pytest.approx(0.5)
    assert run.position_error[-1] < 0.02
    assert np.abs(run.heading_error[-1]) < math.radians(1.0)
    # The error stays small over the whole second half of the period.
    assert run.position_error[run.t > ref.T / 2].max() < 0.02


def test_constant_velocity_reference_is_tracked_exactly():
    ref = ConstantVelocity(v=0.7, w=0.9, x0=0.2, y0=0.1, psi0=-0.4)
    run = simulate_unicycle(Kanayama(), ref, (0.2, 0.1, -0.4), 10.0, DT)
    assert run.position_error.max() < 1e-10
    np.testing.assert_allclose(run.controls, [[0.7, 0.9]] * len(run.controls))


# --- GoalPlanner


@pytest.mark.parametrize("H", [1, 40, 80])
def test_goal_planner_shapes(H):
    ref = Lemniscate()
    flat = GoalPlanner(ref)
    assert flat.goal_dim == 2
    g = flat.goals(1.0, (0.1, 0.0, 0.2), H=H, dt=DT)
    assert g.shape == (H + 1, 2) and g.dtype == np.float64
    sloped = GoalPlanner(ref, slope_fn=lambda x, y, yaw: np.zeros_like(x))
    assert sloped.goal_dim == 3
    assert sloped.goals(1.0, np.array([0.1, 0.0, 0.2]), H=H, dt=DT).shape == (H + 1, 3)
    padded = GoalPlanner(ref, goal_dim=3)
    g3 = padded.goals(1.0, (0.1, 0.0, 0.2), H=H, dt=DT)
    np.testing.assert_array_equal(g3[:, :2], g)
    np.testing.assert_array_equal(g3[:, 2], 0.0)


def test_goals_follow_the_reference_curvature_when_on_it():
    ref = Lemniscate()
    planner = GoalPlanner(ref)
    H = 80
    for t in (0.0, 5.0, 10.0, 17.3, 31.0):
        p = ref.sample(t)
        g = planner.goals(t, (p.x, p.y, p.psi), H=H, dt=DT)
        _, _, _, v_ref, w_ref = ref.at(t + np.arange(H + 1) * DT)
        # Zero-order hold drifts off the smooth curve by O(dt^2) per knot, which
        # the feedback corrects; the goals stay on v_ref, w_ref.
        np.testing.assert_allclose(g[:, 0], v_ref, atol=2e-3)
        np.testing.assert_allclose(g[:, 1], w_ref, atol=2e-3)
        assert g[0, 0] == pytest.approx(v_ref[0], abs=1e-12)
        assert g[0, 1] == pytest.approx(w_ref[0], abs=1e-12)


def test_plan_is_kanayama_along_the_predicted_unicycle():
    ref = Lemniscate()
    planner = GoalPlanner(ref)
    H = 60
    plan = planner.plan(3.0, (0.4, -0.3, 1.0), H=H, dt=DT)
    # Each goal row is the (vectorised) law at the predicted pose ...
    v, w = Kanayama().control(plan.poses, plan.refs)
    np.testing.assert_allclose(plan.goals[:, 0], v, atol=1e-12)
    np.testing.assert_allclose(plan.goals[:, 1], w, atol=1e-12)
    # ... and each predicted pose is the exact arc of the previous goal.
    for k in range(H):
        nxt = unicycle_step(plan.poses[k], plan.goals[k, 0], plan.goals[k, 1], DT)
        np.testing.assert_allclose(plan.poses[k + 1], nxt, atol=1e-12)
    np.testing.assert_allclose(plan.poses[0], (0.4, -0.3, 1.0))
    np.testing.assert_allclose(
        plan.refs, np.stack(ref.at(3.0 + np.arange(H + 1) * DT), -1)
    )
    # the control loop's goals() are the plan's goals, bit for bit
    np.testing.assert_array_equal(
        planner.goals(3.0, (0.4, -0.3, 1.0), H=H, dt=DT), plan.goals
    )


def test_goal_planner_clips_to_goal_ranges():
    ref = Lemniscate()
    planner = GoalPlanner(ref, v_range=(0.0, 1.0), w_range=(-1.2, 1.2))
    g = planner.goals(0.0, (3.0, 3.0, 2.5), H=40, dt=DT)  # far off: large commands
    assert g[:, 0].min() >= 0.0 and g[:, 0].max() <= 1.0
    assert np.abs(g[:, 1]).max() <= 1.2
    assert np.isclose(np.abs(g[:, 1]).max(), 1.2)
    both = GoalPlanner(ref, kanayama=Kanayama(v_range=(0.1, 0.5)), v_range=(0.0, 1.0))
    gb = both.goals(0.0, (3.0, 3.0, 2.5), H=40, dt=DT)
    assert gb[:, 0].min() >= 0.1 and gb[:, 0].max() <= 0.5
    with pytest.raises(ValueError, match="do not overlap"):
        GoalPlanner(ref, kanayama=Kanayama(v_range=(0.0, 0.2)), v_range=(0.5, 1.0))


def test_slope_column_uses_slope_fn_in_degrees():
    calls = []

    def slope_fn(x, y, yaw):
        calls.append(x.shape)
        return np.radians(10.0) * np.cos(yaw) + 0.01 * x  # radians

    ref = Lemniscate()
    planner = GoalPlanner(ref, slope_fn=slope_fn)
    plan = planner.plan(2.0, (0.2, 0.1, -0.3), H=30, dt=DT)
    assert calls == [(31,)]  # one vectorised call per cycle
    x, _, yaw = plan.poses.T
    np.testing.assert_allclose(
        plan.goals[:, 2], np.degrees(np.radians(10.0) * np.cos(yaw) + 0.01 * x)
    )
    flat = GoalPlanner(ref).goals(2.0, (0.2, 0.1, -0.3), H=30, dt=DT)
    np.testing.assert_array_equal(plan.goals[:, :2], flat)


def test_goal_planner_bad_input():
    planner = GoalPlanner(Lemniscate())
    with pytest.raises(ValueError, match="horizon H"):
        planner.goals(0.0, (0, 0, 0), H=0, dt=DT)
    with pytest.raises(ValueError, match="horizon H"):
        planner.goals(0.0, (0, 0, 0), H=2.5, dt=DT)
    with pytest.raises(ValueError, match="horizon H"):
        planner.goals(0.0, (0, 0, 0), H=math.nan, dt=DT)
    with pytest.raises(ValueError, match="dt"):
        planner.goals(0.0, (0, 0, 0), H=10, dt=0.0)
    with pytest.raises(ValueError, match="dt"):
        planner.goals(0.0, (0, 0, 0), H=10, dt=-0.01)
    with pytest.raises(ValueError, match="dt"):
        planner.goals(0.0, (0, 0, 0), H=10, dt=math.inf)
    with pytest.raises(ValueError, match="pose must be finite"):
        planner.goals(0.0, (0.0, np.nan, 0.0), H=10, dt=DT)
    with pytest.raises(ValueError, match="pose must be finite"):
        planner.goals(0.0, np.array([np.inf, 0.0, 0.0]), H=10, dt=DT)
    with pytest.raises(ValueError, match="shape"):
        planner.goals(0.0, (0.0, 0.0), H=10, dt=DT)
    with pytest.raises(ValueError, match="t must be finite"):
        planner.goals(math.nan, (0, 0, 0), H=10, dt=DT)
    with pytest.raises(ValueError, match="goal_dim=2"):
        GoalPlanner(Lemniscate(), slope_fn=lambda x, y, yaw: x, goal_dim=2)
    bad_slope = GoalPlanner(Lemniscate(), slope_fn=lambda x, y, yaw: np.zeros(3))
    with pytest.raises(ValueError, match="slope_fn returned shape"):
        bad_slope.goals(0.0, (0, 0, 0), H=10, dt=DT)


def test_goal_planner_first_goal_drives_the_unicycle_onto_the_reference():
    ref = Lemniscate()
    planner = GoalPlanner(ref)
    run = simulate_unicycle(planner, None, (0.3, -0.4, math.radians(30.0)), ref.T, DT)
    direct = simulate_unicycle(
        Kanayama(), ref, (0.3, -0.4, math.radians(30.0)), ref.T, DT
    )
    np.testing.assert_allclose(run.poses, direct.poses, atol=1e-9)
    assert run.position_error[-1] < 0.02
