"""A training run's directory: its files, the lock, saving, resuming, the curve.

One run lives in one directory::

    config.toml          the resolved settings (written on every start)
    training_state.pt    everything a resumed run needs (the source of truth)
    value.npz            the current value checkpoint
    train_log.jsonl      one row per finished episode
    eval_log.jsonl       periodic grid evaluations, if any
    learning_curve.png   reward per episode (and the evaluations)
    tensorboard/         per-episode scalars for TensorBoard, if asked for
                         (:class:`TensorBoardLog`)

Each file is written atomically, the training state first; Ctrl-C and SIGTERM are
held back while they are written, so an interrupted run loses at most the episode
in flight.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gcmpc.config import atomic_write_text
from gcmpc.value import save_checkpoint, save_training_state

if TYPE_CHECKING:
    from gcmpc.train import Trainer

#: Files of a run directory.
CONFIG_FILE = "config.toml"
STATE_FILE = "training_state.pt"
VALUE_FILE = "value.npz"
LOG_FILE = "train_log.jsonl"
EVAL_LOG_FILE = "eval_log.jsonl"
CURVE_FILE = "learning_curve.png"
LOCK_FILE = ".lock"
TENSORBOARD_DIR = "tensorboard"

#: Config keys that may differ when a run is resumed (everything else must match).
RESUMABLE_KEYS = frozenset(
    {"episodes", "eval_every", "eval_points", "eval_episode_s", "eval_workers"}
)


class ConfigConflictError(ValueError):
    """A run is resumed with settings that differ from the saved ones."""


def config_conflicts(
    saved: dict,
    current: dict,
    *,
    defaults: dict | None = None,
    prefix: str = "",
) -> list[str]:
    """``key: saved -> current`` for every differing key outside RESUMABLE_KEYS.

    A key the saved config lacks (a setting added since the run was saved) counts
    as its value in ``defaults`` (the config class's defaults, which keep what the
    code did before the setting existed), so an old run resumes unless the
    setting is changed from its default.
    """
    out = []
    defaults = defaults or {}
    for k in sorted(set(saved) | set(current)):
        if not prefix and k in RESUMABLE_KEYS:
            continue
        a, b = saved.get(k, defaults.get(k)), current.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            d = defaults.get(k)
            out += config_conflicts(
                a,
                b,
                defaults=d if isinstance(d, dict) else None,
                prefix=f"{prefix}{k}.",
            )
        elif a != b and not (isinstance(a, list) and list(a) == list(b or [])):
            out.append(f"{prefix}{k}: {a!r} (saved) vs {b!r} (now)")
    return out


@contextlib.contextmanager
def _handling(handler, *sigs: signal.Signals) -> Iterator[None]:
    """``handler`` for the signals ``sigs`` while the block runs, the handlers
    before it restored after (main thread only: Python takes signal handlers
    there alone; elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, handler) for s in sigs}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def defer_sigint() -> Iterator[None]:
    """Hold Ctrl-C (and SIGTERM) back while the block runs (main thread only), then
    raise KeyboardInterrupt."""
    hit: list[bool] = []
    with _handling(lambda *_: hit.append(True), signal.SIGINT, signal.SIGTERM):
        yield
    if hit:
        raise KeyboardInterrupt


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def sigterm_interrupts() -> contextlib.AbstractContextManager[None]:
    """Inside the block, SIGTERM (``kill``) raises KeyboardInterrupt as Ctrl-C
    does, so that a long job stops the same way either way; the handler before
    it is restored on exit (main thread only; elsewhere nothing changes)."""
    return _handling(_interrupt, signal.SIGTERM)


def save_run(trainer: Trainer, out: Path) -> None:
    """Training state, value checkpoint, logs and the learning curve, each atomic.

    The training state is written first and is the source of truth on resume; a
    Ctrl-C or SIGTERM meanwhile waits until all of them are written.
    """
    with defer_sigint():
        save_training_state(out / STATE_FILE, trainer.state_dict())
        save_checkpoint(out / VALUE_FILE, trainer.net, trainer.metadata())
        atomic_write_text(
            out / LOG_FILE, "".join(json.dumps(r) + "\n" for r in trainer.log)
        )
        if trainer.eval_log:
            atomic_write_text(
                out / EVAL_LOG_FILE,
                "".join(json.dumps(r) + "\n" for r in trainer.eval_log),
            )
        # the curve too: a stop that lands in the plotting library's first use
        # (an extension module's import, e.g. the Agg renderer's) fails as an
        # ImportError, not as the stop
        plot_learning_curve(trainer.log, out / CURVE_FILE, eval_log=trainer.eval_log)


