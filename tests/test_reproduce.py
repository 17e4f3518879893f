"""`gcmpc reproduce`: a tiny run writes a report with every section; missing values
are reported with the command that makes them."""

import json
from dataclasses import replace

import pytest

from gcmpc.cli import main
from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.cost import CostConfig, max_stage_cost
from gcmpc.diablo.scenarios import PAPER_START_S, START_S
from gcmpc.executor import LocalExecutor
from gcmpc.experiments import reproduce as rp

#: one trial, one grid point, 0.1 s episodes everywhere
TINY = rp.Budget(
    trials=1,
    e5_trials=1,
    grid_points=1,
    grid_episode_s=0.1,
    lemniscate_s=0.1,
    short_course=True,
    ramp_s=0.1,
    e5_paper_only=True,
)


@pytest.fixture
def values(tmp_path, make_value):
    return {
        "flat": make_value(tmp_path / "flat.npz", "flat", 40),
        "slope_dr": make_value(tmp_path / "slope_dr.npz", "slope", 46),
        "slope_nodr": make_value(tmp_path / "slope_nodr.npz", "slope", 46),
    }


@pytest.mark.slow
def test_tiny_run_writes_a_report_with_every_section(tmp_path, values):
    out = tmp_path / "rep"
    report = rp.reproduce(
        out, budget=TINY, values=values, executor=LocalExecutor(1), quick=True
    )
    md = (out / "report.md").read_text()
    doc = json.loads((out / "report.json").read_text())
    assert (out / "reproduce.toml").is_file()
    assert list(doc["sections"]) == ["e1", "e2", "e3", "e4", "e5"]
    for name, kind in rp.SECTION_KINDS.items():
        assert f"## {kind.title}" in md, name
        sec = doc["sections"][name]
        assert sec["missing"] == {} and sec["episodes"] > 0, name
        assert (out / sec["figure"]).is_file() and f"]({sec['figure']})" in md
    assert "Not run" not in md
    # the paper's numbers sit beside ours
    for needle in ("7.7 ms", "13 ms", "6/10", "H=0.24 s at 40 N falls", "MPC H=70"):
        assert needle in md, needle
    e1 = doc["sections"]["e1"]["entries"]
    assert [e["label"] for e in e1] == [
        "proposed H=40",
        "MPC H=40",
        "MPC H=50",
        "MPC H=60",
        "MPC H=70",
    ]
    e4 = doc["sections"]["e4"]["summary"]
    assert set(e4) == {"Proposed (SHDR)", "Proposed (SH)", "MPC (SH)", "MPC (LH)"}
    # normalised cost = cumulative cost / (max stage cost x cycles): 0.1 s = 10
    # cycles; a fall at t charges the maximum for the rest, so >= 1 - t / 0.1
    worst = max_stage_cost(CostConfig()) * 10
    for t in doc["sections"]["e4"]["trials"]:
        m = t["metrics"]
        assert m["max_possible_cost"] == pytest.approx(worst), t["method"]
        assert m["normalised_cost"] == pytest.approx(m["cumulative_cost"] / worst)
        assert m["cumulative_cost"] > 0, t["method"]
        if m["fell"]:
            assert m["normalised_cost"] >= 1 - m["fall_time_s"] / 0.1 - 1e-9
    for s in e4.values():
        assert s["trials"] == 1 and s["max_possible_cost"] == pytest.approx(worst)
        assert s["normalised_cost_mean"] == pytest.approx(
            s["cumulative_cost_mean"] / worst
        )
    assert doc["sections"]["e3"]["summary"]["slope"]["horizon"] == 46
    # compute columns come from the timing pass (trial 0 alone, all cores), which
    # moves exactly as its lock-step twin
    for name in ("e3", "e4"):
        for method, s in doc["sections"][name]["summary"].items():
            c = s["compute"]
            assert c["source"] == "timing pass" and c["same_motion"], (name, method)
            assert c["lockstep"]["cycles"] == c["cycles"] > 0
    assert "timing pass" in md
    assert len(doc["sections"]["e5"]["summary"]) == 3
    assert report["files"]["report"] == str(out / "report.md")


