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

import contextlib
import ctypes
import functools
import os
import platform
from collections.abc import Iterator
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

__all__ = [
    "FIFO_PRIORITIES",
    "STOLEN_NOTICE",
    "CpuClock",
    "check_fifo_priority",
    "cpu_name",
    "describe",
    "fifo_scheduling",
    "mujoco_timers",
    "numpy_simd",
    "pin_plan",
    "rollout_pool",
    "scheduling",
]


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


@functools.cache
def _timer_slot() -> tuple[ctypes.c_void_p, int | None] | None:
    """MuJoCo's global ``mjcb_time`` (the clock its stage timers read) in the
    library the bindings loaded, and the clock found there the first time: the
    bindings' own (MuJoCo 4), or None. None where the library or the symbol is
    not found."""
    here = Path(mujoco.__file__).parent
    for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll"):
        for path in sorted(here.glob(pattern)):
            try:
                slot = ctypes.c_void_p.in_dll(ctypes.CDLL(str(path)), "mjcb_time")
            except (OSError, ValueError):
                continue
            return slot, slot.value
    return None


def mujoco_timers(enabled: bool | None = None) -> bool | None:
    """MuJoCo's per-stage timers (``mjData.timer``), for the whole process.

    MuJoCo times each stage of a step (kinematics, collision, the solver, ...)
    with the clock in its global ``mjcb_time``; the Python bindings of MuJoCo 4
    set one at import, so every step reads the clock about 30 times, whether or
    not anyone reads the timers. Off, the timers count calls but no time, and a
    step of the Diablo's surrogate costs about a tenth less (0.894 x,
    ``docs/realtime.md``, "MuJoCo's stage timers"); the physics is the same bit
    for bit.
    :class:`gcmpc.mppi.MPPI` turns them off when it is built; turn them back on
    with ``mujoco_timers(True)`` to profile MuJoCo's stages. A clock of the
    user's own (``mujoco.set_mjcb_time(f)``) is never replaced. Switch them while
    no other thread is stepping MuJoCo (a step reads the clock's global as it
    goes); the first MPPI of a process does it before its first rollout.

    Args:
        enabled: False: off; True: the bindings' clock back; None: only report.

    Returns:
        Whether they were on before the call; None where this MuJoCo's
        ``mjcb_time`` is not found (nothing is changed then).
    """
    found = _timer_slot()
    if found is None:
        return None
    slot, default = found
    was = slot.value is not None
    if enabled is None or mujoco.get_mjcb_time() is not None:
        return was
    # written only when it changes: MuJoCo reads the global unguarded in every
    # step, so turn the timers off while no other thread is stepping
    if not enabled and was:
        slot.value = None
    elif enabled and not was and default is not None:
        slot.value = default
    return was


def describe() -> dict:
    """The machine and the numerical stack a result was computed with
    (``mujoco_timers``: whether MuJoCo's stage timers are on in this process at
    the time, :func:`mujoco_timers`; ``scheduling``: the calling thread's
    scheduling class then, :func:`scheduling`)."""
    return {
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numpy_simd": numpy_simd(),
        "mujoco": mujoco.__version__,
        "mujoco_timers": mujoco_timers(),
        "scheduling": scheduling(),
        "env": {
            k: os.environ[k]
            for k in ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE")
            if k in os.environ
        },
    }


#: the priorities Linux's SCHED_FIFO takes (``sched_get_priority_min/max``)
FIFO_PRIORITIES = (1, 99)


def check_fifo_priority(name: str, value: object) -> int | None:
    """``value`` if it is None (the default scheduling class) or a whole number in
    :data:`FIFO_PRIORITIES`."""
    lo, hi = FIFO_PRIORITIES
    if value is not None and (
        isinstance(value, bool)
        or not isinstance(value, (int, np.integer))
        or not lo <= value <= hi
    ):
        raise ValueError(
            f"{name} must be a whole number in [{lo}, {hi}] (a SCHED_FIFO "
            f"priority) or unset (the default class), got {value!r}."
        )
    return None if value is None else int(value)


