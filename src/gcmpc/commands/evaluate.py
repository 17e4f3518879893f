"""``gcmpc evaluate``: mean cumulative reward and falls on the paper's goal grids.

E1 (``--task flat``): v in {0.2, 0.4, 0.6, 0.8} x w in {-1, -0.5, 0, 0.5, 1};
E2 (``--task slope``): the same x alpha in {-20, -10, 0, 10, 20} deg, on
``Slope(alpha)``. One episode per point (10 s unless ``--episode-s``), constant goal;
reward = minus the cumulative cost (a fall charges the maximum stage cost for the
rest of the episode). Either a value checkpoint (``--value``; task, MPC settings and
horizon from its metadata unless ``--horizon``) or plain MPC at the given horizons.
Episodes run over ``--workers`` processes and are seeded per grid point, so the
numbers do not depend on the worker count.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path


def parse_horizons(values: list[str] | None) -> list[int]:
    """``--horizon 40 --horizon 50,60`` -> [40, 50, 60]."""
    out: list[int] = []
    for v in values or []:
        for part in str(v).split(","):
            part = part.strip()
            if not part:
                continue
            try:
                h = int(part)
            except ValueError:
                raise ValueError(f"--horizon takes integers, got {part!r}") from None
            if h < 1:
                raise ValueError(f"--horizon must be >= 1, got {h}")
            out.append(h)
    return out


def add_grid_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--episode-s", type=float, default=10.0, help="episode length (s), default 10"
    )
    p.add_argument(
        "--workers", type=int, default=None, help="processes (default: os.cpu_count())"
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--grid-subset",
        type=int,
        default=None,
        metavar="N",
        help="evaluate N grid points spread evenly over the grid",
    )
    g.add_argument("--quick", action="store_true", help="same as --grid-subset 5")
    p.add_argument("--samples", type=int, default=None, help="MPPI rollouts K")
    p.add_argument("--seed", type=int, default=0, help="seed of the per-point seeds")


def grid_points(task: str, args: argparse.Namespace):
    from gcmpc.diablo.training import baseline_controller
    from gcmpc.evaluate import grid_subset

    pts = baseline_controller().task(task).eval_goals()
    n = 5 if args.quick else args.grid_subset
    return grid_subset(pts, n) if n is not None else pts


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="evaluate a value checkpoint or plain MPC on the paper's goal grids",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--task", choices=("flat", "slope"), default=None)
    p.add_argument("--value", type=Path, default=None, help="value checkpoint (.npz)")
    p.add_argument(
        "--horizon",
        action="append",
        default=None,
        help="MPC horizon(s) in control steps, repeatable or a comma list",
    )
    add_grid_args(p)
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    p.set_defaults(func=run)


def run_specs(specs, points, *, workers, progress: bool = True) -> list[dict]:
    from gcmpc.commands.progress import EpisodeProgress
    from gcmpc.evaluate import evaluate

    results = []
    total = len(specs) * len(points)
    bar = EpisodeProgress("evaluate", enabled=progress, min_interval_s=30.0)
    done = [0]
    bar(0, total)

    def tick(_row) -> None:
        done[0] += 1
        bar(done[0], total)

    for spec in specs:
        bar.describe(spec.name)
        results.append(evaluate(spec, points, workers=workers, on_result=tick))
    bar.close()
    return results


def run(args: argparse.Namespace) -> int:
    from gcmpc.config import atomic_write_text
    from gcmpc.diablo.training import baseline_controller
    from gcmpc.diablo.values import eval_spec, spec_from_checkpoint

    horizons = parse_horizons(args.horizon)
    common = {"episode_s": args.episode_s, "seed": args.seed}
    if args.value is not None:
        specs = [
            spec_from_checkpoint(
                args.value,
                task=args.task,
                horizon=h,
                num_samples=args.samples,
                **common,
            )
            for h in (horizons or [None])
        ]
    else:
        if args.task is None:
            raise ValueError("--task flat|slope is required without --value")
        base = baseline_controller()
        if args.samples is not None:
            base = replace(base, num_samples=args.samples)
        specs = [
            eval_spec(args.task, replace(base, horizon=h), **common)
            for h in (horizons or [base.horizon])
        ]
    task = specs[0].task.name
    points = grid_points(task, args)
    results = run_specs(specs, points, workers=args.workers, progress=not args.json)
    doc = {"task": task, "episode_s": args.episode_s, "entries": results}
    text = json.dumps(doc, indent=2)
    if args.out is not None:
        atomic_write_text(args.out, text + "\n")
    if args.json:
        print(text)
        return 0
    print(f"task {task}, {len(points)} grid points, {args.episode_s:g} s episodes")
    print(f"{'controller':24s}{'mean reward':>12s}{'falls':>8s}{'wall s':>9s}")
    for r in results:
        print(
            f"{r['label']:24s}{r['mean_reward']:12.1f}{r['falls']:>5d}/{r['n']:<2d}"
            f"{r['wall_s']:9.1f}"
        )
    return 0
