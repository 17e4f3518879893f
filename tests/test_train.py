"""Training (Algorithm 1): tiny runs, exact resume, targets on a toy model."""

from __future__ import annotations

import json
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from gcmpc.cli import main
from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.cost import OBS_NAMES, fallen, max_stage_cost, stage_cost
from gcmpc.diablo.task import GOAL_RANGES
from gcmpc.diablo.terrain import Bumpy, Slope
from gcmpc.diablo.training import DiabloTrainConfig
from gcmpc.mppi import MPPI, MPPIConfig
from gcmpc.rundir import STATE_FILE, config_conflicts
from gcmpc.task import episode_rng, int_seed
from gcmpc.train import TerminalValue, solve_target, train
from gcmpc.value import ValueNet, ValueTrainConfig, load_checkpoint

TINY_CTRL = ControllerConfig(horizon=10, num_samples=8, nthread=1)
TINY_VALUE = ValueTrainConfig(batch_size=8, minibatches=4, fit_obs_norm_at=0)


def tiny(**kw) -> DiabloTrainConfig:
    base = dict(
        episodes=3,
        episode_s=0.4,
        buffer_size=200,
        resolve_states=6,
        controller=TINY_CTRL,
        value=TINY_VALUE,
    )
    base.update(kw)
    return DiabloTrainConfig(**base)


def _strip_wall(log):
    return [{k: v for k, v in r.items() if "wall" not in k} for r in log]


def test_tiny_run_lowers_the_loss_and_writes_a_loadable_checkpoint(tmp_path):
    cfg = tiny(episodes=3)
    # the plant's sensors at the start of every cycle, per episode (cycle 0: a
    # fresh plant, as reset; cycle k + 1: after cycle k's step)
    seen: list[list[np.ndarray]] = []
    layouts = []

    def on_cycle(k, plant):
        if k == 0:
            fresh = type(plant)(plant.terrain, plant_dt=cfg.plant_dt)
            seen.append([fresh.sensors().copy()])
            layouts.append(plant.layout)
        seen[-1].append(plant.sensors().copy())

    tr = train(cfg.make_task(), cfg, tmp_path, on_cycle=on_cycle)
    assert [r["episode"] for r in tr.log] == [0, 1, 2]
    losses = [r["loss"] for r in tr.log if r["loss"] is not None]
    assert len(losses) >= 2
    assert losses[-1] < losses[0]
    for name in (
        "config.toml",
        "train_log.jsonl",
        "learning_curve.png",
        "value.npz",
        STATE_FILE,
    ):
        assert (tmp_path / name).is_file(), name
    rows = [
        json.loads(x) for x in (tmp_path / "train_log.jsonl").read_text().splitlines()
    ]
    assert _strip_wall(rows) == _strip_wall(tr.log)
    r = rows[0]
    for k in ("goal", "reward", "fell", "length_s", "loss", "updates", "wall_s"):
        assert k in r
    # reward = minus the episode's cumulative stage cost, recomputed here from
    # the plant's sensors; a fall charges the maximum for every remaining cycle
    ccfg = cfg.controller.cost
    n = round(cfg.episode_s / cfg.controller.control_period)
    assert len(seen) == 3
    for row, sds, layout in zip(tr.log, seen, layouts, strict=True):
        goal = np.asarray(row["goal"])
        total, fell = 0.0, False
        for k in range(n):
            if fallen(layout, sds[k], ccfg):
                total += max_stage_cost(ccfg) * (n - k)
                fell = True
                break
            total += float(stage_cost(layout, sds[k], goal, ccfg))
        assert row["fell"] == fell
        assert row["reward"] == pytest.approx(-total, rel=1e-9, abs=1e-12)
        assert total > 0
    net, meta = load_checkpoint(
        tmp_path / "value.npz", expect={"robot": "diablo", "task": "flat"}
    )
    assert meta["obs_layout"] == list(OBS_NAMES)
    assert meta["goal_layout"] == ["v", "w"]
    assert meta["goal_ranges"] == [list(GOAL_RANGES["v"]), list(GOAL_RANGES["w"])]
    assert meta["horizon"] == 10 and meta["model_dt"] == 0.005
    assert meta["control_period"] == 0.01 and meta["gamma"] == 0.99
    assert meta["train_config"]["task"] == "flat"
    assert meta["episodes_trained"] == 3
    assert "package_version" in meta
    # the support of every observation buffered over the run (here the buffer
    # still holds them all: 120 cycles, 200 rows)
    sup = meta["obs_support"]
    rows_o = tr.buffer.obs[: tr.buffer.size]
    assert 0 < sup["count"] == tr.buffer.size < cfg.buffer_size
    np.testing.assert_allclose(sup["mean"], rows_o.mean(axis=0), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sup["std"], rows_o.std(axis=0), rtol=1e-7, atol=1e-12)
    # the checkpoint is the trained net
    o = np.zeros((2, 20))
    g = np.array([0.5, 0.0])
    v_ck = net(o, g).detach().numpy()
    v_tr = tr.net(o, g).detach().numpy()
    np.testing.assert_allclose(v_ck, v_tr, rtol=1e-6)


