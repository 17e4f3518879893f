"""Training the goal-conditioned terminal value (paper Algorithm 1), on any Task.

Per episode e (0-based) of a run with seed s:

- the task draws the episode (:meth:`gcmpc.task.Task.draw_episode`): the goal
  (uniform in the task's training ranges), the scene the MPC assumes and the
  plant's scene (with domain randomisation, ``dr``, if the task has it); the
  Diablo: ``[v, w]`` on flat ground or ``[v, w, alpha_deg]`` on ``Slope(alpha)``,
  bumpy under the plant with ``dr``;
- the value MPC (:class:`gcmpc.value_mpc.ValueMPC`) acts every control period with
  the goal constant over the horizon and the current V as its terminal value; the
  episode runs in :func:`gcmpc.loop.run_episode` and ends on a fall or after
  ``episode_s``; cumulative reward = minus the loop's cumulative cost (after a fall
  every remaining cycle of the episode is charged ``task.max_stage_cost``);
- every control cycle the observation o, the goal, the MPC model's state and the
  acting MPC's cost estimate (``info.cost``, the cheap target) go into the replay
  buffer; every ``update_every`` (Z = 16) control steps, counted over the whole run,
  once the buffer holds at least ``value.batch_size`` entries, the value is updated
  (``value.minibatches`` = 64 Adam steps on minibatches of 32) and the MPC's V is
  refreshed from the net (:meth:`NumpyValue.update_from`).

Randomness is explicit: everything an episode draws comes from generators seeded by
``(seed, episode)`` (:func:`gcmpc.task.episode_rng`: goal and scene, MPPI noise);
the minibatch sampler is the trainer's generator, saved with the training state; the
re-solve noise of update u is seeded by ``(seed, u)``. A run resumed from its saved
state therefore continues exactly as the uninterrupted run would.

Before the first update the net is untrained; by default (``value_before_first_update
= False``) the MPC runs with the terminal value switched off (weight 0, plain MPC)
until then, so that an arbitrary initial net does not steer the first episode. The
cheap targets stored in that phase are the plain MPC's costs (V = 0), consistent with
"the current V".

Targets (``targets``):

- ``"acting"``: the cost of the MPC solution found while acting, stored with the
  entry (``info.cost``: the softmax-weighted trajectory cost ``sum_t gamma^t c_t +
  gamma^H V``, V as it was when the entry was made);
- ``"resolve"``: the faithful form, recomputed with the *current* V. Re-solving every
  sampled state (64 x 32 = 2048 MPPI solves per update) is out of reach on a CPU, so
  each update re-solves ``resolve_states`` (32) entries drawn uniformly from the
  buffer: one MPPI solve each (``resolve_iterations`` iterations at the same state),
  warm-started from the nominal sequence the acting MPC sampled around at that state
  (``resolve_warm_start``; else from the task's nominal), in the scene the task
  assumes for the entry's goal (:meth:`Task.mpc_scene`). The fresh targets overwrite
  the stored targets of those entries (so every entry's target is refreshed over
  time), and each of the update's minibatches takes ``round(resolve_fraction *
  batch_size)`` rows from the freshly solved ones and the rest uniformly from the
  whole buffer (stored targets).

End-state targets (``end_state_targets``, off in the paper's form): at every
update, the end states of that cycle's MPPI rollouts, where V is asked to be right
but which the plant seldom visits (a V that is wrong there is what MPPI exploits:
a spin that V thinks cheap), join the buffer: the end state of the rollout of
lowest cost and ``end_state_targets - 1`` others drawn at random, each with the
rollout's last goal and a target solved by MPPI from it with the current V (as
``"resolve"`` solves, around the rollout's last command held), in the episode's
MPC scene.
Fallen end states are left out (V is the largest value there anyway).

The run directory (files, lock, atomic saves, resume) is :mod:`gcmpc.rundir`.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import mujoco
import numpy as np

from gcmpc.checks import share
from gcmpc.config import to_dict, write_config
from gcmpc.evaluate import EvalSpec, evaluate, grid_subset
from gcmpc.loop import Plant, SimConfig, outcome, run_episode
from gcmpc.mppi import MPPI
from gcmpc.rundir import (
    CONFIG_FILE,
    STATE_FILE,
    VALUE_FILE,
    ConfigConflictError,
    config_conflicts,
    run_lock,
    save_run,
)
from gcmpc.task import EpisodeDraw, Task, episode_rng, int_seed
from gcmpc.value import (
    NumpyValue,
    ReplayBuffer,
    RunningStats,
    ValueNet,
    ValueTrainConfig,
    ValueTrainer,
    checkpoint_metadata,
    load_training_state,
    save_checkpoint,
)
from gcmpc.value_mpc import ValueMPC, ValueMPCConfig, inert_settings


@dataclass(frozen=True)
class TrainConfig:
    """One training run (written to ``config.toml`` in the run directory).

    Attributes:
        episodes: number of episodes (paper: 150).
        episode_s: longest episode (s), paper: 10.
        dr: domain randomisation of the plant's scene (the task's; the Diablo:
            bumpy ground while the MPC keeps the smooth one).
        targets: "acting" (cost found while acting) or "resolve" (re-solved with the
            current V); see the module docstring.
        resolve_states: entries re-solved per update ("resolve").
        resolve_fraction: share of each minibatch taken from the re-solved entries.
        resolve_iterations: MPPI iterations per re-solve.
        resolve_warm_start: re-solve around the nominal the acting MPC used there.
        end_state_targets: MPPI rollout end states added to the buffer at every
            update, each with a target solved from it (0, the paper's form: none;
            see the module docstring).
        buffer_size: replay buffer capacity (paper: 3000, one entry per control
            cycle: the last 3 episodes of 10 s; the shipped slope values use
            30000, ``gcmpc.diablo.training.train_recipe``).
        update_every: Z, control steps between updates (paper: 16).
        value_before_first_update: use the untrained net as V before the first
            update (False: terminal value off until then).
        hidden: hidden layer widths of V (paper: 100, 100).
        plant_dt: plant timestep (s).
        seed: seed of everything random in the run.
        eval_every: evaluate the current V on a grid subset every N episodes and log
            it to ``eval_log.jsonl`` (0: never; expensive).
        eval_points: grid points of that evaluation (evenly spread subset).
        eval_episode_s: episode length of that evaluation (s).
        eval_workers: processes of that evaluation (0: os.cpu_count()).
        controller: the MPC (horizon, samples, noise, ...).
        value: value training (lr, batch size, minibatches per update, ...).
    """

    episodes: int = 150
    episode_s: float = 10.0
    dr: bool = False
    targets: Literal["acting", "resolve"] = "acting"
    resolve_states: int = 32
    resolve_fraction: float = 0.5
    resolve_iterations: int = 1
    resolve_warm_start: bool = True
    end_state_targets: int = 0
    buffer_size: int = 3000
    update_every: int = 16
    value_before_first_update: bool = False
    hidden: tuple[int, ...] = (100, 100)
    plant_dt: float = 0.001
    seed: int = 0
    eval_every: int = 0
    eval_points: int = 5
    eval_episode_s: float = 10.0
    eval_workers: int = 0
    controller: ValueMPCConfig = field(default_factory=ValueMPCConfig)
    value: ValueTrainConfig = field(default_factory=ValueTrainConfig)

    def __post_init__(self) -> None:
        if self.targets not in ("acting", "resolve"):
            raise ValueError(
                f"targets must be 'acting' or 'resolve', got {self.targets!r}"
            )
        for name in ("episodes", "buffer_size", "update_every", "resolve_states"):
            if getattr(self, name) < 1:
                raise ValueError(
                    f"train.{name} must be >= 1, got {getattr(self, name)}"
                )
        if self.resolve_iterations < 1:
            raise ValueError("train.resolve_iterations must be >= 1")
        if not 0 <= self.end_state_targets <= self.controller.num_samples:
            raise ValueError(
                "train.end_state_targets must lie in [0, controller.num_samples = "
                f"{self.controller.num_samples}], got {self.end_state_targets}"
            )
        if self.controller.support_z > 0:
            raise ValueError(
                "controller.support_z guards a trained value by its training data; "
                "a training run has none to guard by yet: train with support_z = 0, "
                "then measure the value with it and store it as a run setting "
                "(gcmpc value VALUE --set support_z=4)"
            )
        share("train.resolve_fraction", self.resolve_fraction)
        if not self.episode_s > 0 or not self.eval_episode_s > 0:
            raise ValueError("train.episode_s and train.eval_episode_s must be > 0")
        if self.eval_every < 0 or self.eval_points < 1 or self.eval_workers < 0:
            raise ValueError(
                "train.eval_every and eval_workers must be >= 0, eval_points >= 1"
            )
        if self.value.batch_size > self.buffer_size:
            raise ValueError(
                f"value.batch_size {self.value.batch_size} exceeds the replay buffer "
                f"({self.buffer_size}); the trainer could never update"
            )

    @property
    def cycles_per_episode(self) -> int:
        return int(round(self.episode_s / self.controller.control_period))


# ------------------------------------------------------------- terminal value


class TerminalValue:
    """The MPC's terminal value: ``weight * V(o, g)`` from a NumPy copy of the net.

    ``weight = 0`` switches the value off (plain MPC) without rebuilding the MPC.
    """

    def __init__(self, net: ValueNet, *, weight: float = 1.0, max_batch: int = 64):
        self.numpy = NumpyValue(net, max_batch=max_batch)
        self.weight = float(weight)

    def update_from(self, net: ValueNet) -> None:
        self.numpy.update_from(net)

    def __call__(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        if self.weight == 0.0:
            return np.zeros(obs.shape[0])
        v = self.numpy(obs, goal)
        return v if self.weight == 1.0 else self.weight * v


# ------------------------------------------------------------------ targets


def solve_target(
    mppi: MPPI,
    state: np.ndarray,
    goals: np.ndarray,
    *,
    nominal: np.ndarray | None = None,
    iterations: int = 1,
    seed: int | None = None,
) -> float:
    """The MPC target y(x, g) (paper Eq. train_value) by MPPI from ``state``.

    Runs ``iterations`` MPPI iterations at the same state, each around the previous
    iteration's updated plan (the first around ``nominal``, or the reset nominal
    when None), and returns the last one's optimised cost estimate ``sum_k w_k S_k``
    with ``S = sum_t gamma^t c_t + gamma^H terminal``. With one sample that is the
    nominal itself (``include_nominal``), the target is exactly the nominal's S.

    Args:
        mppi: the solver (its nominal and generator are overwritten).
        state: (nstate,) full physics state.
        goals: (H + 1, goal_dim) goals.
        nominal: (H, nu) sequence to sample around first.
        iterations: MPPI iterations.
        seed: reseed the solver's generator first.
    """
    mppi.reset(seed=seed)
    nom = nominal
    cost = math.nan
    for _ in range(int(iterations)):
        _, info = mppi.step(state, goals, nominal=nom)
        nom = info.plan
        cost = info.cost
    return float(cost)


class _MixedSampler:
    """The replay buffer as the trainer sees it during a "resolve" update: each
    minibatch takes ``n_fresh`` rows from ``fresh`` (with replacement) and the rest
    uniformly from the whole buffer; everything else is the buffer's."""

    def __init__(self, buffer: ReplayBuffer, fresh: np.ndarray, n_fresh: int):
        self._buffer = buffer
        self._fresh = fresh
        self._n_fresh = int(n_fresh)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._buffer, name)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        k = min(self._n_fresh, n)
        idx = np.empty(n, dtype=np.int64)
        idx[:k] = self._fresh[rng.integers(0, self._fresh.size, size=k)]
        idx[k:] = rng.integers(0, self._buffer.size, size=n - k)
        return idx


