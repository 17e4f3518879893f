"""What one surrogate step costs in the rollout engine, model variant by variant.

The MPC's batch (K rollouts of the SH horizon at the 5 ms step, from perturbed
stands, the stand's controls plus noise) through ``mujoco.rollout`` on all threads,
one variant after the other within each repetition so that the machine's drift
hits them alike. Variants: the surrogate as it was (visual geoms, island
discovery), each of the two cuts alone, the MPC's model now (``DiabloTask.
mpc_model``: neither), and that with the PGS solver. Every variant's rollouts are
compared with the first's (``max |diff|``: 0 where the cut changes nothing).

    python benchmarks/step_cost.py [--reps 200] [--dt 0.005] [--ground wheels] [--json]
    python benchmarks/step_cost.py --breakdown [--reps 60]

``--breakdown`` runs instead the MPC's model now with one part of the step switched
off or changed at a time (no constraints, no contacts, no sensors, Euler, ...):
where its time goes, with ``max |diff|`` saying how far each changes the rollouts.

Every variant runs with MuJoCo's stage timers off, as :class:`gcmpc.mppi.MPPI`
runs its rollouts (:func:`gcmpc.machine.mujoco_timers`), but the one named
"stage timers on": the same model with the clock the Python bindings set, as
every rollout ran before.

Reported: per variant the median call time (ms), us per step per thread, and the
median over repetitions of its time over the first variant's in the same
repetition.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import mujoco
import numpy as np
from mujoco import rollout

from gcmpc.diablo.ground import LocalPlanes
from gcmpc.diablo.model import surrogate_spec
from gcmpc.machine import mujoco_timers

_D = mujoco.mjtDisableBit
#: name -> (keep visual geoms, island discovery, solver)
VARIANTS = {
    "earlier (visual geoms, islands)": (True, True, mujoco.mjtSolver.mjSOL_NEWTON),
    "no islands": (True, False, mujoco.mjtSolver.mjSOL_NEWTON),
    "no visual geoms": (False, True, mujoco.mjtSolver.mjSOL_NEWTON),
    "MPC model now (neither)": (False, False, mujoco.mjtSolver.mjSOL_NEWTON),
    "now + PGS": (False, False, mujoco.mjtSolver.mjSOL_PGS),
    "now, stage timers on": (False, False, mujoco.mjtSolver.mjSOL_NEWTON),
}
#: the variant that runs with MuJoCo's stage timers on (the others: off)
TIMED = "now, stage timers on"


#: ``--breakdown``: name -> (disable flags, solver options) on the MPC's model now
BREAKDOWN = {
    "MPC model now": (0, {}),
    TIMED: (0, {}),
    "no sensors": (int(_D.mjDSBL_SENSOR), {}),
    "no joint limits": (int(_D.mjDSBL_LIMIT), {}),
    "no contacts": (int(_D.mjDSBL_CONTACT), {}),
    "no constraints at all": (int(_D.mjDSBL_CONSTRAINT), {}),
    "no solver warm start": (int(_D.mjDSBL_WARMSTART), {}),
    "Euler integrator": (0, {"integrator": int(mujoco.mjtIntegrator.mjINT_EULER)}),
    "elliptic cones": (0, {"cone": int(mujoco.mjtCone.mjCONE_ELLIPTIC)}),
    "CG solver": (0, {"solver": int(mujoco.mjtSolver.mjSOL_CG)}),
}


def build_breakdown(flags: int, opts: dict, dt: float, ground) -> mujoco.MjModel:
    model = build(False, False, mujoco.mjtSolver.mjSOL_NEWTON, dt, ground)
    model.opt.disableflags |= flags
    for k, v in opts.items():
        setattr(model.opt, k, v)
    return model


def build(visual: bool, islands: bool, solver, dt: float, ground) -> mujoco.MjModel:
    model = surrogate_spec(ground, timestep=dt, visual=visual).compile()
    if islands:
        model.opt.disableflags &= ~int(_D.mjDSBL_ISLAND)
    else:
        model.opt.disableflags |= int(_D.mjDSBL_ISLAND)
    model.opt.solver = solver
    return model


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=200)
    ap.add_argument("--samples", type=int, default=30)
    ap.add_argument("--knots", type=int, default=40, help="10 ms knots (SH: 40)")
    ap.add_argument("--dt", type=float, default=0.005)
    ap.add_argument("--nthread", type=int, default=os.cpu_count() or 1)
    ap.add_argument(
        "--ground",
        choices=("flat", "wheels"),
        default="flat",
        help="flat ground, or the per-wheel planes the MPC has on the sloped field "
        "(posed flat here)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--breakdown",
        action="store_true",
        help="the MPC's model with one part of the step off or changed at a time",
    )
    args = ap.parse_args(argv)
    ground = None if args.ground == "flat" else LocalPlanes(args.ground)
    if args.breakdown:
        models = {
            n: build_breakdown(f, o, args.dt, ground) for n, (f, o) in BREAKDOWN.items()
        }
    else:
        models = {n: build(*v, args.dt, ground) for n, v in VARIANTS.items()}
    first = next(iter(models.values()))
    K = args.samples
    nstep = args.knots * int(round(0.01 / args.dt)) + 1
    rng = np.random.default_rng(args.seed)
    data = mujoco.MjData(first)
    key = first.key("stand").id
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    states = np.empty((K, mujoco.mj_stateSize(first, spec)))
    for k in range(K):
        mujoco.mj_resetDataKeyframe(first, data, key)
        data.qvel[:] += rng.normal(0.0, 0.1, first.nv)
        mujoco.mj_forward(first, data)
        mujoco.mj_getState(first, data, states[k], spec)
    ctrl = first.key_ctrl[key] + rng.normal(0.0, 0.5, (K, nstep, first.nu))
    times = {n: [] for n in models}
    diffs = {}
    with rollout.Rollout(nthread=args.nthread) as pool:
        datas = {
            n: [mujoco.MjData(m) for _ in range(args.nthread)]
            for n, m in models.items()
        }
        ref = None
        for n, m in models.items():  # untimed: warm up, and the answers
            mujoco_timers(n == TIMED)
            out, _ = pool.rollout([m] * K, datas[n], states, ctrl, chunk_size=1)
            ref = out if ref is None else ref
            diffs[n] = float(np.abs(out - ref).max())
        for _ in range(args.reps):
            for n, m in models.items():
                mujoco_timers(n == TIMED)
                t0 = time.perf_counter()
                pool.rollout([m] * K, datas[n], states, ctrl, chunk_size=1)
                times[n].append(time.perf_counter() - t0)
    mujoco_timers(False)
    base = np.array(times[next(iter(models))])
    rows = []
    for n, ts in times.items():
        t = np.array(ts)
        rows.append(
            {
                "variant": n,
                "ngeom": int(models[n].ngeom),
                "p50_ms": float(np.median(t) * 1e3),
                "us_per_step_per_thread": float(
                    np.median(t) * 1e6 * args.nthread / (K * nstep)
                ),
                "ratio_to_first": float(np.median(t / base)),
                "max_abs_diff": diffs[n],
            }
        )
    report = {
        "ground": args.ground,
        "samples": K,
        "steps_per_rollout": nstep,
        "model_dt": args.dt,
        "nthread": args.nthread,
        "reps": args.reps,
        "rows": rows,
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(
        f"{K} rollouts x {nstep} steps at {args.dt * 1e3:g} ms, {args.nthread} "
        f"threads, {args.reps} repetitions"
    )
    print("variant | geoms | p50 ms | us/step/thread | / first | max |diff|")
    for r in rows:
        print(
            f"{r['variant']} | {r['ngeom']} | {r['p50_ms']:.2f} | "
            f"{r['us_per_step_per_thread']:.2f} | {r['ratio_to_first']:.3f} | "
            f"{r['max_abs_diff']:.3g}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
