"""`gcmpc bench mppi` and `gcmpc models` run and report their fields (timings are
never asserted: they are measurements, not tests)."""

import json

import numpy as np
import pytest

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
    tail = r["fixed_work_p99_ms"] / r["fixed_work_p50_ms"]
    assert r["fixed_work_p99_over_p50"] == pytest.approx(tail)
    assert r["speed_adjusted_p99_over_p50"] >= 1.0  # a p99 is never under its p50
    assert r["fixed_work_adjusted_p99_over_p50"] >= 1.0
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "fixed_work_p99_ms" in out and "the same work repeated" in out
    assert "at the machine's median speed" in out and "the machine's jitter" in out
    # without the flag the fields say it did not run
    from gcmpc.commands.bench import SETTINGS, bench_mppi

    r = bench_mppi(SETTINGS["SH-5ms"], cycles=1, warmup=0, nthread=1, progress=False)
    assert (r["fixed_work_p50_ms"], r["fixed_work_same"]) == (None, None)
    assert r["fixed_work_p99_over_p50"] is None
    assert r["speed_adjusted_p99_over_p50"] is None
    assert r["fixed_work_adjusted_p99_over_p50"] is None


def test_the_tail_at_the_machines_median_speed_leaves_out_what_the_machine_did():
    from gcmpc.commands.bench import _speed_adjusted

    rng = np.random.default_rng(0)
    speed = rng.lognormal(0.0, 0.2, 500)  # the machine's speed, cycle by cycle
    work = rng.lognormal(0.0, 0.05, 500)  # the cycles' own work
    step, fixed = 10.0 * work * speed, 13.0 * speed
    got = _speed_adjusted(step, fixed)
    raw = np.percentile(step, 99) / np.median(step)
    own = np.percentile(work, 99) / np.median(work)
    # what is left is the work's own spread, not the machine's
    assert abs(got["speed_adjusted_p99_over_p50"] - own) < 1e-9 < raw - own
    assert got["fixed_work_corr"] > 0.9
    # a machine of constant speed changes nothing
    same = _speed_adjusted(step, np.full(500, 13.0))
    assert abs(same["speed_adjusted_p99_over_p50"] - raw) < 1e-12
    assert same["fixed_work_corr"] is None  # no correlation with a constant
    assert _speed_adjusted(step, None) == {
        "speed_adjusted_p99_over_p50": None,
        "fixed_work_corr": None,
        "fixed_work_adjusted_p99_over_p50": None,
    }


def test_the_same_work_run_again_measures_the_machines_jitter_alone():
    from gcmpc.commands.bench import _speed_adjusted

    rng = np.random.default_rng(1)
    speed = rng.lognormal(0.0, 0.2, 2000)  # the machine's stretches of speed
    jitter = rng.lognormal(0.0, 0.08, (3, 2000))  # its jitter, call by call
    work = rng.lognormal(0.0, 0.05, 2000)  # the cycles' own work
    step = 10.0 * work * speed * jitter[0]
    fixed, again = 13.0 * speed * jitter[1], 13.0 * speed * jitter[2]
    got = _speed_adjusted(step, fixed, again)
    # the unchanging batch so adjusted keeps the jitter of two calls, not the speed
    ratio = jitter[2] / jitter[1]
    floor = np.percentile(ratio, 99) / np.median(ratio)
    assert abs(got["fixed_work_adjusted_p99_over_p50"] - floor) < 1e-9
    # the cycles carry their own work on top of that floor
    assert got["speed_adjusted_p99_over_p50"] > got["fixed_work_adjusted_p99_over_p50"]
    # run again unchanged, nothing is left: its second run over its first is 1
    same = _speed_adjusted(step, fixed, fixed)["fixed_work_adjusted_p99_over_p50"]
    assert abs(same - 1.0) < 1e-12
    # without the second run the floor is not reported
    assert _speed_adjusted(step, fixed)["fixed_work_adjusted_p99_over_p50"] is None


