"""What a real-time run's cycle budget did, cycle by cycle.

Runs ``gcmpc track --task T --realtime`` (the shipped value, commands due a period
later, the 9 ms budget "sized" with the margin learned from the overruns) and
records per cycle the rollouts done, the learned margin, the slowest time per
rollout per thread of the recent calls (what the next cycle is sized with), this
call's own, and the cycle's compute and rollout times; and over the run, the share
of CPU time the machine's hypervisor took (``gcmpc.machine.CpuClock``).

    python benchmarks/budget_trace.py [--tasks flat,slope,ramps] [--seeds 1,2] \\
        [--duration 10] [--sizing slowest|median] [--flags "..."] [--json]

``--sizing median`` sizes each cycle by the median time per rollout of the recent
calls instead of the slowest (the shipped rule), leaving the tail to the margin:
a variant to measure, patched in for the run.

prints one block per run: late commands, RMS, CPU stolen, and p10/p50/p90/p99/max
of each trace. Run it on an idle machine.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
from collections import deque

import numpy as np

import gcmpc.mppi as mppi
from gcmpc.cli import main as gcmpc_main

TRACES = (
    ("rollouts", "K"),
    ("margin_ms", "margin ms"),
    ("sizing_ms", "sized with (ms / rollout / thread)"),
    ("speed_ms", "this call (ms / rollout / thread)"),
    ("compute_ms", "MPPI.step ms"),
    ("rollout_ms", "rollout ms"),
)
QUANTILES = (10, 50, 90, 99, 100)


class _Median(deque):
    """The recent speeds, whose ``max`` (what the "sized" budget asks of them)
    is their median."""

    def __iter__(self):
        xs = sorted(super().__iter__())
        return iter([xs[len(xs) // 2]] if xs else [])


def one_run(
    task: str,
    seed: int,
    duration: float,
    sizing: str = "slowest",
    flags: tuple[str, ...] = (),
) -> dict:
    rows: list[tuple[float, ...]] = []
    step = mppi.MPPI.step

    def traced(self, *args, **kwargs):
        if sizing == "median" and not isinstance(self._per_round, _Median):
            self._per_round = _Median(self._per_round, maxlen=self._per_round.maxlen)
        u, info = step(self, *args, **kwargs)
        speeds = list(deque.__iter__(self._per_round))
        rows.append(
            (
                info.samples,
                self.budget_margin * 1e3,
                max(speeds, default=np.nan) * 1e3,
                (speeds[-1] if speeds else np.nan) * 1e3,
                info.compute_time * 1e3,
                info.rollout_time * 1e3,
            )
        )
        return u, info

    mppi.MPPI.step = traced
    try:
        with tempfile.TemporaryDirectory() as tmp:
            argv = ["track", "--task", task, "--seed", str(seed), "--realtime"]
            argv += ["--duration", str(duration), "--no-video", "--json", "--out", tmp]
            argv += list(flags)
            out = io.StringIO()
            with contextlib.redirect_stdout(out):
                if gcmpc_main(argv) != 0:
                    raise SystemExit(f"gcmpc {' '.join(argv)} failed")
    finally:
        mppi.MPPI.step = step
    m = json.loads(out.getvalue())
    trace = np.array(rows)
    return {
        "task": task,
        "seed": seed,
        "sizing": sizing,
        "flags": " ".join(flags),
        "cycles": m["cycles"],
        "late": m["deadline_misses"],
        "rms_error_m": m["rms_error_m"],
        "fell": m["fell"],
        "cpu_steal_share": m["machine"].get("cpu_steal_share"),
        **{
            key: {f"p{q}": float(np.nanpercentile(trace[:, i], q)) for q in QUANTILES}
            for i, (key, _) in enumerate(TRACES)
        },
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="flat,slope,ramps")
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--sizing", choices=("slowest", "median"), default="slowest")
    ap.add_argument(
        "--flags",
        default="",
        help="more gcmpc track flags, e.g. '--budget-mode filled'",
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    flags = tuple(args.flags.split())
    runs = [
        one_run(task, int(seed), args.duration, args.sizing, flags)
        for seed in args.seeds.split(",")
        for task in args.tasks.split(",")
        if task
    ]
    if args.json:
        print(json.dumps(runs, indent=2))
        return 0
    for r in runs:
        stolen = r["cpu_steal_share"]
        how = " ".join(x for x in (r["sizing"], r["flags"]) if x)
        print(
            f"{r['task']} seed {r['seed']} ({how}): late {r['late']} of "
            f"{r['cycles']}, RMS "
            f"{r['rms_error_m']:.3f} m, CPU stolen "
            f"{'-' if stolen is None else f'{100 * stolen:.1f} %'}"
        )
        for key, label in TRACES:
            cells = "  ".join(f"p{q} {r[key][f'p{q}']:6.2f}" for q in QUANTILES)
            print(f"  {label:36s} {cells}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