@pytest.mark.slow
def test_resume_continues_exactly(tmp_path):
    """Kill after 2 episodes, resume to 4 == an uninterrupted 4-episode run."""
    cfg = tiny(task="slope", episodes=4, dr=True, targets="resolve")
    task = cfg.make_task()
    full = train(task, cfg, tmp_path / "full")
    part = train(task, cfg, tmp_path / "part", stop_after=2)
    assert part.episode == 2
    resumed = train(task, cfg, tmp_path / "part", resume=True)
    assert resumed.episode == 4
    assert _strip_wall(resumed.log) == _strip_wall(full.log)
    for name in ("obs", "goal", "state", "target"):
        np.testing.assert_array_equal(
            getattr(resumed.buffer, name), getattr(full.buffer, name)
        )
    assert (resumed.buffer.pos, resumed.buffer.size) == (
        full.buffer.pos,
        full.buffer.size,
    )
    np.testing.assert_array_equal(resumed.nominals, full.nominals)
    for k, v in full.net.state_dict().items():
        assert np.array_equal(resumed.net.state_dict()[k].numpy(), v.numpy()), k
    assert resumed.trainer.updates == full.trainer.updates
    assert resumed.global_step == full.global_step
    # the threads, and a time budget's form where there is no budget, change
    # nothing a run computes: such a run resumes
    inert = replace(cfg.controller, nthread=1, budget_mode="batches", budget_batches=5)
    same = replace(cfg, controller=inert)
    assert train(same.make_task(), same, tmp_path / "part", resume=True).episode == 4
    # refusals
    timed = replace(cfg, controller=replace(inert, time_budget=0.008))
    with pytest.raises(ValueError, match="controller.time_budget"):
        train(timed.make_task(), timed, tmp_path / "part", resume=True)
    other = replace(cfg, controller=replace(cfg.controller, horizon=12))
    with pytest.raises(ValueError, match="controller.horizon"):
        train(other.make_task(), other, tmp_path / "part", resume=True)
    with pytest.raises(ValueError, match="--resume"):
        train(task, cfg, tmp_path / "part")


def test_episodes_are_seeded_by_seed_and_index():
    cfg = tiny(task="slope", dr=True)
    task = cfg.make_task()
    a, b = (task.draw_episode(cfg.seed, 3, dr=True) for _ in range(2))
    np.testing.assert_array_equal(a.goal, b.goal)
    # the MPC keeps the goal's smooth slope; the plant gets bumps seeded by
    # (seed, episode), the same terrain for the same episode
    assert a.mpc_scene == Slope(float(a.goal[2]))
    assert isinstance(a.plant_scene, Bumpy) and a.plant_scene == b.plant_scene
    assert a.plant_scene.max_height == cfg.bump_height
    c = task.draw_episode(cfg.seed, 4, dr=True)
    assert not np.array_equal(a.goal, c.goal) and a.plant_scene != c.plant_scene
    assert task.draw_episode(cfg.seed + 1, 3, dr=True).plant_scene != a.plant_scene
    # without domain randomisation the plant stands on the MPC's terrain
    plain = task.draw_episode(cfg.seed, 3, dr=False)
    np.testing.assert_array_equal(plain.goal, a.goal)
    assert plain.plant_scene == plain.mpc_scene == a.mpc_scene
    # the MPPI seed of an episode (stream 1) is fixed by (seed, episode) too
    seeds = [int_seed(episode_rng(cfg.seed, e, 1)) for e in (3, 3, 4)]
    assert seeds[0] == seeds[1] != seeds[2]
    goals = np.array([task.draw_episode(cfg.seed, e).goal for e in range(200)])
    lo, hi = np.array(task.goal_space.ranges).T
    assert np.all(goals >= lo) and np.all(goals <= hi)
    assert goals.shape == (200, 3)


def test_config_conflicts_name_the_keys():
    a = {"task": "flat", "episodes": 10, "controller": {"horizon": 40}}
    b = {"task": "slope", "episodes": 20, "controller": {"horizon": 50}}
    c = config_conflicts(a, b)
    assert any(s.startswith("task:") for s in c)
    assert any(s.startswith("controller.horizon:") for s in c)
    assert not any(s.startswith("episodes") for s in c)
    # a setting added since the run was saved: its default is what the run did
    new = {"task": "flat", "controller": {"horizon": 40, "mpc_ground": "exact"}}
    defaults = {"task": "flat", "controller": {"horizon": 40, "mpc_ground": "exact"}}
    assert config_conflicts(a, new, defaults=defaults) == []
    changed = {"task": "flat", "controller": {"horizon": 40, "mpc_ground": "plane"}}
    assert config_conflicts(a, changed, defaults=defaults) == [
        "controller.mpc_ground: 'exact' (saved) vs 'plane' (now)"
    ]


