"""E5: robustness to pushes while descending (paper Sec. 6.3).

Same course and settings as E4 (15 deg ramps, v = 1 m/s, w = 0, internal dt
2.5 ms, 30 rollouts) with the value trained with domain randomisation (the
paper's Proposed (SHDR)). A constant force on the base's centre of mass starts
when the base passes the top of the down ramp and lasts 2 s. Direction: forward,
world +x, the direction of travel and of the descent (the paper pushes "the base
link" without saying which way). A lateral push was tried first: with this model a
40 N lateral force on the centre of mass is mostly held by the wheels' lateral
friction (3 deg of yaw and 3 cm of drift, in a check on the short course with an
untrained value), so it separates nothing; the same check with a forward push made
the H = 0.24 s controller turn round and not get back to speed, while H = 0.4 s
came back, which is what the paper's figures describe ("pushed and rotates,
regains its posture").

Conditions: H = 0.4 s (40 steps) at 20 N and 40 N, and H = 0.24 s (24 steps) with
the same value at 40 N (the paper's three), plus, unless told otherwise, H = 0.24 s
at 20 N and H = 0.24 s at 40 N started at rest on the plateau (0.5 m past its
start, the reference too), so that a controller that does not get up the first
ramp is still pushed on the descent. Each is run ``trials`` times (MPPI seeds).

Recovered: the robot did not fall and, over the episode's last second, its forward
speed is within 0.3 m/s of the goal speed of the upper layer (it is back to
driving along the reference). The paper: H = 0.4 s recovers from 20 N and 40 N;
H = 0.24 s at 40 N falls.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcmpc.checks import one_of
from gcmpc.diablo.scenarios import spins
from gcmpc.experiments import e4
from gcmpc.experiments.trials import Trial
from gcmpc.loop import Push

PUSH_S = 2.0
RECOVER_WINDOW_S = 1.0
RECOVER_TOL = 0.3


#: where a condition's trials start: the course's start (the paper's), or at
#: rest on the plateau, PLATEAU_START_M past its start, for a controller that
#: does not get up the first ramp (``docs/results.md``)
STARTS = ("course", "plateau")
PLATEAU_START_M = 0.5


@dataclass(frozen=True)
class Condition:
    horizon: int
    force_n: float
    paper: str
    start: str = "course"

    def __post_init__(self) -> None:
        one_of("E5 condition start", self.start, STARTS)

    @property
    def name(self) -> str:
        where = "" if self.start == "course" else f", from the {self.start}"
        return f"H={self.horizon * 0.01:g} s, {self.force_n:g} N{where}"

    def start_x(self, course) -> float:
        """x (m) along ``course`` where this condition's trials start."""
        if self.start == "course":
            return 0.0
        return course.segment_starts["plateau"] + PLATEAU_START_M


CONDITIONS: tuple[Condition, ...] = (
    Condition(40, 20.0, "recovers"),
    Condition(40, 40.0, "recovers (pushed and rotated, regains posture)"),
    Condition(24, 40.0, "falls"),
    Condition(24, 20.0, "not reported"),
    # the paper's H = 0.24 s at 40 N, pushed where the paper pushes it, for a
    # value that at H = 0.24 s does not climb the first ramp
    Condition(24, 40.0, "falls", start="plateau"),
)
PAPER_CONDITIONS = CONDITIONS[:3]
PAPER = "H=0.4 s recovers from 20 N and 40 N; H=0.24 s at 40 N falls"


def plan(
    values: dict[str, str | None],
    *,
    trials: int = 3,
    short: bool = False,
    duration_s: float | None = None,
    conditions: tuple[Condition, ...] = CONDITIONS,
    seed: int = 0,
) -> tuple[list[Trial], dict[str, str]]:
    """The trials of E5 (none without the DR slope value)."""
    path = values.get("slope_dr")
    if path is None:
        return [], {c.name: "no slope_dr value checkpoint" for c in conditions}
    c = e4.course(short=short)
    start_x = c.segment_starts["ramp_down"]
    out = []
    for cond in conditions:
        x0 = cond.start_x(c)
        # the rest of the course from the start, at the reference speed, + 2 s
        dur = float(duration_s or e4.course_duration(c) - x0 / e4.SPEED)
        push = Push(force=(cond.force_n, 0.0, 0.0), duration_s=PUSH_S, start_x=start_x)
        out += e4.ramp_trials(
            "e5",
            cond.name,
            path,
            horizon=cond.horizon,
            samples=30,
            trials=trials,
            terrain=c,
            duration_s=dur,
            push=push,
            seed=seed,
            start_x=x0,
        )
    return out, {}


def push_window(trace: dict, start_x: float) -> tuple[float, float] | None:
    """(start, end) of the push in seconds, from the trace (as the sim starts it:
    the first cycle whose base x is past ``start_x``)."""
    t, x = trace["t"], trace["pose"][:, 0]
    hit = np.nonzero(x >= start_x)[0]
    if len(hit) == 0:
        return None
    t0 = float(t[hit[0]])
    return t0, t0 + PUSH_S


