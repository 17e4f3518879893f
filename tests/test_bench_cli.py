"""`gcmpc bench mppi` and `gcmpc models` run and report their fields (timings are
never asserted: they are measurements, not tests)."""

import json

import numpy as np

from gcmpc.cli import main


def test_bench_mppi_reports_every_field(capsys):
    argv = ["bench", "mppi", "--settings", "SH-5ms", "--cycles", "5", "--warmup", "1"]
    assert main([*argv, "--nthread", "1", "--json", "--no-progress"]) == 0
    doc = json.loads(capsys.readouterr().out)
    (r,) = doc["results"]
    assert (r["setting"], r["num_samples"], r["horizon"], r["cycles"]) == (
        "SH-5ms",
        30,
        40,
        5,
    )
    # 30 rollouts of 40 knots x 2 physics steps (+ the terminal state's step)
    assert r["mj_steps_per_cycle"] == 30 * 81
    for key in ("p50_ms", "p99_ms", "max_ms", "physics_ms", "python_ms"):
        assert r[key] > 0, key
    assert r["p50_ms"] <= r["p99_ms"] <= r["max_ms"]
    assert 1.0 <= r["mean_ess"] <= 30.0
    assert r["resets"] >= 0
    assert r["tipping_cycles"] == 0 or r["resets"] > 0
    assert r["upright_p50_ms"] <= r["upright_p99_ms"]


def test_tipping_cycles_are_the_last_tenths_before_each_tip_over():
    from gcmpc.commands.bench import TIPPING_S, tipping_cycles

    n = round(TIPPING_S / 0.01)
    mask = tipping_cycles([5, 100], 200)
    # the fall that began before the run counts from cycle 0; cycle 100 ends one
    assert np.flatnonzero(mask).tolist() == [
        *range(6),
        *range(100 - n + 1, 101),
    ]
    assert not tipping_cycles([], 10).any()


def test_bench_mppi_field_settings_use_their_ground(capsys):
    argv = ["bench", "mppi", "--settings", "SH-5ms-field-wheels,SH-5ms-field-exact"]
    argv += ["--cycles", "3", "--warmup", "1", "--nthread", "1", "--json"]
    assert main([*argv, "--no-progress"]) == 0
    doc = json.loads(capsys.readouterr().out)
    got = [(r["setting"], r["terrain"], r["mpc_ground"]) for r in doc["results"]]
    assert got == [
        ("SH-5ms-field-wheels", "field", "wheels"),
        ("SH-5ms-field-exact", "field", "exact"),
    ]
    assert doc["results"][0]["resets"] == 0  # the MPC keeps its copy standing


def test_models_reports_both_models(capsys):
    assert main(["models", "--json", "--seconds", "0.05", "--nstep", "10"]) == 0
    doc = json.loads(capsys.readouterr().out)
    text = json.dumps(doc)
    assert "plant" in text and "surrogate" in text


def test_a_budget_no_cycle_meets_counts_every_cycle_over_it():
    from dataclasses import replace

    from gcmpc.commands.bench import SETTINGS, bench_mppi
    from gcmpc.loop import REALTIME_MISS_RATE, realtime_budget

    rt = SETTINGS["SH-5ms-rt"]
    # the setting is the real-time run's cycle: its budget and its learned margin
    assert rt.time_budget_ms == realtime_budget("next", 0.01) * 1e3
    assert rt.budget_miss_rate == REALTIME_MISS_RATE
    # a microsecond: every cycle runs only its first batch and ends past it
    tight = replace(rt, name="tight", time_budget_ms=1e-3)
    r = bench_mppi(tight, cycles=4, warmup=1, nthread=1, progress=False)
    assert r["over_budget_cycles"] == 4 == r["cut_cycles"]
    assert r["mean_samples"] == 10.0  # K / budget_batches
    assert r["budget_miss_rate"] == REALTIME_MISS_RATE
    free = bench_mppi(SETTINGS["SH-5ms"], cycles=2, warmup=0, nthread=1, progress=False)
    assert free["over_budget_cycles"] is None


def test_the_table_prints_settings_with_and_without_a_budget(capsys):
    argv = ["bench", "mppi", "--settings", "SH-5ms,SH-5ms-rt", "--cycles", "2"]
    assert main([*argv, "--warmup", "0", "--nthread", "1", "--no-progress"]) == 0
    lines = capsys.readouterr().out.splitlines()
    header = lines[1].split()
    assert "over_budget_cycles" in header and "cpu_steal_share" in header
    rows = {line.split()[0]: line.split() for line in lines[2:4]}
    assert set(rows) == {"SH-5ms", "SH-5ms-rt"}
    col = header.index("over_budget_cycles")
    assert rows["SH-5ms"][col] == "-"  # no budget
    assert 0 <= int(rows["SH-5ms-rt"][col]) <= 2


def test_fixed_work_times_one_unchanging_batch_beside_the_cycles(capsys):
    argv = ["bench", "mppi", "--settings", "SH-5ms-field", "--cycles", "3"]
    argv += ["--warmup", "1", "--nthread", "1", "--no-progress", "--fixed-work"]
    assert main([*argv, "--json"]) == 0
    (r,) = json.loads(capsys.readouterr().out)["results"]
    # the same rollouts every time: the batch's work does not change
    assert r["fixed_work_same"] is True
    assert 0 < r["fixed_work_p50_ms"] <= r["fixed_work_p99_ms"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "fixed_work_p99_ms" in out and "the same work repeated" in out
    # without the flag the fields say it did not run
    from gcmpc.commands.bench import SETTINGS, bench_mppi

    r = bench_mppi(SETTINGS["SH-5ms"], cycles=1, warmup=0, nthread=1, progress=False)
    assert (r["fixed_work_p50_ms"], r["fixed_work_same"]) == (None, None)
