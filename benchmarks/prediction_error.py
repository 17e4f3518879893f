"""How well the MPC's internal model predicts the plant: open-loop prediction error
over the horizon, by MPC ground model and internal timestep, from states of a real
run; and what a surrogate step costs.

A tracking run (``gcmpc track``'s scenario and shipped value for ``--task``, in
lock-step) records every ``--every``-th cycle: the plant's full state and the plan
the MPC chose there. From each such state the plan is then played open loop

- on the plant itself (the closed-chain Diablo at 1 ms, its low-level control): the
  truth;
- on the surrogate of each variant: ground model ``exact`` (the terrain itself, a
  heightfield on the sloped field), ``plane`` or ``wheels``
  (:mod:`gcmpc.diablo.ground`), at each internal step ``--dts``.

Reported per variant (mean over the recorded states): the base position error (m)
and the yaw and pitch errors (deg) against the plant at 0.1, 0.2 and the whole
horizon, the same against the exact-ground surrogate at the same step (how far a
cheap ground moves the prediction from the heightfield model), and the median
cost of one surrogate step (us), timed on the state of the run.

    python benchmarks/prediction_error.py [--task slope] [--every 25]
        [--duration 10] [--grounds exact,plane,wheels] [--dts 0.0025,0.005,0.01]
        [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace

import mujoco
import numpy as np

from gcmpc.diablo.scenarios import TrackConfig, build, scenario_value
from gcmpc.loop import SimConfig

FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS
CHECK_S = (0.1, 0.2)


def _pose(states: np.ndarray, nq: int) -> np.ndarray:
    """(N, 5) base x, y, z, yaw, pitch of surrogate full physics states (N, n)."""
    q = states[:, 1 : 1 + nq]
    w, x, y, z = q[:, 3], q[:, 4], q[:, 5], q[:, 6]
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    return np.c_[q[:, 0], q[:, 1], q[:, 2], yaw, pitch]


def record(task: str, duration: float, every: int, seed: int):
    """Run the scenario; return (controller config, terrain, snapshots), each
    snapshot (plant state, surrogate state, plan (H, nu))."""
    cfg = TrackConfig(task=task, video=False, sim=SimConfig(duration_s=duration))
    trained = scenario_value(task, "auto")
    if trained is not None:
        cfg = replace(cfg, controller=replace(trained.controller, seed=seed))
    _task, terrain, _ref, planner, mpc = build(cfg, trained)
    plant = _task.make_plant(terrain, plant_dt=cfg.sim.plant_dt)
    plant.reset(None)
    mpc.reset()
    sub = cfg.sim.substeps
    H, dt = mpc.horizon, cfg.sim.control_period
    nphys = mujoco.mj_stateSize(plant.model, FULL)
    snaps = []
    try:
        for k in range(int(round(duration / dt))):
            state = plant.mpc_state()
            goals = planner.goals(k * dt, plant.pose(), H=H, dt=dt)
            u, info = mpc.act(state, goals)
            if k % every == 0 and k > 0:
                ps = np.empty(nphys)
                mujoco.mj_getState(plant.model, plant.data, ps, FULL)
                snaps.append((ps, state.copy(), np.array(info.plan)))
            plant.set_command(u)
            plant.step(sub)
            if _task.fallen(plant.sensors()):
                break
    finally:
        mpc.close()
    return cfg.controller, terrain, plant, snaps, sub


def truth(plant, snap, sub: int) -> np.ndarray:
    """The plant's surrogate states after each knot of the plan (H, n)."""
    ps, _state, plan = snap
    mujoco.mj_setState(plant.model, plant.data, ps, FULL)
    mujoco.mj_forward(plant.model, plant.data)
    out = []
    for u in plan:
        plant.set_command(u)
        plant.step(sub)
        out.append(plant.mpc_state().copy())
    return np.array(out)


def predict(model, data, refresh, snap, hold: int) -> np.ndarray:
    """The surrogate's states after each knot of the plan (H, n)."""
    _ps, state, plan = snap
    if refresh is not None:
        refresh(state)
    mujoco.mj_setState(model, data, state, FULL)
    out = np.empty((len(plan), state.size))
    for j, u in enumerate(plan):
        data.ctrl[:] = u
        mujoco.mj_step(model, data, nstep=hold)
        mujoco.mj_getState(model, data, out[j], FULL)
    return out


def step_us(model, data, refresh, snaps, hold: int, repeats: int = 5) -> float:
    """Median microseconds per surrogate step over the recorded plans."""
    times = []
    for _ in range(repeats):
        for snap in snaps:
            t0 = time.perf_counter()
            predict(model, data, refresh, snap, hold)
            times.append((time.perf_counter() - t0) / (len(snap[2]) * hold))
    return float(np.median(times) * 1e6)


