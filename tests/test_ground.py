"""Tests for gcmpc.diablo.ground: the MPC's cheap local model of the terrain."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.ground import COARSE_CELL, GroundRefresh, is_local, plane_names
from gcmpc.diablo.model import load_surrogate
from gcmpc.diablo.plant import DiabloPlant
from gcmpc.diablo.task import DiabloTask
from gcmpc.diablo.terrain import Bumpy, Flat, RampCourse, Slope, SlopedField
from gcmpc.value_mpc import ValueMPC

FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS
FIELD = SlopedField()


def plant_state(x: float, y: float, yaw: float) -> np.ndarray:
    plant = DiabloPlant(FIELD, plant_dt=0.001)
    plant.reset((x, y, yaw))
    return plant.mpc_state().copy()


def model_and_refresh(mode: str, timestep: float = 0.005):
    task = DiabloTask(mpc_ground=mode)
    model = task.mpc_model(FIELD, timestep=timestep)
    return model, task.scene_refresh(model, FIELD)


def plane_height(model, body: int, x: float, y: float) -> float:
    """Height of a posed plane (body frame z = 0) at (x, y)."""
    p = model.body_pos[body]
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, model.body_quat[body])
    n = R.reshape(3, 3)[:, 2]
    return float(p[2] - (n[0] * (x - p[0]) + n[1] * (y - p[1])) / n[2])


@pytest.mark.parametrize("mode", ["plane", "wheels"])
def test_planes_touch_the_terrain_under_both_wheels(mode):
    # on the side of a hump, turned: the two wheels stand at different heights
    model, refresh = model_and_refresh(mode)
    assert isinstance(refresh, GroundRefresh)
    refresh(plant_state(0.9, -1.2, 0.7))
    xs, ys = refresh.contact_points()
    h = FIELD.height(xs, ys)
    assert abs(h[0] - h[1]) > 0.01  # the test means something
    bodies = refresh.planes
    for i in range(2):
        b = bodies[0] if mode == "plane" else bodies[i]
        assert plane_height(model, b, xs[i], ys[i]) == pytest.approx(h[i], abs=1e-9)
    if mode == "wheels":  # tangent: the plane's slope is the terrain's there
        gx, gy = FIELD.gradient(xs, ys)
        for i, b in enumerate(bodies):
            d = 1e-3
            dh = plane_height(model, b, xs[i] + d, ys[i]) - plane_height(
                model, b, xs[i], ys[i]
            )
            assert dh / d == pytest.approx(gx[i], abs=1e-6)


def test_each_wheel_touches_only_its_own_plane():
    model, refresh = model_and_refresh("wheels")
    state = plant_state(0.9, -1.2, 0.7)
    refresh(state)
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, state, FULL)
    data.ctrl[:] = DiabloTask().nominal_control(model)
    pairs = set()
    for _ in range(40):
        mujoco.mj_step(model, data)
        for c in data.contact[: data.ncon]:
            pairs.add((model.geom(c.geom1).name, model.geom(c.geom2).name))
    left, right = plane_names("wheels")
    assert pairs == {(left, "left_wheel"), (right, "right_wheel")}


@pytest.mark.parametrize("mode", ["coarse", "plane", "wheels"])
def test_the_robot_rests_as_on_the_exact_terrain(mode):
    # standing on the field at a place with a side slope, the cheap ground holds
    # the robot where the heightfield does
    state = plant_state(0.6, -0.8, 0.3)
    heights = {}
    for m in ("exact", mode):
        model, refresh = model_and_refresh(m)
        if refresh is not None:
            refresh(state)
        data = mujoco.MjData(model)
        mujoco.mj_setState(model, data, state, FULL)
        data.ctrl[:] = DiabloTask().nominal_control(model)
        mujoco.mj_step(model, data, nstep=30)
        heights[m] = float(data.qpos[2])
    assert heights[mode] == pytest.approx(heights["exact"], abs=0.003)


def test_planes_and_boxes_and_exact_stay_exact():
    for terrain in (Flat(), Slope(10.0, heading_deg=30.0), RampCourse(alpha_deg=15)):
        assert not is_local(terrain, "wheels")
        task = DiabloTask(mpc_ground="wheels")
        model = task.mpc_model(terrain, timestep=0.005)
        assert task.scene_refresh(model, terrain) is None
        assert model.ngeom == DiabloTask().mpc_model(terrain, timestep=0.005).ngeom
    model, refresh = model_and_refresh("exact")
    assert refresh is None and model.nhfield == 1
    # a bumpy plant ground on the field: the MPC sees the field, so planes again
    assert is_local(Bumpy(FIELD, max_height=0.02, seed=0), "wheels")


def test_coarse_ground_is_the_field_at_a_coarser_grid():
    exact, _ = model_and_refresh("exact")
    coarse, refresh = model_and_refresh("coarse")
    assert refresh is None
    x0, x1, _, _ = FIELD.extent
    assert int(coarse.hfield_ncol[0]) == round((x1 - x0) / COARSE_CELL) + 1
    assert int(coarse.hfield_ncol[0]) < int(exact.hfield_ncol[0])


def test_value_mpc_poses_the_planes_every_cycle():
    cfg = ControllerConfig(horizon=5, num_samples=4, nthread=0, mpc_ground="plane")
    task = cfg.task("flat")
    with ValueMPC(task, cfg, scene=FIELD) as mpc:
        assert mpc.model is mpc.mppi.model  # the model the rollouts run on
        body = mpc.model.body(plane_names("plane")[0]).id
        goals = np.zeros((6, 2))
        seen = []
        for pose in ((0.2, -0.5, 0.0), (1.1, -2.0, 1.0)):
            mpc.act(plant_state(*pose), goals)
            seen.append(mpc.model.body_pos[body].copy())
        assert seen[0][:2] == pytest.approx([0.2, -0.5], abs=0.1)
        assert seen[1][:2] == pytest.approx([1.1, -2.0], abs=0.1)
        assert seen[1][2] == pytest.approx(float(FIELD.height(1.1, -2.0)), abs=0.03)


def test_bad_ground_name_is_refused():
    with pytest.raises(ValueError, match="mpc_ground"):
        ControllerConfig(mpc_ground="hfield")


def test_the_mpc_solver_is_the_controllers():
    cfg = ControllerConfig(mpc_solver="pgs")
    assert cfg.task("flat").mpc_model(FIELD, timestep=0.005).opt.solver == int(
        mujoco.mjtSolver.mjSOL_PGS
    )
    newton = ControllerConfig().task("slope").mpc_model(None, timestep=0.01)
    assert newton.opt.solver == int(mujoco.mjtSolver.mjSOL_NEWTON)
    with pytest.raises(ValueError, match="mpc_solver"):
        ControllerConfig(mpc_solver="cg")


def test_the_mpc_warm_start_is_the_controllers_and_changes_no_motion():
    flag = int(mujoco.mjtDisableBit.mjDSBL_WARMSTART)
    cold = ControllerConfig(mpc_warmstart=False).task("flat")
    model = cold.mpc_model(FIELD, timestep=0.01)
    warm = ControllerConfig(mpc_warmstart=True).task("flat")
    warm = warm.mpc_model(FIELD, timestep=0.01)
    assert model.opt.disableflags & flag and not warm.opt.disableflags & flag
    # the default, and the drawn surrogate keeps MuJoCo's warm start
    default = ControllerConfig().task("flat").mpc_model(FIELD, timestep=0.01)
    assert default.opt.disableflags == model.opt.disableflags
    assert not load_surrogate(None, timestep=0.01).opt.disableflags & flag
    # the surrogate's own flags (island discovery off) stay as they are
    assert model.opt.disableflags & ~flag == warm.opt.disableflags
    # Newton solves each step to its tolerance from either start: 0.4 s of steps
    # under changing commands from the stand end where they end with it
    rng = np.random.default_rng(0)
    ctrl = warm.key_ctrl[0] + rng.normal(0.0, 0.05, (40, warm.nu))
    qpos = []
    for m in (warm, model):
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
        for u in ctrl:
            d.ctrl[:] = u
            mujoco.mj_step(m, d)
        qpos.append(d.qpos.copy())
    assert np.abs(qpos[0] - qpos[1]).max() < 1e-9
