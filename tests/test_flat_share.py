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


def test_field_share_puts_episodes_on_rolling_ground_with_the_heading_slope():
    from gcmpc.diablo.planner import ArcSlopeGoal
    from gcmpc.diablo.task import FIELD_AMPLITUDE_M, FIELD_WAVELENGTH_M
    from gcmpc.diablo.terrain import Bumpy, SlopedField

    plain = DiabloTrainConfig(task="slope", slope_goal="heading").make_task()
    mixed = DiabloTrainConfig(
        task="slope", slope_goal="heading", field_share=0.5, flat_share=0.2
    ).make_task()
    fields = 0
    for ep in range(100):
        a, b = plain.draw_episode(3, ep, dr=True), mixed.draw_episode(3, ep, dr=True)
        np.testing.assert_array_equal(a.goal[:2], b.goal[:2])
        if not isinstance(b.mpc_scene, SlopedField):
            continue
        fields += 1
        f = b.mpc_scene
        assert FIELD_AMPLITUDE_M[0] <= f.amplitude_x <= FIELD_AMPLITUDE_M[1]
        assert FIELD_WAVELENGTH_M[0] <= f.wavelength_y <= FIELD_WAVELENGTH_M[1]
        assert b.goal[2] != 0.0  # an episode drawn flat stays flat
        # the plant gets the bumps on top of the same field
        assert isinstance(b.plant_scene, Bumpy) and b.plant_scene.base == f
        # the goal's alpha: the slope along the predicted heading on the field,
        # which changes as the robot drives across it
        planner = mixed.goal_planner(b)
        assert isinstance(planner, ArcSlopeGoal)
        alphas = [
            planner.goals(0.0, (x, -1.0, 0.0), H=1, dt=0.01)[0, 2] for x in (0.5, 1.5)
        ]
        assert alphas[0] != alphas[1]
    # binomial(100 x 0.8, 0.5): mean 40
    assert 25 <= fields <= 55
    # the draws of the same episodes are the same however often they are made
    again = mixed.draw_episode(3, 7, dr=True)
    assert again.mpc_scene == mixed.draw_episode(3, 7, dr=True).mpc_scene


def test_field_share_is_validated():
    with pytest.raises(ValueError, match=r"field_share must lie in \[0, 1\]"):
        DiabloTrainConfig(task="slope", slope_goal="heading", field_share=2.0)
    with pytest.raises(ValueError, match="slope_goal = 'heading'"):
        DiabloTrainConfig(task="slope", slope_goal="plane", field_share=0.5)
