"""``gcmpc track``: drive the Diablo along a reference and record the run.

Tasks (:mod:`gcmpc.diablo.scenarios`): ``flat`` (the figure eight on flat ground),
``slope`` (the figure eight on the rolling sloped field), ``ramps`` (straight over
the 15 deg ramp course at 1 m/s; the episode lasts the course length / v + 2 s
unless set).

Value: ``--value PATH`` (a checkpoint of ``gcmpc train``; one trained for another
task is refused), ``--value none`` (plain MPC), or by default a checkpoint shipped
in the package (``gcmpc/diablo/checkpoints/flat.npz`` on flat ground, ``slope_dr.npz``,
trained with bumpy-ground randomisation, on the slope and the ramps, else
``slope_nodr.npz``) if one exists, else plain MPC with
a horizon long enough not to fall (60 steps, 35 samples). With a value the default
horizon is the checkpoint's (in real time, ``--realtime`` or ``--delay-ms``, its
``controller.realtime_horizon`` where its run settings have one), and every other
controller setting is the one it was trained with
(:func:`gcmpc.diablo.values.trained_controller`) unless set.

Settings resolve as defaults < ``--config FILE.toml`` < flags; the resolved config
is written next to the results (``config.toml``) with ``metrics.json``, ``track.png``
(path over the terrain map, goals vs velocities, compute time against the 10 ms
cycle), ``episode.npz`` (the per-cycle traces: time, pose, reference, goal,
achieved (v, w), stage cost, compute time, rollouts used) and ``track.mp4``
(offscreen, unless ``--no-video``). Ctrl-C stops the run
after the current cycle and still writes what was done (``"interrupted": true``).
"""

from __future__ import annotations

import argparse
import io
import json
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from gcmpc.checks import nonnegative, positive
from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.model import SURROGATE_SOLVERS
from gcmpc.diablo.scenarios import (
    PAPER_START_S,
    PLAIN_HORIZON,
    PLAIN_SAMPLES,
    START_S,
    TASKS,
    TrackConfig,
    build,
    max_abs_yaw_rate,
    ramp_duration,
    reference_path,
    run_built,
    scenario_value,
)
from gcmpc.diablo.values import TrainedValue, trained_controller, value_label
from gcmpc.loop import (
    GOALS_FROM,
    LATENCY_MODES,
    REALTIME_MISS_RATE,
    WARMUP_CYCLES,
    realtime_budget,
)
from gcmpc.machine import STOLEN_NOTICE, CpuClock, fifo_scheduling
from gcmpc.machine import describe as describe_machine
from gcmpc.mppi import BUDGET_MODES, budget_batch_ends

