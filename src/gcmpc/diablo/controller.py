"""The lower layer for the Diablo: MPPI on the surrogate with the paper's cost and an
optional goal-conditioned terminal value ``V(o_H, g_H)``.

This ties the generic :class:`gcmpc.mppi.MPPI` to the robot: the surrogate model on
the nominal terrain, :class:`gcmpc.diablo.cost.DiabloCost` as the running cost, the value's
NumPy forward pass as the terminal cost, the stance as the nominal command.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from gcmpc.diablo.cost import (
    OBS_DIM,
    CostConfig,
    DiabloCost,
    max_stage_cost,
    observation,
)
from gcmpc.diablo.kinematics import nominal_surrogate_ctrl
from gcmpc.diablo.model import load_surrogate
from gcmpc.mppi import DIABLO_SIGMA, MPPI, MPPIConfig, MPPIInfo
from gcmpc.value import NumpyValue


@dataclass(frozen=True)
class ControllerConfig:
    """MPPI settings of the Diablo controller (paper Table MPPI Parameters).

    ``horizon`` is in control steps (knots of ``control_period``): 40 = 0.4 s.

    Two defaults differ from the paper, both chosen by closed-loop sweeps on the
    plant (docs/tuning.md): ``temperature`` 10 instead of 0.1 (with our cost scale
    beta = 0.1 makes the weights one-hot, ESS ~ 1, and the nominal random-walks
    until the robot falls), and ``noise_knots`` 3 (perturbations interpolated
    between 3 knots over the horizon instead of independent per knot: with white
    noise at 100 Hz no sample explores the sustained wheel-speed changes that
    balancing needs). The paper's forms stay available (``noise_knots=None``,
    ``temperature=0.1``).
    """

    horizon: int = 40
    num_samples: int = 30
    model_dt: float = 0.005
    control_period: float = 0.01
    temperature: float = 10.0
    gamma: float = 0.99
    sigma: tuple[float, ...] = DIABLO_SIGMA
    seed: int = 0
    nthread: int | None = None
    #: add the unperturbed nominal as sample 0 (its cost is reported every cycle)
    include_nominal: bool = True
    #: None: the paper's white noise per knot; n: n interpolated noise knots
    noise_knots: int | None = 3
    #: scale of the terminal value (1 = the paper's ``gamma^H V``)
    value_weight: float = 1.0
    #: the slope the terminal value is asked about (3-number goals only):
    #: "goal" the last knot's goal alpha, as the upper layer planned it; "state"
    #: the nominal ground's slope along the heading under each rollout's own
    #: final base position, so that V sees a goal slope that matches the ground
    #: its state stands on, as in training
    terminal_alpha: Literal["goal", "state"] = "goal"
    cost: CostConfig = field(default_factory=CostConfig)

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(
                f"controller.horizon must be >= 1 step, got {self.horizon}"
            )
        if self.num_samples < 2:
            raise ValueError(
                f"controller.num_samples must be >= 2, got {self.num_samples}"
            )
        if len(self.sigma) != 6:
            raise ValueError("controller.sigma needs 6 variances (the Diablo's nu)")
        if self.value_weight < 0:
            raise ValueError("controller.value_weight must be >= 0")
        if self.terminal_alpha not in ("goal", "state"):
            raise ValueError(
                f"controller.terminal_alpha must be 'goal' or 'state', "
                f"got {self.terminal_alpha!r}"
            )

    @property
    def horizon_s(self) -> float:
        return self.horizon * self.control_period


class DiabloMPC:
    """MPPI for the Diablo with an optional terminal value.

    Args:
        config: settings.
        terrain: the MPC's nominal terrain (the surrogate is built with
            ``nominal=True``); None is flat ground.
        value: optional terminal value ``value(obs (K, 20), goal (goal_dim,)) ->
            (K,)``, e.g. :class:`gcmpc.value.NumpyValue`.
        goal_dim: 2 (``[v, w]``) or 3 (``[v, w, alpha_deg]``).
    """

    def __init__(
        self,
        config: ControllerConfig | None = None,
        *,
        terrain=None,
        value=None,
        goal_dim: int = 2,
    ) -> None:
        cfg = config or ControllerConfig()
        self.config = cfg
        self.cost_config = cfg.cost
        self.model = load_surrogate(terrain, timestep=cfg.model_dt)
        self.cost = DiabloCost(
            self.model,
            np.asarray(cfg.sigma),
            temperature=cfg.temperature,
            config=cfg.cost,
        )
        self.value = value
        self.goal_dim = int(goal_dim)
        self.terrain = terrain
        if terrain is not None and not callable(getattr(terrain, "slope_ahead", None)):
            raise ValueError(
                "terrain must be a gcmpc.diablo.terrain.Terrain (it needs slope_ahead), "
                f"got {type(terrain).__name__}"
            )
        self._alpha_from_state = (
            cfg.terminal_alpha == "state" and value is not None and self.goal_dim == 3
        )
        # per-rollout goals, filled each cycle (only with terminal_alpha = "state")
        self._goal_rows = (
            np.empty((cfg.num_samples, 3)) if self._alpha_from_state else None
        )
        self._stance = nominal_surrogate_ctrl()
        mcfg = MPPIConfig(
            num_samples=cfg.num_samples,
            horizon=cfg.horizon,
            control_period=cfg.control_period,
            model_dt=cfg.model_dt,
            noise_sigma=tuple(cfg.sigma),
            temperature=cfg.temperature,
            gamma=cfg.gamma,
            seed=cfg.seed,
            nthread=cfg.nthread,
            include_nominal=cfg.include_nominal,
            noise_knots=cfg.noise_knots,
        )
        self._obs = np.empty((cfg.num_samples, OBS_DIM))
        # NumpyValue writes into a buffer: the hot path allocates nothing
        self._value_out = (
            np.empty(cfg.num_samples) if isinstance(value, NumpyValue) else None
        )
        #: the largest discounted cost-to-go: c_max / (1 - gamma)
        self.value_max = max_stage_cost(cfg.cost) / max(1.0 - cfg.gamma, 1e-3)
        self.mppi = MPPI(
            self.model,
            self.cost,
            config=mcfg,
            terminal_cost=self._terminal if value is not None else None,
        )
        self.reset()

    @property
    def horizon(self) -> int:
        return self.config.horizon

    def _terminal(self, batch) -> np.ndarray:
        """``V(o_H, g_H)``, kept inside the range a cost-to-go can take.

        The stage cost lies in ``[0, c_max]``, so any discounted cost-to-go lies in
        ``[0, c_max / (1 - gamma)]``: the net's output is clipped into it (an MLP
        extrapolates freely to states it never saw, and an optimistic value there
        draws the plan into them), and a rollout that ends tipped over gets the
        largest value. Training episodes end at a fall, so V never sees a fallen
        state; without this rule it learned that falling is cheap and training
        diverged (measured: falls within 2 s from episode 11 on).
        """
        sd = batch.sensordata[:, -1]
        o = observation(self.cost.layout, sd, out=self._obs)
        goal = batch.goals[-1]
        if self._alpha_from_state:
            # the slope under each rollout's final base position, along its heading
            g = self._goal_rows[: sd.shape[0]]
            g[:] = goal
            if self.terrain is None:  # the flat plane
                g[:, 2] = 0.0
            else:
                pos = self.cost.layout.get(sd, "base_pos")
                alpha = self.terrain.slope_ahead(pos[:, 0], pos[:, 1], o[:, 6])
                np.degrees(alpha, out=g[:, 2])
            goal = g
        if self._value_out is not None:
            v = self.value(o, goal, out=self._value_out)
        else:
            v = np.asarray(self.value(o, goal), dtype=float)
        np.clip(v, 0.0, self.value_max, out=v)
        v[self.cost.fallen(sd)] = self.value_max
        if self.config.value_weight != 1.0:
            v *= self.config.value_weight
        return v

    def reset(self, *, seed: int | None = None) -> None:
        """Nominal back to the stance (wheels still); optionally reseed.

        The warm start repeats the last knot (no ``u_nominal``): appending the
        stance would append zero wheel speed every cycle and bias the plan towards
        stopping (measured: a steady 0.3 m/s lag behind a 0.95 m/s goal).
        """
        self.mppi.reset(np.tile(self._stance, (self.config.horizon, 1)), seed=seed)

    def act(self, state: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, MPPIInfo]:
        """One control cycle: ``state`` (surrogate full physics state), ``goals``
        (H + 1, goal_dim). Returns the surrogate command (6,) and diagnostics
        (``info.compute_ms`` added)."""
        goals = np.asarray(goals, dtype=float)
        if goals.ndim != 2 or goals.shape[1] != self.goal_dim:
            raise ValueError(
                f"goals must have shape (H + 1, {self.goal_dim}), got {goals.shape}"
            )
        u, info = self.mppi.step(state, goals)
        info.compute_ms = info.compute_time * 1e3
        return u, info

    def close(self) -> None:
        self.mppi.close()
