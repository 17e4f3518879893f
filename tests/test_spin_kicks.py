"""Spin kicks in training: the plant's spin impulse, the kick schedule, the run."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from gcmpc.diablo.kinematics import WHEEL_RADIUS
from gcmpc.diablo.plant import DiabloPlant
from gcmpc.diablo.task import SpinKicks
from gcmpc.diablo.training import DiabloTrainConfig
from gcmpc.task import episode_rng
from gcmpc.train import train
from tests.test_train import tiny


def _world_yaw_rate(p: DiabloPlant) -> float:
    rot = p.data.xmat[p._body].reshape(3, 3)
    return float((rot @ p.data.qvel[3:6])[2])


def _wheel_ground_speeds(p: DiabloPlant) -> np.ndarray:
    """Each wheel's slip: its centre's speed along the heading minus r x its spin
    (zero when it rolls)."""
    m, d = p.model, p.data
    rot = d.xmat[p._body].reshape(3, 3)
    fwd = rot[:2, 0] / np.linalg.norm(rot[:2, 0])
    out = []
    for side in ("left", "right"):
        b = m.body(f"{side}_wheel").id
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, b, vel, 0)
        centre = float(vel[3:5] @ fwd)
        spin = d.qvel[m.jnt_dofadr[m.joint(f"{side}_wheel").id]]
        # the wheel joint's rate is relative to the shank, which barely turns here
        out.append(centre - WHEEL_RADIUS * spin)
    return np.array(out)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0])
def test_a_spin_turns_the_base_and_the_wheels_roll_with_it(yaw):
    p = DiabloPlant()
    p.reset((0.3, -0.2, yaw))
    p.step(200)  # settle on the ground
    w0 = _world_yaw_rate(p)
    slip0 = _wheel_ground_speeds(p)
    p.spin(6.0)
    assert _world_yaw_rate(p) == pytest.approx(w0 + 6.0, abs=1e-6)
    # the wheels turn by what rolling on the new path needs: no added slip
    # (a base turned alone would drag each wheel at 6 x 0.246 = 1.5 m/s)
    np.testing.assert_allclose(_wheel_ground_speeds(p), slip0, atol=0.02)


class _FakePlant:
    def __init__(self):
        self.time = 0.0
        self.spins: list[float] = []

    def spin(self, w: float) -> None:
        self.spins.append(w)


def _kicks_over(period: float, seed: int = 3) -> tuple[list, list]:
    kicks = SpinKicks(episode_rng(seed, 0, 4), 8.0, 2.0)
    p = _FakePlant()
    while p.time < 60.0:
        kicks(p)
        p.time += period
    return kicks.kicks, p.spins


def test_kicks_are_a_seeded_schedule_that_does_not_depend_on_the_call_rate():
    a, spins = _kicks_over(0.01)
    b, _ = _kicks_over(0.005)
    assert [w for _, w in a] == spins == [w for _, w in b]
    np.testing.assert_allclose([t for t, _ in a], [t for t, _ in b], atol=0.011)
    ws = np.array(spins)
    assert np.all(np.abs(ws) <= 8.0) and ws.min() < 0 < ws.max()
    # a Poisson process of mean interval 2 s after the first 2 s: about 29 in 60 s
    assert 15 <= len(a) <= 45 and a[0][0] >= 2.0
    assert [w for _, w in _kicks_over(0.01, seed=4)[0]] != spins


def test_draws_carry_kicks_only_when_asked():
    plain = DiabloTrainConfig(task="slope").make_task()
    assert plain.draw_episode(0, 1, dr=True).disturb is None
    kicked = DiabloTrainConfig(task="slope", spin_kick=8.0).make_task()
    d = kicked.draw_episode(0, 1, dr=True)
    assert isinstance(d.disturb, SpinKicks) and d.disturb.max_rate == 8.0
    np.testing.assert_array_equal(d.goal, plain.draw_episode(0, 1, dr=True).goal)
    with pytest.raises(ValueError, match="spin_kick must be >= 0"):
        DiabloTrainConfig(spin_kick=-1.0)
    with pytest.raises(ValueError, match="spin_kick_every_s must be > 0"):
        DiabloTrainConfig(spin_kick=2.0, spin_kick_every_s=0.0)


def test_training_kicks_the_plant(tmp_path):
    """Same seed, same episode: the kicked run's yaw rate follows the plain run's
    until the first kick, and jumps by the first drawn kick there."""
    traces, rows = {}, {}
    for name, kick in (("plain", 0.0), ("kicked", 5.0)):
        cfg = tiny(episodes=1, episode_s=0.6, spin_kick=kick, spin_kick_every_s=0.1)
        rates: list[float] = []
        tr = train(
            cfg.make_task(),
            cfg,
            tmp_path / name,
            on_cycle=lambda k, p, rates=rates: rates.append(_world_yaw_rate(p)),
        )
        traces[name] = np.array(rates)
        rows[name] = tr.log[0]
    # the schedule the kicked episode drew (the same stream, the same cycle times)
    expect = SpinKicks(episode_rng(cfg.seed, 0, 4), 5.0, 0.1)
    fake = _FakePlant()
    for k in range(len(traces["kicked"])):
        fake.time = (k + 1) * cfg.controller.control_period
        expect(fake)
    assert len(expect.kicks) >= 2
    n = min(len(t) for t in traces.values())  # an episode ends at a fall
    diff = traces["kicked"][:n] - traces["plain"][:n]
    first = int(np.flatnonzero(np.abs(diff) > 1e-9)[0])
    t1, w1 = expect.kicks[0]
    assert first == round(t1 / cfg.controller.control_period) - 1
    assert diff[first] == pytest.approx(w1, abs=0.05)
    # the training log says what was given
    assert "spin_kicks" not in rows["plain"]
    assert rows["kicked"]["spin_kicks"] == len(expect.kicks)
    assert rows["kicked"]["max_spin_kick"] == max(abs(w) for _, w in expect.kicks)