#: the summary notes when at least this share of a budgeted run's cycles ran only
#: the budget's least rollouts (the machine's speed, not the controller, set them)
FLOOR_NOTICE = 0.5
#: ... and says where the late commands came from when more than this share of
#: the controller calls were late (the real-time goal line: at most 1 %)
LATE_NOTICE = 0.01


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "track",
        help="track a figure eight (flat, slope) or climb the ramp course",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--task", choices=TASKS, default=None, help="flat (default)")
    p.add_argument(
        "--value",
        default=None,
        help="value checkpoint (.npz), several comma-separated (an ensemble), "
        "'none' for plain MPC, or 'auto' (default)",
    )
    p.add_argument(
        "--horizon",
        type=int,
        default=None,
        help="MPC horizon (steps; default: the value's, or in real time its "
        "controller.realtime_horizon where it has one, as the shipped flat and slope "
        "values do)",
    )
    p.add_argument("--samples", type=int, default=None, help="MPPI rollouts K")
    p.add_argument(
        "--temperature",
        type=float,
        default=None,
        help="MPPI softmax temperature (controller.temperature; default: the "
        "value's training controller's, 10)",
    )
    p.add_argument("--duration", type=float, default=None, help="episode length (s)")
    p.add_argument("--seed", type=int, default=None, help="controller seed (0)")
    p.add_argument("--nthread", type=int, default=None, help="rollout threads")
    p.add_argument(
        "--pin-threads",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="pin the rollout pool's threads one to each CPU where it has one for "
        "every CPU (controller.pin_threads, on: more rollouts a cycle in real time)",
    )
    p.add_argument(
        "--sched-fifo",
        type=int,
        default=None,
        metavar="PRIORITY",
        help="run the episode in Linux's real-time scheduling class SCHED_FIFO at "
        "this priority, 1-99 (sched_priority; needs root or CAP_SYS_NICE): 15-50 %% "
        "more rollouts a real-time cycle on a 2-core virtual machine",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        default=None,
        help="the measured compute time delays each command (late = missed)",
    )
    p.add_argument(
        "--latency",
        choices=LATENCY_MODES,
        default=None,
        help="with --realtime: 'next' (default, sim.latency): every command "
        "applies from the next cycle's start, planned from the state predicted "
        "there; or, until a command arrives, 'hold' the previous one, follow the "
        "previous 'plan' in time, or that and 'predict' the state at the expected "
        "latency to plan from; or 'async': plan back to back while the plant "
        "follows the newest plan in time",
    )
    p.add_argument(
        "--goals-from",
        choices=GOALS_FROM,
        default=None,
        help="with --latency next or predict: the goals of a plan made from a "
        "predicted state start from the pose measured now ('measured', default, "
        "sim.goals_from) or from the predicted state's pose ('predicted')",
    )
    p.add_argument(
        "--early-goals",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="with --latency next: make the next cycle's goals once the command "
        "is out, in what is left of the period, from the pose the plan starts "
        "from (default, sim.early_goals; work past the period counts as the next "
        "cycle's), or at the next cycle's start from the pose measured then "
        "(--no-early-goals, the paper's form)",
    )
    p.add_argument(
        "--early-scene",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="with the goals in the slack: the MPC poses its ground for the next "
        "cycle there too (sim.early_scene)",
    )
    p.add_argument(
        "--delay-ms",
        type=float,
        default=None,
        help="a real-time run in which every command takes this many ms instead "
        "of its measured compute time: a run that does not depend on the "
        "machine's speed or load (implies "
        "--realtime; no time budget unless --time-budget-ms; sim.delay_ms)",
    )
    p.add_argument(
        "--warmup-cycles",
        type=int,
        default=None,
        help="with --realtime: control cycles the controller runs from the start "
        "and forgets before the clock starts, so that its first-use costs do not "
        f"make the first commands late (sim.warmup_cycles, {WARMUP_CYCLES}; 0: "
        "none)",
    )
    p.add_argument(
        "--support-z",
        type=float,
        default=None,
        help="terminal states more than this many training stds from the value's "
        "data get the largest value (0: off; controller.support_z)",
    )
    p.add_argument(
        "--support-width",
        type=float,
        default=None,
        help="with --support-z: a soft bound, each this many stds past it divide "
        "the rollout's weight by e (0: the hard bound; controller.support_width)",
    )
    p.add_argument(
        "--ensemble-kappa",
        type=float,
        default=None,
        help="with an ensemble of values: terminal cost = mean + KAPPA x std over "
        "the members (controller.ensemble_kappa, 1)",
    )
    p.add_argument(
        "--antithetic",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="draw the noise in mirrored pairs, eps and -eps (controller.antithetic; "
        "off unless the value's run settings choose it: gcmpc value)",
    )
    p.add_argument(
        "--elites",
        type=int,
        default=None,
        help="sample the last cycle's N lowest-cost sequences again, shifted one "
        "knot, in place of N noise samples (controller.elites, 0: none)",
    )
    p.add_argument(
        "--time-budget-ms",
        type=float,
        default=None,
        help="a cycle runs fewer rollouts rather than run past this many ms "
        "(controller.time_budget); with --realtime the default is 0.9 of the "
        "control period with --latency next, else 0.8; 0: no budget, every "
        "rollout every cycle",
    )
    p.add_argument(
        "--budget-mode",
        choices=BUDGET_MODES,
        default=None,
        help="how a time budget cuts a cycle: one rollout call 'sized' to the time "
        "left (default, unless the value's run settings choose another: gcmpc "
        "value), two calls 'refined' (the second sized "
        "by the first's speed), calls of shrinking size that 'filled' it, or "
        "whole 'batches' of the rollouts in turn (controller.budget_mode)",
    )
    p.add_argument(
        "--budget-batches",
        type=int,
        default=None,
        help="under a time budget a cycle runs at least K / N rollouts, the first "
        "of N batches (controller.budget_batches: the value's run setting where "
        f"it has one, else {ControllerConfig.budget_batches}): a larger N trades "
        "rollouts for punctuality",
    )
    p.add_argument(
        "--budget-least",
        type=int,
        default=None,
        metavar="N",
        help="under a time budget: where even the first batch is expected to end "
        "past it (a slow stretch of the machine), a cycle runs as many rollouts "
        "as are expected to fit, at least N (controller.budget_least: the "
        "value's run setting where it has one, else "
        f"{ControllerConfig.budget_least or 'off'}; 0: off, the first batch "
        "always)",
    )
    p.add_argument(
        "--budget-miss-rate",
        type=float,
        default=None,
        help="under a time budget: the share of cycles that may end past it; the "
        "cycles keep a margin learned from their overruns (controller."
        "budget_miss_rate; with --realtime the default is 0.005; 0: no margin)",
    )
    p.add_argument(
        "--mpc-ground",
        choices=("exact", "coarse", "plane", "wheels"),
        default=None,
        help="the MPC's model of uneven ground (default: controller.mpc_ground)",
    )
    p.add_argument(
        "--mpc-solver",
        choices=tuple(SURROGATE_SOLVERS),
        default=None,
        help="the surrogate's constraint solver (default: controller.mpc_solver)",
    )
    p.add_argument(
        "--mpc-warmstart",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the surrogate's solver starts each step from the last step's "
        "accelerations (default: controller.mpc_warmstart)",
    )
    p.add_argument("--radius", type=float, default=None, help="lemniscate r (m)")
    p.add_argument("--period", type=float, default=None, help="lemniscate T (s)")
    p.add_argument("--speed", type=float, default=None, help="ramps speed (m/s)")
    p.add_argument(
        "--start-time",
        type=float,
        default=None,
        help="seconds the reference takes to reach its speed from rest "
        "(reference.start_s; default: the task's, "
        + ", ".join(f"{task} {s:g}" for task, s in START_S.items())
        + f"; 0: at once, as the paper's figure eight, {PAPER_START_S:g})",
    )
    p.add_argument("--config", type=Path, default=None, help="TOML config file")
    p.add_argument("--out", type=Path, default=None, help="output folder")
    p.add_argument(
        "--video",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="record the offscreen MP4 (default on; --no-video skips it)",
    )
    p.add_argument(
        "--video-kind",
        choices=("auto", "mujoco", "sketch"),
        default=None,
        help="auto (default): MuJoCo's offscreen rendering, or a matplotlib sketch "
        "where no OpenGL context can be made; mujoco or sketch to insist on one",
    )
    p.add_argument(
        "--viewer",
        action="store_true",
        help="show MuJoCo's interactive viewer instead of recording a video",
    )
    p.add_argument("--json", action="store_true", help="print only the JSON metrics")
    p.set_defaults(func=run)


