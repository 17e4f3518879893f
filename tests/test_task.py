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
    forward_speed,
    observation,
    quat_to_rpy,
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
