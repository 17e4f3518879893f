"""The real-time prediction on the MPC's own scene against one of its own.

:meth:`gcmpc.value_mpc.ValueMPC.predict` steps the MPC's own model at the fine
step, its scene (the Diablo's planes under the wheels on the sloped field) as the
last cycle posed it. The form before it built a second model at the fine step and
refreshed that model's scene from the measured state before every prediction.
This runs ``gcmpc track --task T --delay-ms 8 --latency next`` (every command a
period late, all K rollouts: the same run on any machine) and, at every
prediction of the run, also predicts the same state the other way, each timed by
turns on the same call, and reports

- ``dq_max_um`` / ``dq_p50_um``: the largest and the median difference of the
  two predicted positions (the base's and every joint's, micrometres or
  microradians) over the run;
- ``dv_max`` / ``dv_p99`` / ``dv_p50``: the same for the velocities (um/s or
  urad/s), with the 99th percentile;
- ``own_ms`` / ``refreshed_ms``: each one's time per call (medians, ms).

    python benchmarks/predict_scene.py [--tasks slope,flat] [--duration 10]
        [--seed 0] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time

import mujoco
import numpy as np

import gcmpc.value_mpc as value_mpc
from gcmpc.cli import main as gcmpc_main
from gcmpc.mppi import state_layout

_FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS


class _Refreshed:
    """The prediction on a model of its own, its scene refreshed from the state
    it predicts from (the form before :meth:`ValueMPC.predict` used the MPC's)."""

    def __init__(self, mpc: value_mpc.ValueMPC) -> None:
        self.model = mpc.task.mpc_model(mpc.scene, timestep=value_mpc.PREDICT_DT)
        self.data = mujoco.MjData(self.model)
        self.refresh = mpc.task.scene_refresh(self.model, mpc.scene)
        self.out = np.empty(mujoco.mj_stateSize(self.model, _FULLPHYSICS))

    def __call__(self, state: np.ndarray, u: np.ndarray, duration_s: float):
        if self.refresh is not None:
            self.refresh(state)
        mujoco.mj_setState(self.model, self.data, state, _FULLPHYSICS)
        self.data.ctrl[:] = u
        n = max(1, round(duration_s / value_mpc.PREDICT_DT))
        mujoco.mj_step(self.model, self.data, nstep=n)
        mujoco.mj_getState(self.model, self.data, self.out, _FULLPHYSICS)
        return self.out


def one_task(task: str, duration: float, seed: int) -> dict:
    predict = value_mpc.ValueMPC.predict
    rows: list[tuple[float, float, np.ndarray, np.ndarray]] = []
    other: dict[int, _Refreshed] = {}

    def both(self, state, u, duration_s):
        ref = other.get(id(self))
        if ref is None:
            ref = other[id(self)] = _Refreshed(self)
        # by turns, so that neither is always the one that runs first
        if len(rows) % 2:
            t0 = time.perf_counter()
            b = ref(state, u, duration_s).copy()
            t1 = time.perf_counter()
            a = predict(self, state, u, duration_s)
            t2 = time.perf_counter()
            own, refreshed = t2 - t1, t1 - t0
        else:
            t0 = time.perf_counter()
            a = predict(self, state, u, duration_s)
            t1 = time.perf_counter()
            b = ref(state, u, duration_s).copy()
            t2 = time.perf_counter()
            own, refreshed = t1 - t0, t2 - t1
        rows.append((own, refreshed, a.copy(), b))
        return a

    value_mpc.ValueMPC.predict = both
    try:
        with tempfile.TemporaryDirectory() as tmp:
            argv = ["track", "--task", task, "--duration", str(duration)]
            argv += ["--seed", str(seed), "--delay-ms", "8", "--latency", "next"]
            argv += ["--no-video", "--json", "--out", tmp]
            with contextlib.redirect_stdout(io.StringIO()):
                if gcmpc_main(argv) != 0:
                    raise SystemExit(f"gcmpc {' '.join(argv)} failed")
    finally:
        value_mpc.ValueMPC.predict = predict
    if not rows:
        raise SystemExit(f"gcmpc track --task {task} made no prediction")
    model = next(iter(other.values())).model
    lay = state_layout(model)
    a = np.array([r[2] for r in rows])
    b = np.array([r[3] for r in rows])
    dq = np.abs(a[:, lay["qpos"]] - b[:, lay["qpos"]]).max(axis=1) * 1e6
    dv = np.abs(a[:, lay["qvel"]] - b[:, lay["qvel"]]).max(axis=1) * 1e6
    return {
        "task": task,
        "predictions": len(rows),
        "dq_max_um": float(dq.max()),
        "dq_p50_um": float(np.median(dq)),
        "dv_max": float(dv.max()),
        "dv_max_at": int(np.argmax(dv)),  # which prediction of the run (0: first)
        "dv_p99": float(np.percentile(dv, 99)),
        "dv_p50": float(np.median(dv)),
        "own_ms": float(np.median([r[0] for r in rows]) * 1e3),
        "refreshed_ms": float(np.median([r[1] for r in rows]) * 1e3),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="slope,flat")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = [one_task(t, args.duration, args.seed) for t in args.tasks.split(",") if t]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(
        "task | predictions | position diff max / p50 (um) | velocity diff max / "
        "p99 / p50 (um/s) | own scene ms | refreshed ms"
    )
    for r in rows:
        print(
            f"{r['task']} | {r['predictions']} | {r['dq_max_um']:.2f} / "
            f"{r['dq_p50_um']:.2f} | {r['dv_max']:.1f} / {r['dv_p99']:.1f} / "
            f"{r['dv_p50']:.1f} | "
            f"{r['own_ms']:.3f} | {r['refreshed_ms']:.3f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
