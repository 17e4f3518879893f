"""The plant loop: any :class:`gcmpc.task.Task`'s plant, driven every control period.

Each control cycle: the plant reports its state in the MPC model's terms, the upper
layer (a planner) emits the goal sequence over the MPC horizon, the controller
returns a command, and the plant runs its own (finer) timestep until the next
cycle. Optional: a force on a body over a time window (pushes), a real-time mode in
which the controller's compute time delays its command (a late command misses the
deadline and the previous one holds, as on a robot, or the planner plans back to
back while the plant follows its newest plan), a per-cycle callback (video
frames, progress bars).

Metrics per episode (:class:`EpisodeMetrics`): fall and its time, tracking error to
a reference when the caller gives one (RMS and max), the cumulative cost (the
task's stage cost summed over control cycles; after a fall every remaining cycle of
the episode is charged the maximum stage cost, so that falling early never pays;
by term where the task splits it, the charge after a fall as ``"fallen"``), and
per-cycle compute time against the control period.
"""

from __future__ import annotations

import inspect
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Literal, Protocol

import mujoco
import numpy as np

from gcmpc.checks import one_of
from gcmpc.mppi import SIZED_WINDOW, state_layout

if TYPE_CHECKING:
    from gcmpc.task import Task

_FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS

#: ``tracking(t (N,), pose (N, p)) -> (reference (N, r), error (N,))``
Tracking = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Push:
    """A constant world-frame force on the plant's base (``Plant.apply_force``).

    It starts at ``start_s`` seconds, or, if ``start_x`` is set, when the pose's
    first entry (the base's x) first passes that value (e.g. the top of a descent);
    it lasts ``duration_s``.
    """

    force: tuple[float, float, float] = (0.0, 20.0, 0.0)
    start_s: float = 0.0
    duration_s: float = 2.0
    start_x: float | None = None

    def __post_init__(self) -> None:
        if len(self.force) != 3 or not all(math.isfinite(f) for f in self.force):
            raise ValueError(f"push.force must be 3 finite numbers, got {self.force}")
        if self.duration_s <= 0:
            raise ValueError("push.duration_s must be > 0")


LATENCY_MODES = ("hold", "plan", "predict", "next", "async")
#: where the goals of a plan made from a predicted state start (``sim.goals_from``)
GOALS_FROM = ("measured", "predicted")
#: cycles whose delays set the expected latency of ``latency = "predict"``
LATENCY_WINDOW = 20
#: the cycle time budget of real-time runs, as a share of the control period,
#: where the controller's own ``time_budget`` is not set (``gcmpc track
#: --realtime``): 8 ms of a 10 ms cycle leaves the upper layer and a batch's
#: overshoot their margin before the 9th millisecond, after which a command is
#: late; it measured better than no budget on every task (``docs/realtime.md``)
REALTIME_BUDGET_FRACTION = 0.8
#: the same with ``latency = "next"``, whose commands are due a whole period after
#: the cycle's start (a command of 9.5 ms is on time there)
NEXT_BUDGET_FRACTION = 0.9


def realtime_budget(latency: str, control_period: float) -> float:
    """The time budget (s) of a real-time run's cycles under ``latency``, where the
    controller sets none."""
    one_of("sim.latency", latency, LATENCY_MODES)
    share = NEXT_BUDGET_FRACTION if latency == "next" else REALTIME_BUDGET_FRACTION
    return share * control_period


#: the cycles a real-time run's controller warms up with before its clock starts
#: (``SimConfig.warmup_cycles``): twice a "sized" budget's window of recent calls
#: (``gcmpc.mppi.SIZED_WINDOW``), so that it sizes the first cycles by warm ones
WARMUP_CYCLES = 2 * SIZED_WINDOW

#: the share of real-time cycles that may end past that budget, where the
#: controller's own ``budget_miss_rate`` is not set: a margin learned from the
#: overruns keeps the late commands under 1 % (``docs/realtime.md``, "A margin
#: learned from the overruns")
REALTIME_MISS_RATE = 0.005


