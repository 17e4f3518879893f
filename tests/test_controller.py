"""The Diablo controller's terminal value rule: clipped to a cost-to-go's range,
the largest value for rollouts that end tipped over."""

from types import SimpleNamespace

import mujoco
import numpy as np

from gcmpc.diablo.controller import ControllerConfig, DiabloMPC
from gcmpc.diablo.cost import max_stage_cost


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


def test_terminal_alpha_from_the_state_reads_the_ground_under_each_rollout():
    """'goal' asks V about the planned goal slope; 'state' about the slope along
    the heading under each rollout's final base position (here: half the rollouts
    end on a 15 deg ramp, half before it)."""
    from gcmpc.diablo.terrain import RampCourse

    K = 4
    terrain = RampCourse(alpha_deg=15.0)
    seen = {}

    def value(o, g):
        seen["g"] = np.array(g, copy=True)
        return np.zeros(o.shape[0])

    for mode in ("goal", "state"):
        cfg = ControllerConfig(horizon=4, num_samples=K, nthread=0, terminal_alpha=mode)
        mpc = DiabloMPC(cfg, terrain=terrain, value=value, goal_dim=3)
        try:
            b = _batch(mpc, K, tipped=[])
            sl = mpc.task.layout.slots["base_pos"]
            x_up = terrain.segment_starts["ramp_up"] + 0.5
            b.sensordata[:, -1, sl[0]] = [0.5, 0.5, x_up, x_up]  # base x
            b.goals = np.tile([1.0, 0.0, -7.0], (3, 1))
            mpc._terminal(b)
        finally:
            mpc.close()
        if mode == "goal":
            np.testing.assert_allclose(seen["g"], [1.0, 0.0, -7.0])
        else:
            assert seen["g"].shape == (K, 3)
            np.testing.assert_allclose(seen["g"][:, :2], [[1.0, 0.0]] * K)
            alpha = seen["g"][:, 2]
            np.testing.assert_allclose(alpha, [0.0, 0.0, 15.0, 15.0], atol=1e-6)


def test_terminal_alpha_is_checked():
    import pytest

    with pytest.raises(ValueError, match="terminal_alpha must be one of"):
        ControllerConfig(terminal_alpha="plan")
