"""The Diablo wheel-legged biped as a gcmpc task.

The robot (``model``: the closed-chain plant and the prismatic-leg surrogate;
``kinematics``), its task (``task.DiabloTask``: cost, observation, goals, episode
draws; ``cost``), its plant (``plant.DiabloPlant``), terrains, the Kanayama upper
layer (``planner``), the value MPC with the paper's settings (``controller``), the
tracking scenarios (``scenarios``), training runs (``training``), the shipped values
and the resolver to the controller they were trained with (``values``), and the
Gymnasium environment (``env``). Nothing of it imports torch.
"""

from gcmpc.diablo.kinematics import (
    NOMINAL_STANCE,
    dfk,
    fk,
    ik,
    plant_to_surrogate,
    surrogate_ctrl_from_plant,
    surrogate_to_plant_ctrl,
)
from gcmpc.diablo.model import (
    load_plant,
    load_surrogate,
    plant_spec,
    surrogate_spec,
)

__all__ = [
    "NOMINAL_STANCE",
    "dfk",
    "fk",
    "ik",
    "load_plant",
    "load_surrogate",
    "plant_spec",
    "plant_to_surrogate",
    "surrogate_ctrl_from_plant",
    "surrogate_spec",
    "surrogate_to_plant_ctrl",
]
