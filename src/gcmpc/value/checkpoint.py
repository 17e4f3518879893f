"""Value checkpoints and training states on disk.

- :func:`save_checkpoint` / :func:`load_checkpoint`: one ``.npz`` with the net's
  plain arrays (:mod:`gcmpc.value.arrays`) and a JSON metadata string; read with
  ``allow_pickle=False``, so never unpickled. Loading as a :class:`NumpyValue`
  (``numpy=True``) does not import torch.
- :func:`save_training_state` / :func:`load_training_state`: the full resume state
  of a training run (``torch.save`` / ``torch.load(weights_only=True)``); torch is
  imported when they are called.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import gcmpc
from gcmpc.config import atomic_write_bytes, to_dict
from gcmpc.value.arrays import parse_arrays
from gcmpc.value.numpy_value import NumpyValue

if TYPE_CHECKING:
    from gcmpc.value.network import ValueNet

CHECKPOINT_FORMAT = "gcmpc-value"
CHECKPOINT_VERSION = 1
TRAINING_STATE_FORMAT = "gcmpc-value-training-state"
TRAINING_STATE_VERSION = 1

#: Metadata keys every checkpoint must carry (see :func:`checkpoint_metadata`).
REQUIRED_METADATA = ("robot", "task", "obs_layout", "goal_layout")

#: Name of the 0-d unicode array holding the JSON metadata in a checkpoint.
METADATA_KEY = "metadata_json"


# ------------------------------------------------------------------- checkpoints


def checkpoint_metadata(
    *,
    robot: str,
    task: str,
    obs_layout: Sequence[str],
    goal_layout: Sequence[str],
    goal_ranges: Sequence[Sequence[float]],
    horizon: int,
    model_dt: float,
    control_period: float,
    gamma: float,
    train_config: Any,
    **extra: Any,
) -> dict[str, Any]:
    """The metadata dict a training run stores with its checkpoint.

    Args:
        robot: "diablo".
        task: "flat" or "slope".
        obs_layout: names of the observation entries, in order (20 for Diablo).
        goal_layout: names of the goal entries (["v", "w"] or
            ["v", "w", "alpha_deg"]).
        goal_ranges: [low, high] per goal entry, the training distribution.
        horizon: MPC horizon H in control steps.
        model_dt: internal model timestep (s).
        control_period: MPC control period (s).
        gamma: discount factor.
        train_config: the resolved training config (a dataclass or a dict).
        **extra: further JSON-serialisable fields, stored as given.
    """
    goal_ranges = [[float(lo), float(hi)] for lo, hi in goal_ranges]
    if len(goal_ranges) != len(goal_layout):
        raise ValueError(
            f"goal_ranges has {len(goal_ranges)} entries but goal_layout "
            f"{list(goal_layout)} has {len(goal_layout)}"
        )
    return {
        "robot": str(robot),
        "task": str(task),
        "obs_layout": [str(s) for s in obs_layout],
        "goal_layout": [str(s) for s in goal_layout],
        "goal_ranges": goal_ranges,
        "horizon": int(horizon),
        "model_dt": float(model_dt),
        "control_period": float(control_period),
        "gamma": float(gamma),
        "train_config": to_dict(train_config),
        **to_dict(extra),
    }


def save_checkpoint(
    path: str | os.PathLike, net: ValueNet, metadata: Mapping[str, Any]
) -> Path:
    """Write ``net`` and ``metadata`` to one ``.npz`` file, atomically.

    The file holds the arrays of :meth:`ValueNet.to_arrays` (``goal_dim`` among
    them) and ``metadata_json`` (a 0-d unicode array with the JSON metadata). The
    stored metadata adds ``format``, ``format_version``, ``package_version``,
    ``obs_dim``, ``goal_dim`` and ``hidden`` to the given fields. ``metadata`` must
    hold :data:`REQUIRED_METADATA`, with layouts whose lengths match the net.
    """
    path = Path(path)
    meta = dict(to_dict(dict(metadata)))
    problem = _metadata_problem(meta, net.obs_dim, net.goal_dim)
    if problem:
        raise ValueError(
            f"checkpoint {problem}; build the metadata with checkpoint_metadata()"
        )
    meta.update(
        format=CHECKPOINT_FORMAT,
        format_version=CHECKPOINT_VERSION,
        package_version=gcmpc.__version__,
        obs_dim=net.obs_dim,
        goal_dim=net.goal_dim,
        hidden=list(net.hidden),
    )
    atomic_write_bytes(path, _checkpoint_bytes(net.to_arrays(), meta))
    return path


#: the metadata key of a value's run settings: controller fields measured better
#: with the value than those of its training run, applied on top of them by the
#: robot's resolver (the Diablo's: ``gcmpc.diablo.values.trained_controller``)
RUN_SETTINGS_KEY = "run_controller"
#: the metadata key of the training observations' mean and std per feature
#: (``{"mean": [...], "std": [...]}``, written by ``gcmpc train``): the support a
#: guard (``ValueMPCConfig.support_z``) measures end states against
SUPPORT_KEY = "obs_support"


def training_support(meta: Mapping[str, Any]) -> dict | None:
    """A checkpoint's training support (:data:`SUPPORT_KEY`), None where it was
    written before training kept one."""
    return meta.get(SUPPORT_KEY)


#: metadata that describes the stored net and its file format: written by
#: :func:`save_checkpoint` only, never changed by :func:`update_metadata`
_FIXED_METADATA = (
    *REQUIRED_METADATA,
    "format",
    "format_version",
    "obs_dim",
    "goal_dim",
    "hidden",
)


def update_metadata(
    path: str | os.PathLike,
    changes: Mapping[str, Any],
    *,
    out: str | os.PathLike | None = None,
) -> Path:
    """Rewrite a checkpoint with its metadata changed and its weights as they are,
    atomically (to ``out``, or in place).

    ``changes`` maps metadata keys to their new JSON-serialisable values; a value of
    None removes the key. The keys that describe the net and the format
    (``robot``, ``task``, the layouts, dims, ``format``...) cannot be changed: a
    checkpoint for another task or observation is a new training run.
    """
    fixed = sorted(set(changes) & set(_FIXED_METADATA))
    if fixed:
        raise ValueError(
            f"checkpoint metadata {fixed} describe the trained net and cannot be "
            "changed; train a new value with gcmpc train"
        )
    arrays, meta = read_checkpoint(path)
    for key, value in to_dict(dict(changes)).items():
        if value is None:
            meta.pop(key, None)
        else:
            meta[key] = value
    target = Path(out) if out is not None else Path(path)
    atomic_write_bytes(target, _checkpoint_bytes(arrays, meta))
    return target


def _checkpoint_bytes(arrays: Mapping[str, np.ndarray], meta: Mapping) -> bytes:
    """The bytes of a checkpoint file of these arrays and metadata (the one
    serialisation, deterministic: the same arrays and metadata give the same
    bytes)."""
    arrays = dict(arrays)
    arrays[METADATA_KEY] = np.array(json.dumps(meta, sort_keys=True))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def value_digest(path: str | os.PathLike) -> str:
    """The SHA-256 (hex) of what a checkpoint's value is: its file's bytes as they
    would be without run settings (:data:`RUN_SETTINGS_KEY`). Storing, changing or
    removing run settings leaves it as it was, so that an episode cache and a
    report name the trained value by it, and its run settings by the controller
    they give; for a checkpoint without run settings it is the file's own digest."""
    arrays, meta = read_checkpoint(path)
    if RUN_SETTINGS_KEY in meta:
        meta.pop(RUN_SETTINGS_KEY)
        return hashlib.sha256(_checkpoint_bytes(arrays, meta)).hexdigest()
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _metadata_problem(meta: Mapping[str, Any], obs_dim: int, goal_dim: int) -> str:
    """What is wrong with checkpoint metadata for a net of these dims ("" if none)."""
    missing = [k for k in REQUIRED_METADATA if k not in meta]
    if missing:
        return f"metadata lacks {missing}"
    for key, dim_name, dim in (
        ("obs_layout", "obs_dim", obs_dim),
        ("goal_layout", "goal_dim", goal_dim),
    ):
        layout = meta[key]
        if not isinstance(layout, (list, tuple)):
            return f"metadata {key} is {layout!r}, not a list of names"
        if len(layout) != dim:
            return (
                f"{key} {list(layout)} has {len(layout)} names but the net's "
                f"{dim_name} is {dim}"
            )
    return ""


