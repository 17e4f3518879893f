"""What a rollout call costs with the pool's threads pinned and left to the OS.

Two thread pools of the MPC's surrogate, one pinned one thread to each CPU
(``gcmpc.machine.rollout_pool(pin=True)``, the default of ``MPPIConfig``) and one
the OS places, take the same calls by turns (the order swapped every call): K
rollouts of a few steps from a stand, with the calling thread busy for a while
between calls as a control cycle's own work keeps it. Short calls are mostly the
pool's own cost (waking its threads and handing out the tasks), which real-time
cycles pay on every call.

    python benchmarks/pool_calls.py                  # the table
    python benchmarks/pool_calls.py --calls 1000 --json

Timings are medians and 99th percentiles in ms over the calls after the first 50.
Run it on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np

from gcmpc.diablo.kinematics import nominal_surrogate_ctrl
from gcmpc.diablo.model import load_surrogate
from gcmpc.machine import describe, rollout_pool

#: (rollouts, steps a rollout, ms the calling thread is busy before each call)
CASES = ((10, 1, 0.0), (30, 1, 0.0), (10, 1, 2.0), (30, 1, 2.0), (30, 21, 2.0))


def _busy(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--calls", type=int, default=600, help="calls a pool and case")
    p.add_argument("--nthread", type=int, default=2, help="threads a pool (2)")
    p.add_argument("--json", action="store_true", help="print JSON")
    args = p.parse_args()
    if args.calls <= 50:
        raise SystemExit("--calls must be over 50 (the first 50 are not counted)")
    model = load_surrogate(visual=False)
    data = mujoco.MjData(model)
    data.ctrl[:] = nominal_surrogate_ctrl()
    mujoco.mj_step(model, data, nstep=5)
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    x = np.empty(mujoco.mj_stateSize(model, full))
    mujoco.mj_getState(model, data, x, full)
    pools, pinned = {}, {}
    for pin in (False, True):
        pools[pin], pinned[pin] = rollout_pool(args.nthread, pin=pin)
    if not pinned[True]:
        raise SystemExit(
            f"a pool of {args.nthread} threads is not pinned here (it needs a "
            f"thread for every CPU the process may use, and Linux): nothing to compare"
        )
    datas = [mujoco.MjData(model) for _ in range(args.nthread)]
    rows = []
    for K, nstep, busy_ms in CASES:
        x0 = np.tile(x, (K, 1))
        ctrl = np.tile(nominal_surrogate_ctrl(), (K, nstep, 1))
        out = np.empty((K, nstep, x.size))
        took = {False: [], True: []}
        for i in range(args.calls):
            for pin in (False, True) if i % 2 else (True, False):
                _busy(busy_ms / 1e3)
                t0 = time.perf_counter()
                pools[pin].rollout(
                    [model] * K, datas, x0, ctrl, nstep=nstep, state=out, chunk_size=1
                )
                took[pin].append(time.perf_counter() - t0)
        row = {"rollouts": K, "steps": nstep, "busy_ms": busy_ms}
        for pin, name in ((False, "os"), (True, "pinned")):
            ms = 1e3 * np.asarray(took[pin][50:])
            row[f"{name}_p50_ms"] = float(np.median(ms))
            row[f"{name}_p99_ms"] = float(np.percentile(ms, 99))
        row["pinned_over_os_p50"] = row["pinned_p50_ms"] / row["os_p50_ms"]
        rows.append(row)
    for pool in pools.values():
        pool.close()
    if args.json:
        report = {"nthread": args.nthread, "pinned_cpus": pinned[True]}
        print(json.dumps({**report, "machine": describe(), "cases": rows}, indent=2))
        return
    print(f"{args.nthread} threads, pinned to CPUs {pinned[True]}; {args.calls} calls")
    print("| rollouts x steps | busy before (ms) | OS: p50 / p99 ms "
          "| pinned: p50 / p99 ms | pinned / OS p50 |")  # fmt: skip
    print("|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['rollouts']} x {r['steps']} | {r['busy_ms']:.0f} "
            f"| {r['os_p50_ms']:.3f} / {r['os_p99_ms']:.3f} "
            f"| {r['pinned_p50_ms']:.3f} / {r['pinned_p99_ms']:.3f} "
            f"| {r['pinned_over_os_p50']:.2f} |"
        )


if __name__ == "__main__":
    main()
