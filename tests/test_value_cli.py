"""A value's run settings (``gcmpc value --set``): stored in the checkpoint, the
weights untouched, and applied by every command on top of the trained controller."""

import json

import numpy as np
import pytest

from gcmpc.cli import build_parser, main
from gcmpc.commands.track import resolve
from gcmpc.diablo.values import load_value, set_run_settings
from gcmpc.value import load_checkpoint, read_checkpoint, update_metadata

TRAIN = {"controller": {"temperature": 10.0, "cost": {"w_v": 7.0, "w_w": 3.0}}}


@pytest.fixture
def value(tmp_path, make_value):
    return make_value(tmp_path / "v.npz", "slope", 12, train_config=TRAIN)


def _forward(path):
    net, _ = load_checkpoint(path, numpy=True)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(5, net.obs_dim))
    goal = rng.uniform(-1, 1, size=(5, net.goal_dim))
    return net(obs, goal).copy()


def test_update_metadata_keeps_the_weights_and_refuses_the_nets_own_keys(
    tmp_path, value
):
    before = _forward(value)
    copy = tmp_path / "copy.npz"
    update_metadata(value, {"note": {"a": 1}}, out=copy)
    assert read_checkpoint(copy)[1]["note"] == {"a": 1}
    assert "note" not in read_checkpoint(value)[1]  # --out left the source alone
    np.testing.assert_array_equal(_forward(copy), before)
    update_metadata(copy, {"note": None})
    assert "note" not in read_checkpoint(copy)[1]
    with pytest.raises(ValueError, match=r"\['task'\] describe the trained net"):
        update_metadata(copy, {"task": "flat"})


def test_run_settings_sit_between_training_and_the_runs_own_flags(value):
    trained = load_value(value).controller
    assert trained.temperature == 10.0 and trained.cost.w_v == 7.0
    table = set_run_settings(value, {"temperature": 20.0, "cost": {"w_v": 2.0}})
    assert table == {"temperature": 20.0, "cost": {"w_v": 2.0}}
    c = load_value(value).controller
    # the run setting, the rest of the trained cost kept, the checkpoint's horizon
    assert (c.temperature, c.cost.w_v, c.cost.w_w, c.horizon) == (20.0, 2.0, 3.0, 12)
    cfg, _ = resolve(
        build_parser().parse_args(["track", "--task", "slope", "--value", value])
    )
    assert cfg.controller.temperature == 20.0
    flag = ["track", "--task", "slope", "--value", value, "--temperature", "30"]
    cfg, _ = resolve(build_parser().parse_args(flag))
    assert cfg.controller.temperature == 30.0  # a run's own flag wins
    set_run_settings(value, {}, unset=["cost"])
    c = load_value(value).controller
    assert (c.temperature, c.cost.w_v) == (20.0, 7.0)


@pytest.mark.parametrize(
    "settings, unset, needle",
    [
        ({"horizon": 5}, (), "cannot be a value's run setting"),
        ({"seed": 1}, (), "cannot be a value's run setting"),
        ({"foo": 1}, (), "unknown config key(s) ['foo'] in 'run settings'"),
        ({"temperature": -1.0}, (), "temperature (beta) must be > 0"),
        ({}, ("temperature",), "cannot unset ['temperature']"),
    ],
)
def test_bad_run_settings_are_refused_and_nothing_is_written(
    value, settings, unset, needle
):
    before = read_checkpoint(value)[1]
    with pytest.raises(ValueError) as err:
        set_run_settings(value, settings, unset=unset)
    assert needle in str(err.value)
    assert read_checkpoint(value)[1] == before


def test_value_command_shows_and_sets(tmp_path, value, make_value, capsys):
    assert main(["value", value, "--set", "temperature=20", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["run_settings"] == {"temperature": 20.0}
    assert d["controller"]["temperature"] == 20.0
    assert d["trained_controller"]["temperature"] == 10.0
    assert main(["value", value]) == 0
    text = capsys.readouterr().out
    assert "run settings: temperature = 20.0 (trained with 10.0)" in text
    assert "support guard" not in text  # off: not said
    assert "in real time" not in text  # no real-time horizon: not said
    assert main(["value", value, "--set", "realtime_horizon=5"]) == 0
    assert "horizon 12 knots of 10 ms (5 in real time);" in capsys.readouterr().out
    assert main(["value", value, "--unset", "realtime_horizon"]) == 0
    capsys.readouterr()
    for settings, said in (
        (["support_z=4"], "support guard z 4 (hard)"),
        (["support_z=4", "support_width=1.5"], "support guard z 4 (soft, width 1.5)"),
    ):
        sets = [a for kv in settings for a in ("--set", kv)]
        assert main(["value", value, *sets]) == 0
        assert said in capsys.readouterr().out
    assert (
        main(["value", value, "--unset", "support_z", "--unset", "support_width"]) == 0
    )
    capsys.readouterr()
    # a shipped value by name is shown, and changed only through its path or a copy
    assert main(["value", "slope_dr", "--set", "temperature=20"]) == 2
    err = capsys.readouterr().err
    assert "names the shipped value" in err and len(err.strip().splitlines()) == 1
    out = tmp_path / "copy.npz"
    assert main(["value", "flat", "--set", "temperature=12", "--out", str(out)]) == 0
    assert load_value(out).controller.temperature == 12.0
    capsys.readouterr()
    assert main(["value", value, "--out", str(out)]) == 2
    assert "give --set or --unset" in capsys.readouterr().err
    # a bare word is not TOML: the error says how to quote it, and a quoted one
    # is stored as the string
    assert main(["value", value, "--set", "budget_mode=filled"]) == 2
    assert "a string needs quotes: budget_mode='\"filled\"'" in capsys.readouterr().err
    assert main(["value", value, "--set", 'budget_mode="filled"']) == 0
    assert load_value(value).controller.budget_mode == "filled"
    # the training ground besides planes, from the training run's config
    capsys.readouterr()
    assert d["field_share"] == d["flat_share"] == 0.0 and "episodes on" not in text
    field = make_value(
        tmp_path / "field.npz", "slope", 12, train_config={"field_share": 0.5}
    )
    assert main(["value", field]) == 0
    assert "; 50% of episodes on rolling ground\n" in capsys.readouterr().out


def test_value_digest_names_the_value_without_its_run_settings(tmp_path, value):
    import hashlib
    from pathlib import Path

    from gcmpc.value import value_digest

    raw = hashlib.sha256(Path(value).read_bytes()).hexdigest()
    assert value_digest(value) == raw  # no run settings: the file's own digest
    set_run_settings(value, {"temperature": 20.0})
    assert hashlib.sha256(Path(value).read_bytes()).hexdigest() != raw
    assert value_digest(value) == raw
    set_run_settings(value, {}, unset=["temperature"])
    assert hashlib.sha256(Path(value).read_bytes()).hexdigest() == raw
