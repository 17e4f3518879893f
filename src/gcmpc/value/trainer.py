"""Value training: Adam on the MSE between the normalised net output and the
normalised targets (paper Eqs. train_value / train_update; the loop itself,
Algorithm 1, is :mod:`gcmpc.train`).

How :class:`ValueTrainer` sets the normalisation of its :class:`ValueNet` (the maps
are in :mod:`gcmpc.value.network`):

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

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from gcmpc.config import to_dict
from gcmpc.value.buffer import ReplayBuffer, TargetsFn
from gcmpc.value.config import ValueTrainConfig
from gcmpc.value.network import ValueNet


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

        How (the speed of it): a minibatch of a 2 x 100 MLP is a few microseconds
        of arithmetic, so torch's per-call overhead (autograd graph, module calls,
        the optimiser's hooks) was three quarters of the update's time. The
        forward pass, the backward pass of the MSE and the Adam step are written
        out in NumPy float32 on the memory of the net's parameters and of the
        ``torch.optim.Adam`` state tensors (shared, not copied), so that the net,
        its checkpoints and the optimiser's ``state_dict`` are those of torch. The
        arithmetic is that of autograd and of ``torch.optim.Adam`` (no weight
        decay, no amsgrad); the results agree with them to float32 rounding
        (``tests/test_value.py``).
        """
        cfg = self.config
        self._maybe_fit_obs_norm(buffer)
        net = self.net
        lins = net.linears
        Ws = [lin.weight.detach().numpy() for lin in lins]
        bs = [lin.bias.detach().numpy() for lin in lins]
        params = [a for pair in zip(Ws, bs, strict=True) for a in pair]
        adam = _AdamState(
            self.optimizer, [p for lin in lins for p in (lin.weight, lin.bias)]
        )
        in_mean = net.in_mean.numpy()
        in_std = net.in_std.numpy()
        out_mean = net.out_mean.numpy()
        out_std = net.out_std.numpy()
        d_obs = net.obs_dim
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
            _rescale_output(
                Ws[-1], bs[-1], out_mean, out_std, self.target_mean, self.target_std
            )
            n = idx.size
            # forward: z = (x - in_mean) / in_std, then the MLP; activations kept
            x = np.empty((n, net.input_dim), dtype=np.float32)
            x[:, :d_obs] = buffer.obs[idx]
            x[:, d_obs:] = buffer.goal[idx]
            x -= in_mean
            x /= in_std
            acts = [x]
            for W, b in zip(Ws[:-1], bs[:-1], strict=True):
                h = acts[-1] @ W.T
                h += b
                np.maximum(h, 0.0, out=h)
                acts.append(h)
            y = acts[-1] @ Ws[-1].T
            y += bs[-1]
            # loss = mean((y - y_target)^2), y_target = (t - out_mean) / out_std
            y_target = (t.astype(np.float32) - out_mean) / out_std
            r = y[:, 0] - y_target
            losses[j] = float(np.mean(r * r))
            # backward: dL/dy = 2 r / n, then through the layers
            g = (r * np.float32(2.0 / n))[:, None]
            grads: list[np.ndarray] = []
            for i in range(len(Ws) - 1, -1, -1):
                grads.append(g.sum(axis=0))  # bias
                grads.append(g.T @ acts[i])  # weight
                if i:
                    g = g @ Ws[i]
                    g *= acts[i] > 0.0
            grads.reverse()  # weight0, bias0, weight1, ...
            adam.step(params, grads)
        adam.flush_denormals()
        adam.close()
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


def _rescale_output(
    W: np.ndarray,
    b: np.ndarray,
    out_mean: np.ndarray,
    out_std: np.ndarray,
    mean: float,
    std: float,
) -> None:
    """:meth:`ValueNet.set_output_normalization` with ``preserve_outputs`` on the
    NumPy views of the last layer and of the output buffers (float64 arithmetic,
    stored in float32, as that method does); ``std`` is already floored."""
    old_mean = float(out_mean)
    old_std = float(out_std)
    W[...] = W.astype(np.float64) * (old_std / std)
    b[...] = (b.astype(np.float64) * old_std + old_mean - mean) / std
    out_mean[...] = mean
    out_std[...] = std


class _AdamState:
    """The Adam step of ``torch.optim.Adam`` (no weight decay, no amsgrad) in NumPy
    on the memory of the optimiser's own state tensors ``step``, ``exp_avg``,
    ``exp_avg_sq`` (created here as that optimiser creates them when absent), so
    that its ``state_dict`` is the optimiser's."""

    def __init__(self, optimizer: torch.optim.Adam, params: list[torch.Tensor]):
        group = optimizer.param_groups[0]
        if group["weight_decay"] or group["amsgrad"] or group["maximize"]:
            raise ValueError("the value trainer's Adam has no weight decay or amsgrad")
        self.lr = float(group["lr"])
        self.beta1, self.beta2 = (float(b) for b in group["betas"])
        self.eps = float(group["eps"])
        self.steps: list[torch.Tensor] = []  # written back by :meth:`close`
        self.step_count = 0.0
        self.m: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        for p in params:
            st = optimizer.state[p]
            if not st:
                st["step"] = torch.tensor(0.0)
                st["exp_avg"] = torch.zeros_like(p)
                st["exp_avg_sq"] = torch.zeros_like(p)
            self.steps.append(st["step"])
            self.step_count = float(st["step"])
            self.m.append(st["exp_avg"].numpy())
            self.v.append(st["exp_avg_sq"].numpy())

    def step(self, params: list[np.ndarray], grads: list[np.ndarray]) -> None:
        b1, b2 = self.beta1, self.beta2
        self.step_count += 1.0
        step = self.step_count
        step_size = np.float32(self.lr / (1.0 - b1**step))
        bc2_sqrt = np.float32((1.0 - b2**step) ** 0.5)
        eps = np.float32(self.eps)
        w1, w2, b2_32 = np.float32(1.0 - b1), np.float32(1.0 - b2), np.float32(b2)
        for p, g, m, v in zip(params, grads, self.m, self.v, strict=True):
            m += (g - m) * w1
            v *= b2_32
            v += g * g * w2
            denom = np.sqrt(v)
            denom /= bc2_sqrt
            denom += eps
            p -= step_size * m / denom

    def flush_denormals(self) -> None:
        """Set the moments below float32's smallest normal number to zero.

        The moments of a weight whose gradient is exactly zero (a dead ReLU) decay
        geometrically into the subnormal range, where every operation on them is
        many times slower: late in a run the update took 0.39 ms per minibatch
        instead of 0.17. A moment that small changes nothing: sqrt(v) is then
        below 1e-19, far under eps, and m / (sqrt(v) + eps) moves no float32
        weight; so zeroing them once per update leaves the weights as they were.
        """
        tiny = np.finfo(np.float32).tiny
        for a in (*self.m, *self.v):
            a[np.abs(a) < tiny] = 0.0

    def close(self) -> None:
        """Store the step count in the optimiser's ``step`` tensors."""
        for t in self.steps:
            t.fill_(self.step_count)
