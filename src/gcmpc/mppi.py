"""Model predictive path integral control (MPPI) over any MuJoCo model.

Each control cycle samples ``K`` control sequences around a nominal sequence ``U``,
rolls them all out from the current state with MuJoCo's batched, multi-threaded
:class:`mujoco.rollout.Rollout`, scores them with a vectorised running cost plus an
optional terminal cost, and moves ``U`` to the softmax-weighted average::

    S_k = sum_{t=0}^{H-1} gamma^t c(x_t, u_t, g_t) + gamma^H * terminal(x_H, g_H)
    w_k = softmax(-S / beta)_k
    U  <- sum_k w_k (U + eps_k)

Names used throughout (the paper's):

- ``K``: number of sampled sequences (rollouts), ``H``: horizon in control knots,
- ``nu``: number of actuators, ``nstate``: size of the full physics state
  (``mj_stateSize(model, mjSTATE_FULLPHYSICS)``),
- ``Sigma``: covariance of the control noise, ``beta``: temperature,
  ``gamma``: discount.

One control knot lasts ``control_period`` seconds and is held constant over
``hold = control_period / model_dt`` physics steps of the internal model. The
controller knows nothing about robots or neural networks: a task supplies the costs,
which read a :class:`RolloutBatch`.

Timing of the recorded data (checked in ``tests/test_mppi.py``): after physics step
``j`` (0-based) ``Rollout.rollout`` records the state *after* the step and the
sensordata computed inside the step's ``mj_forward``, i.e. the sensors of the state
*before* it. The controller rolls out ``H * hold + 1`` steps so that the sensors of
every knot state ``x_0 .. x_H`` are available; the knot states themselves are
``x_0`` (the given state) and the recorded states after steps ``t * hold - 1``.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from gcmpc.checks import is_positive, one_of
from gcmpc.machine import mujoco_timers, rollout_pool

#: Noise covariance of the paper's Diablo MPPI (wheel speeds, then leg commands).
DIABLO_SIGMA: tuple[float, ...] = (16.0, 16.0, 1e-5, 1e-5, 1e-5, 1e-5)
#: Temperature beta of the paper.
DEFAULT_TEMPERATURE: float = 0.1
#: Discount gamma of the paper.
DEFAULT_GAMMA: float = 0.99

_FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS
_CTRL = int(mujoco.mjtState.mjSTATE_CTRL)
_HOLD_RTOL = 1e-9
#: how a time budget cuts a cycle (:attr:`MPPIConfig.budget_mode`)
BUDGET_MODES = ("batches", "sized", "refined", "filled")
#: rollout calls whose slowest rollout per thread sizes a "sized" budget's cycles
SIZED_WINDOW = 10
#: "refined": the share of the time left that the first of a cycle's two rollout
#: calls is sized to fill (judged by the recent calls); the second fills the rest
#: at the speed the first measured
REFINE_FIRST_SHARE = 0.5
#: "filled": the share of the rounds of rollouts still fitting the time left that
#: each of a cycle's rollout calls runs (the first judged by the recent calls'
#: slowest speed, each later one by the call before it), down to single rounds
FILL_SHARE = 0.5
#: with a ``budget_miss_rate``: how far one overrun moves the budget's margin, as
#: a share of the budget (a cycle on time moves it back by this times the rate)
MARGIN_STEP = 0.05
#: whether an overrun of a cycle that ran only the budget's first batch widens the
#: margin (False: it does not, the margin could not have cut that cycle; True:
#: every overrun does, as before; ``docs/realtime.md``)
MARGIN_FLOOR_OVERRUNS = False

# Components of mjSTATE_FULLPHYSICS in the order mj_getState writes them.
_STATE_PARTS: tuple[tuple[str, mujoco.mjtState], ...] = (
    ("time", mujoco.mjtState.mjSTATE_TIME),
    ("qpos", mujoco.mjtState.mjSTATE_QPOS),
    ("qvel", mujoco.mjtState.mjSTATE_QVEL),
    ("act", mujoco.mjtState.mjSTATE_ACT),
    ("history", mujoco.mjtState.mjSTATE_HISTORY),
    ("plugin", mujoco.mjtState.mjSTATE_PLUGIN),
    ("plastic", mujoco.mjtState.mjSTATE_PLASTIC),
)


def state_layout(model: mujoco.MjModel) -> dict[str, slice]:
    """Where each part of the full physics state lies in a state vector.

    Args:
        model: the model whose ``mjSTATE_FULLPHYSICS`` vector is described.

    Returns:
        ``{"time": slice, "qpos": slice, "qvel": slice, "act": slice, ...}``; index a
        ``(..., nstate)`` array with them, e.g. ``batch.states[..., lay["qpos"]]``.
    """
    out: dict[str, slice] = {}
    start = 0
    covered = 0
    for name, bit in _STATE_PARTS:
        n = mujoco.mj_stateSize(model, bit)
        out[name] = slice(start, start + n)
        start += n
        covered |= int(bit)
    if covered != int(_FULLPHYSICS):
        raise RuntimeError(
            "this MuJoCo version's mjSTATE_FULLPHYSICS has parts that state_layout "
            "does not know; update gcmpc.mppi._STATE_PARTS"
        )
    return out


def sensor_slice(model: mujoco.MjModel, name: str) -> slice:
    """The entries of a named sensor in a ``(..., nsensordata)`` array.

    Args:
        model: the model that defines the sensor.
        name: the sensor's MJCF name.

    Returns:
        ``slice(adr, adr + dim)``.
    """
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
    if sid < 0:
        raise ValueError(
            f"the model has no sensor named {name!r}; it has "
            f"{sorted(sensor_slices(model))}"
        )
    adr = int(model.sensor_adr[sid])
    return slice(adr, adr + int(model.sensor_dim[sid]))


def sensor_slices(model: mujoco.MjModel) -> dict[str, slice]:
    """Every named sensor's entries in ``sensordata``: name -> slice."""
    out = {}
    for i in range(model.nsensor):
        adr, dim = int(model.sensor_adr[i]), int(model.sensor_dim[i])
        out[model.sensor(i).name] = slice(adr, adr + dim)
    return out


def noise_cost(noise: np.ndarray, precision: np.ndarray) -> np.ndarray:
    """MPPI's control cost ``eps^T Sigma^-1 eps`` per sample and knot.

    Args:
        noise: (K, H, nu) perturbations, e.g. ``batch.noise``.
        precision: (nu, nu) ``Sigma^-1``, e.g. :attr:`MPPI.noise_precision`.

    Returns:
        (K, H) quadratic forms.
    """
    return np.einsum("khi,ij,khj->kh", noise, precision, noise, optimize=True)


