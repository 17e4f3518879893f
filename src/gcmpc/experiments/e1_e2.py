"""E1 (flat) and E2 (slope): learning curves of the proposed method against plain
MPC at longer horizons (paper Sec. 5.2, learning-curve figures).

Inputs: a training run directory (``train_log.jsonl``; ``eval_log.jsonl`` when the
run evaluated on a grid subset every few episodes) and plain-MPC grid evaluations
at the baseline horizons (computed here with :mod:`gcmpc.evaluate`, or read from
``gcmpc evaluate --out`` files). Output: a figure like the paper's (the proposed
method's reward per episode and its rolling mean, grid evaluations as markers, each
MPC horizon's grid-mean reward as a dotted horizontal line) and a JSON of the
numbers.

Caveat on comparing the two: a training episode's reward is for its random goal
(and slope), a baseline's is the mean over the grid; the grid evaluations of the
run (``--eval-every``) are the like-for-like curve. Rewards scale with the episode
length, so the JSON records both lengths and flags a mismatch.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from gcmpc.config import atomic_write_text
from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.training import baseline_controller
from gcmpc.diablo.values import eval_spec
from gcmpc.evaluate import evaluate
from gcmpc.rundir import EVAL_LOG_FILE, LOG_FILE, VALUE_FILE, rolling_mean


@dataclass(frozen=True)
class Experiment:
    name: str
    task: str
    proposed_horizon: int
    baseline_horizons: tuple[int, ...]
    paper_result: str


EXPERIMENTS: dict[str, Experiment] = {
    "e1": Experiment(
        "e1",
        "flat",
        40,
        (40, 50, 60, 70),
        "proposed H=40 ~ MPC H=70; MPC H=40,50 fall early",
    ),
    "e2": Experiment(
        "e2",
        "slope",
        46,
        (50, 60, 70, 80),
        "proposed H=46 ~ MPC H=80; MPC H=50,60 fall",
    ),
}


def read_jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def load_run(run_dir: str | os.PathLike) -> dict[str, Any]:
    """``train_log``, ``eval_log`` and the checkpoint metadata of a training run."""
    from gcmpc.value import load_checkpoint

    run_dir = Path(run_dir)
    log = read_jsonl(run_dir / LOG_FILE)
    if not log:
        raise FileNotFoundError(
            f"{run_dir / LOG_FILE} is missing or empty; run gcmpc train first"
        )
    meta: dict = {}
    if (run_dir / VALUE_FILE).is_file():
        meta = load_checkpoint(run_dir / VALUE_FILE)[1]
    return {
        "train_log": log,
        "eval_log": read_jsonl(run_dir / EVAL_LOG_FILE),
        "meta": meta,
    }


def baselines(
    exp: Experiment,
    points: list,
    *,
    horizons: tuple[int, ...] | None = None,
    controller: ControllerConfig | None = None,
    episode_s: float = 10.0,
    seed: int = 0,
    workers: int | None = None,
    cache: str | os.PathLike | None = None,
    on_result=None,
) -> list[dict]:
    """Plain-MPC grid evaluations at each baseline horizon.

    A ``cache`` JSON file keeps finished horizons: an entry is reused when its
    horizon, sample count, episode length, seed and points match.
    """
    base = controller or baseline_controller()
    cached: list[dict] = []
    if cache is not None and Path(cache).is_file():
        cached = json.loads(Path(cache).read_text()).get("entries", [])
    pts = [[float(x) for x in p] for p in points]
    out = []
    for h in horizons or exp.baseline_horizons:
        hit = next(
            (
                e
                for e in cached
                if e["horizon"] == h
                and e["value"] is None
                and e["num_samples"] == base.num_samples
                and e.get("model_dt") == base.model_dt
                and e["episode_s"] == episode_s
                and e["seed"] == seed
                and [[p["v"], p["w"], p["alpha_deg"]] for p in e["points"]] == pts
            ),
            None,
        )
        if hit is None:
            spec = eval_spec(
                exp.task,
                replace(base, horizon=h),
                episode_s=episode_s,
                seed=seed,
            )
            hit = evaluate(spec, points, workers=workers, on_result=on_result)
            cached = [e for e in cached if e is not hit] + [hit]
            if cache is not None:
                doc = {"task": exp.task, "entries": cached}
                atomic_write_text(cache, json.dumps(doc, indent=2) + "\n")
        out.append(hit)
    return out


def summarise(
    exp: Experiment, run: dict, base: list[dict], *, window: int = 10
) -> dict[str, Any]:
    """The figure's numbers: the proposed curve, its last rolling mean and grid
    evaluations, and each baseline's grid mean and falls."""

    log = run["train_log"]
    rew = np.array([r["reward"] for r in log])
    roll = rolling_mean(rew, window)
    meta = run.get("meta") or {}
    tc = meta.get("train_config", {})
    train_s = tc.get("episode_s")
    ev = run.get("eval_log") or []
    base_s = sorted({b["episode_s"] for b in base})
    return {
        "experiment": exp.name,
        "task": exp.task,
        "paper_result": exp.paper_result,
        "proposed": {
            "horizon": meta.get("horizon"),
            "targets": meta.get("targets"),
            "episodes": len(log),
            "episode_s": train_s,
            "reward": rew.tolist(),
            "rolling_mean": roll.tolist(),
            "rolling_window": window,
            "final_rolling_mean": float(roll[-1]),
            "falls": int(sum(r["fell"] for r in log)),
            "falls_last_window": int(sum(r["fell"] for r in log[-window:])),
            "grid_eval": [
                {k: e[k] for k in ("episode", "mean_reward", "falls", "n", "episode_s")}
                for e in ev
            ],
        },
        "baselines": [
            {
                "label": b["label"],
                "horizon": b["horizon"],
                "mean_reward": b["mean_reward"],
                "falls": b["falls"],
                "n": b["n"],
                "episode_s": b["episode_s"],
            }
            for b in base
        ],
        "episode_length_mismatch": bool(
            base_s and train_s is not None and base_s != [train_s]
        ),
    }


