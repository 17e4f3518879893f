"""The slope task's share of flat training episodes (``train.flat_share``)."""

import numpy as np
import pytest

from gcmpc.diablo.terrain import Slope
from gcmpc.diablo.training import DiabloTrainConfig


def test_flat_share_sets_alpha_zero_and_keeps_the_rest_of_the_draw():
    plain = DiabloTrainConfig(task="slope", slope_goal="heading").make_task()
    mixed = DiabloTrainConfig(task="slope", slope_goal="heading", flat_share=0.4)
    mixed = mixed.make_task()
    flat = 0
    for ep in range(200):
        a, b = plain.draw_episode(3, ep, dr=True), mixed.draw_episode(3, ep, dr=True)
        np.testing.assert_array_equal(a.goal[:2], b.goal[:2])
        if b.goal[2] == 0.0:
            flat += 1
            assert isinstance(b.mpc_scene, Slope) and b.mpc_scene.alpha_deg == 0.0
        else:
            assert b.goal[2] == a.goal[2]
    # binomial(200, 0.4): mean 80, sd 6.9
    assert 55 <= flat <= 105
    none = [plain.draw_episode(3, ep).goal[2] for ep in range(200)]
    assert not any(x == 0.0 for x in none)


def test_flat_share_is_validated():
    with pytest.raises(ValueError, match=r"flat_share must lie in \[0, 1\]"):
        DiabloTrainConfig(task="slope", flat_share=1.5)
    with pytest.raises(ValueError, match="slope task only"):
        DiabloTrainConfig(task="flat", flat_share=0.2)
