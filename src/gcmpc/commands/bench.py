"""``gcmpc bench mppi``: MPPI cycle time on the Diablo surrogate against bare physics.

For each setting (the paper's short and long horizons, at the 5 ms and 2.5 ms
internal model timesteps), an MPPI with the Diablo running cost
(:meth:`gcmpc.diablo.task.DiabloTask.running_cost`) controls a copy of the
surrogate from the perturbed
``stand`` keyframe, tracking a velocity goal that changes over time, so that the
rollouts start from realistic, evolving states (the copy is reset to a new
perturbed stand when it tips over). Every cycle is timed twice on the same thread
pool, back to back:

- ``step``: the full :meth:`gcmpc.mppi.MPPI.step` (sampling, rollout, cost,
  update), wall time around the call;
- ``physics``: :meth:`gcmpc.mppi.MPPI.physics_only`, the same ``K x (H * hold + 1)``
  ``mj_step`` calls through ``Rollout.rollout`` with nothing else: the physical
  limit of this engine on this machine.

Reported per setting: p50/p99/max of ``step`` (ms), ``physics_ms`` (p50 of
``physics``), ``overhead_ratio = p50_ms / physics_ms``, and where the rest goes:
``rollout_in_step_ms`` (p50 of the rollout inside ``step``) and
``python_ms`` (p50 of ``step`` minus its rollout: sampling, cost, update), and
``mean_samples``, the rollouts per cycle (K, less where a setting's time budget
cut a cycle short; its ``physics`` is still all K), ``over_budget_cycles``
(cycles whose step ended past the budget; None without one); ``resets``, the copy's
tip-overs, and ``upright_p50_ms`` / ``upright_p99_ms``, the step's percentiles
without the ``tipping_cycles`` (the last 0.3 s before each tip-over, where the
rollouts make and break contact and the solver works hardest).
With ``--fixed-work`` every cycle also times one batch that never changes (the
setting's K rollouts from the first timed cycle's state, under one fixed draw of
controls, on a thread pool of its own with the same threads and chunking):
``fixed_work_p50_ms`` / ``fixed_work_p99_ms`` (``fixed_work_p99_over_p50``) are
the machine's own spread for the same work, side by side with the cycles'
(``fixed_work_same``: every
repetition gave the same rollouts, so the work was the same), and
``speed_adjusted_p99_over_p50`` the cycles' tail with the machine's speed taken
out (each cycle's time over the unchanging batch's relative time beside it;
``fixed_work_corr``, how closely the two move together). The batch runs twice
each cycle, and ``fixed_work_adjusted_p99_over_p50`` is its second run so
adjusted by its first: what the machine's jitter alone leaves of the same work at
its median speed, the floor to read ``speed_adjusted_p99_over_p50`` against.
The settings take turns of ``--interleave N`` cycles each (20 by default; 0: one
after another), so that the machine's changes of speed over the run fall on all
of them alike (what ``p50_over_flat``, a ratio of two settings, needs on a
machine whose speed drifts within minutes). The machine's load average is recorded,
since other processes share the cores, and per setting ``cpu_steal_share``, the
share of the CPU time its hypervisor gave to other machines meanwhile
(``/proc/stat``; None where it does not say).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from gcmpc.config import atomic_write_bytes, atomic_write_text
from gcmpc.loop import REALTIME_MISS_RATE, realtime_budget
from gcmpc.machine import CpuClock, rollout_pool
from gcmpc.machine import describe as describe_machine

#: The bench's targets, by setting: an upper bound per reported figure. SH-5ms:
#: p99 within the paper's largest E3 compute time (7.7 ms, on 12 threads), the
#: cycle's median within 1.15 x its bare physics' median, and the real-time goals
#: of ``docs/realtime.md`` ("Where it stands"): a tail within 1.3 x the median and
#: a median of 8 ms; on the sloped field a median within 1.25 x flat ground's
#: (``p50_over_flat``, which needs SH-5ms in the same run).
TARGETS: dict[str, dict[str, float]] = {
    "SH-5ms": {
        "p99_ms": 7.7,
        "overhead_ratio": 1.15,
        "p99_over_p50": 1.3,
        "p50_ms": 8.0,
    },
    "SH-5ms-field": {"p50_over_flat": 1.25},
}


@dataclass(frozen=True)
class MachineFigure:
    """The figure of a run that is the machine's own for a target: over the same
    bound, the machine alone misses the target, whatever the rest of the cycle
    does. ``label`` names it in the verdict (a format for its value), ``within``
    and ``over`` say what it means either side of the bound."""

    key: str
    label: str
    within: str
    over: str


#: per target figure, the machine's own figure for it: the tail of the same work
#: repeated beside the cycles (with ``--fixed-work``), and for the median the
#: bare physics' median, the per-step work alone (the goal's "if the per-step
#: work allows")
MACHINE_FIGURES: dict[str, MachineFigure] = {
    "p99_over_p50": MachineFigure(
        "fixed_work_p99_over_p50",
        "the same work repeated {:.2f}",
        "the machine allows it",
        "the machine's jitter alone is over it; judge on a quieter hour",
    ),
    "p50_ms": MachineFigure(
        "physics_ms",
        "the bare physics alone {:.2f} ms",
        "the per-step work allows it",
        "the per-step work alone is over it",
    ),
}
#: cycles a setting runs in its turn when the settings take turns (``--interleave``):
#: over three runs so the field's ratio to flat ground held at 1.09-1.10 where one
#: setting after another gave 1.02-1.44 on the same machine, its speed drifting
#: between them; the first cycle of a turn costs what the others do
#: (docs/realtime.md, "The settings by turns")
INTERLEAVE = 20
#: the setting whose median the field settings' ``p50_over_flat`` divides by
FLAT_SETTING = "SH-5ms"
CONTROL_PERIOD = 0.01


@dataclass(frozen=True)
class BenchSetting:
    """One MPPI size: K rollouts of H knots (10 ms each) at internal step model_dt,
    on ``terrain`` ("flat" or "field": the E3 sloped field, which the controlled
    copy always sees exactly) with the MPC's ground model ``ground`` (None: the
    controller's default ``mpc_ground``), and optionally a cycle time budget
    (``MPPIConfig.time_budget``, in ms: slow cycles use fewer rollouts), how
    it cuts a cycle (``MPPIConfig.budget_mode``) and the share of cycles that may
    end past it (``MPPIConfig.budget_miss_rate``: a margin learned from the
    overruns)."""

    name: str
    num_samples: int
    horizon: int
    model_dt: float
    terrain: str = "flat"
    ground: str | None = None
    time_budget_ms: float | None = None
    #: None: MPPIConfig's default
    budget_mode: str | None = None
    #: None: no learned margin (MPPIConfig's default)
    budget_miss_rate: float | None = None


SETTINGS: dict[str, BenchSetting] = {
    s.name: s
    for s in (
        BenchSetting("SH-5ms", 30, 40, 0.005),
        BenchSetting("SH-5ms-field", 30, 40, 0.005, terrain="field"),
        BenchSetting(
            "SH-5ms-budget10", 30, 40, 0.005, time_budget_ms=10.0, budget_mode="batches"
        ),
        BenchSetting(
            "SH-5ms-sized10", 30, 40, 0.005, time_budget_ms=10.0, budget_mode="sized"
        ),
        # the cycle `gcmpc track --realtime` runs: its budget (commands due a
        # period later) and the margin it learns from its overruns
        BenchSetting(
            "SH-5ms-rt",
            30,
            40,
            0.005,
            time_budget_ms=realtime_budget("next", CONTROL_PERIOD) * 1e3,
            budget_mode="sized",
            budget_miss_rate=REALTIME_MISS_RATE,
        ),
        *(
            BenchSetting(f"SH-5ms-field-{g}", 30, 40, 0.005, "field", g)
            for g in ("exact", "coarse", "plane", "wheels")
        ),
        BenchSetting("LH-5ms", 35, 60, 0.005),
        BenchSetting("SH-2.5ms", 30, 40, 0.0025),
        BenchSetting("LH-2.5ms", 35, 60, 0.0025),
    )
}
#: what ``--settings`` runs by default (the field's ground variants on request)
DEFAULT_SETTINGS = ("SH-5ms", "SH-5ms-field", "LH-5ms", "SH-2.5ms", "LH-2.5ms")
#: the seconds before a tip-over of the controlled copy that count as its fall
#: (``tipping_cycles``; the ``upright_*`` figures leave them out)
TIPPING_S = 0.3


def register(subparsers) -> None:
    bench = subparsers.add_parser(
        "bench",
        help="benchmarks (timings are never tests)",
        description="Benchmarks. `gcmpc bench mppi --help` for the MPPI one.",
    )
    sub = bench.add_subparsers(dest="bench_command", metavar="BENCH")
    bench.set_defaults(func=lambda args: bench.print_help() or 2)
    p = sub.add_parser(
        "mppi",
        help="MPPI cycle time on the Diablo surrogate against bare physics",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--cycles", type=int, default=1000, help="timed cycles per setting (1000)"
    )
    p.add_argument(
        "--warmup", type=int, default=20, help="untimed cycles first (default 20)"
    )
    p.add_argument(
        "--settings",
        default=",".join(DEFAULT_SETTINGS),
        help=f"comma-separated subset of {', '.join(SETTINGS)} (default: "
        f"{', '.join(DEFAULT_SETTINGS)})",
    )
    p.add_argument(
        "--nthread",
        type=int,
        default=None,
        help="rollout threads (default os.cpu_count())",
    )
    p.add_argument(
        "--pin-threads",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="pin the rollout pool's threads one to each CPU where it has one for "
        "every CPU (default: MPPIConfig's, on)",
    )
    p.add_argument(
        "--chunk-size",
        type=int,
        default=None,
        help="rollouts per thread-pool task (default: MPPIConfig's)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of MPPI and the states")
    p.add_argument(
        "--fixed-work",
        action="store_true",
        help="also time, every cycle, one batch of rollouts that never changes: "
        "the machine's own tail for the same work (fixed_work_p50_ms, _p99_ms)",
    )
    p.add_argument(
        "--interleave",
        type=int,
        default=INTERLEAVE,
        metavar="N",
        help=f"the settings take turns of N cycles each (default {INTERLEAVE}), so "
        "that the machine's changes of speed fall on them alike, as p50_over_flat "
        "needs (--out's files written at the end, or with the cycles run so far "
        "on an interrupt); 0: one setting after another, each written as it "
        "finishes",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="also write DIR/bench.json (the --json report, rewritten as each "
        "setting finishes), DIR/cycles.npz (every timed cycle's figures, keys "
        "SETTING/step_ms, .../physics_ms, ...) and DIR/cycle_times.png (the "
        "cycles in time and their distribution, beside the bare physics and the "
        "fixed work)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_mppi)


def _goal_sequence(t0: float, H: int) -> np.ndarray:
    """(H + 1, 2) goals [v, w] along a schedule that changes every few seconds."""
    t = t0 + CONTROL_PERIOD * np.arange(H + 1)
    v = 0.4 * np.sign(np.sin(2 * np.pi * t / 6.0))
    w = 0.3 * np.sin(2 * np.pi * t / 4.0)
    return np.stack([v, w], axis=-1)


def tipping_cycles(reset_at: list[int], total: int) -> np.ndarray:
    """(total,) bool: the cycles of the last :data:`TIPPING_S` before each
    tip-over, ``reset_at`` the cycles after which the copy was found fallen."""
    tipping = np.zeros(total, bool)
    n = int(round(TIPPING_S / CONTROL_PERIOD))
    for i in reset_at:
        tipping[max(0, i + 1 - n) : i + 1] = True
    return tipping


def bench_mppi(setting: BenchSetting, *, per_cycle: bool = False, **kw) -> dict:
    """Time ``cycles`` MPPI cycles of one setting against bare physics.

    ``kw``: :class:`_SettingRun`'s: ``cycles`` (1000), ``warmup`` (20),
    ``nthread``, ``pin_threads``, ``chunk_size``, ``seed``, ``progress``,
    ``model_opt`` and ``fixed_work``. ``model_opt`` sets attributes of the MPC
    model's ``opt`` (e.g. ``iterations``, ``tolerance``) to time a cheaper
    surrogate; the controlled copy keeps its own.
    ``fixed_work`` also times, every timed cycle, a batch that never changes
    (:class:`_FixedWork`). ``per_cycle`` adds ``"per_cycle"``: the timed cycles'
    own figures as arrays (``step_ms``, ``physics_ms``, ``rollout_ms``,
    ``samples``, ``tipping`` and, with ``fixed_work``, ``fixed_work_ms`` and
    ``fixed_work_again_ms``, the batch's two runs), for
    ``--out``'s files.

    Returns:
        A dict of the setting, the timings in ms (see the module docstring), the
        number of tip-over resets of the controlled copy, and the mean ESS.
    """
    run = _SettingRun(setting, **kw)
    try:
        while not run.done:
            run.cycle()
    finally:
        run.close()
    return run.result(per_cycle=per_cycle)


def bench_interleaved(
    settings: list[BenchSetting], *, block: int, cycles: int = 1000, **kw
) -> list[dict]:
    """:func:`bench_mppi` for several settings taking turns, ``block`` cycles of
    each in turn (warm-up cycles included), so that the machine's changes of
    speed during the run fall on all of them alike; each keeps its own
    controller, copy and thread pool throughout. ``kw``: :func:`bench_mppi`'s."""
    if block < 1:
        raise ValueError(
            f"--interleave {block}: give the cycles each setting runs in its turn, "
            "at least 1 (0: one setting after another)"
        )
    per_cycle = kw.pop("per_cycle", False)
    runs: list[_SettingRun] = []
    interrupted = False
    try:
        for setting in settings:
            runs.append(_SettingRun(setting, cycles=cycles, **kw))
        while not all(r.done for r in runs):
            for r in runs:
                for _ in range(min(block, r.left)):
                    r.cycle()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        for r in runs:
            r.close()
    if interrupted:
        kept = [r.result(per_cycle=per_cycle) for r in runs if r.timed]
        raise BenchInterrupted(kept)
    return [r.result(per_cycle=per_cycle) for r in runs]


class BenchInterrupted(KeyboardInterrupt):
    """An interrupt of :func:`bench_interleaved`, with the report of the timed
    cycles each setting had run (``results``; those that had run none left
    out), so that the command keeps them."""

    def __init__(self, results: list[dict]):
        super().__init__()
        self.results = results


class _SettingRun:
    """One setting's bench loop (:func:`bench_mppi`), a cycle at a time: MPPI on
    the setting's MPC model controlling a copy of the surrogate, each cycle timed
    against its bare physics (and, with ``fixed_work``, the unchanging batch
    twice). :meth:`cycle` runs the next cycle, :attr:`done` says when all have
    run, :meth:`close` frees the thread pools, :meth:`result` reports."""

    def __init__(
        self,
        setting: BenchSetting,
        *,
        cycles: int = 1000,
        warmup: int = 20,
        nthread: int | None = None,
        pin_threads: bool | None = None,
        chunk_size: int | None = None,
        seed: int = 0,
        progress: bool = True,
        model_opt: dict[str, float] | None = None,
        fixed_work: bool = False,
    ):
        from gcmpc.diablo import load_surrogate
        from gcmpc.diablo.controller import ControllerConfig
        from gcmpc.diablo.task import DiabloTask
        from gcmpc.diablo.terrain import SlopedField
        from gcmpc.mppi import DIABLO_SIGMA, MPPI, MPPIConfig

        if cycles < 1 or warmup < 0:
            raise ValueError("need --cycles >= 1 and --warmup >= 0")
        self.setting, self.warmup = setting, warmup
        self.seed, self.fixed_work = seed, fixed_work
        terrain = SlopedField() if setting.terrain == "field" else None
        self.terrain = terrain
        self.ground = setting.ground or ControllerConfig().mpc_ground
        self.sim = load_surrogate(terrain, timestep=setting.model_dt)
        self.simdata = mujoco.MjData(self.sim)
        self.key = self.sim.key("stand").id
        self.cfg = cfg = MPPIConfig(
            num_samples=setting.num_samples,
            horizon=setting.horizon,
            control_period=CONTROL_PERIOD,
            noise_sigma=DIABLO_SIGMA,
            seed=seed,
            nthread=nthread,
            pin_threads=MPPIConfig.pin_threads if pin_threads is None else pin_threads,
            chunk_size=chunk_size,
            # the paper's SH MPPI (white noise, no nominal sample), as every
            # earlier run of this bench timed it
            include_nominal=False,
            noise_knots=None,
            time_budget=(
                None if setting.time_budget_ms is None else setting.time_budget_ms / 1e3
            ),
            budget_mode=setting.budget_mode or MPPIConfig.budget_mode,
            budget_miss_rate=setting.budget_miss_rate,
        )
        self.task = task = DiabloTask(
            sigma=DIABLO_SIGMA, temperature=cfg.temperature, mpc_ground=self.ground
        )
        self.model = task.mpc_model(terrain, timestep=setting.model_dt)
        for name, value in (model_opt or {}).items():
            setattr(self.model.opt, name, value)
        self.rng = np.random.default_rng(seed + 1)
        self.stand_ctrl = self.sim.key_ctrl[self.key].copy()
        # on the field the stand is lifted by the highest ground under the wheels
        self.lift = (
            0.0
            if terrain is None
            else float(terrain.height(0.0, [-0.246, 0.246]).max())
        )
        full = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.state = np.empty(mujoco.mj_stateSize(self.sim, full))
        total = self.total = warmup + cycles
        self.step_s = np.empty(total)
        self.phys_s = np.empty(total)
        self.roll_s = np.empty(total)
        self.ess = np.empty(total)
        self.used = np.empty(total)
        self.fixed_s = np.full(total, np.nan)
        self.again_s = np.full(total, np.nan)
        self.reset_at: list[int] = []  # the cycles after which the copy tipped over
        self.fixed: _FixedWork | None = None
        self.bar = None
        if progress:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=setting.name, unit="cycle", leave=False)
        self.clock = CpuClock()
        self.mppi = MPPI(self.model, task.running_cost, config=cfg)
        # MPPI rolls out its own copy of the model: the one to pose the ground in
        self.refresh = task.scene_refresh(self.mppi.model, terrain)
        self.mppi.reset(np.tile(self.stand_ctrl, (setting.horizon, 1)))
        self._reset_sim()
        self.t_sim = 0.0
        self.i = 0
        self.steal: float | None = None
        self.closed = False

    def _reset_sim(self) -> None:
        sim, simdata = self.sim, self.simdata
        mujoco.mj_resetDataKeyframe(sim, simdata, self.key)
        simdata.qpos[2] += self.lift
        simdata.qvel[:] += self.rng.normal(0.0, 0.1, sim.nv)
        mujoco.mj_forward(sim, simdata)

    @property
    def left(self) -> int:
        """The cycles still to run (the warm-up's included)."""
        return self.total - self.i

    @property
    def done(self) -> bool:
        return self.left == 0

    def cycle(self) -> None:
        i, state, mppi = self.i, self.state, self.mppi
        sim, simdata = self.sim, self.simdata
        mujoco.mj_getState(sim, simdata, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        goals = _goal_sequence(self.t_sim, self.setting.horizon)
        t0 = time.perf_counter()
        if self.refresh is not None:  # the MPC's ground under this state
            self.refresh(state)
        u, info = mppi.step(state, goals)
        self.step_s[i] = time.perf_counter() - t0
        self.roll_s[i] = info.rollout_time
        self.ess[i] = info.ess
        self.used[i] = info.samples
        self.phys_s[i] = mppi.physics_only(state)
        if self.fixed_work and i == self.warmup:
            # the bench's copy of the MPC model (MPPI rolls out its own)
            self.fixed = _FixedWork(
                self.task,
                self.model,
                self.terrain,
                state,
                self.stand_ctrl,
                mppi,
                seed=self.seed + 2,
            )
        if self.fixed is not None:
            self.fixed_s[i] = self.fixed.time()
            self.again_s[i] = self.fixed.time()
        simdata.ctrl[:] = u
        mujoco.mj_step(sim, simdata, nstep=mppi.hold)
        self.t_sim += CONTROL_PERIOD
        if not np.isfinite(simdata.qpos).all() or self.task.fallen(simdata.sensordata):
            self.reset_at.append(i)
            self._reset_sim()
            mppi.reset(np.tile(self.stand_ctrl, (self.setting.horizon, 1)))
        if self.bar is not None:
            self.bar.update()
        self.i += 1

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.mppi.close()
        self.steal = self.clock.share()
        if self.fixed is not None:
            self.fixed.close()
        if self.bar is not None:
            self.bar.close()

    @property
    def timed(self) -> int:
        """The timed cycles run so far (the warm-up's not counted)."""
        return max(0, self.i - self.warmup)

    def result(self, *, per_cycle: bool = False) -> dict:
        """The report of the timed cycles run so far (all of them once
        :attr:`done`; at least one)."""
        if self.timed < 1:
            raise ValueError(f"{self.setting.name}: no timed cycle has run")
        setting, warmup, cfg = self.setting, self.warmup, self.cfg
        n, cycles = self.i, self.timed
        fixed = self.fixed
        ms = 1e3
        step = self.step_s[warmup:n] * ms
        phys = self.phys_s[warmup:n] * ms
        roll = self.roll_s[warmup:n] * ms
        used = self.used[warmup:n]
        p50 = float(np.percentile(step, 50))
        p99 = float(np.percentile(step, 99))
        physics = float(np.percentile(phys, 50))
        tipping = tipping_cycles(self.reset_at, n)[warmup:]
        upright = step[~tipping]
        fixed_ms = self.fixed_s[warmup:n] * ms
        again_ms = self.again_s[warmup:n] * ms
        f50, f99 = (None, None) if fixed is None else np.percentile(fixed_ms, [50, 99])
        result = {
            "setting": setting.name,
            "num_samples": setting.num_samples,
            "horizon": setting.horizon,
            "horizon_s": setting.horizon * CONTROL_PERIOD,
            "model_dt": setting.model_dt,
            "terrain": setting.terrain,
            "mpc_ground": self.ground if self.terrain is not None else "exact",
            "hold": self.mppi.hold,
            "mj_steps_per_cycle": setting.num_samples * self.mppi.nstep,
            "nthread": self.mppi.nthread,
            "rollout_threads_pinned": list(self.mppi.pinned_cpus),
            "chunk_size": self.mppi.chunk_size,
            "cycles": cycles,
            "p50_ms": p50,
            "p99_ms": p99,
            "p99_over_p50": p99 / p50,
            "max_ms": float(step.max()),
            "mean_ms": float(step.mean()),
            "physics_ms": physics,
            "physics_p99_ms": float(np.percentile(phys, 99)),
            "overhead_ratio": p50 / physics,
            "rollout_in_step_ms": float(np.percentile(roll, 50)),
            "python_ms": float(np.percentile(step - roll, 50)),
            "python_p99_ms": float(np.percentile(step - roll, 99)),
            "cpu_steal_share": self.steal,
            "resets": len(self.reset_at),
            "tipping_cycles": int(tipping.sum()),
            "upright_p50_ms": float(np.percentile(upright, 50))
            if upright.size
            else None,
            "upright_p99_ms": float(np.percentile(upright, 99))
            if upright.size
            else None,
            "mean_ess": float(self.ess[warmup:n].mean()),
            "time_budget_ms": setting.time_budget_ms,
            "budget_mode": cfg.budget_mode,
            "mean_samples": float(used.mean()),
            "cut_cycles": int(np.sum(used < setting.num_samples)),
            "budget_miss_rate": cfg.budget_miss_rate,
            "over_budget_cycles": (
                None
                if setting.time_budget_ms is None
                else int(np.sum(step > setting.time_budget_ms))
            ),
            "fixed_work_p50_ms": None if fixed is None else float(f50),
            "fixed_work_p99_ms": None if fixed is None else float(f99),
            "fixed_work_p99_over_p50": None if fixed is None else float(f99 / f50),
            "fixed_work_same": None if fixed is None else fixed.same,
            **(
                _speed_adjusted(step, None)
                if fixed is None
                else _speed_adjusted(step, fixed_ms, again_ms)
            ),
        }
        if per_cycle:
            result["per_cycle"] = {
                "step_ms": step,
                "physics_ms": phys,
                "rollout_ms": roll,
                "samples": used.astype(np.int64),
                "tipping": tipping,
                **(
                    {}
                    if fixed is None
                    else {"fixed_work_ms": fixed_ms, "fixed_work_again_ms": again_ms}
                ),
            }
        return result


def _speed_adjusted(
    step: np.ndarray, fixed: np.ndarray | None, again: np.ndarray | None = None
) -> dict:
    """The cycles' tail with the machine's speed taken out, from ``--fixed-work``:
    each cycle's step time divided by its unchanging batch's time over that
    batch's median (the machine's speed at that moment, measured right after
    the cycle on the same threads), so that what is left varies with the work
    and with the machine's jitter from one call to the next; ``fixed_work_corr``,
    the correlation of the two per cycle (near 1: the cycles slow down when the
    machine does). ``again``, the same batch run once more right after: so
    adjusted, its p99 / p50 (``fixed_work_adjusted_p99_over_p50``) is the
    jitter alone, work that never changes. None without the batch (the
    correlation also where either time is constant)."""
    if fixed is None:
        return {
            "speed_adjusted_p99_over_p50": None,
            "fixed_work_corr": None,
            "fixed_work_adjusted_p99_over_p50": None,
        }

    def tail(x: np.ndarray) -> float:
        adjusted = x * (np.median(fixed) / fixed)
        return float(np.percentile(adjusted, 99) / np.median(adjusted))

    corr = None  # undefined where either does not vary (no NaN in the report)
    if len(step) > 1 and np.ptp(step) > 0 and np.ptp(fixed) > 0:
        corr = float(np.corrcoef(step, fixed)[0, 1])
    return {
        "speed_adjusted_p99_over_p50": tail(step),
        "fixed_work_corr": corr,
        "fixed_work_adjusted_p99_over_p50": None if again is None else tail(again),
    }


class _FixedWork:
    """One batch of rollouts that never changes, timed again and again: the
    setting's K rollouts from ``state`` under one draw of controls (the stand's
    plus noise of the MPC's sigma, held per knot), on ``model`` (the MPC's, with
    its ``model_opt``; not the copy ``mppi`` rolls out) with its ground posed once
    for ``state``, through a thread pool of its own with ``mppi``'s threads and
    chunking (pinned where its threads are). :meth:`time` runs it once and
    returns the seconds; :attr:`same` says whether every run gave the first
    run's rollouts."""

    def __init__(self, task, model, terrain, state, stand_ctrl, mppi, *, seed):
        from gcmpc.mppi import DIABLO_SIGMA, held_controls

        self.model = model
        refresh = task.scene_refresh(model, terrain)
        if refresh is not None:
            refresh(state)
        K, H, hold = mppi.K, mppi.H, mppi.hold
        self.nstep, self.chunk = mppi.nstep, mppi.chunk_size
        rng = np.random.default_rng(seed)
        knots = stand_ctrl + rng.normal(
            0.0, np.sqrt(DIABLO_SIGMA), (K, H, len(stand_ctrl))
        )
        self.ctrl = held_controls(knots, hold)
        self.x0 = np.tile(state, (K, 1))
        self.models = [self.model] * K
        # the cycle's own pool's threads as the controller's: pinned or not
        self.pool, _ = rollout_pool(mppi.nthread, pin=bool(mppi.pinned_cpus))
        self.datas = [mujoco.MjData(self.model) for _ in range(max(1, mppi.nthread))]
        nstate = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self.out = np.empty((K, self.nstep, nstate))
        self.first: np.ndarray | None = None
        self.same = True

    def time(self) -> float:
        t0 = time.perf_counter()
        self.pool.rollout(
            self.models,
            self.datas,
            self.x0,
            self.ctrl,
            nstep=self.nstep,
            state=self.out,
            chunk_size=self.chunk,
        )
        took = time.perf_counter() - t0
        if self.first is None:
            self.first = self.out.copy()
        else:
            self.same = self.same and bool(np.array_equal(self.out, self.first))
        return took

    def close(self) -> None:
        self.pool.close()


def relate_to_flat(results: list[dict]) -> None:
    """Set ``p50_over_flat`` on every result: its median over the median of
    :data:`FLAT_SETTING` in the same run, for the sloped field's settings (None
    for the others, and where that setting did not run)."""
    flat = next((r for r in results if r["setting"] == FLAT_SETTING), None)
    for r in results:
        field = r["terrain"] == "field" and flat is not None
        r["p50_over_flat"] = r["p50_ms"] / flat["p50_ms"] if field else None


def check_targets(results: list[dict]) -> dict[str, dict]:
    """Each setting's :data:`TARGETS` against its figures: per figure its
    ``value``, its ``target`` (an upper bound) and whether it is ``met``, and
    ``met`` for them all; a figure the run did not give (``p50_over_flat``
    without :data:`FLAT_SETTING`) is left out. Where the run measured the
    machine's own figure for it (:data:`MACHINE_FIGURES`: the tail's with
    ``--fixed-work``, the median's always), also that as ``machine`` and whether
    it is within the bound (``machine_within``: if not, the machine alone misses
    the target)."""
    checks = {}
    for r in results:
        rows = {}
        for key, bound in TARGETS.get(r["setting"], {}).items():
            if r.get(key) is None:
                continue
            row = rows[key] = {"value": r[key], "target": bound, "met": r[key] <= bound}
            figure = MACHINE_FIGURES.get(key)
            machine = None if figure is None else r.get(figure.key)
            if machine is not None:
                row |= {"machine": machine, "machine_within": machine <= bound}
        if rows:
            checks[r["setting"]] = {**rows, "met": all(v["met"] for v in rows.values())}
    return checks


def _machine_text(key: str, row: dict) -> str:
    """Target ``key``'s row's note on the machine's own figure for it, if
    measured."""
    if "machine" not in row:
        return ""
    figure = MACHINE_FIGURES[key]
    meaning = figure.within if row["machine_within"] else figure.over
    return f" ({figure.label.format(row['machine'])}: {meaning})"


def write_outputs(out: Path, report: dict, traces: dict[str, dict]) -> None:
    """``--out``: the report as ``bench.json``, the per-cycle figures of
    ``traces`` (setting -> name -> array) as ``cycles.npz`` and, once the run is
    complete, their figure as ``cycle_times.png``; each file written
    atomically."""
    atomic_write_text(out / "bench.json", json.dumps(report, indent=2) + "\n")
    buf = io.BytesIO()
    np.savez(
        buf,
        **{f"{s}/{k}": v for s, arrays in traces.items() for k, v in arrays.items()},
    )
    atomic_write_bytes(out / "cycles.npz", buf.getvalue())
    if report["complete"]:
        from gcmpc.plots import bench_figure, save_figure

        tail = TARGETS[FLAT_SETTING]["p99_over_p50"]
        fig = bench_figure(report["results"], traces, tail_target=tail)
        save_figure(fig, out / "cycle_times.png")


def run_mppi(args: argparse.Namespace) -> int:
    names = [s.strip() for s in args.settings.split(",") if s.strip()]
    unknown = [n for n in names if n not in SETTINGS]
    if unknown or not names:
        raise ValueError(
            f"unknown bench setting(s) {unknown}; choose from {', '.join(SETTINGS)}"
        )
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise ValueError(f"--out {args.out} is a file; give a folder for the results")
    load_start = os.getloadavg()
    run_args = dict(
        cycles=args.cycles,
        warmup=args.warmup,
        nthread=args.nthread,
        pin_threads=args.pin_threads,
        chunk_size=args.chunk_size,
        seed=args.seed,
        fixed_work=args.fixed_work,
    )
    report = {
        "bench": "mppi",
        "args": {"settings": names, **run_args, "interleave": args.interleave},
        "complete": False,
    }
    kw = dict(run_args, progress=not args.no_progress, per_cycle=args.out is not None)
    # by turns (the default), reported at the end; or one setting after another,
    # each reported as it finishes
    if args.interleave < 0:
        raise ValueError(
            f"--interleave {args.interleave}: give the cycles each setting runs in "
            "its turn, or 0 for one setting after another"
        )
    by_turns = args.interleave > 0 and len(names) > 1
    batches = [list(names)] if by_turns else [[name] for name in names]
    results: list[dict] = []
    traces: dict[str, dict] = {}

    def record(done: list[dict], which: list[str], *, complete: bool) -> None:
        for name, r in zip(which, done, strict=True):
            if args.out is not None:
                traces[name] = r.pop("per_cycle")
            results.append(r)
        if not results:
            return
        relate_to_flat(results)
        report.update(
            machine={
                **describe_machine(),
                "loadavg_start": list(load_start),
                "loadavg_end": list(os.getloadavg()),
            },
            nthread=results[0]["nthread"],
            rollout_threads_pinned=results[0]["rollout_threads_pinned"],
            cores=os.cpu_count(),
            results=results,
            targets=check_targets(results),
            complete=complete,
        )
        if args.out is not None:
            write_outputs(args.out, report, traces)

    try:
        for i, batch in enumerate(batches):
            try:
                done = (
                    bench_interleaved(
                        [SETTINGS[n] for n in batch], block=args.interleave, **kw
                    )
                    if by_turns
                    else [bench_mppi(SETTINGS[batch[0]], **kw)]
                )
            except BenchInterrupted as stop:  # by turns: the cycles run so far
                kept = [r["setting"] for r in stop.results]
                record(stop.results, kept, complete=False)
                raise
            record(done, batch, complete=i == len(batches) - 1)
    except KeyboardInterrupt:
        if args.out is not None and results:
            what = (
                "the cycles run so far of"
                if by_turns
                else f"the {len(results)} finished setting(s):"
            )
            print(
                f"kept {what} {', '.join(r['setting'] for r in results)} in "
                f"{args.out}/bench.json and cycles.npz",
                file=sys.stderr,
            )
        raise
    checks = report["targets"]
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    m = report["machine"]
    pinned = report.get("rollout_threads_pinned")
    where = f" pinned to CPUs {', '.join(map(str, pinned))}" if pinned else ""
    print(
        f"MPPI on the Diablo surrogate, {args.cycles} cycles per setting"
        + (f" by turns of {args.interleave}" if by_turns else "")
        + "; "
        f"{m['cpu']}, {m['cores']} cores, nthread {report['nthread']}{where}, "
        f"load average {m['loadavg_start'][0]:.2f} -> {m['loadavg_end'][0]:.2f}"
    )
    cols = (
        ("setting", "{:<18}"),
        ("p50_ms", "{:>7.2f}"),
        ("p99_ms", "{:>7.2f}"),
        ("max_ms", "{:>7.2f}"),
        ("p99_over_p50", "{:>12.2f}"),
        ("p50_over_flat", "{:>13.2f}"),
        ("physics_ms", "{:>10.2f}"),
        ("overhead_ratio", "{:>14.3f}"),
        ("python_ms", "{:>9.3f}"),
        ("resets", "{:>6d}"),
        ("upright_p99_ms", "{:>14.2f}"),
        ("mean_samples", "{:>12.1f}"),
        ("over_budget_cycles", "{:>18d}"),
        ("cpu_steal_share", "{:>15.3f}"),
    )
    if args.fixed_work:
        cols += (("fixed_work_p50_ms", "{:>17.2f}"), ("fixed_work_p99_ms", "{:>17.2f}"))

    def cell(f: str, v) -> str:
        return f.format(v) if v is not None else f"{'-':>{len(f.format(0))}}"

    print(" ".join(f"{c:>{len(f.format(0))}}" for c, f in cols))
    for r in results:
        print(" ".join(cell(f, r[c]) for c, f in cols))
    for r in results if args.fixed_work else ():
        print(
            f"{r['setting']}: p99 / p50 {r['p99_over_p50']:.2f}; the same "
            f"work repeated {r['fixed_work_p99_over_p50']:.2f} "
            f"(the machine's own); at the machine's median speed "
            f"{r['speed_adjusted_p99_over_p50']:.2f} (each cycle over the same "
            "work's speed beside it"
            + (
                f", correlated {r['fixed_work_corr']:.2f})"
                if r["fixed_work_corr"] is not None
                else ")"
            )
            + (
                f", the same work so adjusted "
                f"{r['fixed_work_adjusted_p99_over_p50']:.2f} (the machine's jitter)"
                if r["fixed_work_adjusted_p99_over_p50"] is not None
                else ""
            )
            + ("" if r["fixed_work_same"] else "; its rollouts differed between runs")
        )
    for name, c in checks.items():
        print(
            f"{name} targets: "
            + "; ".join(
                f"{key} {v['value']:.3f} <= {v['target']}: "
                + ("met" if v["met"] else "NOT met")
                + _machine_text(key, v)
                for key, v in c.items()
                if key != "met"
            )
        )
    if args.out is not None:
        print(f"wrote {args.out}/bench.json, cycles.npz, cycle_times.png")
    return 0
