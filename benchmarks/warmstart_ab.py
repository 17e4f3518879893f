"""The MPC's rollouts with and without the solver's warm start, state by state.

Records the states of a lock-step run of the shipped value (``gcmpc track``'s
setting, every ``--every``-th cycle; ``benchmarks/prediction_error.py``'s
recording) and, from each, rolls out one batch of K rollouts (the plan there plus
noise of the MPC's sigma, held per knot as MPPI holds them) on the MPC's model
with ``controller.mpc_warmstart`` on and off, alternated ``--reps`` times through
one thread pool (the MPPI's threads and chunking). Per state the ratio of the two
medians; over the states its median, p10 and p90, and the share of states where
the cold start was cheaper. Run it on an idle machine:

    python benchmarks/warmstart_ab.py [--tasks flat,slope,ramps] [--duration 12] \\
        [--every 10] [--reps 8] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

sys.path.insert(0, str(Path(__file__).parent))
from prediction_error import record  # noqa: E402

from gcmpc.mppi import default_chunk_size, held_controls  # noqa: E402


def one_task(task: str, duration: float, every: int, reps: int, seed: int) -> dict:
    ccfg, terrain, _plant, snaps, _sub = record(task, duration, every, seed)
    if not snaps:
        raise SystemExit(f"{task}: the run recorded no states")
    dt = ccfg.model_dt
    hold = int(round(ccfg.control_period / dt))
    K = ccfg.num_samples
    nthread = ccfg.nthread or os.cpu_count() or 1
    chunk = default_chunk_size(K, nthread)
    models = {}
    for warm in (True, False):
        t = replace(ccfg, mpc_warmstart=warm).task("flat")
        m = t.mpc_model(terrain, timestep=dt)
        datas = [mujoco.MjData(m) for _ in range(nthread)]
        models[warm] = (m, t.scene_refresh(m, terrain), datas)
    rng = np.random.default_rng(seed)
    sigma = np.sqrt(np.asarray(ccfg.sigma))
    ratios, warm_ms, cold_ms = [], [], []
    with mj_rollout.Rollout(nthread=nthread) as pool:
        for _ps, state, plan in snaps:
            knots = plan + rng.normal(0.0, 1.0, (K, *plan.shape)) * sigma
            ctrl = held_controls(knots, hold)
            x0 = np.tile(state, (K, 1))
            out = np.empty((K, ctrl.shape[1], state.size))
            took: dict[bool, list[float]] = {True: [], False: []}
            for r in range(reps):
                for warm in (True, False) if r % 2 == 0 else (False, True):
                    m, refresh, datas = models[warm]
                    if refresh is not None:
                        refresh(state)
                    t0 = time.perf_counter()
                    pool.rollout(
                        [m] * K,
                        datas,
                        x0,
                        ctrl,
                        nstep=ctrl.shape[1],
                        state=out,
                        chunk_size=chunk,
                    )
                    took[warm].append(time.perf_counter() - t0)
            w, c = float(np.median(took[True])), float(np.median(took[False]))
            ratios.append(c / w)
            warm_ms.append(w * 1e3)
            cold_ms.append(c * 1e3)
    ratios_a = np.array(ratios)
    return {
        "task": task,
        "states": len(snaps),
        "num_samples": K,
        "steps": int(ctrl.shape[1]),
        "model_dt": dt,
        "nthread": nthread,
        "warm_ms": float(np.median(warm_ms)),
        "cold_ms": float(np.median(cold_ms)),
        "ratio_median": float(np.median(ratios_a)),
        "ratio_p10": float(np.percentile(ratios_a, 10)),
        "ratio_p90": float(np.percentile(ratios_a, 90)),
        "cold_cheaper_share": float((ratios_a < 1.0).mean()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="flat,slope,ramps")
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--reps", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = [
        one_task(t, args.duration, args.every, args.reps, args.seed)
        for t in args.tasks.split(",")
        if t
    ]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(
        "task | states | K x steps | warm start ms | cold start ms | cold / warm "
        "(median; p10-p90) | states cheaper cold"
    )
    for r in rows:
        print(
            f"{r['task']} | {r['states']} | {r['num_samples']} x {r['steps']} | "
            f"{r['warm_ms']:.2f} | {r['cold_ms']:.2f} | {r['ratio_median']:.3f} "
            f"({r['ratio_p10']:.3f}-{r['ratio_p90']:.3f}) | "
            f"{100 * r['cold_cheaper_share']:.0f} %"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
