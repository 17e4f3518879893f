"""More E3 runs of one task, at several MPPI temperatures: the runs ``gcmpc
reproduce`` makes (same seeds for the same indices, lock-step, 40 s of the figure
eight at E3's 5 ms internal step), beyond its 10.

One JSON line per run to ``--out`` (appended as each finishes, so an interrupted
run keeps what it did) and a summary per temperature at the end.

    python benchmarks/e3_trials.py --task slope --temperatures 20 --first 10 \
        --last 19 --out runs/e3-slope.jsonl [--workers 2]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gcmpc.diablo.scenarios import SPIN_YAW_RATE
from gcmpc.diablo.values import shipped_value
from gcmpc.experiments import e3

sys.path.insert(0, str(Path(__file__).resolve().parent))
from e5_trials import add_model_dt, check, run_logged, variants  # noqa: E402

SHIPPED = {"flat": "flat", "slope": "slope_dr"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", choices=sorted(SHIPPED), default="slope")
    ap.add_argument("--temperatures", default="20")
    ap.add_argument("--first", type=int, default=10, help="first run index")
    ap.add_argument("--last", type=int, default=19, help="last run index")
    ap.add_argument(
        "--value", default=None, help="a checkpoint (default: the shipped one)"
    )
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    add_model_dt(ap, e3.MODEL_DT)
    args = ap.parse_args(argv)
    temps = [float(t) for t in args.temperatures.split(",") if t]
    check(temps, args)
    values = {args.task: args.value or str(shipped_value(SHIPPED[args.task]))}
    trials, _ = e3.plan(values, runs=args.last + 1)
    trials = [t for t in trials if t.method == args.task and t.index >= args.first]
    jobs = variants(trials, temps, args.model_dt)
    rows = run_logged(
        jobs,
        args.out,
        args.workers,
        lambda job, result: {
            "task": args.task,
            "value": job.value_path,
            "temperature": job.controller.temperature,
            "model_dt": job.controller.model_dt,
            "index": job.index,
            **{k: result["metrics"][k] for k in ("fell", "rms_error_m", "max_error_m")},
            "max_abs_yaw_rate": result["metrics"].get("max_abs_yaw_rate"),
        },
    )
    for temp in temps:
        mine = [r for r in rows if r["temperature"] == temp]
        spins = sum((r["max_abs_yaw_rate"] or 0.0) > SPIN_YAW_RATE for r in mine)
        rms = sorted(r["rms_error_m"] for r in mine)
        print(
            f"E3 {args.task} at temperature {temp:g}, runs {args.first}-{args.last}: "
            f"falls {sum(r['fell'] for r in mine)}, spins {spins}, median RMS "
            f"{rms[len(rms) // 2]:.3f} m"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