# ------------------------------------------------------------------ resolution


def _load_toml(path: Path) -> dict:
    import tomllib

    if not path.is_file():
        raise FileNotFoundError(f"config file {path} does not exist")
    with open(path, "rb") as f:
        try:
            return tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"config file {path} is not valid TOML: {exc}") from exc


def _fix_push(cfg: TrackConfig) -> TrackConfig:
    # from_dict leaves an optional nested table as a dict
    from gcmpc.config import from_dict
    from gcmpc.loop import Push

    push = cfg.sim.push
    if isinstance(push, dict):
        return replace(cfg, sim=replace(cfg.sim, push=from_dict(Push, push)))
    return cfg


def resolve(args: argparse.Namespace):
    """Defaults < --config < flags. Returns (TrackConfig, TrainedValue or None)."""
    from gcmpc.config import from_dict

    raw: dict = _load_toml(args.config) if args.config is not None else {}
    cfg = _fix_push(from_dict(TrackConfig, raw))
    set_ctrl = set(raw.get("controller", {}))
    set_sim = set(raw.get("sim", {}))

    top: dict[str, Any] = {}
    if args.task is not None:
        top["task"] = args.task
    if args.value is not None:
        top["value"] = args.value
    if args.video is not None:
        top["video"] = bool(args.video)
    if args.video_kind is not None:
        top["video_kind"] = args.video_kind
    if args.viewer:
        top["video"] = False
    if args.out is not None:
        top["out_dir"] = str(args.out)
    if args.sched_fifo is not None:
        top["sched_priority"] = args.sched_fifo
    ref = {}
    for flag, key in (
        ("radius", "r"),
        ("period", "T"),
        ("speed", "v"),
        ("start_time", "start_s"),
    ):
        if getattr(args, flag) is not None:
            ref[key] = getattr(args, flag)
    if ref:
        top["reference"] = replace(cfg.reference, **ref)
    ctrl = {}
    for flag, key in (
        ("horizon", "horizon"),
        ("samples", "num_samples"),
        ("temperature", "temperature"),
        ("seed", "seed"),
        ("nthread", "nthread"),
        ("pin_threads", "pin_threads"),
        ("mpc_ground", "mpc_ground"),
        ("mpc_solver", "mpc_solver"),
        ("mpc_warmstart", "mpc_warmstart"),
        ("support_z", "support_z"),
        ("support_width", "support_width"),
        ("budget_mode", "budget_mode"),
        ("budget_batches", "budget_batches"),
        ("ensemble_kappa", "ensemble_kappa"),
        ("elites", "elites"),
        ("antithetic", "antithetic"),
    ):
        if getattr(args, flag) is not None:
            ctrl[key] = getattr(args, flag)
            set_ctrl.add(key)
    if args.budget_least is not None:
        least = nonnegative("--budget-least", args.budget_least)
        ctrl["budget_least"] = int(least) if least > 0 else None
        set_ctrl.add("budget_least")
    if args.budget_miss_rate is not None:
        rate = nonnegative("--budget-miss-rate", args.budget_miss_rate)
        if rate >= 1:
            raise ValueError(f"--budget-miss-rate must be below 1, got {rate}")
        ctrl["budget_miss_rate"] = rate if rate > 0 else None
        set_ctrl.add("budget_miss_rate")
    if args.time_budget_ms is not None:
        ms = nonnegative("--time-budget-ms", args.time_budget_ms)
        ctrl["time_budget"] = ms / 1e3 if ms > 0 else None
        set_ctrl.add("time_budget")
    sim = {}
    if args.duration is not None:
        sim["duration_s"] = positive("--duration", args.duration)
        set_sim.add("duration_s")
    if args.realtime:
        sim["realtime"] = True
    if args.latency is not None:
        sim["latency"] = args.latency
    if args.goals_from is not None:
        sim["goals_from"] = args.goals_from
    if args.early_goals is not None:
        sim["early_goals"] = args.early_goals
    if args.early_scene is not None:
        sim["early_scene"] = args.early_scene
    if args.delay_ms is not None:
        sim["delay_ms"] = nonnegative("--delay-ms", args.delay_ms)
        sim["realtime"] = True
    if args.warmup_cycles is not None:
        sim["warmup_cycles"] = args.warmup_cycles
    cfg = replace(cfg, **top)

    trained = scenario_value(cfg.task, cfg.value)
    if trained is None:
        if "horizon" not in set_ctrl:
            ctrl["horizon"] = PLAIN_HORIZON
        if "num_samples" not in set_ctrl:
            ctrl.setdefault("num_samples", PLAIN_SAMPLES)
        controller = replace(cfg.controller, **ctrl)
    else:
        # the MPC the value was trained with shapes what it means: keep it but for
        # what --config or a flag sets
        user = {k: ctrl.get(k, getattr(cfg.controller, k)) for k in set_ctrl}
        controller = trained_controller(trained.meta, **user)
    fixed_delay = sim.get("delay_ms", cfg.sim.delay_ms) is not None
    realtime = sim.get("realtime", cfg.sim.realtime)
    if realtime and "horizon" not in set_ctrl and controller.realtime_horizon:
        # a real-time cycle plans over the horizon its rollouts fit (the value's
        # run setting), where --horizon or --config does not set one
        controller = replace(controller, horizon=controller.realtime_horizon)
    if realtime and not fixed_delay:
        # real time: a cycle stops early rather than deliver a late command, a
        # learned margin before its budget
        if "time_budget" not in set_ctrl:
            latency = sim.get("latency", cfg.sim.latency)
            budget = realtime_budget(latency, controller.control_period)
            controller = replace(controller, time_budget=budget)
        if "budget_miss_rate" not in set_ctrl:
            controller = replace(controller, budget_miss_rate=REALTIME_MISS_RATE)
    if cfg.task == "ramps" and "duration_s" not in set_sim:
        sim["duration_s"] = ramp_duration(cfg)
    cfg = replace(
        cfg,
        value=trained.spec if trained is not None else "none",
        controller=controller,
        sim=replace(cfg.sim, **sim),
        # the task's start, written as the number it is
        reference=replace(cfg.reference, start_s=cfg.reference.start_for(cfg.task)),
    )
    if not cfg.out_dir:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        cfg = replace(cfg, out_dir=str(Path("runs") / f"track-{stamp}"))
    return cfg, trained