# ---------------------------------------------------------------- the trainer


@dataclass
class UpdateStats:
    loss: float
    wall_s: float
    resolve_s: float = 0.0
    fresh_targets: np.ndarray | None = None
    stored_targets: np.ndarray | None = None


class Trainer:
    """Algorithm 1 on a task: episodes, replay buffer, value updates, state.

    Args:
        task: the task (models, cost, observation, goals, episode draws).
        cfg: the run's settings.
        on_cycle: optional ``on_cycle(k, plant)`` after every control cycle (e.g. a
            progress bar).
    """

    def __init__(
        self,
        task: Task,
        cfg: TrainConfig,
        *,
        on_cycle: Callable[[int, Plant], None] | None = None,
    ) -> None:
        self.task = task
        self.cfg = cfg
        self.on_cycle = on_cycle
        space = task.goal_space
        gd = space.dim
        self.goal_dim = gd
        ccfg = cfg.controller
        self.net = ValueNet(task.obs_dim, gd, cfg.hidden, seed=cfg.seed)
        self.net.set_goal_range(np.asarray(space.low), np.asarray(space.high))
        self.trainer = ValueTrainer(self.net, cfg.value, seed=cfg.seed)
        probe = task.mpc_model(None, timestep=ccfg.model_dt)
        full = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.state_dim = int(mujoco.mj_stateSize(probe, full))
        self.nu = int(probe.nu)
        self.buffer = ReplayBuffer(
            cfg.buffer_size, task.obs_dim, gd, self.state_dim, seed=cfg.seed
        )
        # the nominal sequence the acting MPC sampled around, per buffer row
        self.nominals = np.zeros((cfg.buffer_size, ccfg.horizon, self.nu))
        # the episode each buffer row comes from (its scene, for re-solves); -1:
        # unknown (a state saved before this was kept), the goal's scene then
        self.row_episode = np.full(cfg.buffer_size, -1, dtype=np.int64)
        #: mean and std of every observation buffered over the run: the support
        #: the value was trained on (checkpoint metadata ``obs_support``)
        self.obs_stats = RunningStats(task.obs_dim)
        self.value = TerminalValue(
            self.net,
            weight=1.0 if cfg.value_before_first_update else 0.0,
            max_batch=ccfg.num_samples,
        )
        self.episode = 0  # episodes finished
        self.global_step = 0  # control steps over the run
        self.log: list[dict[str, Any]] = []
        self.eval_log: list[dict[str, Any]] = []
        self.update_stats: list[UpdateStats] = []
        self._resolvers: dict[str, ValueMPC] = {}
        #: wall seconds of this process by part (MPC, plant, updates, saves, ...):
        #: see :func:`time_report`
        self.timing: dict[str, float] = dict.fromkeys(TIMING_PARTS, 0.0)

    # ---------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        """Everything a resumed run needs (see :func:`save_training_state`)."""
        return {
            "config": json.dumps(to_dict(self.cfg), sort_keys=True),
            "episode": self.episode,
            "global_step": self.global_step,
            "trainer": self.trainer.state_dict(),
            "buffer": self.buffer.state_dict(),
            "nominals": self.nominals.copy(),
            "row_episode": self.row_episode.copy(),
            "obs_stats": json.dumps(self.obs_stats.to_dict()),
            "value_weight": self.value.weight,
            "log": json.dumps(self.log),
            "eval_log": json.dumps(self.eval_log),
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        saved = json.loads(d["config"])
        now = to_dict(self.cfg)
        conflicts = config_conflicts(saved, now, defaults=to_dict(type(self.cfg)()))
        if isinstance(saved.get("controller"), dict):  # threads, an unused budget form
            inert = inert_settings(saved["controller"], now["controller"])
            named = {f"controller.{k}" for k in inert}
            conflicts = [c for c in conflicts if c.split(":")[0] not in named]
        if conflicts:
            raise ConfigConflictError(
                "the saved training state was made with a different config: "
                + ", ".join(conflicts)
            )
        self.episode = int(d["episode"])
        self.global_step = int(d["global_step"])
        self.trainer.load_state_dict(d["trainer"])
        self.buffer.load_state_dict(d["buffer"])
        self.nominals[...] = np.asarray(d["nominals"])
        self.row_episode[...] = np.asarray(d.get("row_episode", -1))
        if "obs_stats" in d:
            self.obs_stats.load_dict(json.loads(d["obs_stats"]))
        else:  # a state saved before they were kept: the buffer's rows
            for o in self.buffer.obs[: self.buffer.size]:
                self.obs_stats.add(o)
        self.value.weight = float(d["value_weight"])
        self.value.update_from(self.net)
        self.log = json.loads(d["log"])
        self.eval_log = json.loads(d["eval_log"])

    def metadata(self) -> dict[str, Any]:
        """Checkpoint metadata (robot, task, layouts, ranges, timing, config)."""
        c = self.cfg.controller
        t = self.task.metadata()
        return checkpoint_metadata(
            robot=t["robot"],
            task=t["task"],
            obs_layout=t["obs_layout"],
            goal_layout=t["goal_layout"],
            goal_ranges=t["goal_ranges"],
            horizon=c.horizon,
            model_dt=c.model_dt,
            control_period=c.control_period,
            gamma=c.gamma,
            train_config=self.cfg,
            episodes_trained=self.episode,
            updates=self.trainer.updates,
            targets=self.cfg.targets,
            dr=self.cfg.dr,
            # the largest stage cost: V's clip is [0, c_max / (1 - gamma)]
            c_max=float(self.task.max_stage_cost),
            obs_support={
                k: v for k, v in self.obs_stats.to_dict().items() if k != "m2"
            },
        )

    # -------------------------------------------------------------- updates
    def _resolver(self, row: int) -> ValueMPC:
        """A value MPC in the scene buffer row ``row`` was acted in (kept per
        scene): its episode's MPC scene, else the one the task assumes for its
        goal."""
        e = int(self.row_episode[row])
        if e >= 0:
            return self._resolver_in(self.draw(e).mpc_scene)
        return self._resolver_in(self.task.mpc_scene(self.buffer.goal[row]))

    def _resolver_in(self, scene: Any) -> ValueMPC:
        """The value MPC that solves targets in ``scene`` (one kept per scene)."""
        key = repr(scene)
        mpc = self._resolvers.get(key)
        if mpc is None:
            if len(self._resolvers) >= 64:
                for old in self._resolvers.values():
                    old.close()
                self._resolvers.clear()
            mpc = ValueMPC(
                self.task, self.cfg.controller, scene=scene, value=self.value
            )
            self._resolvers[key] = mpc
        return mpc

    def resolve(self, rows: np.ndarray, *, seed: int) -> np.ndarray:
        """Fresh targets for buffer ``rows`` (n,) with the current V: (n,)."""
        cfg = self.cfg
        out = np.empty(rows.size)
        seeds = np.random.default_rng([cfg.seed, seed, 7]).integers(
            0, 2**31 - 1, size=rows.size
        )
        for j, i in enumerate(rows):
            out[j] = self._solve(
                self._resolver(i),
                self.buffer.state[i],
                self.buffer.goal[i],
                self.nominals[i] if cfg.resolve_warm_start else None,
                int(seeds[j]),
            )
        return out

    def _solve(
        self,
        mpc: ValueMPC,
        state: np.ndarray,
        goal: np.ndarray,
        nominal: np.ndarray | None,
        seed: int,
    ) -> float:
        """The target at ``state`` for the constant ``goal``, solved by ``mpc`` (a
        resolver) with the current V (:func:`solve_target`)."""
        mpc.prepare(state)
        return solve_target(
            mpc.mppi,
            state,
            np.tile(goal, (self.cfg.controller.horizon + 1, 1)),
            nominal=nominal,
            iterations=self.cfg.resolve_iterations,
            seed=seed,
        )

    def remember(
        self,
        obs: np.ndarray,
        goal: np.ndarray,
        state: np.ndarray,
        target: float,
        nominal: np.ndarray,
        episode: int,
    ) -> int:
        """Buffer one entry with what re-solves and the support need: returns its
        row."""
        row = self.buffer.add(obs, goal, state, target)
        self.obs_stats.add(obs)
        self.nominals[row] = nominal
        self.row_episode[row] = episode
        return row

    def add_end_states(self, mpc: ValueMPC, info: Any, episode: int) -> int:
        """Buffer ``end_state_targets`` end states of the cycle ``mpc`` just ran
        (``info``: its MPPIInfo), each with a target solved from it; returns how
        many were added (see the module docstring)."""
        n = self.cfg.end_state_targets
        k = int(info.samples) or len(info.sample_costs)
        ok = np.flatnonzero(np.isfinite(info.sample_costs[:k]))
        if n == 0 or ok.size == 0:
            return 0
        rng = np.random.default_rng([self.cfg.seed, self.global_step, 9])
        best = int(ok[np.argmin(info.sample_costs[ok])])
        rest = rng.permutation(ok[ok != best])[: n - 1]
        picks = np.concatenate([[best], rest]).astype(int)
        batch = mpc.mppi.batch
        sensors = batch.sensordata[picks, -1]  # fancy indexing: copies
        picks = picks[~np.asarray(self.task.fallen(sensors), dtype=bool)]
        if picks.size == 0:
            return 0
        obs = self.task.observation(batch.sensordata[picks, -1])
        goal = np.array(batch.goals[-1], dtype=float)
        H = self.cfg.controller.horizon
        solver = self._resolver_in(mpc.scene)
        seeds = rng.integers(0, 2**31 - 1, size=picks.size)
        added = 0
        for i, o, seed in zip(picks, obs, seeds, strict=True):
            x = batch.states[i, -1].copy()
            # around the rollout's last command held (the warm start's
            # convention): the task's nominal (standing still) would brake a
            # moving end state and charge it a fall
            nominal = np.tile(batch.controls[i, -1], (H, 1))
            y = self._solve(solver, x, goal, nominal, int(seed))
            if math.isfinite(y):
                self.remember(o, goal, x, y, nominal, episode)
                added += 1
        return added

    def update(self) -> UpdateStats:
        """One value update (64 minibatches), then refresh the MPC's V."""
        cfg = self.cfg
        t0 = time.perf_counter()
        buf: Any = self.buffer
        stats = UpdateStats(loss=math.nan, wall_s=0.0)
        if cfg.targets == "resolve":
            u = self.trainer.updates
            rows = np.random.default_rng([cfg.seed, u, 5]).integers(
                0, self.buffer.size, size=min(cfg.resolve_states, self.buffer.size)
            )
            rows = np.unique(rows)
            stats.stored_targets = self.buffer.target[rows].copy()
            fresh = self.resolve(rows, seed=u)
            ok = np.isfinite(fresh)
            rows, fresh = rows[ok], fresh[ok]
            stats.fresh_targets = fresh.copy()
            stats.stored_targets = stats.stored_targets[ok]
            self.buffer.target[rows] = fresh
            stats.resolve_s = time.perf_counter() - t0
            if rows.size:
                n_fresh = int(round(cfg.resolve_fraction * cfg.value.batch_size))
                buf = _MixedSampler(self.buffer, rows, n_fresh)
        stats.loss = self.trainer.update(buf)
        self.value.update_from(self.net)
        self.value.weight = 1.0
        stats.wall_s = time.perf_counter() - t0
        self.update_stats.append(stats)
        return stats

    # -------------------------------------------------------------- episodes
    def run_episode(self) -> dict[str, Any]:
        """Run episode ``self.episode``, learning as it goes; returns its log row."""
        cfg = self.cfg
        e = self.episode
        draw = self.draw(e)
        mppi_seed = int_seed(episode_rng(cfg.seed, e, 1))
        plant = self.task.make_plant(draw.plant_scene, plant_dt=cfg.plant_dt)
        mpc = ValueMPC(
            self.task,
            replace(cfg.controller, seed=mppi_seed),
            scene=draw.mpc_scene,
            value=self.value,
        )
        n_upd0 = len(self.update_stats)
        timed = _TimedPlant(plant)
        agent = _LearningAgent(self, mpc, timed, e)
        on_cycle = None
        if self.on_cycle is not None or draw.disturb is not None:
            user_cb, disturb = self.on_cycle, draw.disturb

            def on_cycle(k: int, _timed: Plant) -> None:
                if disturb is not None:
                    disturb(plant)
                if user_cb is not None:
                    user_cb(k, plant)  # the plant itself, not the timing wrapper

        sim = SimConfig(
            duration_s=cfg.episode_s,
            control_period=cfg.controller.control_period,
            plant_dt=cfg.plant_dt,
        )
        t0 = time.perf_counter()
        try:
            ep = run_episode(
                timed,
                agent,
                self.task.goal_planner(draw),
                task=self.task,
                sim=sim,
                on_cycle=on_cycle,
                start=draw.start,
            )
        finally:
            mpc.close()
        wall = time.perf_counter() - t0
        m = ep.metrics
        ups = self.update_stats[n_upd0:]
        update_s = float(sum(u.wall_s for u in ups))
        tm = self.timing
        tm["mpc"] += agent.mpc_s
        tm["plant"] += timed.step_s
        tm["updates"] += update_s
        tm["end_states"] += agent.end_state_s
        tm["loop"] += wall - agent.mpc_s - timed.step_s - update_s - agent.end_state_s
        tm["cycles"] += agent.cycles
        tm["minibatches"] += len(ups) * cfg.value.minibatches
        row = {
            "episode": e,
            "goal": [float(x) for x in draw.goal],
            **outcome(m, sim.control_period),
            "loss": float(np.mean([u.loss for u in ups])) if ups else None,
            "updates": len(ups),
            "updates_total": self.trainer.updates,
            "buffer": self.buffer.size,
            "skipped_entries": agent.skipped,
            "wall_s": wall,
            "update_wall_s": update_s,
            "mpc_wall_s": agent.mpc_s,
            "plant_wall_s": timed.step_s,
        }
        if cfg.end_state_targets:
            row["end_states"] = agent.end_states
            row["end_state_wall_s"] = agent.end_state_s
        summary = getattr(draw.disturb, "summary", None)
        if summary is not None:
            row.update(summary())
        self.log.append(row)
        self.episode += 1
        return row

    def draw(self, episode: int) -> EpisodeDraw:
        """What episode ``episode`` of this run draws (goal, scenes, start)."""
        return self.task.draw_episode(self.cfg.seed, episode, dr=self.cfg.dr)

    def close(self) -> None:
        for mpc in self._resolvers.values():
            mpc.close()
        self._resolvers.clear()


class _LearningAgent:
    """The controller :func:`gcmpc.loop.run_episode` drives during training: acts with
    the MPC, buffers (o, g, x, cost, nominal) and triggers the value updates."""

    def __init__(self, trainer: Trainer, mpc: ValueMPC, plant: Plant, episode: int):
        self.t = trainer
        self.mpc = mpc
        self.plant = plant
        self.episode = int(episode)
        self.model = mpc.model
        self.horizon = mpc.horizon
        self.skipped = 0
        self.mpc_s = 0.0  # wall time in the MPC's act (not the value updates)
        self.cycles = 0
        self.end_states = 0  # end states buffered (``end_state_targets``)
        self.end_state_s = 0.0  # wall time solving their targets

    def reset(self) -> None:
        self.mpc.reset()

    def act(self, state: np.ndarray, goals: np.ndarray):
        t = self.t
        x = np.array(state, dtype=float)
        o = t.task.observation(self.plant.sensors(x))
        nominal = self.mpc.mppi.U
        tic = time.perf_counter()
        u, info = self.mpc.act(x, goals)
        self.mpc_s += time.perf_counter() - tic
        self.cycles += 1
        if math.isfinite(info.cost):
            t.remember(o, goals[0], x, info.cost, nominal, self.episode)
        else:
            self.skipped += 1
        t.global_step += 1
        if t.global_step % t.cfg.update_every == 0:
            if t.cfg.end_state_targets:
                tic = time.perf_counter()
                self.end_states += t.add_end_states(self.mpc, info, self.episode)
                self.end_state_s += time.perf_counter() - tic
            if t.buffer.size >= t.cfg.value.batch_size:
                t.update()
        return u, info


class _TimedPlant:
    """A plant whose ``step`` (the simulation) is timed; all else is the plant's."""

    def __init__(self, plant: Plant):
        self._plant = plant
        self.step_s = 0.0

    def step(self, n: int) -> None:
        tic = time.perf_counter()
        self._plant.step(n)
        self.step_s += time.perf_counter() - tic

    def __getattr__(self, name: str) -> Any:
        return getattr(self._plant, name)


#: the parts of :attr:`Trainer.timing` (seconds, but ``cycles`` and ``minibatches``
#: are counts)
TIMING_PARTS = (
    "mpc", "plant", "updates", "end_states", "loop", "save", "cycles", "minibatches"
)  # fmt: skip


def time_report(timing: dict[str, float], wall_s: float) -> str:
    """Where a training call's wall time went, one line per part."""
    cycles = max(timing["cycles"], 1.0)
    mbs = max(timing["minibatches"], 1.0)
    parts = [
        ("MPC (acting)", timing["mpc"], f"{timing['mpc'] / cycles * 1e3:.2f} ms/cycle"),
        ("plant", timing["plant"], f"{timing['plant'] / cycles * 1e3:.2f} ms/cycle"),
        (
            "value updates",
            timing["updates"],
            f"{timing['updates'] / mbs * 1e3:.3f} ms/minibatch",
        ),
        (
            "loop (obs, cost, buffer)",
            timing["loop"],
            f"{timing['loop'] / cycles * 1e3:.2f} ms/cycle",
        ),
        ("saves (state, value, log, curve)", timing["save"], ""),
    ]
    if timing["end_states"]:
        parts.insert(3, ("end-state targets", timing["end_states"], ""))
    rest = wall_s - sum(p[1] for p in parts)
    lines = [f"time: {wall_s:.1f} s wall, {int(timing['cycles'])} control cycles"]
    for name, sec, per in parts + [("other (setup, evaluations)", rest, "")]:
        share = 100.0 * sec / wall_s if wall_s > 0 else 0.0
        lines.append(f"  {name:<34} {sec:8.1f} s {share:5.1f} %  {per}".rstrip())
    return "\n".join(lines)


def train(
    task: Task,
    cfg: TrainConfig,
    out: str | os.PathLike,
    *,
    resume: bool = False,
    on_cycle: Callable[[int, Plant], None] | None = None,
    on_episode: Callable[[dict], None] | None = None,
    stop_after: int | None = None,
) -> Trainer:
    """Run (or continue) a training run of ``task`` in directory ``out``.

    Args:
        task: the task to learn a value for.
        cfg: settings (on resume they must match the saved ones but for
            :data:`gcmpc.rundir.RESUMABLE_KEYS`).
        out: run directory (created).
        resume: continue from ``out/training_state.pt``.
        on_cycle: per control cycle callback.
        on_episode: called with each finished episode's log row.
        stop_after: stop after this many episodes of this call (tests, kills).

    Returns:
        The trainer (closed) after the last episode.
    """
    # The value net is tiny: torch's intra-op threads only add overhead and fight
    # the rollout pool for the cores (measured here: 64 minibatches took 0.41 s on
    # one thread, 6.0 s on two while the MPC ran).
    import torch

    torch.set_num_threads(1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with run_lock(out):
        state_path = out / STATE_FILE
        if not resume and state_path.exists():
            raise ValueError(
                f"{out} already holds a training run; pass --resume to continue it "
                "or choose another --out"
            )
        trainer = Trainer(task, cfg, on_cycle=on_cycle)
        if resume:
            if not state_path.exists():
                raise FileNotFoundError(
                    f"no training state {state_path} to resume; start without --resume"
                )
            trainer.load_state_dict(load_training_state(state_path))
        write_config(out / CONFIG_FILE, cfg)
        if resume:
            save_run(trainer, out)  # drop anything written after the saved state
        done = 0
        try:
            while trainer.episode < cfg.episodes:
                if stop_after is not None and done >= stop_after:
                    break
                row = trainer.run_episode()
                done += 1
                if cfg.eval_every and trainer.episode % cfg.eval_every == 0:
                    save_checkpoint(out / VALUE_FILE, trainer.net, trainer.metadata())
                    trainer.eval_log.append(_periodic_eval(trainer, out / VALUE_FILE))
                tic = time.perf_counter()
                save_run(trainer, out)
                trainer.timing["save"] += time.perf_counter() - tic
                if on_episode is not None:
                    on_episode(row)
        finally:
            trainer.close()
        return trainer


def _periodic_eval(trainer: Trainer, value_path: Path) -> dict:
    cfg = trainer.cfg
    task = trainer.task
    points = grid_subset(task.eval_goals(), cfg.eval_points)
    res = evaluate(
        EvalSpec(
            task=task,
            controller=cfg.controller,
            value_path=str(value_path),
            episode_s=cfg.eval_episode_s,
            seed=cfg.seed,
            plant_dt=cfg.plant_dt,
        ),
        points,
        workers=cfg.eval_workers or None,
    )
    return {
        "episode": trainer.episode,
        "mean_reward": res["mean_reward"],
        "falls": res["falls"],
        "n": res["n"],
        "episode_s": cfg.eval_episode_s,
        "points": res["points"],
    }


__all__ = [
    "ConfigConflictError",
    "TerminalValue",
    "TrainConfig",
    "Trainer",
    "solve_target",
    "time_report",
    "train",
]
