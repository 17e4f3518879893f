"""Where the MPPI cycle's tail (p99) comes from: ``gcmpc bench mppi``'s SH-5ms
cycle under variants, alternated in one sitting (run it on an idle machine).

Variants: the thread pool's chunking (rollouts per task), Python's garbage
collector off during the timed cycles, MuJoCo's stage timers on (as every cycle
ran before :class:`gcmpc.mppi.MPPI` turned them off), and the surrogate's
per-step work (solver iterations, a fixed number of them with tolerance 0, the
PGS solver, pipeline stages switched off). Reported per
variant and round: p50, p99, p99 / p50 of the full cycle and of bare physics; then
the median over the rounds. ``--fixed-work`` also times the bench's unchanging
batch beside every cycle and reports the cycle's tail at the machine's median
speed (``speed_adjusted_p99_over_p50``, steadier from round to round than the raw
tail) beside the same adjustment of the batch's second run
(``fixed_work_adjusted_p99_over_p50``: the machine's jitter alone, the floor of
the first); ``--rotate`` starts each round one
variant later and seeds round r with r (the states differ between rounds).

    python benchmarks/tail.py [--rounds 3] [--cycles 600] [--variants a,b,...]
        [--fixed-work] [--rotate] [--json]
"""

from __future__ import annotations

import argparse
import gc
import json
import sys

import mujoco
import numpy as np

import gcmpc.mppi
from gcmpc.commands.bench import SETTINGS, bench_mppi
from gcmpc.diablo.controller import ControllerConfig
from gcmpc.machine import mujoco_timers

_D = mujoco.mjtDisableBit


def _flags(*, warmstart: bool | None = None) -> int:
    """The MPC model's disable flags as the controller sets them (its default
    warm start, or ``warmstart``): what the flag variants below add to or take
    from."""
    cfg = (
        ControllerConfig()
        if warmstart is None
        else ControllerConfig(mpc_warmstart=warmstart)
    )
    return int(cfg.task("flat").mpc_model(None, timestep=0.005).opt.disableflags)


