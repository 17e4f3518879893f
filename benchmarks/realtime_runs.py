"""Real-time runs of ``gcmpc track`` side by side: late commands, tracking, spins.

Each run is ``gcmpc track --task T --realtime --seed S --no-video --json`` plus a
variant's flags (for example a cycle time budget, ``--time-budget-ms 8``, or a
latency mode); the variants alternate within every task and seed, so that a change
in the machine's load falls on all of them alike. Real-time runs do not repeat
exactly (the delays are measured), so run several seeds, on an idle machine.

    python benchmarks/realtime_runs.py --tasks flat,slope,ramps --seeds 0,1,2 \\
        --variant base= --variant budget8=--time-budget-ms=8

prints one row per task and variant (RMS and max |yaw rate| per seed, late %,
the age of the plan followed with ``--latency async``, falls, spins, cycles cut
by the budget and those at its floor, its least rollouts) and with ``--out FILE``
writes every run's metrics as JSON, after each run (an interrupted block keeps
what it ran). ``--neighbour 3/30`` runs each run beside a noisy neighbour
(``benchmarks/neighbour.py``). ``--lockstep`` runs without ``--realtime`` (the
plant waits for the controller), as issue 12's tracking goal lines do.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import shlex
import subprocess
import sys
import tempfile
import zlib
from pathlib import Path

import numpy as np

from gcmpc.config import atomic_write_text
from gcmpc.diablo.scenarios import SPIN_YAW_RATE


def _variant(text: str) -> tuple[str, list[str]]:
    name, _, flags = text.partition("=")
    if not name:
        raise argparse.ArgumentTypeError(
            f"--variant {text!r}: give NAME=FLAGS, e.g. budget8=--time-budget-ms=8"
        )
    return name, shlex.split(flags)


def _neighbour(text: str) -> tuple[float, float]:
    burst, _, period = text.partition("/")
    try:
        b, p = float(burst), float(period)
    except ValueError:
        b = p = -1.0
    if not 0 < b < p:
        raise argparse.ArgumentTypeError(
            f"--neighbour {text!r}: give BURST/PERIOD in ms with 0 < BURST < PERIOD, "
            f"e.g. 3/30"
        )
    return b, p


def run(
    task: str, seed: int, flags: list[str], tmp: Path, *, realtime: bool = True
) -> dict:
    """One ``gcmpc track`` run's metrics."""
    out = tmp / f"{task}-{seed}-{zlib.crc32(' '.join(flags).encode()):08x}"
    mode = ["--realtime"] if realtime else []
    cmd = [
        sys.executable, "-m", "gcmpc.cli", "track", "--task", task, "--seed",
        str(seed), *mode, "--no-video", "--json", "--out", str(out), *flags,
    ]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout)


def calls(r: dict) -> int:
    """A run's controller calls: with --latency async the planner's plans, else
    one per cycle (what its late share counts over)."""
    return max(r.get("plans") or r["cycles"], 1)


def stolen_share(r: dict) -> float | None:
    """The share of CPU time the machine's hypervisor took during a run (None
    where the kernel did not say, or the run predates the figure)."""
    return r.get("machine", {}).get("cpu_steal_share")