@dataclass(frozen=True)
class SimConfig:
    """How the plant is run."""

    duration_s: float = 20.0
    control_period: float = 0.01
    plant_dt: float = 0.001
    #: True: the controller's measured compute time delays its command
    realtime: bool = False
    #: what the plant runs on until a delayed command arrives (``realtime``):
    #: "hold" the previous command; "plan" the previous plan, knot by knot in
    #: time; "predict" as "plan", and the controller plans from the state it
    #: predicts at the expected latency (the median of the last 20 cycles'),
    #: which needs a controller with ``predict(state, u, duration_s)``;
    #: "next" (the default): a command is applied from the next cycle's start, a
    #: fixed delay of one period, and the controller plans from the state it
    #: predicts there under the command the plant runs until then (with its
    #: ``predict``; a controller without one plans from the state measured now),
    #: towards the goals from then on; a command later than that period is late,
    #: and the plant follows the previous plan in time until it arrives;
    #: "async" the planner plans back to back, as on a thread of its own, and
    #: every cycle the plant follows the newest plan that has arrived, knot by
    #: knot in time from the state it was planned from (MuJoCo MPC's agent).
    #: "next" measured best: it gives the cycle the whole period and tracked the
    #: ramp course as in lock-step, where "hold" lagged (``docs/realtime.md``)
    latency: Literal["hold", "plan", "predict", "next", "async"] = "next"
    #: where the goals of a plan made from a predicted state ("next", "predict")
    #: start: "measured" (the default), from the pose measured now, the upper
    #: layer's own unicycle carrying it to the plan's start; "predicted", from the
    #: predicted state's pose at its time, as a lock-step cycle there would have
    #: them. On the slope with every command 9 ms late the two tracked alike over
    #: 48 seeds (RMS 0.996x per seed, cumulative cost 1.06x for "predicted"), so
    #: the default stays (``docs/realtime.md``, "Goals from the predicted pose")
    goals_from: Literal["measured", "predicted"] = "measured"
    #: with ``realtime``, latency "next" and goals from the measured pose
    #: (``goals_from``): once a cycle's command is out and on time, the upper
    #: layer makes the next cycle's goals in what is left of the period, from the
    #: pose of the state this cycle planned from (its prediction of the next
    #: cycle's start), instead of at the next cycle's start from the pose
    #: measured then: the goals leave the cycle's critical path. Work past the
    #: period counts as the next cycle's (its compute time and time budget
    #: include it); a cycle after a late one makes its own goals. Elsewhere it
    #: does nothing. The default: on a slow 2-core host, over 16 seeds of each
    #: task by turns with the goals at the cycle's start (False, the paper's
    #: form), fewer late commands in 29 of 46 pairs and over 1 % in 21 of 48
    #: runs against 29, the same tracking (``docs/realtime.md``, "The goals in
    #: the slack")
    early_goals: bool = True
    #: with ``early_goals`` at work: the controller readies the next cycle in
    #: the same slack too, from the same state (its ``ready(state)``, where it
    #: has one: the Diablo MPC poses its ground planes there, 10 ms of wheel
    #: travel before the next plan's start), and that cycle's ``act`` skips it.
    #: Off: on the slope over 16 seeds by turns, fewer late commands in 8 and
    #: closer tracking in 8 (``docs/realtime.md``, "The scene in the slack too")
    early_scene: bool = False
    #: with ``realtime``: every controller call takes this many milliseconds
    #: instead of its measured compute time, so that a real-time run does not
    #: depend on the machine's speed or load (a robot whose cycle always takes
    #: this long; bit for bit on one machine, not across CPUs whose NumPy kernels
    #: round differently, ``docs/realtime.md``); None: measured
    delay_ms: float | None = None
    #: with ``realtime`` and measured delays: control cycles the controller runs
    #: from the start state before the clock starts, then forgets (its
    #: ``warm_up``, where it has one), so that what is made on first use does not
    #: make the run's first commands late; 0: none
    warmup_cycles: int = WARMUP_CYCLES
    #: the Diablo's start (x, y, yaw), which `gcmpc track` passes to the plant
    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    push: Push | None = None

    def __post_init__(self) -> None:
        if self.duration_s <= 0:
            raise ValueError(f"sim.duration_s must be > 0, got {self.duration_s}")
        w = self.warmup_cycles
        if isinstance(w, bool) or not isinstance(w, (int, np.integer)) or w < 0:
            raise ValueError(
                f"sim.warmup_cycles must be a whole number >= 0 (0: no warm-up), "
                f"got {w!r}"
            )
        one_of("sim.latency", self.latency, LATENCY_MODES)
        one_of("sim.goals_from", self.goals_from, GOALS_FROM)
        if self.delay_ms is not None:
            if not (math.isfinite(self.delay_ms) and self.delay_ms >= 0):
                raise ValueError(
                    f"sim.delay_ms must be a finite number >= 0, got {self.delay_ms}"
                )
            if not self.realtime:
                raise ValueError(
                    "sim.delay_ms delays commands in real-time runs only; set "
                    "sim.realtime = true (gcmpc track --delay-ms sets both)"
                )
        if self.plant_dt <= 0 or self.control_period <= 0:
            raise ValueError("sim.plant_dt and sim.control_period must be > 0")
        ratio = self.control_period / self.plant_dt
        if abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise ValueError(
                f"sim.control_period {self.control_period} s is not a whole multiple "
                f"of sim.plant_dt {self.plant_dt} s; pick a plant_dt that divides it"
            )

    @property
    def substeps(self) -> int:
        return int(round(self.control_period / self.plant_dt))


