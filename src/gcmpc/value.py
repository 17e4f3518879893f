"""The goal-conditioned terminal value V(o, g), its fast forward, training pieces and
checkpoints.

Paper: Table "Neural Network Parameters" (2 hidden layers x 100 units, ReLU, Adam
lr 1e-3, replay buffer 3000, minibatch 32, 64 minibatches per update) and Eqs.
train_value / train_update. The training loop itself (Algorithm 1) lives in
``gcmpc.train``; this module provides what it needs:

- :class:`ValueNet`: the torch MLP with fixed input and output normalisation buffers.
- :class:`NumpyValue`: the same function as NumPy matmuls into preallocated buffers,
  for the MPPI hot path (no torch call, no Python loop over samples).
- :class:`ReplayBuffer`: ring buffer of (o, g, surrogate state, cheap target).
- :class:`ValueTrainConfig`, :class:`ValueTrainer`: Adam on the MSE between the
  normalised net output and the normalised targets.
- :func:`save_checkpoint` / :func:`load_checkpoint`: one ``.npz`` with the weights,
  the normalisation arrays and a JSON metadata string; never unpickled.
- :func:`save_training_state` / :func:`load_training_state`: full resume state.

Normalisation (exactly). With ``x = concat(o, g)`` (D = obs_dim + goal_dim)::

    z = (x - in_mean) / in_std                 # per feature, buffers (D,)
    y = MLP(z)                                 # unit-scale output, what is trained
    V = out_std * y + out_mean                 # cost units, buffers ()

The training loss is ``mean((y - (target - out_mean) / out_std) ** 2)``, i.e. the MSE
in normalised units (equal to the cost-unit MSE divided by ``out_std**2``).
Both affine maps can be changed "preserving outputs" (``preserve_outputs=True``): the
first or last linear layer is rescaled so that V(o, g) stays the same function (the
PopArt trick), so statistics may be updated while training without a jump in V.
:class:`ValueTrainer` uses that as follows:

- goal features: set by the caller from the known goal ranges with
  :meth:`ValueNet.set_goal_range` (uniform: mean = (lo + hi) / 2,
  std = (hi - lo) / sqrt(12)); goals are constant over an episode, so their data
  statistics are degenerate early in training and are never fitted;
- observation features: fitted once from the buffer contents (mean, std floored at
  ``obs_std_floor``) at the first update where the buffer holds at least
  ``fit_obs_norm_at`` entries, preserving outputs; identity before that;
- output: the running mean / std of all targets trained on so far (exact cumulative
  statistics, merged per minibatch; std floored at ``min_target_std`` cost units),
  applied before every gradient step, preserving outputs.
"""

from __future__ import annotations

import io
import json
import math
import os
import pickle
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

import gcmpc
from gcmpc.config import atomic_write_bytes, to_dict

CHECKPOINT_FORMAT = "gcmpc-value"
CHECKPOINT_VERSION = 1
TRAINING_STATE_FORMAT = "gcmpc-value-training-state"
TRAINING_STATE_VERSION = 1

#: Metadata keys every checkpoint must carry (see :func:`checkpoint_metadata`).
REQUIRED_METADATA = ("robot", "task", "obs_layout", "goal_layout")


# --------------------------------------------------------------------------- net


