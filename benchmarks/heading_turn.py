"""How far a closed loop carries a rounding error: the heading benchmark's flat
drive along 0 deg and along 90 deg, side by side.

On flat ground a value that does not see the world yaw gets the same problem at 0
and at 90 deg: the two drives differ only by the rounding of cos and sin of a
quarter turn (about 1e-16 in the start pose and the reference). How far the two
runs then part is the closed loop's sensitivity to a perturbation that small: a
loop that damps it runs the two drives to the same cost, one that amplifies it
turns them into two different draws of the drive. Reports, per value and seed,
the largest difference of the achieved forward speed and yaw rate in every
second, the first time it exceeds ``PART_AT``, and the two cumulative costs
(``docs/slope_values.md``).

    python benchmarks/heading_turn.py [--value slope_dr|PATH[,PATH..]]...
        [--seeds 3] [--workers 2] [--json]

``--value`` may be given more than once; a comma-separated spec is an ensemble,
as in ``benchmarks/slope_headings.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from slope_headings import DURATION_S, _resolve, drive  # noqa: E402

from gcmpc.diablo.values import value_label  # noqa: E402
from gcmpc.executor import LocalExecutor  # noqa: E402

PART_AT = 1e-3  # m/s or rad/s: the two runs have parted
TURN = (0.0, 90.0)


def run_pair(job: tuple) -> dict:
    """Both drives of one value and seed, on one process: (value spec, seed[,
    duration in s])."""
    path, seed, *rest = job
    eps = [
        drive(path, "flat", h, seed, duration_s=rest[0] if rest else DURATION_S)
        for h in TURN
    ]
    a, b = (e.traces() for e in eps)
    return {
        "value": value_label(path),
        "seed": seed,
        **parting(a["t"], a["actual"], b["actual"]),
        "costs": [e.metrics.cumulative_cost for e in eps],
    }


def parting(t: np.ndarray, a: np.ndarray, b: np.ndarray) -> dict:
    """Two runs' achieved (v, w) per cycle at times ``t`` (s): the largest
    difference in every whole second, and the first time it exceeds ``PART_AT``
    (None: never)."""
    n = min(len(a), len(b))
    t = np.asarray(t, float)[:n]
    gap = np.abs(np.asarray(a, float)[:n] - np.asarray(b, float)[:n]).max(axis=1)
    seconds = int(np.ceil(t[-1])) if n else 0
    parted = np.nonzero(gap > PART_AT)[0]
    return {
        "max_gap_per_s": [
            float(gap[(t >= s) & (t < s + 1)].max(initial=0.0)) for s in range(seconds)
        ],
        "parted_at_s": float(t[parted[0]]) if len(parted) else None,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--value",
        action="append",
        help="shipped name or path (comma-separated: an ensemble); repeat for "
        "several values (default: slope_dr)",
    )
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.seeds < 1:
        p.error(f"--seeds must be >= 1, got {args.seeds}")
    values = [_resolve(v) for v in args.value or ["slope_dr"]]
    jobs = [(v, s) for v in values for s in range(args.seeds)]
    with LocalExecutor(args.workers) as ex:
        rows = ex.map(run_pair, jobs)
    if args.json:
        print(
            json.dumps({"turn_deg": TURN, "part_at": PART_AT, "rows": rows}, indent=2)
        )
        return 0
    print(
        f"max |achieved difference| per second between the {TURN[0]:.0f} and "
        f"{TURN[1]:.0f} deg flat drives; parted: first > {PART_AT:g}"
    )
    for r in rows:
        gaps = " ".join(f"{g:8.1e}" for g in r["max_gap_per_s"])
        parted = "never" if r["parted_at_s"] is None else f"{r['parted_at_s']:.2f} s"
        c0, c1 = r["costs"]
        print(
            f"{r['value']:16s} seed {r['seed']}: {gaps}  parted {parted:>7s}  "
            f"costs {c0:.0f} / {c1:.0f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
