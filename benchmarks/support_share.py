"""How many of a cycle's rollouts end inside the value's training support.

Runs ``gcmpc track`` in this process with a value and ``--support-z Z`` and counts,
cycle by cycle, the rollouts whose end state the guard leaves alone (every
feature within Z training stds of its mean), read from the guard's own z-scores
after each terminal evaluation.

    python benchmarks/support_share.py --value docs/training/flat-H40-numpy/value.npz \\
        --support-z 4 --samples 10,30 [--seeds 22,23] [--duration 10] [--flags "..."]
    python benchmarks/support_share.py --task slope \\
        --value src/gcmpc/diablo/checkpoints/slope_dr.npz

prints per K and seed: the median and p10 of the rollouts inside, the share of
cycles with none or one inside, the observation features most often furthest out
(with ``--json``), and the run's RMS and max |yaw rate|.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile

import numpy as np

import gcmpc.value_mpc as value_mpc
from gcmpc.cli import main as gcmpc_main


def one_run(
    task: str, value: str, z: float, k: int, seed: int, duration: float, flags
) -> dict:
    inside: list[int] = []
    outside_by: list[np.ndarray] = []  # the feature furthest out, per rollout out
    terminal = value_mpc.ValueMPC._terminal

    def counted(self, batch):
        v = terminal(self, batch)
        if self._support is not None:
            zs = self._z[: v.shape[0]]  # |o - mean| / std of this batch
            out = zs.max(axis=1) > self._support[2]
            inside.append(int((~out).sum()))
            outside_by.append(zs[out].argmax(axis=1))
        return v

    value_mpc.ValueMPC._terminal = counted
    try:
        with tempfile.TemporaryDirectory() as tmp:
            argv = ["track", "--task", task, "--seed", str(seed), "--value", value]
            argv += ["--support-z", str(z), "--samples", str(k), "--duration"]
            argv += [str(duration), "--no-video", "--json", "--out", tmp, *flags]
            out = io.StringIO()
            with contextlib.redirect_stdout(out):
                if gcmpc_main(argv) != 0:
                    raise SystemExit(f"gcmpc {' '.join(argv)} failed")
    finally:
        value_mpc.ValueMPC._terminal = terminal
    m = json.loads(out.getvalue())
    n = np.array(inside)
    by = np.concatenate(outside_by) if outside_by else np.zeros(0, int)
    features, counts = np.unique(by, return_counts=True)
    top = np.argsort(counts)[::-1][:3]
    return {
        "samples": k,
        "seed": seed,
        "cycles": int(n.size),
        "inside_p50": float(np.median(n)),
        "inside_p10": float(np.percentile(n, 10)),
        "share_none_inside": float(np.mean(n == 0)),
        "share_one_inside": float(np.mean(n == 1)),
        # of the rollouts outside: the observation features most often furthest
        # out (index into the task's observation, share of those rollouts)
        "outside_by": {
            int(features[i]): float(counts[i] / max(by.size, 1)) for i in top
        },
        "rms_error_m": m["rms_error_m"],
        "max_abs_yaw_rate": m["max_abs_yaw_rate"],
        "fell": m["fell"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="flat", help="gcmpc track's --task")
    ap.add_argument("--value", required=True)
    ap.add_argument("--support-z", type=float, default=4.0)
    ap.add_argument("--samples", default="10,30")
    ap.add_argument("--seeds", default="22,23")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--flags", default="", help="more gcmpc track flags")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if not args.support_z > 0:
        ap.error(f"--support-z must be > 0 (the guard on), got {args.support_z}")
    runs = [
        one_run(args.task, args.value, args.support_z, int(k), int(s),
                args.duration, args.flags.split())
        for s in args.seeds.split(",")
        for k in args.samples.split(",")
    ]  # fmt: skip
    if args.json:
        print(json.dumps(runs, indent=2))
        return 0
    for r in runs:
        print(
            f"K {r['samples']} seed {r['seed']}: inside p50 {r['inside_p50']:.0f}, "
            f"p10 {r['inside_p10']:.0f}; cycles with none inside "
            f"{100 * r['share_none_inside']:.1f} %, one "
            f"{100 * r['share_one_inside']:.1f} %; RMS {r['rms_error_m']:.3f} m, "
            f"max |w| {r['max_abs_yaw_rate']:.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