def test_missing_values_are_reported_with_the_command(tmp_path, monkeypatch):
    monkeypatch.setattr(rp, "shipped_value", lambda name: None)
    out = tmp_path / "rep"
    rp.reproduce(out, budget=TINY, sections=("e3", "e5"), executor=LocalExecutor(1))
    md = (out / "report.md").read_text()
    doc = json.loads((out / "report.json").read_text())
    assert doc["sections"]["e3"]["episodes"] == 0
    assert md.count("**Not run:**") == 3
    assert "gcmpc train --task flat" in md and "--value-flat" in md
    assert "gcmpc train --task slope --dr" in md


def test_bad_inputs_are_one_line(tmp_path, capsys):
    rc = main(["reproduce", "--only", "e9", "--out", str(tmp_path)])
    assert rc == 2 and "--only takes sections" in capsys.readouterr().err
    rc = main(["reproduce", "--grid-points", "0", "--out", str(tmp_path)])
    assert rc == 2 and "grid_points must be >= 1" in capsys.readouterr().err
    rc = main(["reproduce", "--lemniscate-s", "-1", "--out", str(tmp_path)])
    assert rc == 2 and "lemniscate_s must be > 0" in capsys.readouterr().err
    rc = main(["reproduce", "--value-flat", str(tmp_path / "nope.npz")])
    err = capsys.readouterr().err
    assert rc == 2 and "no such file" in err and "gcmpc train --task flat" in err


@pytest.mark.slow
def test_retrain_trains_the_value_and_draws_the_learning_curve(tmp_path):
    out = tmp_path / "rep"
    budget = rp.Budget(
        trials=1,
        grid_points=1,
        grid_episode_s=0.1,
        train_episodes=1,
        train_episode_s=0.1,
    )
    doc = rp.reproduce(
        out, budget=budget, sections=("e1",), retrain=True, executor=LocalExecutor(1)
    )
    e1 = doc["sections"]["e1"]
    assert (out / "train-flat" / "value.npz").is_file()
    assert e1["learning_curve"]["episodes"] == 1
    assert e1["entries"][0]["value"] == str(out / "train-flat" / "value.npz")
    assert "Value retrained here" in (out / "report.md").read_text()
    # a second call resumes the finished run instead of refusing the folder: it
    # trains no further episode and leaves the value as it was, so every
    # evaluation episode (keyed by the checkpoint's bytes) comes from the cache
    log = out / "train-flat" / "train_log.jsonl"
    assert len(log.read_text().splitlines()) == 1
    again = _Counting()
    doc2 = rp.reproduce(
        out, budget=budget, sections=("e1",), retrain=True, executor=again
    )
    assert len(log.read_text().splitlines()) == 1
    n_kept = len(list((out / rp.EPISODES_DIR).glob("*.json")))
    assert doc["episodes_reused"] == 0 and n_kept > 0
    assert again.ran == 0 and doc2["episodes_reused"] == n_kept
    assert doc2["sections"]["e1"]["entries"] == e1["entries"]
    assert doc2["sections"]["e1"]["learning_curve"] == e1["learning_curve"]


class _Counting(LocalExecutor):
    """A one-process executor that counts the episodes it runs and can stop
    (as a Ctrl-C would) after ``stop_after`` of them."""

    def __init__(self, stop_after=None):
        super().__init__(1)
        self.ran = 0
        self.stop_after = stop_after

    def map(self, fn, items, *, on_result=None):
        def counted(item):
            if self.stop_after is not None and self.ran >= self.stop_after:
                raise KeyboardInterrupt
            self.ran += 1
            return fn(item)

        return super().map(counted, items, on_result=on_result)


@pytest.mark.slow
def test_an_interrupted_run_resumes_with_only_the_missing_episodes(tmp_path, values):
    out = tmp_path / "rep"
    kw = dict(budget=TINY, values=values, sections=("e3", "e4"))
    first = _Counting(stop_after=3)
    with pytest.raises(KeyboardInterrupt):
        rp.reproduce(out, executor=first, **kw)
    assert len(list((out / rp.EPISODES_DIR).glob("*.json"))) == 3
    total = 2 + 4  # e3: flat + slope; e4: four methods, one trial each
    second = _Counting()
    doc = rp.reproduce(out, executor=second, **kw)
    assert second.ran == total - 3 and doc["episodes_reused"] == 3
    # a clean run elsewhere gives the same numbers as the resumed one
    clean = rp.reproduce(tmp_path / "clean", executor=LocalExecutor(1), **kw)
    for name in ("e3", "e4"):
        got = [t["metrics"] for t in doc["sections"][name]["trials"]]
        want = [t["metrics"] for t in clean["sections"][name]["trials"]]
        assert got == want, name
    assert "reused from `episodes/`" in (out / "report.md").read_text()
    # another setting is another episode: a longer E4 reruns E4 only
    third = _Counting()
    rp.reproduce(
        out,
        executor=third,
        values=values,
        sections=("e3", "e4"),
        budget=replace(TINY, ramp_s=0.2),
    )
    assert third.ran == 4


