"""The Diablo controller's terminal value rule: clipped to a cost-to-go's range,
the largest value for rollouts that end tipped over."""

from types import SimpleNamespace

import mujoco
import numpy as np

from gcmpc.controller import ControllerConfig, DiabloMPC
from gcmpc.task import max_stage_cost


def _batch(mpc: DiabloMPC, K: int, tipped: list[int]):
    m = mpc.model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    mujoco.mj_forward(m, d)
    upright = d.sensordata.copy()
    d.qpos[3:7] = (np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0)  # on its side
    mujoco.mj_forward(m, d)
    side = d.sensordata.copy()
    sd = np.tile(upright, (K, 3, 1))
    sd[tipped, -1] = side
    return SimpleNamespace(sensordata=sd, goals=np.zeros((3, 2)))


def test_terminal_value_is_clipped_and_falls_get_the_largest_value():
    K = 6
    outputs = np.array([-50.0, 10.0, 1e9, 20.0, 30.0, 40.0])
    mpc = DiabloMPC(
        ControllerConfig(horizon=4, num_samples=K, nthread=0),
        value=lambda o, g: outputs.copy(),
    )
    try:
        vmax = max_stage_cost(mpc.config.cost) / (1 - mpc.config.gamma)
        assert mpc.value_max == vmax
        v = mpc._terminal(_batch(mpc, K, tipped=[4]))
        np.testing.assert_allclose(v, [0.0, 10.0, vmax, 20.0, vmax, 40.0])
    finally:
        mpc.close()
