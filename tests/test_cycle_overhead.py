"""``benchmarks/cycle_overhead.py --parts``: every piece of the cycle it names is
called and timed in a real run, and the wrappers come off afterwards."""

import importlib.util
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
spec = importlib.util.spec_from_file_location(
    "cycle_overhead", BENCH / "cycle_overhead.py"
)
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)


def test_parts_times_each_piece_of_a_slope_run_and_unwraps():
    before = {n: getattr(o, a) for n, (o, a) in bench._part_targets().items()}
    row = bench.one_task("slope", 0.1, 0, ["--samples", "4"], parts=True)
    assert row["cycles"] == 10
    parts = row["parts_ms"]
    # the slope run has them all: a scene refresh on the field, a prediction of
    # each plan's start from the second cycle on
    assert set(parts) == set(before)
    assert all(v > 0 for v in parts.values())
    # pieces inside others take no longer than what holds them
    assert parts["observation"] <= parts["terminal"]
    assert parts["value_forward"] <= parts["terminal"]
    after = {n: getattr(o, a) for n, (o, a) in bench._part_targets().items()}
    assert after == before
    # without --parts nothing is wrapped or timed apart
    assert bench.one_task("flat", 0.05, 0, ["--samples", "4"])["parts_ms"] == {}