def _fmt_goal(layout: Any) -> str:
    if isinstance(layout, (list, tuple)):
        return "[" + ", ".join(str(s) for s in layout) + "]"
    return str(layout)


def _check_expect(
    path: Path, meta: Mapping[str, Any], expect: Mapping[str, Any]
) -> None:
    """Raise a ValueError naming every field of ``expect`` that ``meta`` differs in."""
    expect = json.loads(json.dumps(to_dict(dict(expect))))
    bad = [k for k, v in expect.items() if meta.get(k) != v]
    if not bad:
        return
    msgs = []
    goalish = {"task", "goal_layout", "goal_dim"}
    if goalish & set(bad):
        ck_task, ck_goal = meta.get("task"), _fmt_goal(meta.get("goal_layout"))
        if "goal_layout" in expect:
            run_goal = _fmt_goal(expect["goal_layout"])
        elif "goal_dim" in expect:
            run_goal = f"[{expect['goal_dim']} entries]"
        else:
            run_goal = ""
        run_task = expect.get("task")
        if run_task is not None and run_task != ck_task:
            run_goal = f" (goal {run_goal})" if run_goal else ""
            msgs.append(
                f"checkpoint {path} was trained for task {ck_task!r} (goal {ck_goal})"
                f" but this run's task is {run_task!r}{run_goal}; pass a {run_task} "
                f"checkpoint or --task {ck_task}"
            )
        else:
            msgs.append(
                f"checkpoint {path} was trained for task {ck_task!r} with goal "
                f"{ck_goal} but this run's goal is {run_goal}; pass a checkpoint "
                f"trained with this run's goal layout"
            )
    for k in bad:
        if k in goalish:
            continue
        if k not in meta:
            msgs.append(
                f"checkpoint {path} has no {k!r} (this run expects {expect[k]!r})"
            )
        else:
            msgs.append(
                f"checkpoint {path} has {k}={meta[k]!r} but this run expects "
                f"{expect[k]!r}"
            )
    raise ValueError("; ".join(msgs))


