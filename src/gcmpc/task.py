"""The Task seam: what the value MPC, the plant loop and Algorithm 1 need of a robot.

A :class:`Task` describes one goal-conditioned control problem on MuJoCo:

- the MPC's internal model (:meth:`Task.mpc_model`) and the plant it drives
  (:meth:`Task.make_plant`); they may differ (the Diablo's plant has closed-chain
  legs, its MPC model prismatic ones), or be one model (:class:`ModelPlant`);
- the state part of the running cost on sensor data and goals
  (:meth:`Task.stage_cost`), its largest value (:attr:`Task.max_stage_cost`, for the
  clip of V to ``[0, c_max / (1 - gamma)]``), and the fallen test
  (:meth:`Task.fallen`: a terminal failure, charged ``c_max`` from then on);
- the observation ``o`` the value reads (:meth:`Task.observation`) and the goal
  layout with its training ranges (:attr:`Task.goal_space`);
- how a training episode is drawn (:meth:`Task.draw_episode`: the goal, the scene
  the MPC assumes, the plant's scene with any domain randomisation, the start);
- the nominal control (:meth:`Task.nominal_control`) that MPPI starts from.

Everything else (the value MPC, the plant loop, training, goal-grid evaluation) is
generic and lives in :mod:`gcmpc.value_mpc`, :mod:`gcmpc.loop`, :mod:`gcmpc.train`
and :mod:`gcmpc.evaluate`. A *scene* is whatever a task needs to build its models
for an episode (the Diablo's terrain; None for a fixed world); it must be picklable
and have a stable ``repr`` (evaluation jobs are keyed by it).

All array methods are vectorised over any leading batch shape, so one function
serves the MPPI rollouts ``(K, H + 1, nsensordata)``, the value's training data
and the plant loop.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from gcmpc.mppi import RolloutBatch

if TYPE_CHECKING:
    from gcmpc.loop import Plant


def episode_rng(seed: int, episode: int, stream: int) -> np.random.Generator:
    """The generator of one stream of one episode, seeded by (seed, episode, stream).

    Streams used by the generic layers: 0 the goal (:meth:`Task.draw_episode`'s
    default), 1 the MPPI noise seed; tasks may use 2 and up for their scenes.
    """
    return np.random.default_rng([int(seed), int(episode), int(stream)])


def int_seed(rng: np.random.Generator) -> int:
    """A seed for another generator, drawn from ``rng``."""
    return int(rng.integers(0, 2**31 - 1))


@dataclass(frozen=True)
class GoalSpace:
    """The goal vector's entries and the ranges training draws them from."""

    names: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self) -> None:
        n = len(self.names)
        if n < 1 or len(self.low) != n or len(self.high) != n:
            raise ValueError(
                f"a goal space needs as many lows and highs as names, got "
                f"{len(self.names)} names, {len(self.low)} lows, {len(self.high)} highs"
            )
        for name, lo, hi in zip(self.names, self.low, self.high, strict=True):
            if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
                raise ValueError(
                    f"goal {name!r}: need finite low <= high, got {lo}, {hi}"
                )

    @property
    def dim(self) -> int:
        return len(self.names)

    @property
    def ranges(self) -> list[tuple[float, float]]:
        return list(zip(self.low, self.high, strict=True))

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """A goal drawn uniformly from the ranges, (dim,)."""
        return rng.uniform(np.asarray(self.low), np.asarray(self.high))

    def clip(self, goals: np.ndarray) -> np.ndarray:
        """``goals (..., dim)`` clipped into the ranges (a new array)."""
        return np.clip(goals, self.low, self.high)


