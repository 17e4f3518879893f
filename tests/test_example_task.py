"""The cart-pole task of examples/goal_conditioned_value.py: shapes, cost range,
fallen test, observation, and a tiny train + evaluate run of the script."""

from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
sys.path.insert(0, str(EXAMPLES))

import goal_conditioned_value as ex  # noqa: E402

from gcmpc.loop import ConstantGoal, SimConfig, run_episode  # noqa: E402
from gcmpc.task import Task  # noqa: E402
from gcmpc.value_mpc import ValueMPC  # noqa: E402


@pytest.fixture
def task() -> ex.CartPoleTask:
    return ex.CartPoleTask()


def random_sensors(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Sensor data (x, theta, xdot, thetadot) over a wide range, fallen included."""
    scale = np.array([3.0, 1.5, 5.0, 10.0])
    return rng.uniform(-1.0, 1.0, shape + (4,)) * scale


def test_task_is_a_task_with_a_goal_space(task):
    assert isinstance(task, Task)
    assert task.obs_dim == 4 and task.goal_space.dim == 1
    assert task.goal_space.ranges == [(-1.0, 1.0)]
    assert task.checkpoint_expect() == {"robot": "cartpole", "task": "cartpole"}
    goals = task.eval_goals()
    assert goals and all(len(g) == 1 and -1.0 <= g[0] <= 1.0 for g in goals)


def test_model_sensors_and_timestep(task):
    m = task.mpc_model(timestep=0.01)
    assert m.opt.timestep == pytest.approx(0.01)
    assert (m.nq, m.nv, m.nu, m.nsensordata) == (2, 2, 1, 4)
    d = mujoco.MjData(m)
    d.qpos[:] = [0.3, -0.2]
    d.qvel[:] = [1.5, 0.7]
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.sensordata, [0.3, -0.2, 1.5, 0.7])
    assert task.mpc_model(timestep=0.005).opt.timestep == pytest.approx(0.005)


def test_stage_cost_shape_and_range(task):
    rng = np.random.default_rng(0)
    sd = random_sensors(rng, (32, 16))
    goals = rng.uniform(-1.0, 1.0, (1, 16, 1))
    c = task.stage_cost(sd, goals)
    assert c.shape == (32, 16)
    assert np.all(c >= 0.0) and np.all(c <= task.max_stage_cost)
    assert task.max_stage_cost == pytest.approx(2.5)
    # a fallen state costs the maximum, whatever the rest
    fell = task.fallen(sd)
    assert fell.any() and (~fell).any()
    np.testing.assert_array_equal(c[fell], task.max_stage_cost)
    assert np.all(c[~fell] < task.max_stage_cost)


def test_stage_cost_zero_at_goal_and_growing_with_distance(task):
    goal = np.array([0.5])
    at_goal = np.array([0.5, 0.0, 0.0, 0.0])
    assert task.stage_cost(at_goal, goal) == pytest.approx(0.0, abs=1e-15)
    dist = np.linspace(0.0, 2.0, 9)
    sd = np.zeros((9, 4))
    sd[:, 0] = goal[0] + dist
    c = task.stage_cost(sd, goal)
    assert np.all(np.diff(c) > 0) and c[-1] < task.w_x
    # a tilted pole and a moving cart cost too
    assert task.stage_cost(np.array([0.5, 0.3, 0.0, 0.0]), goal) > 0.3
    assert task.stage_cost(np.array([0.5, 0.0, 1.0, 0.0]), goal) > 0.1


def test_fallen_beyond_the_angle_either_side(task):
    sd = np.zeros((5, 4))
    sd[:, 1] = [-0.9, -0.79, 0.0, 0.79, 0.9]
    np.testing.assert_array_equal(task.fallen(sd), [True, False, False, False, True])
    assert task.fallen(sd[None]).shape == (1, 5)


def test_observation_copies_or_writes_into_out(task):
    rng = np.random.default_rng(1)
    sd = random_sensors(rng, (7, 3))
    o = task.observation(sd)
    assert o.shape == (7, 3, 4)
    np.testing.assert_array_equal(o, sd)
    o[...] = 0.0
    assert np.any(sd != 0.0)  # a copy, not a view
    out = np.empty((7, 3, 4))
    assert task.observation(sd, out=out) is out
    np.testing.assert_array_equal(out, sd)
    assert task.achieved(sd).shape == (7, 3, 1)


def test_task_pickles(task):
    back = pickle.loads(pickle.dumps(task))
    sd = np.array([0.1, 0.2, 0.3, 0.4])
    assert back.stage_cost(sd, np.array([0.7])) == task.stage_cost(sd, np.array([0.7]))
    assert back.name == task.name


def test_plain_mpc_keeps_the_pole_up_for_a_second(task):
    cfg = ex.CONTROLLER
    plant = task.make_plant(None, plant_dt=ex.PLANT_DT)
    sim = SimConfig(duration_s=1.0, control_period=cfg.control_period, plant_dt=0.005)
    with ValueMPC(task, cfg) as mpc:
        ep = run_episode(plant, mpc, ConstantGoal([0.5]), task=task, sim=sim)
    m = ep.metrics
    assert not m.fell and m.cycles == 50
    assert 0.0 < m.cumulative_cost <= 50 * task.max_stage_cost
    assert ep.actual.shape == (50, 1)


@pytest.mark.slow
def test_script_trains_and_evaluates_a_tiny_run(tmp_path, capsys):
    # one 0.8 s episode: 40 control cycles, so the value is updated once (at 32)
    res = ex.main(
        [
            "--out",
            str(tmp_path / "run"),
            "--episodes",
            "1",
            "--episode-s",
            "0.8",
            "--goals",
            "0.5",
            "--workers",
            "1",
            "--json",
        ]
    )
    printed = json.loads(capsys.readouterr().out)
    assert printed == res
    assert set(res) == {"task", "train_s", "episodes", "grid"}
    assert res["task"] == "cartpole" and res["episodes"] == 1 and res["train_s"] > 0
    assert set(res["grid"]) == {"proposed", "short", "long"}
    assert res["grid"]["proposed"]["horizon"] == ex.SHORT_HORIZON
    assert res["grid"]["short"]["horizon"] == ex.SHORT_HORIZON
    assert res["grid"]["long"]["horizon"] == ex.LONG_HORIZON
    for g in res["grid"].values():
        assert set(g) == {"horizon", "mean_reward", "falls"}
        assert -40 * ex.CartPoleTask().max_stage_cost <= g["mean_reward"] <= 0.0
    run = tmp_path / "run"
    for name in (
        "value.npz",
        "train_log.jsonl",
        "learning_curve.png",
        "config.toml",
        "comparison.png",
        "results.json",
    ):
        assert (run / name).is_file(), name
    log = [
        json.loads(line) for line in (run / "train_log.jsonl").read_text().splitlines()
    ]
    assert len(log) == 1 and log[0]["updates"] >= 1