def rolling_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` entries: (n,)."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return x
    c = np.cumsum(np.insert(x, 0, 0.0))
    n = np.arange(1, x.size + 1)
    lo = np.maximum(0, n - window)
    return (c[n] - c[lo]) / (n - lo)


def plot_learning_curve(
    log: list[dict], path: Path, *, eval_log: list[dict] | None = None, window: int = 10
) -> None:
    """Reward per episode with a rolling mean (and grid evaluations), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = np.array([r["episode"] for r in log])
    rew = np.array([r["reward"] for r in log])
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if ep.size:
        ax.plot(ep, rew, lw=0.8, alpha=0.5, label="episode")
        ax.plot(ep, rolling_mean(rew, window), lw=2, label=f"rolling mean ({window})")
    if eval_log:
        ax.plot(
            [r["episode"] for r in eval_log],
            [r["mean_reward"] for r in eval_log],
            "o-",
            label="grid evaluation",
        )
    ax.set_xlabel("episode")
    ax.set_ylabel("cumulative reward")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)


@contextlib.contextmanager
def run_lock(out: Path) -> Iterator[None]:
    """An exclusive lock on the run directory (one training process at a time)."""
    import fcntl

    with open(out / LOCK_FILE, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ValueError(
                f"another process is training in {out}; wait for it or stop it first"
            ) from None
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


class TensorBoardLog:
    """Per-episode scalars of a training run, for TensorBoard, in
    ``<run dir>/tensorboard/`` (an ``on_episode`` callback of
    :func:`gcmpc.train.train`; needs ``pip install "gcmpc[tensorboard]"``).

    Each finished episode's log row becomes these scalars, step = the episode
    index: ``train/reward``, ``train/loss`` (only episodes with an update),
    ``train/falls`` (falls so far, this episode included), ``train/length_s``,
    ``train/wall_s``, ``train/update_wall_s`` and ``train/buffer`` (entries in the
    replay buffer), as float32 (TensorBoard's scalar type).

    The writer is opened at the first row it gets, i.e. inside the run's lock, with
    ``purge_step`` = that row's episode (the first episode this process runs), so
    on ``--resume`` TensorBoard drops whatever an earlier process logged from that
    episode on and the curves continue without duplicates; the falls count starts
    from the run's ``train_log.jsonl``. Each process writes its own event file;
    events are flushed after every episode.

    Raises:
        ImportError: tensorboardX is not installed (the message says how to).
    """

    TAGS = (
        "train/reward",
        "train/loss",
        "train/falls",
        "train/length_s",
        "train/wall_s",
        "train/update_wall_s",
        "train/buffer",
    )

    def __init__(self, run_dir: str | os.PathLike) -> None:
        try:
            from tensorboardX import SummaryWriter
        except ImportError as exc:
            raise ImportError(
                "--tensorboard needs the tensorboardX package; install it with "
                'pip install "gcmpc[tensorboard]"'
            ) from exc
        self._writer_cls = SummaryWriter
        self.run_dir = Path(run_dir)
        self.logdir = self.run_dir / TENSORBOARD_DIR
        self._writer: Any = None
        self.first_step: int | None = None
        self.falls = 0

    def _open(self, first: int) -> None:
        self.first_step = first
        log = self.run_dir / LOG_FILE
        rows = []
        if first > 0 and log.is_file():
            rows = [json.loads(x) for x in log.read_text().splitlines() if x.strip()]
        self.falls = sum(int(bool(r["fell"])) for r in rows if r["episode"] < first)
        self._writer = self._writer_cls(
            logdir=str(self.logdir),
            purge_step=first,
            flush_secs=10,
            # tensorboardX names files by the second; two processes in one second
            # would share (and truncate) a file without this
            filename_suffix=f".{time.time_ns()}",
        )

    @staticmethod
    def scalars(row: dict, falls: int) -> dict[str, float]:
        """Tag -> value of one episode's log row (``falls``: the cumulative count)."""
        out = {"train/reward": float(row["reward"])}
        if row.get("loss") is not None:
            out["train/loss"] = float(row["loss"])
        out["train/falls"] = float(falls)
        out["train/length_s"] = float(row["length_s"])
        out["train/wall_s"] = float(row["wall_s"])
        out["train/update_wall_s"] = float(row["update_wall_s"])
        out["train/buffer"] = float(row["buffer"])
        return out

    def __call__(self, row: dict) -> None:
        step = int(row["episode"])
        if self._writer is None:
            self._open(step)
        self.falls += int(bool(row["fell"]))
        for tag, value in self.scalars(row, self.falls).items():
            self._writer.add_scalar(tag, value, step)
        self._writer.flush()

    def close(self) -> None:
        """Write out what is pending and close the event file (idempotent)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
