"""A noisy neighbour on demand: processes that take the CPU in bursts.

A shared or virtual machine lends its cores to others now and then (on a virtual
machine the kernel counts it as *stolen* time, ``gcmpc.machine.CpuClock``); its
timings then have a tail no code of ours causes. To measure how a real-time run
copes with that, reproducibly, this starts one process per core (``--procs``) that
spins for ``--burst-ms`` every ``--period-ms``, at a random phase each period so
that the bursts do not lock to the 10 ms control cycle:

    python benchmarks/neighbour.py --burst-ms 3 --period-ms 30 --seconds 60 &

or from Python, around any block of work::

    with Neighbour(burst_ms=3, period_ms=30):
        ...

The CPU share it takes is ``procs * burst / period`` of ``procs`` cores.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import random
import sys
import time


def _spin(burst_s: float, period_s: float, seed: int, stop) -> None:
    rng = random.Random(seed)
    while not stop.is_set():
        start = time.perf_counter() + rng.uniform(0.0, period_s - burst_s)
        time.sleep(max(0.0, start - time.perf_counter()))
        end = start + burst_s
        while time.perf_counter() < end:
            pass
        time.sleep(max(0.0, start + period_s - burst_s - time.perf_counter()))


class Neighbour:
    """``procs`` processes spinning ``burst_ms`` every ``period_ms`` while in use."""

    def __init__(
        self,
        burst_ms: float,
        period_ms: float,
        procs: int | None = None,
        seed: int = 0,
    ) -> None:
        if not 0 < burst_ms < period_ms:
            raise ValueError(
                f"need 0 < burst_ms < period_ms, got {burst_ms} and {period_ms}"
            )
        self.burst_s, self.period_s = burst_ms / 1e3, period_ms / 1e3
        self.procs = procs or os.cpu_count() or 1
        self.seed = seed
        self._stop = None
        self._workers: list = []

    def __enter__(self) -> Neighbour:
        ctx = mp.get_context("spawn")
        self._stop = ctx.Event()
        self._workers = [
            ctx.Process(
                target=_spin,
                args=(self.burst_s, self.period_s, self.seed + i, self._stop),
                daemon=True,
            )
            for i in range(self.procs)
        ]
        for w in self._workers:
            w.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        for w in self._workers:
            w.join(timeout=2.0)
            if w.is_alive():
                w.terminate()
        self._workers = []


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--burst-ms", type=float, default=3.0)
    ap.add_argument("--period-ms", type=float, default=30.0)
    ap.add_argument("--procs", type=int, default=None, help="default: one per core")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    with Neighbour(args.burst_ms, args.period_ms, args.procs, args.seed):
        time.sleep(args.seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