class ValueNet(nn.Module):
    """V(o, g): MLP on the normalised ``concat(o, g)`` with a scalar output.

    Args:
        obs_dim: size of the observation o (20 for Diablo).
        goal_dim: size of the goal g (2: [v, w]; 3: [v, w, alpha]).
        hidden: hidden layer widths (paper: two layers of 100, ReLU).
        seed: if given, the weights are initialised from this seed (torch's default
            Linear init) without touching the global torch random state.

    Buffers (saved with the weights): ``in_mean``, ``in_std`` (D,), ``out_mean``,
    ``out_std`` (), float32. See the module docstring for the exact maps.
    """

    def __init__(
        self,
        obs_dim: int = 20,
        goal_dim: int = 2,
        hidden: Sequence[int] = (100, 100),
        *,
        seed: int | None = None,
    ) -> None:
        super().__init__()
        if obs_dim < 1 or goal_dim < 0:
            raise ValueError(
                f"ValueNet needs obs_dim >= 1 and goal_dim >= 0, got {obs_dim}, "
                f"{goal_dim}"
            )
        hidden = tuple(int(h) for h in hidden)
        if not hidden or min(hidden) < 1:
            raise ValueError(f"hidden must be positive layer widths, got {hidden}")
        self.obs_dim = int(obs_dim)
        self.goal_dim = int(goal_dim)
        self.hidden = hidden
        dims = (self.obs_dim + self.goal_dim, *hidden, 1)
        if seed is None:
            layers = self._build_layers(dims)
        else:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                layers = self._build_layers(dims)
        self.mlp = nn.Sequential(*layers)
        D = dims[0]
        self.register_buffer("in_mean", torch.zeros(D))
        self.register_buffer("in_std", torch.ones(D))
        self.register_buffer("out_mean", torch.zeros(()))
        self.register_buffer("out_std", torch.ones(()))

    @staticmethod
    def _build_layers(dims: tuple[int, ...]) -> list[nn.Module]:
        layers: list[nn.Module] = []
        for i in range(len(dims) - 1):
            layers.append(nn.Linear(dims[i], dims[i + 1]))
            if i < len(dims) - 2:
                layers.append(nn.ReLU())
        return layers

    @property
    def input_dim(self) -> int:
        return self.obs_dim + self.goal_dim

    @property
    def linears(self) -> list[nn.Linear]:
        return [m for m in self.mlp if isinstance(m, nn.Linear)]

    def _inputs(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        obs = torch.as_tensor(obs, dtype=self.in_mean.dtype)
        goal = torch.as_tensor(goal, dtype=self.in_mean.dtype)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"obs must be (K, {self.obs_dim}), got {tuple(obs.shape)}")
        if goal.ndim == 1:
            goal = goal.expand(obs.shape[0], -1)
        if goal.shape != (obs.shape[0], self.goal_dim):
            raise ValueError(
                f"goal must be ({self.goal_dim},) or ({obs.shape[0]}, "
                f"{self.goal_dim}), got {tuple(goal.shape)}"
            )
        return torch.cat([obs, goal], dim=1)

    def forward_normalized(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """y = MLP((x - in_mean) / in_std): the unit-scale output that is trained.

        Args:
            obs: (K, obs_dim).
            goal: (K, goal_dim) or (goal_dim,) (the same goal for every row).

        Returns:
            (K,) normalised values.
        """
        z = (self._inputs(obs, goal) - self.in_mean) / self.in_std
        return self.mlp(z).squeeze(-1)

    def forward(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """V(o, g) in cost units: (K,). Arguments as :meth:`forward_normalized`."""
        return self.forward_normalized(obs, goal) * self.out_std + self.out_mean

    def normalize_targets(self, targets: torch.Tensor) -> torch.Tensor:
        """Targets in cost units -> the net's unit scale: (t - out_mean) / out_std."""
        return (targets - self.out_mean) / self.out_std

    @torch.no_grad()
    def set_normalization(
        self,
        mean: Sequence[float] | np.ndarray,
        std: Sequence[float] | np.ndarray,
        *,
        std_floor: float = 1e-3,
        preserve_outputs: bool = False,
    ) -> None:
        """Set the input affine map from per-feature ``mean``, ``std`` (D,) each.

        ``std`` is floored at ``std_floor``. With ``preserve_outputs`` the first layer
        is rescaled so that V stays the same function of (o, g).
        """
        D = self.input_dim
        mean_t = torch.as_tensor(np.asarray(mean, dtype=np.float64).reshape(-1))
        std_t = torch.as_tensor(np.asarray(std, dtype=np.float64).reshape(-1))
        if mean_t.shape != (D,) or std_t.shape != (D,):
            raise ValueError(
                f"normalisation mean and std must be ({D},), got "
                f"{tuple(mean_t.shape)} and {tuple(std_t.shape)}"
            )
        if not (torch.isfinite(mean_t).all() and torch.isfinite(std_t).all()):
            raise ValueError("normalisation mean and std must be finite")
        std_t = std_t.clamp_min(std_floor)
        if preserve_outputs:
            first = self.linears[0]
            old_mean = self.in_mean.double()
            old_std = self.in_std.double()
            W = first.weight.double()
            # W z + b == W' z' + b' for z = (x - m) / s, z' = (x - m') / s'.
            b_new = first.bias.double() + W @ ((mean_t - old_mean) / old_std)
            W_new = W * (std_t / old_std)
            first.weight.copy_(W_new)
            first.bias.copy_(b_new)
        self.in_mean.copy_(mean_t)
        self.in_std.copy_(std_t)

    @torch.no_grad()
    def set_goal_range(
        self,
        low: Sequence[float] | np.ndarray,
        high: Sequence[float] | np.ndarray,
        *,
        preserve_outputs: bool = False,
    ) -> None:
        """Normalise the goal features for goals uniform on [low, high] (goal_dim,).

        mean = (low + high) / 2, std = (high - low) / sqrt(12); observation features
        are left as they are.
        """
        low = np.asarray(low, dtype=np.float64).reshape(-1)
        high = np.asarray(high, dtype=np.float64).reshape(-1)
        if low.shape != (self.goal_dim,) or high.shape != (self.goal_dim,):
            raise ValueError(
                f"goal range must be ({self.goal_dim},) each, got {low.shape} and "
                f"{high.shape}"
            )
        if not np.all(high > low):
            raise ValueError(f"goal range needs high > low, got {low} .. {high}")
        mean = self.in_mean.double().numpy().copy()
        std = self.in_std.double().numpy().copy()
        mean[self.obs_dim :] = 0.5 * (low + high)
        std[self.obs_dim :] = (high - low) / math.sqrt(12.0)
        self.set_normalization(mean, std, preserve_outputs=preserve_outputs)

    @torch.no_grad()
    def set_output_normalization(
        self,
        mean: float,
        std: float,
        *,
        std_floor: float = 1e-3,
        preserve_outputs: bool = False,
    ) -> None:
        """Set V = std * y + mean (cost units); ``std`` floored at ``std_floor``.

        With ``preserve_outputs`` the last layer is rescaled so that V stays the same.
        """
        mean = float(mean)
        std = max(float(std), std_floor)
        if not (math.isfinite(mean) and math.isfinite(std)):
            raise ValueError(f"output normalisation must be finite, got {mean}, {std}")
        if preserve_outputs:
            last = self.linears[-1]
            old_mean = float(self.out_mean)
            old_std = float(self.out_std)
            # std' y' + mean' == std y + mean  =>  y' = (std y + mean - mean') / std'
            last.weight.copy_(last.weight.double() * (old_std / std))
            last.bias.copy_((last.bias.double() * old_std + old_mean - mean) / std)
        self.out_mean.fill_(mean)
        self.out_std.fill_(std)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Weights and normalisation as plain arrays (the checkpoint's contents)."""
        out: dict[str, np.ndarray] = {}
        for i, lin in enumerate(self.linears):
            out[f"layer{i}.weight"] = lin.weight.detach().cpu().numpy().copy()
            out[f"layer{i}.bias"] = lin.bias.detach().cpu().numpy().copy()
        for name in ("in_mean", "in_std", "out_mean", "out_std"):
            out[name] = getattr(self, name).detach().cpu().numpy().copy()
        return out

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> ValueNet:
        """Inverse of :meth:`to_arrays`; shapes define obs/goal dims via in_mean."""
        n_layers = 0
        while f"layer{n_layers}.weight" in arrays:
            n_layers += 1
        if n_layers < 2:
            raise ValueError("arrays hold fewer than two linear layers")
        weights = [np.asarray(arrays[f"layer{i}.weight"]) for i in range(n_layers)]
        D = weights[0].shape[1]
        hidden = tuple(w.shape[0] for w in weights[:-1])
        goal_dim = int(np.asarray(arrays["goal_dim"])) if "goal_dim" in arrays else 0
        net = cls(D - goal_dim, goal_dim, hidden)
        with torch.no_grad():
            for i, lin in enumerate(net.linears):
                w = np.asarray(arrays[f"layer{i}.weight"])
                b = np.asarray(arrays[f"layer{i}.bias"])
                if w.shape != tuple(lin.weight.shape) or b.shape != tuple(
                    lin.bias.shape
                ):
                    raise ValueError(f"layer {i} has inconsistent shapes")
                lin.weight.copy_(torch.from_numpy(w))
                lin.bias.copy_(torch.from_numpy(b))
            for name in ("in_mean", "in_std", "out_mean", "out_std"):
                a = np.asarray(arrays[name])
                buf = getattr(net, name)
                if a.shape != tuple(buf.shape):
                    raise ValueError(
                        f"{name} has shape {a.shape}, expected {tuple(buf.shape)}"
                    )
                buf.copy_(torch.from_numpy(a))
        return net


# ----------------------------------------------------------------- numpy forward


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
            :meth:`update_from` after training).
        max_batch: rows preallocated; a larger batch grows the buffers once.
    """

    def __init__(self, net: ValueNet, *, max_batch: int = 64) -> None:
        if max_batch < 1:
            raise ValueError(f"max_batch must be >= 1, got {max_batch}")
        self.obs_dim = net.obs_dim
        self.goal_dim = net.goal_dim
        self.hidden = net.hidden
        self.update_from(net)
        self._alloc(max_batch)

    def update_from(self, net: ValueNet) -> None:
        """Copy the (possibly retrained) weights of ``net``; dims must match."""
        if (net.obs_dim, net.goal_dim, net.hidden) != (
            self.obs_dim,
            self.goal_dim,
            self.hidden,
        ):
            raise ValueError("update_from needs a net of the same shape")
        a = {k: v.astype(np.float64) for k, v in net.to_arrays().items()}
        n = len(self.hidden) + 1
        Ws = [a[f"layer{i}.weight"] for i in range(n)]
        bs = [a[f"layer{i}.bias"] for i in range(n)]
        inv_std = 1.0 / a["in_std"]
        # W (x - m) / s + b = (W / s) x + (b - W (m / s))
        bs[0] = bs[0] - Ws[0] @ (a["in_mean"] * inv_std)
        Ws[0] = Ws[0] * inv_std
        # V = out_std * (w . h + b) + out_mean
        Ws[-1] = Ws[-1] * a["out_std"]
        bs[-1] = bs[-1] * a["out_std"] + a["out_mean"]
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

    @classmethod
    def from_checkpoint(
        cls,
        path: str | os.PathLike,
        *,
        expect: Mapping[str, Any] | None = None,
        max_batch: int = 64,
    ) -> tuple[NumpyValue, dict]:
        """Load a checkpoint (see :func:`load_checkpoint`) as a NumpyValue."""
        net, meta = load_checkpoint(path, expect=expect)
        return cls(net, max_batch=max_batch), meta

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


# ----------------------------------------------------------------- replay buffer


class ReplayBuffer:
    """Ring buffer of training states (paper: 3000 entries).

    Per entry: observation o (obs_dim,), goal g (goal_dim,), the surrogate's full
    physics state (state_dim,) so that targets can be recomputed by re-solving MPPI
    from it (faithful form), and the discounted cost of the MPC solution found while
    acting from that state (cheap form; NaN when not recorded). Arrays ``obs``,
    ``goal``, ``state``, ``target`` are full capacity; rows ``[0, size)`` are valid.

    Args:
        capacity: number of entries kept; the oldest is overwritten when full.
        obs_dim, goal_dim, state_dim: entry sizes.
        seed: seed of the buffer's own generator, used by :meth:`sample` when no
            ``rng`` is passed.
    """

    def __init__(
        self,
        capacity: int = 3000,
        obs_dim: int = 20,
        goal_dim: int = 2,
        state_dim: int = 0,
        *,
        seed: int = 0,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"replay buffer capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.obs_dim, self.goal_dim, self.state_dim = obs_dim, goal_dim, state_dim
        self.obs = np.zeros((capacity, obs_dim))
        self.goal = np.zeros((capacity, goal_dim))
        self.state = np.zeros((capacity, state_dim))
        self.target = np.full(capacity, np.nan)
        self.pos = 0  # next row to write
        self.size = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        goal: np.ndarray,
        state: np.ndarray,
        target: float = float("nan"),
    ) -> int:
        """Store one entry; returns the row it went to."""
        obs = np.asarray(obs, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        state = np.asarray(state, dtype=np.float64)
        for name, a, n in (
            ("obs", obs, self.obs_dim),
            ("goal", goal, self.goal_dim),
            ("state", state, self.state_dim),
        ):
            if a.shape != (n,):
                raise ValueError(f"replay buffer {name} must be ({n},), got {a.shape}")
        if not (np.isfinite(obs).all() and np.isfinite(state).all()):
            raise ValueError("refusing a non-finite observation or state in the buffer")
        i = self.pos
        self.obs[i], self.goal[i], self.state[i] = obs, goal, state
        self.target[i] = target
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        return i

    def sample(self, n: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """n row indices drawn uniformly with replacement from the valid rows: (n,)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        rng = self.rng if rng is None else rng
        return rng.integers(0, self.size, size=n)

    def state_dict(self) -> dict[str, Any]:
        """Exact contents, position, size and generator state."""
        return {
            "capacity": self.capacity,
            "dims": [self.obs_dim, self.goal_dim, self.state_dim],
            "obs": self.obs.copy(),
            "goal": self.goal.copy(),
            "state": self.state.copy(),
            "target": self.target.copy(),
            "pos": self.pos,
            "size": self.size,
            "rng": json.dumps(self.rng.bit_generator.state),
        }

    def load_state_dict(self, d: Mapping[str, Any]) -> None:
        dims = [int(v) for v in d["dims"]]
        if int(d["capacity"]) != self.capacity or dims != [
            self.obs_dim,
            self.goal_dim,
            self.state_dim,
        ]:
            raise ValueError(
                f"replay buffer state is for capacity {int(d['capacity'])}, dims "
                f"{dims}; this buffer has capacity {self.capacity}, dims "
                f"{[self.obs_dim, self.goal_dim, self.state_dim]}"
            )
        for name in ("obs", "goal", "state", "target"):
            getattr(self, name)[...] = _as_numpy(d[name])
        self.pos, self.size = int(d["pos"]), int(d["size"])
        self.rng.bit_generator.state = json.loads(d["rng"])


# ----------------------------------------------------------------------- trainer


@dataclass(frozen=True)
class ValueTrainConfig:
    """Value training settings (paper Table "Neural Network Parameters").

    Attributes:
        lr: Adam learning rate.
        batch_size: minibatch size n.
        minibatches: gradient steps G per update.
        fit_obs_norm_at: fit the observation normalisation from the buffer at the
            first update with at least this many entries (0: never fit).
        obs_std_floor: floor of the fitted observation std.
        min_target_std: floor of the running target std, in cost units.
    """

    lr: float = 1e-3
    batch_size: int = 32
    minibatches: int = 64
    fit_obs_norm_at: int = 256
    obs_std_floor: float = 1e-3
    min_target_std: float = 1.0

    def __post_init__(self) -> None:
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"value lr must be a positive number, got {self.lr}")
        if self.batch_size < 1:
            raise ValueError(f"value batch_size must be >= 1, got {self.batch_size}")
        if self.minibatches < 1:
            raise ValueError(f"value minibatches must be >= 1, got {self.minibatches}")
        if self.fit_obs_norm_at < 0:
            raise ValueError(
                f"fit_obs_norm_at must be >= 0 (0 disables), got {self.fit_obs_norm_at}"
            )
        if not self.obs_std_floor > 0:
            raise ValueError(f"obs_std_floor must be > 0, got {self.obs_std_floor}")
        if not self.min_target_std > 0:
            raise ValueError(f"min_target_std must be > 0, got {self.min_target_std}")


TargetsFn = Callable[[np.ndarray], np.ndarray]


class ValueTrainer:
    """Fits a ValueNet to targets for states drawn from a ReplayBuffer.

    Randomness: minibatch indices come from the trainer's own
    ``np.random.Generator(seed)``; nothing else is random. Same seed, same buffer
    contents and same callbacks give the same losses bit for bit for a given torch
    build and ``torch.get_num_threads()`` (left global; CPU matmul results can depend
    on the thread count).

    Args:
        net: the net to train, in place.
        config: training settings.
        seed: seed of the minibatch sampler.
    """

    def __init__(
        self, net: ValueNet, config: ValueTrainConfig | None = None, *, seed: int = 0
    ) -> None:
        self.net = net
        self.config = config or ValueTrainConfig()
        self.optimizer = torch.optim.Adam(net.parameters(), lr=self.config.lr)
        self.rng = np.random.default_rng(seed)
        self.obs_norm_fitted = False
        self.target_count = 0
        self.target_mean = 0.0
        self.target_m2 = 0.0  # sum of squared deviations (Chan / Welford)
        self.updates = 0
        self.last_losses = np.zeros(0)

    def _merge_target_stats(self, t: np.ndarray) -> None:
        n_b = t.size
        mean_b = float(t.mean())
        m2_b = float(((t - mean_b) ** 2).sum())
        n_a = self.target_count
        n = n_a + n_b
        delta = mean_b - self.target_mean
        self.target_mean += delta * n_b / n
        self.target_m2 += m2_b + delta * delta * n_a * n_b / n
        self.target_count = n

    @property
    def target_std(self) -> float:
        if self.target_count == 0:
            return self.config.min_target_std
        std = math.sqrt(self.target_m2 / self.target_count)
        return max(std, self.config.min_target_std)

    def _maybe_fit_obs_norm(self, buffer: ReplayBuffer) -> None:
        cfg = self.config
        if self.obs_norm_fitted or cfg.fit_obs_norm_at == 0:
            return
        if buffer.size < cfg.fit_obs_norm_at:
            return
        obs = buffer.obs[: buffer.size]
        mean = self.net.in_mean.double().numpy().copy()
        std = self.net.in_std.double().numpy().copy()
        mean[: self.net.obs_dim] = obs.mean(axis=0)
        std[: self.net.obs_dim] = np.maximum(obs.std(axis=0), cfg.obs_std_floor)
        self.net.set_normalization(
            mean, std, std_floor=cfg.obs_std_floor, preserve_outputs=True
        )
        self.obs_norm_fitted = True

    def update(
        self, buffer: ReplayBuffer, targets_fn: TargetsFn | None = None
    ) -> float:
        """One update: ``minibatches`` Adam steps on minibatches from ``buffer``.

        Args:
            buffer: the replay buffer (its obs/goal rows are the inputs).
            targets_fn: ``targets_fn(indices (n,)) -> (n,)`` targets in cost units
                (faithful form: re-solve MPPI from ``buffer.state[indices]``). None
                uses the cheap targets stored in ``buffer.target``.

        Returns:
            Mean over the minibatches of the normalised MSE (before each step);
            the per-minibatch losses are in ``last_losses``.
        """
        cfg = self.config
        self._maybe_fit_obs_norm(buffer)
        net = self.net
        net.train()
        losses = np.empty(cfg.minibatches)
        for j in range(cfg.minibatches):
            idx = buffer.sample(cfg.batch_size, self.rng)
            if targets_fn is None:
                t = buffer.target[idx]
            else:
                t = np.asarray(targets_fn(idx), dtype=np.float64)
            if t.shape != idx.shape:
                raise ValueError(
                    f"targets_fn returned shape {t.shape}, expected {idx.shape}"
                )
            if not np.isfinite(t).all():
                raise ValueError(
                    "non-finite value targets (a buffer entry added without a cheap "
                    "target, or targets_fn returned NaN/inf); pass targets_fn or "
                    "store targets with ReplayBuffer.add"
                )
            self._merge_target_stats(t)
            net.set_output_normalization(
                self.target_mean,
                self.target_std,
                std_floor=cfg.min_target_std,
                preserve_outputs=True,
            )
            obs = torch.from_numpy(buffer.obs[idx]).float()
            goal = torch.from_numpy(buffer.goal[idx]).float()
            y = net.forward_normalized(obs, goal)
            y_target = net.normalize_targets(torch.from_numpy(t).float())
            loss = torch.mean((y - y_target) ** 2)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            losses[j] = loss.item()
        net.eval()
        self.updates += 1
        self.last_losses = losses
        return float(losses.mean())

    def state_dict(self) -> dict[str, Any]:
        """Net (weights + normalisation), optimiser, sampler and statistics state."""
        return {
            "config": to_dict(self.config),
            "net": {k: v.detach().clone() for k, v in self.net.state_dict().items()},
            "optimizer": self.optimizer.state_dict(),
            "rng": json.dumps(self.rng.bit_generator.state),
            "obs_norm_fitted": self.obs_norm_fitted,
            "target_stats": [self.target_count, self.target_mean, self.target_m2],
            "updates": self.updates,
        }

    def load_state_dict(self, d: Mapping[str, Any]) -> None:
        if dict(d["config"]) != to_dict(self.config):
            raise ValueError(
                f"trainer state was saved with config {dict(d['config'])}, this "
                f"trainer has {to_dict(self.config)}"
            )
        self.net.load_state_dict(d["net"])
        self.optimizer.load_state_dict(d["optimizer"])
        self.rng.bit_generator.state = json.loads(d["rng"])
        self.obs_norm_fitted = bool(d["obs_norm_fitted"])
        count, mean, m2 = d["target_stats"]
        self.target_count, self.target_mean, self.target_m2 = (
            int(count),
            float(mean),
            float(m2),
        )
        self.updates = int(d["updates"])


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

    The file holds the arrays of :meth:`ValueNet.to_arrays`, ``goal_dim`` and
    ``metadata_json`` (a 0-d unicode array with the JSON metadata). The stored
    metadata adds ``format``, ``format_version``, ``package_version``, ``obs_dim``,
    ``goal_dim`` and ``hidden`` to the given fields. ``metadata`` must hold
    :data:`REQUIRED_METADATA`, with layouts whose lengths match the net.
    """
    path = Path(path)
    meta = dict(to_dict(dict(metadata)))
    missing = [k for k in REQUIRED_METADATA if k not in meta]
    if missing:
        raise ValueError(
            f"checkpoint metadata lacks {missing}; build it with checkpoint_metadata()"
        )
    if len(meta["obs_layout"]) != net.obs_dim:
        raise ValueError(
            f"obs_layout has {len(meta['obs_layout'])} names but the net's obs_dim "
            f"is {net.obs_dim}"
        )
    if len(meta["goal_layout"]) != net.goal_dim:
        raise ValueError(
            f"goal_layout {meta['goal_layout']} has {len(meta['goal_layout'])} names "
            f"but the net's goal_dim is {net.goal_dim}"
        )
    meta.update(
        format=CHECKPOINT_FORMAT,
        format_version=CHECKPOINT_VERSION,
        package_version=gcmpc.__version__,
        obs_dim=net.obs_dim,
        goal_dim=net.goal_dim,
        hidden=list(net.hidden),
    )
    arrays = net.to_arrays()
    arrays["goal_dim"] = np.array(net.goal_dim, dtype=np.int64)
    arrays["metadata_json"] = np.array(json.dumps(meta, sort_keys=True))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())
    return path


def _fmt_goal(layout: Any) -> str:
    if isinstance(layout, (list, tuple)):
        return "[" + ", ".join(str(s) for s in layout) + "]"
    return str(layout)


def _check_expect(path: Path, meta: Mapping[str, Any], expect: Mapping[str, Any]):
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
        numpy: return a :class:`NumpyValue` (with ``max_batch`` rows) instead of a
            :class:`ValueNet` (in eval mode).

    Returns:
        (net, metadata).

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is corrupt or not a value checkpoint, or it does not
            match ``expect``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"value checkpoint {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("metadata_json")))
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
        net = ValueNet.from_arrays(arrays)
        if (meta.get("obs_dim"), meta.get("goal_dim")) != (net.obs_dim, net.goal_dim):
            raise ValueError("metadata dims do not match the stored weights")
    except (ValueError, KeyError) as exc:
        raise ValueError(f"value checkpoint {path} is corrupt ({exc})") from exc
    if expect:
        _check_expect(path, meta, expect)
    net.eval()
    if numpy:
        return NumpyValue(net, max_batch=max_batch), meta
    return net, meta


# ---------------------------------------------------------------- training state


def _to_torch(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, Mapping):
        return {k: _to_torch(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_to_torch(v) for v in obj)
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _as_numpy(a: Any) -> np.ndarray:
    if isinstance(a, torch.Tensor):
        return a.detach().cpu().numpy()
    return np.asarray(a)


def save_training_state(path: str | os.PathLike, state: Mapping[str, Any]) -> Path:
    """Write a resume state (nested dicts of tensors, arrays, scalars, strings).

    Format: ``torch.save`` of ``{"format", "format_version", "state"}`` into memory,
    then written atomically. NumPy arrays are stored as tensors (so that loading
    needs no NumPy globals); read them back with ``np.asarray``/``.numpy()``.
    Loading uses ``torch.load(weights_only=True)``, which refuses pickled code.
    """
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


__all__ = [
    "CHECKPOINT_VERSION",
    "REQUIRED_METADATA",
    "NumpyValue",
    "ReplayBuffer",
    "ValueNet",
    "ValueTrainConfig",
    "ValueTrainer",
    "checkpoint_metadata",
    "load_checkpoint",
    "load_training_state",
    "save_checkpoint",
    "save_training_state",
]
