"""Tracking error after the start, from kept runs of ``benchmarks/realtime_runs.py``.

``gcmpc track``'s RMS error covers the whole run, its start from rest included,
so two references that start differently (``--start-time``) differ there by what
they ask of a robot standing still. This reads the runs of ``realtime_runs.py
--out RUNS.json --keep DIR`` (each run's ``episode.npz``, where ``--keep`` kept
it) and gives each run's RMS error over the whole run and over ``t >= --from``
seconds:

    python benchmarks/rms_after.py RUNS.json [RUNS.json ...] --from 2 --out rms.json

prints one row per task and variant (RMS median and mean, both ways, spins,
falls) and with ``--out`` writes every run as JSON.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from gcmpc.config import atomic_write_text
from gcmpc.diablo.scenarios import SPIN_YAW_RATE, position_error


def one_run(run: dict, t0: float) -> dict:
    """A run of ``realtime_runs.py``: its RMS error over all and from ``t0`` s on."""
    path = Path(run.get("files", {}).get("episode", ""))
    if not path.is_file():
        raise SystemExit(
            f"{run['task']} seed {run['seed']} {run['variant']}: no episode at "
            f"{str(path)!r}; run realtime_runs.py with --keep DIR to keep them"
        )
    e = np.load(path)
    t = e["t"]
    err = position_error(e["pose"], e["ref"])  # as gcmpc track's RMS error
    after = t >= t0
    if not after.any():
        raise SystemExit(f"{path}: the run ends before --from {t0} s")
    keys = ("task", "seed", "variant", "fell", "max_abs_yaw_rate", "rms_error_m")
    return {
        **{k: run[k] for k in keys},
        "rms_error_from_m": float(np.sqrt(np.mean(err[after] ** 2))),
        "from_s": t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="JSON of realtime_runs --out")
    ap.add_argument("--from", dest="t0", type=float, default=2.0, help="seconds (2)")
    ap.add_argument("--out", type=Path, default=None, help="every run as JSON")
    args = ap.parse_args()
    if args.t0 < 0:
        raise SystemExit(f"--from must be >= 0 s, got {args.t0}")
    runs = [one_run(r, args.t0) for f in args.runs for r in json.loads(f.read_text())]
    groups = defaultdict(list)
    for r in runs:
        groups[(r["task"], r["variant"])].append(r)
    print(
        f"| task | variant | runs | RMS (m) median / mean | from {args.t0:g} s: "
        "median / mean | spins | falls |"
    )
    print("|---|---|---|---|---|---|---|")
    for (task, variant), rs in groups.items():
        a = np.array([r["rms_error_m"] for r in rs])
        b = np.array([r["rms_error_from_m"] for r in rs])
        spins = sum(r["max_abs_yaw_rate"] > SPIN_YAW_RATE for r in rs)
        print(
            f"| {task} | {variant} | {len(rs)} | {np.median(a):.3f} / "
            f"{a.mean():.3f} | {np.median(b):.3f} / {b.mean():.3f} | {spins} | "
            f"{sum(r['fell'] for r in rs)} |"
        )
    if args.out is not None:
        atomic_write_text(args.out, json.dumps(runs, indent=1) + "\n")


if __name__ == "__main__":
    main()
