"""Loaders for the Diablo plant (closed-chain legs) and surrogate (prismatic legs).

The MJCF files ship as package data next to this module and contain no ground: the
loaders add a terrain (``terrain.add_to_spec``) or, with ``terrain=None``, a flat
ground plane at z = 0.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco

_HERE = Path(__file__).resolve().parent
PLANT_XML = _HERE / "plant.xml"
SURROGATE_XML = _HERE / "surrogate.xml"

#: sensors both models carry (name -> dimension)
COMMON_SENSORS: dict[str, int] = {
    "base_pos": 3,
    "base_quat": 4,
    "base_linvel": 3,
    "base_gyro": 3,
    "left_axle_pos": 3,
    "right_axle_pos": 3,
    "left_axle_linvel": 3,
    "right_axle_linvel": 3,
    "left_wheel_vel": 1,
    "right_wheel_vel": 1,
}
#: sensors only the surrogate carries
SURROGATE_SENSORS: dict[str, int] = {
    f"{s}_{q}": 1
    for s in ("left", "right")
    for q in ("theta", "r", "theta_vel", "r_vel")
}
PLANT_ACTUATORS = (
    "left_wheel_vel",
    "right_wheel_vel",
    "left_motor0",
    "left_motor1",
    "right_motor0",
    "right_motor1",
)
SURROGATE_ACTUATORS = (
    "left_wheel_vel",
    "right_wheel_vel",
    "left_r",
    "left_theta",
    "right_r",
    "right_theta",
)


#: the constraint solvers the MPC's surrogate may run (``controller.mpc_solver``;
#: surrogate.xml's own is Newton): PGS costs about 8 % less per step for the same
#: open-loop error (docs/realtime.md, "Solver work per step")
SURROGATE_SOLVERS: dict[str, int] = {
    "newton": int(mujoco.mjtSolver.mjSOL_NEWTON),
    "pgs": int(mujoco.mjtSolver.mjSOL_PGS),
}

#: whether the MPC's surrogate starts each step's constraint solve from the last
#: step's accelerations (MuJoCo's warm start, which surrogate.xml keeps for the
#: drawn copy): off, since from the unconstrained accelerations the MPC's batch
#: costs 0.88 x on the states of real runs, in 0.77 x the solver iterations, and
#: its work varies less from cycle to cycle, for the same motion to the solver's
#: tolerance and the same closed loop (docs/realtime.md, "The solver's warm start")
DEFAULT_MPC_WARMSTART = False


def _check_timestep(timestep: float) -> float:
    timestep = float(timestep)
    if not math.isfinite(timestep) or timestep <= 0.0:
        raise ValueError(
            f"timestep must be a finite number of seconds > 0, got {timestep}"
        )
    return timestep


def add_flat_ground(spec: mujoco.MjSpec) -> None:
    """Add an infinite ground plane at z = 0 (what ``terrain=None`` means)."""
    spec.worldbody.add_geom(
        name="ground",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0.0, 0.0, 0.05],
        friction=[1.0, 0.005, 0.0001],
        rgba=[0.35, 0.4, 0.35, 1.0],
    )


def _spec(path: Path, terrain, *, nominal: bool, timestep: float) -> mujoco.MjSpec:
    timestep = _check_timestep(timestep)
    spec = mujoco.MjSpec.from_file(str(path))
    spec.option.timestep = timestep
    if terrain is None:
        add_flat_ground(spec)
    else:
        terrain.add_to_spec(spec, nominal=nominal)
    return spec


def plant_spec(terrain=None, *, timestep: float = 0.001) -> mujoco.MjSpec:
    """The plant's MjSpec with ground added (edit it, then ``.compile()``).

    Args:
        terrain: a ``gcmpc.diablo.terrain.Terrain`` (gets ``add_to_spec(spec,
            nominal=False)``), or None for flat ground.
        timestep: physics timestep (s), > 0.

    Raises:
        ValueError: if ``timestep`` is not a positive finite number.
    """
    return _spec(PLANT_XML, terrain, nominal=False, timestep=timestep)


def surrogate_spec(
    terrain=None, *, timestep: float = 0.005, visual: bool = True
) -> mujoco.MjSpec:
    """The surrogate's MjSpec with ground added (``add_to_spec(spec, nominal=True)``).

    ``visual=False`` drops the robot's geoms that collide with nothing (links and
    base, which carry no mass: every body has its ``<inertial>``): the MPC's copy,
    which rolls out the same bit for bit, about 5 % cheaper per step, and cannot be
    drawn as a robot.

    Raises:
        ValueError: if ``timestep`` is not a positive finite number.
    """
    spec = _spec(SURROGATE_XML, terrain, nominal=True, timestep=timestep)
    if not visual:
        for geom in list(spec.geoms):
            if geom.contype == 0 and geom.conaffinity == 0:
                spec.delete(geom)
    return spec


def load_plant(terrain=None, *, timestep: float = 0.001) -> mujoco.MjModel:
    """The closed-chain Diablo (nq 17, nv 16, nu 6) on ``terrain``.

    Args:
        terrain: a ``gcmpc.diablo.terrain.Terrain`` (the plant sees the full terrain,
            bumps included), or None for flat ground at z = 0.
        timestep: physics timestep (s), > 0.

    Returns:
        The compiled model; keyframe ``stand`` holds the nominal stance.

    Raises:
        ValueError: if ``timestep`` is not a positive finite number.
    """
    return plant_spec(terrain, timestep=timestep).compile()


def load_surrogate(
    terrain=None, *, timestep: float = 0.005, visual: bool = True
) -> mujoco.MjModel:
    """The prismatic-leg surrogate (nq 13, nv 12, nu 6), the MPC's internal model.

    Args:
        terrain: a ``gcmpc.diablo.terrain.Terrain`` (the surrogate sees its nominal,
            smooth form), or None for flat ground at z = 0.
        timestep: physics timestep (s), > 0 (5 ms and 2.5 ms are the tested ones).
        visual: False for the MPC's copy without the geoms that only draw it
            (:func:`surrogate_spec`).

    Raises:
        ValueError: if ``timestep`` is not a positive finite number.
    """
    return surrogate_spec(terrain, timestep=timestep, visual=visual).compile()
