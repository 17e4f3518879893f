"""Which MPPI defaults work best across systems: nominal sample, noise form, warm start.

For each system, plain MPPI (no value) runs closed-loop episodes, seeded, in
lock-step (quality does not depend on the machine's load), for every combination of

- ``include_nominal``: the noise-free nominal as sample 0, or not;
- ``noise_knots``: white noise per knot (None) or 3 interpolated knots;
- warm start: repeat the last knot (``u_nominal=None``) or append the task's
  nominal control.

and prints the mean cumulative cost (lower is better) and falls per variant, as a
table and, with ``--json``, as JSON. ``--antithetic`` runs instead the defaults
(nominal sample, 3 knots, repeat) with and without mirrored noise pairs
(``MPPIConfig.antithetic``), ``--samples-scale 0.33`` with a third of each system's
samples (as few as a real-time budget leaves). Systems: the pendulum swing-up of
``examples/pendulum_swingup.py``, the Diablo's flat task (two constant goals, plain
MPC at H = 60 on the closed-chain plant), and the example's goal-conditioned task
(``examples/goal_conditioned_value.py``) when it is importable.

    python benchmarks/mppi_defaults.py [--seeds 3] [--json]
"""

from __future__ import annotations

import argparse
import importlib.util
import itertools
import json
import math
import sys
from pathlib import Path

import mujoco
import numpy as np

from gcmpc.mppi import MPPI, MPPIConfig

ROOT = Path(__file__).resolve().parent.parent
VARIANTS = [
    {"include_nominal": inc, "noise_knots": nk, "warm": warm, "antithetic": False}
    for inc, nk, warm in itertools.product(
        (False, True), (None, 3), ("repeat", "nominal")
    )
]
#: ``--antithetic``: the defaults, without and with mirrored noise pairs
ANTITHETIC_VARIANTS = [
    {"include_nominal": True, "noise_knots": 3, "warm": "repeat", "antithetic": a}
    for a in (False, True)
]


def _samples(n: int, variant: dict) -> int:
    return max(2, round(n * variant.get("samples_scale", 1.0)))


def _example(name: str):
    path = ROOT / "examples" / f"{name}.py"
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location(f"_gcmpc_example_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def pendulum(variant: dict, seed: int) -> tuple[float, bool]:
    """Swing-up for 6 s: summed running cost (1 + cos theta + ...)."""
    ex = _example("pendulum_swingup")
    model = mujoco.MjModel.from_xml_string(ex.PENDULUM_XML)
    data = mujoco.MjData(model)
    running, terminal = ex.make_costs(model)
    cfg = MPPIConfig(
        num_samples=_samples(32, variant),
        horizon=40,
        control_period=0.02,
        noise_sigma=(0.5,),
        temperature=1.0,
        gamma=1.0,
        seed=seed,
        include_nominal=variant["include_nominal"],
        noise_knots=variant["noise_knots"],
        antithetic=variant["antithetic"],
        u_nominal=(0.0,) if variant["warm"] == "nominal" else None,
    )
    state = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    total = 0.0
    with MPPI(model, running, config=cfg, terminal_cost=terminal) as mppi:
        for _ in range(300):
            mujoco.mj_getState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
            u, _ = mppi.step(state)
            total += 1.0 + math.cos(float(data.qpos[0]))
            data.ctrl[:] = u
            mujoco.mj_step(model, data, nstep=2)
    return total, False


def diablo(variant: dict, seed: int) -> tuple[float, bool]:
    """Plain MPC H = 60, K = 35 on flat ground, goals (0.5, 0.5) and (0.8, -1), 4 s
    each: summed stage cost and whether either episode fell."""
    from gcmpc.diablo.controller import ControllerConfig, DiabloMPC
    from gcmpc.diablo.plant import DiabloPlant
    from gcmpc.loop import ConstantGoal, SimConfig, run_episode

    cost, fell = 0.0, False
    plant = DiabloPlant()
    for goal in ((0.5, 0.5), (0.8, -1.0)):
        cfg = ControllerConfig(
            horizon=60,
            num_samples=_samples(35, variant),
            seed=seed,
            include_nominal=variant["include_nominal"],
            noise_knots=variant["noise_knots"],
            antithetic=variant["antithetic"],
        )
        mpc = DiabloMPC(cfg)
        if variant["warm"] == "nominal":
            # ValueMPC always repeats the last knot; this variant appends the
            # stance instead, as MPPIConfig.u_nominal does
            mpc.mppi._u_nominal = mpc.task.nominal_control(mpc.model)
        try:
            ep = run_episode(
                plant, mpc, ConstantGoal(goal), task=mpc.task, sim=SimConfig(4.0)
            )
        finally:
            mpc.close()
        cost += ep.metrics.cumulative_cost
        fell |= ep.metrics.fell
    return cost, fell


def example_task(variant: dict, seed: int) -> tuple[float, bool] | None:
    """The goal-conditioned example's task, plain MPPI at its long horizon."""
    ex = _example("goal_conditioned_value")
    if ex is None or not hasattr(ex, "plain_episode_cost"):
        return None
    n = _samples(ex.CONTROLLER.num_samples, variant)
    return ex.plain_episode_cost({**variant, "num_samples": n}, seed)


SYSTEMS = {"pendulum": pendulum, "diablo": diablo, "example": example_task}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--systems", default=",".join(SYSTEMS))
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--antithetic",
        action="store_true",
        help="the defaults without and with mirrored noise pairs, not the 8 forms",
    )
    p.add_argument(
        "--samples-scale",
        type=float,
        default=1.0,
        help="each system's samples times this (at least 2)",
    )
    args = p.parse_args(argv)
    variants = [
        {**v, "samples_scale": args.samples_scale}
        for v in (ANTITHETIC_VARIANTS if args.antithetic else VARIANTS)
    ]
    rows = []
    for name in args.systems.split(","):
        fn = SYSTEMS[name]
        for v in variants:
            runs = [fn(v, s) for s in range(args.seeds)]
            if runs[0] is None:
                break
            rows.append(
                {
                    "system": name,
                    **v,
                    "mean_cost": float(np.mean([r[0] for r in runs])),
                    "falls": int(sum(r[1] for r in runs)),
                    "seeds": args.seeds,
                }
            )
            if not args.json:
                r = rows[-1]
                print(
                    f"{name:9s} nominal={v['include_nominal']!s:5s} "
                    f"knots={v['noise_knots']!s:4s} warm={v['warm']:7s} "
                    f"antithetic={v['antithetic']!s:5s} "
                    f"cost {r['mean_cost']:9.1f}  falls {r['falls']}",
                    flush=True,
                )
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
