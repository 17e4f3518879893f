"""The Diablo's value MPC: :class:`gcmpc.value_mpc.ValueMPC` on a
:class:`gcmpc.diablo.task.DiabloTask`, with the settings of the paper's Table "MPPI
Parameters" and our tuned defaults.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from gcmpc.diablo.cost import CostConfig
from gcmpc.diablo.ground import DEFAULT_MPC_GROUND
from gcmpc.diablo.model import DEFAULT_MPC_WARMSTART
from gcmpc.diablo.task import DEFAULT_TERMINAL_ALPHA, DiabloTask
from gcmpc.mppi import DIABLO_SIGMA
from gcmpc.value_mpc import ValueMPC, ValueMPCConfig


@dataclass(frozen=True)
class ControllerConfig(ValueMPCConfig):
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

    sigma: tuple[float, ...] = DIABLO_SIGMA
    #: the slope the terminal value is asked about (3-number goals only):
    #: "goal" the last knot's goal alpha, as the upper layer planned it (the
    #: paper's form); "state" (the default) the nominal ground's slope along the
    #: heading under each rollout's own final base position, so that V sees a
    #: goal slope that matches the ground its state stands on, as in training.
    #: A setting of the run, not of the value (``RUN_KEYS``): on the training
    #: planes the two differ only by the heading error
    terminal_alpha: Literal["goal", "state"] = DEFAULT_TERMINAL_ALPHA
    #: what the value sees of the heading: "world" the base's world yaw (the
    #: paper's 20-number o), "none" no heading at all (19 numbers; a value trained
    #: so only runs so)
    obs_yaw: Literal["world", "none"] = "world"
    #: the MPC's model of a terrain that is not one plane (the sloped field, the
    #: ramps): "exact" the terrain itself, "coarse" its heightfield at a coarser
    #: grid, "plane" one plane through the ground
    #: under both wheels, "wheels" one tangent plane per wheel, posed every cycle
    #: (:mod:`gcmpc.diablo.ground`)
    mpc_ground: Literal["exact", "coarse", "plane", "wheels"] = DEFAULT_MPC_GROUND
    #: the surrogate's constraint solver: "newton" (surrogate.xml's) or "pgs"
    #: (cheaper per step, the same open-loop error: docs/realtime.md)
    mpc_solver: Literal["newton", "pgs"] = "newton"
    #: whether the surrogate's constraint solver starts each step from the last
    #: step's accelerations (MuJoCo's warm start, as surrogate.xml has it) or
    #: from the unconstrained ones, the default (docs/realtime.md, "The solver's
    #: warm start")
    mpc_warmstart: bool = DEFAULT_MPC_WARMSTART
    cost: CostConfig = field(default_factory=CostConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.sigma) != 6:
            raise ValueError("controller.sigma needs 6 variances (the Diablo's nu)")
        self.task("flat")  # the task checks terminal_alpha and obs_yaw

    def task(self, kind: str, **kwargs) -> DiabloTask:
        """The Diablo task ``kind`` with this controller's cost and noise."""
        return DiabloTask.for_controller(kind, self, **kwargs)


class DiabloMPC(ValueMPC):
    """The value MPC on the Diablo task of a goal dimension.

    Args:
        config: settings.
        terrain: the MPC's nominal terrain (the surrogate is built with
            ``nominal=True``); None is flat ground.
        value: optional terminal value ``value(obs (K, 20), goal) -> (K,)``, e.g.
            :class:`gcmpc.value.NumpyValue`.
        goal_dim: 2 (``[v, w]``, the flat task) or 3 (``[v, w, alpha_deg]``, the
            slope task).
        support: the value's training support for ``config.support_z``
            (:attr:`gcmpc.diablo.values.TrainedValue.support`).
    """

    def __init__(
        self,
        config: ControllerConfig | None = None,
        *,
        terrain=None,
        value=None,
        goal_dim: int = 2,
        support: dict | None = None,
    ) -> None:
        cfg = config or ControllerConfig()
        if goal_dim not in (2, 3):
            raise ValueError(f"goal_dim must be 2 or 3, got {goal_dim}")
        task = cfg.task("slope" if goal_dim == 3 else "flat")
        super().__init__(task, cfg, scene=terrain, value=value, support=support)
        self.terrain = terrain
        self.cost_config = cfg.cost
