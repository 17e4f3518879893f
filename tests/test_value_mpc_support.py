"""The value MPC's pessimism towards unfamiliar terminal states (support_z) and the
training run's observation support."""

from __future__ import annotations

import numpy as np
import pytest

from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.plant import DiabloPlant
from gcmpc.value.buffer import RunningStats
from gcmpc.value_mpc import ValueMPC


def test_running_stats_are_exact():
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, size=(500, 4))
    st = RunningStats(4)
    for row in x:
        st.add(row)
    np.testing.assert_allclose(st.mean, x.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(st.std, x.std(axis=0), rtol=1e-12)
    again = RunningStats(4)
    again.load_dict(st.to_dict())
    assert again.count == 500
    np.testing.assert_array_equal(again.std, st.std)


class Constant:
    """A value of 1 everywhere."""

    def __call__(self, obs, goal):
        return np.ones(obs.shape[0])


def test_end_states_outside_the_support_get_the_largest_value():
    cfg = ControllerConfig(horizon=5, num_samples=6, nthread=0, support_z=3.0)
    task = cfg.task("flat")
    state = DiabloPlant(None).mpc_state().copy()
    wide_support = {
        "mean": np.zeros(task.obs_dim).tolist(),
        "std": np.full(task.obs_dim, 1e3).tolist(),
    }
    with ValueMPC(task, cfg, value=Constant(), support=wide_support) as wide:
        wide.act(state, np.zeros((6, 2)))
        batch = wide.mppi.batch
        v = wide._terminal(batch)
        assert np.all(v == 1.0)  # every end state is familiar
        o = task.observation(batch.sensordata[:, -1])
        # the same states against a support none of them lies in: all the worst
        narrow = {
            "mean": (o.mean(axis=0) + 1.0).tolist(),
            "std": np.full(task.obs_dim, 1e-3).tolist(),
        }
    with ValueMPC(task, cfg, value=Constant(), support=narrow) as tight:
        tight.act(state, np.zeros((6, 2)))
        v = tight._terminal(tight.mppi.batch)
        assert np.all(v == tight.value_max)


def test_support_z_needs_a_support():
    cfg = ControllerConfig(horizon=5, num_samples=6, nthread=0, support_z=3.0)
    with pytest.raises(ValueError, match="obs_support"):
        ValueMPC(cfg.task("flat"), cfg, value=Constant())
    with pytest.raises(ValueError, match="support_z"):
        ControllerConfig(support_z=-1.0)


def test_a_soft_bound_ranks_the_end_states_outside_by_how_far_out_they_are():
    hard = ControllerConfig(horizon=5, num_samples=6, nthread=0, support_z=1.0)
    soft = ControllerConfig(
        horizon=5, num_samples=6, nthread=0, support_z=1.0, support_width=2.0
    )
    task = hard.task("flat")
    state = DiabloPlant(None).mpc_state().copy()
    plain = ControllerConfig(horizon=5, num_samples=6, nthread=0)
    with ValueMPC(task, plain, value=Constant()) as probe:
        probe.act(state, np.zeros((6, 2)))
        batch = probe.mppi.batch
        o = task.observation(batch.sensordata[:, -1]).copy()
    # a support centred on the first end state, one feature's std set so that
    # the end states lie 0, ..., 5 stds past the bound of 1 std in that feature
    f = int(np.argmax(np.ptp(o, axis=0)))
    spread = np.abs(o[:, f] - o[0, f])
    mean = o[0].copy()
    std = np.full(task.obs_dim, 1e6)
    std[f] = spread.max() / 6.0
    support = {"mean": mean.tolist(), "std": std.tolist()}
    excess = np.maximum(spread / std[f] - 1.0, 0.0)
    with ValueMPC(task, soft, value=Constant(), support=support) as mpc:
        v = mpc._terminal(batch)
        # each 2 stds past the bound add T / gamma^H to V: the weight over e
        per_std = soft.temperature / (2.0 * mpc.mppi.terminal_discount)
        np.testing.assert_allclose(v, np.minimum(1.0 + per_std * excess, mpc.value_max))
        assert np.all(v[excess == 0] == 1.0)
        assert np.all(v[excess > 0] > 1.0)
    with ValueMPC(task, hard, value=Constant(), support=support) as mpc:
        v = mpc._terminal(batch)
        assert np.all(v[excess > 0] == mpc.value_max)
        assert np.all(v[excess == 0] == 1.0)


def test_a_soft_bound_needs_the_bound():
    with pytest.raises(ValueError, match="support_z"):
        ControllerConfig(support_width=1.0)
    with pytest.raises(ValueError, match="support_width"):
        ControllerConfig(support_z=4.0, support_width=-1.0)


def test_the_shipped_flat_value_runs_with_its_soft_guard_in_a_grid_evaluation():
    from gcmpc.diablo.values import shipped_value, spec_from_checkpoint
    from gcmpc.evaluate import evaluate

    spec = spec_from_checkpoint(shipped_value("flat"), episode_s=0.05)
    assert (spec.controller.support_z, spec.controller.support_width) == (4.0, 0.25)
    res = evaluate(spec, spec.task.eval_goals()[:1], workers=1)
    assert res["n"] == 1 and not res["points"][0]["fell"]


def test_a_training_run_refuses_the_support_guard():
    from gcmpc.train import TrainConfig

    with pytest.raises(ValueError, match="gcmpc value VALUE --set support_z"):
        TrainConfig(controller=ControllerConfig(support_z=4.0))