# ------------------------------------------------------------------------- run


class _StopOnSigint:
    """First Ctrl-C: finish the current cycle and stop; a second one aborts."""

    def __init__(self) -> None:
        self.requested = False
        self._old = None

    def __enter__(self):
        try:
            self._old = signal.signal(signal.SIGINT, self._handler)
        except ValueError:  # not the main thread
            self._old = None
        return self

    def _handler(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print("\nstopping after this cycle (Ctrl-C again to abort)", file=sys.stderr)

    def __call__(self) -> bool:
        return self.requested

    def __exit__(self, *exc) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def run_track(
    cfg: TrackConfig, trained: TrainedValue | None = None, *, viewer: bool = False
):
    """Run one tracking episode and write its files. Returns (metrics, files)."""
    from tqdm import tqdm

    from gcmpc.config import atomic_write_bytes, atomic_write_text, write_config

    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"config": str(write_config(out / "config.toml", cfg))}
    # the episode's threads in the class asked for: MuJoCo's rollout pool, made
    # with the controller, inherits it; the files after are written as usual
    with fifo_scheduling(cfg.sched_priority):
        built = build(cfg, trained)
        task, terrain, reference, planner, controller = built
        plant = task.make_plant(terrain, plant_dt=cfg.sim.plant_dt)

        path = reference_path(reference, terrain, cfg.sim.duration_s)
        recorder = _recorder(cfg, plant, out / "track.mp4", path) if cfg.video else None
        view = marks = None
        if viewer:
            view, marks = _open_viewer(plant, path)

        n = int(round(cfg.sim.duration_s / cfg.sim.control_period))
        bar = tqdm(
            total=n, desc=f"track {cfg.task}", unit="cycle", leave=False, disable=None
        )
        on_cycle = _per_cycle(bar, recorder, view, marks, reference, terrain)
        try:
            with _StopOnSigint() as stop:
                if recorder is not None:
                    recorder.maybe_capture(plant.data)
                clock = CpuClock()
                ep = run_built(cfg, built, plant, on_cycle=on_cycle, stop=stop)
                steal = clock.share()
        finally:
            bar.close()
            controller.close()  # closing twice is harmless
            if view is not None:
                view.close()
        # as the episode ran: its scheduling class, the CPUs of the pool's threads
        machine = describe_machine()
        machine["rollout_threads_pinned"] = list(controller.mppi.pinned_cpus)

    from gcmpc.plots import save_figure, track_figure

    m = ep.metrics
    title = (
        f"{cfg.task}: {'value ' + value_label(cfg.value) if trained else 'MPC'}"
        f", H={cfg.controller.horizon}, K={cfg.controller.num_samples}"
    )
    fig = track_figure(
        ep,
        terrain=terrain,
        reference=reference,
        control_period_ms=cfg.sim.control_period * 1e3,
        title=title,
    )
    files["plot"] = str(save_figure(fig, out / "track.png"))
    if recorder is not None:
        video = recorder.write()
        recorder.close()
        if video is not None:
            files["video"] = str(video)
            files["video_kind"] = recorder.kind
    metrics = {
        "task": cfg.task,
        "value": cfg.value,
        "horizon": cfg.controller.horizon,
        "num_samples": cfg.controller.num_samples,
        **m.to_dict(),
        "max_abs_yaw_rate": max_abs_yaw_rate(ep),
        **_sample_counts(ep, cfg.controller),
        **_step_speed(ep, controller),
        "machine": {**machine, "cpu_steal_share": steal},
    }
    buf = io.BytesIO()
    np.savez_compressed(buf, **ep.traces())
    atomic_write_bytes(out / "episode.npz", buf.getvalue())
    files["episode"] = str(out / "episode.npz")
    files["metrics"] = str(out / "metrics.json")
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    return metrics, files