def test_terminal_value_weight():
    net = ValueNet(20, 2, seed=1)
    v = TerminalValue(net, weight=0.0)
    o = np.random.default_rng(0).normal(size=(4, 20))
    np.testing.assert_array_equal(v(o, np.zeros(2)), np.zeros(4))
    v.weight = 1.0
    np.testing.assert_allclose(
        v(o, np.zeros(2)), net(o, np.zeros(2)).detach().numpy(), rtol=1e-5, atol=1e-6
    )


# A frictionless unit point mass on a slider, force-controlled.
POINT_MASS = """
<mujoco>
  <option timestep="0.01" gravity="0 0 0"/>
  <worldbody>
    <body name="mass">
      <joint name="x" type="slide" axis="1 0 0"/>
      <geom type="sphere" size="0.1" mass="1"/>
    </body>
  </worldbody>
  <actuator><motor joint="x" ctrllimited="true" ctrlrange="-2 2"/></actuator>
  <sensor><jointpos name="pos" joint="x"/><jointvel name="vel" joint="x"/></sensor>
</mujoco>
"""


def test_target_is_the_discounted_cost_plus_discounted_terminal_value():
    model = mujoco.MjModel.from_xml_string(POINT_MASS)
    H, hold, gamma = 6, 2, 0.9
    cfg = MPPIConfig(
        num_samples=1,
        horizon=H,
        control_period=0.02,
        model_dt=0.01,
        noise_sigma=0.5,
        gamma=gamma,
        include_nominal=True,
        nthread=0,
    )

    def running(batch):  # c_t = x_t^2 + 0.1 u_t^2
        return batch.sensordata[:, :H, 0] ** 2 + 0.1 * batch.controls[..., 0] ** 2

    def terminal(batch):  # V(x_H) = 3 x_H^2 + v_H
        sd = batch.sensordata[:, -1]
        return 3.0 * sd[:, 0] ** 2 + sd[:, 1]

    mppi = MPPI(model, running, config=cfg, terminal_cost=terminal)
    data = mujoco.MjData(model)
    data.qpos[0], data.qvel[0] = 0.4, -0.3
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    x0 = np.empty(mujoco.mj_stateSize(model, full))
    mujoco.mj_getState(model, data, x0, full)
    U = np.linspace(-1.0, 1.5, H)[:, None]

    y = solve_target(mppi, x0, None, nominal=U)

    # by hand: step the model, c_t from the state at knot t, V at knot H
    d = mujoco.MjData(model)
    mujoco.mj_setState(model, d, x0, full)
    expected = 0.0
    for t in range(H):
        mujoco.mj_forward(model, d)
        expected += gamma**t * (d.sensordata[0] ** 2 + 0.1 * U[t, 0] ** 2)
        d.ctrl[0] = U[t, 0]
        mujoco.mj_step(model, d, nstep=hold)
    mujoco.mj_forward(model, d)
    expected += gamma**H * (3.0 * d.sensordata[0] ** 2 + d.sensordata[1])
    assert y == pytest.approx(expected, rel=1e-9, abs=1e-12)
    # a zero terminal value gives the running part only
    mppi0 = MPPI(model, running, config=cfg, terminal_cost=lambda b: np.zeros(1))
    y0 = solve_target(mppi0, x0, None, nominal=U)
    assert y0 == pytest.approx(
        expected - gamma**H * (3.0 * d.sensordata[0] ** 2 + d.sensordata[1])
    )
    mppi.close()
    mppi0.close()


