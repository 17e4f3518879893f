"""``gcmpc train --tensorboard``: the event files hold the train_log.jsonl rows, and a
resumed run continues the same curves."""

from __future__ import annotations

import json
import shutil
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

from gcmpc.cli import main
from gcmpc.config import write_config
from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.training import DiabloTrainConfig
from gcmpc.rundir import LOG_FILE, STATE_FILE, TENSORBOARD_DIR, TensorBoardLog
from gcmpc.value import ValueTrainConfig

tbx = pytest.importorskip("tensorboardX")
from tensorboardX.crc32c import crc32c  # noqa: E402
from tensorboardX.proto import event_pb2  # noqa: E402

TAGS = {
    "train/reward": "reward",
    "train/loss": "loss",
    "train/length_s": "length_s",
    "train/wall_s": "wall_s",
    "train/update_wall_s": "update_wall_s",
    "train/buffer": "buffer",
}


def _masked_crc(data: bytes) -> int:
    x = crc32c(data) & 0xFFFFFFFF
    return (((x >> 15) | (x << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def read_events(logdir: Path) -> list[event_pb2.Event]:
    """Every event of every event file in ``logdir``, files in name order (as
    TensorBoard reads them), each TFRecord's checksums verified."""
    events = []
    files = sorted(logdir.glob("events.out.tfevents.*"))
    assert files, f"no event files in {logdir}"
    for f in files:
        data = f.read_bytes()
        pos = 0
        while pos < len(data):
            header = data[pos : pos + 8]
            (n,) = struct.unpack("<Q", header)
            (hcrc,) = struct.unpack("<I", data[pos + 8 : pos + 12])
            assert hcrc == _masked_crc(header)
            payload = data[pos + 12 : pos + 12 + n]
            (dcrc,) = struct.unpack("<I", data[pos + 12 + n : pos + 16 + n])
            assert dcrc == _masked_crc(payload)
            pos += 16 + n
            ev = event_pb2.Event()
            ev.ParseFromString(payload)
            events.append(ev)
    return events


def raw_scalars(events) -> dict[str, list[tuple[int, float]]]:
    out: dict[str, list[tuple[int, float]]] = {}
    for ev in events:
        for v in ev.summary.value:
            out.setdefault(v.tag, []).append((ev.step, v.simple_value))
    return out


def curves(events) -> dict[str, list[tuple[int, float]]]:
    """The scalars as TensorBoard shows them: a SessionLog START at step T (what
    ``purge_step`` writes) drops every earlier-read point with step >= T."""
    out: dict[str, list[tuple[int, float]]] = {}
    for ev in events:
        if ev.HasField("session_log") and ev.session_log.status == ev.session_log.START:
            for tag in out:
                out[tag] = [(s, x) for s, x in out[tag] if s < ev.step]
        for v in ev.summary.value:
            out.setdefault(v.tag, []).append((ev.step, v.simple_value))
    return out


def expected_curves(rows: list[dict]) -> dict[str, list[tuple[int, float]]]:
    """The scalars the log rows call for, as float32 (TensorBoard's scalar type)."""
    out: dict[str, list[tuple[int, float]]] = {}
    falls = 0
    for r in rows:
        falls += int(r["fell"])
        for tag, key in TAGS.items():
            if r[key] is not None:
                out.setdefault(tag, []).append((r["episode"], float(r[key])))
        out.setdefault("train/falls", []).append((r["episode"], float(falls)))
    return {t: [(s, float(np.float32(x))) for s, x in pts] for t, pts in out.items()}


def _rows(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / LOG_FILE).read_text().splitlines()]


def _tiny_config(path: Path, episodes: int) -> Path:
    cfg = DiabloTrainConfig(
        episodes=episodes,
        episode_s=0.3,
        buffer_size=200,
        controller=ControllerConfig(horizon=8, num_samples=6, nthread=1),
        value=ValueTrainConfig(batch_size=8, minibatches=2, fit_obs_norm_at=0),
    )
    return write_config(path, cfg)


def test_event_file_holds_the_log_rows(tmp_path, capsys):
    out = tmp_path / "run"
    cfg = _tiny_config(tmp_path / "cfg.toml", episodes=2)
    args = ["train", "--config", str(cfg), "--out", str(out), "--no-progress"]
    assert main([*args, "--tensorboard"]) == 0
    rows = _rows(out)
    assert [r["episode"] for r in rows] == [0, 1]
    assert any(r["loss"] is not None for r in rows)
    events = read_events(out / TENSORBOARD_DIR)
    assert events[0].file_version == "brain.Event:2"
    # the purge marker of a fresh run: START at step 0
    starts = [e.step for e in events if e.HasField("session_log")]
    assert starts == [0]
    got = raw_scalars(events)
    assert set(got) == set(TensorBoardLog.TAGS)
    assert got == expected_curves(rows)


def test_resume_continues_the_curves_without_duplicates(tmp_path):
    out = tmp_path / "run"
    cfg = _tiny_config(tmp_path / "cfg.toml", episodes=1)
    base = ["--out", str(out), "--no-progress", "--tensorboard"]
    assert main(["train", "--config", str(cfg), *base]) == 0
    backup = tmp_path / "backup"
    backup.mkdir()
    for name in (STATE_FILE, LOG_FILE):
        shutil.copy(out / name, backup / name)
    # a plain resume: one more episode, its points follow on
    assert main(["train", "--resume", "--episodes", "2", *base]) == 0
    first_log = _rows(out)
    tb = out / TENSORBOARD_DIR
    assert curves(read_events(tb)) == expected_curves(first_log)
    # the state goes back to episode 1 (as if episode 1 had been logged but its
    # state never saved): the resumed process runs episode 1 again, and its
    # purge_step hides the first process's points of it
    for name in (STATE_FILE, LOG_FILE):
        shutil.copy(backup / name, out / name)
    assert main(["train", "--resume", "--episodes", "3", *base]) == 0
    rows = _rows(out)
    assert [r["episode"] for r in rows] == [0, 1, 2]
    events = read_events(tb)
    assert len(list(tb.glob("events.out.tfevents.*"))) == 3
    assert [e.step for e in events if e.HasField("session_log")] == [0, 1, 1]
    raw = raw_scalars(events)
    assert [s for s, _ in raw["train/reward"]] == [0, 1, 1, 2]  # on disk: twice
    shown = curves(events)
    for tag, pts in shown.items():
        assert [s for s, _ in pts] == [0, 1, 2], tag  # continuous, no duplicate
    assert shown == expected_curves(rows)
    # the shown episode 1 is the re-run's (its wall time), not the first one's
    assert shown["train/wall_s"][1][1] == np.float32(rows[1]["wall_s"])
    assert rows[1]["wall_s"] != first_log[1]["wall_s"]


def test_falls_continue_from_the_log_on_resume(tmp_path):
    """The cumulative falls of a resumed run start from the earlier episodes."""

    def row(e, fell):
        return {
            "episode": e,
            "reward": -float(e),
            "fell": fell,
            "length_s": 1.0,
            "loss": None if e == 0 else 0.5,
            "wall_s": 2.0,
            "update_wall_s": 0.1,
            "buffer": 10 * e,
        }

    earlier = [row(0, True), row(1, False), row(2, True), row(3, True)]
    (tmp_path / LOG_FILE).write_text("".join(json.dumps(r) + "\n" for r in earlier))
    log = TensorBoardLog(tmp_path)
    log(row(3, False))  # episode 3 runs again: its earlier fall does not count
    log(row(4, True))
    log.close()
    shown = curves(read_events(tmp_path / TENSORBOARD_DIR))
    assert log.first_step == 3
    assert shown["train/falls"] == [(3, 2.0), (4, 3.0)]
    assert shown["train/loss"] == [(3, 0.5), (4, 0.5)]
    assert shown["train/buffer"] == [(3, 30.0), (4, 40.0)]


def test_missing_tensorboardx_is_a_clear_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "tensorboardX", None)
    out = tmp_path / "run"
    rc = main(["train", "--task", "flat", "--out", str(out), "--tensorboard"])
    assert rc == 2
    assert 'pip install "gcmpc[tensorboard]"' in capsys.readouterr().err
    assert not out.exists()  # refused before any training