def _per_cycle(bar, recorder, view, marks, reference, terrain):
    """What ``gcmpc track`` does after each control cycle: the progress bar, the
    video's frame, the viewer's scene with the reference marker (Ctrl-C when the
    viewer is closed)."""

    def on_cycle(k: int, p) -> None:
        bar.update(1)
        if recorder is not None:
            recorder.maybe_capture(p.data)
        if view is not None:
            if not view.is_running():
                raise KeyboardInterrupt
            with view.lock():
                view.user_scn.ngeom = 0
                rx, ry, *_ = reference.at(np.array([p.time]))
                marker = [rx[0], ry[0], terrain.height(rx, ry)[0] + 0.05]
                marks.draw(view.user_scn, marker=marker)
            view.sync()

    return on_cycle


def _sample_counts(ep, controller: ControllerConfig) -> dict:
    """What a time budget cut: the cycles that used fewer than K rollouts, the
    mean rollouts per cycle, and under a budget the cycles that ran no more than
    its least, the first batch, with how many of them were late and what they
    took (nothing when the controller does not say)."""
    if ep.samples.size == 0:
        return {}
    K = controller.num_samples
    out = {
        "cut_cycles": int(np.sum(ep.samples < K)),
        "mean_samples": float(np.mean(ep.samples)),
    }
    if controller.time_budget is not None:
        floor = budget_batch_ends(K, controller.budget_batches)[0]
        at_floor = ep.samples <= floor if floor < K else np.zeros(0, dtype=bool)
        out["floor_samples"] = floor
        out["floor_cycles"] = int(np.sum(at_floor))
        if at_floor.any():
            out["floor_late"] = int(np.sum(ep.late[at_floor]))
            ms = ep.compute_ms[at_floor]
            out["floor_compute_ms"] = {
                "p50": float(np.percentile(ms, 50)),
                "p99": float(np.percentile(ms, 99)),
            }
    return out