def test_cli_train_and_refused_resume(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["train", "--task", "flat", "--horizon", "10", "--samples", "8"]
    args += ["--episodes", "1", "--episode-s", "0.2", "--out", str(out)]
    assert main([*args, "--no-progress"]) == 0
    assert (out / "value.npz").is_file() and (out / "config.toml").is_file()
    rc = main(["train", "--resume", "--out", str(out), "--horizon", "12"])
    assert rc == 2
    assert "refusing to resume" in capsys.readouterr().err


def test_a_stop_while_the_curve_is_drawn_waits_until_the_save_is_done(
    tmp_path, monkeypatch
):
    """A Ctrl-C that lands in the learning curve's drawing (where the plotting
    library's first use imports extension modules, and an import cut short fails
    as an ImportError) waits until the episode's files are written, then stops."""
    import os
    import signal

    import gcmpc.rundir as rundir

    drawn = []
    curve = rundir.plot_learning_curve

    def stopped_midway(log, path, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # the stop lands here
        drawn.append(len(log))
        curve(log, path, **kwargs)

    monkeypatch.setattr(rundir, "plot_learning_curve", stopped_midway)
    with pytest.raises(KeyboardInterrupt):
        train(tiny(episodes=3).make_task(), tiny(episodes=3), tmp_path)
    assert drawn == [1]  # the first episode's save, drawn to its end
    assert (tmp_path / "learning_curve.png").is_file()
    for name in ("train_log.jsonl", "value.npz", STATE_FILE):
        assert (tmp_path / name).is_file(), name


@pytest.mark.slow
def test_sigterm_stops_like_ctrl_c_and_resume_goes_on(tmp_path):
    import json
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    args = [sys.executable, "-m", "gcmpc.cli", "train", "--task", "flat"]
    args += ["--horizon", "6", "--samples", "6", "--episode-s", "0.3"]
    # far more episodes than it runs before the signal, so that it is still
    # training when the signal comes, however slow the machine
    args += ["--episodes", "400", "--no-progress", "--out", str(out)]
    proc = subprocess.Popen(
        args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        log = out / "train_log.jsonl"
        deadline = time.monotonic() + 120
        while not (log.is_file() and log.read_text().count("\n") >= 1):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        assert proc.poll() is None, "training ended before the signal"
        proc.send_signal(signal.SIGTERM)
        stdout, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, (stdout, err)
    assert "interrupted" in err
    done = len(log.read_text().splitlines())
    assert 1 <= done < 400
    rc = main(["train", "--resume", "--episodes", str(done + 1), "--out", str(out)])
    assert rc == 0
    rows = [json.loads(x) for x in log.read_text().splitlines()]
    assert [r["episode"] for r in rows] == list(range(done + 1))


def test_sigterm_interrupts_inside_the_block_and_restores_the_handler_after():
    import signal

    from gcmpc.rundir import sigterm_interrupts

    seen = []
    before = signal.signal(signal.SIGTERM, lambda *_: seen.append("outer"))
    try:
        with pytest.raises(KeyboardInterrupt):
            with sigterm_interrupts():
                signal.raise_signal(signal.SIGTERM)
                seen.append("not interrupted")
        assert seen == []
        signal.raise_signal(signal.SIGTERM)  # the handler of before, again
        assert seen == ["outer"]
    finally:
        signal.signal(signal.SIGTERM, before)


def test_cli_flags_reach_the_train_config():
    from gcmpc.cli import build_parser
    from gcmpc.commands.train import resolve_config

    flags = ["train", "--task", "slope", "--buffer-size", "30000", "--spin-kick", "4"]
    flags += ["--flat-share", "0.3", "--start-heading", "random"]
    cfg = resolve_config(build_parser().parse_args(flags))
    assert (cfg.task, cfg.buffer_size, cfg.spin_kick) == ("slope", 30000, 4.0)
    assert cfg.flat_share == 0.3 and cfg.make_task().flat_share == 0.3
    assert cfg.make_task().start_heading == "random"
    assert cfg.controller.horizon == 46
    default = resolve_config(build_parser().parse_args(["train", "--task", "flat"]))
    assert default.buffer_size == 3000 and default.controller.horizon == 40


def test_recipes_train_the_shipped_values_or_the_papers_form():
    from gcmpc.cli import build_parser
    from gcmpc.commands.train import resolve_config
    from gcmpc.diablo.training import train_recipe
    from gcmpc.diablo.values import load_value, shipped_value

    def parse(*flags):
        return resolve_config(build_parser().parse_args(["train", *flags]))

    # the slope values shipped: their training run's settings are the recipe's
    for name in ("slope_dr", "slope_nodr"):
        meta = load_value(shipped_value(name)).meta["train_config"]
        cfg = parse("--task", "slope", "--dr" if meta["dr"] else "--no-dr")
        assert cfg.slope_goal == meta["slope_goal"] == "heading"
        assert cfg.controller.obs_yaw == meta["controller"]["obs_yaw"] == "none"
        assert cfg.controller.horizon == meta["controller"]["horizon"]
        assert cfg.controller.model_dt == meta["controller"]["model_dt"]
        assert cfg.buffer_size == meta["buffer_size"] == 30000
        assert cfg.field_share == meta["field_share"] == 0.5
    assert parse("--task", "slope", "--field-share", "0").field_share == 0.0
    paper = parse("--task", "slope", "--recipe", "paper")
    assert (paper.slope_goal, paper.controller.obs_yaw) == ("plane", "world")
    assert (paper.buffer_size, paper.field_share) == (3000, 0.0)
    assert parse("--task", "flat") == train_recipe("flat", "paper")
    with pytest.raises(ValueError, match="recipe must be one of"):
        train_recipe("slope", "best")