def outcome(result: dict, start_x: float) -> dict:
    """Recovered or fell, and how far the push moved the robot."""
    tr, m = result["trace"], result["metrics"]
    t, pose, actual, goals = tr["t"], tr["pose"], tr["actual"], tr["goals"]
    win = push_window(tr, start_x)
    late = t >= t[-1] - RECOVER_WINDOW_S + 1e-9
    speed_err = float(np.mean(np.abs(actual[late, 0] - goals[late, 0])))
    after = t >= win[0] if win else np.zeros(len(t), bool)
    yaw = np.unwrap(pose[:, 2])
    yaw_dev = float(np.degrees(np.max(np.abs(yaw[after])))) if after.any() else 0.0
    pushed = bool(win and t[-1] >= win[0])
    return {
        "fell": m["fell"],
        "fall_time_s": m["fall_time_s"],
        "pushed": pushed,
        "push_started_s": win[0] if win else None,
        "push_completed": bool(win and t[-1] >= win[1]),
        "recovered": bool(pushed and not m["fell"] and speed_err <= RECOVER_TOL),
        "final_speed_error": speed_err,
        "max_yaw_after_push_deg": yaw_dev,
        "max_lateral_m": float(np.max(np.abs(pose[:, 1]))),
        "final_lateral_m": float(pose[-1, 1]),
        "final_x_m": m["final_x_m"],
        "max_abs_yaw_rate": m.get("max_abs_yaw_rate"),
    }


def summarise(results: list[dict], *, start_x: float) -> dict:
    out = {}
    for cond in CONDITIONS:
        rs = [r for r in results if r["method"] == cond.name]
        if not rs:
            continue
        oc = [outcome(r, start_x) for r in rs]
        out[cond.name] = {
            "horizon": cond.horizon,
            "force_n": cond.force_n,
            "trials": len(rs),
            "recovered": int(sum(o["recovered"] for o in oc)),
            "falls": int(sum(o["fell"] for o in oc)),
            "spins": spins(rs),
            "pushed": int(sum(o["pushed"] for o in oc)),
            "push_completed": int(sum(o["push_completed"] for o in oc)),
            "per_trial": oc,
            "paper": cond.paper,
        }
    return out


def draw(results: list[dict], path: str | os.PathLike, *, start_x: float) -> Path:
    """Trajectory plots, one row per condition: path in the plane, yaw and forward
    speed over time, the push window shaded."""
    from gcmpc.plots import plt, save_figure

    conds = [c for c in CONDITIONS if any(r["method"] == c.name for r in results)]
    n = max(len(conds), 1)
    fig, axes = plt.subplots(n, 3, figsize=(15, 2.8 * n), squeeze=False)
    for i, cond in enumerate(conds):
        rs = [r for r in results if r["method"] == cond.name]
        a0, a1, a2 = axes[i]
        for j, r in enumerate(rs):
            tr = r["trace"]
            t, pose = tr["t"], tr["pose"]
            win = push_window(tr, start_x)
            on = (t >= win[0]) & (t < win[1]) if win else np.zeros(len(t), bool)
            alpha = 1.0 if j == 0 else 0.4
            a0.plot(pose[:, 0], pose[:, 1], "C0", lw=1.2, alpha=alpha)
            a0.plot(pose[on, 0], pose[on, 1], "C3", lw=2.0, alpha=alpha)
            yaw = np.degrees(np.unwrap(pose[:, 2]))
            a1.plot(t, yaw, "C0", lw=1.2, alpha=alpha)
            a2.plot(t, tr["actual"][:, 0], "C0", lw=1.2, alpha=alpha)
            a2.plot(t, tr["goals"][:, 0], "k--", lw=0.8, alpha=alpha)
            if r["metrics"]["fell"]:
                a0.plot(pose[-1, 0], pose[-1, 1], "kx", ms=9, mew=2)
                for ax, yv in ((a1, yaw[-1]), (a2, tr["actual"][-1, 0])):
                    ax.plot(t[-1], yv, "kx", ms=9, mew=2)
            if win and j == 0:
                for ax in (a1, a2):
                    ax.axvspan(*win, color="C3", alpha=0.15)
        a0.axvline(start_x, color="C3", ls=":", lw=1)
        a0.set_ylabel("y (m)")
        a0.set_title(f"{cond.name}: path (red: pushed)", fontsize=9)
        a1.set_ylabel("yaw (deg)")
        a1.set_title("heading (shaded: push)", fontsize=9)
        a2.set_ylabel("v (m/s)")
        a2.set_title("forward speed (dashed: goal)", fontsize=9)
        for ax in (a0, a1, a2):
            ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("x (m)")
    axes[-1, 1].set_xlabel("t (s)")
    axes[-1, 2].set_xlabel("t (s)")
    fig.suptitle(
        "E5: forward (+x) push on the base for 2 s from the top of the descent"
    )
    fig.tight_layout()
    return save_figure(fig, path)


def yaw_cell(deg: float) -> str:
    """A yaw in degrees, with the turns it makes once it passes a whole turn (a
    spin's unwrapped yaw sums every revolution)."""
    return f"{deg:.0f}" if deg < 360.0 else f"{deg:.0f} ({deg / 360.0:.1f} turns)"


def report(summary: dict, missing: dict[str, str]) -> list[str]:
    lines = [
        "| condition | trials | pushed (full 2 s) | recovered | falls | spins | "
        "max yaw after push (deg) | max lateral (m) | paper |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for cond in CONDITIONS:
        s = summary.get(cond.name)
        if s is None:
            if cond.name in missing:
                lines.append(
                    f"| {cond.name} | - | - | not run (no value checkpoint) | | | | "
                    f"| {cond.paper} |"
                )
            continue
        oc = s["per_trial"]
        lines.append(
            f"| {cond.name} | {s['trials']} | {s['pushed']} "
            f"({s['push_completed']}) | {s['recovered']}/{s['trials']} | "
            f"{s['falls']}/{s['trials']} | {s.get('spins', 0)}/{s['trials']} | "
            f"{yaw_cell(max(o['max_yaw_after_push_deg'] for o in oc))} | "
            f"{max(o['max_lateral_m'] for o in oc):.2f} | {cond.paper} |"
        )
    return lines


__all__ = [
    "CONDITIONS",
    "PAPER",
    "PAPER_CONDITIONS",
    "PLATEAU_START_M",
    "STARTS",
    "draw",
    "plan",
    "report",
]
