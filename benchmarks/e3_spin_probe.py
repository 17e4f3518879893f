"""What the slope value says about the states of one E3 run before and during a
spin: the run as ``gcmpc reproduce`` makes it (same seed for the same index,
lock-step), and, for every cycle in a time window, the plant's observation with
the goal V is asked about (the last knot's), V there, and V(spun) - V for the
same state spun at w rad/s (gyro z raised by w and the wheel speeds changed as
for a spin on the spot, as ``benchmarks/value_spin_probe.py`` does). V is a
cost-to-go: below zero, the value prefers the spin to the state as it is.

    python benchmarks/e3_spin_probe.py --run 19 --from 18.5 --to 20.6 \
        [--model-dt 0.005] [--json FILE]

Prints the spin's onset (the first cycle over 4 rad/s), the pose, the goal and
the slope along the heading every 5th cycle of the window, and per w the mean of
V(spun) - V and the share of states below zero, before and after the onset.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace

import numpy as np

from gcmpc.diablo.cost import OBS_NAMES_NO_YAW
from gcmpc.diablo.scenarios import SPIN_YAW_RATE, TrackConfig, build
from gcmpc.diablo.values import load_value, shipped_value
from gcmpc.experiments import e3
from gcmpc.loop import run_episode

SPINS = (-12.0, -6.0, -3.0, 3.0, 6.0, 12.0)
#: wheel speed difference per rad/s of yaw rate (fitted in docs/slope_values.md)
WHEEL_DIFF_PER_YAW_RATE = 5.34


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=int, default=19, help="E3 slope run index")
    ap.add_argument("--from", dest="t0", type=float, default=18.5)
    ap.add_argument("--to", dest="t1", type=float, default=20.6)
    ap.add_argument("--model-dt", type=float, default=e3.MODEL_DT)
    ap.add_argument("--value", default="slope_dr", help="shipped name or a path")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if not 0 <= args.t0 < args.t1:
        raise SystemExit("need 0 <= --from < --to")
    path = str(shipped_value(args.value) or args.value)
    trials, _ = e3.plan({"slope": path}, runs=args.run + 1, model_dt=args.model_dt)
    trial = next(t for t in trials if t.index == args.run)
    ccfg = replace(trial.controller, seed=trial.mppi_seed, nthread=trial.nthread)
    trained = load_value(path, kind="slope", max_batch=ccfg.num_samples)
    cfg = TrackConfig(
        task=trial.task,
        value=path,
        video=False,
        reference=trial.reference,
        controller=ccfg,
        sim=replace(trial.sim, duration_s=args.t1),
    )
    task, terrain, _, planner, controller = build(cfg, trained, terrain=trial.terrain)
    plant = task.make_plant(terrain, plant_dt=cfg.sim.plant_dt)
    H, dt = controller.horizon, cfg.sim.control_period
    rec: list[tuple] = []

    def on_cycle(k: int, p) -> None:
        if args.t0 <= p.time <= args.t1:
            sd = p.sensors(p.mpc_state())
            pose = np.array(p.pose())
            goal = planner.goals(p.time, pose, H=H, dt=dt)[-1]
            rec.append((p.time, task.observation(sd).copy(), goal.copy(), pose))

    try:
        run_episode(
            plant,
            controller,
            planner,
            task=task,
            sim=cfg.sim,
            on_cycle=on_cycle,
            start=cfg.sim.start_pose,
        )
    finally:
        controller.close()
    if not rec:
        raise SystemExit("the run ended before --from")
    names = list(OBS_NAMES_NO_YAW)
    gz, lw, rw = (
        names.index(n) for n in ("gyro_z", "left_wheel_vel", "right_wheel_vel")
    )
    t = np.array([r[0] for r in rec])
    obs = np.array([r[1] for r in rec])
    goals = np.array([r[2] for r in rec])
    poses = np.array([r[3] for r in rec])
    v = trained.value
    base = v(obs, goals)
    dv = {}
    for w in SPINS:
        o = obs.copy()
        o[:, gz] += w
        o[:, rw] += 0.5 * WHEEL_DIFF_PER_YAW_RATE * w
        o[:, lw] -= 0.5 * WHEEL_DIFF_PER_YAW_RATE * w
        dv[w] = v(o, goals) - base
    spinning = np.abs(obs[:, gz]) > SPIN_YAW_RATE
    onset = float(t[np.argmax(spinning)]) if spinning.any() else None
    print(f"run {args.run} at {args.model_dt * 1e3:g} ms: spin onset {onset} s")
    slope = getattr(terrain, "slope_ahead", None)
    for i in range(0, len(t), 5):
        x, y, yaw = poses[i][:3]
        ahead = np.degrees(float(slope(x, y, yaw))) if slope else 0.0
        cells = " ".join(f"{w:+g}:{dv[w][i]:+.0f}" for w in SPINS)
        print(
            f"  t {t[i]:.2f} ({x:+.2f}, {y:+.2f}) yaw {np.degrees(yaw):+.0f} deg, "
            f"gyro z {obs[i, gz]:+.2f}, goal {np.round(goals[i], 2)}, slope ahead "
            f"{ahead:+.1f} deg; V {base[i]:.0f}; V(spun) - V {cells}"
        )
    cut = onset if onset is not None else args.t1
    summary = {}
    for name, m in (("before", t < cut), ("after", t >= cut)):
        if not m.any():
            continue
        summary[name] = {
            f"{w:+g}": {
                "mean": float(dv[w][m].mean()),
                "below_zero": float((dv[w][m] < 0).mean()),
            }
            for w in SPINS
        }
        cells = "  ".join(
            f"{k}: {s['mean']:+.0f} ({100 * s['below_zero']:.0f} %)"
            for k, s in summary[name].items()
        )
        print(f"{name} the onset ({int(m.sum())} states): mean V(spun) - V {cells}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {
                    "run": args.run,
                    "model_dt": args.model_dt,
                    "onset_s": onset,
                    "t": t.tolist(),
                    "V": base.tolist(),
                    "goals": goals.tolist(),
                    "dV": {f"{w:+g}": dv[w].tolist() for w in SPINS},
                    "summary": summary,
                },
                f,
                indent=1,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
