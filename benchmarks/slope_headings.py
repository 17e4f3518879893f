"""One value for every slope: straight drives on flat ground and 15 deg climbs and
descents along several headings, with a slope value and, on flat ground, the flat
value for comparison.

Every case drives straight at 0.6 m/s from rest (the reference reaches its speed in
1 s) for 9 s, on a plane rising along the driving direction (climb), falling along
it (descent) or flat, along +x, +y and the diagonal. The controller is the one the
value was trained with (:func:`gcmpc.diablo.values.trained_controller`), as
``gcmpc track`` runs it; the upper layer gives the slope along the heading as the
goal's alpha. Each case runs ``--seeds`` seeds, in lock-step, so the numbers do not
depend on the machine's load.

Reports per case: falls, the largest |yaw rate| (rad/s; a spin is beyond
``SPIN_YAW_RATE``), the RMS tracking error and the cumulative cost, and checks issue
12's goals: no fall and max |yaw rate| <= 3 rad/s everywhere, and on flat ground a
cost within 20 % of the flat value's, with a 90 % bootstrap interval over the runs
(the runs of one heading spread by a factor of 2-4 over the seeds, so a few seeds
do not resolve 20 %; ``docs/slope_values.md``).

    python benchmarks/slope_headings.py [--value slope_dr|slope_nodr|PATH[,PATH..]]
        [--seeds 3] [--workers 2] [--grounds flat,climb,descent]
        [--ensemble-kappa 1] [--terminal-alpha goal] [--set FIELD=VALUE]...
        [--reference OLD.json] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from gcmpc.config import from_dict, parse_settings
from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.scenarios import (
    SPIN_YAW_RATE,
    max_abs_yaw_rate,
    planar_tracking,
)
from gcmpc.diablo.values import load_value, shipped_value, value_label, value_paths
from gcmpc.executor import LocalExecutor

HEADINGS_DEG = (0.0, 90.0, 45.0)
GROUNDS = {"flat": 0.0, "climb": 15.0, "descent": -15.0}
SPEED = 0.6
DURATION_S = 9.0
MAX_YAW_RATE = 3.0  # issue 12's goal (rad/s)
FLAT_COST_MARGIN = 0.20
FLAT = "flat.npz"  # the flat value's label in the rows: the cost to match
BOOTSTRAP_DRAWS = 2000  # resamples of the flat runs for the ratios' interval
INTERVAL_LEVEL = 0.90


def run_case(job: tuple) -> dict:
    """One episode: (value spec, ground, heading in degrees, seed[, controller
    overrides]); a spec of comma-separated paths is an ensemble."""
    path, ground, heading, seed, *rest = job
    ep = drive(path, ground, heading, seed, dict(rest[0]) if rest else {})
    m = ep.metrics
    return {
        "value": value_label(path),
        "ground": ground,
        "heading_deg": heading,
        "seed": seed,
        "fell": m.fell,
        "max_abs_yaw_rate": max_abs_yaw_rate(ep),
        "rms_error_m": m.rms_error_m,
        "cumulative_cost": m.cumulative_cost,
    }


def drive(
    path: str,
    ground: str,
    heading: float,
    seed: int,
    overrides: dict | None = None,
    duration_s: float = DURATION_S,
    start_offset_m: float = 0.0,
):
    """One straight drive of the benchmark (the ``gcmpc.loop.Episode``): the value
    spec ``path`` on ``ground`` along ``heading`` degrees, MPPI seed ``seed``,
    controller fields ``overrides`` on top of the value's own; the robot starts
    ``start_offset_m`` to the left of the reference's start (0: on it)."""
    from gcmpc.diablo.planner import GoalPlanner, StraightLine
    from gcmpc.diablo.terrain import Flat, Slope
    from gcmpc.loop import SimConfig, run_episode
    from gcmpc.value_mpc import ValueMPC

    trained = load_value(path)
    alpha = GROUNDS[ground]
    terrain = Slope(alpha, heading_deg=heading) if alpha else Flat()
    psi = math.radians(heading)
    ref = StraightLine(v=SPEED, psi0=psi, length_s=duration_s, start_s=1.0)
    lo_hi = trained.meta["goal_ranges"]
    planner = GoalPlanner(
        ref,
        slope_fn=terrain.slope_ahead if trained.goal_dim == 3 else None,
        goal_dim=trained.goal_dim,
        v_range=tuple(lo_hi[0]),
        w_range=tuple(lo_hi[1]),
    )
    base = replace(trained.controller, seed=seed, nthread=1)
    ccfg = from_dict(type(base), overrides or {}, where="controller", base=base)
    task = ccfg.task(trained.kind)
    plant = task.make_plant(terrain, plant_dt=0.001)
    with ValueMPC(
        task, ccfg, scene=terrain, value=trained.value, support=trained.support
    ) as mpc:
        return run_episode(
            plant,
            mpc,
            planner,
            task=task,
            sim=SimConfig(duration_s=duration_s),
            tracking=planar_tracking(ref),
            start=(*_left_of_origin(start_offset_m, psi), psi),
        )


