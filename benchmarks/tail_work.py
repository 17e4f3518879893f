"""Is the MPPI cycle's tail the machine or the work? ``gcmpc bench mppi``'s SH-5ms
loop (run it on an idle machine), and per cycle:

- ``step``: the full ``MPPI.step`` (ms);
- ``work``: the bare physics of the same cycle (``MPPI.physics_only``, the same
  rollouts from the same state) timed ``--repeats`` times, the fastest of them: what
  the cycle costs without the machine's own jitter; ``jitter`` is the first timing
  over the fastest;
- with ``--solver``: the surrogate's solver iterations and constraint rows summed
  over every step of every rollout of the cycle, replayed one step at a time in
  Python after the timings (deterministic; slow, so off by default).

Reported: p50, p99 and p99 / p50 of each, the correlation of ``step`` and of the
solver counts with ``work``, and how clustered the slow cycles are (the chance
that the cycle after a slow one, above the 95th percentile, is slow too).

    python benchmarks/tail_work.py [--cycles 500] [--repeats 3] [--solver] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import mujoco
import numpy as np

from gcmpc.commands.bench import CONTROL_PERIOD, SETTINGS, _goal_sequence
from gcmpc.diablo import load_surrogate
from gcmpc.diablo.task import DiabloTask
from gcmpc.mppi import DIABLO_SIGMA, MPPI, MPPIConfig

WARMUP = 20
FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


def solver_counts(model, data, state: np.ndarray, ctrl: np.ndarray) -> tuple[int, int]:
    """(solver iterations, constraint rows) summed over every step of the rollouts
    of ``ctrl`` (K, steps, nu) from ``state``."""
    iters = rows = 0
    for k in range(ctrl.shape[0]):
        mujoco.mj_setState(model, data, state, FULL)
        for s in range(ctrl.shape[1]):
            data.ctrl[:] = ctrl[k, s]
            mujoco.mj_step(model, data)
            iters += int(data.solver_niter[0])
            rows += int(data.nefc)
    return iters, rows


def run(cycles: int, repeats: int, solver: bool, setting: str = "SH-5ms") -> dict:
    s = SETTINGS[setting]
    sim = load_surrogate(None, timestep=s.model_dt)
    simdata = mujoco.MjData(sim)
    key = sim.key("stand").id
    cfg = MPPIConfig(
        num_samples=s.num_samples,
        horizon=s.horizon,
        control_period=CONTROL_PERIOD,
        noise_sigma=DIABLO_SIGMA,
        seed=0,
        include_nominal=False,  # as gcmpc bench mppi times it
        noise_knots=None,
    )
    task = DiabloTask(sigma=DIABLO_SIGMA, temperature=cfg.temperature)
    model = task.mpc_model(None, timestep=s.model_dt)
    rng = np.random.default_rng(1)
    stand = sim.key_ctrl[key].copy()

    def reset() -> None:
        mujoco.mj_resetDataKeyframe(sim, simdata, key)
        simdata.qvel[:] += rng.normal(0.0, 0.1, sim.nv)
        mujoco.mj_forward(sim, simdata)

    state = np.empty(mujoco.mj_stateSize(sim, FULL))
    total = WARMUP + cycles
    step = np.empty(total)
    phys = np.empty((total, repeats))
    states, ctrls = [], []
    falls = 0
    with MPPI(model, task.running_cost, config=cfg) as mppi:
        mppi.reset(np.tile(stand, (s.horizon, 1)))
        reset()
        t_sim = 0.0
        for i in range(total):
            mujoco.mj_getState(sim, simdata, state, FULL)
            t0 = time.perf_counter()
            u, _ = mppi.step(state, _goal_sequence(t_sim, s.horizon))
            step[i] = time.perf_counter() - t0
            for r in range(repeats):
                phys[i, r] = mppi.physics_only(state)
            if solver and i >= WARMUP:
                states.append(state.copy())
                ctrls.append(mppi._ctrl.copy())
            simdata.ctrl[:] = u
            mujoco.mj_step(sim, simdata, nstep=mppi.hold)
            t_sim += CONTROL_PERIOD
            if not np.isfinite(simdata.qpos).all() or task.fallen(simdata.sensordata):
                falls += 1
                reset()
                mppi.reset(np.tile(stand, (s.horizon, 1)))
    ms = 1e3
    step, phys = step[WARMUP:] * ms, phys[WARMUP:] * ms
    work = phys.min(axis=1)

    def pct(a: np.ndarray) -> dict:
        p50, p99 = np.percentile(a, 50), np.percentile(a, 99)
        return {"p50": float(p50), "p99": float(p99), "p99_over_p50": float(p99 / p50)}

    slow = step > np.percentile(step, 95)
    out = {
        "setting": setting,
        "cycles": cycles,
        "repeats": repeats,
        "falls": falls,
        "step_ms": pct(step),
        "work_ms": pct(work),
        "jitter": pct(phys[:, 0] / work),
        "corr_step_work": float(np.corrcoef(step, work)[0, 1]),
        "slow_after_slow": float(
            (slow[1:] & slow[:-1]).sum() / max(1, slow[:-1].sum())
        ),
    }
    if solver:
        rd = mujoco.MjData(model)
        counts = np.array(
            [solver_counts(model, rd, x, c) for x, c in zip(states, ctrls, strict=True)]
        )
        out["solver_iterations"] = pct(counts[:, 0])
        out["constraint_rows"] = pct(counts[:, 1])
        out["corr_work_iterations"] = float(np.corrcoef(work, counts[:, 0])[0, 1])
        out["corr_work_rows"] = float(np.corrcoef(work, counts[:, 1])[0, 1])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--solver", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.cycles < 2 or args.repeats < 1:
        raise SystemExit("need --cycles >= 2 and --repeats >= 1")
    r = run(args.cycles, args.repeats, args.solver)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    print(f"{r['setting']}, {r['cycles']} cycles, {r['falls']} falls of the copy")
    for name in (
        "step_ms",
        "work_ms",
        "jitter",
        "solver_iterations",
        "constraint_rows",
    ):
        if name in r:
            p = r[name]
            print(
                f"  {name:18s} p50 {p['p50']:9.3f}  p99 {p['p99']:9.3f}  "
                f"p99/p50 {p['p99_over_p50']:.3f}"
            )
    print(f"  corr(step, work) {r['corr_step_work']:.3f}")
    print(f"  P(slow | previous slow) {r['slow_after_slow']:.2f}")
    if "corr_work_iterations" in r:
        print(
            f"  corr(work, iterations) {r['corr_work_iterations']:.3f}, "
            f"corr(work, constraint rows) {r['corr_work_rows']:.3f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