def table(rows: list[dict]) -> str:
    """The markdown table of runs: one row per task and variant, in first-seen order."""
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    names = list(dict.fromkeys(r["variant"] for r in rows))
    lines = []
    lines.append(
        "| task | variant | RMS (m) per seed | max |w| (rad/s) per seed "
        "| late % (at the floor) per seed | plan age p50/p99 ms | falls | spins "
        "| cut / floor cycles % | mean rollouts | CPU stolen % per seed |"
    )
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|")
    for task in tasks:
        for name in names:
            rs = [r for r in rows if r["task"] == task and r["variant"] == name]
            rms = " / ".join(f"{r['rms_error_m']:.3f}" for r in rs)
            yaw = " / ".join(f"{r['max_abs_yaw_rate']:.2f}" for r in rs)
            # late: the controller calls that took a period or more (with
            # --latency async the planner's plans, else one per cycle)
            n_calls = [calls(r) for r in rs]
            # (at the floor): those of them that ran only the budget's least
            # rollouts (gcmpc track's floor_late; runs before it have none)
            late = ", ".join(
                f"{100 * r['deadline_misses'] / n:.1f}"
                + (f" ({100 * r['floor_late'] / n:.1f})" if "floor_late" in r else "")
                for r, n in zip(rs, n_calls, strict=True)
            )
            age = ", ".join(
                f"{r['plan_age_ms']['p50']:.0f}/{r['plan_age_ms']['p99']:.0f}"
                if r.get("plan_age_ms")
                else "-"
                for r in rs
            )
            falls = sum(bool(r["fell"]) for r in rs)
            spins = sum(r["max_abs_yaw_rate"] > SPIN_YAW_RATE for r in rs)
            # cut: the cycles a budget stopped early; floor: those of them that
            # ran only its least rollouts (gcmpc track's floor_cycles)
            cut = ", ".join(
                (f"{100 * r['cut_cycles'] / n:.1f}" if "cut_cycles" in r else "-")
                + (f"/{100 * r['floor_cycles'] / n:.1f}" if "floor_cycles" in r else "")
                for r, n in zip(rs, n_calls, strict=True)
            )
            mean = [r["mean_samples"] for r in rs if "mean_samples" in r]
            mean_s = f"{sum(mean) / len(mean):.1f}" if mean else "-"
            stolen = ", ".join(
                "-" if (v := stolen_share(r)) is None else f"{100 * v:.1f}" for r in rs
            )
            lines.append(
                f"| {task} | {name} | {rms} | {yaw} | {late} | {age} | "
                f"{falls}/{len(rs)} | {spins}/{len(rs)} | {cut} | {mean_s} | "
                f"{stolen} |"
            )
    return "\n".join(lines)


