"""Where a control cycle's time goes besides the rollouts, task by task.

Runs ``gcmpc track --task T --delay-ms 8 --latency next`` (every command a period
late, planned from the predicted state, all K rollouts: the same run on any
machine) and splits each cycle's compute time, as the loop measures it, into

- ``rollout``: the rollout call(s) inside MPPI (``MPPIInfo.rollout_time``);
- ``mppi_rest``: the rest of :meth:`gcmpc.mppi.MPPI.step` (sampling, running
  cost, terminal value, update) and the scene refresh before it;
- ``outside``: the rest of the cycle (state conversion, the upper layer's
  goals, the prediction of the next cycle's start state).

Medians per cycle in ms (run it on an idle machine):

    python benchmarks/cycle_overhead.py [--tasks flat,slope,ramps] [--duration 8]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

import gcmpc.value_mpc as value_mpc
from gcmpc.cli import main as gcmpc_main


def one_task(task: str, duration: float, seed: int, extra: list[str]) -> dict:
    calls: list[tuple[float, float]] = []
    act = value_mpc.ValueMPC.act

    def timed_act(self, *args, **kwargs):
        u, info = act(self, *args, **kwargs)
        calls.append((info.compute_time * 1e3, info.rollout_time * 1e3))
        return u, info

    value_mpc.ValueMPC.act = timed_act
    try:
        with tempfile.TemporaryDirectory() as tmp:
            argv = ["track", "--task", task, "--duration", str(duration)]
            argv += ["--seed", str(seed), "--delay-ms", "8", "--latency", "next"]
            argv += ["--no-video", "--json", "--out", tmp, *extra]
            with contextlib.redirect_stdout(io.StringIO()):
                if gcmpc_main(argv) != 0:
                    raise SystemExit(f"gcmpc {' '.join(argv)} failed")
            cycle = np.load(Path(tmp) / "episode.npz")["compute_ms"]
    finally:
        value_mpc.ValueMPC.act = act
    step = np.array([c[0] for c in calls])
    roll = np.array([c[1] for c in calls])
    n = min(len(cycle), len(step))
    cycle, step, roll = cycle[:n], step[:n], roll[:n]
    return {
        "task": task,
        "cycles": int(n),
        "cycle_ms": float(np.median(cycle)),
        "rollout_ms": float(np.median(roll)),
        "mppi_rest_ms": float(np.median(step - roll)),
        "outside_ms": float(np.median(cycle - step)),
        "not_rollout_ms": float(np.median(cycle - roll)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="flat,slope,ramps")
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--flags", default="", help="more gcmpc track flags, e.g. '--samples 20'"
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = [
        one_task(t, args.duration, args.seed, args.flags.split())
        for t in args.tasks.split(",")
        if t
    ]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print("task | cycles | cycle ms | rollout | MPPI rest | outside MPPI | not rollout")
    for r in rows:
        print(
            f"{r['task']} | {r['cycles']} | {r['cycle_ms']:.2f} | {r['rollout_ms']:.2f}"
            f" | {r['mppi_rest_ms']:.2f} | {r['outside_ms']:.2f} | "
            f"{r['not_rollout_ms']:.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
