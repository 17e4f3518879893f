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


def test_atomic_write_has_normal_permissions(tmp_path):
    p = tmp_path / "x.txt"
    atomic_write_text(p, "hi")
    assert p.read_text() == "hi"
    umask = os.umask(0)
    os.umask(umask)
    assert (p.stat().st_mode & 0o777) == (0o666 & ~umask)
    assert [f.name for f in tmp_path.iterdir()] == ["x.txt"]
