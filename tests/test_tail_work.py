"""``benchmarks/tail_work.py``: its solver counts come from the very rollouts MPPI
ran (the one-step replay lands where the batch rollout did)."""

import mujoco
import numpy as np
from conftest import load_benchmark

bench = load_benchmark("tail_work")


def test_the_solver_replay_is_the_batch_rollouts_physics():
    from gcmpc.commands.bench import CONTROL_PERIOD, _goal_sequence
    from gcmpc.diablo.task import DiabloTask
    from gcmpc.mppi import DIABLO_SIGMA, MPPI, MPPIConfig

    task = DiabloTask(sigma=DIABLO_SIGMA, temperature=10.0)
    model = task.mpc_model(None, timestep=0.005)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    mujoco.mj_forward(model, data)
    x = np.empty(mujoco.mj_stateSize(model, bench.FULL))
    mujoco.mj_getState(model, data, x, bench.FULL)
    cfg = MPPIConfig(
        num_samples=4,
        horizon=5,
        control_period=CONTROL_PERIOD,
        noise_sigma=DIABLO_SIGMA,
        seed=0,
        nthread=1,
        include_nominal=False,
        noise_knots=None,
    )
    with MPPI(model, task.running_cost, config=cfg) as mppi:
        mppi.reset(np.tile(model.key_ctrl[0], (5, 1)))
        mppi.step(x, _goal_sequence(0.0, 5))
        ctrl, ends = mppi._ctrl.copy(), mppi._state_out[:, -1].copy()
    rd = mujoco.MjData(model)
    iters, rows = bench.solver_counts(model, rd, x, ctrl[-1:])
    y = np.empty_like(x)
    mujoco.mj_getState(model, rd, y, bench.FULL)
    np.testing.assert_array_equal(y, ends[-1])
    # on the ground, every step has constraint rows and solver iterations
    assert rows >= ctrl.shape[1] and iters >= ctrl.shape[1]
