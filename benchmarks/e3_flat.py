"""E3 (flat): 10 seeded 20 s lemniscate runs with the shipped flat value."""

import json
import os

from gcmpc.diablo.controller import ControllerConfig, DiabloMPC
from gcmpc.diablo.planner import GoalPlanner, Lemniscate
from gcmpc.sim import Plant, SimConfig, run_episode
from gcmpc.value import load_checkpoint

value, meta = load_checkpoint(
    "src/gcmpc/checkpoints/flat.npz", numpy=True, expect={"task": "flat"}
)
ref = Lemniscate(r=2.0, T=40.0)
plant = Plant()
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
        sim=SimConfig(duration_s=20.0),
        reference=ref,
    )
    ctrl.close()
    m = ep.metrics.to_dict()
    m["seed"] = seed
    m["load"] = os.getloadavg()[0]
    res.append(m)
    print(json.dumps(m), flush=True)
os.makedirs("runs", exist_ok=True)
json.dump(res, open("runs/e3_flat.json", "w"), indent=1)
