"""The Diablo's tracking scenarios: the figure eight on flat and sloped ground and
the ramp climb, each a terrain, a reference, the Kanayama goal planner and the value
MPC, as ``gcmpc track`` and the experiments E3-E5 run them.

Tasks:

- ``flat``: the figure eight (lemniscate, r = 2 m, T = 40 s: speeds 0.22-0.70 m/s)
  on flat ground;
- ``slope``: the same figure eight on the rolling
  :class:`gcmpc.diablo.terrain.SlopedField`;
- ``ramps``: straight along +x at 1 m/s over the 15 deg :class:`RampCourse` (up,
  plateau, down).

The upper layer (Kanayama over the horizon) turns the reference into goals; goals
carry the slope column (``[v, w, alpha]``) only when the value was trained with it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from gcmpc.checks import nonnegative, one_of, positive
from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.task import GOAL_RANGES, PLAIN_GOAL_RANGES
from gcmpc.diablo.values import (
    TrainedValue,
    first_shipped,
    load_value,
    slope_goal_of,
)
from gcmpc.loop import SimConfig
from gcmpc.machine import check_fifo_priority
from gcmpc.value_mpc import ValueMPC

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


#: the time (s) a task's reference takes to reach its speed from rest
#: (``reference.start_s`` unset): the ramp course's straight line 1 s, so that
#: the pendulum is not asked for 1 m/s at once; the figure eight on flat ground
#: 1 s too (the paper's starts at speed, which spins the flat value at few
#: rollouts: docs/realtime.md, "A start from rest for the figure eight"); on the
#: sloped field the paper's, at speed from t = 0 (the two measured even there).
#: E3 runs the paper's figure eight on both (:data:`PAPER_START_S`).
START_S = {"flat": 1.0, "slope": 0.0, "ramps": 1.0}
#: the paper's figure eight: at its speed from t = 0
PAPER_START_S = 0.0


@dataclass(frozen=True)
class ReferenceConfig:
    """The reference: lemniscate size and period; ramp-course speed; and the time
    either takes to reach its speed from rest (``start_s``, 0: full speed at
    t = 0; None: the task's, :data:`START_S`; see
    :func:`gcmpc.diablo.planner.start_warp`)."""

    r: float = 2.0
    T: float = 40.0
    v: float = 1.0
    start_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("r", "T", "v"):
            positive(f"reference.{name}", getattr(self, name))
        if self.start_s is not None:  # 0: full speed at once
            nonnegative("reference.start_s", self.start_s)

    def start_for(self, task: str) -> float:
        """``start_s``, or where unset the task's (:data:`START_S`)."""
        return START_S[task] if self.start_s is None else float(self.start_s)


@dataclass(frozen=True)
class TrackConfig:
    """Everything ``gcmpc track`` needs (written as ``config.toml``).

    ``value``: "auto" (a shipped checkpoint for the task, else plain MPC), "none",
    or a checkpoint path. ``out_dir`` "" means ``runs/track-<timestamp>``.
    ``sched_priority``: the episode's threads in Linux's real-time class
    SCHED_FIFO at this priority (:func:`gcmpc.machine.fifo_scheduling`; needs
    root or ``CAP_SYS_NICE``); None: the default class.
    """

    task: Literal["flat", "slope", "ramps"] = "flat"
    value: str = "auto"
    video: bool = True
    #: "auto": MuJoCo's offscreen rendering, else (no OpenGL context) a matplotlib
    #: sketch of the logged poses; "mujoco" or "sketch" to insist on one
    video_kind: Literal["auto", "mujoco", "sketch"] = "auto"
    video_fps: int = 30
    video_size: tuple[int, ...] = (320, 240)
    out_dir: str = ""
    sched_priority: int | None = None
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
        one_of("video_kind", self.video_kind, ("auto", "mujoco", "sketch"))
        check_fifo_priority("sched_priority", self.sched_priority)


#: A base yaw rate (rad/s) beyond which the robot spins on the spot: the references
#: never ask for more than about 1.2 rad/s, and every spin seen so far went past 4
SPIN_YAW_RATE = 4.0


def max_abs_yaw_rate(episode) -> float:
    """The largest |yaw rate| (rad/s) of the plant's base over an episode (its
    achieved ``(v, w)`` per cycle), 0 for an empty one."""
    return float(np.abs(episode.actual[:, 1]).max(initial=0.0))


def spins(results: list[dict]) -> int:
    """How many trial results spun (``max_abs_yaw_rate`` beyond
    :data:`SPIN_YAW_RATE`; results without the field count as not spinning)."""
    return int(
        sum(
            (r["metrics"].get("max_abs_yaw_rate") or 0.0) > SPIN_YAW_RATE
            for r in results
        )
    )


def scenario_value(task: str, spec: str) -> TrainedValue | None:
    """The value ``--value`` names for tracking task ``task``: "none" (plain MPC),
    "auto" (the first shipped value for the task, if any), a checkpoint path
    (refused if it was trained for another task), or several comma-separated (an
    ensemble, :func:`gcmpc.diablo.values.load_value`)."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    if spec == "none":
        return None
    if spec == "auto":
        path = first_shipped(SHIPPED_VALUES[task])
        if path is None:
            return None
    else:
        path = spec
    return load_value(path, kind=VALUE_TASK[task])


def position_error(pose: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The tracking error (m) per cycle: the planar distance between the poses
    ``(N, >= 2)`` and the reference poses ``(N, >= 2)``, both ``(x, y, ...)``."""
    return np.hypot(pose[:, 0] - ref[:, 0], pose[:, 1] - ref[:, 1])


