"""The Gymnasium environment passes Gymnasium's own checker."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gcmpc.diablo.env  # noqa: F401  (registers gcmpc/Diablo-v0)


@pytest.mark.parametrize("task", ["flat", "slope"])
def test_check_env(task):
    env = gcmpc.diablo.env.DiabloEnv(task)
    check_env(env, skip_render_check=True)
    env.close()


def test_make_and_step():
    env = gym.make("gcmpc/Diablo-v0", task="flat")
    obs, info = env.reset(seed=1, options={"goal": [0.3, 0.0]})
    assert obs.shape == (22,) and np.all(np.isfinite(obs))
    assert env.observation_space.contains(obs)
    obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    assert np.all(np.isfinite(obs)) and np.isfinite(reward)
    assert not truncated
    env.close()


def test_make_with_the_id_alone_in_a_fresh_interpreter():
    # the README's form: nothing of gcmpc imported before gymnasium.make
    import subprocess
    import sys

    code = (
        "import sys, gymnasium as gym\n"
        "assert 'gcmpc' not in sys.modules\n"
        "env = gym.make('gcmpc.diablo.env:gcmpc/Diablo-v0', task='slope')\n"
        "obs, _ = env.reset(seed=0)\n"
        "print(obs.shape[0], type(env.unwrapped).__name__)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["23", "DiabloEnv"]
