"""What two slope values say about the same states, at rest and spinning.

States: the plant's, every 10th cycle of ``gcmpc track --task slope --seed 0``
(lock-step, 8 s) with the first value, each with the goal the upper layer gave
it there. Each state is then also "spun": its yaw rate (gyro z) raised by w and
the wheel speeds changed as for a spin on the spot at w (the wheel speed
difference per yaw rate fitted on the run's own states). For each value and w,
the mean of V(o_spun, g) - V(o, g) over the states (V is a cost-to-go: below
zero, the value prefers the spin to the state as it is).

    python benchmarks/value_spin_probe.py A.npz B.npz [--json FILE]
"""

import argparse
import json

import numpy as np

from gcmpc.cli import build_parser
from gcmpc.commands.track import build, resolve
from gcmpc.diablo.cost import OBS_NAMES_NO_YAW
from gcmpc.diablo.values import load_value
from gcmpc.loop import run_episode

SPINS = (-36.0, -24.0, -12.0, -6.0, -3.0, -1.0, 1.0, 3.0, 6.0, 12.0, 24.0, 36.0)
#: spins at least this fast (rad/s) make the summary line
FAST = 12.0


def states(value: str, duration: float):
    cfg, trained = resolve(
        build_parser().parse_args(
            ["track", "--task", "slope", "--seed", "0", "--value", value,
             "--duration", str(duration), "--no-video", "--out", "/tmp/probe"]
        )
    )  # fmt: skip
    task, terrain, reference, planner, controller = build(cfg, trained)
    plant = task.make_plant(terrain, plant_dt=cfg.sim.plant_dt)
    obs, goals = [], []
    H = controller.horizon

    def on_cycle(k, p):
        if k % 10 == 0:
            sd = p.sensors(p.mpc_state())
            obs.append(task.observation(sd).copy())
            g = planner.goals(p.time, p.pose(), H=H, dt=cfg.sim.control_period)
            goals.append(g[-1].copy())  # the goal V is asked about: the last knot

    run_episode(plant, controller, planner, task=task, sim=cfg.sim, on_cycle=on_cycle)
    controller.close()
    return np.array(obs), np.array(goals)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("values", nargs="+")
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    obs, goals = states(args.values[0], args.duration)
    names = list(OBS_NAMES_NO_YAW)
    gz, lw, rw = (
        names.index(n) for n in ("gyro_z", "left_wheel_vel", "right_wheel_vel")
    )
    # wheel speed difference per unit yaw rate, from the run's own turns
    k = float(np.polyfit(obs[:, gz], obs[:, rw] - obs[:, lw], 1)[0])
    out = {"states": len(obs), "wheel_diff_per_yaw_rate": k, "values": {}}
    for spec in args.values:
        v = load_value(spec, kind="slope").value
        base = v(obs, goals)
        row = {"V_mean": float(np.mean(base))}
        for w in SPINS:
            o = obs.copy()
            o[:, gz] += w
            o[:, rw] += 0.5 * k * w
            o[:, lw] -= 0.5 * k * w
            d = v(o, goals) - base
            row[f"{w:+g}"] = {
                "mean": float(np.mean(d)),
                "below_zero": float(np.mean(d < 0)),
            }
        fast = [w for w in SPINS if abs(w) >= FAST]
        # the least a fast spin is charged per rad/s, and the largest share of
        # states at which one is preferred
        row["fast_min_charge_per_rad_s"] = min(
            row[f"{w:+g}"]["mean"] / abs(w) for w in fast
        )
        row["fast_max_preferred"] = max(row[f"{w:+g}"]["below_zero"] for w in fast)
        out["values"][spec] = row
        cells = "  ".join(f"{w:+g}: {row[f'{w:+g}']['mean']:+.0f}" for w in SPINS)
        print(f"{spec}: V mean {row['V_mean']:.0f}; V(spun) - V by w: {cells}")
        print(
            f"  fast spins (|w| >= {FAST:g}): charged at least "
            f"{row['fast_min_charge_per_rad_s']:+.1f} per rad/s, preferred at up to "
            f"{100 * row['fast_max_preferred']:.0f} % of the states"
        )
    print(f"{len(obs)} states; wheel speed difference {k:.2f} rad/s per rad/s of yaw")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