@dataclass(frozen=True)
class EpisodeDraw:
    """What one training episode draws: the goal and the world it is pursued in."""

    goal: np.ndarray
    #: the scene the MPC's internal model assumes (e.g. the smooth terrain)
    mpc_scene: Any = None
    #: the plant's scene (domain randomisation lives here)
    plant_scene: Any = None
    #: the plant's start, passed to ``Plant.reset`` (None: the task's default)
    start: Any = None
    #: the episode's disturbances: ``disturb(plant)`` after every control cycle,
    #: on the plant's clock (``plant.time``), e.g. the Diablo's spin kicks
    #: (:class:`gcmpc.diablo.task.SpinKicks`); None: none. If it has a
    #: ``summary() -> dict``, the episode's row of the training log gets its items
    disturb: Callable[[Any], None] | None = None


class Task(abc.ABC):
    """A goal-conditioned control problem (see the module docstring).

    Subclasses set :attr:`name`, :attr:`obs_names` and :attr:`goal_space`, and
    implement the abstract methods. Tasks are plain, picklable objects: evaluation
    runs them in worker processes.
    """

    #: identifies the task in checkpoints (a value only loads for its own task)
    name: str = ""
    #: the robot the task runs on (checkpoints record it; default: the task's name)
    robot: str = ""
    #: the entries of the observation o, in order
    obs_names: tuple[str, ...] = ()
    #: the goal layout and its training ranges
    goal_space: GoalSpace

    # ------------------------------------------------------------------ models
    @abc.abstractmethod
    def mpc_model(self, scene: Any = None, *, timestep: float) -> mujoco.MjModel:
        """The MPC's internal model for ``scene``, with physics step ``timestep``."""

    def make_plant(self, scene: Any = None, *, plant_dt: float) -> Plant:
        """The plant for ``scene`` (default: the MPC's own model, at ``plant_dt``)."""
        from gcmpc.loop import ModelPlant

        return ModelPlant(self.mpc_model(scene, timestep=plant_dt))

    def scene_refresh(
        self, model: mujoco.MjModel, scene: Any
    ) -> Callable[[np.ndarray], None] | None:
        """A callable ``refresh(state)`` that updates ``model`` (the MPC's model of
        ``scene``) in place before each cycle from the cycle's start state, or
        None (the default: the model is fixed). The Diablo poses planes tangent to
        the terrain under the robot with it (:mod:`gcmpc.diablo.ground`): a cheap
        local model of ground that would be dear to simulate exactly. One is made
        per MPC, so it may keep scratch data."""
        return None

    def nominal_control(self, model: mujoco.MjModel) -> np.ndarray:
        """The command MPPI's nominal sequence starts from, (nu,): zeros clipped into
        the actuators' ranges unless a task knows better."""
        u = np.zeros(model.nu)
        lim = model.actuator_ctrllimited.astype(bool)
        lo, hi = model.actuator_ctrlrange.T
        u[lim] = np.clip(u[lim], lo[lim], hi[lim])
        return u

    # -------------------------------------------------------------------- cost
    @abc.abstractmethod
    def stage_cost(self, sensordata: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """The state part of the running cost, in ``[0, max_stage_cost]``:
        ``sensordata (..., nsensordata)``, ``goals (..., goal_dim)`` -> ``(...)``."""

    @property
    @abc.abstractmethod
    def max_stage_cost(self) -> float:
        """The largest value :meth:`stage_cost` can take."""

    def stage_cost_terms(
        self, sensordata: np.ndarray, goals: np.ndarray
    ) -> dict[str, np.ndarray]:
        """:meth:`stage_cost` split into its named terms, which sum to it (the
        episode metrics' ``cost_terms``); default: no split (``{}``)."""
        return {}

    def running_cost(self, batch: RolloutBatch) -> np.ndarray:
        """MPPI's running cost ``(K, H)``: the stage cost of x_0..x_{H-1} (override to
        add a control term)."""
        H = batch.controls.shape[1]
        return self.stage_cost(batch.sensordata[:, :H], batch.goals[None, :H])

    def fallen(self, sensordata: np.ndarray) -> np.ndarray:
        """True where the state is a failure that ends an episode (default: never)."""
        return np.zeros(sensordata.shape[:-1], dtype=bool)

    # ------------------------------------------------------------- observation
    @abc.abstractmethod
    def observation(
        self, sensordata: np.ndarray, out: np.ndarray | None = None
    ) -> np.ndarray:
        """The value's input o: ``(..., nsensordata)`` -> ``(..., obs_dim)``; writes
        into ``out`` when given (the control loop allocates nothing)."""

    @property
    def obs_dim(self) -> int:
        return len(self.obs_names)

    def value_goals(
        self,
        sensordata: np.ndarray,
        obs: np.ndarray,
        goal: np.ndarray,
        scene: Any,
        out: np.ndarray,
    ) -> np.ndarray:
        """The goal V is asked about at the rollouts' final states: ``goal``
        (goal_dim,) as planned, unless a task maps it per rollout into ``out``
        (K, goal_dim), the caller's buffer."""
        return goal

    def achieved(self, sensordata: np.ndarray) -> np.ndarray:
        """What the plant achieved of the goal, measured ``(..., n)`` (plots, logs);
        default: nothing."""
        return np.zeros(sensordata.shape[:-1] + (0,))

    # ---------------------------------------------------------------- training
    def draw_episode(self, seed: int, episode: int, *, dr: bool = False) -> EpisodeDraw:
        """Training episode ``episode`` of a run seeded ``seed``: by default a goal
        uniform in :attr:`goal_space` (stream 0) in the scene of that goal. ``dr``
        asks for domain randomisation, which tasks that have it put in
        ``plant_scene``."""
        goal = self.goal_space.sample(episode_rng(seed, episode, 0))
        scene = self.mpc_scene(goal)
        return EpisodeDraw(goal=goal, mpc_scene=scene, plant_scene=scene)

    def goal_planner(self, draw: EpisodeDraw):
        """The upper layer of a training episode: ``goals(t, pose, *, H, dt)``
        (default: the drawn goal at every knot, :class:`gcmpc.loop.ConstantGoal`).
        The buffer stores each cycle's first goal with its state."""
        from gcmpc.loop import ConstantGoal

        return ConstantGoal(draw.goal)

    def mpc_scene(self, goal: np.ndarray) -> Any:
        """The scene the MPC assumes when pursuing ``goal`` (re-solved targets and
        grid evaluation build their models from it); default None."""
        return None

    def eval_goals(self) -> list[tuple[float, ...]]:
        """The grid evaluation runs on, as points whose first ``goal_dim`` entries
        are the goal (default: 5 evenly spaced values of each goal entry, every
        combination)."""
        axes = [np.linspace(lo, hi, 5) for lo, hi in self.goal_space.ranges]
        mesh = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(axes))
        return [tuple(float(x) for x in p) for p in mesh]

    @property
    def point_names(self) -> tuple[str, ...]:
        """The names of a grid point's entries (rows of evaluation results)."""
        return self.goal_space.names

    def checkpoint_expect(self) -> dict[str, str]:
        """What a value checkpoint's metadata must say to be used on this task."""
        return {"robot": self.robot or self.name, "task": self.name}

    def metadata(self) -> dict[str, Any]:
        """What a checkpoint records about the task (and checks when loading)."""
        return {
            "robot": self.robot or self.name,
            "task": self.name,
            "obs_layout": list(self.obs_names),
            "goal_layout": list(self.goal_space.names),
            "goal_ranges": [list(r) for r in self.goal_space.ranges],
        }


def check_goals(goals: np.ndarray, dim: int) -> np.ndarray:
    """``goals`` as a float array of shape (H + 1, dim), or a clear ValueError."""
    g = np.asarray(goals, dtype=float)
    if g.ndim != 2 or g.shape[1] != dim:
        raise ValueError(f"goals must have shape (H + 1, {dim}), got {g.shape}")
    return g
