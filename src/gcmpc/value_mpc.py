"""MPPI with a goal-conditioned terminal value ``V(o_H, g_H)``, on any Task.

:class:`ValueMPC` ties the generic :class:`gcmpc.mppi.MPPI` to a
:class:`gcmpc.task.Task`: the task's internal model for the scene, its running cost,
its nominal control, and the value as the terminal cost. Two rules of the terminal
value hold for every task:

- V is clipped into ``[0, c_max / (1 - gamma)]``, the range any discounted
  cost-to-go of stage costs in ``[0, c_max]`` lies in: an MLP extrapolates freely to
  states it never saw, and an optimistic value there draws the plan into them;
- a rollout that ends in a fallen state gets the largest value: training episodes end
  at a fall, so V never sees fallen states and must not be trusted there (without
  this rule the Diablo's V learned that falling is cheap and training diverged).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from gcmpc.checks import one_of
from gcmpc.config import RESOLVED_BEFORE_RUN
from gcmpc.mppi import BUDGET_MODES, MPPI, MPPIConfig, MPPIInfo, RolloutBatch
from gcmpc.task import Task, check_goals
from gcmpc.value import NumpyValue

#: the step (s) :meth:`ValueMPC.predict` runs ahead with, so that a few
#: milliseconds of latency are more than zero steps (at the MPC's own step where
#: the time ahead is a whole number of them, a period, it tracked no better and
#: spun once in twelve runs: ``docs/realtime.md``, "The prediction on the MPC's
#: own scene")
PREDICT_DT = 0.001
_FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS


@dataclass(frozen=True)
class ValueMPCConfig:
    """MPPI settings of a value MPC. ``horizon`` is in control knots of
    ``control_period`` (40 knots of 10 ms = 0.4 s).

    The defaults are the Diablo's (``docs/tuning.md``): temperature 10 for its cost
    scale (0.1, the paper's, makes its weights one-hot; the cart-pole example keeps
    0.1: the temperature is a task's choice), and :class:`gcmpc.mppi.MPPIConfig`'s
    noise form and nominal sample (3 interpolated noise knots, the noise-free
    nominal as sample 0), measured across systems.
    """

    horizon: int = 40
    num_samples: int = 30
    model_dt: float = 0.005
    control_period: float = 0.01
    temperature: float = 10.0
    gamma: float = 0.99
    #: the noise covariance's diagonal, one variance per actuator
    sigma: tuple[float, ...] = (1.0,)
    seed: int = 0
    nthread: int | None = None
    #: the rollout pool's threads one to each CPU where it has one for every CPU
    #: (:attr:`gcmpc.mppi.MPPIConfig.pin_threads`)
    pin_threads: bool = MPPIConfig.pin_threads
    #: add the unperturbed nominal as sample 0 (its cost is reported every cycle)
    include_nominal: bool = MPPIConfig.include_nominal
    #: None: the paper's white noise per knot; n: n interpolated noise knots
    noise_knots: int | None = MPPIConfig.noise_knots
    #: noise in mirrored pairs, eps and -eps (False: the paper's form;
    #: :attr:`gcmpc.mppi.MPPIConfig.antithetic`)
    antithetic: bool = MPPIConfig.antithetic
    #: the last cycle's lowest-cost sequences sampled again, shifted, in place of
    #: as many noise samples (0: none, the paper's form;
    #: :attr:`gcmpc.mppi.MPPIConfig.elites`)
    elites: int = MPPIConfig.elites
    #: scale of the terminal value (1 = the paper's ``gamma^H V``)
    value_weight: float = 1.0
    #: pessimism towards unfamiliar terminal states: a rollout ending where any
    #: observation feature lies more than this many standard deviations from its
    #: mean over the value's training data gets the largest value instead of V
    #: (0: off, the paper's form; needs a value with ``obs_support``)
    support_z: float = 0.0
    #: how the bound of ``support_z`` acts: 0 (a hard bound), every end state
    #: past it gets the largest value; w > 0 (a soft one), each w standard
    #: deviations past it divide the rollout's MPPI weight by e, at most the
    #: largest value, so that the rollouts outside still compete, ranked by how
    #: far out they end (for few rollouts, where the hard bound leaves a handful)
    support_width: float = 0.0
    #: with an ensemble of values (``ValueMPC(value=[V_1, ..., V_n])``): the
    #: terminal cost is mean + ``ensemble_kappa`` x std over the members, a
    #: penalty on their disagreement (0: their mean)
    ensemble_kappa: float = 1.0
    #: seconds one cycle may take (real-time runs): the cycle runs fewer
    #: rollouts rather than run late (:attr:`gcmpc.mppi.MPPIConfig.time_budget`,
    #: ``budget_mode``); None: all rollouts every cycle, the paper's form and
    #: what lock-step runs need to repeat exactly
    time_budget: float | None = None
    budget_batches: int = MPPIConfig.budget_batches
    #: the fewest rollouts a cycle may yield to where even the first batch is
    #: expected to end past the budget (None: the first batch always;
    #: :attr:`gcmpc.mppi.MPPIConfig.budget_least`)
    budget_least: int | None = MPPIConfig.budget_least
    #: "batches", "sized", "refined" or "filled"
    #: (:attr:`gcmpc.mppi.MPPIConfig.budget_mode`)
    budget_mode: str = MPPIConfig.budget_mode
    #: the share of cycles that may end past ``time_budget``; a margin learned
    #: from the overruns keeps them to it (None: no margin;
    #: :attr:`gcmpc.mppi.MPPIConfig.budget_miss_rate`)
    budget_miss_rate: float | None = MPPIConfig.budget_miss_rate
    #: the horizon (knots) of a real-time run (``gcmpc track --realtime`` or
    #: ``--delay-ms``) where ``horizon`` is not set for it: fewer knots leave the
    #: cycle's time to more rollouts (a run setting of the shipped flat and slope
    #: values: ``docs/realtime.md``); None: ``horizon``, also in real time
    realtime_horizon: int | None = field(
        default=None, metadata={RESOLVED_BEFORE_RUN: True}
    )

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(
                f"controller.horizon must be >= 1 step, got {self.horizon}"
            )
        if self.realtime_horizon is not None and self.realtime_horizon < 1:
            raise ValueError(
                f"controller.realtime_horizon must be >= 1 step, or left out (the "
                f"horizon in real time too), got {self.realtime_horizon}"
            )
        if self.num_samples < 2:
            raise ValueError(
                f"controller.num_samples must be >= 2, got {self.num_samples}"
            )
        if len(self.sigma) < 1 or any(not s > 0 for s in self.sigma):
            raise ValueError(
                f"controller.sigma must be positive variances, got {self.sigma}"
            )
        if self.value_weight < 0:
            raise ValueError("controller.value_weight must be >= 0")
        if not self.ensemble_kappa >= 0:
            raise ValueError(
                f"controller.ensemble_kappa must be >= 0, got {self.ensemble_kappa}"
            )
        if not self.support_z >= 0:
            raise ValueError(
                f"controller.support_z must be >= 0 (0: off), got {self.support_z}"
            )
        if not self.support_width >= 0:
            raise ValueError(
                f"controller.support_width must be >= 0 (0: a hard bound), got "
                f"{self.support_width}"
            )
        if self.support_width > 0 and not self.support_z > 0:
            raise ValueError(
                "controller.support_width softens the bound of support_z, which "
                "is off (0): set support_z > 0 too, or support_width = 0"
            )
        if self.time_budget is not None and not self.time_budget > 0:
            raise ValueError(
                f"controller.time_budget must be a positive number of seconds, or "
                f"left out (no budget), got {self.time_budget}"
            )
        if self.budget_batches < 1:
            raise ValueError(
                f"controller.budget_batches must be >= 1, got {self.budget_batches}"
            )
        one_of("controller.budget_mode", self.budget_mode, BUDGET_MODES)
        # the MPPI fields (temperature, gamma, seed, threads, steps) as MPPI checks
        # them, here rather than when a run first builds its MPPI
        self.mppi_config().validate()

    @property
    def horizon_s(self) -> float:
        return self.horizon * self.control_period

    def mppi_config(self) -> MPPIConfig:
        """The MPPI settings these stand for."""
        return MPPIConfig(
            num_samples=self.num_samples,
            horizon=self.horizon,
            control_period=self.control_period,
            model_dt=self.model_dt,
            noise_sigma=tuple(self.sigma),
            temperature=self.temperature,
            gamma=self.gamma,
            seed=self.seed,
            nthread=self.nthread,
            pin_threads=self.pin_threads,
            include_nominal=self.include_nominal,
            noise_knots=self.noise_knots,
            antithetic=self.antithetic,
            elites=self.elites,
            time_budget=self.time_budget,
            budget_batches=self.budget_batches,
            budget_least=self.budget_least,
            budget_mode=self.budget_mode,
            budget_miss_rate=self.budget_miss_rate,
        )


def inert_settings(a: dict[str, Any], b: dict[str, Any]) -> frozenset[str]:
    """The settings of two value MPC configs (as dicts, e.g. ``asdict``) whose
    values do not change what the MPC computes: the rollout threads (the rollouts
    are the same bit for bit on any count, pinned or not) and, where neither has a
    time budget, the budget's form. A resumed training run and an ensemble's
    members may differ in these."""
    out = {"nthread", "pin_threads"}
    if a.get("time_budget") is None and b.get("time_budget") is None:
        out |= {"budget_mode", "budget_batches", "budget_least", "budget_miss_rate"}
    return frozenset(out)


def _evaluate(value, obs: np.ndarray, goal: np.ndarray, out: np.ndarray) -> None:
    """``value(obs, goal)`` into ``out`` (a NumPy value writes there itself)."""
    if isinstance(value, NumpyValue):
        value(obs, goal, out=out)
    else:
        out[...] = np.asarray(value(obs, goal), dtype=float)


class ValueMPC:
    """MPPI on a task's internal model with an optional terminal value.

    Args:
        task: the task (model, cost, observation, fallen test, nominal control).
        config: MPPI settings.
        scene: the scene the internal model is built for (the Diablo's terrain).
        value: optional terminal value ``value(obs (K, obs_dim), goal) -> (K,)``,
            ``goal`` (goal_dim,) or (K, goal_dim); a
            :class:`gcmpc.value.NumpyValue` writes into a buffer of this MPC's. A
            list or tuple of them is an ensemble: V = mean + ``ensemble_kappa`` x
            std over the members.
        support: the value's training observations as ``{"mean", "std"}`` per
            feature (a checkpoint's ``obs_support`` metadata), for
            ``config.support_z``.
    """

    def __init__(
        self,
        task: Task,
        config: ValueMPCConfig | None = None,
        *,
        scene: Any = None,
        value=None,
        support: dict | None = None,
    ) -> None:
        cfg = config or ValueMPCConfig()
        self.task = task
        self.config = cfg
        self.scene = scene
        model = task.mpc_model(scene, timestep=cfg.model_dt)
        self._predictor = None  # predict()'s data and output, made on first use
        if len(cfg.sigma) not in (1, model.nu):
            raise ValueError(
                f"controller.sigma has {len(cfg.sigma)} variances; the task "
                f"{task.name!r} has {model.nu} actuators"
            )
        self.value = value
        if isinstance(value, (list, tuple)):
            if not value:
                raise ValueError("an ensemble of values needs at least one member")
            self._members = tuple(value)
        else:
            self._members = () if value is None else (value,)
        self.goal_dim = task.goal_space.dim
        self._nominal = np.asarray(task.nominal_control(model), dtype=float)
        K = cfg.num_samples
        self._obs = np.empty((K, task.obs_dim))
        self._goal_rows = np.empty((K, self.goal_dim))  # per-rollout goals for V
        self._value_out = np.empty(K)
        # an ensemble's member values and their spread, per rollout
        n = len(self._members)
        self._member_out = np.empty((n, K)) if n > 1 else None
        self._spread = np.empty(K) if n > 1 else None
        self._support = None
        if value is not None and cfg.support_z > 0:
            if not support:
                raise ValueError(
                    f"controller.support_z = {cfg.support_z:g} needs the value's "
                    "training support, and none was given: pass support= the "
                    "checkpoint's obs_support (TrainedValue.support; a checkpoint "
                    "written by gcmpc train has it), or set support_z = 0"
                )
            mean = np.asarray(support["mean"], dtype=float)
            std = np.asarray(support["std"], dtype=float)
            if mean.shape != (task.obs_dim,) or std.shape != (task.obs_dim,):
                raise ValueError(
                    f"the value's obs_support has {mean.size} features, the task's "
                    f"observation {task.obs_dim}"
                )
            # a feature constant in training (std 0) may not move at all
            self._support = (mean, 1.0 / np.maximum(std, 1e-9), cfg.support_z)
            self._z = np.empty((K, task.obs_dim))
            self._excess = np.empty(K)
        #: the largest discounted cost-to-go: c_max / (1 - gamma)
        self.value_max = task.max_stage_cost / max(1.0 - cfg.gamma, 1e-3)
        self.mppi = MPPI(
            model,
            task.running_cost,
            config=cfg.mppi_config(),
            terminal_cost=self._terminal if value is not None else None,
        )
        #: the soft support bound's V per std past it (None: the hard bound):
        #: T / w in the trajectory cost S, which takes V discounted by gamma^H and
        #: scaled by value_weight, so that each w stds divide exp(-S / T) by e
        self._per_std = None
        if self._support is not None and cfg.support_width > 0:
            self._per_std = cfg.temperature / (
                cfg.support_width
                * self.mppi.terminal_discount
                * max(cfg.value_weight, 1e-12)
            )
        # MPPI rolls out its own copy: that is the model the scene refresh poses
        self.model = self.mppi.model
        self._refresh = task.scene_refresh(self.model, scene)
        self._posed = False  # whether prepare() has posed the scene yet
        self._ready = False  # whether ready() has prepared the next act()
        self.reset()

    @property
    def horizon(self) -> int:
        return self.config.horizon

    def _terminal(self, batch: RolloutBatch) -> np.ndarray:
        """``V(o_H, g_H)`` clipped into ``[0, value_max]``; ``value_max`` where the
        rollout ends fallen."""
        sd = batch.sensordata[:, -1]
        o = self.task.observation(sd, out=self._obs[: sd.shape[0]])
        goal = self.task.value_goals(
            sd, o, batch.goals[-1], self.scene, self._goal_rows[: sd.shape[0]]
        )
        k = sd.shape[0]
        v = self._value_out[:k]
        if self._member_out is None:
            _evaluate(self._members[0], o, goal, v)
        else:  # an ensemble: mean + kappa std over its few members
            vals = self._member_out[:, :k]
            for member, row in zip(self._members, vals, strict=True):
                _evaluate(member, o, goal, row)
            np.mean(vals, axis=0, out=v)
            if self.config.ensemble_kappa > 0:
                spread = self._spread[:k]
                np.std(vals, axis=0, out=spread)
                spread *= self.config.ensemble_kappa
                v += spread
        # an undefined V: the worst; an infinite one the bound on its side
        np.copyto(v, self.value_max, where=np.isnan(v))
        np.minimum(v, self.value_max, out=v)
        np.maximum(v, 0.0, out=v)
        v[self.task.fallen(sd)] = self.value_max
        if self._support is not None:  # unfamiliar end states: the worst
            self._guard(o, v)
        if self.config.value_weight != 1.0:
            v *= self.config.value_weight
        return v

    def _guard(self, o: np.ndarray, v: np.ndarray) -> None:
        """Pessimism towards the end states ``o`` outside the value's training
        support, in place on ``v`` (``support_z``, ``support_width``)."""
        mean, inv_std, zmax = self._support
        k = o.shape[0]
        z = self._z[:k]
        np.subtract(o, mean, out=z)
        z *= inv_std
        np.abs(z, out=z)
        excess = self._excess[:k]
        np.max(z, axis=1, out=excess)
        excess -= zmax
        if self._per_std is None:  # the hard bound
            v[excess > 0] = self.value_max
            return
        np.maximum(excess, 0.0, out=excess)
        excess *= self._per_std
        v += excess
        np.minimum(v, self.value_max, out=v)

    def reset(self, *, seed: int | None = None) -> None:
        """Nominal back to the task's nominal control; optionally reseed.

        The warm start repeats the last knot (no ``u_nominal``): appending the
        nominal control every cycle biases the plan towards it (measured on the
        Diablo: a steady 0.3 m/s lag behind a 0.95 m/s goal).
        """
        self.mppi.reset(np.tile(self._nominal, (self.config.horizon, 1)), seed=seed)
        self._ready = False

    def act(
        self, state: np.ndarray, goals: np.ndarray, *, started: float | None = None
    ) -> tuple[np.ndarray, MPPIInfo]:
        """One control cycle from ``state`` (the internal model's full physics state)
        towards ``goals`` (H + 1, goal_dim). Returns the command (nu,) and MPPI's
        diagnostics with ``info.compute_ms`` added. ``started``: when the control
        cycle began (``time.perf_counter()``), from which a ``time_budget``
        counts (None: from this call)."""
        goals = check_goals(goals, self.goal_dim)
        if started is None:
            started = time.perf_counter()
        if self._ready:  # the scene posed already, in the last cycle's slack
            self._ready = False
        else:
            self.prepare(state)
        u, info = self.mppi.step(state, goals, started=started)
        info.compute_ms = info.compute_time * 1e3
        return u, info

    def warm_up(self, state: np.ndarray, goals: np.ndarray, *, cycles: int) -> None:
        """Run ``cycles`` control cycles and a prediction from ``state`` towards
        ``goals``, then forget them (:meth:`gcmpc.mppi.MPPI.trial`): the first
        cycles of a process pay for what is made on first use (the predictor's
        data, buffers, the rollout pool's first calls) and are late in real time,
        at the start of the run, where a late command costs the most. The MPC's
        plan, generator and elites are as before; the rollouts' measured speed,
        which a time budget sizes the cycles by, stays. A real-time run calls it
        before its clock starts (``SimConfig.warmup_cycles``)."""
        with self.mppi.trial():
            u = self._nominal
            for _ in range(max(0, int(cycles))):
                u, _ = self.act(state, goals)
            self.predict(state, u, self.config.control_period)

    def predict(
        self, state: np.ndarray, u: np.ndarray, duration_s: float
    ) -> np.ndarray:
        """The state ``duration_s`` after ``state`` under the command ``u``, by this
        MPC's own model at the fine step ``PREDICT_DT``: what real-time runs plan
        from when the command will arrive late (``SimConfig.latency``). The
        scene is the model's as the last cycle refreshed it (:meth:`prepare`),
        from that cycle's start state, a period or less from ``state``: a second
        refresh from ``state`` cost as much as the MPC's own and moved the
        prediction by micrometres (``docs/realtime.md``, "The prediction on the
        MPC's own scene"). Returns a buffer of this MPC's (overwritten by the next
        call)."""
        if self._predictor is None:
            self._predictor = (
                mujoco.MjData(self.model),
                np.empty(mujoco.mj_stateSize(self.model, _FULLPHYSICS)),
            )
        data, out = self._predictor
        if self._refresh is not None and not self._posed:
            self.prepare(state)  # no cycle yet: the scene from this state
        model = self.model
        mujoco.mj_setState(model, data, state, _FULLPHYSICS)
        data.ctrl[:] = u
        # the rollouts' model at the fine step: no rollout runs meanwhile
        model_dt = model.opt.timestep
        model.opt.timestep = PREDICT_DT
        try:
            mujoco.mj_step(model, data, nstep=max(1, round(duration_s / PREDICT_DT)))
        finally:
            model.opt.timestep = model_dt
        mujoco.mj_getState(model, data, out, _FULLPHYSICS)
        return out

    def ready(self, state: np.ndarray) -> None:
        """Prepare the next :meth:`act` from about ``state`` (the state a period
        before its plan's start) where a real-time cycle has time left after its
        command (``SimConfig.early_scene``): the scene refresh, which that call
        then skips."""
        self.prepare(state)
        self._ready = True

    def prepare(self, state: np.ndarray) -> None:
        """Refresh the model's local scene for a cycle from ``state``
        (:meth:`gcmpc.task.Task.scene_refresh`); :meth:`act` does it itself."""
        if self._refresh is not None:
            self._refresh(state)
            self._posed = True

    def close(self) -> None:
        self.mppi.close()

    def __enter__(self) -> ValueMPC:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