def _left_of_origin(d: float, psi: float) -> tuple[float, float]:
    """The point ``d`` m to the left of the origin facing ``psi`` (the origin
    itself, signed zeros and all, for d = 0)."""
    if d == 0.0:
        return 0.0, 0.0
    return -d * math.sin(psi), d * math.cos(psi)


def _resolve(spec: str) -> str:
    """Shipped names and paths, comma-separated for an ensemble, as paths."""
    out = []
    for part in value_paths(spec):
        p = shipped_value(str(part))
        if p is None and not part.is_file():
            raise SystemExit(f"--value {part}: neither a shipped value nor a file")
        out.append(str(p or part))
    return ",".join(out)


def reference_rows(doc: dict, want: list[tuple[float, int]]) -> list[dict] | None:
    """The flat value's flat-ground rows ``(heading, seed)`` of an earlier ``--json``
    output, or None if any is missing."""
    have = {
        (r["heading_deg"], r["seed"]): r
        for r in doc.get("rows", [])
        if r.get("value") == FLAT and r.get("ground") == "flat"
    }
    if any(k not in have for k in want):
        return None
    return [have[k] for k in want]


def summarise(rows: list[dict], value: str, grounds=tuple(GROUNDS)) -> dict:
    cases = []
    for ground in grounds:
        for heading in HEADINGS_DEG:
            for name in {r["value"] for r in rows}:
                rs = [
                    r
                    for r in rows
                    if r["ground"] == ground
                    and r["heading_deg"] == heading
                    and r["value"] == name
                ]
                if not rs:
                    continue
                cases.append(
                    {
                        "value": name,
                        "ground": ground,
                        "heading_deg": heading,
                        "runs": len(rs),
                        "falls": int(sum(r["fell"] for r in rs)),
                        "spins": int(
                            sum(r["max_abs_yaw_rate"] > SPIN_YAW_RATE for r in rs)
                        ),
                        "max_abs_yaw_rate": max(r["max_abs_yaw_rate"] for r in rs),
                        "rms_error_m": float(np.mean([r["rms_error_m"] for r in rs])),
                        "cost": float(np.mean([r["cumulative_cost"] for r in rs])),
                    }
                )
    own = [c for c in cases if c["value"] == value]
    flat_ref = {c["heading_deg"]: c["cost"] for c in cases if c["value"] == FLAT}
    checks = {
        "no_fall": all(c["falls"] == 0 for c in own),
        "max_yaw_rate_le_3": all(c["max_abs_yaw_rate"] <= MAX_YAW_RATE for c in own),
    }
    doc: dict = {"value": value, "cases": cases, "checks": checks}
    own_flat = [c for c in own if c["ground"] == "flat"]
    if flat_ref and own_flat and value != FLAT:
        ratios = {
            c["heading_deg"]: c["cost"] / flat_ref[c["heading_deg"]] for c in own_flat
        }
        checks["flat_cost_within_20pct"] = all(
            r <= 1 + FLAT_COST_MARGIN for r in ratios.values()
        )
        # each heading's mean cost over the flat value's, and all runs pooled
        doc["flat_cost_ratio"] = {
            **{f"{h:g}": r for h, r in ratios.items()},
            "pooled": sum(c["cost"] for c in own_flat)
            / sum(flat_ref[c["heading_deg"]] for c in own_flat),
        }
        doc["flat_cost_ratio_interval"] = ratio_interval(
            rows, value, [c["heading_deg"] for c in own_flat]
        )
    return doc


def ratio_interval(
    rows: list[dict],
    value: str,
    headings: list[float],
    *,
    draws: int = BOOTSTRAP_DRAWS,
    level: float = INTERVAL_LEVEL,
) -> dict[str, list[float]]:
    """A bootstrap interval of the flat-cost ratios (per heading and pooled, as in
    ``flat_cost_ratio``): each value's flat runs at each heading resampled with
    replacement, ``draws`` times, from a fixed seed; the central ``level`` of the
    ratios. With a few runs a heading whose costs spread by a factor of 2-4, it
    says whether a ratio's distance from the 20 % line is more than the draw."""
    rng = np.random.default_rng(0)
    tail = (1.0 - level) / 2.0
    means: dict[str, list[np.ndarray]] = {value: [], FLAT: []}
    for h in headings:
        for name, acc in means.items():
            costs = np.array(
                [
                    r["cumulative_cost"]
                    for r in rows
                    if r["value"] == name
                    and r["ground"] == "flat"
                    and r["heading_deg"] == h
                ]
            )
            picks = rng.integers(0, len(costs), size=(draws, len(costs)))
            acc.append(costs[picks].mean(axis=1))
    own, ref = np.array(means[value]), np.array(means[FLAT])  # (headings, draws)
    ratios = {f"{h:g}": own[i] / ref[i] for i, h in enumerate(headings)}
    ratios["pooled"] = own.sum(axis=0) / ref.sum(axis=0)
    return {
        k: [float(np.quantile(r, tail)), float(np.quantile(r, 1.0 - tail))]
        for k, r in ratios.items()
    }


