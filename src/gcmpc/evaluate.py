"""Evaluation on the paper's goal grids (E1 flat, E2 slope).

A grid point is a constant goal ``(v, w)`` on flat ground (E1: v in {0.2, 0.4, 0.6,
0.8} x w in {-1, -0.5, 0, 0.5, 1}) or ``(v, w, alpha)`` on ``Slope(alpha)`` (E2: the
same times alpha in {-20, -10, 0, 10, 20} deg; no bumps). Each point is one episode
of :func:`gcmpc.sim.run_episode` (10 s unless told otherwise) with the goal constant
over the horizon; its reward is minus the sim's cumulative cost (after a fall every
remaining cycle of the episode is charged ``task.max_stage_cost``). The controller
is plain MPC (no terminal value) or MPC with a value checkpoint.

Episodes are spread over processes (``ProcessPoolExecutor``, spawn start method:
the parent may hold torch and MuJoCo thread pools); every worker builds its own
controller with one rollout thread. Each episode's MPPI seed comes from
``(seed, the grid point)``, so results do not depend on the worker count or on which
subset of the grid is evaluated. (Spawned workers re-import the caller's main
module: a script that calls :func:`evaluate` with ``workers > 1`` needs the usual
``if __name__ == "__main__":`` guard; the ``gcmpc`` command has it.)
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from gcmpc.diablo.controller import ControllerConfig, DiabloMPC
from gcmpc.diablo.planner import ConstantGoal
from gcmpc.diablo.terrain import Flat, Slope
from gcmpc.sim import Plant, SimConfig, run_episode

E1_V: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8)
E1_W: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)
E2_ALPHA: tuple[float, ...] = (-20.0, -10.0, 0.0, 10.0, 20.0)

#: A grid point: (v m/s, w rad/s, alpha deg); alpha is 0 on the flat task.
Point = tuple[float, float, float]


def grid(task: str) -> list[Point]:
    """The paper's evaluation grid of ``task`` ("flat": 20 points, "slope": 100)."""
    if task == "flat":
        return [(v, w, 0.0) for v in E1_V for w in E1_W]
    if task == "slope":
        return [(v, w, a) for a in E2_ALPHA for v in E1_V for w in E1_W]
    raise ValueError(f"task must be 'flat' or 'slope', got {task!r}")


def grid_subset(points: Sequence[Point], n: int) -> list[Point]:
    """``n`` points spread evenly over ``points`` (all of them when n >= len)."""
    if n < 1:
        raise ValueError(f"a grid subset needs n >= 1 points, got {n}")
    if n >= len(points):
        return list(points)
    idx = np.unique(np.round(np.linspace(0, len(points) - 1, n)).astype(int))
    return [points[i] for i in idx]


def point_seed(seed: int, point: Point) -> int:
    """The MPPI seed of the episode at ``point`` (independent of grid order)."""
    key = [int(seed)] + [int(round((x + 1000.0) * 1000.0)) for x in point]
    return int(np.random.default_rng(key).integers(0, 2**31 - 1))


@dataclass(frozen=True)
class EvalSpec:
    """What one evaluation runs.

    Attributes:
        task: "flat" or "slope".
        controller: MPC settings (horizon, samples, ...); nthread is set per worker.
        value_path: a value checkpoint, or None for plain MPC.
        episode_s: episode length (s), paper: 10.
        seed: seed of the per-point MPPI seeds.
        plant_dt: plant timestep (s).
        label: name in tables and figures (default "MPC H=.." / "value H=..").
    """

    task: str
    controller: ControllerConfig
    value_path: str | None = None
    episode_s: float = 10.0
    seed: int = 0
    plant_dt: float = 0.001
    label: str | None = None

    def __post_init__(self) -> None:
        if self.task not in ("flat", "slope"):
            raise ValueError(f"task must be 'flat' or 'slope', got {self.task!r}")
        if not self.episode_s > 0:
            raise ValueError(f"episode_s must be > 0, got {self.episode_s}")

    @property
    def name(self) -> str:
        if self.label:
            return self.label
        kind = "MPC" if self.value_path is None else "proposed"
        return f"{kind} H={self.controller.horizon}"


_VALUES: dict[tuple[str, float], Any] = {}


def _load_value(path: str, task: str, max_batch: int):
    from gcmpc.value import NumpyValue

    key = (os.path.abspath(path), os.path.getmtime(path))
    if key not in _VALUES:
        _VALUES.clear()
        _VALUES[key] = NumpyValue.from_checkpoint(
            path, expect={"robot": "diablo", "task": task}, max_batch=max_batch
        )[0]
    return _VALUES[key]


