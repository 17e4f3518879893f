"""Is the MPPI cycle's tail the machine or the work? ``gcmpc bench mppi``'s SH-5ms
loop (run it on an idle machine), and per cycle:

- ``step``: the full ``MPPI.step`` (ms);
- ``work``: the bare physics of the same cycle (``MPPI.physics_only``, the same
  rollouts from the same state) timed ``--repeats`` times, the fastest of them: what
  the cycle costs without the machine's own jitter; ``jitter`` is the first timing
  over the fastest;
- with ``--fixed-work``: ``gcmpc bench mppi --fixed-work``'s batch that never
  changes, timed twice after each of those repeats (runs ``a`` and ``b``), the
  fastest of each kept; ``work_at_median_speed`` is the work over run ``a``'s
  relative speed (the machine's stretches of speed taken out as well as its
  jitter: the cycle's own work alone) and ``fixed_work_at_median_speed`` run ``b``
  so adjusted (work that never changes: what the method leaves of the machine);
- with ``--solver``: the surrogate's solver iterations and constraint rows summed
  over every step of every rollout of the cycle, replayed one step at a time in
  Python after the timings (deterministic; slow, so off by default).

Reported: p50, p99 and p99 / p50 of each, the correlation of ``step`` and of the
solver counts with ``work``, and how clustered the slow cycles are (the chance
that the cycle after a slow one, above the 95th percentile, is slow too).

``--variant`` sets the MPC model's solver as ``benchmarks/tail.py``'s variant of
that name does (its ``model_opt``), the controlled copy left as it is.

    python benchmarks/tail_work.py [--cycles 500] [--repeats 3] [--fixed-work]
        [--variant NAME] [--solver] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import mujoco
import numpy as np

from gcmpc.commands.bench import CONTROL_PERIOD, SETTINGS, _FixedWork, _goal_sequence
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


def run(
    cycles: int,
    repeats: int,
    solver: bool,
    setting: str = "SH-5ms",
    fixed_work: bool = False,
    model_opt: dict | None = None,
) -> dict:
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
    for name, value in (model_opt or {}).items():
        setattr(model.opt, name, value)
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
    fixed_ab = np.full((total, 2, repeats), np.nan)
    fixed = None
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
            if fixed_work and i == WARMUP:
                fixed = _FixedWork(task, model, None, state, stand, mppi, seed=2)
            for r in range(repeats):
                phys[i, r] = mppi.physics_only(state)
                if fixed is not None:
                    fixed_ab[i, 0, r] = fixed.time()
                    fixed_ab[i, 1, r] = fixed.time()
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
        if fixed is not None:
            fixed.close()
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
    if fixed is not None:
        a, b = (fixed_ab[WARMUP:, j].min(axis=1) * ms for j in (0, 1))
        speed = a / np.median(a)
        out["fixed_work_same"] = fixed.same
        out["fixed_work_ms"] = pct(a)
        out["work_at_median_speed"] = pct(work / speed)
        out["fixed_work_at_median_speed"] = pct(b / speed)
        out["corr_work_fixed_work"] = float(np.corrcoef(work, a)[0, 1])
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
    ap.add_argument("--fixed-work", action="store_true")
    ap.add_argument("--variant", default="default")
    ap.add_argument("--solver", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.cycles < 2 or args.repeats < 1:
        raise SystemExit("need --cycles >= 2 and --repeats >= 1")
    from tail import VARIANTS  # benchmarks/tail.py, beside this file

    choices = ["default"] + [n for n, (k, _) in VARIANTS.items() if "model_opt" in k]
    if args.variant not in choices:
        names = choices
        raise SystemExit(
            f"--variant {args.variant!r}: not a solver variant of benchmarks/tail.py; "
            f"choose from {', '.join(names)}"
        )
    r = run(
        args.cycles,
        args.repeats,
        args.solver,
        fixed_work=args.fixed_work,
        model_opt=VARIANTS[args.variant][0].get("model_opt"),
    )
    r["variant"] = args.variant
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    print(f"{r['setting']}, {r['cycles']} cycles, {r['falls']} falls of the copy")
    for name in (
        "step_ms",
        "work_ms",
        "jitter",
        "fixed_work_ms",
        "work_at_median_speed",
        "fixed_work_at_median_speed",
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
    if "corr_work_fixed_work" in r:
        print(f"  corr(work, fixed work) {r['corr_work_fixed_work']:.3f}")
    print(f"  P(slow | previous slow) {r['slow_after_slow']:.2f}")
    if "corr_work_iterations" in r:
        print(
            f"  corr(work, iterations) {r['corr_work_iterations']:.3f}, "
            f"corr(work, constraint rows) {r['corr_work_rows']:.3f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
