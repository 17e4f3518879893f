"""A folder of finished episodes, so that an interrupted ``gcmpc reproduce`` resumes.

Every episode of a reproduce run (a :class:`gcmpc.experiments.trials.Trial` or an
``(EvalSpec, point)`` grid job) is fully described by plain, frozen data and seeded
on its own, so its result depends only on that description, the value checkpoint's
bytes and the package version. :class:`EpisodeCache` stores each result under a
hash of exactly those, as JSON (NumPy arrays tagged with dtype and shape; floats
round-trip exactly). A rerun with the same ``--out`` loads the episodes it finds
and runs only the others; changing a setting, a checkpoint or the package version
changes the key, so a stale result is never reused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

import gcmpc
from gcmpc.config import RESOLVED_BEFORE_RUN, atomic_write_text, field_default
from gcmpc.value import value_digest

_ND = "__ndarray__"


def _encode(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return {_ND: x.tolist(), "dtype": str(x.dtype), "shape": list(x.shape)}
    if isinstance(x, dict):
        return {k: _encode(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_encode(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def _decode(x: Any) -> Any:
    if isinstance(x, dict):
        if _ND in x:
            return np.asarray(x[_ND], dtype=x["dtype"]).reshape(x["shape"])
        return {k: _decode(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_decode(v) for v in x]
    return x


def describe(x: Any) -> str:
    """A job's description for its key: ``repr``, except that a dataclass field
    at its default value is left out, and so is one that no run reads
    (:data:`gcmpc.config.RESOLVED_BEFORE_RUN`).

    So an option added later, whose default keeps the old behaviour, leaves the
    keys of the jobs that do not use it unchanged (their cached results stay
    valid), while any job that sets it gets a new key. The flip side: a change of
    a default, or of what a setting does, is invisible here and must come with a
    new package version (which is part of every key).
    """
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        parts = []
        for f in dataclasses.fields(x):
            if f.metadata.get(RESOLVED_BEFORE_RUN):
                continue  # the run reads what it was resolved into
            v = getattr(x, f.name)
            d = field_default(f)
            if d is dataclasses.MISSING or not _same(v, d):
                parts.append(f"{f.name}={describe(v)}")
        return f"{type(x).__name__}({', '.join(parts)})"
    if isinstance(x, tuple):
        return "(" + "".join(describe(v) + ", " for v in x) + ")"
    if isinstance(x, list):
        return "[" + ", ".join(describe(v) for v in x) + "]"
    if isinstance(x, dict):
        return "{" + ", ".join(f"{k!r}: {describe(v)}" for k, v in x.items()) + "}"
    return repr(x)


def _same(a: Any, b: Any) -> bool:
    if type(a) is not type(b):
        return False
    try:
        return bool(a == b)
    except (TypeError, ValueError):  # e.g. arrays
        return False


class EpisodeCache:
    """Results of finished episodes in ``folder`` (one JSON file each)."""

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._digests: dict[str, str] = {}
        self.hits = 0

    def key(self, item: Any) -> str:
        """A hash of the episode's description (:func:`describe`), its
        checkpoint's value (:func:`gcmpc.value.value_digest`: the file without its
        run settings, which the description's controller holds) and the package
        version."""
        spec = item[0] if isinstance(item, tuple) else item
        value = getattr(spec, "value_path", None)
        parts = [gcmpc.__version__, describe(item)]
        if value:
            if value not in self._digests:
                self._digests[value] = value_digest(value)
            parts.append(self._digests[value])
        return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:24]

    def path(self, item: Any) -> Path:
        return self.folder / f"{self.key(item)}.json"

    def get(self, item: Any) -> dict | None:
        """The stored result of ``item``, or None (also for an unreadable file,
        which is then run again)."""
        p = self.path(item)
        if not p.is_file():
            return None
        try:
            result = _decode(json.loads(p.read_text()))
        except (OSError, ValueError):
            return None
        self.hits += 1
        return result

    def put(self, item: Any, result: dict) -> None:
        """Store ``result`` atomically."""
        atomic_write_text(self.path(item), json.dumps(_encode(result)))


__all__ = ["EpisodeCache"]