def test_a_stop_while_the_report_is_drawn_waits_until_it_is_written(
    tmp_path, values, monkeypatch
):
    """A Ctrl-C that lands in a report figure's drawing (where a first import cut
    short fails as an ImportError) waits until the report is written, then stops."""
    import os
    import signal

    from gcmpc.experiments import e3

    drawn = []
    draw = e3.draw

    def stopped_midway(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # the stop lands here
        drawn.append(True)
        return draw(*args, **kwargs)

    monkeypatch.setattr(e3, "draw", stopped_midway)
    out = tmp_path / "rep"
    with pytest.raises(KeyboardInterrupt):
        rp.reproduce(out, budget=TINY, values=values, sections=("e3",))
    assert drawn == [True]
    assert (out / "e3.png").is_file()
    assert "e3" in json.loads((out / "report.json").read_text())["sections"]
    assert (out / "report.md").is_file()


def test_cache_keys_ignore_options_left_at_their_defaults():
    """An option added with a default that keeps the old behaviour must not
    invalidate the episodes already kept; setting it must."""
    from dataclasses import dataclass

    from gcmpc.experiments.cache import describe

    @dataclass(frozen=True)
    class Job:
        h: int
        dt: float = 0.01

    old = describe(Job(40))

    @dataclass(frozen=True)
    class Job:  # noqa: F811 - the same job, one option later
        h: int
        dt: float = 0.01
        mode: str = "goal"

    assert describe(Job(40)) == old == "Job(h=40)"
    assert describe(Job(40, mode="state")) != old
    assert describe(Job(40, dt=0.02)) == "Job(h=40, dt=0.02)"
    assert describe((Job(1), (0.2, 0.0))) == "(Job(h=1), (0.2, 0.0, ), )"


def test_cache_keys_leave_out_what_is_resolved_before_a_run():
    """The real-time horizon is turned into the horizon before a run starts (by
    gcmpc track): a lock-step episode carrying it is the same episode."""
    from gcmpc.experiments.cache import describe

    base = ControllerConfig(horizon=46)
    assert describe(replace(base, realtime_horizon=35)) == describe(base)
    assert describe(replace(base, horizon=35)) != describe(base)


def test_terminal_alpha_reaches_only_the_slope_value_episodes(tmp_path, values):
    from gcmpc.experiments import e3, e4

    trials = e3.plan({"flat": values["flat"], "slope": values["slope_dr"]}, runs=1)[0]
    trials += e4.plan(values, trials=1, short=True)[0]
    assert {t.controller.terminal_alpha for t in trials} == {"state"}  # the default
    got = {
        t.method: rp._with_slope_controller(
            t, {"terminal_alpha": "goal"}
        ).controller.terminal_alpha
        for t in trials
    }
    assert got == {
        "flat": "state",
        "slope": "goal",
        "Proposed (SHDR)": "goal",
        "Proposed (SH)": "goal",
        "MPC (SH)": "state",
        "MPC (LH)": "state",
    }
    with pytest.raises(ValueError, match="terminal_alpha must be one of"):
        rp.reproduce(tmp_path, sections=("e4",), terminal_alpha="plan")


def test_slope_temperature_reaches_only_the_slope_value_episodes(tmp_path, values):
    from gcmpc.experiments import e3, e4

    trials = e3.plan({"flat": values["flat"], "slope": values["slope_dr"]}, runs=1)[0]
    trials += e4.plan(values, trials=1, short=True)[0]
    before = {t.method: t.controller.temperature for t in trials}
    changes = {"temperature": 20.0, "terminal_alpha": "goal"}
    after = [rp._with_slope_controller(t, changes) for t in trials]
    got = {
        t.method: (t.controller.temperature, t.controller.terminal_alpha) for t in after
    }
    slope = {"slope", "Proposed (SHDR)", "Proposed (SH)"}
    for method, (temp, alpha) in got.items():
        if method in slope:
            assert (temp, alpha) == (20.0, "goal")
        else:  # the flat value and the plain-MPC baselines keep theirs
            assert (temp, alpha) == (before[method], "state")
    with pytest.raises(ValueError, match="temperature"):
        rp.reproduce(tmp_path, sections=("e4",), slope_temperature=0.0)


def test_e3_runs_at_the_papers_step_unless_told(tmp_path, make_value):
    from gcmpc.experiments import e3

    def trained_at(name, task, horizon, dt):
        recipe = {"controller": {"horizon": horizon, "model_dt": dt}}
        return make_value(
            tmp_path / name, task, horizon, model_dt=dt, train_config=recipe
        )

    vals = {
        "flat": trained_at("f.npz", "flat", 40, 0.01),
        "slope": trained_at("s.npz", "slope", 46, 0.0025),
    }
    paper = e3.plan(vals, runs=1)[0]
    assert {t.controller.model_dt for t in paper} == {e3.MODEL_DT} == {0.005}
    # the paper's figure eight, at speed from t = 0, whatever the task's start
    assert START_S["flat"] > 0
    assert {t.reference.start_for(t.task) for t in paper} == {PAPER_START_S} == {0.0}
    own = {
        t.method: t.controller.model_dt for t in e3.plan(vals, runs=1, model_dt=None)[0]
    }
    assert own == {"flat": 0.01, "slope": 0.0025}
    # the horizon stays in control steps whatever the internal step
    assert {t.method: t.controller.horizon for t in paper} == {"flat": 40, "slope": 46}
    with pytest.raises(ValueError, match="model_dt"):
        rp.reproduce(tmp_path / "r", sections=("e3",), e3_model_dt=-0.005)
    # the report says which step ran; one from before the setting ran the paper's
    assert rp._e3_step_text({}) == "5 ms (the paper's)"
    assert rp._e3_step_text({"e3_model_dt": 0.01}) == "10 ms (`--e3-model-dt`)"


def test_terminal_alpha_reaches_the_grid_methods_of_e2(tmp_path, values):
    """E2's methods are EvalSpecs (alone in the section's context, paired with a
    goal point in its items): the proposed slope value's get the mode, the
    plain-MPC baselines' keep theirs."""
    sec = rp._grid_section("e2", values["slope_dr"], TINY, seed=0, run_dir=None)
    specs = [
        rp._with_slope_controller(s, {"terminal_alpha": "goal"})
        for s in sec.context["specs"]
    ]
    items = [
        rp._with_slope_controller(it, {"terminal_alpha": "goal"}) for it in sec.items
    ]
    assert [s.controller.terminal_alpha for s in specs] == ["goal"] + ["state"] * (
        len(specs) - 1
    )
    assert specs[0].task.terminal_alpha == "goal"  # the task follows the controller
    assert [it[0] for it in items] == specs
    assert [it[1:] for it in items] == [it[1:] for it in sec.items]
    doc = rp.reproduce(
        tmp_path / "out",
        values=values,
        sections=("e2",),
        budget=TINY,
        terminal_alpha="goal",
        slope_temperature=20.0,
        executor=LocalExecutor(1),
    )
    entries = doc["sections"]["e2"]["entries"]
    assert len(entries) == len(specs)
    assert doc["config"]["terminal_alpha"] == "goal"
    assert doc["config"]["slope_temperature"] == 20.0
    report = (tmp_path / "out" / "report.md").read_text()
    assert "slope values' MPPI temperature: 20 (`--slope-temperature`)" in report


def test_compare_puts_an_earlier_runs_numbers_beside_this_ones(
    tmp_path, values, make_value, capsys
):
    kw = dict(budget=TINY, sections=("e3",), executor=LocalExecutor(1))
    first = rp.reproduce(tmp_path / "a", values=values, **kw)
    other = dict(values)
    other["slope_dr"] = make_value(
        tmp_path / "other.npz", "slope", 46, train_config={"seed": 7}
    )
    doc = rp.reproduce(
        tmp_path / "b", values=other, compare=tmp_path / "a" / "report.json", **kw
    )
    # each run says which bytes ran, not only which path
    ran, was = doc["config"]["value_digests"], doc["earlier"]["value_digests"]
    assert ran["flat"] == was["flat"] and ran["slope_dr"] != was["slope_dr"]
    then = first["sections"]["e3"]["summary"]
    assert doc["earlier"]["sections"]["e3"] == rp.SECTION_KINDS["e3"].headline(
        first["sections"]["e3"]
    )
    md = (tmp_path / "b" / "report.md").read_text()
    assert "Against the earlier run" in md and f"sha256 {ran['slope_dr']}" in md
    assert "; run settings: none)." in md  # the earlier run's, in its line
    now = doc["sections"]["e3"]["summary"]
    for task in ("flat", "slope"):
        cell = f"{now[task]['rms_error_m']:.3f} ({then[task]['rms_error_m']:.3f})"
        row = next(ln for ln in md.splitlines() if ln.startswith(f"| {task} | 0/1"))
        assert cell in row, (task, row)
    # a bad report is refused before anything runs, in one line
    rc = main(
        ["reproduce", "--compare", str(tmp_path / "nope"), "--out", str(tmp_path)]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "--compare" in err and "no such report" in err
    (tmp_path / "x.json").write_text('{"a": 1}')
    rc = main(
        ["reproduce", "--compare", str(tmp_path / "x.json"), "--out", str(tmp_path)]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "not a `gcmpc reproduce` report.json" in err


def test_a_values_run_settings_reach_its_episodes_and_keep_their_cache_keys(
    tmp_path, values
):
    """A run setting stored with a value (``gcmpc value --set``) runs as the same
    setting given by flag: the same controller, so the same kept episode; the
    value is named by its digest without run settings, which the report lists."""
    from gcmpc.diablo.values import set_run_settings
    from gcmpc.experiments import e4
    from gcmpc.experiments.cache import EpisodeCache

    def shdr():
        trials = e4.plan(values, trials=1, short=True)[0]
        return {t.method: t for t in trials}

    before = shdr()
    by_flag = rp._with_slope_controller(
        before["Proposed (SHDR)"], {"temperature": 20.0}
    )
    key = EpisodeCache(tmp_path / "a").key(by_flag)
    digests = rp.value_digests(values)
    assert rp.values_run_settings(values) == {}
    set_run_settings(values["slope_dr"], {"temperature": 20})
    after = shdr()
    assert after["Proposed (SHDR)"].controller == by_flag.controller
    assert after["Proposed (SH)"].controller == before["Proposed (SH)"].controller
    assert EpisodeCache(tmp_path / "b").key(after["Proposed (SHDR)"]) == key
    assert rp.value_digests(values) == digests
    assert rp.values_run_settings(values) == {"slope_dr": {"temperature": 20.0}}
    doc = rp.reproduce(
        tmp_path / "out",
        values=values,
        sections=("e1",),
        budget=TINY,
        executor=LocalExecutor(1),
    )
    assert doc["config"]["run_settings"] == {"slope_dr": {"temperature": 20.0}}
    report = (tmp_path / "out" / "report.md").read_text()
    assert (
        "values' run settings (`gcmpc value`): slope_dr: temperature = 20.0" in report
    )
    # a later report names them in the earlier run's line
    rp.reproduce(
        tmp_path / "again",
        values=values,
        sections=("e1",),
        budget=TINY,
        executor=LocalExecutor(1),
        compare=tmp_path / "out",
    )
    again = (tmp_path / "again" / "report.md").read_text()
    assert "; run settings: slope_dr: temperature = 20.0)." in again


@pytest.mark.slow
def test_the_timing_pass_runs_again_on_another_machine(tmp_path, values, monkeypatch):
    out = tmp_path / "rep"
    kw = dict(budget=TINY, values=values, sections=("e3",))
    timed = []
    run = rp.run_item
    monkeypatch.setattr(rp, "run_item", lambda t: timed.append(t) or run(t))
    first = _Counting()
    rep = rp.reproduce(out, executor=first, **kw)
    # E3's two trials, then their timing pass (on all cores, in this process)
    assert first.ran == 2 and len(timed) == 4
    assert [t.nthread for t in timed[2:]] == [None, None]
    # the report says when and on what its compute columns were timed
    tp = rep["timing_pass"]
    assert tp["runs"] == 2 and tp["unrecorded"] == 0 and tp["first"] <= tp["last"]
    assert [m["cpu"] for m in tp["machines"]] == [rp.cpu_name()]
    assert (
        f"- timing pass: 2 run(s) timed {tp['first']}"
        in (out / "report.md").read_text()
    )
    same = _Counting()
    rp.reproduce(out, executor=same, **kw)
    assert same.ran == 0 and len(timed) == 4  # this machine: all reused
    # an entry from before the record: the report says so
    for path in (out / rp.EPISODES_DIR).glob("*.json"):
        doc = json.loads(path.read_text())
        if doc.get("timing", {}).pop("timed", None) is not None:
            path.write_text(json.dumps(doc))
    rep = rp.reproduce(out, executor=same, **kw)
    assert len(timed) == 4 and rep["timing_pass"]["unrecorded"] == 2
    assert "time and speed not recorded (`--retime`" in (out / "report.md").read_text()
    # --retime: the timing pass again on this machine, its record renewed
    rep = rp.reproduce(out, executor=same, retime=True, **kw)
    assert same.ran == 0 and timed[4:] == timed[2:4]
    assert rep["timing_pass"]["unrecorded"] == 0
    del timed[4:]
    monkeypatch.setattr(rp, "cpu_name", lambda: "Another CPU")
    other = _Counting()
    rp.reproduce(out, executor=other, **kw)
    # on another machine the trials are reused and only the timing pass runs
    assert other.ran == 0 and timed[4:] == timed[2:4]


def test_the_report_says_whether_its_timing_runs_moved_as_their_trials():
    def methods(*flags):
        return {
            "sections": {
                "e4": {"rows": [{"compute": {"same_motion": f}} for f in flags]}
            }
        }

    assert "moves exactly as its trial" in rp._same_motion_text(methods(True, True))
    text = rp._same_motion_text(methods(True, False, False))
    assert "for 1 of 3 methods" in text and "timing run's own motion" in text


def test_mpc_warmstart_reaches_every_episode_plain_mpc_and_flat_included(
    tmp_path, values
):
    """``--mpc-warmstart`` is a solver setting, not a value's: every method of
    every section gets it (the task with it), the cache keys change with it, and
    the report and its config say which solve ran."""
    from gcmpc.diablo.model import DEFAULT_MPC_WARMSTART
    from gcmpc.experiments import e4
    from gcmpc.experiments.cache import EpisodeCache

    warm = {"mpc_warmstart": not DEFAULT_MPC_WARMSTART}
    sec = rp._grid_section("e2", values["slope_dr"], TINY, seed=0, run_dir=None)
    specs = [
        rp._with_controller(s, warm, slope_only=False) for s in sec.context["specs"]
    ]
    assert len(specs) > 1 and any(s.value_path is None for s in specs)
    assert {s.controller.mpc_warmstart for s in specs} == {not DEFAULT_MPC_WARMSTART}
    assert {s.task.mpc_warmstart for s in specs} == {not DEFAULT_MPC_WARMSTART}
    # a slope-only change leaves the plain-MPC baselines as they were
    only = [rp._with_slope_controller(s, warm) for s in sec.context["specs"]]
    assert [s.controller.mpc_warmstart for s in only] == [
        s.value_path is not None for s in sec.context["specs"]
    ]
    trials = e4.plan(values, trials=1, short=True)[0]
    after = [rp._with_controller(t, warm, slope_only=False) for t in trials]
    assert {t.controller.mpc_warmstart for t in trials} == {DEFAULT_MPC_WARMSTART}
    assert {t.controller.mpc_warmstart for t in after} == {not DEFAULT_MPC_WARMSTART}
    cache = EpisodeCache(tmp_path / "c")
    assert all(cache.key(a) != cache.key(b) for a, b in zip(after, trials, strict=True))
    # how a report says it (one from before the setting was recorded ran warm)
    assert "before 0.2.0" in rp._warmstart_text({})
    assert "`--mpc-warmstart`" in rp._warmstart_text({"mpc_warmstart": True})
    assert "cold" in rp._warmstart_text({"mpc_warmstart": False})
    doc = rp.reproduce(
        tmp_path / "out",
        values=values,
        sections=("e1",),
        budget=TINY,
        mpc_warmstart=True,
        executor=LocalExecutor(1),
    )
    assert doc["config"]["mpc_warmstart"] is True
    report = (tmp_path / "out" / "report.md").read_text()
    assert "constraint solve: from the last step's accelerations" in report