_POLICIES = {
    getattr(os, k): k[6:].lower()
    for k in ("SCHED_OTHER", "SCHED_BATCH", "SCHED_IDLE", "SCHED_FIFO", "SCHED_RR")
    if hasattr(os, k)
}


def scheduling() -> str:
    """The calling thread's scheduling class: "other" (Linux's default), "fifo 50"
    (a real-time class with its priority), ...; "" where the OS does not say."""
    if not hasattr(os, "sched_getscheduler"):
        return ""
    policy = os.sched_getscheduler(0)
    name = _POLICIES.get(policy, str(policy))
    if name in ("fifo", "rr"):
        name += f" {os.sched_getparam(0).sched_priority}"
    return name


@contextlib.contextmanager
def fifo_scheduling(priority: int | None) -> Iterator[None]:
    """Run the block with the calling thread in Linux's real-time class SCHED_FIFO
    at ``priority`` (:data:`FIFO_PRIORITIES`), and put its class before back
    after. Threads started inside the block inherit the class (MuJoCo's rollout
    pool, made with the controller); None changes nothing.

    Measured on a 2-core virtual machine (``docs/realtime.md``, "The real-time
    class"): real-time runs got 15-50 % more rollouts a cycle under it. It needs
    the permission to: root, ``CAP_SYS_NICE``, or a real-time priority limit
    (``ulimit -r``) of at least ``priority``."""
    priority = check_fifo_priority("sched_priority", priority)
    if priority is None:
        yield
        return
    if not hasattr(os, "sched_setscheduler"):
        raise ValueError(
            "sched_priority: SCHED_FIFO is Linux's; leave it unset on this system"
        )
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise PermissionError(
            f"sched_priority = {priority}: this process may not use the real-time "
            f"class SCHED_FIFO; run it as root, give its Python CAP_SYS_NICE, or "
            f"raise its real-time priority limit (ulimit -r {priority}); or leave "
            f"sched_priority unset"
        ) from None
    try:
        yield
    finally:
        os.sched_setscheduler(0, *before)


def pin_plan(nthread: int, cpus: set[int] | frozenset[int]) -> list[int] | None:
    """The CPU each of a rollout pool's ``nthread`` threads is pinned to, in
    order, where the process may run on ``cpus``: one thread to each CPU in turn
    where the pool has a thread for every one of them (the controller has the
    machine to itself, as ``nthread=None``, all cores, says); None (leave the
    threads to the OS) where it has fewer, as in episodes run side by side on one
    thread each, which would all land on the same CPU, or where there is one CPU."""
    order = sorted(cpus)
    if len(order) < 2 or nthread < len(order):
        return None
    return [order[i % len(order)] for i in range(nthread)]


def _threads() -> set[int]:
    """The thread ids of this process (Linux's ``/proc/self/task``)."""
    return {int(t) for t in os.listdir("/proc/self/task")}


def rollout_pool(
    nthread: int, *, pin: bool = False
) -> tuple[mj_rollout.Rollout, list[int]]:
    """MuJoCo's rollout thread pool of ``nthread`` threads; with ``pin``, each of
    its threads pinned to a CPU of its own as :func:`pin_plan` says (Linux; where
    the OS cannot pin threads, or the plan is None, the pool as it comes), and
    the CPUs its threads were pinned to, in order (empty: none).

    Measured on a 2-core virtual machine (``docs/realtime.md``, "The pool's
    threads, one to each core"): real-time runs got more rollouts a cycle and
    fewer late commands with the threads pinned, like the real-time class of
    :func:`fifo_scheduling` but without its permission."""
    plan = None
    if pin and hasattr(os, "sched_setaffinity") and os.path.isdir("/proc/self/task"):
        plan = pin_plan(nthread, os.sched_getaffinity(0))
    if plan is None:
        return mj_rollout.Rollout(nthread=nthread), []
    before = _threads()
    pool = mj_rollout.Rollout(nthread=nthread)
    new = sorted(_threads() - before)
    if len(new) != nthread:  # another thread started meanwhile: leave them all
        return pool, []
    for tid, cpu in zip(new, plan, strict=True):
        os.sched_setaffinity(tid, {cpu})
    return pool, plan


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
