"""``gcmpc experiment e1|e2``: the paper's learning-curve figures.

E1 (flat): the proposed method (a ``gcmpc train --task flat --horizon 40`` run)
against plain MPC at H = 40, 50, 60, 70. E2 (slope): ``--task slope --horizon 46``
against MPC at H = 50, 60, 70, 80. The MPC baselines are grid evaluations (as
``gcmpc evaluate``), computed here and cached in ``--out``/baselines.json, or read
from ``--baselines FILE`` (the JSON of ``gcmpc evaluate --out``). Writes
``<exp>.png`` and ``<exp>.json`` into ``--out`` and prints the numbers.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from gcmpc.commands.evaluate import add_grid_args, grid_points, parse_horizons


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "experiment",
        help="E1/E2 learning curves against plain MPC baselines",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("name", choices=("e1", "e2"))
    p.add_argument("--run", type=Path, required=True, help="training run directory")
    p.add_argument(
        "--baselines",
        type=Path,
        action="append",
        default=None,
        help="gcmpc evaluate JSON file(s) or a gcmpc reproduce report.json with "
        "the MPC baselines (skips computing)",
    )
    p.add_argument(
        "--baseline-horizons",
        action="append",
        default=None,
        help="MPC horizons (default: the paper's)",
    )
    add_grid_args(p)
    p.add_argument("--window", type=int, default=10, help="rolling-mean window")
    p.add_argument("--out", type=Path, default=None, help="default: the run dir")
    p.add_argument("--json", action="store_true", help="print the JSON")
    p.set_defaults(func=run)


def baseline_entries(path: Path, name: str) -> list[dict]:
    """The grid entries of a ``gcmpc evaluate --out`` file or of section ``name``
    of a ``gcmpc reproduce`` report.json."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"--baselines {path}: no such file")
    doc = json.loads(Path(path).read_text())
    if "sections" in doc:
        sec = doc["sections"].get(name)
        if not sec or not sec.get("entries"):
            raise ValueError(f"--baselines {path}: the report has no {name} grid")
        return sec["entries"]
    if "entries" not in doc:
        raise ValueError(
            f"--baselines {path}: neither a gcmpc evaluate JSON nor a reproduce report"
        )
    return doc["entries"]


def run(args: argparse.Namespace) -> int:
    from gcmpc.config import atomic_write_text
    from gcmpc.diablo.training import baseline_controller
    from gcmpc.experiments import e1_e2

    exp = e1_e2.EXPERIMENTS[args.name]
    run_data = e1_e2.load_run(args.run)
    meta_task = run_data["meta"].get("task")
    if meta_task is not None and meta_task != exp.task:
        raise ValueError(
            f"{args.run} is a {meta_task!r} run but {args.name} is the {exp.task} "
            f"experiment; use {'e1' if meta_task == 'flat' else 'e2'}"
        )
    out = args.out or args.run
    if args.baselines:
        base = []
        for f in args.baselines:
            base += baseline_entries(f, args.name)
        base = [b for b in base if b.get("value") is None] or base
    else:
        ccfg = baseline_controller()
        if args.samples is not None:
            ccfg = replace(ccfg, num_samples=args.samples)
        horizons = tuple(parse_horizons(args.baseline_horizons)) or None
        base = e1_e2.baselines(
            exp,
            grid_points(exp.task, args),
            horizons=horizons,
            controller=ccfg,
            episode_s=args.episode_s,
            seed=args.seed,
            workers=args.workers,
            cache=Path(out) / "baselines.json",
        )
    summary = e1_e2.summarise(exp, run_data, base, window=args.window)
    png = e1_e2.draw(summary, Path(out) / f"{exp.name}.png")
    atomic_write_text(Path(out) / f"{exp.name}.json", json.dumps(summary, indent=2))
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(e1_e2.report(summary))
        print(f"figure: {png}; numbers: {Path(out) / (exp.name + '.json')}")
    return 0
