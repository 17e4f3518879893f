"""The observation without the world yaw (``obs_yaw = "none"``): what it drops,
that it no longer depends on the world heading, and that a value trained with it
runs through the one resolver."""

import numpy as np
import pytest

from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.cost import OBS_NAMES, OBS_NAMES_NO_YAW
from gcmpc.diablo.plant import DiabloPlant
from gcmpc.diablo.task import DiabloTask


def _obs_at(task: DiabloTask, pose) -> np.ndarray:
    plant = DiabloPlant(None)
    plant.reset(pose)
    plant.data.qvel[:] = np.linspace(-0.3, 0.4, plant.model.nv)  # some motion
    import mujoco

    mujoco.mj_forward(plant.model, plant.data)
    return task.observation(plant.sensors())


def test_no_yaw_drops_exactly_the_yaw_entry():
    world, none = DiabloTask(), DiabloTask(obs_yaw="none")
    assert world.obs_names == OBS_NAMES and none.obs_names == OBS_NAMES_NO_YAW
    assert none.obs_dim == 19 and "yaw" not in none.obs_names
    o20 = _obs_at(world, (0.5, -1.0, 0.7))
    o19 = _obs_at(none, (0.5, -1.0, 0.7))
    np.testing.assert_array_equal(o19, np.delete(o20, OBS_NAMES.index("yaw")))
    buf = np.empty(19)
    sd = DiabloPlant(None).sensors()
    assert none.observation(sd, out=buf) is buf  # writes into the buffer


def test_the_observation_without_yaw_ignores_the_world_heading():
    # the same motion in the body frame, facing four world headings: only the yaw
    # entry of the paper's o changes
    none = DiabloTask(obs_yaw="none")
    world = DiabloTask()
    base = _obs_at(none, (0.0, 0.0, 0.0))
    yaws = []
    for psi in (np.pi / 2, np.pi, -np.pi / 2):
        np.testing.assert_allclose(_obs_at(none, (0.0, 0.0, psi)), base, atol=1e-9)
        yaws.append(_obs_at(world, (0.0, 0.0, psi))[OBS_NAMES.index("yaw")])
    assert np.ptp(yaws) > 1.0


def test_bad_obs_yaw_is_refused():
    with pytest.raises(ValueError, match="obs_yaw"):
        ControllerConfig(obs_yaw="relative")


def test_a_value_trained_without_yaw_runs_through_the_resolver(tmp_path):
    from gcmpc.diablo.training import DiabloTrainConfig
    from gcmpc.diablo.values import load_value
    from gcmpc.train import train
    from gcmpc.value import ValueTrainConfig

    ccfg = ControllerConfig(horizon=5, num_samples=4, model_dt=0.01, obs_yaw="none")
    cfg = DiabloTrainConfig(
        task="flat",
        episodes=1,
        episode_s=0.2,
        buffer_size=64,
        update_every=8,
        controller=ccfg,
        value=ValueTrainConfig(batch_size=8, minibatches=2),
    )
    train(cfg.make_task(), cfg, tmp_path)
    trained = load_value(tmp_path / "value.npz", kind="flat")
    assert trained.meta["obs_layout"] == list(OBS_NAMES_NO_YAW)
    assert trained.controller.obs_yaw == "none"
    assert trained.value.obs_dim == 19
    from gcmpc.diablo.controller import DiabloMPC

    mpc = DiabloMPC(trained.controller, value=trained.value)
    plant = DiabloPlant(None)
    u, info = mpc.act(plant.mpc_state(), np.tile([0.3, 0.0], (6, 1)))
    assert np.all(np.isfinite(u)) and np.isfinite(info.cost)
    mpc.close()
