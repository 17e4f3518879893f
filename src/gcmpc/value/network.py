"""The torch value net V(o, g) with fixed input and output normalisation buffers.

Normalisation (exactly). With ``x = concat(o, g)`` (D = obs_dim + goal_dim)::

    z = (x - in_mean) / in_std                 # per feature, buffers (D,)
    y = MLP(z)                                 # unit-scale output, what is trained
    V = out_std * y + out_mean                 # cost units, buffers ()

The training loss is ``mean((y - (target - out_mean) / out_std) ** 2)``, i.e. the MSE
in normalised units (equal to the cost-unit MSE divided by ``out_std**2``).
Both affine maps can be changed "preserving outputs" (``preserve_outputs=True``): the
first or last linear layer is rescaled so that V(o, g) stays the same function (the
PopArt trick), so statistics may be updated while training without a jump in V (how
:class:`gcmpc.value.ValueTrainer` sets them: :mod:`gcmpc.value.trainer`).

:meth:`ValueNet.to_arrays` / :meth:`ValueNet.from_arrays` convert to and from the
plain-array form of :mod:`gcmpc.value.arrays`, which checkpoints store and
:class:`gcmpc.value.NumpyValue` evaluates without torch.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import nn

from gcmpc.value.arrays import (
    GOAL_DIM_KEY,
    NORM_KEYS,
    bias_key,
    parse_arrays,
    weight_key,
)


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
        """Weights, normalisation and goal_dim as plain arrays (a checkpoint's
        contents; the form of :mod:`gcmpc.value.arrays`)."""
        out: dict[str, np.ndarray] = {}
        for i, lin in enumerate(self.linears):
            out[weight_key(i)] = lin.weight.detach().cpu().numpy().copy()
            out[bias_key(i)] = lin.bias.detach().cpu().numpy().copy()
        for name in NORM_KEYS:
            out[name] = getattr(self, name).detach().cpu().numpy().copy()
        out[GOAL_DIM_KEY] = np.array(self.goal_dim, dtype=np.int64)
        return out

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> ValueNet:
        """Inverse of :meth:`to_arrays`; the shapes and ``goal_dim`` give the dims.

        Raises:
            ValueError: the arrays are not a value net (see
                :func:`gcmpc.value.arrays.parse_arrays`).
        """
        p = parse_arrays(arrays)
        net = cls(p.obs_dim, p.goal_dim, p.hidden)
        with torch.no_grad():
            for lin, w, b in zip(net.linears, p.weights, p.biases, strict=True):
                lin.weight.copy_(torch.from_numpy(w))
                lin.bias.copy_(torch.from_numpy(b))
            for name in NORM_KEYS:
                getattr(net, name).copy_(torch.from_numpy(getattr(p, name)))
        return net