def _step_speed(ep, controller) -> dict:
    """``rollout_step_us``: the run's rollouts' microseconds per physics step per
    thread, the median over the controller calls (the host's speed as this run
    met it, to read its late commands by); nothing when the controller does not
    say."""
    if ep.rollout_ms.size == 0 or ep.rollout_ms.shape != ep.samples.shape:
        return {}
    us = 1e6 * controller.mppi.step_seconds(ep.rollout_ms / 1e3, ep.samples)
    return {"rollout_step_us": float(np.median(us))}


def _recorder(cfg: TrackConfig, plant, path: Path, ref_path: np.ndarray):
    """The video of ``cfg.video_kind``: MuJoCo's offscreen rendering, or the
    matplotlib sketch where no OpenGL context can be made (``auto``)."""
    from gcmpc.video import SceneMarks, SketchVideo, VideoRecorder

    w, h = cfg.video_size
    if cfg.video_kind != "sketch":
        try:
            return VideoRecorder(
                plant.model,
                path,
                fps=cfg.video_fps,
                width=w,
                height=h,
                marks=SceneMarks(ref_path),
            )
        except RuntimeError as exc:
            if cfg.video_kind == "mujoco":
                raise ValueError(f"--video-kind mujoco: {exc}") from exc
            print(
                f"gcmpc track: no OpenGL context ({exc}); writing a matplotlib "
                "sketch video of the logged poses instead",
                file=sys.stderr,
            )
    return SketchVideo(
        plant.model, path, fps=cfg.video_fps, width=2 * w, height=h, reference=ref_path
    )


def _open_viewer(plant, ref_path: np.ndarray):
    """MuJoCo's viewer, its camera following the base (as the video's does), with
    the reference path drawn in."""
    import os

    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        raise ValueError("--viewer needs a display (DISPLAY is not set)")
    import mujoco.viewer

    from gcmpc.video import SceneMarks, frame_camera

    view = mujoco.viewer.launch_passive(plant.model, plant.data)
    with view.lock():
        frame_camera(view.cam, plant.model)
    return view, SceneMarks(ref_path)


