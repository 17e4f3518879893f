"""The Diablo's goal-conditioned locomotion as a :class:`gcmpc.task.Task`.

Two tasks (paper Table "Goal Variables"): ``"flat"``, goal ``[v, w]`` on flat
ground, and ``"slope"``, goal ``[v, w, alpha_deg]`` on the inclined plane
``Slope(alpha)``. The MPC's internal model is the prismatic-leg surrogate on the
scene's smooth terrain; the plant is the closed-chain robot
(:class:`gcmpc.diablo.plant.DiabloPlant`), on bumpy ground when training with domain
randomisation. Cost, observation and tip-over test are those of
:mod:`gcmpc.diablo.cost`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache
from typing import Any, Literal, get_args

import mujoco
import numpy as np

from gcmpc.checks import one_of, share
from gcmpc.diablo.cost import (
    OBS_NAMES,
    OBS_NAMES_NO_YAW,
    STAGE_COST_TERMS,
    CostConfig,
    SensorLayout,
    fallen,
    forward_speed,
    heading,
    max_stage_cost,
    observation,
    stage_cost,
    stage_cost_terms,
    yaw_rate,
)
from gcmpc.diablo.ground import (
    DEFAULT_MPC_GROUND,
    MPC_GROUNDS,
    GroundRefresh,
    LocalPlanes,
    is_local,
    mpc_terrain,
)
from gcmpc.diablo.kinematics import nominal_surrogate_ctrl
from gcmpc.diablo.model import DEFAULT_MPC_WARMSTART, SURROGATE_SOLVERS, load_surrogate
from gcmpc.mppi import DIABLO_SIGMA, RolloutBatch, noise_cost
from gcmpc.task import EpisodeDraw, GoalSpace, Task, episode_rng, int_seed

#: The goal entries of each task.
GOAL_LAYOUTS: dict[str, tuple[str, ...]] = {
    "flat": ("v", "w"),
    "slope": ("v", "w", "alpha_deg"),
}
#: Training ranges of the goal entries (paper Table "Goal Variables"); a value is
#: asked only about goals inside them.
GOAL_RANGES: dict[str, tuple[float, float]] = {
    "v": (0.0, 1.0),
    "w": (-1.2, 1.2),
    "alpha_deg": (-25.0, 25.0),
}
#: What the upper layer may ask of plain MPC (no value, so no training range): the
#: robot's own speed limit
PLAIN_GOAL_RANGES: dict[str, tuple[float, float]] = {
    "v": (0.0, 1.2),
    "w": (-1.2, 1.2),
}
KINDS = tuple(GOAL_LAYOUTS)
#: the slope the terminal value is asked about (``DiabloTask.terminal_alpha``)
TERMINAL_ALPHAS: tuple[str, ...] = ("goal", "state")
#: where a training episode starts facing (``DiabloTask.start_heading``)
StartHeading = Literal["zero", "random"]
START_HEADINGS: tuple[str, ...] = get_args(StartHeading)
#: the default: "state", the ground under each rollout's end, which measured
#: better than the paper's "goal" (``docs/slope_values.md``)
DEFAULT_TERMINAL_ALPHA = "state"
#: the yaw's column in the observation with the world yaw (``OBS_NAMES``)
_OBS_YAW = OBS_NAMES.index("yaw")

#: The paper's evaluation grids (E1 flat, E2 slope).
E1_V: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8)
E1_W: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)
E2_ALPHA: tuple[float, ...] = (-20.0, -10.0, 0.0, 10.0, 20.0)


def goal_space(kind: str) -> GoalSpace:
    """The goal layout and training ranges of task ``kind``."""
    if kind not in GOAL_LAYOUTS:
        raise ValueError(f"the Diablo task must be 'flat' or 'slope', got {kind!r}")
    names = GOAL_LAYOUTS[kind]
    lo, hi = zip(*(GOAL_RANGES[n] for n in names), strict=True)
    return GoalSpace(names, tuple(lo), tuple(hi))


@cache
def surrogate_layout() -> SensorLayout:
    """Where the task's sensors sit in the surrogate's sensordata (the same on every
    terrain: terrains add geoms, not sensors)."""
    return SensorLayout.from_model(load_surrogate(None))


def nominal_terrain(kind: str, alpha_deg: float):
    """The smooth terrain of a goal: ``Flat()`` or ``Slope(alpha_deg)``."""
    from gcmpc.diablo.terrain import Flat, Slope

    return Slope(alpha_deg) if kind == "slope" else Flat()


@dataclass(frozen=True)
class DiabloTask(Task):
    """The Diablo task ``kind`` ("flat" or "slope").

    Attributes:
        kind: the goal layout: ``[v, w]`` or ``[v, w, alpha_deg]``.
        cost: weights of the running cost and the tip-over test.
        sigma: MPPI's noise variances (the ``Sigma^-1`` of a control cost term).
        temperature: MPPI's beta (the ``"cross"`` control cost term).
        terminal_alpha: the slope V is asked about (slope task): "goal" as planned
            (the paper's form), "state" (the default) the ground's slope along the
            heading under each rollout's end.
        bump_height: bump heights ~ U(0, bump_height) m under the plant when
            training episodes are drawn with domain randomisation.
        slope_goal: how training episodes and grid evaluations (``gcmpc
            evaluate``, E1/E2) on the slope task set alpha: "plane" (the paper's:
            the goal's alpha is the inclination of a plane rising along +x,
            constant while the robot turns on it) or "heading" (each knot's alpha
            is the slope along the robot's predicted heading, as the upper layer
            gives it at inference: :class:`gcmpc.diablo.planner.ArcSlopeGoal`; in
            training the plane rises along a random direction, on the grid along
            +x). A value is evaluated in the form it was trained in.
        obs_yaw: "world" (the paper's o: the base's yaw in the world among its 20
            numbers) or "none" (o without it, 19 numbers: o no longer depends on
            the world heading at all).
        spin_kick: the largest spin kick of a training episode (rad/s; 0, the
            paper's form: none): the plant's yaw rate jumps by
            ``U(-spin_kick, spin_kick)`` at random times (:class:`SpinKicks`), so
            that the buffer holds spinning states and what it cost to leave them;
            without it V never sees the yaw rates MPPI's rollouts reach when they
            spin.
        spin_kick_every_s: the mean time between spin kicks (s).
        flat_share: the share of the slope task's training episodes on flat
            ground (0, the paper's form: alpha uniform in its range, so that only
            about 4 % of the episodes are within 1 deg of flat): with probability
            ``flat_share`` an episode's drawn alpha is set to 0 (stream 5; the
            drawn ``(v, w)`` are those of the same episode without it).
        field_share: the share of the slope task's training episodes on rolling
            ground (0, the paper's form: every episode on a plane): with this
            probability (stream 7; an episode drawn flat by ``flat_share`` stays
            flat) the episode's ground is a :class:`gcmpc.diablo.terrain.SlopedField`
            of random amplitudes and wavelengths (``FIELD_AMPLITUDE_M``,
            ``FIELD_WAVELENGTH_M``; stream 8), for the plant and the MPC, and the
            goal's alpha is the slope along the predicted heading on it (needs
            ``slope_goal = "heading"``): goal slopes that change sign along the
            horizon, as where E3's spins start (``docs/slope_values.md``).
        start_heading: where a training episode starts facing: "zero" (the
            paper's form and the shipped values': at rest at the origin facing
            +x, so that with the world yaw in o every episode starts at one yaw)
            or "random" (``U(-180, 180)`` deg, stream 6; the other draws are
            those of the same episode without it).
        mpc_ground: the MPC's model of a terrain that is not one plane:
            "exact" (the terrain itself, as the plant has it), "coarse" (its
            heightfield at a coarser grid) or planes posed each
            cycle under the robot, "plane" (one, under both wheels) or "wheels" (one
            per wheel):
            :mod:`gcmpc.diablo.ground`.
        mpc_solver: the surrogate's constraint solver, "newton" (surrogate.xml's)
            or "pgs" (:data:`gcmpc.diablo.model.SURROGATE_SOLVERS`).
        mpc_warmstart: whether that solver starts each step from the last step's
            accelerations (MuJoCo's warm start) or from the unconstrained ones
            (:data:`gcmpc.diablo.model.DEFAULT_MPC_WARMSTART`).
    """

    kind: Literal["flat", "slope"] = "flat"
    cost: CostConfig = field(default_factory=CostConfig)
    sigma: tuple[float, ...] = DIABLO_SIGMA
    temperature: float = 10.0
    terminal_alpha: Literal["goal", "state"] = DEFAULT_TERMINAL_ALPHA
    bump_height: float = 0.05
    obs_yaw: Literal["world", "none"] = "world"
    slope_goal: Literal["plane", "heading"] = "plane"
    mpc_ground: Literal["exact", "coarse", "plane", "wheels"] = DEFAULT_MPC_GROUND
    mpc_solver: Literal["newton", "pgs"] = "newton"
    mpc_warmstart: bool = DEFAULT_MPC_WARMSTART
    spin_kick: float = 0.0
    spin_kick_every_s: float = 3.0
    flat_share: float = 0.0
    field_share: float = 0.0
    start_heading: StartHeading = "zero"

    robot = "diablo"

    def __post_init__(self) -> None:
        goal_space(self.kind)  # validates kind
        one_of("controller.terminal_alpha", self.terminal_alpha, TERMINAL_ALPHAS)
        one_of("controller.obs_yaw", self.obs_yaw, ("world", "none"))
        one_of("train.slope_goal", self.slope_goal, ("plane", "heading"))
        one_of("controller.mpc_ground", self.mpc_ground, MPC_GROUNDS)
        one_of("controller.mpc_solver", self.mpc_solver, tuple(SURROGATE_SOLVERS))
        one_of("train.start_heading", self.start_heading, START_HEADINGS)
        if self.bump_height < 0:
            raise ValueError("train.bump_height must be >= 0")
        if not (math.isfinite(self.spin_kick) and self.spin_kick >= 0):
            raise ValueError(
                "train.spin_kick must be >= 0 rad/s (0: no kicks), got "
                f"{self.spin_kick}"
            )
        if not (math.isfinite(self.spin_kick_every_s) and self.spin_kick_every_s > 0):
            raise ValueError(
                f"train.spin_kick_every_s must be > 0 s, got {self.spin_kick_every_s}"
            )
        if share("train.flat_share", self.flat_share) > 0 and self.kind != "slope":
            raise ValueError(
                "train.flat_share applies to the slope task only (the flat task is "
                "all flat ground); leave it 0"
            )
        if share("train.field_share", self.field_share) > 0 and (
            self.kind != "slope" or self.slope_goal != "heading"
        ):
            raise ValueError(
                "train.field_share needs the slope task with train.slope_goal = "
                "'heading' (on rolling ground alpha is the slope along the heading)"
            )
        object.__setattr__(self, "_sigma_inv", 1.0 / np.asarray(self.sigma, float))
        object.__setattr__(self, "_precision", np.diag(self._sigma_inv))

    @classmethod
    def for_controller(cls, kind: str, controller, **kwargs: Any) -> DiabloTask:
        """The task as a :class:`gcmpc.diablo.controller.ControllerConfig` sets it."""
        return cls(
            kind=kind,
            cost=controller.cost,
            sigma=tuple(controller.sigma),
            temperature=controller.temperature,
            terminal_alpha=controller.terminal_alpha,
            obs_yaw=controller.obs_yaw,
            mpc_ground=controller.mpc_ground,
            mpc_solver=controller.mpc_solver,
            mpc_warmstart=controller.mpc_warmstart,
            **kwargs,
        )

    @property
    def obs_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return OBS_NAMES if self.obs_yaw == "world" else OBS_NAMES_NO_YAW

    @property
    def name(self) -> str:  # type: ignore[override]
        return self.kind

    @property
    def goal_space(self) -> GoalSpace:  # type: ignore[override]
        return goal_space(self.kind)

    @property
    def layout(self) -> SensorLayout:
        return surrogate_layout()

    # ------------------------------------------------------------------ models
    def mpc_model(self, scene: Any = None, *, timestep: float) -> mujoco.MjModel:
        if scene is not None and not callable(getattr(scene, "slope_ahead", None)):
            raise ValueError(
                "the Diablo's scene must be a gcmpc.diablo.terrain.Terrain (it needs "
                f"slope_ahead), got {type(scene).__name__}"
            )
        ground = (
            LocalPlanes(self.mpc_ground)
            if is_local(scene, self.mpc_ground)
            else mpc_terrain(scene, self.mpc_ground)
        )
        model = load_surrogate(ground, timestep=timestep, visual=False)
        model.opt.solver = SURROGATE_SOLVERS[self.mpc_solver]
        if not self.mpc_warmstart:
            model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_WARMSTART)
        return model

    def scene_refresh(self, model: mujoco.MjModel, scene: Any):
        """With a local ``mpc_ground`` on a terrain that is not one plane: the
        planes' pose from the terrain under the wheels (:mod:`gcmpc.diablo.ground`)."""
        if is_local(scene, self.mpc_ground):
            return GroundRefresh(model, scene, self.mpc_ground)
        return None

    def make_plant(self, scene: Any = None, *, plant_dt: float):
        from gcmpc.diablo.plant import DiabloPlant

        return DiabloPlant(scene, plant_dt=plant_dt)

    def nominal_control(self, model: mujoco.MjModel) -> np.ndarray:
        """The stance: wheels still, legs at the nominal (r, theta)."""
        return nominal_surrogate_ctrl()

    # -------------------------------------------------------------------- cost
    def stage_cost(self, sensordata: np.ndarray, goals: np.ndarray) -> np.ndarray:
        return stage_cost(self.layout, sensordata, goals, self.cost)

    def stage_cost_terms(
        self, sensordata: np.ndarray, goals: np.ndarray
    ) -> dict[str, np.ndarray]:
        terms = stage_cost_terms(self.layout, sensordata, goals, self.cost)
        return dict(zip(STAGE_COST_TERMS, terms, strict=True))

    @property
    def max_stage_cost(self) -> float:
        return max_stage_cost(self.cost)

    def control_cost(self, batch: RolloutBatch) -> np.ndarray | None:
        """The MPPI control term ``(K, H)`` (``CostConfig.control_cost``), or None."""
        cfg = self.cost
        if cfg.control_cost == "none" or cfg.control_weight == 0:
            return None
        if cfg.control_cost == "perturbation":
            cu = noise_cost(batch.noise, self._precision)
        else:  # "cross", around the passive command u_ref = 0 (wheels still)
            cu = self.temperature * np.einsum(
                "hu,u,khu->kh", batch.nominal, self._sigma_inv, batch.noise
            )
        return cfg.control_weight * cu

    def running_cost(self, batch: RolloutBatch) -> np.ndarray:
        H = batch.controls.shape[1]
        c = self.stage_cost(batch.sensordata[:, :H], batch.goals[None, :H])
        cu = self.control_cost(batch)
        return c if cu is None else c + cu

    def fallen(self, sensordata: np.ndarray) -> np.ndarray:
        return fallen(self.layout, sensordata, self.cost)

    # ------------------------------------------------------------- observation
    def observation(
        self, sensordata: np.ndarray, out: np.ndarray | None = None
    ) -> np.ndarray:
        return observation(
            self.layout, sensordata, out=out, yaw=self.obs_yaw == "world"
        )

    def value_goals(
        self,
        sensordata: np.ndarray,
        obs: np.ndarray,
        goal: np.ndarray,
        scene: Any,
        out: np.ndarray,
    ) -> np.ndarray:
        """With ``terminal_alpha = "state"`` on the slope task: per rollout, the goal
        with alpha replaced by the ground's slope along the heading under the
        rollout's final base position (V then sees a goal slope that matches the
        ground its state stands on, as in training)."""
        if self.terminal_alpha != "state" or self.kind != "slope":
            return goal
        g = out
        g[:] = goal
        if scene is None:  # the flat plane
            g[:, 2] = 0.0
        else:
            pos = self.layout.get(sensordata, "base_pos")
            if self.obs_yaw == "world":  # o's yaw, the same numbers
                psi = obs[:, _OBS_YAW]
            else:
                psi = heading(self.layout, sensordata)
            alpha = scene.slope_ahead(pos[:, 0], pos[:, 1], psi)
            np.degrees(alpha, out=g[:, 2])
        return g

    def achieved(self, sensordata: np.ndarray) -> np.ndarray:
        """Forward speed (m/s) and yaw rate (rad/s)."""
        return np.stack(
            [forward_speed(self.layout, sensordata), yaw_rate(self.layout, sensordata)],
            axis=-1,
        )

    # ---------------------------------------------------------------- training
    def mpc_scene(self, goal: np.ndarray):
        alpha = float(goal[2]) if self.kind == "slope" else 0.0
        return nominal_terrain(self.kind, alpha)

    def draw_episode(self, seed: int, episode: int, *, dr: bool = False) -> EpisodeDraw:
        """The goal uniform in the ranges (stream 0); the plant on the goal's smooth
        terrain, or with ``dr`` on ``Bumpy(base, max_height=bump_height)`` seeded
        from stream 2; with ``spin_kick`` the episode's :class:`SpinKicks` from
        stream 4; with ``flat_share`` alpha 0 with that probability (stream 5);
        with ``start_heading = "random"`` the plant's start yaw (stream 6); with
        ``field_share`` rolling ground with that probability (streams 7, 8)."""
        from gcmpc.diablo.terrain import Bumpy, Slope, SlopedField

        goal = self.goal_space.sample(episode_rng(seed, episode, 0))
        flat = (
            self.flat_share > 0
            and episode_rng(seed, episode, 5).random() < self.flat_share
        )
        if flat:
            goal[2] = 0.0
        base = self.mpc_scene(goal)
        if self.kind == "slope" and self.slope_goal == "heading":
            heading = episode_rng(seed, episode, 3).uniform(-180.0, 180.0)
            base = Slope(float(goal[2]), heading_deg=float(heading))
        if (
            self.field_share > 0
            and not flat
            and episode_rng(seed, episode, 7).random() < self.field_share
        ):
            rng = episode_rng(seed, episode, 8)
            ax, ay = rng.uniform(*FIELD_AMPLITUDE_M, size=2)
            lx, ly = rng.uniform(*FIELD_WAVELENGTH_M, size=2)
            base = SlopedField(
                amplitude_x=float(ax),
                amplitude_y=float(ay),
                wavelength_x=float(lx),
                wavelength_y=float(ly),
            )
        plant = base
        if dr:
            bump_seed = int_seed(episode_rng(seed, episode, 2))
            plant = Bumpy(base, max_height=self.bump_height, seed=bump_seed)
        kicks = None
        if self.spin_kick > 0:
            kicks = SpinKicks(
                episode_rng(seed, episode, 4), self.spin_kick, self.spin_kick_every_s
            )
        start = None
        if self.start_heading == "random":
            yaw = math.radians(episode_rng(seed, episode, 6).uniform(-180.0, 180.0))
            start = (0.0, 0.0, yaw)
        return EpisodeDraw(
            goal=goal, mpc_scene=base, plant_scene=plant, start=start, disturb=kicks
        )

    def goal_planner(self, draw: EpisodeDraw):
        """The drawn goal at every knot, or with ``slope_goal = "heading"`` on the
        slope task its ``(v, w)`` with the slope along the predicted heading (also
        the goals of a grid evaluation, :func:`gcmpc.evaluate.run_point`)."""
        if self.kind == "slope" and self.slope_goal == "heading":
            from gcmpc.diablo.planner import ArcSlopeGoal

            v, w = (float(x) for x in draw.goal[:2])
            return ArcSlopeGoal(v, w, draw.mpc_scene.slope_ahead)
        return super().goal_planner(draw)

    # -------------------------------------------------------------- evaluation
    point_names = ("v", "w", "alpha_deg")

    def eval_goals(self) -> list[tuple[float, ...]]:
        """The paper's grid: E1 (flat, 20 points) or E2 (slope, 100 points), as
        ``(v, w, alpha_deg)`` with alpha 0 on flat ground."""
        if self.kind == "flat":
            return [(v, w, 0.0) for v in E1_V for w in E1_W]
        return [(v, w, a) for a in E2_ALPHA for v in E1_V for w in E1_W]


#: peak-to-peak heights (m) and wavelengths (m) of the rolling training ground of
#: ``DiabloTask.field_share``, drawn uniformly; E3's field (0.25 m, 4 m) lies inside
FIELD_AMPLITUDE_M = (0.1, 0.35)
FIELD_WAVELENGTH_M = (3.0, 6.0)


class SpinKicks:
    """Spin kicks of a training episode (``DiabloTask.spin_kick``): at the times of
    a Poisson process of mean interval ``every_s``, starting after the first
    ``every_s``, the plant's yaw rate jumps by ``U(-max_rate, max_rate)``
    (:meth:`gcmpc.diablo.plant.DiabloPlant.spin`). Called after every control
    cycle (:attr:`gcmpc.task.EpisodeDraw.disturb`); the kicks are a function of
    ``rng`` alone, drawn one ahead, so an episode's are the same however often it
    is called. ``kicks`` lists those given, as (time s, yaw rate rad/s)."""

    def __init__(self, rng: np.random.Generator, max_rate: float, every_s: float):
        self.rng = rng
        self.max_rate = float(max_rate)
        self.every_s = float(every_s)
        self.kicks: list[tuple[float, float]] = []
        self._next_t = self.every_s + float(rng.exponential(self.every_s))

    def __call__(self, plant) -> None:
        while plant.time >= self._next_t:
            w = float(self.rng.uniform(-self.max_rate, self.max_rate))
            plant.spin(w)
            self.kicks.append((float(plant.time), w))
            self._next_t += float(self.rng.exponential(self.every_s))

    def summary(self) -> dict[str, float | int]:
        """The kicks given, for the episode's row of the training log."""
        rates = [abs(w) for _, w in self.kicks]
        return {"spin_kicks": len(rates), "max_spin_kick": max(rates, default=0.0)}
