"""The Diablo task's cost, observation and tip-over test against hand values."""

import math

import numpy as np
import pytest

from gcmpc.diablo.cost import (
    OBS_DIM,
    TASK_SENSORS,
    CostConfig,
    SensorLayout,
    base_height_above_wheels,
    dist,
    fallen,
    forward_speed,
    observation,
    quat_to_rpy,
    stage_cost,
    stage_cost_terms,
    tilt,
    yaw_rate,
)


def _layout() -> SensorLayout:
    slots, adr = {}, 0
    for name, size in TASK_SENSORS.items():
        slots[name] = (adr, size)
        adr += size
    return SensorLayout(slots=slots, nsensordata=adr)


def _sd(layout, **values):
    sd = np.zeros(layout.nsensordata)
    sd[layout.slots["base_quat"][0]] = 1.0
    for name, v in values.items():
        a, n = layout.slots[name]
        sd[a : a + n] = v
    return sd


def _quat_z(yaw):
    return [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]


def test_dist_matches_hand_values():
    assert dist(np.array(1.0), np.array(1.0), 5.0) == 0.0
    assert dist(np.array(0.5), np.array(0.0), 5.0) == pytest.approx(1 - math.exp(-1.25))
    assert dist(np.array(-2.0), np.array(2.0), 5.0) == pytest.approx(1 - math.exp(-80))


def test_speed_yaw_rate_height_by_hand():
    L = _layout()
    yaw = math.radians(30)
    sd = _sd(
        L,
        base_quat=_quat_z(yaw),
        base_linvel=[math.cos(yaw) * 0.8, math.sin(yaw) * 0.8, 0.0],
        base_gyro=[0.0, 0.0, 0.7],
        base_pos=[1.0, 2.0, 0.35],
        left_axle_pos=[1.0, 2.2, 0.09],
        right_axle_pos=[1.0, 1.8, 0.11],
    )
    assert forward_speed(L, sd) == pytest.approx(0.8)
    assert yaw_rate(L, sd) == pytest.approx(0.7)
    assert base_height_above_wheels(L, sd) == pytest.approx(0.25)
    assert tilt(L, sd) == pytest.approx(0.0, abs=1e-7)


def test_yaw_rate_of_a_pitched_base():
    # pitched by 90 deg about y: body x points down (-z world), so a gyro about
    # body x is a world yaw rate of -gx.
    L = _layout()
    q = [math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0]
    sd = _sd(L, base_quat=q, base_gyro=[0.5, 0.0, 0.0])
    assert yaw_rate(L, sd) == pytest.approx(-0.5)
    assert tilt(L, sd) == pytest.approx(math.pi / 2)


def test_quat_to_rpy_round_trip():
    rng = np.random.default_rng(0)
    rpy = rng.uniform([-1, -1.2, -3], [1, 1.2, 3], size=(50, 3))
    r, p, y = rpy.T
    cr, sr, cp, sp, cy, sy = (
        np.cos(r / 2),
        np.sin(r / 2),
        np.cos(p / 2),
        np.sin(p / 2),
        np.cos(y / 2),
        np.sin(y / 2),
    )
    q = np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )
    np.testing.assert_allclose(quat_to_rpy(q), rpy, atol=1e-12)


