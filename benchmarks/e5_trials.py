"""More trials of one E5 push condition, at several MPPI temperatures: the trials
``gcmpc reproduce`` runs (same seeds for the same indices, lock-step), beyond its
3, each judged by E5's recovery test (``gcmpc.experiments.e5.outcome``).

One JSON line per trial to ``--out`` (appended as each finishes, so an interrupted
run keeps what it did) and a summary per temperature at the end.

    python benchmarks/e5_trials.py --condition "H=0.4 s, 40 N" --temperatures 10,20 \
        --first 3 --last 7 --out runs/e5-40N.jsonl [--value slope_dr] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from gcmpc.diablo.values import shipped_value
from gcmpc.executor import LocalExecutor
from gcmpc.experiments import e4, e5
from gcmpc.experiments.trials import run_trial


def run_logged(
    jobs: list, out: Path, workers: int, row: Callable[[Any, dict], dict], fn=run_trial
) -> list[dict]:
    """Run ``jobs`` (``fn(job)``, a trial by default) over ``workers`` processes;
    each finished one's ``row(job, result)`` is appended to ``out`` as a JSON line
    at once (an interrupted run keeps what it did). Returns the rows."""
    rows: list[dict] = []
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("a") as f:

        def done(i: int, result: dict) -> None:
            rows.append(row(jobs[i], result))
            f.write(json.dumps(rows[-1]) + "\n")
            f.flush()

        with LocalExecutor(workers) as ex:
            ex.map(fn, jobs, on_result=done)
    return rows


def variants(trials: list, temps: list[float], model_dt: float | None) -> list:
    """Each trial at each temperature, at ``model_dt`` (the MPC's internal step,
    s) where given, else at the experiment's own."""
    step = {} if model_dt is None else {"model_dt": model_dt}
    return [
        replace(t, controller=replace(t.controller, temperature=temp, **step))
        for temp in temps
        for t in trials
    ]


def add_model_dt(ap: argparse.ArgumentParser, default_s: float) -> None:
    """The ``--model-dt`` option: the MPC's internal step for every trial."""
    ap.add_argument(
        "--model-dt",
        type=float,
        default=None,
        help=f"the MPC's internal step (s; default: the experiment's, {default_s:g})",
    )


def check(temps: list[float], args: argparse.Namespace) -> None:
    """Refuse temperatures <= 0, a bad index range and a bad internal step."""
    if not temps or min(temps) <= 0 or not 0 <= args.first <= args.last:
        raise SystemExit("need temperatures > 0 and 0 <= --first <= --last")
    if args.model_dt is not None and not 0 < args.model_dt <= 0.01:
        raise SystemExit("--model-dt must be in (0, 0.01] s (the control period)")


def main(argv: list[str] | None = None) -> int:
    names = [c.name for c in e5.CONDITIONS]
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--condition", required=True, choices=names)
    ap.add_argument("--temperatures", default="10,20")
    ap.add_argument("--first", type=int, default=0, help="first trial index")
    ap.add_argument("--last", type=int, default=2, help="last trial index")
    ap.add_argument("--value", default="slope_dr", help="shipped name or a path")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    add_model_dt(ap, e4.MODEL_DT)
    args = ap.parse_args(argv)
    temps = [float(t) for t in args.temperatures.split(",") if t]
    check(temps, args)
    cond = e5.CONDITIONS[names.index(args.condition)]
    path = shipped_value(args.value) or Path(args.value)
    trials, _ = e5.plan(
        {"slope_dr": str(path)}, trials=args.last + 1, conditions=(cond,)
    )
    trials = [t for t in trials if t.index >= args.first]
    jobs = variants(trials, temps, args.model_dt)
    start_x = e4.course().segment_starts["ramp_down"]
    rows = run_logged(
        jobs,
        args.out,
        args.workers,
        lambda job, result: {
            "condition": cond.name,
            "temperature": job.controller.temperature,
            "model_dt": job.controller.model_dt,
            "index": job.index,
            **e5.outcome(result, start_x),
        },
    )
    for temp in temps:
        mine = [r for r in rows if r["temperature"] == temp]
        print(
            f"{cond.name} at temperature {temp:g}, trials {args.first}-{args.last}: "
            f"recovered {sum(r['recovered'] for r in mine)}/{len(mine)}, falls "
            f"{sum(r['fell'] for r in mine)}, max |yaw rate| "
            f"{max(r['max_abs_yaw_rate'] or 0.0 for r in mine):.2f} rad/s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
