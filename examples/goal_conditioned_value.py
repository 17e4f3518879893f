"""A learned goal-conditioned terminal value on a robot that is not the Diablo.

The robot is a cart-pole: a cart on a rail pushed by a bounded force, carrying a
free pole that must stay up. The goal is where the cart should be,
``x_goal in [-1, 1] m``; every episode starts at rest at ``x = 0`` with the pole
upright. Reaching a far goal is non-minimum-phase: to go left the cart must first
move right so that the pole leans left, then follow it. A plain MPPI that looks 0.3 s
ahead (15 knots of 20 ms) cannot see that manoeuvre pay off and drifts *away* from
the goal; one that looks 1 s ahead (50 knots) gets there. This script shows that the
short horizon with a learned terminal value V(o, g) does as well as the long one
(here: better) at the short one's compute.

What it does:

1. defines the task (:class:`CartPoleTask`, a :class:`gcmpc.task.Task`): an inline
   MJCF model, a bounded stage cost, the fallen test, the value's observation;
2. trains V with the generic Algorithm 1 (:func:`gcmpc.train.train`) at the short
   horizon: MPC episodes towards random goals, (o, g, MPC cost) into a replay
   buffer, regression, the current V as the MPC's terminal cost;
3. evaluates three controllers on a goal grid (:func:`gcmpc.evaluate.evaluate`):
   the short horizon with V ("proposed"), plain MPPI at the short horizon ("short")
   and plain MPPI at the long horizon ("long");
4. writes ``comparison.png`` (per-goal rewards and the learning curve) and
   ``results.json`` into the run directory, next to the training run's
   ``value.npz``, ``train_log.jsonl``, ``learning_curve.png`` and ``config.toml``.

Run it (about 6 minutes on 2 cores)::

    python examples/goal_conditioned_value.py --out runs/cartpole
    python examples/goal_conditioned_value.py --out runs/cartpole --resume --json

``--resume`` continues a run in that directory (or, once it has all its episodes,
only evaluates it again); ``--json`` prints
``{"task", "train_s", "episodes", "grid": {"proposed" | "short" | "long":
{"horizon", "mean_reward", "falls"}}}`` and nothing else on stdout.
See ``docs/your_own_robot.md`` for a walk through the task's methods.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np

from gcmpc.evaluate import EvalSpec, evaluate
from gcmpc.task import GoalSpace, Task
from gcmpc.train import TrainConfig, train
from gcmpc.value import ValueTrainConfig
from gcmpc.value_mpc import ValueMPCConfig

CARTPOLE_XML = """
<mujoco model="cartpole">
  <option timestep="{timestep}" integrator="implicitfast">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="cart">
      <joint name="slider" type="slide" axis="1 0 0" damping="0.1"/>
      <geom name="cart" type="box" size="0.1 0.05 0.05" mass="1"/>
      <body name="pole">
        <joint name="hinge" type="hinge" axis="0 1 0" damping="0.005"/>
        <geom name="pole" type="capsule" fromto="0 0 0 0 0 0.6" size="0.02"
              mass="0.2"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="push" joint="slider" gear="10" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
  <sensor>
    <jointpos name="x" joint="slider"/>
    <jointpos name="theta" joint="hinge"/>
    <jointvel name="xdot" joint="slider"/>
    <jointvel name="thetadot" joint="hinge"/>
  </sensor>