def planar_tracking(reference):
    """The loop's tracking error for a reference ``at(t) -> (x, y, psi, v, w)``:
    the reference pose (x, y, psi) and the position error (m) of the pose (x, y,
    yaw) per cycle."""

    def tracking(t: np.ndarray, pose: np.ndarray):
        rx, ry, rpsi, _, _ = reference.at(t)
        ref = np.stack([rx, ry, rpsi], axis=-1)
        return ref, position_error(pose, ref)

    return tracking


def task_terrain(task: str):
    """The terrain of tracking task ``task``."""
    from gcmpc.diablo.terrain import Flat, RampCourse, SlopedField

    if task == "flat":
        return Flat()
    if task == "slope":
        return SlopedField()
    return RampCourse(alpha_deg=15.0)


def build(cfg: TrackConfig, trained: TrainedValue | None = None, *, terrain=None):
    """(task, terrain, reference, planner, controller) for a resolved config.

    ``terrain`` replaces the task's own terrain (e.g. a shorter ramp course).
    """
    from gcmpc.diablo.planner import GoalPlanner, Lemniscate, StraightLine

    goal_dim = trained.goal_dim if trained is not None else 2
    kind = "slope" if goal_dim == 3 else "flat"
    if trained is not None and trained.meta.get("goal_ranges"):
        v_range, w_range = (tuple(r) for r in trained.meta["goal_ranges"][:2])
    else:
        v_range, w_range = PLAIN_GOAL_RANGES["v"], PLAIN_GOAL_RANGES["w"]
    rc = cfg.reference
    if cfg.task == "ramps":  # from where the robot starts (sim.start_pose)
        x0, y0, psi0 = cfg.sim.start_pose
        reference = StraightLine(
            v=rc.v,
            x0=x0,
            y0=y0,
            psi0=psi0,
            length_s=cfg.sim.duration_s,
            start_s=rc.start_for(cfg.task),
        )
    else:
        reference = Lemniscate(r=rc.r, T=rc.T, start_s=rc.start_for(cfg.task))
    if terrain is None:
        terrain = task_terrain(cfg.task)
    planner = GoalPlanner(
        reference,
        slope_fn=terrain.slope_ahead if goal_dim == 3 else None,
        goal_dim=goal_dim,
        v_range=v_range,
        w_range=w_range,
    )
    # the task the value was trained on (its slope-goal form included)
    form = slope_goal_of(trained.meta) if trained is not None else "plane"
    task = cfg.controller.task(kind, slope_goal=form)
    controller = ValueMPC(
        task,
        cfg.controller,
        scene=terrain,
        value=trained.value if trained is not None else None,
        support=trained.support if trained is not None else None,
    )
    return task, terrain, reference, planner, controller


def run_built(cfg: TrackConfig, built: tuple, plant, *, on_cycle=None, stop=None):
    """One episode of a scenario :func:`build` made, on ``plant``, from
    ``cfg.sim.start_pose`` with its tracking error (``on_cycle`` and ``stop`` as
    :func:`gcmpc.loop.run_episode` takes them); the controller is closed after.
    Returns the episode."""
    from gcmpc.loop import run_episode

    task, _terrain, reference, planner, controller = built
    try:
        return run_episode(
            plant,
            controller,
            planner,
            task=task,
            sim=cfg.sim,
            tracking=planar_tracking(reference),
            on_cycle=on_cycle,
            stop=stop,
            start=cfg.sim.start_pose,
        )
    finally:
        controller.close()


def run_scenario(
    cfg: TrackConfig, trained: TrainedValue | None = None, *, terrain=None
):
    """Build a resolved config's scenario (:func:`build`) and run one episode of it
    (:func:`run_built`). Returns ``(episode, task)``."""
    built = build(cfg, trained, terrain=terrain)
    task, terrain = built[0], built[1]
    plant = task.make_plant(terrain, plant_dt=cfg.sim.plant_dt)
    return run_built(cfg, built, plant), task


def reference_path(reference, terrain, duration_s: float, *, lift: float = 0.02):
    """(N, 3) points of the reference path over ``duration_s``, ``lift`` m above the
    ground (for the viewer and the video)."""
    t = np.linspace(0.0, duration_s, max(2, int(duration_s / 0.05)))
    x, y, *_ = reference.at(t)
    return np.c_[x, y, terrain.height(x, y) + lift]


def ramp_duration(cfg: TrackConfig) -> float:
    """How long the ramp climb lasts: the course at the reference speed, + 2 s."""
    from gcmpc.diablo.terrain import RampCourse

    return RampCourse(alpha_deg=15.0).course_length / cfg.reference.v + 2.0


__all__ = [
    "GOAL_RANGES",
    "PAPER_START_S",
    "PLAIN_HORIZON",
    "PLAIN_SAMPLES",
    "SHIPPED_VALUES",
    "SPIN_YAW_RATE",
    "START_S",
    "TASKS",
    "VALUE_TASK",
    "ReferenceConfig",
    "TrackConfig",
    "build",
    "max_abs_yaw_rate",
    "planar_tracking",
    "position_error",
    "ramp_duration",
    "reference_path",
    "run_built",
    "run_scenario",
    "scenario_value",
    "spins",
    "task_terrain",
]
