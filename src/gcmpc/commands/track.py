"""``gcmpc track``: drive the Diablo along a reference and record the run.

Tasks:

- ``flat``: the figure eight (lemniscate, r = 2 m, T = 40 s: speeds 0.22-0.70 m/s)
  on flat ground;
- ``slope``: the same figure eight on the rolling :class:`gcmpc.diablo.terrain.SlopedField`;
- ``ramps``: straight along +x at 1 m/s over the 15 deg :class:`RampCourse` (up,
  plateau, down); the episode lasts the course length / v + 2 s unless set.

The upper layer (Kanayama over the horizon) turns the reference into goals; goals
carry the slope column (``[v, w, alpha]``) only when the value was trained with it.

Value: ``--value PATH`` (a checkpoint of ``gcmpc train``; one trained for another
task is refused), ``--value none`` (plain MPC), or by default a checkpoint shipped
in the package (``gcmpc/diablo/checkpoints/flat.npz`` on flat ground, ``slope_dr.npz``,
trained with bumpy-ground randomisation, on the slope and the ramps, else
``slope_nodr.npz``) if one exists, else plain MPC with
a horizon long enough not to fall (60 steps, 35 samples). With a value the default
horizon is the checkpoint's.

Settings resolve as defaults < ``--config FILE.toml`` < flags; the resolved config
is written next to the results (``config.toml``) with ``metrics.json``, ``track.png``
(path over the terrain map, goals vs velocities, compute time against the 10 ms
cycle) and ``track.mp4`` (offscreen, unless ``--no-video``). Ctrl-C stops the run
after the current cycle and still writes what was done (``"interrupted": true``).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any, Literal

from gcmpc.diablo.controller import ControllerConfig
from gcmpc.sim import SimConfig

TASKS = ("flat", "slope", "ramps")
#: the value task each tracking task uses (the ramps climb uses a slope value)
VALUE_TASK = {"flat": "flat", "slope": "slope", "ramps": "slope"}
#: the shipped checkpoints a task uses by default, first found wins: on sloped
#: ground the value trained with domain randomisation (the robust one, E4)
SHIPPED_VALUES = {
    "flat": ("flat",),
    "slope": ("slope_dr", "slope_nodr"),
    "ramps": ("slope_dr", "slope_nodr"),
}
#: plain MPC without a value: long enough a horizon not to fall (docs/tuning.md)
PLAIN_HORIZON = 60
PLAIN_SAMPLES = 35
#: goal clip ranges for plain MPC (a value's own training ranges replace them)
V_RANGE = (0.0, 1.2)
W_RANGE = (-1.2, 1.2)


@dataclass(frozen=True)
class ReferenceConfig:
    """The reference: lemniscate size and period; ramp-course speed and the time
    the ramp-course reference takes to reach it from rest (``start_s``, 0: full
    speed at t = 0; see :class:`gcmpc.diablo.planner.StraightLine`)."""

    r: float = 2.0
    T: float = 40.0
    v: float = 1.0
    start_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("r", "T", "v"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"reference.{name} must be > 0, got {v}")
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise ValueError(
                f"reference.start_s must be >= 0 (0: full speed at once), "
                f"got {self.start_s}"
            )


@dataclass(frozen=True)
class TrackConfig:
    """Everything ``gcmpc track`` needs (written as ``config.toml``).

    ``value``: "auto" (a shipped checkpoint for the task, else plain MPC), "none",
    or a checkpoint path. ``out_dir`` "" means ``runs/track-<timestamp>``.
    """

    task: Literal["flat", "slope", "ramps"] = "flat"
    value: str = "auto"
    video: bool = True
    video_fps: int = 30
    video_size: tuple[int, ...] = (320, 240)
    out_dir: str = ""
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    sim: SimConfig = field(default_factory=SimConfig)

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(
                f"unknown task {self.task!r}; choose one of {', '.join(TASKS)}"
            )
        if len(self.video_size) != 2 or min(self.video_size) <= 0:
            raise ValueError("video_size must be [width, height], both > 0")
        if self.video_fps <= 0:
            raise ValueError("video_fps must be > 0")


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
        help="value checkpoint (.npz), 'none' for plain MPC, or 'auto' (default)",
    )
    p.add_argument("--horizon", type=int, default=None, help="MPC horizon (steps)")
    p.add_argument("--samples", type=int, default=None, help="MPPI rollouts K")
    p.add_argument("--duration", type=float, default=None, help="episode length (s)")
    p.add_argument("--seed", type=int, default=None, help="controller seed (0)")
    p.add_argument("--nthread", type=int, default=None, help="rollout threads")
    p.add_argument(
        "--realtime",
        action="store_true",
        default=None,
        help="the measured compute time delays each command (late = missed)",
    )
    p.add_argument("--radius", type=float, default=None, help="lemniscate r (m)")
    p.add_argument("--period", type=float, default=None, help="lemniscate T (s)")
    p.add_argument("--speed", type=float, default=None, help="ramps speed (m/s)")
    p.add_argument(
        "--start-time",
        type=float,
        default=None,
        help="ramps: seconds to reach the speed from rest (1; 0: at once)",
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
    from gcmpc.sim import Push

    push = cfg.sim.push
    if isinstance(push, dict):
        return replace(cfg, sim=replace(cfg.sim, push=from_dict(Push, push)))
    return cfg


def shipped_checkpoint(task: str) -> Path | None:
    """A value checkpoint shipped with the package for ``task``, if any."""
    from importlib.resources import files

    root = files("gcmpc.diablo") / "checkpoints"
    for name in SHIPPED_VALUES[task]:
        p = root / f"{name}.npz"
        if p.is_file():
            return Path(str(p))
    return None


def resolve(args: argparse.Namespace):
    """Defaults < --config < flags. Returns (TrackConfig, value, meta)."""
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
    if args.viewer:
        top["video"] = False
    if args.out is not None:
        top["out_dir"] = str(args.out)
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
        ("seed", "seed"),
        ("nthread", "nthread"),
    ):
        if getattr(args, flag) is not None:
            ctrl[key] = getattr(args, flag)
            set_ctrl.add(key)
    sim = {}
    if args.duration is not None:
        if not (math.isfinite(args.duration) and args.duration > 0):
            raise ValueError(f"--duration must be > 0 s, got {args.duration}")
        sim["duration_s"] = args.duration
        set_sim.add("duration_s")
    if args.realtime:
        sim["realtime"] = True
    cfg = replace(cfg, **top)

    value, meta, value_path = load_value(cfg.task, cfg.value)
    if value is None:
        if "horizon" not in set_ctrl:
            ctrl["horizon"] = PLAIN_HORIZON
        if "num_samples" not in set_ctrl:
            ctrl.setdefault("num_samples", PLAIN_SAMPLES)
    else:
        if "horizon" not in set_ctrl and meta.get("horizon"):
            ctrl["horizon"] = int(meta["horizon"])
        # the MPC settings the value was trained under shape what it means: keep
        # them unless a flag overrides them
        trained = meta.get("train_config", {}).get("controller", {})
        for key in TRAINED_KEYS:
            if key in trained and key not in set_ctrl:
                ctrl[key] = trained[key]
    if cfg.task == "ramps" and "duration_s" not in set_sim:
        from gcmpc.diablo.terrain import RampCourse

        sim["duration_s"] = RampCourse(alpha_deg=15.0).course_length / cfg.reference.v
        sim["duration_s"] += 2.0
    cfg = replace(
        cfg,
        value=str(value_path) if value_path is not None else "none",
        controller=replace(cfg.controller, **ctrl),
        sim=replace(cfg.sim, **sim),
    )
    if not cfg.out_dir:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        cfg = replace(cfg, out_dir=str(Path("runs") / f"track-{stamp}"))
    return cfg, value, meta


def load_value(task: str, spec: str):
    """(NumpyValue or None, metadata or None, path or None) for ``--value``."""
    if spec == "none":
        return None, None, None
    if spec == "auto":
        path = shipped_checkpoint(task)
        if path is None:
            return None, None, None
    else:
        path = Path(spec)
    from gcmpc.value import load_checkpoint

    value, meta = load_checkpoint(
        path, numpy=True, expect={"robot": "diablo", "task": VALUE_TASK[task]}
    )
    return value, meta, path


# ----------------------------------------------------------------------- build


#: controller settings taken from a value checkpoint's training run by default
TRAINED_KEYS = ("model_dt", "num_samples", "temperature", "gamma", "noise_knots")


def build(cfg: TrackConfig, value=None, meta: dict | None = None, *, terrain=None):
    """(terrain, reference, planner, controller) for a resolved config.

    ``terrain`` replaces the task's own terrain (e.g. a shorter ramp course).
    """
    from gcmpc.diablo.controller import DiabloMPC
    from gcmpc.diablo.planner import GoalPlanner, Lemniscate, StraightLine
    from gcmpc.diablo.terrain import Flat, RampCourse, SlopedField

    goal_dim = int(meta.get("goal_dim", 2)) if value is not None else 2
    v_range, w_range = V_RANGE, W_RANGE
    if value is not None and meta.get("goal_ranges"):
        v_range, w_range = (tuple(r) for r in meta["goal_ranges"][:2])
    rc = cfg.reference
    if cfg.task == "flat":
        task_terrain = Flat
        reference = Lemniscate(r=rc.r, T=rc.T)
    elif cfg.task == "slope":
        task_terrain = SlopedField
        reference = Lemniscate(r=rc.r, T=rc.T)
    else:
        task_terrain = partial(RampCourse, alpha_deg=15.0)
        reference = StraightLine(
            v=rc.v, length_s=cfg.sim.duration_s, start_s=rc.start_s
        )
    if terrain is None:
        terrain = task_terrain()
    slope_fn = terrain.slope_ahead if goal_dim == 3 else None
    planner = GoalPlanner(
        reference,
        slope_fn=slope_fn,
        goal_dim=goal_dim,
        v_range=v_range,
        w_range=w_range,
    )
    controller = DiabloMPC(
        cfg.controller, terrain=terrain, value=value, goal_dim=goal_dim
    )
    return terrain, reference, planner, controller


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


def run_track(cfg: TrackConfig, value=None, meta=None, *, viewer: bool = False):
    """Run one tracking episode and write its files. Returns (metrics, files)."""
    from tqdm import tqdm

    from gcmpc.config import atomic_write_text, write_config
    from gcmpc.sim import Plant, run_episode

    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"config": str(write_config(out / "config.toml", cfg))}
    terrain, reference, planner, controller = build(cfg, value, meta)
    plant = Plant(terrain, plant_dt=cfg.sim.plant_dt)

    recorder = None
    if cfg.video:
        from gcmpc.video import VideoRecorder

        w, h = cfg.video_size
        try:
            recorder = VideoRecorder(
                plant.model, out / "track.mp4", fps=cfg.video_fps, width=w, height=h
            )
        except RuntimeError as exc:  # no GL context here: run on, without a video
            print(f"gcmpc track: warning: no video: {exc}", file=sys.stderr)
    view = None
    if viewer:
        view = _open_viewer(plant)

    n = int(round(cfg.sim.duration_s / cfg.sim.control_period))
    bar = tqdm(
        total=n, desc=f"track {cfg.task}", unit="cycle", leave=False, disable=None
    )

    def on_cycle(k: int, p) -> None:
        bar.update(1)
        if recorder is not None:
            recorder.maybe_capture(p.data)
        if view is not None:
            if not view.is_running():
                raise KeyboardInterrupt
            view.sync()

    try:
        with _StopOnSigint() as stop:
            if recorder is not None:
                recorder.maybe_capture(plant.data)
            ep = run_episode(
                plant,
                controller,
                planner,
                sim=cfg.sim,
                reference=reference,
                on_cycle=on_cycle,
                stop=stop,
            )
    finally:
        bar.close()
        controller.close()
        if view is not None:
            view.close()

    from gcmpc.plots import save_figure, track_figure

    m = ep.metrics
    title = (
        f"{cfg.task}: {'value ' + Path(cfg.value).name if value is not None else 'MPC'}"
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
        path = recorder.write()
        recorder.close()
        if path is not None:
            files["video"] = str(path)
    metrics = {
        "task": cfg.task,
        "value": cfg.value,
        "horizon": cfg.controller.horizon,
        "num_samples": cfg.controller.num_samples,
        **m.to_dict(),
    }
    files["metrics"] = str(out / "metrics.json")
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    return metrics, files


def _open_viewer(plant):
    import os

    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        raise ValueError("--viewer needs a display (DISPLAY is not set)")
    import mujoco.viewer

    return mujoco.viewer.launch_passive(plant.model, plant.data)


def run(args: argparse.Namespace) -> int:
    cfg, value, meta = resolve(args)
    metrics, files = run_track(cfg, value, meta, viewer=args.viewer)
    if args.json:
        print(json.dumps({**metrics, "files": files}, indent=2))
        return 0
    c = metrics["compute_ms"]
    status = (
        f"fell at {metrics['fall_time_s']:.2f} s" if metrics["fell"] else "did not fall"
    )
    if metrics["interrupted"]:
        status += f" (interrupted after {metrics['cycles']} cycles)"
    print(
        f"track {cfg.task} ({'value' if value is not None else 'plain MPC'}, "
        f"H={cfg.controller.horizon}, K={cfg.controller.num_samples}): {status}; "
        f"tracking error RMS {metrics['rms_error_m']:.3f} m, max "
        f"{metrics['max_error_m']:.3f} m; cumulative cost "
        f"{metrics['cumulative_cost']:.1f}"
    )
    print(
        f"compute per cycle p50 {c['p50']:.1f} ms, p99 {c['p99']:.1f} ms, max "
        f"{c['max']:.1f} ms; {metrics['deadline_misses']} of {metrics['cycles']} "
        f"cycles over {cfg.sim.control_period * 1e3:.0f} ms"
    )
    for k, v in files.items():
        print(f"{k}: {v}")
    return 130 if metrics["interrupted"] else 0


__all__ = ["TrackConfig", "ReferenceConfig", "build", "resolve", "run_track"]
