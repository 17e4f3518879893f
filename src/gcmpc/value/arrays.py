"""The plain-array form of a value net: what a checkpoint stores and what the
torch-free forward (:class:`gcmpc.value.NumpyValue`) is built from.

Keys, for the L linear layers i = 0 .. L-1 of the MLP (L >= 2) and
D = obs_dim + goal_dim:

- ``layer{i}.weight`` (out_i, in_i) and ``layer{i}.bias`` (out_i,), floating point,
  with in_0 = D, in_i = out_{i-1} and out_{L-1} = 1;
- ``in_mean``, ``in_std`` (D,) and ``out_mean``, ``out_std`` (), floating point:
  the input and output normalisation (see :mod:`gcmpc.value.network`);
- ``goal_dim``: 0-d integer, how many of the D inputs are the goal (0 if absent).

:meth:`gcmpc.value.ValueNet.to_arrays` writes this form and
:func:`parse_arrays` is the one place that reads and checks it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

#: Names of the normalisation arrays, in the order they are stored.
NORM_KEYS = ("in_mean", "in_std", "out_mean", "out_std")
#: Name of the 0-d integer array holding goal_dim.
GOAL_DIM_KEY = "goal_dim"


def weight_key(i: int) -> str:
    """Name of the weight of linear layer ``i``."""
    return f"layer{i}.weight"


def bias_key(i: int) -> str:
    """Name of the bias of linear layer ``i``."""
    return f"layer{i}.bias"


@dataclass(frozen=True)
class NetArrays:
    """The checked contents of a value net's arrays (the arrays are not copied)."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    in_mean: np.ndarray
    in_std: np.ndarray
    out_mean: np.ndarray
    out_std: np.ndarray
    obs_dim: int
    goal_dim: int
    hidden: tuple[int, ...]


def _float_array(arrays: Mapping[str, np.ndarray], key: str) -> np.ndarray:
    if key not in arrays:
        raise ValueError(f"value net arrays lack {key!r}")
    a = np.asarray(arrays[key])
    if not np.issubdtype(a.dtype, np.floating):
        raise ValueError(f"{key} has dtype {a.dtype}, expected floating point")
    return a


def parse_arrays(arrays: Mapping[str, np.ndarray]) -> NetArrays:
    """Check that ``arrays`` hold a value net (see the module docstring) and split them.

    Raises:
        ValueError: a key is missing, an array has the wrong dtype or shape, or the
            layer sizes do not chain; the message names the array.
    """
    n_layers = 0
    while weight_key(n_layers) in arrays:
        n_layers += 1
    if n_layers < 2:
        raise ValueError("arrays hold fewer than two linear layers")
    weights = tuple(_float_array(arrays, weight_key(i)) for i in range(n_layers))
    biases = tuple(_float_array(arrays, bias_key(i)) for i in range(n_layers))
    if weights[0].ndim != 2:
        raise ValueError(f"layer 0 weight must be 2-D, got shape {weights[0].shape}")
    fan_in = weights[0].shape[1]
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        if w.ndim != 2 or w.shape[1] != fan_in or b.shape != (w.shape[0],):
            raise ValueError(
                f"layer {i} has inconsistent shapes: weight {w.shape}, bias "
                f"{b.shape}, input size {fan_in}"
            )
        fan_in = w.shape[0]
    if fan_in != 1:
        raise ValueError(f"the last layer has {fan_in} outputs, expected 1")
    D = weights[0].shape[1]
    goal_dim = 0
    if GOAL_DIM_KEY in arrays:
        g = np.asarray(arrays[GOAL_DIM_KEY])
        if g.shape != () or not np.issubdtype(g.dtype, np.integer):
            raise ValueError(
                f"{GOAL_DIM_KEY} must be a 0-d integer, got dtype {g.dtype} shape "
                f"{g.shape}"
            )
        goal_dim = int(g)
    if not 0 <= goal_dim < D:
        raise ValueError(
            f"{GOAL_DIM_KEY} is {goal_dim} but the net has {D} inputs; it must leave "
            f"at least one observation input"
        )
    norm = {}
    for name in NORM_KEYS:
        a = _float_array(arrays, name)
        expected = (D,) if name.startswith("in_") else ()
        if a.shape != expected:
            raise ValueError(f"{name} has shape {a.shape}, expected {expected}")
        norm[name] = a
    return NetArrays(
        weights=weights,
        biases=biases,
        obs_dim=D - goal_dim,
        goal_dim=goal_dim,
        hidden=tuple(int(w.shape[0]) for w in weights[:-1]),
        **norm,
    )
