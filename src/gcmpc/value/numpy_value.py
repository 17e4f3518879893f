"""The float64 NumPy forward of V(o, g) used in the control loop; needs no torch.

A :class:`NumpyValue` is built from a :class:`gcmpc.value.ValueNet` (it copies the
net's :meth:`~gcmpc.value.ValueNet.to_arrays`) or directly from the plain arrays of a
checkpoint (:meth:`NumpyValue.from_arrays`), so a controller that only evaluates a
trained value never imports torch.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from gcmpc.value.arrays import NetArrays, parse_arrays

if TYPE_CHECKING:
    from gcmpc.value.network import ValueNet


def _arrays_of(source: ValueNet | Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
    if isinstance(source, Mapping):
        return source
    to_arrays = getattr(source, "to_arrays", None)
    if to_arrays is None:
        raise TypeError(
            f"NumpyValue needs a ValueNet or its arrays (a mapping name -> array as "
            f"ValueNet.to_arrays() returns or a checkpoint holds), got "
            f"{type(source).__name__}"
        )
    return to_arrays()


class NumpyValue:
    """V(o, g) as float64 NumPy matmuls into preallocated buffers (MPPI hot path).

    The input normalisation is folded into the first layer and the output scale into
    the last; every layer's input buffer carries a trailing column of ones and its
    weight matrix the bias as a last row, so a call is: copy (o, g) into the input
    buffer, then per hidden layer one ``matmul`` with ``out=`` and one in-place ReLU,
    then a final matvec. No allocation but the returned (K,) array (none with
    ``out=``). float64 was kept over float32: both match torch's float32 forward
    within 1e-5; float32 was ~20-30 % faster at K = 30..35 (best of runs on a
    loaded 2-core box: ~30 us vs ~40 us), which is negligible next to the rollout,
    and MuJoCo sensor data arrive as float64, so no cast is needed.

    Args:
        net: the ValueNet to copy (later changes to ``net`` are not seen; call
            :meth:`update_from` after training), or its plain arrays (the form of
            :mod:`gcmpc.value.arrays`, e.g. a checkpoint's; see :meth:`from_arrays`).
        max_batch: rows preallocated; a larger batch grows the buffers once.

    Raises:
        ValueError: ``max_batch`` < 1, or the arrays are not a value net.
    """

    def __init__(
        self, net: ValueNet | Mapping[str, np.ndarray], *, max_batch: int = 64
    ) -> None:
        if max_batch < 1:
            raise ValueError(f"max_batch must be >= 1, got {max_batch}")
        p = parse_arrays(_arrays_of(net))
        self.obs_dim = p.obs_dim
        self.goal_dim = p.goal_dim
        self.hidden = p.hidden
        self._set_weights(p)
        self._alloc(max_batch)

    @classmethod
    def from_arrays(
        cls, arrays: Mapping[str, np.ndarray], *, max_batch: int = 64
    ) -> NumpyValue:
        """Build from a value net's plain arrays (no torch), e.g. a checkpoint's."""
        return cls(arrays, max_batch=max_batch)

    def update_from(self, net: ValueNet | Mapping[str, np.ndarray]) -> None:
        """Copy the (possibly retrained) weights of ``net`` (or of its arrays); the
        dims must match."""
        p = parse_arrays(_arrays_of(net))
        new = (p.obs_dim, p.goal_dim, p.hidden)
        old = (self.obs_dim, self.goal_dim, self.hidden)
        if new != old:
            raise ValueError(
                f"update_from needs a net of the same shape (obs_dim, goal_dim, "
                f"hidden) = {old}, got {new}; build a new NumpyValue instead"
            )
        self._set_weights(p)

    def _set_weights(self, p: NetArrays) -> None:
        n = len(self.hidden) + 1
        Ws = [np.asarray(p.weights[i], dtype=np.float64) for i in range(n)]
        bs = [np.asarray(p.biases[i], dtype=np.float64) for i in range(n)]
        in_mean = np.asarray(p.in_mean, dtype=np.float64)
        in_std = np.asarray(p.in_std, dtype=np.float64)
        out_mean = np.asarray(p.out_mean, dtype=np.float64)
        out_std = np.asarray(p.out_std, dtype=np.float64)
        inv_std = 1.0 / in_std
        # W (x - m) / s + b = (W / s) x + (b - W (m / s))
        bs[0] = bs[0] - Ws[0] @ (in_mean * inv_std)
        Ws[0] = Ws[0] * inv_std
        # V = out_std * (w . h + b) + out_mean
        Ws[-1] = Ws[-1] * out_std
        bs[-1] = bs[-1] * out_std + out_mean
        # augmented (in + 1, out): rows = W^T, last row = bias
        aug = [
            np.ascontiguousarray(np.vstack([W.T, b[None]]))
            for W, b in zip(Ws, bs, strict=True)
        ]
        self._W = aug[:-1]
        self._w_last = np.ascontiguousarray(aug[-1][:, 0])  # (H_last + 1,)

    def _alloc(self, K: int) -> None:
        self.max_batch = int(K)
        D = self.obs_dim + self.goal_dim
        self._x = np.ones((K, D + 1))
        self._h = [np.ones((K, h + 1)) for h in self.hidden]
        self._v = np.empty(K)

    def __call__(
        self, obs: np.ndarray, goal: np.ndarray, *, out: np.ndarray | None = None
    ) -> np.ndarray:
        """V(o, g) in cost units.

        Args:
            obs: (K, obs_dim).
            goal: (K, goal_dim) or (goal_dim,) (the same goal for every row).
            out: optional (K,) float64 array to write into (no allocation at all).

        Returns:
            (K,) values: ``out`` if given, else a new array.
        """
        K = obs.shape[0]
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"obs must be (K, {self.obs_dim}), got {obs.shape}")
        if K > self.max_batch:
            self._alloc(K)
        od = self.obs_dim
        x = self._x[:K]
        x[:, :od] = obs
        x[:, od:-1] = goal
        h = x
        for W, buf in zip(self._W, self._h, strict=True):
            hn = buf[:K]
            np.matmul(h, W, out=hn[:, :-1])
            np.maximum(hn, 0.0, out=hn)  # the ones column stays 1
            h = hn
        v = self._v[:K] if out is None else out
        np.matmul(h, self._w_last, out=v)
        return v.copy() if out is None else v
