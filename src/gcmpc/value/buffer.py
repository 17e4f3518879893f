"""The replay buffer of value training: a ring of (o, g, surrogate state, cheap
target) entries; plain NumPy, no torch."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

#: ``targets_fn(indices (n,)) -> (n,)``: value targets in cost units for buffer rows
#: (see :meth:`gcmpc.value.ValueTrainer.update`).
TargetsFn = Callable[[np.ndarray], np.ndarray]


def _as_numpy(a: Any) -> np.ndarray:
    """An array from a NumPy array, a list or a (CPU or device) torch tensor."""
    if hasattr(a, "detach"):  # a torch tensor, e.g. from load_training_state
        return a.detach().cpu().numpy()
    return np.asarray(a)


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


class RunningStats:
    """Exact running mean and standard deviation per feature (Welford), over
    every row ever added: the support of a training run's observations (the replay
    buffer keeps only the last ``capacity`` of them).

    Args:
        dim: number of features.
    """

    def __init__(self, dim: int) -> None:
        self.count = 0
        self.mean = np.zeros(dim)
        self.m2 = np.zeros(dim)

    def add(self, x: np.ndarray) -> None:
        self.count += 1
        delta = x - self.mean
        self.mean += delta / self.count
        self.m2 += delta * (x - self.mean)

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.m2 / max(self.count, 1))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: count, mean and std (checkpoint metadata), and m2 (resume)."""
        return {
            "count": self.count,
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "m2": self.m2.tolist(),
        }

    def load_dict(self, d: Mapping[str, Any]) -> None:
        self.count = int(d["count"])
        self.mean[...] = d["mean"]
        self.m2[...] = d["m2"]
