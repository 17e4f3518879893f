"""E4: real-timeness and control performance on the ramp course (paper Sec. 6.2).

The robot drives straight along +x at v = 1 m/s, w = 0 over the 15 deg
:class:`gcmpc.diablo.terrain.RampCourse` (flat, up, plateau, down, flat), the MPC's
internal timestep 2.5 ms, the control cycle 10 ms. Methods (paper Table
"MPPI parameters for each method"):

==================  ==========  ========  =========================================
method              horizon     rollouts  value
==================  ==========  ========  =========================================
Proposed (SHDR)     0.4 s (40)  30        slope value trained with bumpy ground (DR)
Proposed (SH)       0.4 s (40)  30        slope value trained without DR
MPC (SH)            0.4 s (40)  30        none
MPC (LH)            0.6 s (60)  35        none
==================  ==========  ========  =========================================

The proposed methods use the MPPI settings their value was trained with (horizon,
rollouts and internal timestep as above); plain MPC uses the package defaults.

Per method, ``trials`` episodes differing only in the MPPI seed (paper: 10), each
the course length at 1 m/s plus 2 s. Reported: the largest per-cycle compute time
against the 10 ms cycle (the plant waits for the controller: compute time is
measured, no deadline is enforced), the normalised cumulative cost and falls out of
N. Normalisation: an episode's cumulative cost (the task's stage cost summed over
its cycles; after a fall every remaining cycle is charged the maximum stage cost)
divided by the largest cost the episode can take (the maximum stage cost times its
number of cycles, i.e. a fall at t = 0). So 1.0 is the worst possible episode and
the numbers do not depend on which methods were run; the raw costs are reported too.

The paper: SHDR 0/10 falls within the cycle; SH falls in 6/10 (at slope
transitions); MPC (SH) falls with a high cost; MPC (LH) has a low cost but needs
13 ms, over the 10 ms cycle.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.scenarios import ReferenceConfig, spins
from gcmpc.diablo.terrain import RampCourse
from gcmpc.diablo.values import load_value
from gcmpc.experiments.trials import Trial, timed_compute
from gcmpc.loop import Push, SimConfig

MODEL_DT = 0.0025
SPEED = 1.0
ALPHA_DEG = 15.0


@dataclass(frozen=True)
class Method:
    name: str
    #: value name ("slope_dr", "slope_nodr") or None for plain MPC
    value: str | None
    horizon: int
    samples: int
    paper: str


METHODS: tuple[Method, ...] = (
    Method("Proposed (SHDR)", "slope_dr", 40, 30, "0/10 falls, within the 10 ms cycle"),
    Method("Proposed (SH)", "slope_nodr", 40, 30, "falls in 6/10 trials"),
    Method("MPC (SH)", None, 40, 30, "falls, high cumulative cost"),
    Method("MPC (LH)", None, 60, 35, "low cost, but 13 ms > 10 ms cycle"),
)
PAPER = (
    "SHDR: 0/10 falls, within the cycle; SH: 6/10 falls; MPC (SH): falls, high "
    "cost; MPC (LH): low cost but 13 ms, over the 10 ms cycle"
)


def course(*, short: bool = False) -> RampCourse:
    """The 15 deg course (14 m); ``short``: the same ramps with 1 m of flat before,
    a 1 m plateau and 0.5 m after (6.5 m), for quick runs."""
    if short:
        return RampCourse(
            alpha_deg=ALPHA_DEG, flat_before=1.0, plateau=1.0, flat_after=0.5
        )
    return RampCourse(alpha_deg=ALPHA_DEG)


def course_duration(c: RampCourse, *, v: float = SPEED, margin_s: float = 2.0):
    """The episode length: the course at speed ``v`` plus ``margin_s``."""
    return c.course_length / v + margin_s


def controller(
    value_path: str | None, *, horizon: int, samples: int
) -> ControllerConfig:
    """MPPI settings: the value's training settings (plain MPC: the defaults)
    with this horizon, rollout count and the 2.5 ms internal timestep."""
    base = ControllerConfig()
    if value_path is not None:
        base = load_value(value_path, kind="slope").controller
    return replace(base, horizon=horizon, num_samples=samples, model_dt=MODEL_DT)


def ramp_trials(
    experiment: str,
    name: str,
    value_path: str | None,
    *,
    horizon: int,
    samples: int,
    trials: int,
    terrain: RampCourse,
    duration_s: float,
    push: Push | None = None,
    seed: int = 0,
    start_x: float = 0.0,
) -> list[Trial]:
    """``trials`` ramp-course trials of one method (shared with E5), the robot
    and the reference starting at ``start_x`` along the course."""
    ccfg = controller(value_path, horizon=horizon, samples=samples)
    sim = SimConfig(
        duration_s=duration_s,
        control_period=ccfg.control_period,
        push=push,
        start_pose=(float(start_x), 0.0, 0.0),
    )
    return [
        Trial(
            experiment,
            name,
            i,
            "ramps",
            ccfg,
            sim,
            value_path=value_path,
            terrain=terrain,
            reference=ReferenceConfig(v=SPEED),
            seed=seed,
        )
        for i in range(trials)
    ]


def plan(
    values: dict[str, str | None],
    *,
    trials: int = 10,
    short: bool = False,
    duration_s: float | None = None,
    seed: int = 0,
) -> tuple[list[Trial], dict[str, str]]:
    """The trials of E4 and the methods skipped for want of a value.

    Args:
        values: checkpoint per value name ("slope_dr", "slope_nodr"); None: missing.
        trials: trials per method (paper: 10).
        short: the short course (quick runs).
        duration_s: episode length (None: the course at 1 m/s plus 2 s).
        seed: experiment seed.
    """
    c = course(short=short)
    dur = float(duration_s or course_duration(c))
    out, missing = [], {}
    for m in METHODS:
        path = values.get(m.value) if m.value else None
        if m.value and path is None:
            missing[m.name] = f"no {m.value} value checkpoint"
            continue
        out += ramp_trials(
            "e4",
            m.name,
            path,
            horizon=m.horizon,
            samples=m.samples,
            trials=trials,
            terrain=c,
            duration_s=dur,
            seed=seed,
        )
    return out, missing


def summarise(results: list[dict], timing: list[dict] = ()) -> dict:
    """Per method: falls, normalised and raw cumulative cost, compute times (from
    the ``timing`` pass where given:
    :func:`gcmpc.experiments.trials.timed_compute`)."""
    out = {}
    for m in METHODS:
        rs = [r for r in results if r["method"] == m.name]
        if not rs:
            continue
        ms = [r["metrics"] for r in rs]
        norm = np.array([x["normalised_cost"] for x in ms])
        raw = np.array([x["cumulative_cost"] for x in ms])
        comp = timed_compute(results, list(timing), m.name)
        out[m.name] = {
            "horizon": m.horizon,
            "horizon_s": m.horizon * 0.01,
            "samples": m.samples,
            "trials": len(rs),
            "falls": int(sum(x["fell"] for x in ms)),
            "spins": spins(rs),
            "fall_times_s": [x["fall_time_s"] for x in ms if x["fell"]],
            "normalised_cost_mean": float(norm.mean()),
            "normalised_cost_std": float(norm.std()),
            "cumulative_cost_mean": float(raw.mean()),
            "max_possible_cost": float(ms[0]["max_possible_cost"]),
            "compute": comp,
            "within_cycle": bool(comp["max_ms"] <= 10.0),
            "final_x_m": [x["final_x_m"] for x in ms],
            "paper": m.paper,
        }
    return out


def draw(summary: dict, path: str | os.PathLike, *, missing=()) -> Path:
    """The paper's bar figure: max compute time vs the 10 ms cycle (left) and the
    normalised cumulative cost with falls (right)."""
    from gcmpc.plots import plt, save_figure

    names = [m.name for m in METHODS]
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(11, 4.2))
    x = np.arange(len(names))
    colors = ["C0", "C1", "C2", "C3"]
    for i, n in enumerate(names):
        s = summary.get(n)
        if s is None:
            for ax in (a0, a1):
                ax.text(
                    i, 0.0, "not run", ha="center", va="bottom", fontsize=7, rotation=90
                )
            continue
        c = s["compute"]
        a0.bar(i, c["max_ms"], color=colors[i])
        a0.plot([i, i], [c["p50_ms"], c["max_ms"]], "k-", lw=0.8)
        a0.plot(i, c["p50_ms"], "k_", ms=10)
        a1.bar(
            i,
            s["normalised_cost_mean"],
            yerr=s["normalised_cost_std"],
            color=colors[i],
            capsize=3,
        )
        a1.text(
            i,
            s["normalised_cost_mean"] + s["normalised_cost_std"] + 0.01,
            f"{s['falls']}/{s['trials']} falls",
            ha="center",
            fontsize=8,
        )
    a0.axhline(10.0, color="r", ls="--", label="10 ms control cycle")
    a0.set_ylabel("max compute per cycle (ms); tick: median")
    sources = {s["compute"]["source"] for s in summary.values()}
    a0.set_title("real-timeness (" + ", ".join(sorted(sources)) + ")")
    a0.legend(fontsize=8)
    a1.set_ylabel("normalised cumulative cost (1 = fall at t = 0)")
    a1.set_title("control performance (lower is better)")
    a1.set_ylim(0, 1.1)
    for ax in (a0, a1):
        ax.set_xticks(x)
        ax.set_xticklabels(names, rotation=15, fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("E4: 15 deg ramps up and down, v = 1 m/s, internal dt 2.5 ms")
    fig.tight_layout()
    return save_figure(fig, path)


def report(summary: dict, missing: dict[str, str]) -> list[str]:
    lines = [
        "| method | H (s) | K | trials | falls | spins | normalised cost "
        "(mean +- std) | raw cost | max compute (ms) | mean per-trial max | p50 | "
        "max within 10 ms | paper |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m in METHODS:
        s = summary.get(m.name)
        if s is None:
            why = "no value checkpoint" if m.name in missing else "not run"
            lines.append(
                f"| {m.name} | {m.horizon * 0.01:g} | {m.samples} | - | - | - | "
                f"not run ({why}) | | | | | | {m.paper} |"
            )
            continue
        c = s["compute"]
        lines.append(
            f"| {m.name} | {s['horizon_s']:g} | {s['samples']} | {s['trials']} | "
            f"{s['falls']}/{s['trials']} | {s.get('spins', 0)}/{s['trials']} | "
            f"{s['normalised_cost_mean']:.3f} +- "
            f"{s['normalised_cost_std']:.3f} | {s['cumulative_cost_mean']:.0f} | "
            f"{c['max_ms']:.1f} | {c['mean_max_ms']:.1f} | {c['p50_ms']:.1f} | "
            f"{'yes' if s['within_cycle'] else 'no'} ({c['source']}) | {m.paper} |"
        )
    return lines


__all__ = [
    "METHODS",
    "PAPER",
    "course",
    "course_duration",
    "draw",
    "plan",
    "ramp_trials",
    "report",
    "summarise",
]
