"""The plant loop: the closed-chain Diablo in MuJoCo, driven every control period.

Each control cycle: the plant's state is converted to the surrogate's (FK, dFK), the
upper layer emits the goal sequence over the MPC horizon, the controller returns a
surrogate command, IK turns it into plant joint commands, and the plant runs its own
(finer) timestep until the next cycle. Optional: a force on the base over a time
window (pushes), a real-time mode in which the controller's compute time delays its
command (a late command misses the deadline and the previous one holds, as on a
robot), offscreen frames for a video.

Metrics per episode (:class:`EpisodeMetrics`): fall and its time, tracking error to
the reference (RMS and max of the position error), the cumulative cost (the task's
state cost summed over control cycles; after a fall every remaining cycle of the
episode is charged the maximum stage cost, so that falling early never pays), and
per-cycle compute time against the control period.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import mujoco
import numpy as np

from gcmpc.diablo import kinematics
from gcmpc.diablo.cost import (
    CostConfig,
    SensorLayout,
    fallen,
    forward_speed,
    max_stage_cost,
    stage_cost,
    yaw_rate,
)
from gcmpc.diablo.model import load_plant, load_surrogate


@dataclass(frozen=True)
class Push:
    """A constant world-frame force on the base's centre of mass.

    It starts at ``start_s`` seconds, or, if ``start_x`` is set, when the base first
    passes that x coordinate (e.g. the top of a descent); it lasts ``duration_s``.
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


@dataclass(frozen=True)
class SimConfig:
    """How the plant is run."""

    duration_s: float = 20.0
    control_period: float = 0.01
    plant_dt: float = 0.001
    #: True: the controller's measured compute time delays its command
    realtime: bool = False
    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    push: Push | None = None

    def __post_init__(self) -> None:
        if self.duration_s <= 0:
            raise ValueError(f"sim.duration_s must be > 0, got {self.duration_s}")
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


