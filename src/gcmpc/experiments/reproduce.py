"""Run the paper's experiments E1-E5 and write one report beside the paper's numbers.

- E1 / E2: the flat / slope value evaluated on the paper's goal grids
  (:func:`gcmpc.evaluate.run_point`) against plain MPC at the paper's baseline
  horizons. By default the shipped checkpoints are evaluated; ``retrain`` first
  trains them with :func:`gcmpc.train.train` in ``<out>/train-<task>`` (a finished
  or interrupted run there is resumed, not repeated) and adds the learning curve.
- E3: :mod:`gcmpc.experiments.e3`, E4: :mod:`gcmpc.experiments.e4`, E5:
  :mod:`gcmpc.experiments.e5`.

Every episode (grid point or trial) of every section goes through one
:class:`gcmpc.executor.Executor` map, so a Ray cluster can run all of them at
once; each is seeded on its own, so the numbers do not depend on the executor.

Values: ``flat`` (E1, E3 flat), ``slope_dr`` (E2, E3 slope, E4 SHDR, E5: the
sloped-ground value ``gcmpc track`` uses by default), ``slope_nodr`` (E4 SH). E2
and E3 fall back to ``slope_nodr`` when ``slope_dr`` is missing, and the report says
which one ran (the paper does not say whether its E2/E3 value saw randomised
ground; its E4 compares the two). Each is a path
given by the caller or the package's ``gcmpc/diablo/checkpoints/<name>.npz``; a section
whose value is missing says so in the report, with the command that makes it, and
runs only what needs no value (the plain-MPC baselines of E1, E2 and E4).

Output in ``out``: ``report.md`` (Markdown, figures beside it as PNG),
``report.json`` (every number), ``reproduce.toml`` (the resolved settings) and
``episodes/`` (every finished episode, :class:`gcmpc.experiments.cache.EpisodeCache`):
an interrupted run started again with the same ``out`` and settings reruns only the
episodes it had not finished, and a run with more sections or trials reuses the
episodes it shares with an earlier one.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from gcmpc.config import dotted
from gcmpc.diablo.model import DEFAULT_MPC_WARMSTART
from gcmpc.diablo.scenarios import VALUE_TASK
from gcmpc.diablo.task import DEFAULT_TERMINAL_ALPHA
from gcmpc.diablo.values import SHIPPED, run_settings, shipped_value
from gcmpc.executor import Executor, LocalExecutor
from gcmpc.experiments.cache import EpisodeCache
from gcmpc.experiments.e3 import MODEL_DT as E3_MODEL_DT
from gcmpc.machine import cpu_name
from gcmpc.machine import describe as describe_machine
from gcmpc.rundir import defer_sigint
from gcmpc.value import read_checkpoint, value_digest

SECTIONS: tuple[str, ...] = ("e1", "e2", "e3", "e4", "e5")
#: finished episodes under ``out`` (reused by a rerun with the same settings)
EPISODES_DIR = "episodes"
VALUE_NAMES: tuple[str, ...] = SHIPPED
#: how each value is made (for the report of a missing one)
MAKE_VALUE = {
    "flat": "gcmpc train --task flat --out runs/train-flat",
    "slope_dr": "gcmpc train --task slope --dr --out runs/train-slope-dr",
    "slope_nodr": "gcmpc train --task slope --out runs/train-slope-nodr",
}
VALUE_FLAG = {
    "flat": "--value-flat",
    "slope_dr": "--value-slope-dr",
    "slope_nodr": "--value-slope-nodr",
}


@dataclass(frozen=True)
class Budget:
    """How much of each experiment to run.

    Attributes:
        trials: trials per method in E3 and E4 (paper: 10).
        e5_trials: trials per push condition in E5.
        grid_points: E1/E2 grid points (evenly spread subset; None: the full grid).
        grid_episode_s: E1/E2 episode length (paper: 10 s).
        lemniscate_s: E3 episode length (None: one period, 40 s).
        short_course: E4/E5 on the short ramp course (6.5 m instead of 14 m).
        ramp_s: E4/E5 episode length (None: the course at 1 m/s plus 2 s).
        e5_paper_only: only the paper's three push conditions.
        train_episodes: training episodes with ``retrain`` (paper: 150).
        train_episode_s: their length (paper: 10 s).
    """

    trials: int = 10
    e5_trials: int = 3
    grid_points: int | None = None
    grid_episode_s: float = 10.0
    lemniscate_s: float | None = None
    short_course: bool = False
    ramp_s: float | None = None
    e5_paper_only: bool = False
    train_episodes: int = 150
    train_episode_s: float = 10.0

    def __post_init__(self) -> None:
        if self.trials < 1 or self.e5_trials < 1:
            raise ValueError("trials and e5_trials must be >= 1")
        if self.grid_points is not None and self.grid_points < 1:
            raise ValueError("grid_points must be >= 1 (or None: the full grid)")
        for name in ("grid_episode_s", "lemniscate_s", "ramp_s", "train_episode_s"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"budget.{name} must be > 0, got {v}")


FULL = Budget()
#: about 10-15 minutes on 2 cores: 1 trial, 2 grid points of 3 s, short runs
QUICK = Budget(
    trials=1,
    e5_trials=1,
    grid_points=2,
    grid_episode_s=3.0,
    lemniscate_s=4.0,
    short_course=True,
    e5_paper_only=True,
    train_episodes=3,
    train_episode_s=3.0,
)


@dataclass(frozen=True)
class ReproduceConfig:
    """The resolved settings of a reproduce run (written as ``reproduce.toml``)."""

    out_dir: str
    quick: bool = False
    sections: tuple[str, ...] = SECTIONS
    retrain: bool = False
    seed: int = 0
    executor: str = "local"
    #: value checkpoint paths as resolved ("" = missing)
    values: dict[str, str] = field(default_factory=dict)
    budget: Budget = field(default_factory=Budget)
    #: the slope values' terminal-goal slope (ControllerConfig.terminal_alpha)
    terminal_alpha: str = DEFAULT_TERMINAL_ALPHA
    #: the slope values' MPPI temperature (None: their own controller's)
    slope_temperature: float | None = None
    #: E3's MPC internal step (s; by default the paper's)
    e3_model_dt: float = E3_MODEL_DT
    #: every episode's MPC surrogate: MuJoCo's solver warm start or a cold start
    #: each step (ControllerConfig.mpc_warmstart)
    mpc_warmstart: bool = DEFAULT_MPC_WARMSTART
    #: the first 12 hex digits of each value's SHA-256 (without run settings)
    value_digests: dict[str, str] = field(default_factory=dict)
    #: each value's run settings (``gcmpc value --set``), for those that have some
    run_settings: dict[str, dict] = field(default_factory=dict)
    #: an earlier run's report.json whose numbers the report puts beside these
    compare: str = ""


def resolve_values(given: dict[str, str | os.PathLike | None]) -> dict[str, str | None]:
    """The checkpoint of each value name: the given path (which must exist) or the
    shipped one or None."""
    out: dict[str, str | None] = {}
    for name in VALUE_NAMES:
        p = given.get(name)
        if p:
            if not Path(p).is_file():
                raise FileNotFoundError(
                    f"{VALUE_FLAG[name]} {p}: no such file; make it with "
                    f"`{MAKE_VALUE[name]}` (the checkpoint is <out>/value.npz)"
                )
            out[name] = str(p)
        else:
            s = shipped_value(name)
            out[name] = str(s) if s is not None else None
    return out


def missing_note(name: str, *, alt: str | None = None) -> str:
    """Why a section did not run, and how to make the value it needs."""
    what = f"`{name}` (or `{alt}`)" if alt else f"`{name}`"
    return (
        f"no {what} value checkpoint (none shipped as "
        f"`gcmpc/diablo/checkpoints/{name}.npz`, none passed with "
        f"`{VALUE_FLAG[name]}`). "
        f"Make it with `{MAKE_VALUE[name]}` and pass "
        f"`{VALUE_FLAG[name]} runs/.../value.npz`."
    )


# ------------------------------------------------------------------- the jobs


def run_item(item: Any) -> dict:
    """One job of the executor: a :class:`Trial` or an (EvalSpec, point) pair."""
    from gcmpc.experiments.trials import Trial, run_trial

    if isinstance(item, Trial):
        return run_trial(item)
    from gcmpc.evaluate import run_point

    spec, point = item
    return run_point(spec, point, nthread=1)


def _eval_entry(spec, rows: list[dict]) -> dict:
    """A result of :func:`gcmpc.evaluate.evaluate` from its rows."""
    from gcmpc.evaluate import summarise

    return summarise(spec, rows, wall_s=sum(r["wall_s"] for r in rows))


@dataclass
class _Section:
    name: str
    items: list = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    missing: dict[str, str] = field(default_factory=dict)
    context: dict[str, Any] = field(default_factory=dict)


# ------------------------------------------------------------------- E1 / E2


def _grid_section(
    name: str,
    value: str | None,
    budget: Budget,
    *,
    seed: int,
    run_dir: Path | None,
) -> _Section:
    from gcmpc.diablo.training import baseline_controller
    from gcmpc.diablo.values import eval_spec, spec_from_checkpoint
    from gcmpc.evaluate import grid_subset
    from gcmpc.experiments.e1_e2 import EXPERIMENTS

    exp = EXPERIMENTS[name]
    pts = baseline_controller().task(exp.task).eval_goals()
    if budget.grid_points is not None:
        pts = grid_subset(pts, budget.grid_points)
    sec = _Section(name, context={"exp": exp, "points": pts, "run_dir": run_dir})
    common = {"episode_s": budget.grid_episode_s, "seed": seed}
    specs = []
    if value is not None:
        specs.append(
            spec_from_checkpoint(
                value,
                task=exp.task,
                horizon=exp.proposed_horizon,
                label=f"proposed H={exp.proposed_horizon}",
                **common,
            )
        )
    # the plain-MPC baselines run at the internal timestep the values are trained
    # with, so that the methods on a grid differ only in horizon and terminal value
    for h in exp.baseline_horizons:
        ccfg = replace(baseline_controller(), horizon=h)
        specs.append(eval_spec(exp.task, ccfg, **common))
    sec.context["specs"] = specs
    sec.items = [(s, p) for s in specs for p in pts]
    return sec


def _finish_grid(sec: _Section, rows: list[dict], out: Path) -> dict:
    from gcmpc.experiments import e1_e2

    exp, pts = sec.context["exp"], sec.context["points"]
    entries = []
    for i, spec in enumerate(sec.context["specs"]):
        entries.append(_eval_entry(spec, rows[i * len(pts) : (i + 1) * len(pts)]))
    fig = out / f"{sec.name}.png"
    run_dir = sec.context["run_dir"]
    curve = None
    if run_dir is not None:
        # the learning curve, with every grid evaluation as a horizontal line
        summary = e1_e2.summarise(exp, e1_e2.load_run(run_dir), entries)
        e1_e2.draw(summary, fig)
        curve = {
            k: summary["proposed"][k]
            for k in ("episodes", "final_rolling_mean", "falls", "rolling_window")
        }
    else:
        _draw_grid(entries, fig, title=f"{exp.name.upper()}: {exp.task} goal grid")
    return {
        "task": exp.task,
        "paper": exp.paper_result,
        "grid_points": len(pts),
        "episode_s": entries[0]["episode_s"] if entries else None,
        "entries": entries,
        "learning_curve": curve,
        "figure": fig.name,
    }


def _draw_grid(entries: list[dict], path: Path, *, title: str) -> Path:
    from gcmpc.plots import plt, save_figure

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    x = np.arange(len(entries))
    colors = ["C0" if e["value"] else "C7" for e in entries]
    ax.bar(x, [e["mean_reward"] for e in entries], color=colors)
    for i, e in enumerate(entries):
        ax.text(
            i,
            e["mean_reward"],
            f"{e['falls']}/{e['n']} falls",
            ha="center",
            va="top",
            fontsize=7,
            color="w",
        )
    ax.set_xticks(x)
    ax.set_xticklabels([e["label"] for e in entries], fontsize=8, rotation=15)
    ax.set_ylabel("mean cumulative reward on the grid")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path)


def _grid_report(res: dict) -> list[str]:
    lines = [
        f"{res['grid_points']} grid points, {res['episode_s']:g} s episodes, one "
        "episode per point; reward = minus the cumulative cost (a fall charges the "
        "maximum stage cost for the rest of the episode).",
        "",
        "| controller | H | K | mean reward | falls |",
        "|---|---|---|---|---|",
    ]
    for e in res["entries"]:
        lines.append(
            f"| {e['label']} | {e['horizon']} | {e['num_samples']} | "
            f"{e['mean_reward']:.1f} | {e['falls']}/{e['n']} |"
        )
    c = res.get("learning_curve")
    if c:
        lines += [
            "",
            f"Training (`retrain`): {c['episodes']} episodes, last "
            f"{c['rolling_window']}-episode mean reward {c['final_rolling_mean']:.1f},"
            f" {c['falls']} falls.",
        ]
    return lines


# --------------------------------------------------------------------- driver


def _retrain(task: str, horizon: int, budget: Budget, out: Path, seed: int) -> Path:
    from gcmpc.diablo.training import train_recipe
    from gcmpc.rundir import STATE_FILE, VALUE_FILE
    from gcmpc.train import train

    run_dir = out / f"train-{task}"
    cfg = train_recipe(
        task,
        dr=task == "slope",  # as slope_dr, the value it stands in for
        episodes=budget.train_episodes,
        episode_s=budget.train_episode_s,
        seed=seed,
    )
    cfg = replace(cfg, controller=replace(cfg.controller, horizon=horizon))
    train(cfg.make_task(), cfg, run_dir, resume=(run_dir / STATE_FILE).exists())
    return run_dir / VALUE_FILE


def _with_slope_controller(item: Any, changes: dict[str, Any]) -> Any:
    """``item`` with the controller fields ``changes`` if it runs a slope value
    (``terminal_alpha``, ``temperature``: the run settings of ``reproduce``).

    ``item``: a :class:`Trial`, an :class:`EvalSpec` (a grid's method) or a grid
    episode ``(EvalSpec, point)``.
    """
    return _with_controller(item, changes, slope_only=True)


def _with_controller(item: Any, changes: dict[str, Any], *, slope_only: bool) -> Any:
    """``item`` (as :func:`_with_slope_controller`'s) with the controller fields
    ``changes``: if it runs a slope value, or with ``slope_only=False`` whatever
    it runs (plain MPC and the flat value too: ``mpc_warmstart``)."""
    from gcmpc.evaluate import EvalSpec

    if isinstance(item, tuple):
        return (_with_controller(item[0], changes, slope_only=slope_only), *item[1:])
    if isinstance(item, EvalSpec):
        kind = item.task.name
        if slope_only and (item.value_path is None or kind == "flat"):
            return item
        ccfg = replace(item.controller, **changes)
        # the task follows the controller
        task = ccfg.task(kind, slope_goal=item.task.slope_goal)
        return replace(item, controller=ccfg, task=task)
    if slope_only and (item.value_path is None or VALUE_TASK[item.task] == "flat"):
        return item
    return replace(item, controller=replace(item.controller, **changes))


# ------------------------------------------------------------ the sections


@dataclass(frozen=True)
class _Context:
    """What every section's planning and finishing reads."""

    vals: dict[str, str | None]
    budget: Budget
    seed: int
    out: Path
    retrain: bool
    e3_model_dt: float  # ReproduceConfig's, resolved

    @property
    def slope(self) -> str | None:
        """The sloped-ground value: ``slope_dr``, else ``slope_nodr``."""
        return self.vals["slope_dr"] or self.vals["slope_nodr"]

    @property
    def slope_note(self) -> str:
        if self.vals["slope_dr"] is None and self.vals["slope_nodr"] is not None:
            return (
                "`slope_dr` is missing: the value trained without randomisation "
                "(`slope_nodr`) is used instead."
            )
        return (
            "The sloped-ground value here is `slope_dr` (trained with bumpy-ground "
            "randomisation), the one `gcmpc track` uses by default."
        )


def _plan_grid(name: str, ctx: _Context) -> _Section:
    from gcmpc.experiments.e1_e2 import EXPERIMENTS

    exp = EXPERIMENTS[name]
    value = ctx.vals["flat"] if name == "e1" else ctx.slope
    run_dir = None
    budget = ctx.budget
    if ctx.retrain:
        value = str(_retrain(exp.task, exp.proposed_horizon, budget, ctx.out, ctx.seed))
        run_dir = ctx.out / f"train-{exp.task}"
    sec = _grid_section(name, value, budget, seed=ctx.seed, run_dir=run_dir)
    if ctx.retrain:
        sec.notes.append(
            f"Value retrained here: `{run_dir}` ({budget.train_episodes} episodes "
            f"of {budget.train_episode_s:g} s)."
        )
    elif value is None:
        sec.missing["proposed"] = (
            missing_note("flat")
            if name == "e1"
            else missing_note("slope_dr", alt="slope_nodr")
        )
    elif name == "e2":
        sec.notes.append(ctx.slope_note)
    return sec


def _plan_e3(name: str, ctx: _Context) -> _Section:
    from gcmpc.experiments import e3

    trials, miss = e3.plan(
        {"flat": ctx.vals["flat"], "slope": ctx.slope},
        runs=ctx.budget.trials,
        duration_s=ctx.budget.lemniscate_s,
        seed=ctx.seed,
        model_dt=ctx.e3_model_dt,
    )
    sec = _Section(name, items=trials)
    if "flat" in miss:
        sec.missing["flat"] = missing_note("flat")
    if "slope" in miss:
        sec.missing["slope"] = missing_note("slope_dr", alt="slope_nodr")
    else:
        sec.notes.append(ctx.slope_note)
    return sec


def _plan_e4(name: str, ctx: _Context) -> _Section:
    from gcmpc.experiments import e4

    b = ctx.budget
    trials, miss = e4.plan(
        ctx.vals,
        trials=b.trials,
        short=b.short_course,
        duration_s=b.ramp_s,
        seed=ctx.seed,
    )
    sec = _Section(name, items=trials)
    for m in e4.METHODS:
        if m.name in miss:
            sec.missing[m.name] = missing_note(m.value)
    return sec


def _plan_e5(name: str, ctx: _Context) -> _Section:
    from gcmpc.experiments import e5

    b = ctx.budget
    trials, miss = e5.plan(
        ctx.vals,
        trials=b.e5_trials,
        short=b.short_course,
        duration_s=b.ramp_s,
        conditions=e5.PAPER_CONDITIONS if b.e5_paper_only else e5.CONDITIONS,
        seed=ctx.seed,
    )
    sec = _Section(name, items=trials)
    if miss:
        sec.missing["all"] = missing_note("slope_dr")
    return sec


def _finish_grid_section(sec: _Section, rs: list, ctx: _Context) -> dict:
    return _finish_grid(sec, rs, ctx.out)


def _finish_e3(sec: _Section, rs: list, ctx: _Context) -> dict:
    from gcmpc.experiments import e3
    from gcmpc.experiments.trials import strip_traces

    doc: dict[str, Any] = {
        "paper": e3.PAPER,
        "summary": e3.summarise(rs, sec.context.get("timing", [])),
    }
    if rs:
        doc["figure"] = e3.draw(rs, ctx.out / "e3.png").name
    doc["trials"] = strip_traces(rs)
    return doc


def _finish_e4(sec: _Section, rs: list, ctx: _Context) -> dict:
    from gcmpc.experiments import e4
    from gcmpc.experiments.trials import strip_traces

    course = e4.course(short=ctx.budget.short_course)
    doc: dict[str, Any] = {
        "paper": e4.PAPER,
        "summary": e4.summarise(rs, sec.context.get("timing", [])),
        "course_m": course.course_length,
    }
    if rs:
        doc["figure"] = e4.draw(doc["summary"], ctx.out / "e4.png").name
    doc["trials"] = strip_traces(rs)
    return doc


def _finish_e5(sec: _Section, rs: list, ctx: _Context) -> dict:
    from gcmpc.experiments import e4, e5
    from gcmpc.experiments.trials import strip_traces

    start_x = e4.course(short=ctx.budget.short_course).segment_starts["ramp_down"]
    doc: dict[str, Any] = {
        "paper": e5.PAPER,
        "summary": e5.summarise(rs, start_x=start_x),
        "push_start_x_m": start_x,
    }
    if rs:
        doc["figure"] = e5.draw(rs, ctx.out / "e5.png", start_x=start_x).name
    doc["trials"] = strip_traces(rs)
    return doc


def _report_e3(doc: dict) -> list[str]:
    from gcmpc.experiments import e3

    return e3.report(doc["summary"], doc["missing"])


def _report_e4(doc: dict) -> list[str]:
    from gcmpc.experiments import e4

    return [
        f"Course {doc['course_m']:g} m; normalised cost = cumulative cost / "
        "(maximum stage cost x cycles), 1 = a fall at t = 0.",
        "",
        *e4.report(doc["summary"], doc["missing"]),
    ]


def _report_e5(doc: dict) -> list[str]:
    from gcmpc.experiments import e5

    return [
        f"Forward (+x) push on the base from x = {doc['push_start_x_m']:g} m "
        "(top of the descent) for 2 s (a lateral push is held by the wheels' "
        "friction: see `gcmpc.experiments.e5`); recovered = no fall and, over "
        "the last "
        f"{e5.RECOVER_WINDOW_S:g} s, forward speed within "
        f"{e5.RECOVER_TOL:g} m/s of the goal.",
        "",
        *e5.report(doc["summary"], doc["missing"]),
    ]


def _count(n: Any, of: Any) -> str:
    return "-" if n is None else f"{n}/{of}"


def _num(x: Any, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def _grid_headline(doc: dict) -> dict[str, dict[str, str]]:
    return {
        e["label"]: {
            "falls": _count(e.get("falls"), e.get("n")),
            "mean reward": _num(e.get("mean_reward"), ".1f"),
        }
        for e in doc.get("entries", [])
    }


def _summary_headline(
    total: str, counts: dict[str, str], numbers: dict[str, tuple[str, str]]
) -> Callable[[dict], dict[str, dict[str, str]]]:
    """The headline of a trial section: per row of its ``summary``, each of
    ``counts`` (column: key) out of ``total``, then each of ``numbers`` (column:
    (key, format))."""

    def headline(doc: dict) -> dict[str, dict[str, str]]:
        out = {}
        for row, s in doc.get("summary", {}).items():
            cells = {c: _count(s.get(k), s.get(total)) for c, k in counts.items()}
            cells.update({c: _num(s.get(k), f) for c, (k, f) in numbers.items()})
            out[row] = cells
        return out

    return headline


_FALLS_SPINS = {"falls": "falls", "spins": "spins"}
_e3_headline = _summary_headline(
    "runs",
    _FALLS_SPINS,
    {"RMS error (m)": ("rms_error_m", ".3f"), "max error (m)": ("max_error_m", ".3f")},
)
_e4_headline = _summary_headline(
    "trials", _FALLS_SPINS, {"normalised cost": ("normalised_cost_mean", ".3f")}
)
_e5_headline = _summary_headline(
    "trials", {"recovered": "recovered", **_FALLS_SPINS}, {}
)


@dataclass(frozen=True)
class _SectionKind:
    """A section of the report: its title, how it plans its jobs, turns their
    results into its part of ``report.json``, writes that part as Markdown, and
    its headline numbers by row (what ``compare`` puts beside an earlier run's)."""

    title: str
    plan: Callable[[str, _Context], _Section]
    finish: Callable[[_Section, list, _Context], dict]
    report: Callable[[dict], list[str]]
    headline: Callable[[dict], dict[str, dict[str, str]]]


#: The sections of the report, in order: E1/E2 grids, E3-E5 trials.
SECTION_KINDS: dict[str, _SectionKind] = {
    "e1": _SectionKind(
        "E1: flat ground, proposed H = 40 against plain MPC",
        _plan_grid,
        _finish_grid_section,
        _grid_report,
        _grid_headline,
    ),
    "e2": _SectionKind(
        "E2: sloped ground, proposed H = 46 against plain MPC",
        _plan_grid,
        _finish_grid_section,
        _grid_report,
        _grid_headline,
    ),
    "e3": _SectionKind(
        "E3: lemniscate tracking with the learned values",
        _plan_e3,
        _finish_e3,
        _report_e3,
        _e3_headline,
    ),
    "e4": _SectionKind(
        "E4: real-timeness and control performance on the 15 deg ramps",
        _plan_e4,
        _finish_e4,
        _report_e4,
        _e4_headline,
    ),
    "e5": _SectionKind(
        "E5: pushes while descending",
        _plan_e5,
        _finish_e5,
        _report_e5,
        _e5_headline,
    ),
}


def load_earlier(path: str | os.PathLike) -> dict:
    """An earlier run's ``report.json`` (or the folder that holds it), checked."""
    p = Path(path)
    if p.is_dir():
        p = p / "report.json"
    if not p.is_file():
        raise FileNotFoundError(
            f"--compare {path}: no such report; give the report.json of an earlier "
            "`gcmpc reproduce` run, or its output folder"
        )
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"--compare {p}: not JSON ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("sections"), dict):
        raise ValueError(
            f"--compare {p}: not a `gcmpc reproduce` report.json (it has no 'sections')"
        )
    return doc


def _earlier_part(earlier: dict, path: str) -> dict:
    """What the report keeps of an earlier run: where it is, its values and its
    headline numbers by section."""
    cfg = earlier.get("config", {})
    return {
        "path": path,
        "values": cfg.get("values", {}),
        "value_digests": cfg.get("value_digests", {}),
        "run_settings": cfg.get("run_settings", {}),
        "slope_temperature": cfg.get("slope_temperature"),
        "sections": {
            name: SECTION_KINDS[name].headline(doc)
            for name, doc in earlier["sections"].items()
            if name in SECTION_KINDS
        },
    }


def _e3_step_text(cfg: dict) -> str:
    """E3's internal step as a report's config holds it (a report from before the
    setting was recorded ran the paper's 5 ms)."""
    dt = float(cfg.get("e3_model_dt", E3_MODEL_DT))
    if dt == E3_MODEL_DT:
        return f"{dt * 1e3:g} ms (the paper's)"
    return f"{dt * 1e3:g} ms (`--e3-model-dt`)"


def _warmstart_text(cfg: dict) -> str:
    """How a report's MPC surrogate started each step's solve (a report from
    before the setting was recorded ran MuJoCo's warm start, the default before
    package 0.2.0)."""
    if cfg.get("mpc_warmstart", True):
        return "from the last step's accelerations (MuJoCo's warm start" + (
            ", `--mpc-warmstart`)" if "mpc_warmstart" in cfg else ", before 0.2.0)"
        )
    return "cold each step (the default since package 0.2.0)"


def _run_settings_text(table: dict[str, dict]) -> str:
    """Each value's run settings as ``name: field = value, ...; ...`` ("" if none)."""
    return "; ".join(
        f"{k}: " + ", ".join(f"{f} = {v!r}" for f, v in dotted(t).items())
        for k, t in table.items()
    )


def _compare_lines(now: dict, earlier: dict) -> list[str]:
    """A table of this section's headline numbers, the earlier run's in brackets."""
    rows = list(now) + [r for r in earlier if r not in now]
    cols: list[str] = []
    for part in (now, earlier):
        for r in part.values():
            cols += [c for c in r if c not in cols]
    lines = [
        "| " + " | ".join(["", *cols]) + " |",
        "|" + "---|" * (len(cols) + 1),
    ]
    for r in rows:
        a, b = now.get(r, {}), earlier.get(r, {})
        cells = []
        for c in cols:
            x, y = a.get(c, "-"), b.get(c)
            cells.append(x if y is None else f"{x} ({y})")
        lines.append("| " + " | ".join([r, *cells]) + " |")
    return lines


def value_digests(values: dict[str, str | None]) -> dict[str, str]:
    """The first 12 hex digits of each value checkpoint's SHA-256 (a report says
    which value ran, not only which path): :func:`gcmpc.value.value_digest`, the
    file's bytes without its run settings, which the report's controller lines
    give."""
    return {name: value_digest(p)[:12] for name, p in values.items() if p}


def values_run_settings(values: dict[str, str | None]) -> dict[str, dict]:
    """Each value checkpoint's run settings (:func:`gcmpc.diablo.values.run_settings`),
    for those that have some."""
    out = {}
    for name, p in values.items():
        if p:
            table = run_settings(read_checkpoint(p)[1])
            if table:
                out[name] = table
    return out


def reproduce(
    out: str | os.PathLike,
    *,
    budget: Budget = FULL,
    quick: bool = False,
    sections: tuple[str, ...] = SECTIONS,
    values: dict[str, str | os.PathLike | None] | None = None,
    retrain: bool = False,
    seed: int = 0,
    executor: Executor | None = None,
    progress: Callable[[int, int], None] | None = None,
    terminal_alpha: str | None = None,
    slope_temperature: float | None = None,
    e3_model_dt: float | None = None,
    mpc_warmstart: bool | None = None,
    compare: str | os.PathLike | None = None,
    retime: bool = False,
) -> dict:
    """Run the experiments and write ``report.md``, ``report.json``,
    ``reproduce.toml`` and the figures into ``out``.

    Args:
        out: output folder (created).
        budget: trials and episode lengths (:data:`FULL`, :data:`QUICK`, ...).
        quick: recorded in the report (the budget is what counts).
        sections: which of "e1".."e5" to run.
        values: checkpoint paths by value name (missing: the shipped ones).
        retrain: train the E1/E2 values first (:func:`gcmpc.train.train`).
        seed: the experiment seed.
        executor: where the episodes run (default: local processes, all cores).
        progress: ``progress(done, total)`` after each episode.
        terminal_alpha: for every episode with a slope value (E2, E3 slope, E4
            Proposed, E5): ``ControllerConfig.terminal_alpha``
            ("goal": the planned goal slope, as the paper; "state": the slope
            under each rollout's final position; None: the controller's default,
            :data:`gcmpc.diablo.task.DEFAULT_TERMINAL_ALPHA`).
        slope_temperature: for the same episodes, MPPI's softmax temperature
            (``ControllerConfig.temperature``; None: the value's training
            controller's, 10; ``docs/slope_values.md``).
        e3_model_dt: E3's MPC internal step (s; None: the paper's 5 ms,
            :data:`gcmpc.experiments.e3.MODEL_DT`).
        mpc_warmstart: for every episode, whether the MPC surrogate's solver
            starts each step from the last step's accelerations (MuJoCo's warm
            start, as the report's tables ran before package 0.2.0;
            ``ControllerConfig.mpc_warmstart``; None: the controller's default,
            :data:`gcmpc.diablo.model.DEFAULT_MPC_WARMSTART`).
        compare: an earlier run's ``report.json`` (or its folder): each section
            then gets a table of its headline numbers with the earlier run's
            beside them (:func:`load_earlier`; checked before anything runs).
        retime: run the timing pass again even where this machine's is cached
            (a machine's speed drifts, and one CPU name covers machines of
            different speeds); the cached compute times are replaced.

    Returns:
        The report as a dict (what ``report.json`` holds).
    """
    from gcmpc.config import atomic_write_text, to_dict, write_config
    from gcmpc.experiments.trials import Trial

    bad = [s for s in sections if s not in SECTIONS]
    if bad or not sections:
        raise ValueError(
            f"unknown section(s) {bad or sections}; choose from {', '.join(SECTIONS)}"
        )
    from gcmpc.diablo.controller import ControllerConfig

    changes: dict[str, Any] = {}
    if terminal_alpha is not None:
        ControllerConfig(terminal_alpha=terminal_alpha)  # the one check of the value
        changes["terminal_alpha"] = terminal_alpha
    if slope_temperature is not None:
        ControllerConfig(temperature=slope_temperature)  # the one check of it
        changes["temperature"] = float(slope_temperature)
    if e3_model_dt is not None:
        ControllerConfig(model_dt=e3_model_dt)  # the one check of it
    vals = resolve_values(values or {})
    earlier = load_earlier(compare) if compare else None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    own_executor = executor is None
    executor = executor or LocalExecutor()
    cfg = ReproduceConfig(
        out_dir=str(out),
        quick=quick,
        sections=tuple(sections),
        retrain=retrain,
        seed=seed,
        executor=executor.name,
        values={k: v or "" for k, v in vals.items()},
        budget=budget,
        terminal_alpha=terminal_alpha or DEFAULT_TERMINAL_ALPHA,
        slope_temperature=changes.get("temperature"),
        e3_model_dt=e3_model_dt or E3_MODEL_DT,
        mpc_warmstart=(
            DEFAULT_MPC_WARMSTART if mpc_warmstart is None else bool(mpc_warmstart)
        ),
        value_digests=value_digests(vals),
        run_settings=values_run_settings(vals),
        compare=str(compare or ""),
    )
    write_config(out / "reproduce.toml", cfg)
    t0 = time.perf_counter()

    ctx = _Context(
        vals=vals,
        budget=budget,
        seed=seed,
        out=out,
        retrain=retrain,
        e3_model_dt=cfg.e3_model_dt,
    )
    secs: dict[str, _Section] = {
        name: SECTION_KINDS[name].plan(name, ctx)
        for name in SECTIONS
        if name in sections
    }

    # the run's controller changes: the slope values' run settings, and the
    # solver's start for every episode
    every = {} if mpc_warmstart is None else {"mpc_warmstart": cfg.mpc_warmstart}

    def changed(it: Any) -> Any:
        if changes:
            it = _with_slope_controller(it, changes)
        return _with_controller(it, every, slope_only=False) if every else it

    if changes or every:
        for sec in secs.values():
            sec.items = [changed(it) for it in sec.items]
            if "specs" in sec.context:
                sec.context["specs"] = [changed(sp) for sp in sec.context["specs"]]
    # one map over every episode of every section not already in the cache
    items = [it for s in secs.values() for it in s.items]
    cache = EpisodeCache(out / EPISODES_DIR)
    results: list[Any] = [cache.get(it) for it in items]
    # trial 0 of every method first, then trial 1, ...: a run stopped part-way has
    # kept a balanced share of every method, which a rerun with fewer --trials uses
    todo = sorted(
        (i for i, r in enumerate(results) if r is None),
        key=lambda i: items[i].index if isinstance(items[i], Trial) else 0,
    )
    timing_jobs = _timing_jobs(secs)
    n_all = len(items) + sum(len(v) for v in timing_jobs.values())
    done = [len(items) - len(todo)]
    if progress is not None and items:
        progress(done[0], n_all)

    def tick() -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0], n_all)

    def on_result(j: int, r: Any) -> None:
        cache.put(items[todo[j]], r)
        tick()

    try:
        if todo:
            fresh = executor.map(
                run_item, [items[i] for i in todo], on_result=on_result
            )
            for i, r in zip(todo, fresh, strict=True):
                results[i] = r
    finally:
        if own_executor:
            executor.close()
    timing = _timing_pass(timing_jobs, cache, tick, retime=retime)

    # the report (figures, report.json, report.md) as one piece: a stop that lands
    # meanwhile, e.g. in a figure's first import (which fails as an ImportError,
    # not as the stop), waits until it is written
    with defer_sigint():
        report: dict[str, Any] = {
            "config": to_dict(cfg),
            "machine": describe_machine(),
            "sections": {},
            "episodes_reused": len(items) - len(todo),
            "timing_pass": timing_provenance(timing),
        }
        if earlier is not None:
            report["earlier"] = _earlier_part(earlier, str(compare))
        k = 0
        for name, sec in secs.items():
            rs = results[k : k + len(sec.items)]
            k += len(sec.items)
            doc: dict[str, Any] = {"missing": sec.missing, "notes": sec.notes}
            sec.context["timing"] = timing.get(name, [])
            doc.update(SECTION_KINDS[name].finish(sec, rs, ctx))
            doc["episodes"] = len(rs)
            report["sections"][name] = doc
        report["wall_s"] = time.perf_counter() - t0
        atomic_write_text(out / "report.json", json.dumps(report, indent=2) + "\n")
        atomic_write_text(out / "report.md", markdown(report))
    report["files"] = {
        "report": str(out / "report.md"),
        "json": str(out / "report.json"),
        "config": str(out / "reproduce.toml"),
    }
    return report


#: sections whose compute columns come from a timing pass
TIMED_SECTIONS = ("e3", "e4")


def _timing_jobs(secs: dict) -> dict[str, list]:
    """The timing pass by section: trial 0 of every method of the timed sections
    (:func:`gcmpc.experiments.trials.timing_trials`)."""
    from gcmpc.experiments.trials import timing_trials

    return {
        name: timing_trials(sec.items)
        for name, sec in secs.items()
        if name in TIMED_SECTIONS and sec.items
    }


def timing_key(trial: Any) -> tuple:
    """A timing-pass trial's cache entry: the trial and the machine that times it
    (CPU name and core count), since a compute time is of one machine."""
    return (trial, {"timed_on": cpu_name(), "cores": os.cpu_count()})


def _timing_pass(
    jobs: dict[str, list],
    cache: EpisodeCache,
    tick: Callable[[], None],
    *,
    retime: bool = False,
) -> dict[str, list[dict]]:
    """Run the timing pass one trial at a time in this process, with the rollouts
    on all cores, after every other episode has ended: the compute times the
    report quotes (the lock-step trials run one rollout thread each, side by
    side). Cached like every episode, but keyed by the machine too
    (:func:`timing_key`): a run on another machine times them again, where it
    reuses the lock-step episodes; ``retime`` times them again here too. Each run
    records when and on what it was timed (``timing.timed``)."""
    out: dict[str, list[dict]] = {}
    for name, trials in jobs.items():
        out[name] = []
        for t in trials:
            key = timing_key(t)
            r = None if retime else cache.get(key)
            if r is None:
                r = run_item(t)
                r["timing"]["timed"] = {
                    "at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                    "machine": describe_machine(),
                }
                cache.put(key, r)
            out[name].append(r)
            tick()
    return out


def _simd_text(machine: dict) -> str:
    """NumPy's SIMD kernels of a :func:`gcmpc.machine.describe` record."""
    return "/".join(machine.get("numpy_simd", [])) or "baseline"


def timing_provenance(timing: dict[str, list[dict]]) -> dict:
    """When and on what the timing pass's runs were timed: ``runs``, the dates
    (``first``, ``last``), the machines (CPU, NumPy's SIMD kernels, MuJoCo's stage
    timers) and how many runs predate that record (``unrecorded``)."""
    stamps = [r["timing"].get("timed") for rs in timing.values() for r in rs]
    known = [s for s in stamps if s]
    machines = sorted(
        {
            (
                s["machine"]["cpu"],
                _simd_text(s["machine"]),
                bool(s["machine"].get("mujoco_timers")),
            )
            for s in known
        }
    )
    return {
        "runs": len(stamps),
        "first": min((s["at"] for s in known), default=None),
        "last": max((s["at"] for s in known), default=None),
        "machines": [
            {"cpu": c, "numpy_simd": simd, "mujoco_timers": timers}
            for c, simd, timers in machines
        ],
        "unrecorded": len(stamps) - len(known),
    }


def _same_motion(x: Any) -> list[bool]:
    """Every ``same_motion`` flag in a report (one per timed method)."""
    if isinstance(x, dict):
        own = [bool(x["same_motion"])] if "same_motion" in x else []
        return own + [f for v in x.values() for f in _same_motion(v)]
    if isinstance(x, list):
        return [f for v in x for f in _same_motion(v)]
    return []


def _same_motion_text(report: dict) -> str:
    """Whether the timing runs moved exactly as their trials, said as it is."""
    flags = _same_motion(report.get("sections", {}))
    if all(flags):
        return "the timing pass moves exactly as its trial (`compute.same_motion`)"
    return (
        f"the timing pass moved exactly as its trial for {sum(flags)} of "
        f"{len(flags)} methods (`compute.same_motion`), as when the trials ran on a "
        "machine whose NumPy rounds differently (other SIMD kernels), which moves a "
        "run otherwise after a few seconds; the compute columns are then of the "
        "timing run's own motion"
    )


def _timing_text(tp: dict | None) -> str:
    """The report's line on its timing pass."""
    if not tp or not tp.get("runs"):
        return "none (no timed section)"
    parts = []
    if tp["first"]:
        when = tp["first"]
        if tp["last"] != tp["first"]:
            when = f"{tp['first']} to {tp['last']}"
        where = "; ".join(
            f"{m['cpu']} (NumPy SIMD {m['numpy_simd']}, MuJoCo's stage timers "
            f"{'on' if m['mujoco_timers'] else 'off'})"
            for m in tp["machines"]
        )
        parts.append(f"{tp['runs'] - tp['unrecorded']} run(s) timed {when} on {where}")
    if tp["unrecorded"]:
        parts.append(
            f"{tp['unrecorded']} run(s) from an earlier report on a machine of this "
            "CPU name, time and speed not recorded (`--retime` times them again)"
        )
    return "; ".join(parts)


# ------------------------------------------------------------------- markdown


def markdown(report: dict) -> str:
    """The report as Markdown (figures linked by file name)."""
    from gcmpc.config import to_dict

    cfg = report["config"]
    b = cfg["budget"]
    mach = report["machine"]
    kind = (
        "full"
        if b == to_dict(FULL)
        else "quick"
        if cfg["quick"]
        else "custom budget (see below)"
    )
    reused = report.get("episodes_reused", 0)
    digests = cfg.get("value_digests", {})
    earlier = report.get("earlier")
    lines = [
        "# gcmpc: the paper's experiments, our numbers beside the paper's",
        "",
        f"- run: {kind}; sections "
        f"{', '.join(cfg['sections'])}; seed {cfg['seed']}; executor "
        f"{cfg['executor']}; wall time {report['wall_s'] / 60:.1f} min"
        + (f" ({reused} episode(s) reused from `{EPISODES_DIR}/`)" if reused else ""),
        f"- machine: {mach['cpu']}, {mach['cores']} CPUs, {mach['platform']}, "
        f"Python {mach['python']}; NumPy {mach['numpy']} (SIMD "
        f"{_simd_text(mach)}), MuJoCo {mach['mujoco']}",
        f"- budget: {b['trials']} trial(s) per method (E3, E4), {b['e5_trials']} per "
        f"push condition (E5); E1/E2 grid: "
        f"{b['grid_points'] or 'full'} point(s) x {b['grid_episode_s']:g} s",
        "- slope values' terminal goal slope: "
        + (
            # a report from before the setting was recorded ran the paper's form
            "the upper layer's (`--terminal-alpha goal`, as the paper)"
            if cfg.get("terminal_alpha", "goal") == "goal"
            else "the ground's under each rollout's final position "
            "(`--terminal-alpha state`)"
        ),
        "- slope values' MPPI temperature: "
        + (
            "their own controller's (training run and run settings)"
            if cfg.get("slope_temperature") is None
            else f"{float(cfg['slope_temperature']):g} (`--slope-temperature`)"
        ),
        "- timing pass: " + _timing_text(report.get("timing_pass")),
        "- E3's MPC internal step: " + _e3_step_text(cfg),
        "- the MPC surrogate's constraint solve: " + _warmstart_text(cfg),
        "- values' run settings (`gcmpc value`): "
        + (
            _run_settings_text(cfg.get("run_settings", {}))
            or "none (each runs as trained)"
        ),
        "- values: "
        + "; ".join(
            (f"{k}: `{v}`" + (f" (sha256 {digests[k]})" if k in digests else ""))
            if v
            else f"{k}: missing"
            for k, v in cfg["values"].items()
        ),
        "",
        "Compute times are of the whole control framework per 10 ms cycle (state "
        "conversion, upper layer, MPPI), from a timing pass: trial 0 of each "
        "method run again on its own after all other episodes, on the machine "
        "above (episodes reused from another machine are timed again), with "
        "MuJoCo's rollouts on all of its cores, in lock-step (the plant waits "
        "for the controller; `gcmpc track --realtime` runs the other way). The "
        "quality columns come from the trials, which run one rollout thread each, "
        "side by side; their own compute times are kept in `report.json` "
        f"(`compute.lockstep`); {_same_motion_text(report)}. The paper's are "
        "12-thread C++ on an i9-11900K; "
        "compare the methods' ratios, not the absolute times. A quick run (1 "
        "trial, short episodes, few grid points) shows that everything runs, not "
        "the paper's statistics.",
        "",
    ]
    if earlier:
        ev = earlier.get("values", {})
        ed = earlier.get("value_digests", {})
        lines += [
            f"Beside each section's numbers, in brackets, those of an earlier run "
            f"(`{earlier['path']}`; values: "
            + "; ".join(
                f"{k}: `{v}`" + (f" (sha256 {ed[k]})" if k in ed else "")
                for k, v in ev.items()
                if v
            )
            + "; run settings: "
            + (_run_settings_text(earlier.get("run_settings") or {}) or "none")
            + (
                f"; slope values at temperature {float(earlier['slope_temperature']):g}"
                if earlier.get("slope_temperature") is not None
                else ""
            )
            + ").",
            "",
        ]
    for name, doc in report["sections"].items():
        kind = SECTION_KINDS[name]
        lines += [f"## {kind.title}", "", f"**Paper:** {doc['paper']}.", ""]
        for why in doc["missing"].values():
            lines += [f"> **Not run:** {why}", ""]
        for note in doc["notes"]:
            lines += [f"> {note}", ""]
        body = kind.report(doc)
        lines += body + [""]
        if earlier and name in earlier["sections"]:
            lines += [
                "Against the earlier run (its numbers in brackets):",
                "",
                *_compare_lines(kind.headline(doc), earlier["sections"][name]),
                "",
            ]
        if doc.get("figure"):
            lines += [f"![{name}]({doc['figure']})", ""]
    return "\n".join(lines).rstrip() + "\n"


__all__ = [
    "FULL",
    "QUICK",
    "SECTIONS",
    "Budget",
    "ReproduceConfig",
    "load_earlier",
    "markdown",
    "reproduce",
    "resolve_values",
    "run_item",
    "timing_key",
    "value_digests",
]
