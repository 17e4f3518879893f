"""E3 (flat): 10 seeded 20 s lemniscate runs with the shipped flat value."""

import json
import os

from gcmpc.diablo.controller import ControllerConfig, DiabloMPC
from gcmpc.diablo.planner import GoalPlanner, Lemniscate
from gcmpc.diablo.plant import DiabloPlant
from gcmpc.diablo.scenarios import planar_tracking
from gcmpc.diablo.values import load_value, shipped_value
from gcmpc.loop import SimConfig, run_episode

value = load_value(shipped_value("flat"), kind="flat").value
ref = Lemniscate(r=2.0, T=40.0)
plant = DiabloPlant()
res = []
for seed in range(10):
    ctrl = DiabloMPC(
        ControllerConfig(horizon=40, num_samples=30, model_dt=0.01, seed=seed),
        value=value,
    )
    ep = run_episode(
        plant,
        ctrl,
        GoalPlanner(ref, v_range=(0.0, 1.0), w_range=(-1.2, 1.2)),
        task=ctrl.task,
        sim=SimConfig(duration_s=20.0),
        tracking=planar_tracking(ref),
    )
    ctrl.close()
    m = ep.metrics.to_dict()
    m["seed"] = seed
    m["load"] = os.getloadavg()[0]
    res.append(m)
    print(json.dumps(m), flush=True)
os.makedirs("runs", exist_ok=True)
json.dump(res, open("runs/e3_flat.json", "w"), indent=1)
