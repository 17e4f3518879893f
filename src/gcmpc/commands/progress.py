"""Progress of a long job of episodes, on a terminal or in a log file.

On a terminal a tqdm bar; otherwise (``nohup``, a batch queue, CI) one plain line per
finished episode, at most every ``min_interval_s``, with the elapsed time and an
estimate of the time left from the episodes run so far in this process (episodes
reused from a cache count as done but not in the rate).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO

from tqdm import tqdm


def _minutes(s: float) -> str:
    return f"{s / 60:.1f} min"


class EpisodeProgress:
    """``progress(done, total)`` for :func:`gcmpc.experiments.reproduce.reproduce`
    and friends.

    Args:
        desc: what runs ("reproduce", "evaluate").
        file: where to write (stderr).
        tty: bar or lines; None asks ``file.isatty()``.
        enabled: False writes nothing.
        min_interval_s: least time between two plain lines (the last episode is
            always written).
        clock: seconds, monotonic (tests pass a fake).
    """

    def __init__(
        self,
        desc: str,
        *,
        file: TextIO | None = None,
        tty: bool | None = None,
        enabled: bool = True,
        min_interval_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.desc = desc
        self.file = file if file is not None else sys.stderr
        if tty is None:
            isatty = getattr(self.file, "isatty", None)
            tty = bool(isatty and isatty())
        self.enabled = enabled
        self.tty = tty
        self.min_interval_s = float(min_interval_s)
        self._clock = clock
        self._bar = (
            tqdm(desc=desc, unit="ep", file=self.file) if enabled and tty else None
        )
        self._t0: float | None = None
        self._done0 = 0
        self._last_line = -float("inf")
        self._last_done = -1
        self._what = ""

    def describe(self, what: str) -> None:
        """Name the part now running (the bar's label; a plain line's suffix)."""
        self._what = what
        if self._bar is not None:
            self._bar.set_description(f"{self.desc} {what}")

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.total = total
            self._bar.update(done - self._bar.n)
            return
        now = self._clock()
        if self._t0 is None:  # the first call: what is already done (cache)
            self._t0, self._done0 = now, done
            self.file.write(f"{self.desc}: {total} episode(s), {done} already done\n")
            self.file.flush()
            self._last_done = done
            return
        if done == self._last_done:
            return
        self._last_done = done
        if done < total and now - self._last_line < self.min_interval_s:
            return
        self._last_line = now
        elapsed = now - self._t0
        ran = done - self._done0
        line = f"{self.desc}: {done}/{total} episodes, {_minutes(elapsed)} elapsed"
        if 0 < ran and done < total:
            line += f", about {_minutes(elapsed / ran * (total - done))} left"
        if self._what:
            line += f" ({self._what})"
        self.file.write(line + "\n")
        self.file.flush()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