def test_observation_layout_by_hand():
    L = _layout()
    yaw = math.pi / 2
    sd = _sd(
        L,
        base_quat=_quat_z(yaw),
        base_pos=[0, 0, 0.3],
        left_axle_pos=[0, 0.25, 0.1],
        right_axle_pos=[0, -0.25, 0.1],
        base_linvel=[0.0, 1.0, 0.1],  # heading +y: forward 1 m/s
        left_axle_linvel=[0.0, 0.5, 0.0],
        right_axle_linvel=[0.0, 0.5, 0.0],
        base_gyro=[0.1, 0.2, 0.3],
        left_r=0.2,
        left_theta=0.05,
        right_r=0.21,
        right_theta=-0.05,
        left_r_vel=1.0,
        left_theta_vel=2.0,
        right_r_vel=3.0,
        right_theta_vel=4.0,
        left_wheel_vel=5.0,
        right_wheel_vel=6.0,
    )
    o = observation(L, sd)
    assert o.shape == (OBS_DIM,) == (20,)
    expect = [
        0.2,
        0.5,
        0.0,
        0.1,
        0.0,
        0.0,
        yaw,
        0.1,
        0.2,
        0.3,
        0.2,
        0.05,
        0.21,
        -0.05,
        1,
        2,
        3,
        4,
        5,
        6,
    ]
    np.testing.assert_allclose(o, expect, atol=1e-12)
    # batched over leading axes, with an out buffer
    batch = np.broadcast_to(sd, (3, 4, sd.size))
    out = np.empty((3, 4, 20))
    observation(L, batch, out=out)
    np.testing.assert_allclose(out, np.broadcast_to(o, (3, 4, 20)))


def test_cost_config_validation():
    with pytest.raises(ValueError, match="control_cost"):
        CostConfig(control_cost="quadratic")
    with pytest.raises(ValueError, match="w_v"):
        CostConfig(w_v=-1.0)
    with pytest.raises(ValueError, match="z_fall"):
        CostConfig(z_fall=0.3, z_th=0.1)


def test_running_cost_is_the_stage_cost_plus_the_chosen_control_term():
    """``DiabloTask.running_cost`` (MPPI's cost, K x H): the stage cost of
    x_0..x_{H-1} against g_0..g_{H-1}, plus the control term of the cost config."""
    from gcmpc.diablo.task import DiabloTask
    from gcmpc.mppi import RolloutBatch, noise_cost

    rng = np.random.default_rng(0)
    K, H, nu = 3, 4, 6
    task = DiabloTask(kind="flat")
    L = task.layout
    sd = np.zeros((K, H + 1, L.nsensordata))
    sd[..., L.slots["base_quat"][0]] = 1.0
    z_base = L.slots["base_pos"][0] + 2
    sd[..., L.slots["base_linvel"][0]] = rng.uniform(0, 1, (K, H + 1))
    sd[..., z_base] = 0.4
    goals = np.column_stack([rng.uniform(0, 1, H + 1), np.zeros(H + 1)])
    # the last knot's state and goal are the terminal value's, not the running cost's
    sd[:, -1, z_base] = 0.0
    goals[-1] = 1e3
    noise = rng.normal(size=(K, H, nu))
    nominal = rng.normal(size=(H, nu))
    batch = RolloutBatch(
        states=np.zeros((K, H + 1, 1)),
        sensordata=sd,
        controls=nominal + noise,
        noise=noise,
        nominal=nominal,
        goals=goals,
    )
    stage = task.stage_cost(sd[:, :H], goals[None, :H])
    assert stage.shape == (K, H) and np.all(stage > 0)
    np.testing.assert_array_equal(task.running_cost(batch), stage)

    sigma = np.array(task.sigma)
    pert = DiabloTask(kind="flat", cost=CostConfig(control_cost="perturbation"))
    np.testing.assert_allclose(
        pert.running_cost(batch),
        stage + noise_cost(noise, np.diag(1 / sigma)),
        rtol=1e-12,
    )
    cross = DiabloTask(
        kind="flat",
        cost=CostConfig(control_cost="cross", control_weight=0.5),
        temperature=2.0,
    )
    by_hand = 2.0 * np.sum(nominal[None] / sigma * noise, axis=-1)
    np.testing.assert_allclose(
        cross.running_cost(batch), stage + 0.5 * by_hand, rtol=1e-12
    )
    off = DiabloTask(
        kind="flat", cost=CostConfig(control_cost="cross", control_weight=0)
    )
    np.testing.assert_array_equal(off.running_cost(batch), stage)


