"""The flat figure eight (``gcmpc track --task flat``'s reference and ground) driven
by values of either task: the flat value, or a slope value on flat ground (its
goals' slope alpha = 0, what the upper layer gives there), each with the
controller it was trained with, in lock-step (or ``--realtime``), over seeds.

A slope value is trained for every slope, flat ground included; this asks whether
it also drives the flat task's figure eight, and how it compares with the value
trained for it (tracking, spins, falls).

    python benchmarks/flat_eight_values.py --values flat,slope_dr --seeds 0,1,2 \\
        [--duration 20] [--realtime] [--out runs.json]

prints one line per run and a summary per value; ``--out`` writes every run's
metrics as JSON (the rows of ``benchmarks/realtime_runs.py --table``).
"""

from __future__ import annotations

import argparse
import json
import statistics
from dataclasses import replace
from pathlib import Path

from gcmpc.cli import build_parser
from gcmpc.commands.track import resolve
from gcmpc.diablo.scenarios import (
    SPIN_YAW_RATE,
    max_abs_yaw_rate,
    run_scenario,
)
from gcmpc.diablo.terrain import Flat
from gcmpc.diablo.values import shipped_value
from gcmpc.machine import describe
from gcmpc.value.checkpoint import read_checkpoint


def run(value: str, seed: int, duration: float, realtime: bool = False) -> dict:
    """One lock-step figure eight on flat ground with ``value`` (a shipped name,
    e.g. ``flat`` or ``slope_dr``, or a path): a value of the flat task runs as
    ``gcmpc track --task flat``, a slope value as ``gcmpc track --task slope`` on
    flat ground."""
    shipped = shipped_value(value)
    path = str(shipped) if shipped is not None else value
    meta = read_checkpoint(path)[1]
    task = "slope" if meta.get("task") == "slope" else "flat"
    argv = ["track", "--task", task, "--value", path, "--seed", str(seed)]
    argv += ["--duration", str(duration), "--no-video"]
    argv += ["--realtime"] if realtime else []
    cfg, trained = resolve(build_parser().parse_args(argv))
    cfg = replace(cfg, out_dir="")
    ep, _task = run_scenario(cfg, trained, terrain=Flat())
    m = ep.metrics.to_dict()
    return {
        "task": "flat",
        "variant": value,
        "seed": seed,
        **m,
        "max_abs_yaw_rate": max_abs_yaw_rate(ep),
        "mean_samples": float(
            ep.samples.mean() if len(ep.samples) else cfg.controller.num_samples
        ),
        "machine": describe(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--values", default="flat,slope_dr")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument(
        "--realtime",
        action="store_true",
        help="real-time runs (gcmpc track --realtime's defaults) instead of "
        "lock-step; run them on an idle machine",
    )
    args = ap.parse_args()
    values = [v for v in args.values.split(",") if v]
    seeds = [int(s) for s in args.seeds.split(",") if s]
    rows = []
    for seed in seeds:
        for value in values:
            r = run(value, seed, args.duration, args.realtime)
            rows.append(r)
            print(
                f"{value} seed {seed}: RMS {r['rms_error_m']:.3f} m, max |w| "
                f"{r['max_abs_yaw_rate']:.2f} rad/s, fell {r['fell']}, cost "
                f"{r['cumulative_cost']:.0f}, late "
                f"{100 * r['deadline_misses'] / max(r['cycles'], 1):.1f} %, "
                f"{r['mean_samples']:.1f} rollouts",
                flush=True,
            )
            if args.out is not None:
                args.out.write_text(json.dumps(rows, indent=1))
    for value in values:
        rs = [r for r in rows if r["variant"] == value]
        rms = [r["rms_error_m"] for r in rs]
        print(
            f"{value}: {len(rs)} runs, RMS median {statistics.median(rms):.3f} m "
            f"({min(rms):.3f}-{max(rms):.3f}), falls {sum(r['fell'] for r in rs)}, "
            f"spins {sum(r['max_abs_yaw_rate'] > SPIN_YAW_RATE for r in rs)}, "
            f"cost median {statistics.median(r['cumulative_cost'] for r in rs):.0f}"
        )


if __name__ == "__main__":
    main()
