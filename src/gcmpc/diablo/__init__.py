"""Diablo wheel-legged biped: closed-chain plant, prismatic surrogate, kinematics."""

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
