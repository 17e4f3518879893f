"""The MPC's ground: a cheap local model of the terrain, refreshed every cycle.

On a heightfield (the E3 sloped field) every surrogate step costs about three
times a step on flat ground: the sphere-heightfield test makes several contacts
per wheel. The plant keeps the true terrain; the MPC can instead see planes that
are posed, before every cycle, from the analytic terrain under the robot
(``ControllerConfig.mpc_ground``):

- ``"exact"``: the terrain itself (its heightfield), as the plant has it;
- ``"plane"``: one plane through the ground points under both wheels, with the
  terrain's slope along the heading (the mean of the two points'): what the
  robot stands on, side slope included;
- ``"coarse"``: the terrain's heightfield resampled at ``COARSE_CELL`` (0.2 m
  instead of the sloped field's 5 cm): fewer, larger triangles, so a wheel
  touches one or two of them instead of five or six (terrains without a
  heightfield stay exact);
- ``"wheels"``: one plane per wheel, each tangent to the ground under that wheel
  (each wheel collides with its own plane only), so a side slope and a different
  height under each wheel are kept.

Planes are what a surrogate step on flat ground costs. Only terrains whose nominal
ground is a heightfield (``Terrain.heightfield``: the sloped field) get a cheap
model; planes and the ramp course's boxes cost what a plane costs and are always
modelled exactly. ``docs/mpc_ground.md`` has the prediction errors
and closed-loop results that chose the default.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Literal

import mujoco
import numpy as np

from gcmpc.diablo.terrain import (
    CONAFFINITY,
    CONTYPE,
    FRICTION,
    PREFIX,
    Bumpy,
    SlopedField,
    Terrain,
)

MpcGround = Literal["exact", "coarse", "plane", "wheels"]
MPC_GROUNDS: tuple[str, ...] = ("exact", "coarse", "plane", "wheels")
#: grid spacing (m) of the ``"coarse"`` heightfield
COARSE_CELL = 0.2
#: the controller's default: on the sloped field the cycle costs 1.1 times what it
#: costs on flat ground, and over 10 seeds of the figure eight it falls and spins
#: no more than on the heightfield (``docs/realtime.md``)
DEFAULT_MPC_GROUND = "wheels"

WHEELS = ("left_wheel", "right_wheel")
#: collision bits of the per-wheel planes (left, right); a wheel's conaffinity
#: gets its plane's bit, so each wheel touches its own plane only
_WHEEL_BITS = (4, 8)
_FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS


def plane_names(mode: str) -> tuple[str, ...]:
    """Names of the plane geoms (and of their bodies) a local ground of ``mode``
    adds."""
    if mode == "plane":
        return (PREFIX + "local",)
    if mode == "wheels":
        return tuple(PREFIX + f"local_{w}" for w in WHEELS)
    raise ValueError(f"no local planes for mpc_ground {mode!r}")


def is_local(terrain: Terrain | None, mode: str) -> bool:
    """Whether the MPC models ``terrain`` by local planes under ``mode``: only a
    terrain whose nominal ground is a heightfield (planes and boxes cost what a
    plane costs, and planes would miss the ramps' kinks)."""
    return (
        mode in ("plane", "wheels")
        and terrain is not None
        and bool(terrain.heightfield)
    )


def mpc_terrain(terrain: Terrain | None, mode: str) -> Terrain | None:
    """The terrain the MPC's model is built from under ``mode`` when it is not
    :func:`is_local`: the terrain itself, or for ``"coarse"`` its heightfield at
    ``COARSE_CELL``."""
    if mode != "coarse" or terrain is None:
        return terrain
    if isinstance(terrain, Bumpy):  # the MPC sees the nominal (base) ground
        return mpc_terrain(terrain.base, mode)
    if isinstance(terrain, SlopedField) and terrain.cell < COARSE_CELL:
        return replace(terrain, cell=COARSE_CELL)
    return terrain


class LocalPlanes:
    """What :func:`gcmpc.diablo.model.surrogate_spec` adds for a local ground: a
    plane geom on a jointless body each (posed later by :class:`GroundRefresh`),
    no terrain geometry.

    Args:
        mode: ``"plane"`` or ``"wheels"``.
    """

    def __init__(self, mode: str):
        self.names = plane_names(mode)
        self.mode = mode

    def add_to_spec(self, spec: mujoco.MjSpec, *, nominal: bool) -> None:
        del nominal  # the MPC's alone
        for i, name in enumerate(self.names):
            if self.mode == "wheels":
                bits = dict(contype=_WHEEL_BITS[i], conaffinity=0)
                wheel = spec.geom(WHEELS[i])
                wheel.conaffinity = int(wheel.conaffinity) | _WHEEL_BITS[i]
            else:
                bits = dict(contype=CONTYPE, conaffinity=CONAFFINITY)
            # on a jointless body: mj_kinematics poses it from body_pos/body_quat
            # every step, while world-body geoms keep their compiled pose
            body = spec.worldbody.add_body(name=name)
            body.add_geom(
                name=name,
                type=mujoco.mjtGeom.mjGEOM_PLANE,
                size=[0.0, 0.0, 0.05],
                friction=list(FRICTION),
                **bits,
            )


def _plane_quat(gx: float, gy: float, out: np.ndarray) -> None:
    """The quaternion turning +z into the upward normal of a plane of gradient
    (gx, gy): half-way between +z and n = (-gx, -gy, 1) / |.|."""
    norm = math.sqrt(gx * gx + gy * gy + 1.0)
    nx, ny, nz = -gx / norm, -gy / norm, 1.0 / norm
    w, x, y = 1.0 + nz, -ny, nx
    s = 1.0 / math.sqrt(w * w + x * x + y * y)
    out[0], out[1], out[2], out[3] = w * s, x * s, y * s, 0.0


class GroundRefresh:
    """Poses a surrogate's local planes under the robot of a state; one per MPC
    (it keeps a scratch ``MjData`` for the wheels' forward kinematics).

    Args:
        model: a surrogate built with :class:`LocalPlanes` (the MPC's model; the
            planes are moved in it, in place).
        terrain: the analytic terrain the planes follow.
        mode: ``"plane"`` or ``"wheels"``.
    """

    def __init__(self, model: mujoco.MjModel, terrain: Terrain, mode: str):
        self.model = model
        self.terrain = terrain
        self.mode = mode
        self.data = mujoco.MjData(model)
        self.planes = [model.body(n).id for n in plane_names(mode)]
        self.wheels = [model.geom(w).id for w in WHEELS]
        self.radius = float(model.geom_size[self.wheels[0], 0])

    def contact_points(self) -> tuple[np.ndarray, np.ndarray]:
        """(2,) x and y of the ground points under the two wheels (after
        :meth:`__call__`'s kinematics): each wheel centre moved by its radius
        along the ground's normal, the normal taken under the centre."""
        c = self.data.geom_xpos[self.wheels]
        x, y = c[:, 0].copy(), c[:, 1].copy()
        gx, gy = self.terrain.gradient(x, y)
        norm = np.sqrt(gx * gx + gy * gy + 1.0)
        # the sphere touches the ground at centre - r n, n = (-gx, -gy, 1) / |.|
        return x + self.radius * gx / norm, y + self.radius * gy / norm

    def __call__(self, state: np.ndarray) -> None:
        m, d = self.model, self.data
        mujoco.mj_setState(m, d, state, _FULLPHYSICS)
        mujoco.mj_kinematics(m, d)
        x, y = self.contact_points()
        h, gx, gy = self.terrain.height_gradient(x, y)
        if self.mode == "plane":
            # through both points: the secant across the axle, and along the
            # heading (perpendicular to it) the mean of the two gradients
            ax, ay = x[0] - x[1], y[0] - y[1]
            span2 = ax * ax + ay * ay
            gxm, gym = 0.5 * (gx[0] + gx[1]), 0.5 * (gy[0] + gy[1])
            if span2 > 1e-12:
                along = (gxm * ax + gym * ay) / span2  # the mean gradient's part
                secant = (h[0] - h[1]) / span2  # across the axle, per unit of a
                gxm += (secant - along) * ax
                gym += (secant - along) * ay
            x, y, h = [x.mean()], [y.mean()], [h.mean()]
            gx, gy = [gxm], [gym]
        for i, b in enumerate(self.planes):
            m.body_pos[b] = (x[i], y[i], h[i])
            _plane_quat(float(gx[i]), float(gy[i]), m.body_quat[b])


__all__ = [
    "MPC_GROUNDS",
    "GroundRefresh",
    "LocalPlanes",
    "MpcGround",
    "COARSE_CELL",
    "DEFAULT_MPC_GROUND",
    "is_local",
    "mpc_terrain",
    "plane_names",
]
