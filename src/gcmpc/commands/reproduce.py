"""``gcmpc reproduce``: run the paper's experiments E1-E5 and write one report.

E1/E2 evaluate the flat/slope values on the paper's goal grids against plain MPC
at the baseline horizons (``--retrain``: train the values first, with the learning
curves); E3 tracks the figure eight on flat and sloped ground; E4 compares
Proposed (SHDR), Proposed (SH), MPC (SH) and MPC (LH) on the 15 deg ramps; E5
pushes the robot while it descends. The report (``report.md``, figures as PNG
beside it, every number in ``report.json``) puts each of our numbers beside the
paper's.

Values: the package's ``gcmpc/diablo/checkpoints/{flat,slope_dr,slope_nodr}.npz``,
or the paths given. A missing value is reported in its section with the command
that makes it; the plain-MPC parts still run.

``--quick``: 1 trial per method, 2 grid points of 3 s, 4 s of lemniscate, the short
ramp course (about 10-15 minutes on 2 cores). Without it: the paper's 10 trials,
full grids, 10 s grid episodes, 40 s lemniscates, the 14 m course (hours on a
laptop: use ``--ray ADDRESS`` to spread the episodes over a cluster).

Executors: local processes (``--workers``, default all cores) or Ray
(``--ray local`` starts a Ray instance here, ``--ray ADDRESS`` joins a cluster;
``pip install 'gcmpc[ray]'``). Every episode is seeded on its own, so the numbers do
not depend on the executor or the worker count (compute times do).

Nothing is lost on an interrupt: every finished episode is kept in
``<out>/episodes/``; run the same command again (same ``--out``) and only the
missing episodes run. ``--compare OLD/report.json`` puts an earlier run's
headline numbers beside this one's (for example the report of earlier values).
``--trials``, ``--grid-points``, ``--grid-episode-s`` and
``--lemniscate-s`` and ``--short-course`` trade statistics for time; the report
says which budget ran.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from gcmpc.diablo.task import DEFAULT_TERMINAL_ALPHA, TERMINAL_ALPHAS


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "reproduce",
        help="run E1-E5 and write one report beside the paper's numbers",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--quick", action="store_true", help="1 trial, short episodes")
    p.add_argument("--out", type=Path, default=None, help="output folder")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument(
        "--retrain",
        action="store_true",
        help="train the E1/E2 values (gcmpc.train) instead of using the shipped ones",
    )
    p.add_argument(
        "--retime",
        action="store_true",
        help="run the timing pass (the compute columns) again even where this "
        "machine's is cached",
    )
    p.add_argument(
        "--only",
        default=None,
        metavar="E,..",
        help="run only these sections, e.g. e3,e4 (default: e1-e5)",
    )
    p.add_argument(
        "--trials", type=int, default=None, help="trials per method (E3, E4, E5)"
    )
    p.add_argument(
        "--e5-trials",
        type=int,
        default=None,
        metavar="N",
        help="trials per push condition in E5 (default 3, or --trials)",
    )
    p.add_argument(
        "--short-course",
        action="store_true",
        help="E4/E5 on the 6.5 m ramp course (the same ramps, shorter flats) "
        "instead of 14 m",
    )
    p.add_argument(
        "--grid-points",
        type=int,
        default=None,
        metavar="N",
        help="E1/E2: N grid points spread evenly over each grid (default: all)",
    )
    p.add_argument(
        "--grid-episode-s",
        type=float,
        default=None,
        metavar="S",
        help="E1/E2 episode length (default 10 s)",
    )
    p.add_argument(
        "--lemniscate-s",
        type=float,
        default=None,
        metavar="S",
        help="E3 run length (default one period, 40 s)",
    )
    p.add_argument("--value-flat", type=Path, default=None, help="flat value (.npz)")
    p.add_argument(
        "--value-slope-dr", type=Path, default=None, help="slope value trained with DR"
    )
    p.add_argument(
        "--value-slope-nodr",
        type=Path,
        default=None,
        help="slope value trained without DR",
    )
    p.add_argument("--seed", type=int, default=0, help="experiment seed (0)")
    p.add_argument(
        "--workers", type=int, default=None, help="local processes (default: all)"
    )
    p.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run the episodes on Ray: 'local' or a cluster address",
    )
    p.add_argument(
        "--terminal-alpha",
        choices=TERMINAL_ALPHAS,
        default=None,
        help="slope values: ask V about the planned goal slope (goal, the paper's) "
        f"or the slope under each rollout's final position (state; default "
        f"{DEFAULT_TERMINAL_ALPHA})",
    )
    p.add_argument(
        "--slope-temperature",
        type=float,
        default=None,
        metavar="T",
        help="slope values: MPPI's softmax temperature (default: the value's own: "
        "its run setting, else its training controller's; docs/slope_values.md)",
    )
    p.add_argument(
        "--e3-model-dt",
        type=float,
        default=None,
        metavar="S",
        help="E3's MPC internal step in seconds (default 0.005, the paper's; the "
        "shipped values were trained at 0.01; docs/slope_values.md)",
    )
    p.add_argument(
        "--mpc-warmstart",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="every episode's MPC surrogate starts each step's solve from the last "
        "step's accelerations, MuJoCo's warm start, as the report's tables ran "
        "before package 0.2.0 (default: controller.mpc_warmstart, a cold start)",
    )
    p.add_argument(
        "--compare",
        type=Path,
        default=None,
        metavar="REPORT",
        help="an earlier run's report.json (or its folder): put its headline "
        "numbers beside this run's, section by section",
    )
    p.set_defaults(func=run)


def parse_sections(spec: str | None) -> tuple[str, ...]:
    from gcmpc.experiments.reproduce import SECTIONS

    if not spec:
        return SECTIONS
    names = tuple(s.strip().lower() for s in spec.split(",") if s.strip())
    bad = [s for s in names if s not in SECTIONS]
    if bad or not names:
        raise ValueError(
            f"--only takes sections from {', '.join(SECTIONS)}, got {spec!r}"
        )
    return tuple(s for s in SECTIONS if s in names)


def run(args: argparse.Namespace) -> int:
    from gcmpc.commands.progress import EpisodeProgress
    from gcmpc.executor import make_executor
    from gcmpc.experiments.reproduce import FULL, QUICK, reproduce
    from gcmpc.rundir import sigterm_interrupts

    budget = QUICK if args.quick else FULL
    if args.trials is not None:
        if args.trials < 1:
            raise ValueError(f"--trials must be >= 1, got {args.trials}")
        budget = replace(budget, trials=args.trials, e5_trials=args.trials)
    for flag, field in (
        ("e5_trials", "e5_trials"),
        ("grid_points", "grid_points"),
        ("grid_episode_s", "grid_episode_s"),
        ("lemniscate_s", "lemniscate_s"),
    ):
        v = getattr(args, flag)
        if v is not None:
            budget = replace(budget, **{field: v})
    if args.short_course:
        budget = replace(budget, short_course=True)
    sections = parse_sections(args.only)
    out = args.out or Path("runs") / f"reproduce-{time.strftime('%Y%m%d-%H%M%S')}"
    values = {
        "flat": args.value_flat,
        "slope_dr": args.value_slope_dr,
        "slope_nodr": args.value_slope_nodr,
    }
    # a bar on a terminal; under nohup or a batch queue, a line a minute
    bar = EpisodeProgress("reproduce", min_interval_s=60.0)

    # `kill` (SIGTERM) stops like Ctrl-C: every finished episode is kept
    with sigterm_interrupts(), make_executor(ray=args.ray, workers=args.workers) as ex:
        try:
            report = reproduce(
                out,
                budget=budget,
                quick=args.quick,
                sections=sections,
                values=values,
                retrain=args.retrain,
                seed=args.seed,
                executor=ex,
                progress=bar,
                terminal_alpha=args.terminal_alpha,
                slope_temperature=args.slope_temperature,
                e3_model_dt=args.e3_model_dt,
                mpc_warmstart=args.mpc_warmstart,
                compare=args.compare,
                retime=args.retime,
            )
        except KeyboardInterrupt:
            bar.close()
            from gcmpc.experiments.reproduce import EPISODES_DIR

            kept = len(list((Path(out) / EPISODES_DIR).glob("*.json")))
            print(
                f"gcmpc reproduce: interrupted; {kept} finished episode(s) are kept in "
                f"{Path(out) / EPISODES_DIR}: run the same command again to go on",
                file=sys.stderr,
            )
            return 130
        finally:
            bar.close()
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    for name, doc in report["sections"].items():
        state = "not run" if not doc["episodes"] else f"{doc['episodes']} episodes"
        if doc["missing"] and doc["episodes"]:
            state += f", missing: {', '.join(doc['missing'])}"
        print(f"{name}: {state}")
    print(f"report: {report['files']['report']} ({report['wall_s'] / 60:.1f} min)")
    return 0
