"""``gcmpc models``: sizes and speed of the plant and the surrogate, side by side.

For each model: nq, nv, nu, neq, timestep, total mass, the single-thread ``mj_step``
time (median over blocks of steps from the settled ``stand`` state) and the batched
rollout throughput (``mujoco.rollout.Rollout`` with ``os.cpu_count()`` threads, K
copies of the settled state, the keyframe ctrl held). The throughput comparison runs
both models at the same timestep and step count; the per-step time is also measured
at each model's own default timestep, and so is the wall time of one batched MPC
horizon (the plant needs its 1 ms step to keep the loop closed, the surrogate runs
at the MPC's 5 ms).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import mujoco
import numpy as np
from mujoco import rollout

from gcmpc.diablo.model import load_plant, load_surrogate

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "models",
        help="sizes and speed of the Diablo plant and surrogate models",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--seconds",
        type=float,
        default=2.0,
        help="approximate wall time spent per timing measurement (default 2)",
    )
    p.add_argument(
        "--dt",
        type=float,
        default=0.001,
        help="common timestep of the rollout comparison (default 0.001 s)",
    )
    p.add_argument("--batch", type=int, default=32, help="rollout batch size K")
    p.add_argument(
        "--horizon",
        type=float,
        default=0.4,
        help="MPC horizon (s) rolled out at each model's default timestep",
    )
    p.add_argument("--nstep", type=int, default=100, help="steps per rollout")
    p.set_defaults(func=run)


def _settled(m: mujoco.MjModel) -> mujoco.MjData:
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    mujoco.mj_step(m, d, nstep=max(1, int(round(0.05 / m.opt.timestep))))
    return d


def step_us(m: mujoco.MjModel, *, seconds: float, block: int = 100) -> float:
    """Median single-thread ``mj_step`` time (microseconds) from the settled stance.

    Each block restores the settled state and runs ``block`` steps, so every block
    sees the same (standing) contact situation.
    """
    d = _settled(m)
    s = np.empty(mujoco.mj_stateSize(m, _STATE))
    mujoco.mj_getState(m, d, s, _STATE)
    times = []
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end or len(times) < 5:
        mujoco.mj_setState(m, d, s, _STATE)
        t0 = time.perf_counter()
        mujoco.mj_step(m, d, nstep=block)
        times.append((time.perf_counter() - t0) / block)
    return float(np.median(times) * 1e6)


def rollout_steps_per_s(
    m: mujoco.MjModel, *, seconds: float, batch: int, nstep: int, nthread: int
) -> float:
    """Median throughput (physics steps per second, all threads) of batched rollouts
    of ``batch`` copies of the settled state for ``nstep`` steps."""
    d = _settled(m)
    s = np.empty(mujoco.mj_stateSize(m, _STATE))
    mujoco.mj_getState(m, d, s, _STATE)
    x0 = np.tile(s, (batch, 1))
    u = np.tile(d.ctrl, (batch, nstep, 1))
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    state = np.empty((batch, nstep, s.size))
    sens = np.empty((batch, nstep, m.nsensordata))
    times = []
    with rollout.Rollout(nthread=nthread) as r:
        r.rollout(m, datas, x0, u, state=state, sensordata=sens)
        t_end = time.perf_counter() + seconds
        while time.perf_counter() < t_end or len(times) < 3:
            t0 = time.perf_counter()
            r.rollout(m, datas, x0, u, state=state, sensordata=sens)
            times.append(time.perf_counter() - t0)
    if not np.all(np.isfinite(state)):
        raise ValueError("a rollout went non-finite; the model is unstable at this dt")
    return float(batch * nstep / np.median(times))


def measure(
    *,
    seconds: float = 2.0,
    dt: float = 0.001,
    batch: int = 32,
    nstep: int = 100,
    horizon: float = 0.4,
) -> dict:
    """Sizes and timings of both models (see the module docstring)."""
    if seconds <= 0 or batch < 1 or nstep < 1 or horizon <= 0 or dt <= 0:
        raise ValueError(
            "--seconds, --dt and --horizon must be > 0, --batch and --nstep >= 1"
        )
    nthread = os.cpu_count() or 1
    own = {"plant": load_plant(), "surrogate": load_surrogate()}
    same = {"plant": load_plant(timestep=dt), "surrogate": load_surrogate(timestep=dt)}
    out: dict = {
        "nthread": nthread,
        "batch": batch,
        "nstep": nstep,
        "rollout_dt": dt,
        "models": {},
    }
    for name, m in own.items():
        out["models"][name] = {
            "nq": int(m.nq),
            "nv": int(m.nv),
            "nu": int(m.nu),
            "neq": int(m.neq),
            "timestep": float(m.opt.timestep),
            "mass": float(np.sum(m.body_mass)),
            "step_us": step_us(m, seconds=seconds),
            "step_us_at_rollout_dt": step_us(same[name], seconds=seconds),
            "rollout_steps_per_s": rollout_steps_per_s(
                same[name], seconds=seconds, batch=batch, nstep=nstep, nthread=nthread
            ),
        }
        # one MPC horizon (``horizon`` seconds) at the model's own default timestep
        n_h = max(1, int(round(horizon / m.opt.timestep)))
        sps = rollout_steps_per_s(
            m, seconds=seconds, batch=batch, nstep=n_h, nthread=nthread
        )
        out["models"][name]["horizon_rollout_ms"] = 1e3 * batch * n_h / sps
    p, s = out["models"]["plant"], out["models"]["surrogate"]
    out["horizon_s"] = horizon
    out["surrogate_over_plant_horizon"] = (
        p["horizon_rollout_ms"] / s["horizon_rollout_ms"]
    )
    out["surrogate_over_plant_rollout"] = (
        s["rollout_steps_per_s"] / p["rollout_steps_per_s"]
    )
    out["surrogate_over_plant_step"] = (
        p["step_us_at_rollout_dt"] / s["step_us_at_rollout_dt"]
    )
    # simulated seconds per wall second, each model at its own default timestep
    out["surrogate_over_plant_sim_time"] = (s["timestep"] / s["step_us"]) / (
        p["timestep"] / p["step_us"]
    )
    return out


def run(args: argparse.Namespace) -> int:
    res = measure(
        seconds=args.seconds,
        dt=args.dt,
        batch=args.batch,
        nstep=args.nstep,
        horizon=args.horizon,
    )
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    keys = ("nq", "nv", "nu", "neq", "timestep", "mass", "step_us")
    print(f"{'':22s}{'plant':>14s}{'surrogate':>14s}")
    for k in keys:
        p, s = res["models"]["plant"][k], res["models"]["surrogate"][k]
        print(f"{k:22s}{p:>14.6g}{s:>14.6g}")
    k = "step_us_at_rollout_dt"
    p, s = res["models"]["plant"][k], res["models"]["surrogate"][k]
    print(f"{'step_us @ ' + str(res['rollout_dt']) + ' s':22s}{p:>14.3f}{s:>14.3f}")
    k = "rollout_steps_per_s"
    p, s = res["models"]["plant"][k], res["models"]["surrogate"][k]
    print(f"{k:22s}{p:>14.0f}{s:>14.0f}")
    k = "horizon_rollout_ms"
    p, s = res["models"]["plant"][k], res["models"]["surrogate"][k]
    print(f"{'horizon_rollout_ms':22s}{p:>14.2f}{s:>14.2f}")
    print(
        f"rollout: K={res['batch']} x {res['nstep']} steps at dt={res['rollout_dt']} s,"
        f" {res['nthread']} threads"
    )
    print(
        "surrogate/plant: rollout throughput "
        f"{res['surrogate_over_plant_rollout']:.2f}x, one {res['horizon_s']} s "
        f"horizon at the default timesteps {res['surrogate_over_plant_horizon']:.1f}x,"
        " single step "
        f"{res['surrogate_over_plant_step']:.2f}x, simulated time per wall second "
        f"at the default timesteps {res['surrogate_over_plant_sim_time']:.1f}x"
    )
    return 0
