"""Closed-loop sweep of controller settings on the plant (see docs/tuning.md)."""

import itertools
import sys

import numpy as np

from gcmpc.diablo.controller import ControllerConfig, DiabloMPC
from gcmpc.diablo.cost import CostConfig
from gcmpc.diablo.plant import DiabloPlant
from gcmpc.loop import ConstantGoal, SimConfig, run_episode

plant = DiabloPlant()
H, K = int(sys.argv[1]), int(sys.argv[2])
temps = [float(x) for x in sys.argv[3].split(",")]
knots = [None if x == "none" else int(x) for x in sys.argv[4].split(",")]
dur = float(sys.argv[5]) if len(sys.argv) > 5 else 4.0
goals = [[0.5, 0.5], [0.8, -1.0]]
for temp, nk in itertools.product(temps, knots):
    res = []
    for g in goals:
        ctrl = DiabloMPC(
            ControllerConfig(
                horizon=H,
                num_samples=K,
                temperature=temp,
                noise_knots=nk,
                model_dt=float(sys.argv[8]) if len(sys.argv) > 8 else 0.005,
                cost=CostConfig(
                    control_cost=sys.argv[6] if len(sys.argv) > 6 else "none",
                    control_weight=float(sys.argv[7]) if len(sys.argv) > 7 else 1.0,
                ),
            )
        )
        ep = run_episode(
            plant, ctrl, ConstantGoal(g), task=ctrl.task, sim=SimConfig(duration_s=dur)
        )
        ctrl.close()
        m = ep.metrics
        err = (
            np.abs(ep.actual[100:] - np.asarray(g)).mean(axis=0) if not m.fell else None
        )
        res.append(
            (
                m.fell,
                m.fall_time_s,
                round(m.cumulative_cost),
                None if err is None else np.round(err, 2).tolist(),
            )
        )
    print(H, K, temp, nk, res, flush=True)
