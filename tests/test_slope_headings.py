"""The heading benchmark's summary (``benchmarks/slope_headings.py``): the flat-cost
ratios against the flat value, per heading and pooled."""

import pytest
from conftest import load_benchmark

bench = load_benchmark("slope_headings")


def _row(value, heading, cost, seed=0, ground="flat", w=1.0):
    return {
        "value": value,
        "ground": ground,
        "heading_deg": heading,
        "seed": seed,
        "fell": False,
        "max_abs_yaw_rate": w,
        "rms_error_m": 0.05,
        "cumulative_cost": cost,
    }


def test_flat_cost_ratio_per_heading_and_pooled():
    rows = [
        _row("v.npz", 0.0, 300.0),
        _row("v.npz", 0.0, 500.0, seed=1),  # mean 400
        _row("v.npz", 90.0, 1100.0),
        _row("flat.npz", 0.0, 200.0),
        _row("flat.npz", 0.0, 200.0, seed=1),
        _row("flat.npz", 90.0, 1000.0),
        _row("v.npz", 0.0, 9.0, ground="climb", w=3.5),
    ]
    doc = bench.summarise(rows, "v.npz", ("flat", "climb"))
    ratio = doc["flat_cost_ratio"]
    assert ratio["0"] == pytest.approx(2.0) and ratio["90"] == pytest.approx(1.1)
    # the pooled ratio weighs each heading's mean cost alike: (400 + 1100) / 1200
    assert ratio["pooled"] == pytest.approx(1500.0 / 1200.0)
    assert doc["checks"] == {
        "no_fall": True,
        "max_yaw_rate_le_3": False,
        "flat_cost_within_20pct": False,
    }
    climbs = bench.summarise(rows, "v.npz", ("climb",))
    assert "flat_cost_ratio" not in climbs and len(climbs["cases"]) == 1


def test_flat_cost_ratio_interval_is_a_bootstrap_over_the_runs():
    flat = [_row("flat.npz", h, 100.0, seed=s) for h in (0.0, 90.0) for s in range(4)]
    steady = [_row("v.npz", h, 150.0, seed=s) for h in (0.0, 90.0) for s in range(4)]
    doc = bench.summarise(flat + steady, "v.npz", ("flat",))
    # every run alike: the interval is the point
    for key in ("0", "90", "pooled"):
        assert doc["flat_cost_ratio_interval"][key] == pytest.approx([1.5, 1.5])
    spread = [
        _row("v.npz", h, c, seed=s)
        for h in (0.0, 90.0)
        for s, c in enumerate((50.0, 100.0, 200.0, 250.0))
    ]
    doc = bench.summarise(flat + spread, "v.npz", ("flat",))
    lo, hi = doc["flat_cost_ratio_interval"]["0"]
    assert doc["flat_cost_ratio"]["0"] == pytest.approx(1.5)
    # the resampled means lie between the cheapest and dearest run, and a spread of
    # 5x over four runs leaves the 90 % interval wide on both sides of 1.5
    assert 0.5 <= lo < 1.2 and 1.8 < hi <= 2.5
    again = bench.summarise(flat + spread, "v.npz", ("flat",))
    assert again["flat_cost_ratio_interval"] == doc["flat_cost_ratio_interval"]


def test_unknown_ground_is_refused(capsys):
    with pytest.raises(SystemExit):
        bench.main(["--grounds", "flat,moon"])
    assert "moon" in capsys.readouterr().err


def test_reference_rows_come_from_an_earlier_output():
    rows = [_row("flat.npz", h, 100.0 + h, seed=s) for h in (0.0, 90.0) for s in (0, 1)]
    rows.append(_row("v.npz", 0.0, 5.0))
    want = [(0.0, 0), (0.0, 1), (90.0, 0), (90.0, 1)]
    got = bench.reference_rows({"rows": rows}, want)
    assert [(r["heading_deg"], r["seed"]) for r in got] == want
    assert all(r["value"] == "flat.npz" for r in got)
    assert bench.reference_rows({"rows": rows}, want + [(45.0, 0)]) is None


def test_set_gives_checked_controller_fields():
    assert bench.controller_settings(
        ["temperature=30", "cost.w_v = 2.5", "cost.w_w=4", "sigma=[1, 1, 1, 1, 1, 1]"]
    ) == {
        "temperature": 30,
        "cost": {"w_v": 2.5, "w_w": 4},
        "sigma": [1, 1, 1, 1, 1, 1],
    }
    for bad, says in [
        ("temprature=30", "unknown config key"),
        ("temperature=-1", "temperature"),
        ("temperature=hot", "not TOML"),
        ("temperature", "not FIELD=VALUE"),
    ]:
        with pytest.raises(ValueError, match=says):
            bench.controller_settings([bad])
