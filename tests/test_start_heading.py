"""Where training episodes start facing (``train.start_heading``)."""

import math

import numpy as np
import pytest

from gcmpc.diablo.cost import OBS_NAMES
from gcmpc.diablo.training import DiabloTrainConfig
from gcmpc.train import train
from tests.test_train import tiny


def test_random_start_heading_draws_the_yaw_and_keeps_the_rest_of_the_draw():
    zero = DiabloTrainConfig(task="flat").make_task()
    rand = DiabloTrainConfig(task="flat", start_heading="random").make_task()
    yaws = []
    for ep in range(100):
        a, b = zero.draw_episode(2, ep, dr=True), rand.draw_episode(2, ep, dr=True)
        assert a.start is None  # the plant's default: the origin, facing +x
        np.testing.assert_array_equal(a.goal, b.goal)
        assert a.plant_scene == b.plant_scene
        x, y, yaw = b.start
        assert (x, y) == (0.0, 0.0) and -math.pi <= yaw <= math.pi
        assert rand.draw_episode(2, ep).start == b.start  # a function of (seed, ep)
        yaws.append(yaw)
    # uniform on the circle: every quarter is drawn (100 draws)
    assert {int((y + math.pi) // (math.pi / 2)) for y in yaws} == {0, 1, 2, 3}


def test_start_heading_is_validated():
    with pytest.raises(ValueError, match="start_heading"):
        DiabloTrainConfig(task="flat", start_heading="north")


def test_a_training_episode_starts_at_the_drawn_heading(tmp_path):
    cfg = tiny(episodes=1, start_heading="random")
    task = cfg.make_task()
    first = []
    train(
        task,
        cfg,
        tmp_path,
        on_cycle=lambda k, plant: (
            first.append(task.observation(plant.sensors().copy())) if k == 0 else None
        ),
    )
    yaw = task.draw_episode(cfg.seed, 0).start[2]
    # the world yaw in o, one cycle after the start (the robot stands at rest)
    assert first[0][OBS_NAMES.index("yaw")] == pytest.approx(yaw, abs=0.02)
