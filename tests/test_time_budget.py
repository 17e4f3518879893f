"""A cycle's time budget on the Diablo's value MPC: a partial batch of rollouts
runs through the task's running cost and the terminal value, and the CLI sets it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gcmpc.cli import build_parser
from gcmpc.commands.track import resolve
from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.plant import DiabloPlant
from gcmpc.diablo.values import load_value, shipped_value
from gcmpc.loop import (
    NEXT_BUDGET_FRACTION,
    REALTIME_BUDGET_FRACTION,
    REALTIME_MISS_RATE,
)
from gcmpc.value_mpc import ValueMPC


def test_a_spent_budget_runs_the_value_on_the_first_batch():
    trained = load_value(shipped_value("flat"), kind="flat", max_batch=30)
    base = replace(trained.controller, horizon=8, num_samples=12, seed=2, nthread=2)
    plant = DiabloPlant()
    plant.reset()
    state = plant.mpc_state()
    goals = np.tile([0.5, 0.0], (base.horizon + 1, 1))
    task = base.task("flat")
    full = ValueMPC(task, base, value=trained.value, support=trained.support)
    cut = ValueMPC(
        task,
        replace(base, time_budget=1e-9, budget_batches=4),
        value=trained.value,
        support=trained.support,
    )
    with full, cut:
        _, a = full.act(state, goals)
        _, b = cut.act(state, goals)
    assert a.samples == 12 and b.samples == 3
    # the first three rollouts are the same in both, and so are their costs,
    # the terminal value's included
    np.testing.assert_allclose(b.sample_costs, a.sample_costs[:3], rtol=1e-12)
    assert b.weights.shape == (3,) and b.weights.sum() == pytest.approx(1.0)


def test_time_budget_flag_and_validation():
    cfg = resolve(
        build_parser().parse_args(
            ["track", "--no-video", "--realtime", "--time-budget-ms", "8"]
        )
    )[0]
    assert cfg.controller.time_budget == pytest.approx(0.008)
    assert cfg.controller.mppi_config().time_budget == pytest.approx(0.008)
    with pytest.raises(ValueError, match="time_budget"):
        ControllerConfig(time_budget=0.0)
    with pytest.raises(ValueError, match="budget_batches"):
        ControllerConfig(budget_batches=0)
    with pytest.raises(ValueError, match="--time-budget-ms"):
        resolve(build_parser().parse_args(["track", "--time-budget-ms", "-1"]))
    sized = resolve(
        build_parser().parse_args(["track", "--no-video", "--budget-mode", "sized"])
    )[0].controller
    assert sized.budget_mode == sized.mppi_config().budget_mode == "sized"
    with pytest.raises(ValueError, match="budget_mode"):
        ControllerConfig(budget_mode="late")


def test_realtime_runs_get_a_budget_unless_told_otherwise(tmp_path):
    def controller(*argv):
        args = build_parser().parse_args(["track", "--no-video", *argv])
        return resolve(args)[0].controller

    period = controller().control_period
    assert controller().time_budget is None  # lock-step: every rollout
    assert controller().budget_miss_rate is None
    # the default latency, "next": commands due a whole period later, a budget
    # of 0.9 periods; with the others, 0.8
    assert controller("--realtime").time_budget == pytest.approx(
        NEXT_BUDGET_FRACTION * period
    )
    assert controller("--realtime").budget_miss_rate == REALTIME_MISS_RATE
    assert controller("--realtime", "--latency", "hold").time_budget == pytest.approx(
        REALTIME_BUDGET_FRACTION * period
    )
    # a fixed delay: the plant never sees the compute time, every rollout runs
    fixed = controller("--delay-ms", "8")
    assert (fixed.time_budget, fixed.budget_miss_rate) == (None, None)
    sim = resolve(build_parser().parse_args(["track", "--delay-ms", "8"]))[0].sim
    assert (sim.realtime, sim.delay_ms) == (True, 8.0)
    with pytest.raises(ValueError, match="--delay-ms"):
        resolve(build_parser().parse_args(["track", "--delay-ms", "-2"]))
    told = controller("--realtime", "--budget-miss-rate", "0", "--time-budget-ms", "9")
    assert (told.budget_miss_rate, told.time_budget) == (None, pytest.approx(0.009))
    assert controller("--realtime", "--time-budget-ms", "0").time_budget is None
    cfg = tmp_path / "c.toml"
    cfg.write_text("[controller]\ntime_budget = 0.006\n[sim]\nrealtime = true\n")
    assert controller("--config", str(cfg)).time_budget == pytest.approx(0.006)


def test_realtime_runs_plan_over_the_values_realtime_horizon(tmp_path):
    from gcmpc.diablo.values import set_run_settings

    value = tmp_path / "slope.npz"
    set_run_settings(shipped_value("slope_dr"), {"realtime_horizon": 20}, out=value)

    def horizon(*argv):
        args = ["track", "--task", "slope", "--value", str(value), "--no-video"]
        return resolve(build_parser().parse_args([*args, *argv]))[0].controller.horizon

    trained = horizon()
    assert trained == load_value(value).meta["horizon"] != 20  # lock-step: its own
    assert horizon("--realtime") == 20
    assert horizon("--delay-ms", "9") == 20  # a fixed delay stands for real time
    assert horizon("--realtime", "--horizon", "30") == 30  # a flag wins
    cfg = tmp_path / "c.toml"
    cfg.write_text(f"[controller]\nhorizon = {trained}\n")
    assert horizon("--realtime", "--config", str(cfg)) == trained
    # a value without the setting plans over its own horizon in real time too
    nodr = str(shipped_value("slope_nodr"))
    argv = ["track", "--task", "slope", "--value", nodr, "--realtime", "--no-video"]
    ctrl = resolve(build_parser().parse_args(argv))[0].controller
    assert ctrl.realtime_horizon is None
    assert ctrl.horizon == load_value(nodr).meta["horizon"]
    with pytest.raises(ValueError, match="realtime_horizon"):
        ControllerConfig(realtime_horizon=0)


def test_a_warmed_up_value_mpc_plans_as_a_fresh_one_and_has_its_predictor():
    trained = load_value(shipped_value("flat"), kind="flat", max_batch=30)
    base = replace(trained.controller, horizon=8, num_samples=12, seed=2, nthread=2)
    plant = DiabloPlant()
    plant.reset()
    state = plant.mpc_state().copy()
    goals = np.tile([0.5, 0.0], (base.horizon + 1, 1))
    task = base.task("flat")
    fresh = ValueMPC(task, base, value=trained.value, support=trained.support)
    warm = ValueMPC(task, base, value=trained.value, support=trained.support)
    with fresh, warm:
        warm.warm_up(state + 1e-3, goals[::-1], cycles=3)
        assert warm._predictor is not None  # made before the clock starts
        for _ in range(3):
            u1, a = fresh.act(state, goals)
            u2, b = warm.act(state, goals)
            np.testing.assert_array_equal(u1, u2)
            np.testing.assert_array_equal(a.sample_costs, b.sample_costs)
