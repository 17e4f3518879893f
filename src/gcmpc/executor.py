"""Where trials run: local processes or a Ray cluster, behind one interface.

An experiment is a list of independent trials (one closed-loop episode each). An
:class:`Executor` maps a module-level function over them and returns the results
in the order of the inputs, whichever worker finished first:

- :class:`LocalExecutor`: the calling process (``workers=1``) or a pool of spawned
  processes (``ProcessPoolExecutor``, spawn start method: the parent may hold torch
  and MuJoCo thread pools);
- :class:`RayExecutor`: Ray tasks on a local Ray instance (``"local"``) or on a
  running cluster (``"ray://host:10001"`` or ``"host:6379"``), so that a lab can
  spread hundreds of trials over many machines. Install it with
  ``pip install 'gcmpc[ray]'``.

Each trial carries its own seed and runs single-threaded, so a result does not
depend on the executor, the worker count or the order trials finish in. On a
cluster, every node needs gcmpc installed and the checkpoint paths readable (a
shared filesystem, or the same checkout on every node).

Spawned workers re-import the caller's main module: a script that maps over more
than one local worker needs the usual ``if __name__ == "__main__":`` guard (the
``gcmpc`` command has it).
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Protocol, TypeVar

T = TypeVar("T")
R = TypeVar("R")

#: ``on_result(index, result)``: called as each trial finishes (progress bars)
OnResult = Callable[[int, Any], None]


class Executor(Protocol):
    """Runs ``fn`` over items; results in input order."""

    name: str

    def map(
        self,
        fn: Callable[[T], R],
        items: Sequence[T],
        *,
        on_result: OnResult | None = None,
    ) -> list[R]: ...

    def close(self) -> None: ...


class _Closing:
    """``with executor:`` closes it on the way out."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LocalExecutor(_Closing):
    """Trials in this process (``workers=1``) or in spawned worker processes.

    Args:
        workers: processes; None: ``os.cpu_count()``. A map over fewer items than
            workers starts only as many processes as items; one item or one worker
            runs in the calling process.
    """

    def __init__(self, workers: int | None = None) -> None:
        n = int(workers) if workers is not None else (os.cpu_count() or 1)
        if n < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = n
        self.name = f"local ({n} process{'es' if n > 1 else ''})"

    def map(
        self,
        fn: Callable[[T], R],
        items: Sequence[T],
        *,
        on_result: OnResult | None = None,
    ) -> list[R]:
        items = list(items)
        n = min(self.workers, len(items))
        if n <= 1:
            out = []
            for i, item in enumerate(items):
                out.append(fn(item))
                if on_result is not None:
                    on_result(i, out[-1])
            return out
        results: list[Any] = [None] * len(items)
        ctx = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx)
        try:
            pending = {pool.submit(fn, item): i for i, item in enumerate(items)}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    i = pending.pop(fut)
                    results[i] = fut.result()
                    if on_result is not None:
                        on_result(i, results[i])
        except BaseException:
            # an interrupt or a failed trial: stop the running trials now instead
            # of waiting for them (they may take minutes), and leave no workers
            pool.shutdown(wait=False, cancel_futures=True)
            # the pool may still be starting a worker: repeat until none is left
            deadline = time.monotonic() + 10.0
            while (children := multiprocessing.active_children()) and (
                time.monotonic() < deadline
            ):
                for child in children:
                    child.terminate()
                for child in children:
                    child.join(timeout=1.0)
            raise
        pool.shutdown(wait=True)
        return results

    def close(self) -> None:
        pass


def _call(fn: Callable[[T], R], item: T) -> R:
    return fn(item)


class RayExecutor(_Closing):
    """Trials as Ray tasks, one CPU each.

    Args:
        address: ``"local"`` starts a Ray instance on this machine (stopped again by
            :meth:`close`); anything else is passed to ``ray.init(address=...)``,
            e.g. ``"auto"``, ``"host:6379"`` or ``"ray://host:10001"``.
        num_cpus: CPUs of a local instance (None: all); ignored for a cluster.
        runtime_env: Ray's ``runtime_env`` (e.g. ``{"working_dir": "."}`` to ship
            a checkout to the nodes).

    Raises:
        ValueError: Ray is not installed, or it cannot connect to ``address``.
    """

    def __init__(
        self,
        address: str = "local",
        *,
        num_cpus: int | None = None,
        runtime_env: dict | None = None,
    ) -> None:
        try:
            import ray
        except ImportError:
            raise ValueError(
                "--ray needs Ray: pip install 'gcmpc[ray]' (or pip install ray)"
            ) from None
        self._ray = ray
        self.address = address
        self._owns = False
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if runtime_env is not None:
            kwargs["runtime_env"] = runtime_env
        if not ray.is_initialized():
            try:
                if address == "local":
                    ray.init(num_cpus=num_cpus, **kwargs)
                else:
                    ray.init(address=address, **kwargs)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise ValueError(f"cannot start Ray at {address!r}: {exc}") from exc
            self._owns = True
        self._remote = ray.remote(num_cpus=1, max_retries=0)(_call)
        self.name = f"ray ({address})"

    def map(
        self,
        fn: Callable[[T], R],
        items: Sequence[T],
        *,
        on_result: OnResult | None = None,
    ) -> list[R]:
        ray = self._ray
        fn_ref = ray.put(fn)
        refs = [self._remote.remote(fn_ref, item) for item in items]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list[Any] = [None] * len(refs)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                i = index[ref]
                results[i] = ray.get(ref)
                if on_result is not None:
                    on_result(i, results[i])
        return results

    def close(self) -> None:
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()
        self._owns = False


def make_executor(
    *, ray: str | None = None, workers: int | None = None
) -> LocalExecutor | RayExecutor:
    """The executor for the CLI flags: ``--ray ADDRESS|local`` or local processes
    (``--workers``; for a local Ray instance it is the CPU count)."""
    if ray:
        return RayExecutor(ray, num_cpus=workers if ray == "local" else None)
    return LocalExecutor(workers)


__all__ = ["Executor", "LocalExecutor", "RayExecutor", "make_executor"]
