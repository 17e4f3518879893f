"""E3: figure-eight tracking with the learned values (paper Sec. 6.1, right figures).

Two methods, each ``runs`` episodes that differ only in the MPPI seed:

- ``flat``: the lemniscate (r = 2 m, T = 40 s) on flat ground, the flat value,
  H = 40 steps (0.4 s), at speed from t = 0 as the paper's
  (:data:`gcmpc.diablo.scenarios.PAPER_START_S`; ``gcmpc track --task flat``
  starts it from rest);
- ``slope``: the same lemniscate on :class:`gcmpc.diablo.terrain.SlopedField`, the slope
  value (goal ``[v, w, alpha]``), H = 46 steps (0.46 s).

The MPC's internal timestep is the paper's 5 ms (:data:`MODEL_DT`; ``gcmpc
reproduce --e3-model-dt S`` sets another; the shipped values were trained at 10
ms, at which the slope value spun in 2 of 20 runs against 3 of 20 at 5 ms, the
same two runs and the same fall: ``docs/slope_values.md``) and the other MPPI
settings are those the value runs with (its training run's and run settings).
Per run we record the largest per-cycle compute time of the whole control
framework (state conversion, upper layer, MPPI) against the 10 ms cycle, the
tracking error and falls. The paper: max 7.7 ms (flat) and 8.7 ms (slope) over
10 runs, 12-thread C++ on an i9-11900K; here it is Python + MuJoCo's rollout on
one thread per trial, so the times are not on the paper's scale (the plant waits
for the controller: no deadline is enforced).

Figure: per task, the base paths of all runs over the terrain map with the
reference, plan-view snapshots of the robot every 2 s (axle and heading, labelled
with the time) for the first run, and the per-run compute times against 10 ms.
"""

from __future__ import annotations

import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from gcmpc.diablo.scenarios import PAPER_START_S, ReferenceConfig, spins
from gcmpc.diablo.values import load_value
from gcmpc.experiments.trials import Trial, timed_compute
from gcmpc.loop import SimConfig

#: task -> (value name, horizon in control steps)
METHODS: dict[str, tuple[str, int]] = {"flat": ("flat", 40), "slope": ("slope", 46)}
#: the paper's internal step in E3 (s)
MODEL_DT = 0.005
PAPER_MAX_MS = {"flat": 7.7, "slope": 8.7}
PAPER = (
    "follows the figure eight; max compute 7.7 ms (flat), 8.7 ms (slope) over 10 "
    "runs (12-thread C++, i9-11900K), within the 10 ms cycle"
)
HALF_TRACK_M = 0.246


def plan(
    values: dict[str, str | None],
    *,
    runs: int = 10,
    duration_s: float | None = None,
    seed: int = 0,
    model_dt: float | None = MODEL_DT,
) -> tuple[list[Trial], dict[str, str]]:
    """The trials of E3 and the tasks skipped for want of a value.

    Args:
        values: value checkpoint per task ("flat", "slope"); None: missing.
        runs: runs per task (paper: 10).
        duration_s: episode length (None: one lemniscate period, 40 s).
        seed: experiment seed.
        model_dt: the MPC's internal step (s; the paper's :data:`MODEL_DT` by
            default; None: each value's own, the one it was trained at).

    Returns:
        (trials, {task: reason}) for the tasks without a checkpoint.
    """
    ref = ReferenceConfig(start_s=PAPER_START_S)  # the paper's, not the task's
    dur = float(duration_s or ref.T)
    trials, missing = [], {}
    for task, (_, horizon) in METHODS.items():
        path = values.get(task)
        if path is None:
            missing[task] = f"no {task} value checkpoint"
            continue
        ccfg = load_value(path, kind=task).controller
        ccfg = replace(ccfg, horizon=horizon, model_dt=model_dt or ccfg.model_dt)
        sim = SimConfig(duration_s=dur, control_period=ccfg.control_period)
        trials += [
            Trial(
                "e3",
                task,
                i,
                task,
                ccfg,
                sim,
                value_path=str(path),
                reference=ref,
                seed=seed,
            )
            for i in range(runs)
        ]
    return trials, missing


def summarise(results: list[dict], timing: list[dict] = ()) -> dict:
    """Per task: runs, falls, compute-time summary (from the ``timing`` pass where
    given: :func:`gcmpc.experiments.trials.timed_compute`), tracking errors."""
    out = {}
    for task in METHODS:
        rs = [r for r in results if r["method"] == task]
        if not rs:
            continue
        m = [r["metrics"] for r in rs]
        out[task] = {
            "runs": len(rs),
            "falls": int(sum(x["fell"] for x in m)),
            "spins": spins(rs),
            "horizon": METHODS[task][1],
            "compute": timed_compute(results, list(timing), task),
            "rms_error_m": float(np.mean([x["rms_error_m"] for x in m])),
            "max_error_m": float(max(x["max_error_m"] for x in m)),
            "paper_max_ms": PAPER_MAX_MS[task],
            "per_run": [
                {
                    "seed": r["seed"],
                    "fell": r["metrics"]["fell"],
                    "fall_time_s": r["metrics"]["fall_time_s"],
                    "rms_error_m": r["metrics"]["rms_error_m"],
                    "max_abs_yaw_rate": r["metrics"].get("max_abs_yaw_rate"),
                    "max_ms": r["timing"]["compute_ms"]["max"],
                    "p99_ms": r["timing"]["compute_ms"]["p99"],
                }
                for r in rs
            ],
        }
    return out