def default_chunk_size(num_samples: int, nthread: int) -> int:
    """Rollouts per thread-pool task where ``MPPIConfig.chunk_size`` is None: a
    few tasks per thread (8), so that a thread held up by dearer rollouts or by
    the machine leaves the rest to the others (``docs/realtime.md``, "The tail of
    the cycle")."""
    return max(1, num_samples // (8 * max(1, nthread)))


def budget_batch_ends(num_samples: int, budget_batches: int) -> list[int]:
    """The end rows of the batches a time budget splits the K rollouts into
    (:attr:`MPPIConfig.budget_batches`, as evenly as K allows); the first is the
    least a budgeted cycle runs."""
    n_b = min(int(budget_batches), num_samples)
    return sorted({round(num_samples * (b + 1) / n_b) for b in range(n_b)} - {0})


@dataclass(slots=True)
class RolloutBatch:
    """The rollouts of one cycle, as the costs see them.

    The controller owns these arrays and overwrites them every cycle: copy what you
    want to keep.

    Attributes:
        states: (K, H + 1, nstate) knot states x_0..x_H (full physics state, see
            :func:`state_layout`).
        sensordata: (K, H + 1, nsensordata) sensors of x_0..x_H (a strided view).
        controls: (K, H, nu) applied (clipped) controls u_0..u_{H-1}.
        noise: (K, H, nu) sampled perturbations after clipping, ``u - U``.
        nominal: (H, nu) the nominal sequence U before this cycle's update.
        goals: (H + 1, goal_dim) goals g_0..g_H.
    """

    states: np.ndarray
    sensordata: np.ndarray
    controls: np.ndarray
    noise: np.ndarray
    nominal: np.ndarray
    goals: np.ndarray


#: ``running_cost(batch) -> (K, H)``.
RunningCost = Callable[[RolloutBatch], np.ndarray]
#: ``terminal_cost(batch) -> (K,)``; reads ``batch.states[:, -1]``,
#: ``batch.sensordata[:, -1]``, ``batch.goals[-1]``.
TerminalCost = Callable[[RolloutBatch], np.ndarray]


@dataclass
class MPPIConfig:
    """MPPI settings. Defaults: the paper's short-horizon (SH) Diablo controller.

    Attributes:
        num_samples: K, sampled sequences per cycle, >= 1.
        horizon: H, control knots per sequence, >= 1.
        control_period: seconds per knot (the control cycle), > 0.
        model_dt: timestep of the internal model in seconds; None keeps the
            model's ``opt.timestep``. ``control_period / model_dt`` must be a whole
            number (within 1e-9 relative).
        noise_sigma: Sigma, the noise *covariance*: a scalar (isotropic), nu
            variances (diagonal) or an nu x nu symmetric positive-definite matrix.
        temperature: beta > 0 of the softmax weights.
        gamma: discount in (0, 1].
        seed: seed of the controller's own numpy Generator.
        nthread: worker threads of the rollout pool; None means ``os.cpu_count()``,
            0 runs the rollouts on the calling thread.
        pin_threads: True: where the pool has a thread for every CPU the process
            may run on, each thread is pinned to one of them
            (:func:`gcmpc.machine.rollout_pool`; elsewhere, as for episodes side
            by side on one thread each, the OS places them); the rollouts are
            the same either way. Measured in real-time runs on a 2-core machine
            (``docs/realtime.md``, "The pool's threads, one to each core"): more
            rollouts a cycle, fewer late commands. False: the OS places them.
        chunk_size: rollouts per thread-pool task; None means
            ``max(1, K // (8 * nthread))``: many small tasks per thread, so that
            rollouts that cost more, or a thread the OS delays, do not hold the
            whole cycle up (K = 30 on 2 threads: 1; measured in
            ``docs/realtime.md``: p99 13.3 ms against 16.5 ms with 4).
        u_min, u_max: control bounds (nu each); None takes
            ``model.actuator_ctrlrange`` where ``actuator_ctrllimited``, else
            unbounded.
        u_nominal: the control that :meth:`MPPI.reset` fills U with and that the
            warm start appends at the end of the shifted sequence; None means: reset
            to zeros (clipped into the bounds) and repeat the last knot when
            shifting.
        include_nominal: make sample 0 the nominal U itself (zero noise), so that
            :attr:`MPPIInfo.nominal_cost` is reported and the nominal is never lost.
        noise_knots: None (the paper's form): independent noise at every knot.
            An integer n >= 2: noise drawn at min(n, H) knots spread evenly over
            the horizon and linearly interpolated between them, i.e. temporally
            correlated perturbations (Sigma is the variance at the knots; between
            them it is lower, down to Sigma / 2 halfway); with n >= H that is noise
            at every knot again.
        time_budget: None (the paper's form): all K rollouts every cycle. A number
            of seconds: the cycle's budget for real-time runs, which runs fewer
            rollouts rather than end past it (``budget_mode``); the update uses
            the rollouts done, at least the first batch (``K / budget_batches``,
            which holds the nominal sample). A cycle's result then depends on the
            machine's speed: leave it None for lock-step runs that must repeat
            exactly.
        budget_batches: batches of the K rollouts under a ``time_budget``
            (>= 1; K is split as evenly as it goes); the first is the least a
            cycle runs, unless ``budget_least`` lets it yield.
        budget_least: None: the first batch is a hard floor, run even where it
            is expected to end past the budget. n >= 1: where a cycle sized by
            the recent calls' speed ("sized", "refined", "filled") expects even
            the first batch to end past the budget itself (at the median speed
            of the last :data:`SIZED_WINDOW` calls, not the slowest the sizing
            takes, and with no learned margin), it runs as many rollouts as are
            expected to fit instead, at least n (sample 0, the nominal, always
            among them): in a slow stretch of the machine the floor yields to
            the deadline rather than make every command late; at the machine's
            usual speed nothing changes. "batches" sizes nothing before its
            first batch, which it always runs.
        budget_mode: how a ``time_budget`` cuts a cycle. "sized" (the default;
            best on the slope, ``docs/realtime.md``): one rollout call per
            cycle, of as many rollouts as the time left is expected to allow,
            judged by the slowest rollout per thread of the last
            :data:`SIZED_WINDOW` calls and the previous cycle's cost
            evaluation; at least the first batch, at most K, a whole number per
            thread where it can; before anything is
            measured, as "batches" (so a budget never reached changes nothing).
            "refined": as "sized", in two calls: the first sized to fill
            :data:`REFINE_FIRST_SHARE` of the time left, the second to fill the
            rest at the speed per rollout the first call measured in this
            cycle, whose states set how dear its rollouts are (the rollouts of
            a cycle are the same whatever the calls, so a budget never reached
            still changes nothing); measured: a rollout or so more a cycle than
            "sized", no better tracking.
            "filled": the budget filled in calls of shrinking size: each runs
            :data:`FILL_SHARE` of the rounds of rollouts that still fit (the
            first judged as "sized" does, each later one by the speed the call
            before it measured), the last ones a single round each, until no
            round fits; a late cycle then overruns by at most the tail of its
            last small call, not of the whole cycle's rollouts; measured on a
            slow, shared machine where cycles ran near the first batch: the same
            tracking and late commands as "sized"; on a faster day 6-7 more
            rollouts a cycle and half the late commands, closer tracking on flat
            ground and none on the slope (``docs/realtime.md``); a robot's value
            can choose it as a run setting.
            "batches": the batches in turn, and no further batch starts once it
            would end past the budget (judged by the slowest batch of this cycle
            and the previous cycle's cost evaluation).
        antithetic: False (the paper's form): every sample's noise drawn on its
            own. True: the noise comes in mirrored pairs, eps and -eps (the rows
            after the nominal sample, in order; an odd one out is drawn on its
            own), a variance reduction of the weighted mean for few samples.
        elites: 0 (the paper's form): every sample is fresh noise around U. n >= 1:
            the n lowest-cost sequences of the last cycle, shifted one knot as U
            is (the last knot repeated, or ``u_nominal``), are sampled again in
            place of n noise samples (the rows after the nominal sample, so that
            a time budget's first batch holds them); before the first cycle and
            after :meth:`MPPI.reset` there are none. Must leave at least one
            fresh sample: n < K (less the nominal).
        budget_miss_rate: None: a cycle is sized to end at ``time_budget`` as
            judged from the cycles before it, and ends past it when its rollouts
            take longer than theirs. A share in (0, 1): the cycles are sized to
            end a margin before the budget, a margin learned from the cycles'
            own overruns so that about this share of them end past it (a quantile
            tracker: an overrun widens the margin by ``MARGIN_STEP`` of the
            budget, a cycle on time narrows it by that times the rate; it stays
            within [0, budget]; the overrun of a cycle that ran only the first
            batch, which no margin could have cut, leaves it as it is).
            Measured in real-time runs: r = 0.005 before an 8 ms budget kept
            the late commands of a 10 ms cycle under 1 % (``docs/realtime.md``).

    The defaults of the warm start (repeat the last knot), the nominal sample (on)
    and the noise form (3 interpolated knots) are what measured best across the
    pendulum swing-up, the Diablo and the cart-pole of
    ``examples/goal_conditioned_value.py`` (``benchmarks/mppi_defaults.py``, table
    in ``docs/tuning.md``): the nominal sample helps on all three; interpolated
    noise is what keeps the Diablo standing and helps the pendulum, while the
    cart-pole does better with white noise (``noise_knots=None``, which its example
    sets); the paper's forms stay selectable.
    """

    num_samples: int = 30
    horizon: int = 40
    control_period: float = 0.01
    model_dt: float | None = None
    noise_sigma: float | tuple[float, ...] | tuple[tuple[float, ...], ...] = (
        DIABLO_SIGMA
    )
    temperature: float = DEFAULT_TEMPERATURE
    gamma: float = DEFAULT_GAMMA
    seed: int = 0
    nthread: int | None = None
    pin_threads: bool = True
    chunk_size: int | None = None
    u_min: tuple[float, ...] | None = None
    u_max: tuple[float, ...] | None = None
    u_nominal: tuple[float, ...] | None = None
    include_nominal: bool = True
    noise_knots: int | None = 3
    time_budget: float | None = None
    budget_batches: int = 3
    budget_least: int | None = None
    budget_mode: Literal["batches", "sized", "refined", "filled"] = "sized"
    budget_miss_rate: float | None = None
    antithetic: bool = False
    elites: int = 0

    def validate(self) -> None:
        """Check the fields that do not depend on the model; ValueError if bad."""
        for name in ("num_samples", "horizon"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(
                    f"MPPIConfig.{name} must be an integer >= 1, got {v!r}; "
                    f"set it to a positive count"
                )
        if not is_positive(self.control_period):
            raise ValueError(
                f"MPPIConfig.control_period must be a positive number of seconds, "
                f"got {self.control_period!r}"
            )
        if self.model_dt is not None and not is_positive(self.model_dt):
            raise ValueError(
                f"MPPIConfig.model_dt must be a positive number of seconds or None "
                f"(use the model's timestep), got {self.model_dt!r}"
            )
        if not is_positive(self.temperature):
            raise ValueError(
                f"MPPIConfig.temperature (beta) must be > 0, got "
                f"{self.temperature!r}; use a small positive value such as 0.1"
            )
        g = self.gamma
        if not (isinstance(g, (int, float)) and math.isfinite(g) and 0.0 < g <= 1.0):
            raise ValueError(
                f"MPPIConfig.gamma must lie in (0, 1], got {g!r}; use e.g. 0.99"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ValueError(
                f"MPPIConfig.seed must be an integer, got {self.seed!r}; pass an "
                f"explicit seed"
            )
        if self.nthread is not None and (
            isinstance(self.nthread, bool)
            or not isinstance(self.nthread, (int, np.integer))
            or self.nthread < 0
        ):
            raise ValueError(
                f"MPPIConfig.nthread must be an integer >= 0 or None "
                f"(os.cpu_count()), got {self.nthread!r}"
            )
        if not isinstance(self.pin_threads, bool):
            raise ValueError(
                f"MPPIConfig.pin_threads must be true or false, got "
                f"{self.pin_threads!r}"
            )
        if self.chunk_size is not None and (
            isinstance(self.chunk_size, bool)
            or not isinstance(self.chunk_size, (int, np.integer))
            or self.chunk_size < 1
        ):
            raise ValueError(
                f"MPPIConfig.chunk_size must be an integer >= 1 or None (a few "
                f"tasks per thread), got {self.chunk_size!r}"
            )
        if self.time_budget is not None and not is_positive(self.time_budget):
            raise ValueError(
                f"MPPIConfig.time_budget must be a positive number of seconds or "
                f"None (no budget), got {self.time_budget!r}"
            )
        bb = self.budget_batches
        if isinstance(bb, bool) or not isinstance(bb, (int, np.integer)) or bb < 1:
            raise ValueError(
                f"MPPIConfig.budget_batches must be an integer >= 1, got {bb!r}"
            )
        one_of("MPPIConfig.budget_mode", self.budget_mode, BUDGET_MODES)
        least = self.budget_least
        if least is not None and (
            isinstance(least, bool)
            or not isinstance(least, (int, np.integer))
            or least < 1
        ):
            raise ValueError(
                f"MPPIConfig.budget_least must be an integer >= 1 (the fewest "
                f"rollouts a cycle may yield to), or None (the first batch always), "
                f"got {least!r}"
            )
        r = self.budget_miss_rate
        if r is not None and not (is_positive(r) and r < 1):
            raise ValueError(
                f"MPPIConfig.budget_miss_rate must be a share in (0, 1), e.g. 0.005, "
                f"or None (no margin), got {r!r}"
            )
        n_e, fresh = self.elites, self.num_samples - int(bool(self.include_nominal))
        if (
            isinstance(n_e, bool)
            or not isinstance(n_e, (int, np.integer))
            or n_e < 0
            or (n_e > 0 and n_e >= fresh)
        ):
            raise ValueError(
                f"MPPIConfig.elites must be 0 or an integer below {fresh} (at least "
                f"one fresh sample of the {self.num_samples}), got {n_e!r}"
            )
        nk = self.noise_knots
        if nk is not None and (
            isinstance(nk, bool) or not isinstance(nk, (int, np.integer)) or nk < 2
        ):
            raise ValueError(
                f"MPPIConfig.noise_knots must be None or an integer >= 2, got {nk!r}"
            )
        sigma = np.asarray(self.noise_sigma, dtype=float)
        if sigma.ndim > 2 or (sigma.ndim == 2 and sigma.shape[0] != sigma.shape[1]):
            raise ValueError(
                f"MPPIConfig.noise_sigma must be a scalar, a vector of nu variances "
                f"or a square nu x nu covariance matrix, got shape {sigma.shape}"
            )


@dataclass
class MPPIInfo:
    """Diagnostics of one MPPI cycle.

    Attributes:
        cost: the optimised cost estimate, ``sum_k w_k S_k`` (the weighted average
            of the sample costs under the new weights). This is the value target.
        nominal_cost: S of the nominal U *before* the update (sample 0) when
            ``MPPIConfig.include_nominal`` is set, else None. The cost of the
            *updated* nominal would take a second rollout per cycle and is not
            computed; with warm starting, the next cycle's ``nominal_cost`` is the
            cost of the (shifted) updated nominal from the next state.
        sample_costs: (K,) trajectory costs S.
        weights: (K,) softmax weights, summing to one.
        ess: effective sample size ``1 / sum(w^2)``, in [1, K].
        plan: (H, nu) the updated nominal sequence (before the warm-start shift).
        compute_time: seconds spent in :meth:`MPPI.step` (perf_counter).
        rollout_time: of which seconds in ``Rollout.rollout``.
        samples: rollouts the update used: K, or fewer where a
            ``MPPIConfig.time_budget`` stopped the cycle early (``sample_costs``
            and ``weights`` have this many entries).
    """

    cost: float
    nominal_cost: float | None
    sample_costs: np.ndarray
    weights: np.ndarray
    ess: float
    plan: np.ndarray
    compute_time: float
    rollout_time: float
    samples: int = 0


class MPPI:
    """MPPI controller over a MuJoCo model.

    Args:
        model: the internal model (copied; the copy's timestep is set to
            ``config.model_dt`` when given).
        running_cost: ``running_cost(batch) -> (K, H)`` costs c_t.
        config: settings; defaults to ``MPPIConfig()``.
        terminal_cost: optional ``terminal_cost(batch) -> (K,)``, discounted by
            ``gamma^H``.

    Building one turns MuJoCo's per-stage timers off for the process
    (:func:`gcmpc.machine.mujoco_timers`): a clock read about 30 times a step
    that no one here reads, about a tenth of a surrogate step.

    Use::

        with MPPI(model, cost, config=cfg) as mppi:
            u, info = mppi.step(state, goals)
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        running_cost: RunningCost,
        *,
        config: MPPIConfig | None = None,
        terminal_cost: TerminalCost | None = None,
    ) -> None:
        cfg = MPPIConfig() if config is None else config
        cfg.validate()
        self.config = cfg
        self.model = copy.deepcopy(model)
        if cfg.model_dt is not None:
            self.model.opt.timestep = float(cfg.model_dt)
        self.model_dt = float(self.model.opt.timestep)
        self.running_cost = running_cost
        self.terminal_cost = terminal_cost

        K, H, nu = int(cfg.num_samples), int(cfg.horizon), int(self.model.nu)
        if nu < 1:
            raise ValueError("the model has no actuators (nu = 0); MPPI needs nu >= 1")
        self.K, self.H, self.nu = K, H, nu
        self.hold = _knot_hold(cfg.control_period, self.model_dt)
        self.nstep = H * self.hold + 1
        self.nstate = mujoco.mj_stateSize(self.model, _FULLPHYSICS)
        self.nsensordata = int(self.model.nsensordata)
        # Duration of a rollout, less half a step (the divergence test in step).
        self._t_span = (self.nstep - 0.5) * self.model_dt

        self._sigma_scale, self._sigma_diag, cov = _noise_factor(cfg.noise_sigma, nu)
        self.noise_covariance = cov
        self.noise_precision = np.linalg.inv(cov)
        self.u_min, self.u_max = _bounds(self.model, cfg.u_min, cfg.u_max)
        self._bounded = bool(
            np.isfinite(self.u_min).any() or np.isfinite(self.u_max).any()
        )
        self._u_nominal = None
        if cfg.u_nominal is not None:
            self._u_nominal = _control_vector(cfg.u_nominal, nu, "u_nominal")
            self._bound(self._u_nominal)

        self.discount = cfg.gamma ** np.arange(H, dtype=float)
        self.terminal_discount = float(cfg.gamma**H)

        # MuJoCo's stage timers read a clock ~30 times a step for nobody here:
        # off for the process (gcmpc.machine.mujoco_timers(True) brings them back)
        mujoco_timers(False)
        # Thread pool and one MjData per thread, persistent across cycles.
        if cfg.nthread is None:
            nthread = os.cpu_count() or 1
        else:
            nthread = int(cfg.nthread)
        self.nthread = nthread
        #: the CPUs the pool's threads are pinned to (empty: the OS places them)
        self._pool, self.pinned_cpus = rollout_pool(nthread, pin=cfg.pin_threads)
        self._datas = [mujoco.MjData(self.model) for _ in range(max(1, nthread))]
        self._models = [self.model] * K
        self.chunk_size = (
            int(cfg.chunk_size)
            if cfg.chunk_size is not None
            else default_chunk_size(K, nthread)
        )

        # Preallocated buffers, reused every cycle.
        f = np.float64
        self._x0 = np.empty((K, self.nstate), f)
        self._ctrl = np.empty((K, self.nstep, nu), f)
        self._ctrl_knots = self._ctrl[:, : H * self.hold].reshape(K, H, self.hold, nu)
        self._state_out = np.empty((K, self.nstep, self.nstate), f)
        self._sens_out = np.empty((K, self.nstep, self.nsensordata), f)
        self._states = np.empty((K, H + 1, self.nstate), f)
        self._controls = np.empty((K, H, nu), f)
        self._noise = np.empty((K, H, nu), f)
        self._z = np.empty((K, H, nu), f) if self._sigma_diag is None else self._noise
        self._interp = None
        if cfg.noise_knots is not None and H > 1:
            n = min(int(cfg.noise_knots), H)
            self._interp = _interpolation_matrix(H, n)
            self._zk = np.empty((K, n, nu), f)
            self._zk2 = np.empty((K, n, nu), f)
        self._U = np.empty((H, nu), f)
        self._U_prev = np.empty((H, nu), f)
        # the last cycle's best sequences, shifted (``elites``), and how many hold one
        n_e = int(cfg.elites)
        self._e0 = int(bool(cfg.include_nominal))  # their first row in the batch
        # antithetic pairs: rows e0, e0 + 2, ... and their mirrors one row after
        pairs = (K - self._e0) // 2 if cfg.antithetic else 0
        self._pair_a = slice(self._e0, self._e0 + 2 * pairs, 2)
        self._pair_b = slice(self._e0 + 1, self._e0 + 2 * pairs, 2)
        self._elite = np.empty((n_e, H, nu), f)
        self._elite_order = np.empty(n_e, np.intp)
        self._n_elite = 0
        self._S = np.empty(K, f)
        self._w = np.empty(K, f)
        self._no_goals = np.zeros((H + 1, 0), f)
        self.batch = RolloutBatch(
            states=self._states,
            sensordata=self._sens_out[:, :: self.hold],
            controls=self._controls,
            noise=self._noise,
            nominal=self._U_prev,
            goals=self._no_goals,
        )
        # Under a time budget: the batches' end rows (without one, one batch: all
        # K), and, made on first use, the rollout arguments and batch views of the
        # first e rows for each number e of rollouts a cycle can stop at
        n_b = cfg.budget_batches if cfg.time_budget is not None else 1
        self._ends = budget_batch_ends(K, n_b)
        self._first = self._ends[0]  # the rollouts a budgeted cycle runs at least
        #: the fewest a cycle sized by the recent speed may yield to
        #: (``budget_least``; the first batch where that is None)
        self._least = (
            self._first
            if cfg.budget_least is None
            else min(self._first, int(cfg.budget_least))
        )
        self._all_rows = (
            self._models, self._x0, self._ctrl, self._state_out, self._sens_out
        )  # fmt: skip
        self._rows: dict[tuple[int, int], tuple] = {}
        self._partial: dict[int, RolloutBatch] = {}
        # "sized": the slowest seconds per rollout per thread of recent cycles
        self._per_round = deque(maxlen=SIZED_WINDOW)
        self._post_s = 0.0  # the last cycle's cost evaluation and update (s)
        #: with a budget_miss_rate: seconds the cycles are sized to end before the
        #: budget (learned from their overruns)
        self.budget_margin = 0.0
        self.rng = np.random.default_rng(cfg.seed)
        self.reset()

    # ------------------------------------------------------------------ state
    @property
    def U(self) -> np.ndarray:
        """(H, nu) the nominal sequence the next :meth:`step` samples around (copy)."""
        return self._U.copy()

    def reset(self, U: np.ndarray | None = None, *, seed: int | None = None) -> None:
        """Set the nominal sequence and optionally reseed the generator.

        Args:
            U: (H, nu) new nominal sequence (clipped into the bounds), or None to
                fill it with ``u_nominal`` (zeros when that is None, clipped).
            seed: when given, restart the controller's Generator from this seed.
        """
        if U is None:
            fill = self._u_nominal if self._u_nominal is not None else 0.0
            self._U[...] = fill
        else:
            self._U[...] = self._check_sequence(U, "U")
        self._bound(self._U)
        self._n_elite = 0
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    @contextlib.contextmanager
    def trial(self) -> Iterator[None]:
        """Cycles that leave nothing behind but what they measured of the machine.

        Inside, :meth:`step` runs as ever; on exit the nominal sequence, the
        generator's state, the kept elites and a budget's learned margin are
        what they were before, and only the timings a time budget sizes its
        cycles by stay (the recent rollout calls' speed, the last cost
        evaluation's time): how a real-time run warms its controller up before
        its clock starts (:meth:`gcmpc.value_mpc.ValueMPC.warm_up`).
        """
        U = self._U.copy()
        rng = copy.deepcopy(self.rng.bit_generator.state)
        n_elite, elite = self._n_elite, self._elite.copy()
        margin = self.budget_margin
        try:
            yield
        finally:
            self._U[...] = U
            self.rng.bit_generator.state = rng
            self._n_elite = n_elite
            self._elite[...] = elite
            self.budget_margin = margin

    def close(self) -> None:
        """Shut the rollout thread pool down."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def __enter__(self) -> MPPI:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --------------------------------------------------------------- the cycle
    def step(
        self,
        state: np.ndarray,
        goals: np.ndarray | None = None,
        *,
        nominal: np.ndarray | None = None,
        started: float | None = None,
    ) -> tuple[np.ndarray, MPPIInfo]:
        """Run one MPPI cycle from ``state``.

        Args:
            state: (nstate,) current full physics state
                (``mj_getState(m, d, x, mjSTATE_FULLPHYSICS)``).
            goals: (H + 1, goal_dim) goals g_0..g_H, or (goal_dim,) for a goal
                constant over the horizon, or None (goal_dim 0).
            nominal: optional (H, nu) sequence that replaces U before sampling
                (a warm start from elsewhere, e.g. after a plan switch).
            started: when the control cycle began (``time.perf_counter()``
                seconds): a ``time_budget`` counts from then, so that the work
                before this call (state estimate, upper layer) is inside it;
                None: from this call.

        Returns:
            u0: (nu,) the control to apply now.
            info: :class:`MPPIInfo` of this cycle.
        """
        t_start = time.perf_counter()
        K, H = self.K, self.H
        x = np.asarray(state, dtype=np.float64)
        if x.shape != (self.nstate,):
            raise ValueError(
                f"state must be the full physics state of length "
                f"mj_stateSize(model, mjSTATE_FULLPHYSICS) = {self.nstate}, got shape "
                f"{x.shape}; get it with mujoco.mj_getState(m, d, x, "
                f"mujoco.mjtState.mjSTATE_FULLPHYSICS)"
            )
        if not np.isfinite(x).all():
            raise ValueError(
                "state has non-finite entries (NaN or inf); the simulation has "
                "diverged, reset it before calling MPPI.step"
            )
        self.batch.goals = self._check_goals(goals)
        if nominal is not None:
            self._U[...] = self._check_sequence(nominal, "nominal")
            self._bound(self._U)
        if self._pool is None:
            raise RuntimeError("MPPI.step called after close()")

        # Sample eps ~ N(0, Sigma) and the clipped controls u = clip(U + eps).
        U, noise, controls = self._U, self._noise, self._controls
        if self._interp is not None:
            zk = self._zk
            self.rng.standard_normal(out=zk)
            if self.config.antithetic:
                np.negative(zk[self._pair_a], out=zk[self._pair_b])
            if self._sigma_diag is not None:
                zk *= self._sigma_diag
            else:
                np.matmul(zk, self._sigma_scale.T, out=self._zk2)
                zk = self._zk2
            np.matmul(self._interp, zk, out=noise)
        else:
            self.rng.standard_normal(out=self._z)
            if self.config.antithetic:
                np.negative(self._z[self._pair_a], out=self._z[self._pair_b])
            if self._sigma_diag is not None:
                noise *= self._sigma_diag
            else:
                np.matmul(self._z, self._sigma_scale.T, out=noise)
        if self.config.include_nominal:
            noise[0] = 0.0
        np.add(U, noise, out=controls)
        if self._bound(controls):
            np.subtract(controls, U, out=noise)
        n_e = self._n_elite
        if n_e:  # the last cycle's best, shifted, sampled again
            rows = slice(self._e0, self._e0 + n_e)
            controls[rows] = self._elite[:n_e]
            np.subtract(controls[rows], U, out=noise[rows])
        self._U_prev[...] = U

        # Hold each knot for `hold` physics steps; the extra last step only
        # produces the sensors of x_H.
        self._ctrl_knots[...] = controls[:, :, None, :]
        self._ctrl[:, -1] = controls[:, -1]
        self._x0[...] = x

        t_roll = time.perf_counter()
        budget = self.config.time_budget
        if budget is None:
            self._rollout()
        else:
            deadline = (t_start if started is None else started) + budget
            mode = self.config.budget_mode
            if mode == "batches":
                K = self._rollout_within(deadline - self.budget_margin)
            elif mode == "filled":
                K = self._rollout_filled(deadline - self.budget_margin)
            else:
                refine = mode == "refined"
                K = self._rollout_sized(deadline - self.budget_margin, refine=refine)
        t_post = time.perf_counter()
        rollout_time = t_post - t_roll
        S, w, batch = self._S, self._w, self.batch
        if K < self.K:  # a time budget stopped the cycle early: the first K
            batch = self._partial_batch(K)
            batch.goals = self.batch.goals
            S, w, controls = S[:K], w[:K], controls[:K]
        self._states[:K, 0] = x
        self._states[:K, 1:] = self._state_out[:K, self.hold - 1 : -1 : self.hold]

        # Trajectory costs and weights.
        c = self.running_cost(batch)
        if np.shape(c) != (K, H):
            raise ValueError(
                f"running_cost must return shape (K, H) = {(K, H)}, got {np.shape(c)}"
            )
        np.matmul(c, self.discount, out=S)
        if self.terminal_cost is not None:
            v = self.terminal_cost(batch)
            if np.shape(v) != (K,):
                raise ValueError(
                    f"terminal_cost must return shape (K,) = {(K,)}, got {np.shape(v)}"
                )
            S += self.terminal_discount * np.asarray(v, dtype=np.float64)
        # MuJoCo resets a diverging simulation (mjWARN_BADQACC) to the model's
        # defaults, time 0 included, and carries on: such a rollout looks sane but
        # is not. Its clock falls behind; give it an infinite cost.
        lagging = self._state_out[:K, -1, 0] < x[0] + self._t_span
        if lagging.any():
            S[lagging] = np.inf
        finite = np.isfinite(S)
        all_finite = bool(finite.all())
        if all_finite:
            np.subtract(S, S.min(), out=w)
        elif finite.any():  # diverged rollouts (inf or NaN cost) get weight zero
            S_ok = np.where(finite, S, np.inf)
            np.subtract(S_ok, S_ok.min(), out=w)
        if all_finite or finite.any():
            w *= -1.0 / self.config.temperature
            np.exp(w, out=w)
            w /= w.sum()
            cost = float(w[finite] @ S[finite]) if not all_finite else float(w @ S)
            # U <- sum_k w_k (U + eps_k) = sum_k w_k u_k: a convex combination, so
            # it stays inside the bounds up to rounding.
            np.matmul(w, controls.reshape(K, -1), out=U.reshape(-1))
            self._bound(U)
        else:  # every rollout diverged: keep U, report the failure as inf
            w[...] = 1.0 / K
            cost = math.inf
        u0 = U[0].copy()
        plan = U.copy()
        if self._elite.shape[0]:
            self._keep_elites(S, finite, controls)
        self._shift()

        t_end = time.perf_counter()
        self._post_s = t_end - t_post
        rate = self.config.budget_miss_rate
        if budget is not None and rate is not None:
            # the margin's quantile tracker: it settles where a share `rate` of
            # the cycles it could have cut end past the budget. A cycle that ran
            # only its first batch (or fewer, where the floor yields, which the
            # margin does not decide) could not have been cut: its overrun says the
            # machine is slow, which the sizing already learns, not that the
            # margin is short, and widening on it would pin the margin at the
            # budget through a slow stretch (MARGIN_FLOOR_OVERRUNS)
            late = t_end > deadline
            if not late or K > self._first or MARGIN_FLOOR_OVERRUNS:
                moved = self.budget_margin + MARGIN_STEP * budget * (late - rate)
                self.budget_margin = min(budget, max(0.0, moved))
        info = MPPIInfo(
            cost=cost,
            nominal_cost=float(S[0]) if self.config.include_nominal else None,
            sample_costs=S.copy(),
            weights=w.copy(),
            ess=float(1.0 / (w @ w)),
            plan=plan,
            compute_time=t_end - t_start,
            rollout_time=rollout_time,
            samples=K,
        )
        return u0, info

    def physics_only(self, state: np.ndarray) -> float:
        """Bare physics of one cycle, for benchmarks: roll out the last cycle's
        control buffer (``K x (H * hold + 1)`` steps) from ``state`` on the same
        thread pool, with no sampling and no cost. The nominal is not changed, but
        the batch's recorded states and sensors are overwritten.

        Args:
            state: (nstate,) full physics state (not validated).

        Returns:
            Seconds spent in ``Rollout.rollout`` (perf_counter).
        """
        if self._pool is None:
            raise RuntimeError("MPPI.physics_only called after close()")
        self._x0[...] = state
        t0 = time.perf_counter()
        self._rollout()
        return time.perf_counter() - t0

    # ----------------------------------------------------------------- helpers
    def _bound(self, a: np.ndarray) -> bool:
        """Clip controls ``a`` (..., nu) into the actuators' bounds, in place
        (``np.clip``'s numbers for less than its call costs on a cycle's few
        hundred); False, and nothing done, where no actuator is bounded."""
        if not self._bounded:
            return False
        np.minimum(a, self.u_max, out=a)
        np.maximum(a, self.u_min, out=a)
        return True

    def _rollout(self, a: int = 0, e: int | None = None) -> None:
        """Roll rows ``a:e`` of the control buffer (all K by default) out from
        ``_x0`` into the output buffers."""
        if a == 0 and (e is None or e == self.K):
            args = self._all_rows
        else:
            args = self._rows.get((a, e))
            if args is None:  # views of the full buffers, made once
                args = self._rows[(a, e)] = (
                    self._models[a:e],
                    self._x0[a:e],
                    self._ctrl[a:e],
                    self._state_out[a:e],
                    self._sens_out[a:e],
                )
        models, x0, ctrl, state, sens = args
        self._pool.rollout(
            models,
            self._datas,
            x0,
            ctrl,
            control_spec=_CTRL,
            skip_checks=True,
            nstep=self.nstep,
            state=state,
            sensordata=sens,
            chunk_size=self.chunk_size,
        )

    def _partial_batch(self, e: int) -> RolloutBatch:
        """The rollout batch of the first ``e`` rows (views, made once)."""
        b = self._partial.get(e)
        if b is None:
            b = self._partial[e] = RolloutBatch(
                states=self._states[:e],
                sensordata=self._sens_out[:e, :: self.hold],
                controls=self._controls[:e],
                noise=self._noise[:e],
                nominal=self._U_prev,
                goals=self._no_goals,
            )
        return b

    def _rollout_within(self, deadline: float) -> int:
        """Roll the batches out in turn until the next one would end past
        ``deadline`` (perf_counter seconds) less the cost evaluation's time;
        returns the number of rollouts done (all of the first batch at least)."""
        slowest = 0.0
        done = 0
        for e in self._ends:
            t0 = time.perf_counter()
            if done and t0 + slowest + self._post_s > deadline:
                break
            self._rollout(done, e)
            took = time.perf_counter() - t0
            slowest = max(slowest, took)
            self._note_rounds(took, e - done)
            done = e
        return done

    def _yielded(self, deadline: float) -> int | None:
        """With ``budget_least``: the rows a cycle sized to end at ``deadline``
        (the budget less its margin) yields to where the first batch is expected
        to end past the budget itself (no margin), at the recent calls' median
        speed, not their slowest: a slow stretch of the machine, not the odd
        slow call, makes the floor yield. None: the first batch fits (or the
        floor never yields; "batches" never asks, it sizes nothing)."""
        if self._least >= self._first:
            return None
        left = deadline + self.budget_margin - time.perf_counter() - self._post_s
        fit = int(left // float(np.median(self._per_round))) * max(1, self.nthread)
        return None if fit >= self._first else max(self._least, fit)

    def _rollout_sized(self, deadline: float, *, refine: bool = False) -> int:
        """Roll out, in one call, as many rows as ``deadline`` (perf_counter
        seconds) less the cost evaluation's time is expected to allow by the
        recent calls' slowest speed, at least the first batch, or fewer where
        the floor yields (:meth:`_yielded`); before anything is measured, the
        batches in turn. With ``refine`` ("refined"), that call fills
        :data:`REFINE_FIRST_SHARE` of the time left, and a second one the rest at
        the speed the first just measured. Returns the rows done."""
        if not self._per_round:
            return self._rollout_within(deadline)
        threads = max(1, self.nthread)
        share = REFINE_FIRST_SHARE if refine else 1.0
        left = deadline - time.perf_counter() - self._post_s
        rounds = int(share * left // max(self._per_round))
        rows = min(self.K, max(self._first, rounds * threads))
        if rows == self._first:
            rows = self._yielded(deadline) or rows
        t0 = time.perf_counter()
        self._rollout(0, rows)
        t1 = time.perf_counter()
        per_round = self._note_rounds(t1 - t0, rows)
        if refine and rows < self.K:
            more = int((deadline - t1 - self._post_s) // per_round) * threads
            if more > 0:
                end = min(self.K, rows + more)
                self._rollout(rows, end)
                self._note_rounds(time.perf_counter() - t1, end - rows)
                rows = end
        return rows

    def _rollout_filled(self, deadline: float) -> int:
        """Fill the time to ``deadline`` (perf_counter seconds) less the cost
        evaluation's with rollout calls of shrinking size ("filled"; the first
        call's floor yields as :meth:`_yielded` says): each runs
        :data:`FILL_SHARE` of the whole rounds (one rollout per thread) still
        expected to fit, at least one, the first at least the first batch; the
        first is judged by the recent calls' slowest speed, each later one by the
        call before it (a cycle's rollouts cost alike). Before anything is
        measured, the batches in turn. Returns the rows done."""
        if not self._per_round:
            return self._rollout_within(deadline)
        threads = max(1, self.nthread)
        per_round = max(self._per_round)
        done = 0
        while done < self.K:
            t0 = time.perf_counter()
            fit = int((deadline - t0 - self._post_s) // per_round)
            if done and fit < 1:
                break
            rounds = max(1, int(FILL_SHARE * fit)) if done else int(FILL_SHARE * fit)
            floor = self._first
            if not done and fit * threads < floor:
                floor = self._yielded(deadline) or floor
            end = min(self.K, max(floor, done + rounds * threads))
            self._rollout(done, end)
            took = time.perf_counter() - t0
            if done:
                per_round = took / -(-(end - done) // threads)
            else:  # the first call sizes the next cycle's, as "sized" does
                per_round = self._note_rounds(took, end)
            done = end
        return done

    def _rounds(self, rows):
        """The pool's rounds (a rollout per thread each) for ``rows`` rows (an
        int or an int array)."""
        return -(-rows // max(1, self.nthread))

    def step_seconds(self, seconds, rows) -> np.ndarray:
        """Seconds per physics step per thread of rollout calls of ``rows`` rows
        that took ``seconds`` (numbers or arrays alike, e.g. an episode's
        ``rollout_ms / 1e3`` and ``samples``): the speed the cycle met, its
        calls' own overhead included (above what ``benchmarks/step_cost.py``'s
        batch repeated from one state gives). A cycle of several calls counts
        its rows as one call's (their rounds are at least that many)."""
        rows = np.asarray(rows)
        return np.asarray(seconds, dtype=float) / (self._rounds(rows) * self.nstep)

    def _note_rounds(self, seconds: float, rows: int) -> float:
        """The seconds per rollout per thread of a rollout call of ``rows`` rows
        that took ``seconds``; recorded for a "sized", "refined" or "filled"
        budget."""
        per_round = seconds / self._rounds(rows)
        if self.config.budget_mode in ("sized", "refined", "filled"):
            self._per_round.append(per_round)
        return per_round

    def _keep_elites(
        self, S: np.ndarray, finite: np.ndarray, controls: np.ndarray
    ) -> None:
        """Keep the ``elites`` lowest-cost of this cycle's finite-cost sequences
        (rows of ``controls``, costs ``S``), shifted one knot as U is
        (:meth:`_shift`), for the next cycle to sample again."""
        n = min(self._elite.shape[0], int(finite.sum()))
        if n:
            order = self._elite_order[:n]
            order[...] = np.argsort(np.where(finite, S, np.inf), kind="stable")[:n]
            np.take(controls, order, axis=0, out=self._elite[:n])
            self._shift(self._elite[:n])
        self._n_elite = n

    def _shift(self, seq: np.ndarray | None = None) -> None:
        """Warm start: drop the applied knot, append u_nominal or repeat the last;
        of U, or of ``seq`` (..., H, nu) in place."""
        seq = self._U if seq is None else seq
        # numpy buffers overlapping slices; the last knot stays
        seq[..., :-1, :] = seq[..., 1:, :]
        if self._u_nominal is not None:
            seq[..., -1, :] = self._u_nominal

    def _check_sequence(self, U: np.ndarray, name: str) -> np.ndarray:
        arr = np.asarray(U, dtype=np.float64)
        if arr.shape != (self.H, self.nu):
            raise ValueError(
                f"{name} must have shape (H, nu) = {(self.H, self.nu)}, got "
                f"{arr.shape}; the model has nu = {self.nu} actuators"
            )
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} has non-finite entries (NaN or inf)")
        return arr

    def _check_goals(self, goals: np.ndarray | None) -> np.ndarray:
        if goals is None:
            return self._no_goals
        g = np.asarray(goals, dtype=np.float64)
        if g.ndim == 1:
            return np.broadcast_to(g, (self.H + 1, g.shape[0]))
        if g.ndim != 2 or g.shape[0] != self.H + 1:
            raise ValueError(
                f"goals must have shape (H + 1, goal_dim) = ({self.H + 1}, "
                f"goal_dim) or (goal_dim,), got {g.shape}"
            )
        return g


def _interpolation_matrix(H: int, n: int) -> np.ndarray:
    """(H, n) linear interpolation from n knots at evenly spread steps 0..H-1."""
    knots = np.linspace(0.0, H - 1.0, n)
    W = np.zeros((H, n))
    for t in range(H):
        j = min(int(np.searchsorted(knots, t, side="right")) - 1, n - 2)
        a = (t - knots[j]) / (knots[j + 1] - knots[j])
        W[t, j] = 1.0 - a
        W[t, j + 1] = a
    return W


def held_controls(knots: np.ndarray, hold: int) -> np.ndarray:
    """(K, H * hold + 1, nu) physics-step controls of (K, H, nu) knots, as
    :meth:`MPPI.step` fills its control buffer for ``Rollout.rollout``: each knot
    held for ``hold`` steps, and the extra last step (which only produces the
    sensors of x_H) on the last knot's control. For batches outside the control
    cycle (benchmarks); the cycle fills its preallocated buffer in place."""
    knots = np.asarray(knots, dtype=np.float64)
    held = np.repeat(knots, hold, axis=1)
    return np.concatenate([held, knots[:, -1:]], axis=1)


def _knot_hold(control_period: float, model_dt: float) -> int:
    ratio = float(control_period) / float(model_dt)
    hold = round(ratio)
    if hold < 1 or abs(ratio - hold) > _HOLD_RTOL * ratio:
        raise ValueError(
            f"control_period {control_period} s is not a whole multiple of the model "
            f"timestep {model_dt} s (ratio {ratio:.6g}); each knot must be held for "
            f"a whole number of physics steps: choose a model_dt that divides the "
            f"control period (e.g. {control_period / max(1, round(ratio))} s)"
        )
    return hold


def _noise_factor(
    noise_sigma: object, nu: int
) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray]:
    """(Cholesky factor or None, sqrt of diagonal or None, covariance matrix)."""
    sigma = np.asarray(noise_sigma, dtype=float)
    if sigma.ndim == 0:
        sigma = np.full(nu, float(sigma))
    if not np.isfinite(sigma).all():
        raise ValueError("MPPIConfig.noise_sigma has non-finite entries")
    if sigma.ndim == 1:
        if sigma.shape != (nu,):
            raise ValueError(
                f"MPPIConfig.noise_sigma has {sigma.shape[0]} variances but the model "
                f"has nu = {nu} actuators; give one variance per actuator (or an "
                f"nu x nu covariance)"
            )
        if (sigma <= 0).any():
            raise ValueError(
                f"MPPIConfig.noise_sigma variances must be > 0, got {sigma.tolist()}"
            )
        return None, np.sqrt(sigma), np.diag(sigma)
    if sigma.shape != (nu, nu):
        raise ValueError(
            f"MPPIConfig.noise_sigma covariance has shape {sigma.shape} but the model "
            f"has nu = {nu} actuators; give an (nu, nu) = ({nu}, {nu}) matrix"
        )
    if not np.allclose(sigma, sigma.T, rtol=1e-12, atol=0.0):
        raise ValueError("MPPIConfig.noise_sigma covariance must be symmetric")
    try:
        L = np.linalg.cholesky(sigma)
    except np.linalg.LinAlgError:
        raise ValueError(
            "MPPIConfig.noise_sigma covariance must be positive definite"
        ) from None
    return L, None, sigma.copy()


def _control_vector(v: object, nu: int, name: str) -> np.ndarray:
    arr = np.array(v, dtype=float).reshape(-1)
    if arr.shape != (nu,):
        raise ValueError(
            f"MPPIConfig.{name} has {arr.shape[0]} entries but the model has nu = "
            f"{nu} actuators; give one value per actuator"
        )
    if np.isnan(arr).any():
        raise ValueError(f"MPPIConfig.{name} has NaN entries")
    return arr


def _bounds(
    model: mujoco.MjModel,
    u_min: tuple[float, ...] | None,
    u_max: tuple[float, ...] | None,
) -> tuple[np.ndarray, np.ndarray]:
    nu = model.nu
    limited = np.asarray(model.actuator_ctrllimited, dtype=bool)
    lo = np.where(limited, model.actuator_ctrlrange[:, 0], -np.inf)
    hi = np.where(limited, model.actuator_ctrlrange[:, 1], np.inf)
    if u_min is not None:
        lo = _control_vector(u_min, nu, "u_min")
    if u_max is not None:
        hi = _control_vector(u_max, nu, "u_max")
    if (lo > hi).any():
        raise ValueError(
            f"control bounds are empty where u_min > u_max: u_min = {lo.tolist()}, "
            f"u_max = {hi.tolist()}; fix MPPIConfig.u_min/u_max or the model's "
            f"ctrlrange"
        )
    return np.ascontiguousarray(lo, dtype=float), np.ascontiguousarray(hi, dtype=float)