class Plant:
    """The plant model and data, with the surrogate view of its state.

    Args:
        terrain: a :class:`gcmpc.diablo.terrain.Terrain` (None: flat ground).
        plant_dt: the plant's timestep (s).
    """

    def __init__(self, terrain=None, *, plant_dt: float = 0.001) -> None:
        self.terrain = terrain
        self.model = load_plant(terrain, timestep=plant_dt)
        self.data = mujoco.MjData(self.model)
        # the surrogate (nominal terrain, same dt as the plant) only evaluates
        # sensors of the converted state
        self.view_model = load_surrogate(terrain, timestep=plant_dt)
        self.view_data = mujoco.MjData(self.view_model)
        self.layout = SensorLayout.from_model(self.view_model)
        self._base = self.model.body("base").id
        self._state = np.empty(
            mujoco.mj_stateSize(self.view_model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        )
        self.reset()

    def reset(self, pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Stand the robot at ``pose`` = (x, y, yaw) on the ground, at rest."""
        m, d = self.model, self.data
        key = m.key("stand").id
        mujoco.mj_resetDataKeyframe(m, d, key)
        x, y, yaw = pose
        z0 = float(d.qpos[2])
        ground = 0.0
        if self.terrain is not None:
            ground = float(np.max(self._ground_under(x, y, yaw, plant=True)))
        d.qpos[0:3] = (x, y, z0 + ground + 0.002)
        d.qpos[3:7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        mujoco.mj_forward(m, d)

    def _ground_under(self, x, y, yaw, *, plant: bool) -> np.ndarray:
        # height under both wheels, the highest decides the spawn height
        dy = 0.246
        xs = np.array([x - dy * math.sin(yaw), x + dy * math.sin(yaw), x])
        ys = np.array([y + dy * math.cos(yaw), y - dy * math.cos(yaw), y])
        h = self.terrain.height(xs, ys)
        if plant and hasattr(self.terrain, "plant_height"):
            h = self.terrain.plant_height(xs, ys)
        return np.asarray(h)

    @property
    def time(self) -> float:
        return float(self.data.time)

    def surrogate_state(self, surrogate_model: mujoco.MjModel | None = None):
        """The plant's state as the surrogate's full physics state (a view buffer)."""
        self._state[:] = kinematics.plant_to_surrogate(
            self.model, self.data, surrogate_model or self.view_model
        )
        return self._state

    def sensors(self, state: np.ndarray | None = None) -> np.ndarray:
        """Surrogate sensors of the converted plant state (nsensordata,).

        Args:
            state: the converted state if the caller has it (saves a conversion).
        """
        mujoco.mj_setState(
            self.view_model,
            self.view_data,
            self.surrogate_state() if state is None else state,
            mujoco.mjtState.mjSTATE_FULLPHYSICS,
        )
        mujoco.mj_forward(self.view_model, self.view_data)
        return self.view_data.sensordata

    def pose(self) -> tuple[float, float, float]:
        q = self.data.qpos
        w, x, y, z = q[3:7]
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return float(q[0]), float(q[1]), yaw

    def set_command(self, u_surrogate: np.ndarray) -> None:
        self.data.ctrl[:] = kinematics.surrogate_to_plant_ctrl(u_surrogate)

    def apply_force(self, force: np.ndarray | None) -> None:
        self.data.xfrc_applied[self._base, :3] = 0.0 if force is None else force

    def step(self, n: int) -> None:
        mujoco.mj_step(self.model, self.data, nstep=n)
        if not np.all(np.isfinite(self.data.qpos)):
            raise FloatingPointError(
                f"plant state became non-finite at t = {self.data.time:.3f} s"
            )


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

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Episode:
    """Metrics plus per-cycle traces (for plots)."""

    metrics: EpisodeMetrics
    t: np.ndarray
    pose: np.ndarray  # (N, 3) x, y, yaw
    ref: np.ndarray  # (N, 3) reference x, y, psi
    goals: np.ndarray  # (N, goal_dim) goal g_0 of each cycle
    actual: np.ndarray  # (N, 2) forward speed, yaw rate
    stage_cost: np.ndarray  # (N,)
    compute_ms: np.ndarray  # (N,)
    extra: dict = field(default_factory=dict)


def run_episode(
    plant: Plant,
    controller,
    planner,
    *,
    sim: SimConfig,
    cost_config: CostConfig | None = None,
    reference=None,
    on_cycle: Callable[[int, Plant], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> Episode:
    """Run one closed-loop episode.

    Args:
        plant: the plant (reset here to ``sim.start_pose``).
        controller: has ``horizon`` (knots), ``reset()`` and ``act(state, goals) ->
            (u (6,), info)`` with ``info.compute_ms``; it owns its surrogate model.
        planner: ``goals(t, pose, *, H, dt) -> (H + 1, goal_dim)``.
        sim: timing, duration, pushes, real-time mode.
        cost_config: the stage cost for the metrics (default: the controller's).
        reference: optional, ``at(t) -> (x, y, psi, v, w)`` for the tracking error.
        on_cycle: called after each control cycle (progress bars, video frames).
        stop: checked before each cycle; True ends the episode early (e.g. on
            Ctrl-C) with the cycles done so far and ``metrics.interrupted`` set.
    """
    cost_cfg = cost_config or getattr(controller, "cost_config", None) or CostConfig()
    plant.reset(sim.start_pose)
    controller.reset()
    n_cycles = int(round(sim.duration_s / sim.control_period))
    sub = sim.substeps
    H = controller.horizon
    dt = sim.control_period
    layout = plant.layout

    t_log = np.zeros(n_cycles)
    pose_log = np.zeros((n_cycles, 3))
    goal_log = None
    actual = np.zeros((n_cycles, 2))
    stage = np.zeros(n_cycles)
    comp = np.zeros(n_cycles)
    fell, fall_time = False, None
    misses = 0
    push = sim.push
    push_t0 = None if (push is None or push.start_x is not None) else push.start_s
    k = 0
    interrupted = False
    for k in range(n_cycles):
        if stop is not None and stop():
            interrupted = True
            break
        t = k * dt
        pose = plant.pose()
        tic = time.perf_counter()
        state = plant.surrogate_state(controller.model)
        goals = planner.goals(t, pose, H=H, dt=dt)
        upper_s = time.perf_counter() - tic
        sd = plant.sensors(state)  # metrics and the fall test, not timed
        if goal_log is None:
            goal_log = np.zeros((n_cycles, goals.shape[1]))
        g0 = goals[0]
        t_log[k] = t
        pose_log[k] = pose
        goal_log[k] = g0
        actual[k] = (forward_speed(layout, sd), yaw_rate(layout, sd))
        stage[k] = stage_cost(layout, sd, g0, cost_cfg)
        if fallen(layout, sd, cost_cfg):
            fell, fall_time = True, t
            stage[k:] = max_stage_cost(cost_cfg)
            t_log[k:] = np.arange(k, n_cycles) * dt
            break

        tic = time.perf_counter()
        u, info = controller.act(state, goals)
        # the whole control framework: state conversion, upper layer, MPPI
        comp[k] = (upper_s + time.perf_counter() - tic) * 1e3

        # pushes
        if push is not None:
            if push_t0 is None and push.start_x is not None and pose[0] >= push.start_x:
                push_t0 = t
            on = push_t0 is not None and push_t0 <= t < push_t0 + push.duration_s
            plant.apply_force(np.asarray(push.force) if on else None)

        if sim.realtime:
            # the command computed from this cycle's state arrives after the compute
            # time; a command later than the period misses the deadline, and the
            # previous command holds until it arrives
            delay = int(math.ceil(comp[k] * 1e-3 / sim.plant_dt))
            if delay >= sub:
                misses += 1
            d0 = min(delay, sub)
            if d0:
                plant.step(d0)
            plant.set_command(u)
            if sub - d0:
                plant.step(sub - d0)
            # a very late command also delays the next cycle's start
            extra = delay - sub
            if extra > 0:
                plant.step(extra)
        else:
            plant.set_command(u)
            plant.step(sub)
        if on_cycle is not None:
            on_cycle(k, plant)
    n_done = k if (fell or interrupted) else k + 1
    pose_log = pose_log[: max(n_done, 1)]
    ref = np.zeros((len(pose_log), 3))
    err = np.zeros(len(pose_log))
    if reference is not None:
        rx, ry, rpsi, _, _ = reference.at(t_log[: len(pose_log)])
        ref = np.stack([rx, ry, rpsi], axis=-1)
        err = np.hypot(pose_log[:, 0] - rx, pose_log[:, 1] - ry)
    cm = comp[: max(n_done, 1)]
    metrics = EpisodeMetrics(
        fell=fell,
        fall_time_s=fall_time,
        duration_s=sim.duration_s,
        rms_error_m=float(np.sqrt(np.mean(err**2))),
        max_error_m=float(np.max(err)),
        cumulative_cost=float(np.sum(stage[: n_done if interrupted else None])),
        compute_ms={
            "p50": float(np.percentile(cm, 50)),
            "p99": float(np.percentile(cm, 99)),
            "max": float(np.max(cm)),
        },
        deadline_misses=int(misses if sim.realtime else np.sum(cm > dt * 1e3)),
        cycles=n_done,
        interrupted=interrupted,
    )
    return Episode(
        metrics=metrics,
        t=t_log[: len(pose_log)],
        pose=pose_log,
        ref=ref,
        goals=goal_log[: len(pose_log)] if goal_log is not None else np.zeros((0, 2)),
        actual=actual[: len(pose_log)],
        stage_cost=stage,
        compute_ms=cm,
    )