def run(args: argparse.Namespace) -> int:
    cfg, trained = resolve(args)
    metrics, files = run_track(cfg, trained, viewer=args.viewer)
    if args.json:
        print(json.dumps({**metrics, "files": files}, indent=2))
        return 0
    c = metrics["compute_ms"]
    status = (
        f"fell at {metrics['fall_time_s']:.2f} s" if metrics["fell"] else "did not fall"
    )
    if metrics["interrupted"]:
        status += f" (interrupted after {metrics['cycles']} cycles)"
    terms = metrics.get("cost_terms") or {}
    split = ", ".join(f"{n.replace('_', ' ')} {c:.1f}" for n, c in terms.items())
    horizon = f"H={cfg.controller.horizon}"
    if trained is not None and trained.controller.horizon != cfg.controller.horizon:
        # --horizon, or the real-time horizon
        horizon += f" of {trained.controller.horizon} trained"
    print(
        f"track {cfg.task} ({'value' if trained is not None else 'plain MPC'}, "
        f"{horizon}, K={cfg.controller.num_samples}): {status}; "
        f"tracking error RMS {metrics['rms_error_m']:.3f} m, max "
        f"{metrics['max_error_m']:.3f} m; cumulative cost "
        f"{metrics['cumulative_cost']:.1f}" + (f" ({split})" if split else "")
    )
    age = metrics.get("plan_age_ms")
    if age is None:
        print(
            f"compute per cycle p50 {c['p50']:.1f} ms, p99 {c['p99']:.1f} ms, max "
            f"{c['max']:.1f} ms; {metrics['deadline_misses']} of {metrics['cycles']} "
            f"cycles over {cfg.sim.control_period * 1e3:.0f} ms"
        )
    else:  # the planner ran back to back
        print(
            f"compute per plan p50 {c['p50']:.1f} ms, p99 {c['p99']:.1f} ms, max "
            f"{c['max']:.1f} ms; {metrics['deadline_misses']} of {metrics['plans']} "
            f"plans over {cfg.sim.control_period * 1e3:.0f} ms; the plan followed "
            f"was p50 {age['p50']:.1f} ms, p99 {age['p99']:.1f} ms old"
        )
    calls = "cycles" if age is None else "plans"
    if cfg.controller.time_budget is not None and "cut_cycles" in metrics:
        us = metrics.get("rollout_step_us")
        speed = "" if us is None else f", at {us:.1f} us a physics step per thread"
        print(
            f"time budget {cfg.controller.time_budget * 1e3:.1f} ms: "
            f"{metrics['cut_cycles']} {calls} stopped early, "
            f"{metrics['mean_samples']:.1f} rollouts per {calls[:-1]} on average"
            f"{speed}"
        )
        floor = metrics.get("floor_cycles", 0)
        if floor and floor >= FLOOR_NOTICE * metrics[calls]:
            print(
                f"note: {floor} of {metrics[calls]} {calls} ran only the budget's "
                f"least rollouts, its first batch "
                f"({metrics['floor_samples']} of K={cfg.controller.num_samples}): "
                f"on this machine the budget left room for no more, and the "
                f"tracking pays for it "
                f"(docs/realtime.md, 'Filling the budget'); `gcmpc bench mppi` "
                f"measures the machine, `--delay-ms D` runs the latency with all K"
            )
    late = metrics["deadline_misses"]
    if (
        cfg.sim.realtime
        and late > LATE_NOTICE * metrics["plans"]
        and 2 * metrics.get("floor_late", 0) >= late
    ):
        fc = metrics["floor_compute_ms"]
        print(
            f"note: {metrics['floor_late']} of the {late} late {calls} ran only the "
            f"budget's least rollouts ({metrics['floor_samples']}), which took p50 "
            f"{fc['p50']:.1f} ms, p99 {fc['p99']:.1f} ms here: no budget cuts below "
            f"them, so this machine is too slow for these settings in real time; "
            f"`--budget-batches N` lowers that floor, at a cost in tracking "
            f"(docs/realtime.md, 'A smaller least-rollouts floor')"
        )
    stolen = metrics["machine"].get("cpu_steal_share")
    if stolen is not None and stolen >= STOLEN_NOTICE:
        print(
            f"note: the machine's hypervisor took {100 * stolen:.1f} % of the CPU "
            f"time during the run; the timings above include its stalls "
            f"(docs/realtime.md, 'Stolen CPU time')"
        )
    for k, v in files.items():
        print(f"{k}: {v}")
    return 130 if metrics["interrupted"] else 0


__all__ = ["resolve", "run_track"]
