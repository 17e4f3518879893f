"""Evaluation of a controller on a task's goal grid.

A grid point is a constant goal (its first ``goal_dim`` entries; the Diablo's
points are ``(v, w, alpha_deg)``, the paper's E1 and E2 grids, see
:meth:`gcmpc.diablo.task.DiabloTask.eval_goals`) in the scene the task assumes for it
(:meth:`gcmpc.task.Task.mpc_scene`; no domain randomisation). Each point is one
episode of :func:`gcmpc.loop.run_episode` with the goal constant over the horizon;
its reward is minus the loop's cumulative cost (after a fall every remaining cycle
of the episode is charged ``task.max_stage_cost``). The controller is plain MPC (no
terminal value) or MPC with a value checkpoint.

Episodes are spread over processes (``ProcessPoolExecutor``, spawn start method:
the parent may hold torch and MuJoCo thread pools); every worker builds its own
controller with one rollout thread. Each episode's MPPI seed comes from
``(seed, the grid point)``, so results do not depend on the worker count or on which
subset of the grid is evaluated. (Spawned workers re-import the caller's main
module: a script that calls :func:`evaluate` with ``workers > 1`` needs the usual
``if __name__ == "__main__":`` guard, and its task class must be importable.)
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from gcmpc.loop import SimConfig, outcome, run_episode
from gcmpc.task import EpisodeDraw, Task
from gcmpc.value import NumpyValue, load_checkpoint, training_support
from gcmpc.value_mpc import ValueMPC, ValueMPCConfig

#: A grid point: the goal first, then anything else the task records
#: (:attr:`gcmpc.task.Task.point_names`).
Point = tuple[float, ...]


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
        task: the task (a picklable :class:`gcmpc.task.Task`).
        controller: MPC settings (horizon, samples, ...); nthread is set per worker.
        value_path: a value checkpoint, or None for plain MPC.
        episode_s: episode length (s), paper: 10.
        seed: seed of the per-point MPPI seeds.
        plant_dt: plant timestep (s).
        label: name in tables and figures (default "MPC H=.." / "value H=..").
    """

    task: Task
    controller: ValueMPCConfig
    value_path: str | None = None
    episode_s: float = 10.0
    seed: int = 0
    plant_dt: float = 0.001
    label: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.task, Task):
            raise ValueError(
                f"EvalSpec.task must be a gcmpc.task.Task, got {self.task!r}"
            )
        if not self.episode_s > 0:
            raise ValueError(f"episode_s must be > 0, got {self.episode_s}")

    @property
    def name(self) -> str:
        if self.label:
            return self.label
        kind = "MPC" if self.value_path is None else "proposed"
        return f"{kind} H={self.controller.horizon}"


_VALUES: dict[tuple, tuple[NumpyValue, dict]] = {}


def cached_value(
    path: str | os.PathLike, *, expect: dict | None = None, max_batch: int = 64
) -> tuple[NumpyValue, dict]:
    """``(NumpyValue, metadata)`` of a checkpoint, loaded once per process and file
    version (worker processes run many episodes with one value)."""
    p = os.path.abspath(path)
    # a missing file gets load_checkpoint's own error, which says what to do
    mtime = os.path.getmtime(p) if os.path.isfile(p) else None
    key = (p, mtime, max_batch, tuple(sorted((expect or {}).items())))
    if key not in _VALUES:
        _VALUES.clear()
        _VALUES[key] = load_checkpoint(
            p, numpy=True, expect=expect, max_batch=max_batch
        )
    return _VALUES[key]


def run_point(spec: EvalSpec, point: Point, *, nthread: int | None = 1) -> dict:
    """One episode at ``point``: reward, fall, length (a row of the results)."""
    task = spec.task
    point = tuple(float(x) for x in point)
    goal = np.asarray(point[: task.goal_space.dim])
    seed = point_seed(spec.seed, point)
    ccfg = replace(spec.controller, seed=seed, nthread=nthread)
    value = support = None
    if spec.value_path is not None:
        value, meta = cached_value(
            spec.value_path,
            expect=task.checkpoint_expect(),
            max_batch=ccfg.num_samples,
        )
        support = training_support(meta)  # for a support guard (support_z)
    scene = task.mpc_scene(goal)
    # the goals as the task's training episodes give them (a constant goal, or
    # e.g. the Diablo's slope along the heading: DiabloTask.goal_planner)
    draw = EpisodeDraw(goal=goal, mpc_scene=scene, plant_scene=scene)
    planner = task.goal_planner(draw)
    plant = task.make_plant(scene, plant_dt=spec.plant_dt)
    mpc = ValueMPC(task, ccfg, scene=scene, value=value, support=support)
    sim = SimConfig(
        duration_s=spec.episode_s,
        control_period=ccfg.control_period,
        plant_dt=spec.plant_dt,
    )
    t0 = time.perf_counter()
    try:
        ep = run_episode(plant, mpc, planner, task=task, sim=sim)
    finally:
        mpc.close()
    m = ep.metrics
    return {
        **dict(zip(task.point_names, point, strict=True)),
        **outcome(m, sim.control_period),
        "fall_time_s": m.fall_time_s,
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


def summarise(spec: EvalSpec, rows: list[dict], *, wall_s: float) -> dict:
    """The result of :func:`evaluate` from its per-point rows."""
    rewards = np.array([r["reward"] for r in rows])
    return {
        "label": spec.name,
        "task": spec.task.name,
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


__all__ = [
    "EvalSpec",
    "cached_value",
    "evaluate",
    "grid_subset",
    "point_seed",
    "run_point",
    "summarise",
]
