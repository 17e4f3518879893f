"""Typed configs: TOML round trips, refusals, atomic writes."""

import os
from dataclasses import dataclass, field

import pytest

from gcmpc.config import atomic_write_text, load_config, write_config
from gcmpc.diablo.controller import ControllerConfig
from gcmpc.loop import Push, SimConfig


@dataclass(frozen=True)
class _Run:
    name: str = "a"
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    sim: SimConfig = field(default_factory=SimConfig)


def test_round_trip_keeps_none_and_nested_optional_tables(tmp_path):
    cfg = _Run(
        controller=ControllerConfig(noise_knots=None, nthread=None, horizon=17),
        sim=SimConfig(push=Push(force=(0.0, 40.0, 0.0), start_x=7.0)),
    )
    path = write_config(tmp_path / "config.toml", cfg)
    back = load_config(_Run, path)
    assert back == cfg
    assert back.controller.noise_knots is None
    assert isinstance(back.sim.push, Push)


def test_unknown_keys_and_bad_types_are_refused(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[controller]\nhorizon = 'forty'\n")
    with pytest.raises(ValueError, match="controller.horizon"):
        load_config(_Run, p)
    p.write_text("[controller]\nhorizn = 40\n")
    with pytest.raises(ValueError, match="unknown config key"):
        load_config(_Run, p)
    with pytest.raises(FileNotFoundError):
        load_config(_Run, tmp_path / "missing.toml")


def test_a_partial_table_keeps_the_parent_fields_default(tmp_path):
    """A training config's controller defaults to the training internal step; a
    ``[controller]`` table that sets one key must keep it (it once fell back to a
    plain ``ControllerConfig()``'s 5 ms), down to nested tables."""
    from gcmpc.diablo.training import TRAIN_MODEL_DT, DiabloTrainConfig

    default = DiabloTrainConfig(task="flat").controller
    assert default.model_dt == TRAIN_MODEL_DT != ControllerConfig().model_dt
    p = tmp_path / "c.toml"
    p.write_text(
        'task = "flat"\n[controller]\nhorizon = 33\n[controller.cost]\nw_v = 2.0\n'
    )
    cfg = load_config(DiabloTrainConfig, p)
    assert cfg.controller.horizon == 33 and cfg.controller.cost.w_v == 2.0
    assert cfg.controller.model_dt == TRAIN_MODEL_DT
    assert cfg.controller.cost.w_w == default.cost.w_w
    # the same keys without the table: the parent's default as it is
    p.write_text('task = "flat"\n')
    assert load_config(DiabloTrainConfig, p).controller == default


def test_atomic_write_has_normal_permissions(tmp_path):
    p = tmp_path / "x.txt"
    atomic_write_text(p, "hi")
    assert p.read_text() == "hi"
    umask = os.umask(0)
    os.umask(umask)
    assert (p.stat().st_mode & 0o777) == (0o666 & ~umask)
    assert [f.name for f in tmp_path.iterdir()] == ["x.txt"]