def run_point(spec: EvalSpec, point: Point, *, nthread: int | None = 1) -> dict:
    """One episode at ``point``: reward, fall, length (a row of the results)."""
    v, w, alpha = (float(x) for x in point)
    goal = [v, w, alpha] if spec.task == "slope" else [v, w]
    seed = point_seed(spec.seed, point)
    ccfg = replace(spec.controller, seed=seed, nthread=nthread)
    value = None
    if spec.value_path is not None:
        value = _load_value(spec.value_path, spec.task, ccfg.num_samples)
    terrain = Slope(alpha) if spec.task == "slope" else Flat()
    plant = Plant(terrain, plant_dt=spec.plant_dt)
    mpc = DiabloMPC(ccfg, terrain=terrain, value=value, goal_dim=len(goal))
    sim = SimConfig(
        duration_s=spec.episode_s,
        control_period=ccfg.control_period,
        plant_dt=spec.plant_dt,
    )
    t0 = time.perf_counter()
    try:
        ep = run_episode(plant, mpc, ConstantGoal(goal), sim=sim, cost_config=ccfg.cost)
    finally:
        mpc.close()
    m = ep.metrics
    return {
        "v": v,
        "w": w,
        "alpha_deg": alpha,
        "reward": -float(m.cumulative_cost),
        "fell": bool(m.fell),
        "fall_time_s": m.fall_time_s,
        "length_s": float(m.fall_time_s if m.fell else m.cycles * sim.control_period),
        "seed": seed,
        "compute_ms_p50": m.compute_ms["p50"],
        "wall_s": time.perf_counter() - t0,
    }


def _job(args: tuple[EvalSpec, Point]) -> dict:
    spec, point = args
    return run_point(spec, point, nthread=1)


def evaluate(
    spec: EvalSpec,
    points: Sequence[Point],
    *,
    workers: int | None = None,
    on_result: Callable[[dict], None] | None = None,
) -> dict:
    """Run ``spec`` at every point, over ``workers`` processes (None: cpu count).

    Returns:
        ``{"label", "task", "horizon", "num_samples", "value", "episode_s", "seed",
        "n", "mean_reward", "falls", "wall_s", "points": [row, ...]}`` with the
        rows in the order of ``points`` (see :func:`run_point`).
    """
    points = [tuple(float(x) for x in p) for p in points]
    if not points:
        raise ValueError("nothing to evaluate: the grid subset is empty")
    if spec.value_path is not None and not os.path.isfile(spec.value_path):
        raise FileNotFoundError(f"value checkpoint {spec.value_path} does not exist")
    n_workers = min(int(workers or os.cpu_count() or 1), len(points))
    if n_workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    t0 = time.perf_counter()
    rows: list[dict] = []
    if n_workers == 1:
        for p in points:
            rows.append(run_point(spec, p, nthread=spec.controller.nthread))
            if on_result is not None:
                on_result(rows[-1])
    else:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx) as pool:
            for row in pool.map(_job, [(spec, p) for p in points]):
                rows.append(row)
                if on_result is not None:
                    on_result(row)
    return summarise(spec, rows, wall_s=time.perf_counter() - t0)


def baseline_controller() -> ControllerConfig:
    """The MPC settings of a plain-MPC grid baseline: those the values are trained
    with (:class:`gcmpc.train.TrainConfig`'s, internal dt 10 ms), so that plain MPC
    and a value on one grid differ only in horizon and terminal value."""
    from gcmpc.train import TRAIN_MODEL_DT

    return ControllerConfig(model_dt=TRAIN_MODEL_DT)


def summarise(spec: EvalSpec, rows: list[dict], *, wall_s: float) -> dict:
    """The result of :func:`evaluate` from its per-point rows."""
    rewards = np.array([r["reward"] for r in rows])
    return {
        "label": spec.name,
        "task": spec.task,
        "horizon": spec.controller.horizon,
        "num_samples": spec.controller.num_samples,
        "model_dt": spec.controller.model_dt,
        "value": spec.value_path,
        "episode_s": spec.episode_s,
        "seed": spec.seed,
        "n": len(rows),
        "mean_reward": float(rewards.mean()),
        "falls": int(sum(r["fell"] for r in rows)),
        "wall_s": float(wall_s),
        "points": rows,
    }


def spec_from_checkpoint(
    path: str | os.PathLike,
    *,
    task: str | None = None,
    horizon: int | None = None,
    num_samples: int | None = None,
    **kwargs: Any,
) -> EvalSpec:
    """An EvalSpec for a value checkpoint: task and the MPC settings it was trained
    with (from its metadata), the horizon unless ``horizon`` is given."""
    from gcmpc.config import from_dict
    from gcmpc.value import load_checkpoint

    _, meta = load_checkpoint(path)
    ck_task = meta.get("task")
    if task is not None and task != ck_task:
        raise ValueError(
            f"checkpoint {path} was trained for task {ck_task!r}; evaluate it with "
            f"--task {ck_task} or pass a {task} checkpoint"
        )
    tc = meta.get("train_config", {}).get("controller")
    ccfg = from_dict(ControllerConfig, tc) if tc else ControllerConfig()
    ccfg = replace(ccfg, horizon=int(horizon or meta.get("horizon", ccfg.horizon)))
    if num_samples is not None:
        ccfg = replace(ccfg, num_samples=int(num_samples))
    return EvalSpec(task=ck_task, controller=ccfg, value_path=str(path), **kwargs)


__all__ = [
    "baseline_controller",
    "E1_V",
    "E1_W",
    "E2_ALPHA",
    "EvalSpec",
    "evaluate",
    "grid",
    "grid_subset",
    "point_seed",
    "run_point",
    "spec_from_checkpoint",
]
