"""How far a closed loop carries a tiny perturbation: two flat drives of the
heading benchmark that differ by almost nothing, side by side.

``--pair turn`` (the default): the drive along 0 deg and along 90 deg. On flat
ground a value that does not see the world yaw gets the same problem at both: the
two differ only by the rounding of cos and sin of a quarter turn (about 1e-16 in
the start pose and the reference). ``--pair shift``, for any value: the drive
along 0 deg twice, the second starting ``SHIFT_M`` to the left of the first.
How far the two runs then part is the closed loop's sensitivity to a
perturbation that small: a loop that damps it runs both to the same cost, one
that amplifies it turns them into two different draws of the drive. Reports, per
value and seed, the largest difference of the achieved forward speed and yaw rate
in every second, the first time it exceeds ``PART_AT``, and the two cumulative
costs (``docs/slope_values.md``).

    python benchmarks/sensitivity.py [--value slope_dr|PATH[,PATH..]]...
        [--pair turn|shift] [--seeds 3] [--workers 2] [--json]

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
SHIFT_M = 1e-9  # --pair shift: the second run's start, to the left (m)
#: the two drives of a pair: (heading in degrees, start offset in m) each
PAIRS = {
    "turn": ((0.0, 0.0), (90.0, 0.0)),
    "shift": ((0.0, 0.0), (0.0, SHIFT_M)),
}


def run_pair(job: tuple) -> dict:
    """Both drives of one value and seed, on one process: (value spec, seed,
    pair name[, duration in s])."""
    path, seed, pair, *rest = job
    eps = [
        drive(
            path,
            "flat",
            heading,
            seed,
            duration_s=rest[0] if rest else DURATION_S,
            start_offset_m=offset,
        )
        for heading, offset in PAIRS[pair]
    ]
    a, b = (e.traces() for e in eps)
    return {
        "value": value_label(path),
        "seed": seed,
        "pair": pair,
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
    p.add_argument("--pair", choices=tuple(PAIRS), default="turn")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.seeds < 1:
        p.error(f"--seeds must be >= 1, got {args.seeds}")
    values = [_resolve(v) for v in args.value or ["slope_dr"]]
    jobs = [(v, s, args.pair) for v in values for s in range(args.seeds)]
    with LocalExecutor(args.workers) as ex:
        rows = ex.map(run_pair, jobs)
    if args.json:
        doc = {"pair": PAIRS[args.pair], "part_at": PART_AT, "rows": rows}
        print(json.dumps(doc, indent=2))
        return 0
    (h0, d0), (h1, d1) = PAIRS[args.pair]
    print(
        f"max |achieved difference| per second between the flat drives at "
        f"{h0:.0f} deg (start offset {d0:g} m) and {h1:.0f} deg ({d1:g} m); "
        f"parted: first > {PART_AT:g}"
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