def draw_snapshots(ax, trace: dict, *, every_s: float = 2.0, color="k") -> None:
    """Plan-view robot snapshots every ``every_s`` seconds: the wheel axle (a bar
    of the wheel track) and a heading arrow, labelled with the time."""
    t, pose = trace["t"], trace["pose"]
    if len(t) == 0:
        return
    for ts in np.arange(0.0, t[-1] + 1e-9, every_s):
        k = int(np.argmin(np.abs(t - ts)))
        x, y, yaw = pose[k]
        dx, dy = -math.sin(yaw) * HALF_TRACK_M, math.cos(yaw) * HALF_TRACK_M
        ax.plot([x - dx, x + dx], [y - dy, y + dy], "-", color=color, lw=2.5)
        ax.annotate(
            "",
            xy=(x + 0.3 * math.cos(yaw), y + 0.3 * math.sin(yaw)),
            xytext=(x, y),
            arrowprops={"arrowstyle": "->", "color": color, "lw": 1.2},
        )
        ax.annotate(
            f"{ts:g} s", (x, y), xytext=(4, 4), textcoords="offset points", fontsize=6
        )


def _terrain(task: str):
    from gcmpc.diablo.terrain import Flat, SlopedField

    return Flat() if task == "flat" else SlopedField()


def draw(results: list[dict], path: str | os.PathLike) -> Path:
    """The E3 figure (PNG): paths over the terrain, snapshots, compute times."""
    from gcmpc.diablo.planner import Lemniscate
    from gcmpc.plots import plt, save_figure

    tasks = [t for t in METHODS if any(r["method"] == t for r in results)]
    fig, axes = plt.subplots(
        2, max(len(tasks), 1), figsize=(6.5 * max(len(tasks), 1), 9), squeeze=False
    )
    ref = ReferenceConfig()
    lem = Lemniscate(r=ref.r, T=ref.T)
    tr = np.linspace(0, ref.T, 800)
    rx, ry = lem.at(tr)[:2]
    for j, task in enumerate(tasks):
        rs = [r for r in results if r["method"] == task]
        ax = axes[0, j]
        x0, x1 = rx.min() - 0.8, rx.max() + 0.8
        y0, y1 = ry.min() - 0.8, ry.max() + 0.8
        if task != "flat":
            gx, gy = np.linspace(x0, x1, 200), np.linspace(y0, y1, 200)
            X, Y = np.meshgrid(gx, gy)
            Z = np.asarray(_terrain(task).height(X, Y))
            im = ax.imshow(
                Z,
                origin="lower",
                extent=(x0, x1, y0, y1),
                cmap="terrain",
                alpha=0.75,
            )
            fig.colorbar(im, ax=ax, shrink=0.7, label="ground height (m)")
        ax.plot(rx, ry, "k--", lw=1.0, label="reference")
        for i, r in enumerate(rs):
            p = r["trace"]["pose"]
            ax.plot(p[:, 0], p[:, 1], color="C3", lw=1.2, alpha=0.9 if i == 0 else 0.35)
            if r["metrics"]["fell"]:
                ax.plot(p[-1, 0], p[-1, 1], "kx", ms=8, mew=2)
        ax.plot([], [], color="C3", label=f"base, {len(rs)} run(s)")
        draw_snapshots(ax, rs[0]["trace"])
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        h = METHODS[task][1]
        ax.set_title(f"{task}: value, H = {h}; snapshots every 2 s (run 0)")
        ax.legend(loc="upper right", fontsize=7)

        ax = axes[1, j]
        idx = np.arange(len(rs))
        mx = [r["timing"]["compute_ms"]["max"] for r in rs]
        p99 = [r["timing"]["compute_ms"]["p99"] for r in rs]
        ax.bar(idx - 0.2, mx, width=0.4, label="max", color="C0")
        ax.bar(idx + 0.2, p99, width=0.4, label="p99", color="C9")
        ax.axhline(10.0, color="r", ls="--", label="10 ms cycle")
        ax.axhline(
            PAPER_MAX_MS[task],
            color="k",
            ls=":",
            label=f"paper max {PAPER_MAX_MS[task]}",
        )
        ax.set_xticks(idx)
        ax.set_xlabel("run")
        ax.set_ylabel("compute per cycle (ms)")
        ax.set_title(f"{task}: compute per run (lock-step, 1 rollout thread)")
        ax.legend(fontsize=7)
    if not tasks:
        axes[0, 0].text(
            0.5, 0.5, "no runs", ha="center", transform=axes[0, 0].transAxes
        )
    fig.suptitle("E3: lemniscate tracking with the learned value")
    fig.tight_layout()
    return save_figure(fig, path)


def report(summary: dict, missing: dict[str, str]) -> list[str]:
    """Markdown lines: our numbers beside the paper's."""
    lines = [
        "| task | H | runs | falls | spins | max compute (ms) | mean of per-run max "
        "| p99 | over 10 ms (cycles) | RMS error (m) | max error (m) | "
        "paper max (ms) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task, s in summary.items():
        c = s["compute"]
        lines.append(
            f"| {task} | {s['horizon']} | {s['runs']} | {s['falls']}/{s['runs']} | "
            f"{s.get('spins', 0)}/{s['runs']} | {c['max_ms']:.1f} | "
            f"{c['mean_max_ms']:.1f} | {c['p99_ms']:.1f} | "
            f"{c['deadline_misses']}/{c['cycles']} | {s['rms_error_m']:.3f} | "
            f"{s['max_error_m']:.3f} | {s['paper_max_ms']} |"
        )
    for task in missing:
        lines.append(
            f"| {task} | {METHODS[task][1]} | - | - | - | not run: no value | "
            f"| | | | | {PAPER_MAX_MS[task]} |"
        )
    return lines


__all__ = ["METHODS", "PAPER", "draw", "draw_snapshots", "plan", "report", "summarise"]