class Plant(Protocol):
    """What the loop drives: a simulated (or real) robot.

    ``mpc_state()`` gives the state in the MPC model's terms (its full physics
    state, ``mj_stateSize(model, mjSTATE_FULLPHYSICS)``); ``sensors(state)`` the MPC
    model's sensor data of that state, which the task's cost, fallen test and
    observation read. ``pose()`` is what planners and logs see (e.g. x, y, yaw).
    ``apply_force`` is only needed for pushes.
    """

    @property
    def time(self) -> float: ...

    def reset(self, start: Any = None) -> None: ...

    def mpc_state(self) -> np.ndarray: ...

    def sensors(self, state: np.ndarray | None = None) -> np.ndarray: ...

    def pose(self, state: np.ndarray | None = None) -> np.ndarray | tuple[float, ...]:
        """The plant's pose now or, given a state in the MPC model's terms (one the
        controller predicts), that state's."""

    def set_command(self, u: np.ndarray) -> None: ...

    def step(self, n: int) -> None: ...

    def apply_force(self, force: np.ndarray | None) -> None: ...


class MujocoPlant:
    """What every plant simulated in MuJoCo shares: its clock, pushes on one body,
    stepping with a finite-state check. Subclasses set ``model``, ``data`` and
    ``_body`` (the body pushes act on)."""

    model: mujoco.MjModel
    data: mujoco.MjData
    _body: int

    @property
    def time(self) -> float:
        return float(self.data.time)

    def apply_force(self, force: np.ndarray | None) -> None:
        self.data.xfrc_applied[self._body, :3] = 0.0 if force is None else force

    def step(self, n: int) -> None:
        mujoco.mj_step(self.model, self.data, nstep=n)
        if not np.all(np.isfinite(self.data.qpos)):
            raise FloatingPointError(
                f"plant state became non-finite at t = {self.data.time:.3f} s"
            )


