"""Does the start state a real-time plan is made from explain what latency costs?

With ``sim.latency = "next"`` every command applies from the next cycle's start,
and the MPC plans from the state its own model predicts there
(:meth:`gcmpc.value_mpc.ValueMPC.predict`). This runs ``gcmpc track --task T
--delay-ms D`` (every command D ms late, all rollouts: runs that repeat on any
machine) with that prediction replaced by the plant's own: a copy of the
simulated robot stepped through the period on the command it runs, converted to
the MPC's state. Beside the same runs with the MPC's prediction
(``benchmarks/realtime_runs.py --lockstep --variant "d9=--delay-ms 9"``), it says
how much of the delay's cost is the prediction's error.

    python benchmarks/oracle_predict.py [--task slope] [--seeds 50,51] [--delay-ms 9] \\
        [--plain] [--out FILE]

``--plain`` keeps the MPC's prediction (the same runs as ``realtime_runs.py``'s, to
check the harness). Prints per seed RMS (m) and cumulative cost; ``--out`` writes
them as JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile

import mujoco
import numpy as np

import gcmpc.diablo.scenarios as scenarios
import gcmpc.loop as loop
from gcmpc.cli import main as gcmpc_main
from gcmpc.diablo import kinematics


def _with_plant_prediction(run_episode):
    """``run_episode`` with the controller's ``predict`` answered by the plant."""

    def run(plant, controller, planner, **kwargs):
        scratch = mujoco.MjData(plant.model)
        out = np.empty_like(plant.mpc_state())

        def predict(state, u, duration_s):
            del state, u  # the plant's own state, on the command it runs now
            mujoco.mj_copyData(scratch, plant.model, plant.data)
            n = int(round(duration_s / plant.model.opt.timestep))
            mujoco.mj_step(plant.model, scratch, nstep=n)
            out[:] = kinematics.plant_to_surrogate(
                plant.model, scratch, plant.view_model
            )
            return out

        controller.predict = predict
        return run_episode(plant, controller, planner, **kwargs)

    return run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="slope", choices=("flat", "slope", "ramps"))
    ap.add_argument("--seeds", default="50,51,52,53,54,55")
    ap.add_argument("--delay-ms", type=float, default=9.0)
    ap.add_argument("--plain", action="store_true", help="the MPC's own prediction")
    ap.add_argument("--out", help="write the runs as JSON")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",") if s]
    if not args.plain:
        patched = _with_plant_prediction(loop.run_episode)
        loop.run_episode = scenarios.run_episode = patched
    rows = []
    for seed in seeds:
        argv_ = ["track", "--task", args.task, "--seed", str(seed), "--delay-ms"]
        argv_ += [str(args.delay_ms), "--no-video", "--json"]
        with tempfile.TemporaryDirectory() as tmp:
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                if gcmpc_main([*argv_, "--out", tmp]) != 0:
                    raise SystemExit(f"gcmpc {' '.join(argv_)} failed")
        m = json.loads(buf.getvalue())
        rows.append(
            {
                "task": args.task,
                "seed": seed,
                "delay_ms": args.delay_ms,
                "prediction": "mpc" if args.plain else "plant",
                "rms_error_m": m["rms_error_m"],
                "cumulative_cost": m["cumulative_cost"],
                "fell": m["fell"],
            }
        )
        print(
            f"{args.task} seed {seed}: RMS {m['rms_error_m']:.4f} m, cumulative cost "
            f"{m['cumulative_cost']:.0f}, fell {m['fell']}",
            flush=True,
        )
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
