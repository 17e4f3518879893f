"""The plant loop: balance, bit-for-bit repeatability, early stop, constant goals."""

import numpy as np
import pytest

from gcmpc.diablo.controller import ControllerConfig, DiabloMPC
from gcmpc.diablo.plant import DiabloPlant
from gcmpc.loop import ConstantGoal, SimConfig, run_episode

# short horizon and few samples: still balances at 0.3 m/s on flat ground
SMALL = dict(horizon=30, num_samples=16, seed=0)


def _episode(duration_s: float, **kw):
    controller = DiabloMPC(ControllerConfig(**{**SMALL, **kw}))
    try:
        return run_episode(
            DiabloPlant(None),
            controller,
            ConstantGoal([0.3, 0.0]),
            task=controller.task,
            sim=SimConfig(duration_s=duration_s),
        )
    finally:
        controller.close()


def test_flat_episode_balances_and_repeats_bit_for_bit_across_threads():
    a = _episode(2.0, nthread=2)
    b = _episode(2.0, nthread=1)
    assert not a.metrics.fell
    assert a.metrics.cycles == 200
    assert not a.metrics.interrupted
    # every sample is rolled out independently: the thread count and scheduling
    # must not change a single bit
    for name in ("pose", "goals", "actual", "stage_cost"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), name)
    assert a.metrics.cumulative_cost == b.metrics.cumulative_cost
    # it moves forward, roughly at the goal speed
    assert 0.2 < a.pose[-1, 0] < 0.9


def test_stop_ends_the_episode_with_partial_results():
    calls = []

    def stop() -> bool:
        calls.append(1)
        return len(calls) > 5

    controller = DiabloMPC(ControllerConfig(horizon=10, num_samples=8))
    try:
        ep = run_episode(
            DiabloPlant(None),
            controller,
            ConstantGoal([0.0, 0.0]),
            task=controller.task,
            sim=SimConfig(duration_s=1.0),
            stop=stop,
        )
    finally:
        controller.close()
    assert ep.metrics.interrupted
    assert ep.metrics.cycles == 5
    assert len(ep.pose) == 5 and len(ep.compute_ms) == 5
    assert np.isfinite(ep.metrics.cumulative_cost)


def test_constant_goal_repeats():
    dt = 0.01
    g = ConstantGoal([0.4, -0.5]).goals(0.0, None, H=5, dt=dt)
    assert g.shape == (6, 2)
    np.testing.assert_array_equal(g, [[0.4, -0.5]] * 6)
    g3 = ConstantGoal((0.4, -0.5, 10.0))
    assert g3.goal_dim == 3
    np.testing.assert_array_equal(g3.goals(0.0, None, H=3, dt=dt)[:, 2], 10.0)
    for bad in ([], [np.nan, 0.0], [[1.0, 0.0]]):
        with pytest.raises(ValueError, match="goal must be"):
            ConstantGoal(bad)
    with pytest.raises(ValueError, match="horizon H"):
        ConstantGoal([1.0, 0.0]).goals(0.0, None, H=0, dt=dt)