class ModelPlant(MujocoPlant):
    """A plant that is the MPC's own model (at the plant's timestep).

    Args:
        model: the MjModel to simulate.
        body: the body pushes act on (default: the first body after the world).
        pose_qpos: the ``qpos`` entries ``pose()`` reports (default: all of them).

    ``reset(start)``: ``start`` None resets to keyframe 0 if the model has one, else
    to ``qpos0``; a dict may set ``qpos`` and ``qvel`` (arrays or index -> value).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        *,
        body: int | str = 1,
        pose_qpos: slice | None = None,
    ) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self._view = mujoco.MjData(model)
        self._body = model.body(body).id
        self._pose = slice(None) if pose_qpos is None else pose_qpos
        self._state = np.empty(mujoco.mj_stateSize(model, _FULLPHYSICS))
        self._qpos = state_layout(model)["qpos"]
        self.reset()

    def reset(self, start: Any = None) -> None:
        m, d = self.model, self.data
        if m.nkey:
            mujoco.mj_resetDataKeyframe(m, d, 0)
        else:
            mujoco.mj_resetData(m, d)
        for name in ("qpos", "qvel"):
            value = (start or {}).get(name) if isinstance(start, dict) else None
            if value is None:
                continue
            arr = getattr(d, name)
            if isinstance(value, dict):
                for i, x in value.items():
                    arr[int(i)] = x
            else:
                arr[:] = value
        if start is not None and not isinstance(start, dict):
            raise ValueError(
                f"ModelPlant.reset takes None or a dict of qpos/qvel, got {start!r}"
            )
        mujoco.mj_forward(m, d)

    def mpc_state(self) -> np.ndarray:
        mujoco.mj_getState(self.model, self.data, self._state, _FULLPHYSICS)
        return self._state

    def sensors(self, state: np.ndarray | None = None) -> np.ndarray:
        if state is None:
            return self.data.sensordata
        mujoco.mj_setState(self.model, self._view, state, _FULLPHYSICS)
        mujoco.mj_forward(self.model, self._view)
        return self._view.sensordata

    def pose(self, state: np.ndarray | None = None) -> np.ndarray:
        qpos = self.data.qpos if state is None else state[self._qpos]
        return qpos[self._pose].copy()

    def set_command(self, u: np.ndarray) -> None:
        self.data.ctrl[:] = u


class ConstantGoal:
    """The same goal at every knot (training episodes, grid evaluation).

    Args:
        goal: the goal vector.
    """

    def __init__(self, goal: Sequence[float]) -> None:
        g = np.asarray(goal, dtype=float)
        if g.ndim != 1 or g.size < 1 or not np.all(np.isfinite(g)):
            raise ValueError(f"goal must be a vector of finite numbers, got {goal!r}")
        self.goal = g

    @property
    def goal_dim(self) -> int:
        return int(self.goal.size)

    def goals(self, t: float, pose: Any, *, H: int, dt: float) -> np.ndarray:
        if int(H) < 1:
            raise ValueError(f"the horizon H must be >= 1 knot, got {H}")
        return np.tile(self.goal, (int(H) + 1, 1))


@dataclass
class EpisodeMetrics:
    """What one episode measured (the JSON of ``gcmpc track``)."""

    fell: bool
    fall_time_s: float | None
    duration_s: float
    rms_error_m: float
    max_error_m: float
    cumulative_cost: float
    compute_ms: dict[str, float]
    deadline_misses: int
    cycles: int
    #: the episode was stopped (``stop``) before ``duration_s``
    interrupted: bool = False
    #: controller calls (one per cycle, except with ``sim.latency = "async"``,
    #: where the planner plans back to back: ``compute_ms`` and the misses, plans
    #: that took a period or more, count these)
    plans: int = 0
    #: ``sim.latency = "async"``: the age of the plan the plant follows at each
    #: cycle's start (ms since the state it was planned from); None otherwise
    plan_age_ms: dict[str, float] | None = None
    #: ``cumulative_cost`` by term (``Task.stage_cost_terms``; after a fall the
    #: charge for the cycles left as ``"fallen"``); None where the task does not
    #: split its cost
    cost_terms: dict[str, float] | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def outcome(metrics: EpisodeMetrics, control_period: float) -> dict[str, Any]:
    """An episode's result as training logs and evaluation rows report it: reward
    (minus the cumulative cost), fell, and length (s) up to the fall or the end."""
    done_s = metrics.cycles * control_period
    return {
        "reward": -float(metrics.cumulative_cost),
        "fell": bool(metrics.fell),
        "length_s": float(metrics.fall_time_s if metrics.fell else done_s),
    }


@dataclass
class Episode:
    """Metrics plus per-cycle traces (for plots)."""

    metrics: EpisodeMetrics
    t: np.ndarray
    pose: np.ndarray  # (N, p) the plant's pose (the Diablo: x, y, yaw)
    ref: np.ndarray  # (N, r) the reference, when tracking was given (x, y, psi)
    goals: np.ndarray  # (N, goal_dim) goal g_0 of each cycle
    actual: np.ndarray  # (N, n) what was achieved (task.achieved; v, w)
    stage_cost: np.ndarray  # (N,)
    compute_ms: np.ndarray  # (N,)
    #: (N,) per controller call, as ``compute_ms``: its command missed the
    #: deadline (``EpisodeMetrics.deadline_misses`` counts these)
    late: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    #: rollouts each cycle's update used (``info.samples``; a time budget can
    #: cut them), empty when the controller does not say
    samples: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    #: (N,) per controller call, ms of it in the rollout calls
    #: (``info.rollout_time``), empty when the controller does not say
    rollout_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: (N,) per term of the stage cost (``Task.stage_cost_terms``), by name;
    #: empty where the task does not split it
    cost_terms: dict[str, np.ndarray] = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    def traces(self) -> dict[str, np.ndarray]:
        """The per-cycle traces by name, e.g. for ``np.savez`` (``gcmpc track``
        writes them as ``episode.npz``)."""
        return {
            "t": self.t,
            "pose": self.pose,
            "ref": self.ref,
            "goals": self.goals,
            "actual": self.actual,
            "stage_cost": self.stage_cost,
            "compute_ms": self.compute_ms,
            "late": self.late,
            "samples": self.samples,
            "rollout_ms": self.rollout_ms,
            **{f"cost_{name}": c for name, c in self.cost_terms.items()},
        }


def _run_until_arrival(
    plant: Plant, delay: int, sub: int, plan: np.ndarray | None
) -> None:
    """Step the plant ``delay`` steps, the time a new command takes to arrive: on
    the command it has (``plan`` None), or on the previous plan's knots in time
    (knot 1 from now, knot 2 after one more period, ...: a plan whose knot 0 was
    the period before)."""
    done = 0
    while done < delay:
        period = done // sub
        end = min(delay, (period + 1) * sub)
        if plan is not None:
            plant.set_command(plan[min(period + 1, len(plan) - 1)])
        plant.step(end - done)
        done = end


def _plan_of(u: np.ndarray, info: Any) -> np.ndarray:
    """The (H, nu) plan a controller returned (``info.plan``), or its command as a
    one-knot plan when it gives none."""
    plan = getattr(info, "plan", None)
    return np.asarray(u)[None] if plan is None else np.asarray(plan)


def _percentiles(x: np.ndarray) -> dict[str, float]:
    if len(x) == 0:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    return {
        "p50": float(np.percentile(x, 50)),
        "p99": float(np.percentile(x, 99)),
        "max": float(np.max(x)),
    }


def run_episode(
    plant: Plant,
    controller,
    planner,
    *,
    task: Task,
    sim: SimConfig,
    tracking: Tracking | None = None,
    on_cycle: Callable[[int, Plant], None] | None = None,
    stop: Callable[[], bool] | None = None,
    start: Any = None,
    clock: Callable[[], float] = time.perf_counter,
) -> Episode:
    """Run one closed-loop episode.

    Args:
        plant: the plant (reset here to ``start``).
        controller: has ``horizon`` (knots), ``reset()`` and ``act(state, goals) ->
            (u, info)``; it owns its internal model.
        planner: ``goals(t, pose, *, H, dt) -> (H + 1, goal_dim)``.
        task: the stage cost, fallen test and achieved quantities of the metrics.
        sim: timing, duration, pushes, real-time mode.
        tracking: optional ``tracking(t, pose) -> (reference, error)`` for the
            tracking error (e.g. :func:`gcmpc.diablo.scenarios.planar_tracking`).
        on_cycle: called after each control cycle (progress bars, video frames).
        stop: checked before each cycle; True ends the episode early (e.g. on
            Ctrl-C) with the cycles done so far and ``metrics.interrupted`` set.
        start: the plant's start (``Plant.reset``; None: the plant's default).
        clock: the seconds clock that times the controller in real-time runs
            (``time.perf_counter``; tests pass a clock of their own).
    """
    plant.reset(start)
    controller.reset()
    n_cycles = int(round(sim.duration_s / sim.control_period))
    sub = sim.substeps
    H = controller.horizon
    dt = sim.control_period
    warm_up = getattr(controller, "warm_up", None)
    if sim.realtime and sim.delay_ms is None and sim.warmup_cycles and warm_up:
        # before the clock starts: the first cycles' first-use costs are not the
        # run's (the controller forgets the cycles, keeps what it measured)
        goals = planner.goals(0.0, plant.pose(), H=H, dt=dt)
        warm_up(plant.mpc_state(), goals, cycles=sim.warmup_cycles)
    c_max = task.max_stage_cost
    asynchronous = sim.realtime and sim.latency == "async"

    t_log = np.zeros(n_cycles)
    pose_log = None
    goal_log = None
    actual = None
    stage = np.zeros(n_cycles)
    terms: dict[str, np.ndarray] = {}  # per cycle, by term (Task.stage_cost_terms)
    comp: list[float] = []  # per controller call (ms)
    used: list[int] = []
    rolled: list[float | None] = []  # per controller call (s in the rollouts)
    #: per controller call: its command missed the deadline (in real time: it
    #: arrived after the period it was due in; in lock-step: it took longer
    #: than a period)
    late: list[bool] = []
    ages: list[float] = []  # "async": the age of the plan in use at each tick (ms)
    fell, fall_time = False, None
    push = sim.push
    push_t0 = None if (push is None or push.start_x is not None) else push.start_s
    k = 0
    interrupted = False
    follow = sim.realtime and sim.latency in ("plan", "predict")
    predict = sim.realtime and sim.latency == "predict"
    ahead = sim.realtime and sim.latency == "next"
    can_predict = callable(getattr(controller, "predict", None))
    if predict and not can_predict:
        raise ValueError(
            "sim.latency = 'predict' needs a controller with predict(state, u, "
            "duration_s); use 'next', 'plan' or 'hold' with this one"
        )
    # a controller that takes the cycle's start counts its time budget from there
    timed = "started" in inspect.signature(controller.act).parameters

    from_predicted = sim.goals_from == "predicted"

    def plan_cycle(
        t: float,
        pose: Any,
        prev_plan: np.ndarray | None,
        early: np.ndarray | None = None,
    ):
        """What a cycle plans from: the plant's state now, the state the plan
        starts from (with latency "next" or "predict", where the controller can,
        the one it predicts under the command the plant runs until then; else the
        state now), the goals (``goals_from``; ``early``: the goals g_0..g_(H+1)
        the last cycle made for this one, ``sim.early_goals``), the goal now for
        the log (None where the goals start later: the caller asks the upper
        layer for it outside the timed work), and the clock at the start: the
        compute time counts the whole framework (state conversion, upper layer,
        controller)."""
        tic = clock()
        state = plant.mpc_state()
        lead = 0.0  # s from now to the plan's start
        if ahead:
            lead = dt
        elif predict and prev_plan is not None and delays:
            lead = int(np.median(delays)) * sim.plant_dt
        start = state
        if prev_plan is not None and can_predict and lead > 0:
            # the command until then: the last plan's knot 0 for a whole period
            # ("next"), else its knot 1, which follows that period
            u_run = prev_plan[0] if ahead else prev_plan[min(1, len(prev_plan) - 1)]
            start = controller.predict(state, u_run, lead)
        if start is not state and from_predicted:
            goals = planner.goals(t + lead, plant.pose(start), H=H, dt=dt)
            return state, start, goals, None, tic
        if ahead:  # the plan starts a period from now: g_1..g_(H+1), g_0 first
            goals = (
                early if early is not None else planner.goals(t, pose, H=H + 1, dt=dt)
            )
            return state, start, goals[1:], goals[0], tic
        goals = planner.goals(t, pose, H=H, dt=dt)
        return state, start, goals, goals[0], tic

    def act(state: np.ndarray, goals: np.ndarray, tic: float):
        if timed:
            u, info = controller.act(state, goals, started=tic)
        else:
            u, info = controller.act(state, goals)
        comp.append((clock() - tic) * 1e3)
        used.append(int(getattr(info, "samples", 0)))
        rolled.append(getattr(info, "rollout_time", None))
        return u, info

    def delay_ms() -> float:
        """How long the last controller call took, as the plant sees it."""
        return comp[-1] if sim.delay_ms is None else float(sim.delay_ms)

    def record(k: int, t: float, pose: Any, sd: np.ndarray, g0: np.ndarray) -> bool:
        """Log cycle ``k``; True when the plant has fallen (the rest is charged)."""
        nonlocal pose_log, goal_log, actual, fell, fall_time
        got = task.achieved(sd)
        if goal_log is None:
            goal_log = np.zeros((n_cycles, len(g0)))
            pose_log = np.zeros((n_cycles, len(pose)))
            actual = np.zeros((n_cycles, got.shape[-1]))
        t_log[k] = t
        pose_log[k] = pose
        goal_log[k] = g0
        actual[k] = got
        split = task.stage_cost_terms(sd, g0)  # its terms sum to the stage cost
        for name, c in split.items():
            terms.setdefault(name, np.zeros(n_cycles))[k] = c
        stage[k] = sum(split.values()) if split else task.stage_cost(sd, g0)
        if task.fallen(sd):
            fell, fall_time = True, t
            stage[k:] = c_max
            t_log[k:] = t + np.arange(n_cycles - k) * dt
        return fell

    def push_at(t: float, pose: Any) -> None:
        nonlocal push_t0
        if push is None:
            return
        if push_t0 is None and push.start_x is not None and pose[0] >= push.start_x:
            push_t0 = t
        on = push_t0 is not None and push_t0 <= t < push_t0 + push.duration_s
        plant.apply_force(np.asarray(push.force) if on else None)

    def delay_of(ms: float) -> int:
        """Plant steps until a command computed in ``ms`` arrives."""
        return int(math.ceil(ms * 1e-3 / sim.plant_dt - 1e-9))

    total = n_cycles * sub  # plant steps of the episode
    steps = 0  # plant steps done
    if asynchronous:
        # the planner plans back to back (as on a thread of its own): a plan made
        # from the state at step s arrives after its compute time; the control
        # loop runs every period and the plant follows the newest plan that has
        # arrived, knot by knot in time from the state it was planned from
        active: tuple[np.ndarray, int] | None = None  # (plan, its start step)
        pending: tuple[np.ndarray, int, int] | None = None  # + its arrival step
        for k in range(n_cycles):
            if stop is not None and stop():
                interrupted = True
                break
            t = k * dt
            pose = plant.pose()
            state = plant.mpc_state()
            sd = plant.sensors(state)
            g0 = planner.goals(t, pose, H=1, dt=dt)[0]  # the goal now, for the log
            if record(k, t, pose, sd, g0):
                break
            push_at(t, pose)
            if active is not None:
                ages.append((steps - active[1]) * sim.plant_dt * 1e3)
            end = steps + sub
            while steps < end:
                if pending is None:  # the planner starts its next plan now
                    t_s = steps * sim.plant_dt
                    x, _, goals, _, tic = plan_cycle(t_s, plant.pose(), None)
                    u, info = act(x, goals, tic)
                    d = max(1, delay_of(delay_ms()))  # a plan takes a step at least
                    late.append(d >= sub)
                    pending = (_plan_of(u, info), steps, steps + d)
                if pending[2] <= steps:  # it arrives
                    active = (pending[0], pending[1])
                    pending = None
                    continue
                seg = min(end, pending[2])
                if active is not None:
                    plan, s0 = active
                    j = (steps - s0) // sub
                    plant.set_command(plan[min(j, len(plan) - 1)])
                    seg = min(seg, s0 + (j + 1) * sub)
                plant.step(seg - steps)
                steps = seg
            if on_cycle is not None:
                on_cycle(k, plant)
    else:
        prev_plan: np.ndarray | None = None  # the last plan (H, nu)
        # the last cycles' delays, in plant steps
        delays: deque[int] = deque(maxlen=LATENCY_WINDOW)
        early_goals = ahead and sim.early_goals and not from_predicted
        # the controller's own preparation in the same slack (sim.early_scene)
        ready = getattr(controller, "ready", None) if sim.early_scene else None
        early: np.ndarray | None = None  # this cycle's goals, made in the last one's
        carry = 0.0  # s of the last cycle's slack work past this cycle's start
        for k in range(n_cycles):
            if steps >= total:  # late cycles took the episode's time
                k -= 1
                break
            if stop is not None and stop():
                interrupted = True
                break
            # the plant's clock: a late command delays the cycles after it
            t = (steps // sub) * dt + (steps % sub) * sim.plant_dt
            pose = plant.pose()
            # "next": plan from where the plant will be at the next cycle's
            # start; "predict": from where it will be when the command arrives
            state, plan_from, goals, g_now, tic = plan_cycle(t, pose, prev_plan, early)
            tic -= carry  # the last cycle's work past its period is this one's
            upper = clock()
            sd = plant.sensors(state)  # metrics and the fall test, not timed
            if g_now is None:  # the goal now, for the log
                g_now = planner.goals(t, pose, H=1, dt=dt)[0]
            if record(k, t, pose, sd, g_now):
                break
            tic += clock() - upper  # as if the counted work had run just now
            u, info = act(plan_from, goals, tic)
            push_at(t, pose)
            if ahead:
                # due at the next cycle's start; a later one delays the next
                # cycle, the plant following the previous plan until it arrives
                delay = delay_of(delay_ms())
                early, carry = None, 0.0
                if early_goals and delay <= sub and plan_from is not state:
                    # the command is out in time: the next cycle's goals now, from
                    # the pose this plan starts from (the next cycle's start)
                    slack = clock()
                    early = planner.goals(t + dt, plant.pose(plan_from), H=H + 1, dt=dt)
                    if ready is not None:
                        ready(plan_from)
                    done_ms = delay_ms() + (clock() - slack) * 1e3
                    carry = max(0.0, done_ms * 1e-3 - dt)
                plant.step(sub)  # on the command planned for this period
                late.append(delay > sub)
                if delay > sub:
                    # the previous plan's knot 0 was this period: knot 1 on
                    _run_until_arrival(plant, delay - sub, sub, prev_plan)
                plant.set_command(u)
                steps += max(delay, sub)
                prev_plan = _plan_of(u, info)
            elif sim.realtime:
                # the command computed from this cycle's state arrives after the
                # compute time; until then the plant runs on the previous command
                # ("hold") or the previous plan's knots in time ("plan",
                # "predict"); a command later than the period misses the deadline
                # and delays the next cycle
                delay = delay_of(delay_ms())
                late.append(delay >= sub)
                _run_until_arrival(plant, delay, sub, prev_plan if follow else None)
                plant.set_command(u)
                if delay < sub:
                    plant.step(sub - delay)
                steps += max(delay, sub)
                delays.append(delay)
                prev_plan = _plan_of(u, info)
            else:
                late.append(comp[-1] > dt * 1e3)
                plant.set_command(u)
                plant.step(sub)
                steps += sub
            if on_cycle is not None:
                on_cycle(k, plant)
    n_done = k if (fell or interrupted) else k + 1
    n_log = max(n_done, 1)
    if pose_log is None:  # stopped before the first cycle
        pose_log = np.zeros((1, len(plant.pose())))
        goal_log = np.zeros((1, 0))
        actual = np.zeros((1, 0))
    pose_log = pose_log[:n_log]
    ref = np.zeros((n_log, 0))
    err = np.zeros(n_log)
    if tracking is not None:
        ref, err = tracking(t_log[:n_log], pose_log)
    cm = np.asarray(comp if comp else [0.0])
    missed = np.asarray(late if late else [False], dtype=bool)
    n_used = np.asarray(used, dtype=int)
    if not fell:  # late cycles can leave the last entries unused
        stage = stage[:n_done]
    terms = {name: c[:n_done] for name, c in terms.items()}
    cost_terms = {name: float(np.sum(c)) for name, c in terms.items()} or None
    if cost_terms is not None and fell:
        cost_terms["fallen"] = float(np.sum(stage[n_done:]))
    metrics = EpisodeMetrics(
        fell=fell,
        fall_time_s=fall_time,
        duration_s=sim.duration_s,
        rms_error_m=float(np.sqrt(np.mean(err**2))),
        max_error_m=float(np.max(err)),
        cumulative_cost=float(np.sum(stage)),
        compute_ms=_percentiles(cm),
        deadline_misses=int(np.sum(missed)),
        cycles=n_done,
        interrupted=interrupted,
        plans=len(comp),
        plan_age_ms=_percentiles(np.asarray(ages)) if asynchronous else None,
        cost_terms=cost_terms,
    )
    return Episode(
        metrics=metrics,
        t=t_log[:n_log],
        pose=pose_log,
        ref=ref,
        goals=goal_log[:n_log],
        actual=actual[:n_log],
        stage_cost=stage,
        compute_ms=cm,
        late=missed,
        samples=n_used if len(n_used) and n_used.all() else np.zeros(0, dtype=int),
        rollout_ms=(
            1e3 * np.asarray(rolled, dtype=float)
            if rolled and None not in rolled
            else np.zeros(0)
        ),
        cost_terms=terms,
    )