def _random_sd(layout, shape, seed=0):
    """Sensor data of random unit base orientations, heights around the stance."""
    rng = np.random.default_rng(seed)
    sd = rng.normal(size=shape + (layout.nsensordata,))
    q = rng.normal(size=shape + (4,))
    a = layout.slots["base_quat"][0]
    sd[..., a : a + 4] = q / np.linalg.norm(q, axis=-1, keepdims=True)
    sd[..., layout.slots["base_pos"][0] + 2] = rng.uniform(0.0, 0.4, size=shape)
    return sd


def test_rows_gather_the_named_entries_as_get_reads_them():
    L = _layout()
    # a rollout batch's sensor data: every other step of a longer buffer
    sd = _random_sd(L, (5, 13))[:, ::2]
    spec = ("base_quat", ("base_pos", 2), ("left_axle_linvel", 0))
    rows = L.rows(sd, spec)
    assert rows.shape == (6,) + sd.shape[:-1] and rows.flags.c_contiguous
    want = [L.get(sd, "base_quat")[..., i] for i in range(4)]
    want += [L.get(sd, "base_pos")[..., 2], L.get(sd, "left_axle_linvel")[..., 0]]
    for row, col in zip(rows, want, strict=True):
        np.testing.assert_array_equal(row, col)
    # one state, and the same spec again (its index made once)
    np.testing.assert_array_equal(L.rows(sd[2, 3], spec), rows[:, 2, 3])


@pytest.mark.parametrize("shape", [(6, 35), (7,), ()])
def test_stage_cost_and_fall_test_are_their_terms_of_the_named_functions(shape):
    """The running cost reads its sensors in one gather: the same numbers as the
    terms' own functions give, on a batch, a row of end states and one state."""
    L, cfg = _layout(), CostConfig()
    sd = _random_sd(L, shape, seed=1)
    goals = np.random.default_rng(2).normal(size=shape + (3,))
    want = cfg.w_v * dist(forward_speed(L, sd), goals[..., 0], cfg.beta_v)
    want += cfg.w_w * dist(yaw_rate(L, sd), goals[..., 1], cfg.beta_w)
    want += cfg.w_tip * (base_height_above_wheels(L, sd) < cfg.z_th)
    np.testing.assert_array_equal(stage_cost(L, sd, goals, cfg), want)
    # its terms, one by one, as the episode metrics split it
    speed, turn, tip = stage_cost_terms(L, sd, goals, cfg)
    np.testing.assert_array_equal(
        speed, cfg.w_v * dist(forward_speed(L, sd), goals[..., 0], cfg.beta_v)
    )
    np.testing.assert_array_equal(
        turn, cfg.w_w * dist(yaw_rate(L, sd), goals[..., 1], cfg.beta_w)
    )
    np.testing.assert_array_equal(
        tip, cfg.w_tip * (base_height_above_wheels(L, sd) < cfg.z_th)
    )
    down = fallen(L, sd, cfg)
    np.testing.assert_array_equal(
        down, (base_height_above_wheels(L, sd) < cfg.z_fall) | (tilt(L, sd) > 1.0)
    )
    assert 0 < np.mean(down) < 1 or shape == ()


def test_fall_test_at_the_tilt_bound():
    """Tilted just short of ``max_tilt`` stands, just past it has fallen, and
    upside down too (the tilt's cosine -1)."""
    L, cfg = _layout(), CostConfig()
    tilts = cfg.max_tilt + np.array([-1e-9, 1e-9, math.pi - cfg.max_tilt])
    q = np.zeros((3, 4))
    q[:, 0], q[:, 1] = np.cos(tilts / 2), np.sin(tilts / 2)  # about x
    sd = np.stack([_sd(L, base_quat=qi, base_pos=[0, 0, 0.3]) for qi in q])
    np.testing.assert_array_equal(fallen(L, sd, cfg), [False, True, True])
