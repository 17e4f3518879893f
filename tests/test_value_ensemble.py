"""An ensemble of values as the terminal cost: mean + kappa x std over the members,
and ensembles of checkpoints loaded from one training config."""

from __future__ import annotations

import numpy as np
import pytest

from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.plant import DiabloPlant
from gcmpc.diablo.values import load_value, shipped_value, value_paths
from gcmpc.value_mpc import ValueMPC


class Linear:
    """A value that grows with the end state's first observation feature."""

    def __init__(self, scale: float, offset: float) -> None:
        self.scale, self.offset = scale, offset

    def __call__(self, obs, goal):
        return self.offset + self.scale * np.abs(obs[:, 0])


def _terminal(value, kappa: float) -> tuple[np.ndarray, np.ndarray]:
    cfg = ControllerConfig(horizon=5, num_samples=6, nthread=0, ensemble_kappa=kappa)
    task = cfg.task("flat")
    state = DiabloPlant(None).mpc_state().copy()
    with ValueMPC(task, cfg, value=value) as mpc:
        mpc.act(state, np.zeros((6, 2)))
        batch = mpc.mppi.batch
        v = mpc._terminal(batch).copy()
        o = task.observation(batch.sensordata[:, -1])
    return v, o


@pytest.mark.parametrize("kappa", [0.0, 1.0, 2.5])
def test_an_ensemble_charges_its_members_disagreement(kappa):
    members = [Linear(1.0, 10.0), Linear(3.0, 30.0)]
    v, o = _terminal(members, kappa)
    a, b = (m(o, None) for m in members)
    mean, std = (a + b) / 2, np.abs(a - b) / 2  # the std of two numbers
    np.testing.assert_allclose(v, mean + kappa * std, rtol=1e-12)
    assert np.all(std > 0)  # the members disagree everywhere here


def test_one_member_is_the_value_itself():
    v1, _ = _terminal([Linear(2.0, 5.0)], 1.0)
    v2, _ = _terminal(Linear(2.0, 5.0), 1.0)
    np.testing.assert_array_equal(v1, v2)


def test_ensemble_settings_are_checked():
    with pytest.raises(ValueError, match="ensemble_kappa"):
        ControllerConfig(ensemble_kappa=-1.0)
    cfg = ControllerConfig(horizon=5, num_samples=6, nthread=0)
    with pytest.raises(ValueError, match="at least one member"):
        ValueMPC(cfg.task("flat"), cfg, value=[])
    with pytest.raises(ValueError, match="separated by commas"):
        value_paths("a.npz,,b.npz")


def test_checkpoints_of_different_training_configs_make_no_ensemble():
    slope, flat = shipped_value("slope_dr"), shipped_value("flat")
    both = load_value(f"{slope},{shipped_value('slope_nodr')}", kind="slope")
    assert isinstance(both.value, tuple) and len(both.value) == 2
    assert both.spec == f"{slope},{shipped_value('slope_nodr')}"
    with pytest.raises(ValueError, match="must share"):
        load_value([slope, flat])


def test_members_may_differ_in_their_runs_seed_threads_and_budget(tmp_path, make_value):
    ctrl = {"horizon": 8, "num_samples": 6, "seed": 0, "budget_mode": "sized"}
    a = make_value(tmp_path / "a.npz", "slope", 8, train_config={"controller": ctrl})
    run = {**ctrl, "seed": 1, "nthread": 1, "budget_mode": "batches"}
    b = make_value(tmp_path / "b.npz", "slope", 8, train_config={"controller": run})
    both = load_value(f"{a},{b}", kind="slope")
    assert len(both.value) == 2
    # the budget is the run's that uses the value, not the training run's
    assert both.controller.budget_mode == ControllerConfig.budget_mode
    other = {**ctrl, "temperature": 3.0}
    c = make_value(tmp_path / "c.npz", "slope", 8, train_config={"controller": other})
    with pytest.raises(ValueError, match="temperature 3.0 vs 10.0"):
        load_value(f"{a},{c}", kind="slope")


def test_track_takes_an_ensemble_and_writes_it_back(tmp_path):
    from gcmpc.cli import build_parser
    from gcmpc.commands.track import resolve

    spec = f"{shipped_value('slope_dr')},{shipped_value('slope_nodr')}"
    args = build_parser().parse_args(
        ["track", "--task", "slope", "--value", spec, "--ensemble-kappa", "2"]
    )
    cfg, trained = resolve(args)
    assert cfg.value == spec and cfg.controller.ensemble_kappa == 2.0
    assert len(trained.value) == 2


def test_an_ensemble_runs_with_its_first_members_run_settings(tmp_path, make_value):
    from gcmpc.diablo.values import set_run_settings

    a = make_value(tmp_path / "a.npz", "slope", 8)
    b = make_value(tmp_path / "b.npz", "slope", 8)
    set_run_settings(a, {"temperature": 20.0})
    assert load_value(f"{a},{b}", kind="slope").controller.temperature == 20.0
    assert load_value(f"{b},{a}", kind="slope").controller.temperature == 10.0
