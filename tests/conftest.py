"""Shared test fixtures, and the loader of the benchmark scripts under test."""

import importlib.util
from pathlib import Path

import pytest

#: the benchmark scripts (``python benchmarks/NAME.py``), not a package
BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def load_benchmark(name: str):
    """``benchmarks/<name>.py`` as a module of that name, for its tests."""
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """One torch thread in every test process, as ``gcmpc.train.train`` sets: with
    parallel workers, torch's default of one thread per core oversubscribes the
    machine (and a test's speed would depend on whether a training test ran
    before it in the same process)."""
    try:
        import torch
    except ImportError:
        yield
        return
    torch.set_num_threads(1)
    yield


@pytest.fixture
def make_value():
    """``make_value(path, task, horizon, *, model_dt, train_config) -> str``: a
    random-weight value checkpoint with complete metadata, for tests that need one
    on disk but not a trained one."""
    from gcmpc.diablo.cost import OBS_NAMES
    from gcmpc.value import ValueNet, checkpoint_metadata, save_checkpoint

    def make(path, task, horizon, *, model_dt=0.005, train_config=None) -> str:
        goal_dim = 3 if task == "slope" else 2
        meta = checkpoint_metadata(
            robot="diablo",
            task=task,
            obs_layout=OBS_NAMES,
            goal_layout=["v", "w", "alpha_deg"][:goal_dim],
            goal_ranges=[[0, 1], [-1.2, 1.2], [-25, 25]][:goal_dim],
            horizon=horizon,
            model_dt=model_dt,
            control_period=0.01,
            gamma=0.99,
            train_config=train_config or {},
        )
        net = ValueNet(goal_dim=goal_dim, seed=0)
        return str(save_checkpoint(path, net, meta))

    return make
