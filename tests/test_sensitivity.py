"""The closed-loop sensitivity benchmark (``benchmarks/sensitivity.py``)."""

import sys

import numpy as np
from conftest import BENCHMARKS, load_benchmark

sys.path.insert(0, str(BENCHMARKS))  # it imports its sibling scripts
bench = load_benchmark("sensitivity")


def test_parting_per_second_and_first_time_over_the_line():
    t = np.arange(0.0, 3.0, 0.5)  # 0, 0.5, ..., 2.5
    a = np.zeros((6, 2))
    b = np.zeros((6, 2))
    b[1, 0] = 1e-6  # below the line
    b[3, 1] = -0.01  # 1.5 s: over it
    b[5, 0] = 0.2
    out = bench.parting(t, a, b)
    assert out["max_gap_per_s"] == [1e-6, 0.01, 0.2]
    assert out["parted_at_s"] == 1.5
    assert bench.parting(t, a, a)["parted_at_s"] is None


def test_a_quarter_turn_of_a_yaw_free_drive_differs_by_rounding_only():
    # the shipped slope value does not see the world yaw: on flat ground its 0 and
    # 90 deg drives are one problem up to the rounding of cos and sin
    row = bench.run_pair((bench._resolve("slope_dr"), 0, "turn", 0.3))
    assert row["parted_at_s"] is None
    assert max(row["max_gap_per_s"]) < 1e-6
    assert abs(row["costs"][0] - row["costs"][1]) < 1e-6 * row["costs"][0]


def test_the_shift_pair_starts_the_second_drive_to_the_left():
    assert bench.PAIRS["shift"][1] == (0.0, bench.SHIFT_M)
    # facing +y, "to the left" is -x
    ep = bench.drive(
        bench._resolve("flat"), "flat", 90.0, 0, duration_s=0.05, start_offset_m=0.1
    )
    x, y = np.asarray(ep.traces()["pose"])[0][:2]
    assert abs(x + 0.1) < 2e-3 and abs(y) < 2e-3
