"""What a real-time run's cycle budget did, cycle by cycle.

Runs ``gcmpc track --task T --realtime`` (the shipped value, commands due a period
later, the 9 ms budget "sized" with the margin learned from the overruns) and
records per cycle the rollouts done, the learned margin, the slowest time per
rollout per thread of the recent calls (what the next cycle is sized with), this
call's own, and the cycle's compute and rollout times; and over the run, the share
of CPU time the machine's hypervisor took (``gcmpc.machine.CpuClock``).

    python benchmarks/budget_trace.py [--tasks flat,slope,ramps] [--seeds 1,2] \\
        [--duration 10] [--sizing slowest|median] [--floor-overruns skip|count] \\
        [--margin-step S] [--hog START,SECONDS] [--flags "..."] [--json]

``--sizing median`` sizes each cycle by the median time per rollout of the recent
calls instead of the slowest (the shipped rule), leaving the tail to the margin:
a variant to measure, patched in for the run. ``--floor-overruns count`` lets the
overrun of a cycle that ran only the budget's first batch widen the margin as
every overrun once did (``gcmpc.mppi.MARGIN_FLOOR_OVERRUNS``; ``skip``, the
shipped rule, leaves the margin then). ``--margin-step S`` moves the margin by S
of the budget per overrun instead of ``gcmpc.mppi.MARGIN_STEP`` (the same share
of late cycles, learned and unlearned S / MARGIN_STEP times as fast).
``--hog START,SECONDS`` loads every core with a noisy neighbour
(``benchmarks/neighbour.py``, spinning 29 ms of every 30) from START seconds into
the run for SECONDS, a slow stretch of the machine made on purpose; the run is
then also summed up before, during and after it (cycles, late commands, median
rollouts and margin).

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
import threading
import time
from collections import deque
from pathlib import Path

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
#: the loop's rule for a late command with the default latency ("next": due a
#: period later), plant step (1 ms) and control period (10 ms): a command
#: computed in more than 10 ms is late (``gcmpc.loop``'s ``delay_of``)
LATE_MS = 10.0


#: the hog: a neighbour (``benchmarks/neighbour.py``) on every core spinning this
#: many ms of every HOG_PERIOD_MS
HOG_BURST_MS, HOG_PERIOD_MS = 29.0, 30.0


def _hog(start: float, seconds: float, spans: list) -> threading.Timer:
    """From ``start`` seconds on, a neighbour spinning on every core for
    ``seconds`` (all but 1 ms of every 30); appends to ``spans`` the
    perf_counter times its processes had started and had stopped."""
    from neighbour import Neighbour  # benchmarks/neighbour.py

    def launch():
        with Neighbour(burst_ms=HOG_BURST_MS, period_ms=HOG_PERIOD_MS):
            spans.append(time.perf_counter())
            time.sleep(seconds)
        spans.append(time.perf_counter())

    timer = threading.Timer(start, launch)
    timer.daemon = True
    return timer


def _windows(wall: np.ndarray, compute_ms: np.ndarray, trace: np.ndarray, spans):
    """Cycles, late commands and the median rollouts and margin before, during
    and after the hog (``spans``: when it had started and stopped, in the
    ``wall`` clock of the cycles' starts)."""
    start, end = spans
    out = {"hog_span_s": [float(start), float(end)]}
    for name, sel in (
        ("before", wall < start),
        ("during", (wall >= start) & (wall < end)),
        ("after", wall >= end),
    ):
        out[name] = {
            "cycles": int(sel.sum()),
            "late": int((compute_ms[sel] > LATE_MS).sum()),
            "rollouts_p50": float(np.median(trace[sel, 0])) if sel.any() else None,
            "margin_ms_p50": float(np.median(trace[sel, 1])) if sel.any() else None,
        }
    return out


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
    floor_overruns: str = "skip",
    hog: tuple[float, float] | None = None,
    margin_step: float | None = None,
) -> dict:
    rows: list[tuple[float, ...]] = []
    wall: list[float] = []
    step = mppi.MPPI.step
    spans: list[float] = []
    timer = None if hog is None else _hog(*hog, spans)

    def traced(self, *args, **kwargs):
        if sizing == "median" and not isinstance(self._per_round, _Median):
            self._per_round = _Median(self._per_round, maxlen=self._per_round.maxlen)
        if timer is not None and not wall:
            timer.start()
        wall.append(time.perf_counter())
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
    counted, shipped_step = mppi.MARGIN_FLOOR_OVERRUNS, mppi.MARGIN_STEP
    mppi.MARGIN_FLOOR_OVERRUNS = floor_overruns == "count"
    if margin_step is not None:
        mppi.MARGIN_STEP = margin_step
    try:
        with tempfile.TemporaryDirectory() as tmp:
            argv = ["track", "--task", task, "--seed", str(seed), "--realtime"]
            argv += ["--duration", str(duration), "--no-video", "--json", "--out", tmp]
            argv += list(flags)
            out = io.StringIO()
            with contextlib.redirect_stdout(out):
                if gcmpc_main(argv) != 0:
                    raise SystemExit(f"gcmpc {' '.join(argv)} failed")
            with np.load(Path(tmp) / "episode.npz") as ep:
                compute_ms = np.array(ep["compute_ms"])
    finally:
        mppi.MPPI.step = step
        mppi.MARGIN_FLOOR_OVERRUNS, mppi.MARGIN_STEP = counted, shipped_step
        if timer is not None:
            timer.cancel()  # not yet started: never; started: waited for
            if timer.is_alive():
                timer.join()
    m = json.loads(out.getvalue())
    trace = np.array(rows)
    n = min(len(trace), len(compute_ms))
    extra = {}
    if hog is not None:
        if len(spans) != 2:
            raise SystemExit(
                f"the hog of {hog} did not start and stop within the run: "
                f"give a START and SECONDS within --duration {duration}"
            )
        t = np.array(wall[:n]) - wall[0]
        at = [x - wall[0] for x in spans]
        extra = {"hog": list(hog), **_windows(t, compute_ms[:n], trace[:n], at)}
        in_windows = sum(extra[w]["late"] for w in ("before", "during", "after"))
        if in_windows != m["deadline_misses"]:  # LATE_MS is not this run's rule
            raise SystemExit(
                f"the hog's windows count {in_windows} late commands, the run "
                f"{m['deadline_misses']}: they follow the default latency's rule "
                f"(late past {LATE_MS} ms); leave --latency out of --flags with --hog"
            )
    return {
        "task": task,
        "seed": seed,
        "sizing": sizing,
        "floor_overruns": floor_overruns,
        "margin_step": mppi.MARGIN_STEP if margin_step is None else margin_step,
        "flags": " ".join(flags),
        **extra,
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
    ap.add_argument("--floor-overruns", choices=("skip", "count"), default="skip")
    ap.add_argument(
        "--margin-step",
        type=float,
        default=None,
        help=f"the margin's step, a share of the budget (default {mppi.MARGIN_STEP})",
    )
    ap.add_argument(
        "--hog",
        default=None,
        help="START,SECONDS: load every core from START s into the run for SECONDS",
    )
    ap.add_argument(
        "--flags",
        default="",
        help="more gcmpc track flags, e.g. '--budget-mode filled'",
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    flags = tuple(args.flags.split())
    if args.margin_step is not None and not 0 < args.margin_step <= 1:
        ap.error(f"--margin-step takes a share in (0, 1], got {args.margin_step}")
    hog = None
    if args.hog:
        try:
            hog = tuple(float(v) for v in args.hog.split(","))
        except ValueError:
            hog = ()
        if len(hog) != 2 or hog[0] < 0 or hog[1] <= 0:
            ap.error(
                f"--hog takes START,SECONDS (START >= 0, SECONDS > 0), got {args.hog!r}"
            )
    runs = [
        one_run(
            task,
            int(seed),
            args.duration,
            sizing=args.sizing,
            flags=flags,
            floor_overruns=args.floor_overruns,
            hog=hog,
            margin_step=args.margin_step,
        )
        for seed in args.seeds.split(",")
        for task in args.tasks.split(",")
        if task
    ]
    if args.json:
        print(json.dumps(runs, indent=2))
        return 0
    for r in runs:
        stolen = r["cpu_steal_share"]
        how = " ".join(
            x
            for x in (
                r["sizing"],
                f"floor overruns {r['floor_overruns']}",
                f"margin step {r['margin_step']}",
                r["flags"],
            )
            if x
        )
        print(
            f"{r['task']} seed {r['seed']} ({how}): late {r['late']} of "
            f"{r['cycles']}, RMS "
            f"{r['rms_error_m']:.3f} m, CPU stolen "
            f"{'-' if stolen is None else f'{100 * stolen:.1f} %'}"
        )
        for key, label in TRACES:
            cells = "  ".join(f"p{q} {r[key][f'p{q}']:6.2f}" for q in QUANTILES)
            print(f"  {label:36s} {cells}")
        for name in ("before", "during", "after") if "hog" in r else ():
            w = r[name]
            print(
                f"  {name} the hog: {w['cycles']} cycles, {w['late']} late, "
                f"rollouts p50 {w['rollouts_p50']}, "
                f"margin p50 {w['margin_ms_p50']:.2f} ms"
                if w["cycles"]
                else f"  {name} the hog: no cycles"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