</mujoco>
"""

#: The controllers compared. One knot is 20 ms, held for 2 steps of the 10 ms
#: internal model; the plant runs the same model at 5 ms.
SHORT_HORIZON = 15  # 0.3 s
LONG_HORIZON = 50  # 1.0 s: the best plain horizon at K = 32 (40..100 tried)
CONTROLLER = ValueMPCConfig(
    horizon=SHORT_HORIZON,
    num_samples=32,
    model_dt=0.01,
    control_period=0.02,
    temperature=0.1,
    gamma=0.99,
    sigma=(0.3,),  # variance of the force command (its range is [-1, 1])
    noise_knots=None,  # white noise per knot: balancing needs quick corrections
    nthread=1,
)
PLANT_DT = 0.005
EPISODE_S = 4.0
EVAL_GOALS: tuple[float, ...] = (-1.0, -0.75, -0.5, -0.25, 0.25, 0.5, 0.75, 1.0)


class CartPoleTask(Task):
    """Balance a pole on a cart and bring the cart to ``x_goal``.

    Sensors (the MJCF's order): ``x, theta, xdot, thetadot``; theta is 0 upright.
    The stage cost, in ``[0, max_stage_cost] = [0, 2.5]``, is three shaped terms
    ``w (1 - exp(-d^2 / (2 s^2)))`` (cart to goal, pole to upright, cart speed), and
    ``max_stage_cost`` where the pole has fallen (``|theta| > 0.8 rad``).
    """

    name = "cartpole"
    robot = "cartpole"
    obs_names = ("x", "theta", "xdot", "thetadot")
    goal_space = GoalSpace(names=("x_goal",), low=(-1.0,), high=(1.0,))

    #: weight and width of each cost term: cart position (m), pole angle (rad),
    #: cart speed (m/s)
    w_x, s_x = 1.0, 0.6
    w_theta, s_theta = 1.0, 0.3
    w_v, s_v = 0.5, 1.0
    #: the pole counts as fallen beyond this angle (rad)
    fall_angle = 0.8

    # ------------------------------------------------------------------ models
    def mpc_model(self, scene=None, *, timestep: float) -> mujoco.MjModel:
        """The one world there is (``scene`` is unused), at ``timestep``."""
        return mujoco.MjModel.from_xml_string(CARTPOLE_XML.format(timestep=timestep))

    # -------------------------------------------------------------------- cost
    @property
    def max_stage_cost(self) -> float:
        return self.w_x + self.w_theta + self.w_v

    def stage_cost(self, sensordata: np.ndarray, goals: np.ndarray) -> np.ndarray:
        x, theta, xdot = sensordata[..., 0], sensordata[..., 1], sensordata[..., 2]
        dx = x - goals[..., 0]
        c = self.w_x * -np.expm1(-0.5 * (dx / self.s_x) ** 2)
        c += self.w_theta * -np.expm1(-0.5 * (theta / self.s_theta) ** 2)
        c += self.w_v * -np.expm1(-0.5 * (xdot / self.s_v) ** 2)
        return np.where(self.fallen(sensordata), self.max_stage_cost, c)

    def fallen(self, sensordata: np.ndarray) -> np.ndarray:
        return np.abs(sensordata[..., 1]) > self.fall_angle

    # ------------------------------------------------------------- observation
    def observation(
        self, sensordata: np.ndarray, out: np.ndarray | None = None
    ) -> np.ndarray:
        """o = (x, theta, xdot, thetadot): the four sensors as they are."""
        if out is None:
            return np.array(sensordata[..., :4], dtype=float)
        out[...] = sensordata[..., :4]
        return out

    def achieved(self, sensordata: np.ndarray) -> np.ndarray:
        """The cart's position, ``(..., 1)``."""
        return np.asarray(sensordata[..., :1], dtype=float)

    def eval_goals(self) -> list[tuple[float, ...]]:
        return [(g,) for g in EVAL_GOALS]


def train_config(
    *, episodes: int = 150, seed: int = 0, episode_s: float = EPISODE_S
) -> TrainConfig:
    """Algorithm 1's settings: the paper's buffer (3000), update rate (every 16
    cycles, 64 minibatches of 32) and value net (100, 100), with re-solved targets.

    ``targets="resolve"``: each update re-solves 32 buffer states with the current V
    (32 short MPPI solves, about 0.05 s here) instead of trusting the cost stored
    when the state was visited. With the stored ("acting") targets two runs that
    differ only in rounding ended 26 % better and 65 % worse than the long horizon:
    stale targets let the value drift late in training. Re-solved, seeds 0 and 1
    ended within 1 % of each other.
    """
    return TrainConfig(
        episodes=episodes,
        episode_s=episode_s,
        targets="resolve",
        plant_dt=PLANT_DT,
        seed=seed,
        controller=CONTROLLER,
        value=ValueTrainConfig(),
    )


def compare(
    task: Task,
    value_path: str | os.PathLike,
    *,
    goals: list[tuple[float, ...]],
    seed: int = 0,
    workers: int | None = None,
    episode_s: float = EPISODE_S,
) -> dict[str, dict]:
    """The three controllers on ``goals``: ``{name: gcmpc.evaluate result}``."""
    runs = {
        "proposed": (CONTROLLER, str(value_path)),
        "short": (CONTROLLER, None),
        "long": (replace(CONTROLLER, horizon=LONG_HORIZON), None),
    }
    out = {}
    for name, (ctrl, vp) in runs.items():
        spec = EvalSpec(
            task=task,
            controller=ctrl,
            value_path=vp,
            episode_s=episode_s,
            seed=seed,
            plant_dt=PLANT_DT,
            label=name,
        )
        out[name] = evaluate(spec, goals, workers=workers)
    return out


def plain_episode_cost(variant: dict, seed: int) -> tuple[float, bool]:
    """Plain MPPI at the long horizon over the goal grid, for
    ``benchmarks/mppi_defaults.py``: the summed cumulative cost of the grid's
    episodes and whether any fell.

    ``variant``: ``include_nominal`` (bool), ``noise_knots`` (None or an int),
    ``warm`` ("repeat": the warm start repeats the last knot, as
    :class:`ValueMPC` does; "nominal": it appends the task's nominal control),
    and optionally ``antithetic`` (bool, default False) and ``num_samples``
    (default the controller's).
    """
    from gcmpc.loop import ConstantGoal, SimConfig, run_episode
    from gcmpc.value_mpc import ValueMPC

    task = CartPoleTask()
    cfg = replace(
        CONTROLLER,
        horizon=LONG_HORIZON,
        seed=seed,
        include_nominal=variant["include_nominal"],
        noise_knots=variant["noise_knots"],
        antithetic=variant.get("antithetic", False),
        num_samples=variant.get("num_samples", CONTROLLER.num_samples),
    )
    sim = SimConfig(
        duration_s=EPISODE_S, control_period=cfg.control_period, plant_dt=PLANT_DT
    )
    cost, fell = 0.0, False
    for (goal,) in task.eval_goals():
        plant = task.make_plant(None, plant_dt=PLANT_DT)
        with ValueMPC(task, cfg) as mpc:
            if variant["warm"] == "nominal":
                # what MPPIConfig.u_nominal does; ValueMPC always repeats the last
                mpc.mppi._u_nominal = task.nominal_control(mpc.model)
            ep = run_episode(plant, mpc, ConstantGoal([goal]), task=task, sim=sim)
        cost += ep.metrics.cumulative_cost
        fell |= ep.metrics.fell
    return cost, fell


def summary(task: Task, train_s: float, episodes: int, results: dict) -> dict:
    """The ``--json`` output."""
    return {
        "task": task.name,
        "train_s": round(float(train_s), 1),
        "episodes": int(episodes),
        "grid": {
            name: {
                "horizon": int(r["horizon"]),
                "mean_reward": round(float(r["mean_reward"]), 2),
                "falls": int(r["falls"]),
            }
            for name, r in results.items()
        },
    }


def plot(results: dict, train_log: list[dict], path: Path) -> None:
    """Per-goal rewards of the three controllers and the learning curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.2))
    names = list(results)
    width = 0.8 / len(names)
    for i, name in enumerate(names):
        r = results[name]
        goals = [p["x_goal"] for p in r["points"]]
        rew = [p["reward"] for p in r["points"]]
        xs = np.arange(len(goals)) + (i - (len(names) - 1) / 2) * width
        ax.bar(
            xs,
            rew,
            width,
            label=f"{name} (H={r['horizon']}): mean {r['mean_reward']:.1f}",
        )
    ax.set_xticks(np.arange(len(goals)), [f"{g:+.2f}" for g in goals])
    ax.set_xlabel("goal x_goal (m), start at x = 0")
    ax.set_ylabel("cumulative reward (higher is better)")
    ax.set_title(f"goal grid, {results[names[0]]['episode_s']:g} s episodes")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3)
    ax.grid(axis="y", alpha=0.3)

    ep = np.array([r["episode"] for r in train_log])
    rew = np.array([r["reward"] for r in train_log])
    if ep.size:
        window = 10
        c = np.cumsum(np.insert(rew, 0, 0.0))
        n = np.arange(1, rew.size + 1)
        lo = np.maximum(0, n - window)
        bx.plot(ep, rew, lw=0.8, alpha=0.5, label="episode (random goal)")
        bx.plot(ep, (c[n] - c[lo]) / (n - lo), lw=2, label=f"rolling mean ({window})")
    bx.set_xlabel("training episode")
    bx.set_ylabel("cumulative reward")
    bx.set_title(f"learning curve, H={SHORT_HORIZON} with V")
    bx.legend(fontsize=8, loc="lower right")
    bx.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _read_log(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line]


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(
        description="Train a terminal value for a cart-pole with a short MPPI "
        "horizon and compare it with plain short- and long-horizon MPPI."
    )
    ap.add_argument("--out", default="runs/cartpole", help="run directory")
    ap.add_argument("--episodes", type=int, default=150, help="training episodes")
    ap.add_argument("--seed", type=int, default=0, help="seed of training and grid")
    ap.add_argument(
        "--workers", type=int, default=None, help="evaluation processes (cpu count)"
    )
    ap.add_argument(
        "--episode-s",
        type=float,
        default=EPISODE_S,
        help="length of training and evaluation episodes (s)",
    )
    ap.add_argument(
        "--goals",
        type=float,
        nargs="+",
        default=None,
        help="evaluation goals x_goal (m); default: the task's grid",
    )
    ap.add_argument("--resume", action="store_true", help="continue the run in --out")
    ap.add_argument(
        "--json", action="store_true", help="print the summary as JSON only"
    )
    args = ap.parse_args(argv)

    task = CartPoleTask()
    out = Path(args.out)
    cfg = train_config(episodes=args.episodes, seed=args.seed, episode_s=args.episode_s)
    goals = task.eval_goals() if args.goals is None else [(g,) for g in args.goals]

    from tqdm import tqdm

    before = _read_log(out / "train_log.jsonl") if args.resume else []
    done = len(before)
    bar = tqdm(
        total=cfg.episodes,
        initial=min(done, cfg.episodes),
        desc="training",
        unit="ep",
        file=sys.stderr,
    )

    def on_episode(row: dict) -> None:
        bar.update(1)
        bar.set_postfix(goal=f"{row['goal'][0]:+.2f}", reward=f"{row['reward']:.1f}")

    t0 = time.perf_counter()
    try:
        train(task, cfg, out, resume=args.resume, on_episode=on_episode)
    finally:
        bar.close()
    # this call's wall time, plus the episodes of earlier calls when resumed
    train_s = time.perf_counter() - t0 + sum(r["wall_s"] for r in before)

    if not args.json:
        print(f"trained {cfg.episodes} episodes in {train_s:.0f} s; evaluating ...")
    results = compare(
        task,
        out / "value.npz",
        goals=goals,
        seed=args.seed,
        workers=args.workers,
        episode_s=args.episode_s,
    )
    res = summary(task, train_s, cfg.episodes, results)
    (out / "results.json").write_text(
        json.dumps(
            {**res, "points": {k: r["points"] for k, r in results.items()}}, indent=2
        )
        + "\n"
    )
    plot(results, _read_log(out / "train_log.jsonl"), out / "comparison.png")
    if args.json:
        print(json.dumps(res))
    else:
        for name, g in res["grid"].items():
            print(
                f"{name:9s} H={g['horizon']:3d}  mean reward {g['mean_reward']:8.2f}"
                f"  falls {g['falls']}"
            )
        print(f"wrote {out / 'comparison.png'} and {out / 'results.json'}")
    return res


if __name__ == "__main__":
    main()
