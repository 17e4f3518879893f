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