def errors(pred: np.ndarray, ref: np.ndarray, nq: int, knots: list[int]) -> dict:
    a, b = _pose(pred, nq), _pose(ref, nq)
    pos = np.linalg.norm(a[:, :3] - b[:, :3], axis=-1)
    yaw = np.degrees(np.abs(np.angle(np.exp(1j * (a[:, 3] - b[:, 3])))))
    pitch = np.degrees(np.abs(a[:, 4] - b[:, 4]))
    return {
        f"{name}@{k}": float(v[k - 1])
        for k in knots
        for name, v in (("pos_m", pos), ("yaw_deg", yaw), ("pitch_deg", pitch))
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", choices=("flat", "slope", "ramps"), default="slope")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--every", type=int, default=25, help="record every N cycles")
    ap.add_argument("--grounds", default="exact,plane,wheels")
    ap.add_argument("--dts", default="0.0025,0.005,0.01")
    ap.add_argument(
        "--opts",
        default="",
        help="surrogate solver variants of benchmarks/tail.py (e.g. iter-2,pgs), "
        "each on the first ground at every step",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    grounds = [g for g in args.grounds.split(",") if g]
    dts = [float(x) for x in args.dts.split(",") if x]
    from tail import VARIANTS

    opts = {n: VARIANTS[n][0]["model_opt"] for n in args.opts.split(",") if n}

    ccfg, terrain, plant, snaps, sub = record(
        args.task, args.duration, args.every, args.seed
    )
    if not snaps:
        raise SystemExit("the run recorded no states (it fell at once?)")
    H = len(snaps[0][2])
    period = ccfg.control_period
    knots = sorted({*(int(round(s / period)) for s in CHECK_S if s / period <= H), H})
    truths = [truth(plant, s, sub) for s in snaps]
    rows = []
    exact_pred: dict[float, list[np.ndarray]] = {}
    for dt in dts:
        hold = int(round(period / dt))
        variants = [(g, "") for g in ["exact", *[g for g in grounds if g != "exact"]]]
        variants += [(grounds[0], name) for name in opts]
        for ground, opt in variants:
            task = replace(ccfg, mpc_ground=ground, model_dt=dt).task("flat")
            model = task.mpc_model(terrain, timestep=dt)
            for key, value in opts.get(opt, {}).items():
                setattr(model.opt, key, value)
            data = mujoco.MjData(model)
            refresh = task.scene_refresh(model, terrain)
            nq = model.nq
            preds = [predict(model, data, refresh, s, hold) for s in snaps]
            if ground == "exact" and not opt:
                exact_pred[dt] = preds
            if ground not in grounds:
                continue
            vs_plant = [
                errors(p, t, nq, knots) for p, t in zip(preds, truths, strict=True)
            ]
            vs_exact = [
                errors(p, e, nq, knots)
                for p, e in zip(preds, exact_pred[dt], strict=True)
            ]
            row = {
                "ground": ground + (f" {opt}" if opt else ""),
                "model_dt": dt,
                "step_us": step_us(model, data, refresh, snaps, hold),
                "vs_plant": {
                    k: float(np.mean([e[k] for e in vs_plant])) for k in vs_plant[0]
                },
                "vs_exact": {
                    k: float(np.mean([e[k] for e in vs_exact])) for k in vs_exact[0]
                },
            }
            rows.append(row)
    report = {
        "task": args.task,
        "states": len(snaps),
        "horizon_knots": H,
        "control_period": period,
        "knots": knots,
        "rows": rows,
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(
        f"{args.task}: {len(snaps)} states, plans of {H} knots ({H * period:.2f} s); "
        "mean errors against the plant (and against the exact ground at the same step)"
    )
    head = ["ground", "dt ms", "us/step"]
    for k in knots:
        head += [f"pos@{k * period:.2f}s m", f"yaw@{k * period:.2f}s deg"]
    head += [f"pitch@{H * period:.2f}s deg", f"pos vs exact@{H * period:.2f}s m"]
    print(" | ".join(head))
    for r in rows:
        cells = [r["ground"], f"{r['model_dt'] * 1e3:g}", f"{r['step_us']:.1f}"]
        for k in knots:
            cells += [
                f"{r['vs_plant'][f'pos_m@{k}']:.4f}",
                f"{r['vs_plant'][f'yaw_deg@{k}']:.2f}",
            ]
        cells += [
            f"{r['vs_plant'][f'pitch_deg@{H}']:.2f}",
            f"{r['vs_exact'][f'pos_m@{H}']:.4f}",
        ]
        print(" | ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