_FLAGS = _flags()
#: name -> (bench_mppi keyword arguments, gc off)
VARIANTS: dict[str, tuple[dict, bool]] = {
    "default": ({}, False),
    "chunk-1": ({"chunk_size": 1}, False),
    "chunk-2": ({"chunk_size": 2}, False),
    "chunk-8": ({"chunk_size": 8}, False),
    "chunk-15": ({"chunk_size": 15}, False),
    "gc-off": ({}, True),
    # MuJoCo's stage timers on: the clock the Python bindings set, read ~30
    # times a step (handled in main)
    "timers-on": ({}, False),
    "iter-2": ({"model_opt": {"iterations": 2}}, False),
    "iter-1": ({"model_opt": {"iterations": 1}}, False),
    "iter-3": ({"model_opt": {"iterations": 3}}, False),
    # Newton's stopping tolerance (the surrogate's 1e-6) and its line search
    "tol-1e-5": ({"model_opt": {"tolerance": 1e-5}}, False),
    "tol-1e-4": ({"model_opt": {"tolerance": 1e-4}}, False),
    "tol-1e-3": ({"model_opt": {"tolerance": 1e-3}}, False),
    "ls-3": ({"model_opt": {"ls_iterations": 3}}, False),
    "ls-1": ({"model_opt": {"ls_iterations": 1}}, False),
    # the line search's own tolerance (MuJoCo's default 0.01)
    "lstol-0.1": ({"model_opt": {"ls_tolerance": 0.1}}, False),
    "fixed-4": ({"model_opt": {"tolerance": 0.0}}, False),
    "pgs": ({"model_opt": {"solver": 0}}, False),
    # pipeline stages the surrogate may not need: joint limits (the servos keep
    # the joints inside their ranges), island discovery, the midphase
    "no-limit": ({"model_opt": {"disableflags": _FLAGS | _D.mjDSBL_LIMIT}}, False),
    "no-island": ({"model_opt": {"disableflags": _FLAGS | _D.mjDSBL_ISLAND}}, False),
    # the constraint solver from the smooth acceleration every step (the
    # default, controller.mpc_warmstart = false) or from the last step's (MuJoCo's
    # warm start), the surrogate's other flags kept
    "no-warmstart": ({"model_opt": {"disableflags": _flags(warmstart=False)}}, False),
    "warmstart": ({"model_opt": {"disableflags": _flags(warmstart=True)}}, False),
    # the surrogate's island discovery back on (it is off in surrogate.xml)
    "islands": (
        {"model_opt": {"disableflags": _FLAGS & ~int(_D.mjDSBL_ISLAND)}},
        False,
    ),
    "lean": (
        {
            "model_opt": {
                "disableflags": _FLAGS
                | _D.mjDSBL_LIMIT
                | _D.mjDSBL_ISLAND
                | _D.mjDSBL_MIDPHASE
            }
        },
        False,
    ),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--setting", default="SH-5ms", choices=sorted(SETTINGS))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--cycles", type=int, default=600)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--fixed-work", action="store_true")
    ap.add_argument("--rotate", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    names = [v for v in args.variants.split(",") if v]
    bad = [v for v in names if v not in VARIANTS]
    if bad:
        raise SystemExit(f"unknown variant(s) {bad}; choose from {', '.join(VARIANTS)}")
    rows: dict[str, list[dict]] = {n: [] for n in names}
    for rnd in range(args.rounds):
        shift = rnd % len(names) if args.rotate else 0
        for name in names[shift:] + names[:shift]:
            kw, gc_off = VARIANTS[name]
            timed = name == "timers-on"
            if timed:  # MPPI would turn them off when the bench builds it
                mujoco_timers(True)
                gcmpc.mppi.mujoco_timers = lambda enabled=None: True
            if gc_off:
                gc.collect()
                gc.disable()
            try:
                r = bench_mppi(
                    SETTINGS[args.setting],
                    cycles=args.cycles,
                    progress=False,
                    fixed_work=args.fixed_work,
                    seed=rnd if args.rotate else 0,
                    **kw,
                )
            finally:
                gc.enable()
                gcmpc.mppi.mujoco_timers = mujoco_timers
                mujoco_timers(False)
            rows[name].append(r)
    out = {}
    for name, rs in rows.items():
        med = {
            k: float(np.median([r[k] for r in rs]))
            for k in ("p50_ms", "p99_ms", "physics_ms", "physics_p99_ms", "mean_ess")
        }
        med["tail_ratio"] = med["p99_ms"] / med["p50_ms"]
        if args.fixed_work:
            adjusted = [r["speed_adjusted_p99_over_p50"] for r in rs]
            med["rounds_speed_adjusted"] = adjusted
            med["speed_adjusted_p99_over_p50"] = float(np.median(adjusted))
            floor = [r["fixed_work_adjusted_p99_over_p50"] for r in rs]
            med["rounds_fixed_work_adjusted"] = floor
            med["fixed_work_adjusted_p99_over_p50"] = float(np.median(floor))
        med["physics_tail_ratio"] = med["physics_p99_ms"] / med["physics_ms"]
        med["rounds_p50_ms"] = [r["p50_ms"] for r in rs]
        med["rounds_p99_ms"] = [r["p99_ms"] for r in rs]
        med["chunk_size"] = rs[0]["chunk_size"]
        med["resets"] = int(sum(r["resets"] for r in rs))
        out[name] = med
    if args.json:
        print(json.dumps({"setting": args.setting, "variants": out}, indent=2))
        return 0
    print(
        f"{args.setting}, {args.cycles} cycles x {args.rounds} rounds, medians "
        "over rounds"
    )
    print(
        "variant | chunk | p50 ms | p99 ms | p99/p50 | physics p50 | physics p99/p50 "
        "| mean ESS | resets"
        + (
            " | at median speed (rounds) | the same work so adjusted"
            if args.fixed_work
            else ""
        )
    )
    for name, m in out.items():
        print(
            f"{name} | {m['chunk_size']} | {m['p50_ms']:.2f} | {m['p99_ms']:.2f} | "
            f"{m['tail_ratio']:.2f} | {m['physics_ms']:.2f} | "
            f"{m['physics_tail_ratio']:.2f} | {m['mean_ess']:.2f} | {m['resets']}"
            + (
                f" | {m['speed_adjusted_p99_over_p50']:.2f} ("
                + " / ".join(f"{a:.2f}" for a in m["rounds_speed_adjusted"])
                + f") | {m['fixed_work_adjusted_p99_over_p50']:.2f}"
                if args.fixed_work
                else ""
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
