"""What a result was computed on, written next to it.

Lock-step runs repeat bit for bit on one machine, not across machines: NumPy picks
its SIMD kernels (and OpenBLAS its GEMM kernels) at run time from the CPU's
instruction sets, the kernels round the last bit differently, and a closed loop
of MPPI can amplify that into another trajectory within a second
(``docs/design.md``, "Repeatable runs"). So every report says which kernels ran:
:func:`describe` is the one description of the machine that ``gcmpc track``,
``gcmpc bench`` and ``gcmpc reproduce`` write.
"""

from __future__ import annotations

import os
import platform

import mujoco
import numpy as np

__all__ = ["STOLEN_NOTICE", "CpuClock", "cpu_name", "describe", "numpy_simd"]


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def numpy_simd() -> list[str]:
    """The SIMD targets NumPy dispatches to on this machine (as ``numpy.show_runtime``
    lists them under "found": the CPU's, less any that ``NPY_DISABLE_CPU_FEATURES``
    turned off); empty where this NumPy does not say."""
    try:
        from numpy._core._multiarray_umath import (  # type: ignore[attr-defined]
            __cpu_dispatch__,
            __cpu_features__,
        )
    except ImportError:  # a NumPy without these internals
        return []
    return [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]


def describe() -> dict:
    """The machine and the numerical stack a result was computed with."""
    return {
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numpy_simd": numpy_simd(),
        "mujoco": mujoco.__version__,
        "env": {
            k: os.environ[k]
            for k in ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE")
            if k in os.environ
        },
    }


#: the stolen share of CPU time from which ``gcmpc track`` says that its timings
#: include the hypervisor's stalls (real-time runs at 0-2.7 % stolen kept their
#: late commands under 1 %, not all runs above: ``docs/realtime.md``)
STOLEN_NOTICE = 0.01


class CpuClock:
    """The share of the machine's CPU time that its hypervisor gave to others
    (*steal*) between :meth:`start` and :meth:`share`, from ``/proc/stat``.

    On a virtual machine a stolen tick is time a thread wanted to run and could
    not: the jitter of every timing taken meanwhile. ``share`` is None where the
    kernel does not say (not Linux, or no steal column).
    """

    def __init__(self, stat: str = "/proc/stat") -> None:
        self._stat = stat
        self._start = self._read()

    def _read(self) -> tuple[int, int] | None:
        try:
            with open(self._stat) as f:
                fields = f.readline().split()
        except OSError:
            return None
        # cpu user nice system idle iowait irq softirq steal [guest guest_nice]
        if len(fields) < 9 or fields[0] != "cpu":
            return None
        try:
            ticks = [int(v) for v in fields[1:9]]
        except ValueError:
            return None
        return ticks[7], sum(ticks)

    def start(self) -> None:
        self._start = self._read()

    def share(self) -> float | None:
        """Stolen ticks over all ticks since :meth:`start` (or construction)."""
        now = self._read()
        if now is None or self._start is None or now[1] <= self._start[1]:
            return None
        return (now[0] - self._start[0]) / (now[1] - self._start[1])