def sign_test(lower: int, higher: int) -> float:
    """The two-sided p of the sign test: the chance, were lower and higher alike
    likely, of a split at least this uneven (ties left out)."""
    n = lower + higher
    if n == 0:
        return 1.0
    k = min(lower, higher)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def pooled(rows: list[dict], baseline: str = "lockstep") -> str:
    """The markdown table of several blocks of runs pooled: per task and variant,
    the runs, RMS median (range), against the run of variant ``baseline`` of the
    same task and seed where there is one (the median over seeds of the RMS
    ratio, in how many seeds it is lower and the sign test's two-sided p, the
    median ratio of the cumulative cost, and of its forward-speed and yaw-rate
    terms where both runs split it, ``cost_terms``), the late share's median
    (range), the runs over 1 % late, falls, spins, the mean rollouts and the
    median of the runs' rollout microseconds per step per thread
    (``rollout_step_us``: the host's speed as the runs met it; "-" for runs that
    predate it)."""
    lock = {(r["task"], r["seed"]): r for r in rows if r["variant"] == baseline}
    lines = [
        f"| task | variant | runs | RMS (m): median (range) | RMS / {baseline}'s "
        "(median; lower in; sign test p) | cost / its (median) | its terms: speed, "
        "yaw rate / its | late %: median (range) | runs > 1 % late | falls | spins "
        "| mean rollouts | us a step |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task in dict.fromkeys(r["task"] for r in rows):
        for name in dict.fromkeys(r["variant"] for r in rows):
            rs = [r for r in rows if r["task"] == task and r["variant"] == name]
            if not rs:
                continue
            rms = np.array([r["rms_error_m"] for r in rs])
            late = np.array([100 * r["deadline_misses"] / calls(r) for r in rs])
            pairs = [
                (r, lock[(task, r["seed"])]) for r in rs if (task, r["seed"]) in lock
            ]
            ratio = [r["rms_error_m"] / b["rms_error_m"] for r, b in pairs]
            cost = [r["cumulative_cost"] / b["cumulative_cost"] for r, b in pairs]
            split = [
                [r["cost_terms"][t] / b["cost_terms"][t] for r, b in pairs
                 if r.get("cost_terms") and b.get("cost_terms")]
                for t in ("speed", "yaw_rate")
            ]  # fmt: skip
            terms = ", ".join(f"{np.median(x):.2f}" for x in split) if split[0] else "-"
            against = "-"
            if ratio and name != baseline:
                lower = sum(x < 1.0 for x in ratio)
                p = sign_test(lower, sum(x > 1.0 for x in ratio))
                against = f"{np.median(ratio):.3f}; {lower} of {len(ratio)}; {p:.3f}"
            elif ratio:
                against = "1"
            spins = sum(r["max_abs_yaw_rate"] > SPIN_YAW_RATE for r in rs)
            mean = [r["mean_samples"] for r in rs if "mean_samples" in r]
            speed = [r["rollout_step_us"] for r in rs if "rollout_step_us" in r]
            lines.append(
                f"| {task} | {name} | {len(rs)} | {np.median(rms):.3f} "
                f"({rms.min():.3f}-{rms.max():.3f}) | "
                f"{against} | {f'{np.median(cost):.3f}' if cost else '-'} | "
                f"{terms} | "
                f"{np.median(late):.1f} ({late.min():.1f}-{late.max():.1f}) | "
                f"{int(np.sum(late > 1.0))} | {sum(bool(r['fell']) for r in rs)} | "
                f"{spins} | {f'{np.mean(mean):.1f}' if mean else '-'} | "
                f"{f'{np.median(speed):.1f}' if speed else '-'} |"
            )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="flat,slope,ramps")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument(
        "--variant",
        action="append",
        type=_variant,
        help="NAME=FLAGS (gcmpc track flags as a shell would split them, e.g. "
        "'ens=--value a.npz,b.npz --ensemble-kappa 1'; empty: the defaults)",
    )
    ap.add_argument("--duration", type=float, default=None, help="run length (s)")
    ap.add_argument("--out", type=Path, default=None, help="write all runs as JSON")
    ap.add_argument(
        "--keep",
        type=Path,
        default=None,
        metavar="DIR",
        help="keep every run's folder (episode.npz, track.png, ...) under DIR "
        "instead of a temporary one",
    )
    ap.add_argument(
        "--neighbour",
        type=_neighbour,
        default=None,
        metavar="BURST/PERIOD",
        help="run every run beside a noisy neighbour (benchmarks/neighbour.py): "
        "one process per core spinning BURST ms every PERIOD ms, e.g. 3/30",
    )
    ap.add_argument(
        "--lockstep",
        action="store_true",
        help="run in lock-step (no --realtime): issue 12's tracking goal lines",
    )
    ap.add_argument(
        "--table",
        type=Path,
        nargs="+",
        default=None,
        metavar="JSON",
        help="print the table of runs written earlier with --out (several: one "
        "table of them all), and run nothing",
    )
    ap.add_argument(
        "--pooled",
        action="store_true",
        help="with --table: pool the runs per task and variant (against the "
        "lock-step runs of variant --baseline among them)",
    )
    ap.add_argument(
        "--baseline",
        default="lockstep",
        help="with --pooled: the variant whose runs are the lock-step ones "
        "('lockstep'; a real-time run with --delay-ms 0 is the same run)",
    )
    args = ap.parse_args()
    neighbour = contextlib.nullcontext
    if args.neighbour is not None:
        from neighbour import Neighbour  # benchmarks/neighbour.py

        burst, period = args.neighbour
        neighbour = functools.partial(Neighbour, burst, period)
    if args.table is not None:
        rows = [r for p in args.table for r in json.loads(p.read_text())]
        print(pooled(rows, args.baseline) if args.pooled else table(rows))
        return
    variants = args.variant or [("base", [])]
    extra = [] if args.duration is None else ["--duration", str(args.duration)]
    tasks = [t for t in args.tasks.split(",") if t]
    seeds = [int(s) for s in args.seeds.split(",") if s]
    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.keep is not None:
            args.keep.mkdir(parents=True, exist_ok=True)
            tmp = args.keep
        for seed in seeds:
            for task in tasks:
                for name, flags in variants:
                    with neighbour():
                        m = run(
                            task,
                            seed,
                            [*flags, *extra],
                            Path(tmp),
                            realtime=not args.lockstep,
                        )
                    rows.append({"task": task, "seed": seed, "variant": name, **m})
                    print(
                        f"{task} seed {seed} {name}: RMS {m['rms_error_m']:.3f} m, "
                        f"late {m['deadline_misses']}/{m['cycles']}, "
                        f"p50 {m['compute_ms']['p50']:.2f} ms, CPU stolen "
                        f"{100 * (stolen_share(m) or 0.0):.1f} %",
                        file=sys.stderr,
                    )
                    if args.out is not None:  # every finished run is kept
                        atomic_write_text(args.out, json.dumps(rows, indent=2) + "\n")
    print(table(rows))


if __name__ == "__main__":
    main()
