"""Grid evaluation: grids, seeding independent of the worker count, E1 figure."""

from __future__ import annotations

import json

import pytest

from gcmpc.cli import main
from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.task import DiabloTask
from gcmpc.diablo.values import eval_spec, spec_from_checkpoint
from gcmpc.evaluate import EvalSpec, evaluate, grid_subset, point_seed

TINY = ControllerConfig(horizon=10, num_samples=8, nthread=1)


def test_grids_match_the_paper():
    flat = DiabloTask(kind="flat").eval_goals()
    slope = DiabloTask(kind="slope").eval_goals()
    assert len(flat) == 20 and len(slope) == 100
    assert {p[0] for p in flat} == {0.2, 0.4, 0.6, 0.8}
    assert {p[1] for p in flat} == {-1.0, -0.5, 0.0, 0.5, 1.0}
    assert {p[2] for p in slope} == {-20.0, -10.0, 0.0, 10.0, 20.0}
    sub = grid_subset(slope, 5)
    assert len(sub) == 5 and sub[0] == slope[0] and sub[-1] == slope[-1]
    assert grid_subset(flat, 50) == flat


def test_point_seed_depends_on_the_point_not_its_position():
    p = (0.4, -0.5, 10.0)
    assert point_seed(0, p) == point_seed(0, p)
    assert point_seed(0, p) != point_seed(1, p)
    assert point_seed(0, p) != point_seed(0, (0.4, 0.5, 10.0))


@pytest.mark.slow
def test_results_do_not_depend_on_the_worker_count():
    spec = eval_spec("slope", TINY, episode_s=0.3)
    assert isinstance(spec, EvalSpec) and spec.task == TINY.task("slope")
    pts = [(0.4, 0.5, 10.0), (0.8, -1.0, -20.0)]
    one = evaluate(spec, pts, workers=1)
    two = evaluate(spec, pts, workers=2)
    keep = ("v", "w", "alpha_deg", "reward", "fell", "fall_time_s", "length_s", "seed")
    assert [{k: r[k] for k in keep} for r in one["points"]] == [
        {k: r[k] for k in keep} for r in two["points"]
    ]
    assert one["mean_reward"] == two["mean_reward"]
    assert one["n"] == 2 and one["label"] == "MPC H=10"


@pytest.mark.slow
def test_checkpoint_evaluation_and_e1_figure(tmp_path, capsys):
    run = tmp_path / "run"
    args = ["train", "--task", "flat", "--horizon", "10", "--samples", "8"]
    args += ["--episodes", "2", "--episode-s", "0.2", "--out", str(run)]
    assert main([*args, "--no-progress"]) == 0
    spec = spec_from_checkpoint(run / "value.npz", episode_s=0.2)
    assert spec.task.name == "flat" and spec.controller.horizon == 10
    assert spec.controller.num_samples == 8
    res = evaluate(spec, [(0.2, 0.0, 0.0)], workers=1)
    assert res["label"] == "proposed H=10" and res["n"] == 1

    base = tmp_path / "base.json"
    rc = main(
        ["evaluate", "--task", "flat", "--horizon", "8,10", "--samples", "8"]
        + ["--episode-s", "0.2", "--grid-subset", "2", "--workers", "1"]
        + ["--out", str(base), "--json"]
    )
    assert rc == 0
    doc = json.loads(base.read_text())
    assert [e["horizon"] for e in doc["entries"]] == [8, 10]
    capsys.readouterr()
    out = tmp_path / "fig"
    rc = main(
        ["experiment", "e1", "--run", str(run), "--baselines", str(base)]
        + ["--out", str(out)]
    )
    assert rc == 0
    assert (out / "e1.png").is_file()
    summary = json.loads((out / "e1.json").read_text())
    assert summary["proposed"]["episodes"] == 2
    assert [b["horizon"] for b in summary["baselines"]] == [8, 10]
    assert "MPC H=8" in capsys.readouterr().out

    # the same baselines from a reproduce report.json; a report without the grid
    # is refused in one line
    report = tmp_path / "report.json"
    report.write_text(json.dumps({"sections": {"e1": {"entries": doc["entries"]}}}))
    rc = main(
        ["experiment", "e1", "--run", str(run), "--baselines", str(report)]
        + ["--out", str(tmp_path / "fig2"), "--json"]
    )
    assert rc == 0
    got = json.loads((tmp_path / "fig2" / "e1.json").read_text())["baselines"]
    assert got == summary["baselines"]
    report.write_text(json.dumps({"sections": {"e3": {}}}))
    capsys.readouterr()
    rc = main(["experiment", "e1", "--run", str(run), "--baselines", str(report)])
    assert rc == 2 and "has no e1 grid" in capsys.readouterr().err
