"""Tracking error after the start, from kept runs of ``benchmarks/realtime_runs.py``.

``gcmpc track``'s RMS error covers the whole run, its start from rest included,
so two references that start differently (``--start-time``) differ there by what
they ask of a robot standing still. This reads the runs of ``realtime_runs.py
--out RUNS.json --keep DIR`` (each run's ``episode.npz``, where ``--keep`` kept
it) and gives each run's RMS error over the whole run and over ``t >= --from``
seconds (and up to ``--until``):

    python benchmarks/rms_after.py RUNS.json [RUNS.json ...] --from 2 --out rms.json

With ``--clock reference`` the window is on the reference's own clock (the time
along the curve, which a start from rest warps: ``gcmpc.diablo.planner.start_warp``
with the run's ``reference.start_s`` from its ``config.toml``), so that runs that
start differently are compared over the same stretch of the curve; a run of 20 s
from a 1 s start reaches 19.5 s of the curve, so ``--from 2 --until 19.5`` covers
the same stretch for both. The script
prints one row per task and variant (RMS median and mean, both ways, spins,
falls) and with ``--out`` writes every run as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import tomllib
from collections import defaultdict
from pathlib import Path

import numpy as np

from gcmpc.config import atomic_write_text
from gcmpc.diablo.planner import start_warp
from gcmpc.diablo.scenarios import SPIN_YAW_RATE, position_error

CLOCKS = ("run", "reference")


def _start_s(episode: Path) -> float:
    """The run's resolved ``reference.start_s``, from the config.toml beside it."""
    cfg = episode.parent / "config.toml"
    try:
        return float(tomllib.loads(cfg.read_text())["reference"]["start_s"])
    except (OSError, KeyError, TypeError, tomllib.TOMLDecodeError) as exc:
        raise SystemExit(
            f"{cfg}: no reference.start_s to put the run on the reference's clock "
            f"({exc}); keep the whole run folder, or use --clock run"
        ) from None


def one_run(run: dict, t0: float, t1: float = math.inf, clock: str = "run") -> dict:
    """A run of ``realtime_runs.py``: its RMS error over all and over the window
    ``t0 <= time <= t1`` on the run's clock or the reference's (``clock``)."""
    if clock not in CLOCKS:
        raise ValueError(f"clock must be one of {CLOCKS}, got {clock!r}")
    path = Path(run.get("files", {}).get("episode", ""))
    if not path.is_file():
        raise SystemExit(
            f"{run['task']} seed {run['seed']} {run['variant']}: no episode at "
            f"{str(path)!r}; run realtime_runs.py with --keep DIR to keep them"
        )
    e = np.load(path)
    t = e["t"]
    if clock == "reference":
        t = start_warp(t, _start_s(path))[0]
    err = position_error(e["pose"], e["ref"])  # as gcmpc track's RMS error
    window = (t >= t0) & (t <= t1)
    if not window.any():
        raise SystemExit(
            f"{path}: no time step on the {clock}'s clock from {t0} to {t1} s "
            f"(the run spans {t[0]:g}-{t[-1]:g} s there)"
        )
    keys = ("task", "seed", "variant", "fell", "max_abs_yaw_rate", "rms_error_m")
    return {
        **{k: run[k] for k in keys},
        "rms_error_from_m": float(np.sqrt(np.mean(err[window] ** 2))),
        "from_s": t0,
        "until_s": None if math.isinf(t1) else t1,
        "clock": clock,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="JSON of realtime_runs --out")
    ap.add_argument("--from", dest="t0", type=float, default=2.0, help="seconds (2)")
    ap.add_argument(
        "--until", dest="t1", type=float, default=math.inf, help="seconds (the end)"
    )
    ap.add_argument(
        "--clock",
        choices=CLOCKS,
        default="run",
        help="the window on the run's clock, or on the reference's own (the "
        "stretch of the curve, whatever the start)",
    )
    ap.add_argument("--out", type=Path, default=None, help="every run as JSON")
    args = ap.parse_args()
    if args.t0 < 0:
        raise SystemExit(f"--from must be >= 0 s, got {args.t0}")
    if not args.t1 > args.t0:
        raise SystemExit(f"--until must be after --from, got {args.t1} <= {args.t0}")
    runs = [
        one_run(r, args.t0, args.t1, args.clock)
        for f in args.runs
        for r in json.loads(f.read_text())
    ]
    groups = defaultdict(list)
    for r in runs:
        groups[(r["task"], r["variant"])].append(r)
    until = "" if math.isinf(args.t1) else f" to {args.t1:g}"
    print(
        f"| task | variant | runs | RMS (m) median / mean | {args.clock} clock "
        f"{args.t0:g}{until} s: median / mean | spins | falls |"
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