def controller_settings(items: list[str]) -> dict:
    """``FIELD=VALUE`` strings (VALUE in TOML, FIELD dotted for a nested table) as
    one table of controller fields, checked against ``ControllerConfig``."""
    out = parse_settings(items)
    from_dict(ControllerConfig, out, where="controller")  # names, types, ranges
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--value", default="slope_dr", help="shipped name or a path")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument(
        "--support-z",
        type=float,
        default=0.0,
        help="controller.support_z of the value under test (0: off)",
    )
    p.add_argument(
        "--ensemble-kappa",
        type=float,
        default=1.0,
        help="with an ensemble (--value a.npz,b.npz): mean + KAPPA x std",
    )
    p.add_argument(
        "--terminal-alpha",
        choices=("goal", "state"),
        default=None,
        help="controller.terminal_alpha of the value under test (default: the "
        "run's default, gcmpc.diablo.task.DEFAULT_TERMINAL_ALPHA)",
    )
    p.add_argument(
        "--grounds",
        default=",".join(GROUNDS),
        help=f"comma-separated subset of {','.join(GROUNDS)} (default: all)",
    )
    p.add_argument(
        "--reference",
        type=argparse.FileType("r"),
        default=None,
        metavar="OLD.json",
        help="take the flat value's flat-ground rows from an earlier --json output "
        "of this benchmark (same seeds) instead of running them again",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a controller field of the value under test, the value in TOML "
        "(temperature=30, sigma=[...], cost.w_v=2); repeatable",
    )
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        settings = controller_settings(args.set)
    except ValueError as e:
        p.error(f"--set: {e}")
    grounds = tuple(g.strip() for g in args.grounds.split(",") if g.strip())
    bad = [g for g in grounds if g not in GROUNDS]
    if bad or not grounds:
        p.error(f"--grounds: {bad or 'none given'}; choose from {', '.join(GROUNDS)}")
    value = _resolve(args.value)
    flat = str(shipped_value("flat"))
    overrides = {
        "support_z": args.support_z,
        "ensemble_kappa": args.ensemble_kappa,
        **settings,
    }
    if args.terminal_alpha:
        overrides["terminal_alpha"] = args.terminal_alpha
    jobs = [
        (value, g, h, s, overrides)
        for g in grounds
        for h in HEADINGS_DEG
        for s in range(args.seeds)
    ]
    # the value under test's label: its settings named, so that the flat value
    # under other settings is told apart from the flat value itself
    label = value_label(value) + (f" [{', '.join(args.set)}]" if args.set else "")
    same_as_flat = label == FLAT and Path(value).resolve() == Path(flat).resolve()
    n_own = len(jobs)
    reference: list[dict] = []
    if not same_as_flat and "flat" in grounds:
        # the flat value on flat ground: the cost to match
        want = [(h, s) for h in HEADINGS_DEG for s in range(args.seeds)]
        if args.reference is not None:
            reference = reference_rows(json.load(args.reference), want)
            if reference is None:
                p.error(
                    f"--reference {args.reference.name}: it lacks some of the flat "
                    f"value's flat-ground rows (headings {HEADINGS_DEG}, seeds "
                    f"0..{args.seeds - 1}); run without --reference"
                )
        else:
            jobs += [(flat, "flat", h, s) for h, s in want]
    with LocalExecutor(args.workers) as ex:
        rows = ex.map(run_case, jobs)
    for r in rows[:n_own]:
        r["value"] = label
    rows += reference
    doc = summarise(rows, label, grounds)
    if args.json:
        print(json.dumps({**doc, "rows": rows}, indent=2))
        return 0
    print(
        f"{'value':16s} {'ground':8s} {'heading':>7s} {'falls':>5s} {'spins':>5s} "
        f"{'max|w|':>7s} {'RMS m':>7s} {'cost':>8s}"
    )
    for c in doc["cases"]:
        print(
            f"{c['value']:16s} {c['ground']:8s} {c['heading_deg']:7.0f} "
            f"{c['falls']:>3d}/{c['runs']} {c['spins']:>3d}/{c['runs']} "
            f"{c['max_abs_yaw_rate']:7.2f} {c['rms_error_m']:7.3f} {c['cost']:8.0f}"
        )
    if "flat_cost_ratio" in doc:
        band = doc["flat_cost_ratio_interval"]
        ratio = ", ".join(
            f"{k} {v:.2f} ({band[k][0]:.2f}-{band[k][1]:.2f})"
            for k, v in doc["flat_cost_ratio"].items()
        )
        print(
            f"flat cost / flat value's ({INTERVAL_LEVEL:.0%} bootstrap interval "
            f"over the runs): {ratio}"
        )
    for k, ok in doc["checks"].items():
        print(f"{k}: {'pass' if ok else 'FAIL'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
