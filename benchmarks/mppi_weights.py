"""How peaked MPPI's sample weights are with a value as the terminal cost: the
heading benchmark's flat drive (0 deg, seed 0) at several temperatures, with the
per-cycle effective sample size ``1 / sum(w^2)`` (1: all weight on one sample)
and the spread of the sample costs (``docs/slope_values.md``, "The MPPI
temperature with the slope value").

    python benchmarks/mppi_weights.py [--value slope_dr] [--temperatures 10,30]
        [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from slope_headings import _resolve, drive  # noqa: E402

from gcmpc.value_mpc import ValueMPC  # noqa: E402


def weights_during(path: str, temperature: float, seed: int) -> dict:
    """One drive; per cycle the ESS, the sample costs' std and the gap between
    the best two samples, summarised."""
    rec: list[tuple[float, float, float]] = []
    act = ValueMPC.act

    def recording(self, *a, **k):
        u, info = act(self, *a, **k)
        s = np.sort(np.asarray(info.sample_costs))
        rec.append(
            (info.ess, float(s.std()), float(s[1] - s[0]) if len(s) > 1 else 0.0)
        )
        return u, info

    ValueMPC.act = recording
    try:
        ep = drive(path, "flat", 0.0, seed, {"temperature": temperature})
    finally:
        ValueMPC.act = act
    r = np.asarray(rec)
    return {
        "temperature": temperature,
        "cost": ep.metrics.cumulative_cost,
        "ess_median": float(np.median(r[:, 0])),
        "ess_mean": float(r[:, 0].mean()),
        "sample_cost_std_median": float(np.median(r[:, 1])),
        "best_two_gap_median": float(np.median(r[:, 2])),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--value", default="slope_dr", help="shipped name or a path")
    p.add_argument("--temperatures", default="10,30")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    try:
        temps = [float(t) for t in args.temperatures.split(",") if t.strip()]
    except ValueError:
        p.error(
            f"--temperatures: numbers separated by commas, got {args.temperatures!r}"
        )
    if not temps or min(temps) <= 0:
        p.error(f"--temperatures: positive numbers, got {args.temperatures!r}")
    path = _resolve(args.value)
    for t in temps:
        r = weights_during(path, t, args.seed)
        print(
            f"{args.value} T={t:g}: cost {r['cost']:.0f}, ESS median "
            f"{r['ess_median']:.2f} mean {r['ess_mean']:.2f}, sample-cost std "
            f"median {r['sample_cost_std_median']:.1f}, best-two gap median "
            f"{r['best_two_gap_median']:.2f}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