def read_checkpoint(
    path: str | os.PathLike, *, expect: Mapping[str, Any] | None = None
) -> tuple[dict[str, np.ndarray], dict]:
    """Read and check a checkpoint's arrays and metadata, building nothing (no torch).

    Arguments, checks and errors as :func:`load_checkpoint`.

    Returns:
        (arrays, metadata): the net's plain arrays (:mod:`gcmpc.value.arrays`) and
        the metadata dict.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"value checkpoint {path} does not exist")
    if not zipfile.is_zipfile(path):  # np.load would suggest unpickling it
        raise ValueError(
            f"value checkpoint {path} is corrupt or not a gcmpc value checkpoint "
            "(not an .npz archive; gcmpc train writes value.npz)"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop(METADATA_KEY)))
        if not isinstance(meta, dict):
            raise ValueError("its metadata is not a JSON object")
        if meta.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"format is {meta.get('format')!r}")
    except (ValueError, KeyError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(
            f"value checkpoint {path} is corrupt or not a gcmpc value checkpoint "
            f"({exc})"
        ) from exc
    if meta.get("format_version") != CHECKPOINT_VERSION:
        raise ValueError(
            f"value checkpoint {path} has format version "
            f"{meta.get('format_version')!r}; this gcmpc "
            f"({gcmpc.__version__}) reads version {CHECKPOINT_VERSION}"
        )
    try:
        net = parse_arrays(arrays)
        if (meta.get("obs_dim"), meta.get("goal_dim")) != (net.obs_dim, net.goal_dim):
            raise ValueError("metadata dims do not match the stored weights")
        problem = _metadata_problem(meta, net.obs_dim, net.goal_dim)
        if problem:
            raise ValueError(problem)
    except ValueError as exc:
        raise ValueError(
            f"value checkpoint {path} is corrupt ({exc}); write checkpoints with "
            f"gcmpc.value.save_checkpoint"
        ) from exc
    if expect:
        _check_expect(path, meta, expect)
    return arrays, meta


def load_checkpoint(
    path: str | os.PathLike,
    *,
    expect: Mapping[str, Any] | None = None,
    numpy: bool = False,
    max_batch: int = 64,
) -> tuple[ValueNet | NumpyValue, dict]:
    """Read a checkpoint written by :func:`save_checkpoint` (never unpickles).

    Args:
        path: the ``.npz`` file.
        expect: metadata fields this run needs, e.g. ``{"robot": "diablo", "task":
            "flat", "goal_layout": ["v", "w"], "obs_dim": 20}``; any field that
            differs is refused with a ValueError naming it.
        numpy: return a :class:`NumpyValue` (with ``max_batch`` rows; torch is not
            imported) instead of a :class:`ValueNet` (in eval mode; imports torch).

    Returns:
        (net, metadata).

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is corrupt or not a value checkpoint, or it does not
            match ``expect``.
    """
    arrays, meta = read_checkpoint(path, expect=expect)
    if numpy:
        return NumpyValue.from_arrays(arrays, max_batch=max_batch), meta
    from gcmpc.value.network import ValueNet

    return ValueNet.from_arrays(arrays).eval(), meta


# ---------------------------------------------------------------- training state


def _to_torch(obj: Any) -> Any:
    """``obj`` with every NumPy array (nested in dicts, lists, tuples) a tensor."""
    import torch

    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, Mapping):
        return {k: _to_torch(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_to_torch(v) for v in obj)
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def save_training_state(path: str | os.PathLike, state: Mapping[str, Any]) -> Path:
    """Write a resume state (nested dicts of tensors, arrays, scalars, strings).

    Format: ``torch.save`` of ``{"format", "format_version", "state"}`` into memory,
    then written atomically. NumPy arrays are stored as tensors (so that loading
    needs no NumPy globals); read them back with ``np.asarray``/``.numpy()``.
    Loading uses ``torch.load(weights_only=True)``, which refuses pickled code.
    """
    import torch

    path = Path(path)
    buf = io.BytesIO()
    torch.save(
        {
            "format": TRAINING_STATE_FORMAT,
            "format_version": TRAINING_STATE_VERSION,
            "package_version": gcmpc.__version__,
            "state": _to_torch(dict(state)),
        },
        buf,
    )
    atomic_write_bytes(path, buf.getvalue())
    return path


def load_training_state(path: str | os.PathLike) -> dict[str, Any]:
    """Read a state written by :func:`save_training_state` (weights_only load).

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is corrupt or not a gcmpc training state.
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"training state {path} does not exist")
    try:
        with open(path, "rb") as f:
            d = torch.load(f, map_location="cpu", weights_only=True)
        if not isinstance(d, dict) or d.get("format") != TRAINING_STATE_FORMAT:
            raise ValueError("not a gcmpc training state")
        if d.get("format_version") != TRAINING_STATE_VERSION:
            raise ValueError(f"format version {d.get('format_version')!r}")
    except (
        ValueError,
        RuntimeError,
        EOFError,
        OSError,
        pickle.UnpicklingError,
        zipfile.BadZipFile,
    ) as exc:
        raise ValueError(
            f"training state {path} is corrupt or not a gcmpc training state ({exc})"
        ) from exc
    return d["state"]