def test_targets_are_checked_per_figure_and_the_field_against_flat_ground():
    from gcmpc.commands.bench import TARGETS, check_targets, relate_to_flat

    flat = {"setting": "SH-5ms", "terrain": "flat", "p50_ms": 10.0, "p99_ms": 12.0}
    flat |= {"p99_over_p50": 1.2, "overhead_ratio": 1.05}
    field = {"setting": "SH-5ms-field", "terrain": "field", "p50_ms": 13.0}
    relate_to_flat([field])  # without flat ground in the run: nothing to divide by
    assert field["p50_over_flat"] is None
    assert "SH-5ms-field" not in check_targets([field])
    results = [flat, field]
    relate_to_flat(results)
    assert field["p50_over_flat"] == 1.3 and flat["p50_over_flat"] is None
    checks = check_targets(results)
    bound = TARGETS["SH-5ms-field"]["p50_over_flat"]
    assert checks["SH-5ms-field"]["p50_over_flat"] == {
        "value": 1.3,
        "target": bound,
        "met": 1.3 <= bound,
    }
    assert checks["SH-5ms-field"]["met"] is (1.3 <= bound)
    sh = checks["SH-5ms"]
    assert set(sh) == {*TARGETS["SH-5ms"], "met"}
    assert sh["met"] is all(sh[k]["met"] for k in TARGETS["SH-5ms"])
    assert sh["p50_ms"]["met"] is (10.0 <= TARGETS["SH-5ms"]["p50_ms"])
    assert "machine" not in sh["p99_over_p50"]  # no --fixed-work: not measured


def test_the_tail_target_says_whether_the_machine_alone_misses_it():
    from gcmpc.commands.bench import TARGETS, _machine_text, check_targets

    bound = TARGETS["SH-5ms"]["p99_over_p50"]
    base = {"setting": "SH-5ms", "terrain": "flat", "p50_ms": 10.0, "p99_ms": 15.0}
    base |= {"p99_over_p50": 1.5, "overhead_ratio": 1.05}
    rows = {}
    for same in (bound - 0.1, bound + 0.1):
        r = base | {"fixed_work_p99_over_p50": same}
        rows[same] = row = check_targets([r])["SH-5ms"]["p99_over_p50"]
        assert row["machine"] == same and row["met"] is False
        assert row["machine_within"] is (same <= bound)
    key = "p99_over_p50"
    assert "the machine allows it" in _machine_text(key, rows[bound - 0.1])
    assert "jitter alone is over it" in _machine_text(key, rows[bound + 0.1])
    # a run without the bare physics' median has no machine figure for the median
    assert "machine" not in check_targets([r])["SH-5ms"]["p50_ms"]
    assert _machine_text("p50_ms", check_targets([r])["SH-5ms"]["p50_ms"]) == ""
    # the overhead's target has none
    assert "machine" not in check_targets([r])["SH-5ms"]["overhead_ratio"]


def test_the_median_target_says_whether_the_per_step_work_alone_misses_it():
    from gcmpc.commands.bench import TARGETS, _machine_text, check_targets

    bound = TARGETS["SH-5ms"]["p50_ms"]
    base = {"setting": "SH-5ms", "terrain": "flat", "p50_ms": bound + 0.2}
    base |= {"p99_ms": 12.0, "p99_over_p50": 1.4, "overhead_ratio": 1.07}
    for physics, within in ((bound - 0.4, True), (bound + 0.1, False)):
        row = check_targets([base | {"physics_ms": physics}])["SH-5ms"]["p50_ms"]
        assert row["met"] is False and row["machine"] == physics
        assert row["machine_within"] is within
        text = _machine_text("p50_ms", row)
        assert f"the bare physics alone {physics:.2f} ms" in text
        assert ("the per-step work allows it" in text) is within
        assert ("the per-step work alone is over it" in text) is not within


