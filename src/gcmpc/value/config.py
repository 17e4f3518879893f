"""Value training settings: a plain dataclass, importable without torch (training
configs embed it and must load on machines that only run the controller)."""

from __future__ import annotations

import math
from dataclasses import dataclass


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
