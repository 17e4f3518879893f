"""`gcmpc track`: files written, flags resolved, bad inputs refused in one line."""

import ctypes.util
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from gcmpc.cli import build_parser, main
from gcmpc.commands.track import resolve
from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.scenarios import START_S, ReferenceConfig, TrackConfig, build

TINY = ["--duration", "0.3", "--horizon", "10", "--samples", "8"]


def _args(*argv):
    return build_parser().parse_args(["track", *argv])


def test_tiny_run_writes_config_metrics_plot(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(
        ["track", *TINY, "--value", "none", "--no-video", "--json", "--out", str(out)]
    )
    assert rc == 0
    printed = json.loads(capsys.readouterr().out)
    for name in ("config.toml", "metrics.json", "track.png"):
        assert (out / name).is_file(), name
    assert not (out / "track.mp4").exists()
    metrics = json.loads((out / "metrics.json").read_text())
    for key in (
        "fell",
        "fall_time_s",
        "rms_error_m",
        "max_error_m",
        "cumulative_cost",
        "compute_ms",
        "deadline_misses",
        "interrupted",
        "max_abs_yaw_rate",
        "cost_terms",
    ):
        assert key in metrics and key in printed, key
    assert 0.0 <= metrics["max_abs_yaw_rate"] < 4.0  # standing, 0.3 s
    assert set(metrics["compute_ms"]) == {"p50", "p99", "max"}
    assert metrics["cycles"] == 30 and not metrics["interrupted"]
    assert printed["files"]["plot"] == str(out / "track.png")
    # the per-cycle traces: one row a cycle, the yaw-rate metric from them
    with np.load(out / "episode.npz") as tr:
        assert tr["t"].shape == (30,) and tr["pose"].shape == (30, 3)
        assert tr["actual"].shape == (30, 2) and tr["compute_ms"].shape == (30,)
        assert metrics["max_abs_yaw_rate"] == np.abs(tr["actual"][:, 1]).max()
        # the stage cost by term, per cycle and over the run
        for name in ("speed", "yaw_rate", "tip"):
            assert tr[f"cost_{name}"].shape == (30,), name
            assert metrics["cost_terms"][name] == pytest.approx(
                tr[f"cost_{name}"].sum()
            )
    cfg = tomllib.loads((out / "config.toml").read_text())
    assert cfg["task"] == "flat" and cfg["value"] == "none"
    assert cfg["controller"]["horizon"] == 10
    assert cfg["controller"]["num_samples"] == 8
    assert cfg["sim"]["duration_s"] == 0.3
    # the written config reproduces the run's settings
    again, _ = resolve(_args("--config", str(out / "config.toml")))
    first, _ = resolve(_args(*TINY, "--value", "none", "--no-video", "--out", str(out)))
    assert again == first


def test_defaults_and_precedence(tmp_path):
    cfg, value = resolve(_args("--value", "none"))
    assert value is None
    assert (cfg.controller.horizon, cfg.controller.num_samples) == (60, 35)
    assert cfg.sim.duration_s == 20.0 and cfg.out_dir.startswith("runs")
    ramps, _ = resolve(_args("--task", "ramps"))
    # the course (14 m) at 1 m/s, plus 2 s
    assert ramps.sim.duration_s == pytest.approx(16.0)
    # each task's start from rest, written as the number it is
    assert (cfg.reference.start_s, ramps.reference.start_s) == (
        START_S["flat"],
        START_S["ramps"],
    )
    for task in ("flat", "ramps"):
        cfg0, _ = resolve(_args("--task", task, "--start-time", "0.5"))
        assert cfg0.reference.start_s == 0.5
    toml = tmp_path / "c.toml"
    toml.write_text(
        'task = "slope"\n[controller]\nhorizon = 25\n[sim]\nduration_s = 3.0\n'
    )
    args = ("--config", str(toml), "--duration", "1.5")
    cfg, _ = resolve(_args(*args, "--value", "none"))
    assert cfg.task == "slope" and cfg.controller.horizon == 25
    assert cfg.controller.num_samples == 35
    assert cfg.sim.duration_s == 1.5
    # with the shipped slope value: its trained MPC settings, the config's horizon
    cfg, value = resolve(_args(*args))
    assert value is not None and cfg.value.endswith("slope_dr.npz")
    assert cfg.controller.horizon == 25 and cfg.controller.num_samples == 30
    cfg, _ = resolve(_args("--budget-batches", "4", "--latency", "async"))
    assert cfg.controller.budget_batches == 4 and cfg.sim.latency == "async"
    # the goals in the slack: on unless turned off
    assert resolve(_args("--realtime"))[0].sim.early_goals
    assert not resolve(_args("--realtime", "--no-early-goals"))[0].sim.early_goals
    cfg, _ = resolve(_args("--budget-miss-rate", "0.005"))
    assert cfg.controller.budget_miss_rate == 0.005
    cfg, _ = resolve(_args("--budget-miss-rate", "0"))
    assert cfg.controller.budget_miss_rate is None  # 0: no margin
    # the floor that yields: off unless asked for (0: off again)
    assert resolve(_args("--realtime"))[0].controller.budget_least is None
    cfg, _ = resolve(_args("--realtime", "--budget-least", "4"))
    assert cfg.controller.budget_least == 4
    assert cfg.controller.mppi_config().budget_least == 4
    cfg, _ = resolve(_args("--realtime", "--budget-least", "0"))
    assert cfg.controller.budget_least is None
    cfg, _ = resolve(_args("--antithetic", "--elites", "2"))
    mppi = cfg.controller.mppi_config()
    assert (mppi.antithetic, mppi.elites) == (True, 2)
    cfg, _ = resolve(_args("--value", "none"))
    assert (cfg.controller.antithetic, cfg.controller.elites) == (False, 0)
    # the shipped flat value's run setting, and the flag that turns it off
    assert resolve(_args())[0].controller.antithetic is True
    assert resolve(_args("--no-antithetic"))[0].controller.antithetic is False
    assert resolve(_args())[0].controller.mpc_warmstart is False
    # the least rollouts under a budget: both shipped values' run setting (the
    # library's default is 3), and the flag over it
    slope, _ = resolve(_args("--task", "slope", "--realtime"))
    flat, _ = resolve(_args("--realtime"))
    assert (slope.controller.budget_batches, flat.controller.budget_batches) == (5, 5)
    assert ControllerConfig().budget_batches == 3
    for task in ("slope", "flat"):
        cfg, _ = resolve(_args("--task", task, "--realtime", "--budget-batches", "3"))
        assert cfg.controller.budget_batches == 3
    cfg, _ = resolve(_args("--mpc-warmstart"))
    assert cfg.controller.mpc_warmstart is True
    # a flag on top of the value's trained controller
    cfg, _ = resolve(_args(*args, "--temperature", "30"))
    assert cfg.controller.temperature == 30.0 and cfg.controller.horizon == 25


@pytest.mark.parametrize("task", ["flat", "ramps"])
def test_a_scenario_starts_its_reference_as_its_config_says(task):
    def start(**ref):
        cfg = TrackConfig(task=task, reference=ReferenceConfig(**ref))
        _task, _terrain, reference, _planner, controller = build(cfg)
        controller.close()
        return reference.start_s

    assert start() == START_S[task]  # unset: the task's
    assert start(start_s=0.0) == 0.0 and start(start_s=1.5) == 1.5


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--duration", "-1"], "--duration must be > 0"),
        (["--value", "/nonexistent/v.npz"], "does not exist"),
        (["--horizon", "0"], "horizon must be >= 1"),
        (["--budget-batches", "0"], "budget_batches must be >= 1"),
        (["--budget-miss-rate", "1"], "--budget-miss-rate must be below 1"),
        (["--budget-least", "-2"], "--budget-least must be >= 0"),
        (["--temperature", "0"], "temperature (beta) must be > 0"),
        (["--elites", "30"], "elites must be 0 or an integer below 29"),
        (["--warmup-cycles", "-1"], "sim.warmup_cycles must be a whole number >= 0"),
        (["--start-time", "-1"], "reference.start_s must be >= 0"),
        (["--sched-fifo", "0"], "sched_priority must be a whole number in [1, 99]"),
    ],
)
def test_bad_values_give_one_line_errors(tmp_path, capsys, argv, needle):
    rc = main(["track", *argv, "--no-video", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err and err.startswith("gcmpc track: error:")
    assert len(err.strip().splitlines()) == 1


def test_unknown_task_in_config_is_refused(tmp_path, capsys):
    toml = tmp_path / "c.toml"
    toml.write_text('task = "moon"\n')
    assert main(["track", "--config", str(toml)]) == 2
    assert "task" in capsys.readouterr().err


def test_checkpoint_for_another_task_is_refused(tmp_path, capsys, make_value):
    path = make_value(
        tmp_path / "slope.npz",
        "slope",
        46,
        train_config={"controller": {"model_dt": 0.0025, "noise_knots": None}},
    )
    rc = main(["track", "--task", "flat", "--value", str(path), *TINY, "--no-video"])
    err = capsys.readouterr().err
    assert rc == 2 and "task 'slope'" in err and "'flat'" in err
    # on its own task it is accepted and sets the horizon
    cfg, value = resolve(_args("--task", "slope", "--value", str(path)))
    assert value is not None and cfg.controller.horizon == 46
    assert cfg.value == str(path)
    # ... and the MPC settings it was trained under, unless a flag overrides them
    assert cfg.controller.model_dt == 0.0025 and cfg.controller.noise_knots is None
    cfg, _ = resolve(_args("--task", "slope", "--value", str(path), "--horizon", "30"))
    assert cfg.controller.horizon == 30 and cfg.controller.model_dt == 0.0025


def _osmesa_missing() -> bool:
    return ctypes.util.find_library("OSMesa") is None


@pytest.mark.slow
@pytest.mark.skipif(
    _osmesa_missing() and not os.environ.get("DISPLAY"),
    reason="no display and libOSMesa not installed (apt-get install libosmesa6)",
)
def test_video_run_writes_an_mp4(tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ)
    if not env.get("DISPLAY"):
        env.setdefault("MUJOCO_GL", "osmesa")
    cmd = [sys.executable, "-m", "gcmpc.cli", "track", "--duration", "0.2"]
    cmd += ["--horizon", "10", "--samples", "8", "--json", "--out", str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    files = json.loads(res.stdout)["files"]
    mp4 = Path(files["video"])
    assert mp4 == out / "track.mp4" and mp4.stat().st_size > 1000
    import imageio.v3 as iio

    frames = iio.imread(mp4)
    assert frames.shape[1:] == (240, 320, 3)
    assert len(frames) >= 5  # 0.2 s at 30 frames per simulated second
    assert frames.std() > 1.0  # not a blank image


def test_shipped_values_are_the_defaults_per_task():
    from gcmpc.diablo.scenarios import scenario_value

    assert scenario_value("flat", "auto").path.name == "flat.npz"
    for task in ("slope", "ramps"):
        trained = scenario_value(task, "auto")
        assert trained.path.name == "slope_dr.npz", task
        assert trained.kind == "slope" and trained.goal_dim == 3
        meta = trained.meta
        assert meta["horizon"] == 46 and meta["train_config"]["dr"] is True
        assert trained.controller.horizon == 46
    assert scenario_value("flat", "none") is None


@pytest.mark.parametrize("stolen", [0.0, 0.2])
def test_the_summary_says_when_the_hypervisor_took_the_cpu(
    tmp_path, capsys, monkeypatch, stolen
):
    import gcmpc.commands.track as track

    monkeypatch.setattr(track.CpuClock, "share", lambda self: stolen)
    out = tmp_path / "run"
    argv = ["track", *TINY, "--value", "none", "--no-video", "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["machine"]["cpu_steal_share"] == stolen
    assert ("hypervisor took 20.0 % of the CPU" in printed) == (stolen > 0)


def test_the_run_logs_its_rollouts_time_and_the_speed_per_step(tmp_path):
    out = tmp_path / "r"
    assert (
        main(["track", *TINY, "--value", "none", "--no-video", "--out", str(out)]) == 0
    )
    metrics = json.loads((out / "metrics.json").read_text())
    ep = np.load(out / "episode.npz")
    assert ep["rollout_ms"].shape == ep["compute_ms"].shape == (metrics["plans"],)
    assert (ep["rollout_ms"] > 0).all() and (ep["rollout_ms"] < ep["compute_ms"]).all()
    # 8 rollouts of 10 knots at the 10 ms period on the 5 ms step: 21 steps
    # each, 4 rounds of the pool on 2 threads
    nthread = os.cpu_count() or 1
    rounds = -(-8 // nthread)
    want = np.median(1e3 * ep["rollout_ms"] / (rounds * 21))
    assert metrics["rollout_step_us"] == pytest.approx(want, rel=1e-12)


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="Linux only")
def test_the_pools_threads_are_pinned_unless_asked_not_to_and_the_run_says_where(
    tmp_path,
):
    from gcmpc.machine import pin_plan

    base = ["track", *TINY, "--value", "none", "--no-video"]
    want = pin_plan(os.cpu_count() or 1, os.sched_getaffinity(0)) or []
    for flags, pin, cpus in (([], True, want), (["--no-pin-threads"], False, [])):
        out = tmp_path / f"pin-{pin}"
        assert main([*base, *flags, "--out", str(out)]) == 0
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["machine"]["rollout_threads_pinned"] == cpus
        config = tomllib.loads((out / "config.toml").read_text())
        assert config["controller"]["pin_threads"] is pin


def test_the_summary_says_when_the_budget_left_only_its_least_rollouts(
    tmp_path, capsys
):
    base = ["track", *TINY, "--value", "none", "--no-video"]
    # a budget no cycle can keep: every cycle runs its first batch, 3 of K = 8
    assert main([*base, "--time-budget-ms", "0.001", "--out", str(tmp_path / "a")]) == 0
    printed = capsys.readouterr().out
    metrics = json.loads((tmp_path / "a" / "metrics.json").read_text())
    us = metrics["rollout_step_us"]
    assert (
        f"3.0 rollouts per cycle on average, at {us:.1f} us a physics step" in printed
    )
    assert metrics["floor_samples"] == 3
    assert metrics["floor_cycles"] == metrics["cycles"] > 0
    assert metrics["mean_samples"] == 3.0
    n = metrics["cycles"]
    assert f"note: {n} of {n} cycles ran only the budget's least rollouts" in printed
    # without a budget every cycle runs all K: nothing to note
    assert main([*base, "--out", str(tmp_path / "b")]) == 0
    printed = capsys.readouterr().out
    metrics = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert "floor_cycles" not in metrics and metrics["mean_samples"] == 8.0
    assert "least rollouts" not in printed


def test_the_summary_says_when_the_late_commands_ran_only_the_least_rollouts(
    tmp_path, capsys
):
    base = ["track", *TINY, "--value", "none", "--no-video", "--delay-ms", "13"]
    # every command 13 ms late, every cycle at the budget's least rollouts
    out = tmp_path / "a"
    assert main([*base, "--time-budget-ms", "0.001", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    n = metrics["cycles"]
    assert metrics["deadline_misses"] == metrics["floor_late"] == n > 0
    fc = metrics["floor_compute_ms"]
    assert 0 < fc["p50"] <= fc["p99"]
    assert f"note: {n} of the {n} late cycles ran only the budget's least" in printed
    late = np.load(out / "episode.npz")["late"]
    assert late.dtype == bool and late.tolist() == [True] * n
    # late with all K rollouts (no budget): not the floor's, nothing to say of it
    assert main([*base, "--out", str(tmp_path / "b")]) == 0
    printed = capsys.readouterr().out
    metrics = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert (
        metrics["deadline_misses"] == metrics["cycles"] and "floor_late" not in metrics
    )
    assert "late cycles ran only" not in printed


def test_the_summary_says_when_the_horizon_is_not_the_values_own(
    tmp_path, capsys, make_value
):
    path = make_value(tmp_path / "v.npz", "flat", 12)
    base = ["track", "--value", path, "--duration", "0.3", "--samples", "8"]
    assert main([*base, "--no-video", "--out", str(tmp_path / "a")]) == 0
    assert "(value, H=12, K=8)" in capsys.readouterr().out
    argv = [*base, "--horizon", "6", "--no-video", "--out", str(tmp_path / "b")]
    assert main(argv) == 0
    assert "(value, H=6 of 12 trained, K=8)" in capsys.readouterr().out


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux only")
def test_sched_fifo_runs_the_episode_in_that_class_and_says_so(
    tmp_path, monkeypatch, capsys
):
    """--sched-fifo: the episode runs in SCHED_FIFO (here a stand-in for the OS's
    class, no real change), metrics.json says which class it ran in, and the
    class before is back after; without the permission, one line says how."""
    state = {"policy": os.SCHED_OTHER, "priority": 0, "allowed": True, "seen": []}

    def setscheduler(pid, policy, param):
        if not state["allowed"]:
            raise PermissionError(1, "Operation not permitted")
        state.update(policy=policy, priority=param.sched_priority)

    monkeypatch.setattr(os, "sched_getscheduler", lambda pid: state["policy"])
    monkeypatch.setattr(
        os, "sched_getparam", lambda pid: os.sched_param(state["priority"])
    )
    monkeypatch.setattr(os, "sched_setscheduler", setscheduler)
    out = tmp_path / "run"
    argv = ["track", *TINY, "--value", "none", "--no-video", "--sched-fifo", "30"]
    assert main([*argv, "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["machine"]["scheduling"] == "fifo 30"
    assert tomllib.loads((out / "config.toml").read_text())["sched_priority"] == 30
    assert state["policy"] == os.SCHED_OTHER and state["priority"] == 0
    state["allowed"] = False
    capsys.readouterr()
    assert main([*argv, "--out", str(tmp_path / "denied")]) == 2
    err = capsys.readouterr().err
    assert (
        err.startswith("gcmpc track: error: sched_priority = 30")
        and "CAP_SYS_NICE" in err
    )
