"""The Diablo's training runs: :class:`gcmpc.train.TrainConfig` with the task and
its domain randomisation, and the internal step values are trained at."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal

from gcmpc.diablo.controller import ControllerConfig
from gcmpc.diablo.task import DiabloTask, StartHeading
from gcmpc.train import TrainConfig

#: the MPC's internal timestep while training (the shipped values use it)
TRAIN_MODEL_DT = 0.01
#: the MPC horizon a task's value is trained at (control steps; the paper's)
TRAIN_HORIZON: dict[str, int] = {"flat": 40, "slope": 46}
#: training recipes: "shipped" (how the shipped values were trained; the default)
#: and "paper" (the paper's form; see :func:`train_recipe`)
RECIPES: tuple[str, ...] = ("shipped", "paper")
#: the shipped slope values' replay buffer: the last 30 training episodes of 10 s
#: (the paper's 3000 holds the last 3; ``docs/slope_values.md``)
SHIPPED_SLOPE_BUFFER = 30000
#: the shipped slope values' share of training episodes on rolling ground
#: (``DiabloTask.field_share``; 0 in the paper's form: ``docs/slope_values.md``,
#: "Rolling ground in training")
SHIPPED_FIELD_SHARE = 0.5


@dataclass(frozen=True)
class DiabloTrainConfig(TrainConfig):
    """One training run of a Diablo value (``gcmpc train``; ``config.toml``).

    Attributes:
        task: "flat" (goal [v, w]) or "slope" (goal [v, w, alpha_deg]).
        bump_height: with ``dr``, bump heights ~ U(0, bump_height) m under the
            plant (the MPC keeps the smooth terrain).
        controller: the Diablo MPC; its internal timestep defaults to
            :data:`TRAIN_MODEL_DT` (10 ms), which halves the cost of every training
            cycle against the 5 ms of the tracking tasks.
    """

    task: Literal["flat", "slope"] = "flat"
    bump_height: float = 0.05
    #: how the slope task's training goals set alpha: "plane" (the paper's) or
    #: "heading" (see :class:`gcmpc.diablo.task.DiabloTask`)
    slope_goal: Literal["plane", "heading"] = "plane"
    #: spin kicks while training (rad/s, 0: none; see
    #: :class:`gcmpc.diablo.task.DiabloTask`)
    spin_kick: float = 0.0
    spin_kick_every_s: float = 3.0
    #: the share of slope training episodes on flat ground (see
    #: :class:`gcmpc.diablo.task.DiabloTask`; 0: the paper's form)
    flat_share: float = 0.0
    #: the share of slope training episodes on rolling ground (see
    #: :class:`gcmpc.diablo.task.DiabloTask`; 0: the paper's form)
    field_share: float = 0.0
    #: where training episodes start facing (see
    #: :class:`gcmpc.diablo.task.DiabloTask`; "zero": the paper's form)
    start_heading: StartHeading = "zero"
    controller: ControllerConfig = field(
        default_factory=lambda: ControllerConfig(model_dt=TRAIN_MODEL_DT)
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        self.make_task()  # validates task and bump_height

    def make_task(self) -> DiabloTask:
        """The task this run trains on."""
        return self.controller.task(
            self.task,
            bump_height=self.bump_height,
            slope_goal=self.slope_goal,
            spin_kick=self.spin_kick,
            spin_kick_every_s=self.spin_kick_every_s,
            flat_share=self.flat_share,
            field_share=self.field_share,
            start_heading=self.start_heading,
        )


def baseline_controller() -> ControllerConfig:
    """The MPC settings of a plain-MPC grid baseline: those the values are trained
    with (internal dt 10 ms), so that plain MPC and a value on one grid differ only
    in horizon and terminal value."""
    return ControllerConfig(model_dt=TRAIN_MODEL_DT)


def train_recipe(
    task: str, recipe: str = "shipped", **overrides: Any
) -> DiabloTrainConfig:
    """The training run of ``task`` by ``recipe``, with ``overrides`` on top.

    ``"paper"`` is the paper's form: the slope task's training planes rise along
    world x (goal alpha = their inclination) and o holds the world yaw.
    ``"shipped"`` is how the shipped values were trained: for the flat task the
    same; for the slope task goal alpha is the slope along the robot's heading, o
    has no world yaw, the replay buffer holds :data:`SHIPPED_SLOPE_BUFFER`
    entries, and a share :data:`SHIPPED_FIELD_SHARE` of the episodes runs on a
    random rolling field (``docs/slope_values.md`` measures why). Both train at
    :data:`TRAIN_HORIZON` and :data:`TRAIN_MODEL_DT`, with V asked about the
    planned goal slope (``terminal_alpha = "goal"``; at inference the run's own
    default applies, :data:`gcmpc.diablo.values.RUN_KEYS`).
    """
    if recipe not in RECIPES:
        raise ValueError(f"recipe must be one of {RECIPES}, got {recipe!r}")
    if task not in TRAIN_HORIZON:
        raise ValueError(f"task must be one of {tuple(TRAIN_HORIZON)}, got {task!r}")
    # both recipes train with the planned goal slope, as the shipped values were
    # (on planes the two forms differ only by the heading error)
    ctrl = replace(
        DiabloTrainConfig().controller,
        horizon=TRAIN_HORIZON[task],
        terminal_alpha="goal",
    )
    form: dict[str, Any] = {}
    if task == "slope" and recipe == "shipped":
        form = {
            "slope_goal": "heading",
            "buffer_size": SHIPPED_SLOPE_BUFFER,
            "field_share": SHIPPED_FIELD_SHARE,
        }
        ctrl = replace(ctrl, obs_yaw="none")
    cfg = DiabloTrainConfig(task=task, controller=ctrl, **form)  # type: ignore[arg-type]
    return replace(cfg, **overrides) if overrides else cfg
