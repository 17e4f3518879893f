"""Compute time of reproduce's trials run alone, against the same cycles in a run.

``gcmpc reproduce`` runs one episode per core, side by side, so each episode's
cycle times include the other's pull on the shared caches and memory. This script
replays the first ``--seconds`` of trial 0 of every E3/E4 method on its own, in
this process, one at a time, and prints the cycle-time percentiles; with
``--cache DIR`` (a reproduce ``--out``) it also reads the same trial's cycles from
the run, so that the ratio compares the very same computations (same seed, same
states: the results are identical, only the machine's load differs).

    python benchmarks/trial_timing.py --seconds 4 --cache runs/reproduce-paper
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from gcmpc.experiments import e3, e4
from gcmpc.experiments.cache import EpisodeCache
from gcmpc.experiments.reproduce import FULL, resolve_values
from gcmpc.experiments.trials import run_trial


def _stats(ms: np.ndarray) -> dict:
    p50, p99 = np.percentile(ms, [50, 99])
    return {"p50": round(p50, 2), "p99": round(p99, 2), "max": round(ms.max(), 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=4.0, help="cycles replayed")
    ap.add_argument("--cache", type=Path, default=None, help="a reproduce --out")
    ap.add_argument("--out", type=Path, default=None, help="write the JSON here")
    args = ap.parse_args()
    vals = resolve_values({})
    b = FULL
    t3, _ = e3.plan(
        {"flat": vals["flat"], "slope": vals["slope_dr"]},
        runs=1,
        duration_s=b.lemniscate_s,
        seed=0,
    )
    t4, _ = e4.plan(vals, trials=1, short=b.short_course, duration_s=b.ramp_s)
    cache = EpisodeCache(args.cache / "episodes") if args.cache else None
    rows = []
    for tr in t3 + t4:
        short = replace(tr, sim=replace(tr.sim, duration_s=args.seconds))
        alone = np.asarray(run_trial(short)["timing"]["per_cycle_ms"])
        row = {
            "experiment": tr.experiment,
            "method": tr.method,
            "cycles": int(alone.size),
            "alone_ms": _stats(alone),
            "load": round(os.getloadavg()[0], 2),
        }
        full = cache.get(tr) if cache else None
        if full is not None:
            side = np.asarray(full["timing"]["per_cycle_ms"])[: alone.size]
            row["in_run_ms"] = _stats(side)
            row["p50_ratio_run_over_alone"] = round(
                float(np.median(side) / np.median(alone)), 3
            )
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
