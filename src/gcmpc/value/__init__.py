"""The goal-conditioned terminal value V(o, g): its torch net, its torch-free fast
forward, training pieces and checkpoints.

Paper: Table "Neural Network Parameters" (2 hidden layers x 100 units, ReLU, Adam
lr 1e-3, replay buffer 3000, minibatch 32, 64 minibatches per update) and Eqs.
train_value / train_update. The training loop itself (Algorithm 1) lives in
``gcmpc.train``; this package provides what it needs:

- :mod:`~gcmpc.value.network`: :class:`ValueNet`, the torch MLP with fixed input and
  output normalisation buffers (the exact maps are in that module's docstring).
- :mod:`~gcmpc.value.numpy_value`: :class:`NumpyValue`, the same function as NumPy
  matmuls into preallocated buffers, for the MPPI hot path; built from a ValueNet or
  from a checkpoint's plain arrays (:mod:`~gcmpc.value.arrays`) without torch.
- :mod:`~gcmpc.value.buffer`: :class:`ReplayBuffer`, a ring of (o, g, surrogate
  state, cheap target).
- :mod:`~gcmpc.value.config`, :mod:`~gcmpc.value.trainer`: :class:`ValueTrainConfig`
  (no torch) and :class:`ValueTrainer` (Adam on the normalised MSE).
- :mod:`~gcmpc.value.checkpoint`: :func:`save_checkpoint` / :func:`load_checkpoint`
  (one ``.npz``, never unpickled) and :func:`save_training_state` /
  :func:`load_training_state` (full resume state).

Importing this package does not import torch: :class:`ValueNet` and
:class:`ValueTrainer` are loaded on first access, and ``load_checkpoint(path,
numpy=True)`` evaluates a checkpoint with NumPy only.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from gcmpc.value.buffer import ReplayBuffer, RunningStats, TargetsFn
from gcmpc.value.checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    REQUIRED_METADATA,
    RUN_SETTINGS_KEY,
    SUPPORT_KEY,
    TRAINING_STATE_FORMAT,
    TRAINING_STATE_VERSION,
    checkpoint_metadata,
    load_checkpoint,
    load_training_state,
    read_checkpoint,
    save_checkpoint,
    save_training_state,
    training_support,
    update_metadata,
    value_digest,
)
from gcmpc.value.config import ValueTrainConfig
from gcmpc.value.numpy_value import NumpyValue

if TYPE_CHECKING:
    from gcmpc.value.network import ValueNet
    from gcmpc.value.trainer import ValueTrainer

#: Names that need torch -> the submodule that defines them (imported on access).
_LAZY = {"ValueNet": "network", "ValueTrainer": "trainer"}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "REQUIRED_METADATA",
    "RUN_SETTINGS_KEY",
    "SUPPORT_KEY",
    "TRAINING_STATE_FORMAT",
    "TRAINING_STATE_VERSION",
    "NumpyValue",
    "ReplayBuffer",
    "RunningStats",
    "TargetsFn",
    "ValueNet",
    "ValueTrainConfig",
    "ValueTrainer",
    "checkpoint_metadata",
    "load_checkpoint",
    "load_training_state",
    "read_checkpoint",
    "save_checkpoint",
    "update_metadata",
    "value_digest",
    "save_training_state",
    "training_support",
]
