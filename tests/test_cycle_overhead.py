"""``benchmarks/cycle_overhead.py --parts``: every piece of the cycle it names is
called and timed in a real run, and the wrappers come off afterwards."""

from conftest import load_benchmark

bench = load_benchmark("cycle_overhead")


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


def test_realtime_splits_the_late_cycles_from_those_on_time():
    # every cycle made late on purpose (11 ms of sleep in the prediction, which a
    # time budget does not count as rollouts), then a run with no sleep
    import time

    import gcmpc.value_mpc as value_mpc

    predict = value_mpc.ValueMPC.predict

    def slow(self, *args, **kwargs):
        time.sleep(0.011)
        return predict(self, *args, **kwargs)

    value_mpc.ValueMPC.predict = slow
    try:
        row = bench.one_task("flat", 0.1, 0, ["--samples", "4"], realtime=True)
    finally:
        value_mpc.ValueMPC.predict = predict
    split = row["late_split"]
    assert sum(g["cycles"] for g in split.values()) == row["cycles"]
    late = split["late"]
    # the first cycle predicts nothing (no plan yet): every other one is late,
    # by the sleep outside MPPI; on a busy machine the first can be late too,
    # without the sleep, so the late cycles' mean holds the sleep in all but one
    n = late["cycles"]
    assert n >= row["cycles"] - 1
    assert late["outside_ms"] >= 11.0 * (n - 1) / n > late["rollout_ms"]
    assert late["cycle_ms"] >= late["outside_ms"] + late["rollout_ms"]
    assert 1 <= late["rollouts"] <= 4
    # the delay-ms form splits nothing
    assert bench.one_task("flat", 0.05, 0, ["--samples", "4"])["late_split"] == {}