def draw(summary: dict, path: str | os.PathLike) -> Path:
    """The learning-curve figure (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = summary["proposed"]
    ep = np.arange(len(p["reward"]))
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    label = f"proposed H={p['horizon']}" if p["horizon"] else "proposed"
    ax.plot(ep, p["reward"], color="C0", lw=0.7, alpha=0.35)
    ax.plot(ep, p["rolling_mean"], color="C0", lw=2, label=f"{label} (training)")
    if p["grid_eval"]:
        ax.plot(
            [e["episode"] for e in p["grid_eval"]],
            [e["mean_reward"] for e in p["grid_eval"]],
            "o-",
            color="C0",
            mfc="white",
            label=f"{label} (grid evaluation)",
        )
    for i, b in enumerate(summary["baselines"]):
        ax.axhline(
            b["mean_reward"],
            ls=":",
            lw=1.8,
            color=f"C{i + 1}",
            label=f"{b['label']} ({b['falls']}/{b['n']} falls)",
        )
    ax.set_xlabel("episode")
    ax.set_ylabel("cumulative reward")
    ax.set_title(f"{summary['experiment'].upper()}: {summary['task']}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=130)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def report(summary: dict) -> str:
    """A few lines of our numbers beside the paper's result."""
    p = summary["proposed"]
    lines = [
        f"{summary['experiment'].upper()} ({summary['task']}); paper: "
        f"{summary['paper_result']}",
        f"  proposed H={p['horizon']}: {p['episodes']} episodes, last "
        f"{p['rolling_window']}-episode mean reward {p['final_rolling_mean']:.1f}, "
        f"falls {p['falls']} ({p['falls_last_window']} in the last window)",
    ]
    for e in p["grid_eval"][-3:]:
        lines.append(
            f"  proposed grid eval after episode {e['episode']}: "
            f"{e['mean_reward']:.1f} ({e['falls']}/{e['n']} falls)"
        )
    for b in summary["baselines"]:
        lines.append(
            f"  {b['label']:12s} grid mean {b['mean_reward']:.1f}, falls "
            f"{b['falls']}/{b['n']} ({b['episode_s']:g} s episodes)"
        )
    if summary["episode_length_mismatch"]:
        lines.append(
            "  note: training and baseline episodes differ in length; rewards are "
            "not on the same scale"
        )
    return "\n".join(lines)


__all__ = ["EXPERIMENTS", "Experiment", "baselines", "draw", "load_run", "report"]
