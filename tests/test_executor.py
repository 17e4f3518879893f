"""Executors: results in input order, and the same trials give the same results
in this process, in spawned processes and on Ray (a local Ray instance)."""

import operator

import numpy as np
import pytest

from gcmpc.diablo.controller import ControllerConfig
from gcmpc.executor import LocalExecutor, make_executor
from gcmpc.experiments import e4
from gcmpc.experiments.trials import Trial, run_trial
from gcmpc.loop import SimConfig


def _tiny_trials(value_path=None):
    ccfg = ControllerConfig(horizon=8, num_samples=6, model_dt=0.0025)
    sim = SimConfig(duration_s=0.15)
    course = e4.course(short=True)
    return [
        Trial("e4", name, 0, "ramps", ccfg, sim, value_path=path, terrain=course)
        for name, path in (("proposed", value_path), ("mpc", None))
    ]


def _same(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x["method"], x["index"], x["seed"]) == (
            y["method"],
            y["index"],
            y["seed"],
        )
        assert x["metrics"] == y["metrics"]
        for k in x["trace"]:
            np.testing.assert_array_equal(x["trace"][k], y["trace"][k], err_msg=k)


@pytest.fixture
def slope_value(tmp_path, make_value):
    return make_value(tmp_path / "slope_dr.npz", "slope", 8, model_dt=0.0025)


def test_local_executor_keeps_input_order_and_reports_each_result():
    seen = []
    for workers in (1, 2):
        out = LocalExecutor(workers).map(
            operator.neg, [3, 1, 2], on_result=lambda i, r: seen.append((i, r))
        )
        assert out == [-3, -1, -2]
    assert sorted(seen) == sorted([(0, -3), (1, -1), (2, -2)] * 2)
    with pytest.raises(ValueError, match="workers must be >= 1"):
        LocalExecutor(0)


@pytest.mark.slow
def test_local_processes_give_the_results_of_this_process(slope_value):
    trials = _tiny_trials(slope_value)
    inline = LocalExecutor(1).map(run_trial, trials)
    pooled = LocalExecutor(2).map(run_trial, trials)
    _same(inline, pooled)
    # the seed differs between methods, so the two trials are not copies
    assert inline[0]["seed"] != inline[1]["seed"]


@pytest.mark.slow
def test_ray_local_gives_the_results_of_local_processes(slope_value):
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'gcmpc[ray]')")
    trials = _tiny_trials(slope_value)
    local = LocalExecutor(2).map(run_trial, trials)
    with make_executor(ray="local", workers=2) as ex:
        assert ex.name == "ray (local)"
        remote = ex.map(run_trial, trials)
    _same(local, remote)


def test_ray_missing_is_one_sentence(monkeypatch):
    import builtins

    real = builtins.__import__

    def fake(name, *a, **k):
        if name == "ray":
            raise ImportError("no ray")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(ValueError, match=r"pip install 'gcmpc\[ray\]'"):
        make_executor(ray="local")


def test_a_failed_trial_stops_the_pool_without_waiting_for_the_others():
    import multiprocessing
    import time

    t0 = time.monotonic()
    with pytest.raises(TypeError):
        # the second item fails at once; the first would sleep for two minutes
        LocalExecutor(2).map(time.sleep, [120.0, "not a number"])
    assert time.monotonic() - t0 < 60.0
    assert multiprocessing.active_children() == []