def test_out_writes_the_report_every_cycle_and_the_figure(tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["bench", "mppi", "--settings", "SH-5ms,SH-5ms-field", "--cycles", "4"]
    argv += ["--warmup", "1", "--nthread", "1", "--no-progress", "--fixed-work"]
    assert main([*argv, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "wrote" in printed
    (line,) = [x for x in printed.splitlines() if x.startswith("SH-5ms targets:")]
    assert "p99_over_p50" in line and "(the same work repeated" in line
    doc = json.loads((out / "bench.json").read_text())
    tail = doc["targets"]["SH-5ms"]["p99_over_p50"]
    assert tail["machine"] == doc["results"][0]["fixed_work_p99_over_p50"]
    assert doc["complete"] is True and doc["args"]["cycles"] == 4
    assert [r["setting"] for r in doc["results"]] == ["SH-5ms", "SH-5ms-field"]
    field = doc["results"][1]
    assert field["p50_over_flat"] == field["p50_ms"] / doc["results"][0]["p50_ms"]
    cycles = np.load(out / "cycles.npz")
    for name, r in zip(("SH-5ms", "SH-5ms-field"), doc["results"], strict=True):
        step = cycles[f"{name}/step_ms"]
        assert step.shape == (4,) and cycles[f"{name}/fixed_work_ms"].shape == (4,)
        assert cycles[f"{name}/fixed_work_again_ms"].shape == (4,)
        assert np.percentile(step, 50) == r["p50_ms"]
        assert (cycles[f"{name}/samples"] == 30).all()
    assert (out / "cycle_times.png").stat().st_size > 0
    capsys.readouterr()
    (tmp_path / "file").write_text("")
    assert main([*argv, "--out", str(tmp_path / "file")]) == 2
    assert "is a file; give a folder" in capsys.readouterr().err


def test_out_keeps_the_settings_done_when_a_run_is_interrupted(
    tmp_path, monkeypatch, capsys
):
    import gcmpc.commands.bench as bench

    real = bench.bench_mppi
    calls = []

    def interrupted_second(setting, **kw):
        calls.append(setting.name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(setting, **kw)

    monkeypatch.setattr(bench, "bench_mppi", interrupted_second)
    out = tmp_path / "bench"
    argv = ["bench", "mppi", "--settings", "SH-5ms,SH-5ms-field", "--cycles", "2"]
    argv += ["--warmup", "0", "--nthread", "1", "--no-progress", "--out", str(out)]
    argv += ["--interleave", "0"]  # one setting after another
    assert main(argv) == 130  # the command line's exit status for an interrupt
    assert "kept the 1 finished setting(s): SH-5ms" in capsys.readouterr().err
    doc = json.loads((out / "bench.json").read_text())
    assert doc["complete"] is False
    assert [r["setting"] for r in doc["results"]] == ["SH-5ms"]
    assert list(np.load(out / "cycles.npz"))[0].startswith("SH-5ms/")
    assert not (out / "cycle_times.png").exists()  # drawn once the run is complete


def test_interleaved_settings_take_turns_and_run_what_they_run_alone(capsys):
    """``--interleave``: the settings take turns of N cycles, each with its own
    controller and copy throughout, so each runs the same cycles as alone (its
    ESS, tip-overs, rollouts; only the times differ)."""
    from gcmpc.commands.bench import SETTINGS, bench_interleaved, bench_mppi

    kw = dict(cycles=5, warmup=1, nthread=1, progress=False, per_cycle=True)
    names = ["SH-5ms", "SH-5ms-field"]
    alone = [bench_mppi(SETTINGS[n], **kw) for n in names]
    turns = bench_interleaved([SETTINGS[n] for n in names], block=2, **kw)
    for a, t in zip(alone, turns, strict=True):
        assert t["setting"] == a["setting"] and t["cycles"] == 5
        assert (t["mean_ess"], t["resets"]) == (a["mean_ess"], a["resets"])
        assert np.array_equal(t["per_cycle"]["samples"], a["per_cycle"]["samples"])
    argv = ["bench", "mppi", "--settings", ",".join(names), "--cycles", "3"]
    argv += ["--warmup", "0", "--nthread", "1", "--no-progress", "--json"]
    assert main([*argv, "--interleave", "2"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["args"]["interleave"] == 2 and doc["complete"] is True
    flat, field = doc["results"]
    assert field["p50_over_flat"] == field["p50_ms"] / flat["p50_ms"]
    assert main([*argv, "--interleave", "-1"]) == 2
    err = capsys.readouterr().err
    assert "--interleave -1: give the cycles each setting runs in its turn, or 0" in err


def test_out_keeps_the_cycles_run_so_far_when_settings_by_turns_are_interrupted(
    tmp_path, monkeypatch, capsys
):
    import gcmpc.commands.bench as bench

    real = bench._SettingRun.cycle
    calls = []

    def interrupted_sixth(self):
        calls.append(self.setting.name)
        if len(calls) == 6:  # turns of 2: flat 0-1, field 0-1, flat 2, field 2
            raise KeyboardInterrupt
        real(self)

    monkeypatch.setattr(bench._SettingRun, "cycle", interrupted_sixth)
    out = tmp_path / "bench"
    argv = ["bench", "mppi", "--settings", "SH-5ms,SH-5ms-field", "--cycles", "3"]
    argv += ["--warmup", "0", "--nthread", "1", "--no-progress", "--out", str(out)]
    assert main([*argv, "--interleave", "2", "--fixed-work"]) == 130
    assert calls == ["SH-5ms"] * 2 + ["SH-5ms-field"] * 2 + ["SH-5ms", "SH-5ms-field"]
    err = capsys.readouterr().err
    assert "kept the cycles run so far of SH-5ms, SH-5ms-field" in err
    doc = json.loads((out / "bench.json").read_text())
    assert doc["complete"] is False
    got = [(r["setting"], r["cycles"]) for r in doc["results"]]
    assert got == [("SH-5ms", 3), ("SH-5ms-field", 2)]
    cycles = np.load(out / "cycles.npz")
    assert cycles["SH-5ms/step_ms"].shape == (3,)
    assert cycles["SH-5ms-field/fixed_work_ms"].shape == (2,)
    assert np.isfinite(cycles["SH-5ms-field/fixed_work_ms"]).all()
    assert not (out / "cycle_times.png").exists()  # drawn once the run is complete
