"""The observation without the world yaw (``obs_yaw = "none"``): what it drops,
that it no longer depends on the world heading, and that a value trained with it
runs through the one resolver."""

from dataclasses import replace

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


def test_heading_slope_goals_give_the_slope_along_the_heading():
    from gcmpc.diablo.planner import ArcSlopeGoal
    from gcmpc.diablo.terrain import Slope

    task = DiabloTask(kind="slope", slope_goal="heading")
    draws = [task.draw_episode(0, e) for e in range(8)]
    headings = [d.mpc_scene.heading_deg for d in draws]
    assert np.ptp(headings) > 90.0  # planes rise along many directions
    for d in draws:
        assert d.mpc_scene.alpha_deg == pytest.approx(d.goal[2])
    # the paper's form keeps planes along +x
    assert DiabloTask(kind="slope").draw_episode(0, 0).mpc_scene.heading_deg == 0.0
    plane = Slope(20.0, heading_deg=90.0)
    planner = ArcSlopeGoal(0.5, 0.0, plane.slope_ahead)
    up = planner.goals(0.0, (0.0, 0.0, np.pi / 2), H=4, dt=0.01)
    across = planner.goals(0.0, (0.0, 0.0, 0.0), H=4, dt=0.01)
    np.testing.assert_allclose(up[:, 2], 20.0)
    np.testing.assert_allclose(across[:, 2], 0.0, atol=1e-9)
    np.testing.assert_allclose(up[:, :2], [[0.5, 0.0]] * 5)
    # turning on the plane: alpha follows the heading along the arc
    turn = ArcSlopeGoal(0.5, 1.0, plane.slope_ahead).goals(
        0.0, (0.0, 0.0, 0.0), H=50, dt=0.01
    )
    assert turn[0, 2] == pytest.approx(0.0, abs=1e-9) and turn[-1, 2] > 5.0


def test_a_heading_run_stores_the_goal_it_acted_on(tmp_path):
    from gcmpc.diablo.training import DiabloTrainConfig
    from gcmpc.train import Trainer
    from gcmpc.value import ValueTrainConfig

    cfg = DiabloTrainConfig(
        task="slope",
        slope_goal="heading",
        episodes=1,
        episode_s=0.1,
        buffer_size=64,
        update_every=100,
        controller=ControllerConfig(horizon=5, num_samples=4, model_dt=0.01),
        value=ValueTrainConfig(batch_size=8, minibatches=2),
    )
    tr = Trainer(cfg.make_task(), cfg)
    tr.run_episode()
    draw = tr.draw(0)
    n = tr.buffer.size
    assert n == 10 and (tr.row_episode[:n] == 0).all()
    g = tr.buffer.goal[:n]
    np.testing.assert_allclose(g[:, :2], np.tile(draw.goal[:2], (n, 1)))
    # the robot starts facing +x on a plane rising along another direction
    h = np.radians(draw.mpc_scene.heading_deg)
    want = np.degrees(np.arctan(np.tan(np.radians(draw.goal[2])) * np.cos(h)))
    assert g[0, 2] == pytest.approx(want, abs=1e-6)
    tr.close()


def test_a_heading_value_is_evaluated_with_the_slope_along_the_heading(
    tmp_path, make_value
):
    from gcmpc.diablo.planner import ArcSlopeGoal
    from gcmpc.diablo.values import spec_from_checkpoint
    from gcmpc.evaluate import run_point
    from gcmpc.loop import ConstantGoal
    from gcmpc.task import EpisodeDraw

    ctrl = {"horizon": 5, "num_samples": 4, "model_dt": 0.01}
    paper = make_value(
        tmp_path / "p.npz", "slope", 5, train_config={"controller": ctrl}
    )
    heading = make_value(
        tmp_path / "h.npz",
        "slope",
        5,
        train_config={"controller": ctrl, "slope_goal": "heading"},
    )
    sp = spec_from_checkpoint(paper, episode_s=0.1)
    sh = spec_from_checkpoint(heading, episode_s=0.1)
    assert sp.task.slope_goal == "plane" and sh.task.slope_goal == "heading"
    goal = np.array([0.5, 1.0, 15.0])
    draw = EpisodeDraw(goal=goal, mpc_scene=sh.task.mpc_scene(goal))
    assert isinstance(sp.task.goal_planner(draw), ConstantGoal)
    assert isinstance(sh.task.goal_planner(draw), ArcSlopeGoal)

    # with V told the planned goal slope (the paper's form), the same point and
    # the same weights: only what V is told of alpha differs
    def told_the_goal(spec):
        c = replace(spec.controller, terminal_alpha="goal")
        task = c.task("slope", slope_goal=spec.task.slope_goal)
        return replace(spec, controller=c, task=task)

    a = run_point(told_the_goal(sp), tuple(goal), nthread=0)
    b = run_point(told_the_goal(sh), tuple(goal), nthread=0)
    assert a["seed"] == b["seed"] and a["reward"] != b["reward"]
    # told the ground under each rollout's end (the default), V sees the same
    # either way, and nothing else reads the goal's alpha
    assert sp.controller.terminal_alpha == sh.controller.terminal_alpha == "state"
    a, b = run_point(sp, tuple(goal), nthread=0), run_point(sh, tuple(goal), nthread=0)
    assert a["seed"] == b["seed"] and a["reward"] == b["reward"]
