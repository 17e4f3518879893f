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

``--parts`` also times the pieces of the cycle apart, each call's wall time in
the running loop (medians per call, ms): the plant's state for the MPC
(``mpc_state``), the upper layer's goals, the prediction of the plan's start
state, the scene refresh, the running cost, the terminal value with the
observation and the network's forward pass inside it, and the rollout call.

``--realtime`` runs ``gcmpc track --task T --realtime`` instead (the shipped
real-time run: a time budget, late commands) and splits its cycles into the
late ones and those on time (means, ms, of the same three parts and the
rollouts a cycle ran): whether a late cycle's rollouts alone took longer (the
work) or every part with them (the machine).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import gcmpc.value_mpc as value_mpc
from gcmpc.cli import main as gcmpc_main


def _part_targets() -> dict[str, tuple[object, str]]:
    """The cycle's pieces ``--parts`` times: name -> (class or module, attribute)."""
    from gcmpc.diablo import planner
    from gcmpc.diablo.plant import DiabloPlant
    from gcmpc.diablo.task import DiabloTask
    from gcmpc.mppi import MPPI

    return {
        "mpc_state": (DiabloPlant, "mpc_state"),
        "goals": (planner.GoalPlanner, "goals"),
        "predict": (value_mpc.ValueMPC, "predict"),
        "scene_refresh": (value_mpc.ValueMPC, "prepare"),
        "running_cost": (DiabloTask, "running_cost"),
        "terminal": (value_mpc.ValueMPC, "_terminal"),
        "observation": (DiabloTask, "observation"),
        "value_forward": (value_mpc, "_evaluate"),
        "rollout_call": (MPPI, "_rollout"),
    }


@contextlib.contextmanager
def _timed_parts(parts: dict[str, list[float]]):
    """Wrap each of :func:`_part_targets` so that its calls' wall times (ms) go
    into ``parts``; unwrapped on exit."""
    saved = []
    for name, (owner, attr) in _part_targets().items():
        fn = getattr(owner, attr)
        times = parts.setdefault(name, [])

        def timed(*args, _fn=fn, _times=times, **kwargs):
            t0 = time.perf_counter()
            out = _fn(*args, **kwargs)
            _times.append((time.perf_counter() - t0) * 1e3)
            return out

        saved.append((owner, attr, fn))
        setattr(owner, attr, timed)
    try:
        yield
    finally:
        for owner, attr, fn in saved:
            setattr(owner, attr, fn)


def one_task(
    task: str,
    duration: float,
    seed: int,
    extra: list[str],
    *,
    parts: bool = False,
    realtime: bool = False,
) -> dict:
    calls: list[tuple[float, float]] = []
    act = value_mpc.ValueMPC.act
    part_times: dict[str, list[float]] = {}

    def timed_act(self, *args, **kwargs):
        u, info = act(self, *args, **kwargs)
        calls.append((info.compute_time * 1e3, info.rollout_time * 1e3))
        return u, info

    value_mpc.ValueMPC.act = timed_act
    try:
        with tempfile.TemporaryDirectory() as tmp:
            argv = ["track", "--task", task, "--duration", str(duration)]
            argv += ["--seed", str(seed)]
            argv += ["--realtime"] if realtime else ["--delay-ms", "8"]
            argv += ["--latency", "next", "--no-video", "--json", "--out", tmp]
            argv += extra
            timing = _timed_parts(part_times) if parts else contextlib.nullcontext()
            with contextlib.redirect_stdout(io.StringIO()), timing:
                if gcmpc_main(argv) != 0:
                    raise SystemExit(f"gcmpc {' '.join(argv)} failed")
            ep = np.load(Path(tmp) / "episode.npz")
            cycle, late, used = ep["compute_ms"], ep["late"], ep["samples"]
    finally:
        value_mpc.ValueMPC.act = act
    # the warm-up's calls come first, before the clock: the run's are the last
    n = min(len(cycle), len(calls))
    step = np.array([c[0] for c in calls[len(calls) - n :]])
    roll = np.array([c[1] for c in calls[len(calls) - n :]])
    cycle, late, used = cycle[:n], late[:n].astype(bool), used[:n]
    split = {}
    for name, rows in (("late", late), ("on_time", ~late)):
        if rows.any():
            split[name] = {
                "cycles": int(rows.sum()),
                "cycle_ms": float(np.mean(cycle[rows])),
                "rollout_ms": float(np.mean(roll[rows])),
                "mppi_rest_ms": float(np.mean((step - roll)[rows])),
                "outside_ms": float(np.mean((cycle - step)[rows])),
                "rollouts": float(np.mean(used[rows])),
            }
    return {
        "task": task,
        "cycles": int(n),
        "cycle_ms": float(np.median(cycle)),
        "rollout_ms": float(np.median(roll)),
        "mppi_rest_ms": float(np.median(step - roll)),
        "outside_ms": float(np.median(cycle - step)),
        "not_rollout_ms": float(np.median(cycle - roll)),
        "parts_ms": {name: float(np.median(v)) for name, v in part_times.items() if v},
        "late_split": split if realtime else {},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="flat,slope,ramps")
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--flags", default="", help="more gcmpc track flags, e.g. '--samples 20'"
    )
    ap.add_argument(
        "--parts", action="store_true", help="also time the cycle's pieces apart"
    )
    ap.add_argument(
        "--realtime",
        action="store_true",
        help="run --realtime (a time budget, late commands) and split the late "
        "cycles from those on time",
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = [
        one_task(
            t,
            args.duration,
            args.seed,
            args.flags.split(),
            parts=args.parts,
            realtime=args.realtime,
        )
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
    if args.realtime:
        print(
            "task | cycles | count | cycle ms | rollout | MPPI rest | outside MPPI "
            "| rollouts  (means)"
        )
        for r in rows:
            for name, g in r["late_split"].items():
                print(
                    f"{r['task']} | {name} | {g['cycles']} | {g['cycle_ms']:.2f} | "
                    f"{g['rollout_ms']:.2f} | {g['mppi_rest_ms']:.2f} | "
                    f"{g['outside_ms']:.2f} | {g['rollouts']:.1f}"
                )
    if args.parts:
        names = list(_part_targets())
        print("task | " + " | ".join(names) + "  (ms per call, medians)")
        for r in rows:
            got = r["parts_ms"]
            cells = (f"{got[n]:.3f}" if n in got else "-" for n in names)
            print(f"{r['task']} | " + " | ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
