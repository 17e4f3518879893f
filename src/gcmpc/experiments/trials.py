"""One trial of E3-E5: a closed-loop episode built as ``gcmpc track`` builds it.

A :class:`Trial` is plain, picklable data (task, MPC settings, sim settings, a value
checkpoint path, an optional terrain override); :func:`run_trial` is the
module-level function an :class:`gcmpc.executor.Executor` maps over trials. The
trial's MPPI seed is derived from ``(seed, experiment, method, index)`` by
:func:`trial_seed`, and rollouts run on one thread, so a trial's result is the same
in any process, on any executor, in any order.

A result separates what is reproducible from what is measured:
``metrics`` (falls, tracking error, cumulative cost: identical on every executor),
``timing`` (compute time per cycle, deadline misses, wall time: machine-dependent)
and ``trace`` (per-cycle arrays of the motion for the figures: identical too).
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.scenarios import (
    VALUE_TASK,
    ReferenceConfig,
    TrackConfig,
    max_abs_yaw_rate,
    run_scenario,
)
from gcmpc.diablo.values import load_value
from gcmpc.loop import SimConfig


def trial_seed(seed: int, experiment: str, method: str, index: int) -> int:
    """The MPPI seed of trial ``index`` of ``method`` in ``experiment``."""
    key = [
        int(seed),
        zlib.crc32(experiment.encode()),
        zlib.crc32(method.encode()),
        int(index),
    ]
    return int(np.random.default_rng(key).integers(0, 2**31 - 1))


@dataclass(frozen=True)
class Trial:
    """One episode to run.

    Attributes:
        experiment: "e3", "e4", "e5" (part of the seed).
        method: the label in tables and figures (part of the seed).
        index: trial number within the method (part of the seed).
        task: "flat", "slope" (figure eight) or "ramps" (the ramp course).
        controller: MPC settings; ``seed`` and ``nthread`` are set by the trial.
        sim: duration, control period, plant timestep, push.
        value_path: value checkpoint, or None for plain MPC.
        terrain: replaces the task's terrain (e.g. a shorter ramp course).
        reference: lemniscate size and period, ramp speed.
        seed: the experiment seed (see :func:`trial_seed`).
        nthread: rollout threads (1: lock-step trials side by side; None: all
            cores, the timing pass that runs one trial at a time). The motion
            does not depend on it.
    """

    experiment: str
    method: str
    index: int
    task: str
    controller: ControllerConfig
    sim: SimConfig
    value_path: str | None = None
    terrain: Any = None
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    seed: int = 0
    nthread: int | None = 1

    @property
    def mppi_seed(self) -> int:
        return trial_seed(self.seed, self.experiment, self.method, self.index)


def run_trial(trial: Trial) -> dict[str, Any]:
    """Run ``trial``; returns ``{"experiment", "method", "index", "seed", "metrics",
    "timing", "trace"}`` (see the module docstring)."""
    t0 = time.perf_counter()
    ccfg = replace(trial.controller, seed=trial.mppi_seed, nthread=trial.nthread)
    trained = None
    if trial.value_path is not None:
        trained = load_value(
            trial.value_path, kind=VALUE_TASK[trial.task], max_batch=ccfg.num_samples
        )
    cfg = TrackConfig(
        task=trial.task,
        value=trial.value_path or "none",
        video=False,
        reference=trial.reference,
        controller=ccfg,
        sim=trial.sim,
    )
    ep, task = run_scenario(cfg, trained, terrain=trial.terrain)
    m = ep.metrics
    n_cycles = int(round(cfg.sim.duration_s / cfg.sim.control_period))
    worst = task.max_stage_cost * n_cycles
    return {
        "experiment": trial.experiment,
        "method": trial.method,
        "index": trial.index,
        "seed": ccfg.seed,
        "metrics": {
            "fell": bool(m.fell),
            "fall_time_s": m.fall_time_s,
            "rms_error_m": m.rms_error_m,
            "max_error_m": m.max_error_m,
            "cumulative_cost": m.cumulative_cost,
            #: the cost of falling at t = 0 (every cycle charged the maximum)
            "max_possible_cost": float(worst),
            "normalised_cost": float(m.cumulative_cost / worst),
            "cycles": m.cycles,
            "final_x_m": float(ep.pose[-1, 0]),
            "max_abs_yaw_rate": max_abs_yaw_rate(ep),
        },
        "timing": {
            "compute_ms": dict(m.compute_ms),
            "deadline_misses": int(m.deadline_misses),
            "wall_s": time.perf_counter() - t0,
            "per_cycle_ms": ep.compute_ms,
        },
        "trace": {
            "t": ep.t,
            "pose": ep.pose,
            "ref": ep.ref,
            "goals": ep.goals,
            "actual": ep.actual,
        },
    }


def strip_traces(results: list[dict]) -> list[dict]:
    """The results without their per-cycle arrays (for JSON)."""
    return [
        {
            **{k: v for k, v in r.items() if k not in ("trace", "timing")},
            "timing": {k: v for k, v in r["timing"].items() if k != "per_cycle_ms"},
        }
        for r in results
    ]


def compute_summary(results: list[dict]) -> dict[str, float]:
    """Compute time over trials: the largest per-cycle time of any trial, the mean
    of the per-trial maxima, the largest p99 and the median p50 (ms), and the
    deadline misses over the cycles."""
    c = [r["timing"]["compute_ms"] for r in results]
    return {
        "max_ms": float(max(x["max"] for x in c)),
        "mean_max_ms": float(np.mean([x["max"] for x in c])),
        "p99_ms": float(max(x["p99"] for x in c)),
        "p50_ms": float(np.median([x["p50"] for x in c])),
        "deadline_misses": int(sum(r["timing"]["deadline_misses"] for r in results)),
        "cycles": int(sum(r["metrics"]["cycles"] for r in results)),
    }


def timing_trials(trials: list[Trial]) -> list[Trial]:
    """The timing pass of a set of trials: the first trial of each method, on all
    cores (``nthread=None``), to run one at a time on an otherwise idle machine."""
    first: dict[str, Trial] = {}
    for t in sorted(trials, key=lambda t: t.index):
        first.setdefault(t.method, replace(t, nthread=None))
    return list(first.values())


def timed_compute(results: list[dict], timing: list[dict], method: str) -> dict:
    """A method's compute summary: from its timing-pass run when there is one
    (``source`` "timing pass"), else from its lock-step trials ("lock-step"); the
    lock-step summary is kept as ``lockstep``, and ``same_motion`` says whether the
    timing run moved exactly as its lock-step twin (it should: threads do not
    change the rollouts)."""
    rs = [r for r in results if r["method"] == method]
    ts = [r for r in timing if r["method"] == method]
    lock = compute_summary(rs)
    if not ts:
        return {**lock, "source": "lock-step", "lockstep": lock}
    twin = [r for r in rs if r["index"] == ts[0]["index"]]
    same = bool(twin) and twin[0]["metrics"] == ts[0]["metrics"]
    return {
        **compute_summary(ts),
        "source": "timing pass",
        "lockstep": lock,
        "same_motion": same,
    }


__all__ = [
    "Trial",
    "compute_summary",
    "run_trial",
    "strip_traces",
    "timed_compute",
    "timing_trials",
    "trial_seed",
]
