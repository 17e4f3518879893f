"""``benchmarks/realtime_runs.py``'s pooled table: the per-seed comparisons and the
host's speed as the runs met it."""

from conftest import load_benchmark

bench = load_benchmark("realtime_runs")


def _row(variant, seed, rms, cost, late, speed=None, terms=None):
    r = {
        "task": "flat",
        "variant": variant,
        "seed": seed,
        "rms_error_m": rms,
        "cumulative_cost": cost,
        "deadline_misses": late,
        "cycles": 100,
        "fell": False,
        "max_abs_yaw_rate": 1.0,
        "mean_samples": 10.0,
    }
    if speed is not None:
        r["rollout_step_us"] = speed
    if terms is not None:
        r["cost_terms"] = dict(zip(("speed", "yaw_rate", "tip"), terms, strict=True))
    return r


def _cells(table, variant):
    line = next(x for x in table.splitlines() if x.startswith(f"| flat | {variant} "))
    return [c.strip() for c in line.strip("|").split("|")]


def test_pooled_compares_per_seed_and_gives_the_median_speed_per_step():
    rows = [
        _row("lock", 1, 0.02, 100.0, 100, terms=(40.0, 60.0, 0.0)),
        _row("lock", 2, 0.04, 100.0, 100, terms=(50.0, 50.0, 0.0)),
        _row("lock", 3, 0.03, 100.0, 100),
        _row("rt", 1, 0.01, 150.0, 0, speed=12.0, terms=(80.0, 70.0, 0.0)),
        _row("rt", 2, 0.05, 50.0, 2, speed=20.0, terms=(25.0, 25.0, 0.0)),
        _row("rt", 3, 0.015, 100.0, 1, speed=14.0, terms=(50.0, 50.0, 0.0)),
    ]
    table = bench.pooled(rows, baseline="lock")
    header = [c.strip() for c in table.splitlines()[0].strip("|").split("|")]
    rt = dict(zip(header, _cells(table, "rt"), strict=True))
    # ratios 0.5, 1.25, 0.5: median 0.5, lower in 2 of 3
    assert rt["RMS / lock's (median; lower in; sign test p)"].startswith(
        "0.500; 2 of 3"
    )
    assert rt["cost / its (median)"] == "1.000"
    # by term over the seeds where both runs split the cost (1 and 2; seed 3's
    # lock-step run predates the split): speed 2.0, 0.5; yaw rate 70/60, 0.5
    assert rt["its terms: speed, yaw rate / its"] == "1.25, 0.83"
    assert rt["late %: median (range)"] == "1.0 (0.0-2.0)"
    assert rt["runs > 1 % late"] == "1"
    assert rt["us a step"] == "14.0"
    # runs without the figure (older files) say so
    assert dict(zip(header, _cells(table, "lock"), strict=True))["us a step"] == "-"
