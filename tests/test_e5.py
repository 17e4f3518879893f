"""E5's conditions: the plateau start puts the robot and the reference on the
plateau, with the rest of the course's time, and the push where the others get it."""

from dataclasses import replace

import numpy as np
import pytest

from gcmpc.diablo.values import shipped_value
from gcmpc.experiments import e4, e5
from gcmpc.experiments.trials import run_trial


def test_the_plateau_condition_starts_on_the_plateau():
    course_cond, plateau_cond = e5.CONDITIONS[2], e5.CONDITIONS[-1]
    assert plateau_cond.start == "plateau" and "plateau" in plateau_cond.name
    assert (course_cond.horizon, course_cond.force_n) == (
        plateau_cond.horizon,
        plateau_cond.force_n,
    )
    path = str(shipped_value("slope_dr"))
    (a, b), missing = e5.plan(
        {"slope_dr": path}, trials=1, conditions=(course_cond, plateau_cond)
    )
    assert not missing
    c = e4.course()
    x0 = c.segment_starts["plateau"] + e5.PLATEAU_START_M
    assert a.sim.start_pose == (0.0, 0.0, 0.0)
    assert b.sim.start_pose == (x0, 0.0, 0.0)
    assert b.sim.duration_s == pytest.approx(a.sim.duration_s - x0 / e4.SPEED)
    assert a.sim.push == b.sim.push  # pushed at the top of the descent alike

    # a few cycles: the robot stands on the plateau, at the reference's start
    short = replace(b, sim=replace(b.sim, duration_s=0.05))
    r = run_trial(short)
    pose = r["trace"]["pose"]
    assert pose[0, 0] == pytest.approx(x0, abs=0.02)
    assert not r["metrics"]["fell"]
    assert r["metrics"]["max_error_m"] < 0.05
    assert np.all(np.abs(pose[:, 1]) < 0.02)


def test_a_condition_start_is_checked():
    with pytest.raises(ValueError, match="start"):
        e5.Condition(24, 40.0, "falls", start="top")


def test_the_yaw_cell_counts_a_spin_in_turns():
    assert e5.yaw_cell(10.4) == "10"
    assert e5.yaw_cell(1636.0) == "1636 (4.5 turns)"
