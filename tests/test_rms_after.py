"""``benchmarks/rms_after.py``: the tracking error from a time on, from kept runs."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import load_benchmark

bench = load_benchmark("rms_after")


def _run(tmp_path, variant, err_before, err_after):
    t = np.arange(400) * 0.01  # 4 s, the first 2 s with one error, then another
    err = np.where(t < 2.0, err_before, err_after)
    ref = np.zeros((t.size, 3))
    pose = np.c_[np.zeros(t.size), err, np.zeros(t.size)]  # off by err along y
    path = tmp_path / f"flat-1-{variant}" / "episode.npz"
    path.parent.mkdir()
    np.savez(path, t=t, pose=pose, ref=ref, actual=np.zeros((t.size, 2)))
    rms = float(np.sqrt(np.mean(err**2)))
    keys = {"task": "flat", "seed": 1, "variant": variant, "fell": False}
    return keys | {
        "max_abs_yaw_rate": 0.5,
        "rms_error_m": rms,
        "files": {"episode": str(path)},
    }


def test_the_error_from_a_time_on_leaves_the_start_out(tmp_path, monkeypatch, capsys):
    runs = [_run(tmp_path, "a", 0.3, 0.01), _run(tmp_path, "b", 0.0, 0.02)]
    src = tmp_path / "runs.json"
    src.write_text(json.dumps(runs))
    out = tmp_path / "rms.json"
    argv = ["rms_after.py", str(src), "--from", "2", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    bench.main()
    got = {r["variant"]: r for r in json.loads(out.read_text())}
    # over the whole run the start's error counts; from 2 s on only the later one
    assert got["a"]["rms_error_m"] > got["b"]["rms_error_m"]
    assert got["a"]["rms_error_from_m"] == pytest.approx(0.01)
    assert got["b"]["rms_error_from_m"] == pytest.approx(0.02)
    assert "| flat | a | 1 |" in capsys.readouterr().out


def test_a_run_without_its_episode_is_refused(tmp_path):
    run = {"task": "flat", "seed": 3, "variant": "x", "files": {}}
    with pytest.raises(SystemExit, match="run realtime_runs.py with --keep DIR"):
        bench.one_run(run, 2.0)


def test_the_reference_clock_compares_the_same_stretch_of_the_curve(tmp_path):
    # a run from a 1 s start reaches the curve's time tau = t - 0.5 only after
    # 1 s; its error is 0.05 m on the stretch tau in [1, 2] of the curve, 0 elsewhere
    run = _run(tmp_path, "s1", 0.0, 0.0)
    episode = Path(run["files"]["episode"])
    e = dict(np.load(episode))
    tau = np.where(e["t"] < 1.0, e["t"] ** 2 / 2.0, e["t"] - 0.5)
    e["pose"][:, 1] = np.where((tau >= 1.0) & (tau <= 2.0), 0.05, 0.0)
    np.savez(episode, **e)
    (episode.parent / "config.toml").write_text("[reference]\nstart_s = 1.0\n")
    on_curve = bench.one_run(run, 1.0, 2.0, "reference")
    assert on_curve["rms_error_from_m"] == pytest.approx(0.05)
    # the run's own clock from 1 to 2 s holds tau in [0.5, 1.5]: half of it off
    on_run = bench.one_run(run, 1.0, 2.0, "run")
    assert on_run["rms_error_from_m"] == pytest.approx(0.05 / np.sqrt(2), rel=0.05)


def test_the_reference_clock_needs_the_runs_config(tmp_path):
    run = _run(tmp_path, "x", 0.0, 0.0)
    with pytest.raises(SystemExit, match="no reference.start_s"):
        bench.one_run(run, 1.0, 2.0, "reference")


def test_an_empty_window_is_refused(tmp_path, monkeypatch):
    src = tmp_path / "runs.json"
    src.write_text(json.dumps([_run(tmp_path, "a", 0.0, 0.0)]))
    argv = ["rms_after.py", str(src), "--from", "2", "--until", "1"]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit, match="--until must be after --from"):
        bench.main()
    # a window past the run's end names the span the run has
    with pytest.raises(SystemExit, match=r"spans 0-3\.99 s"):
        bench.one_run(json.loads(src.read_text())[0], 5.0, 6.0, "run")
