"""The Diablo's running cost, observation o and tip-over test, on sensor data.

Everything here works on *sensor data* of the surrogate model, vectorised over any
leading batch shape, so the same functions serve the MPPI rollouts (``(K, H + 1,
nsensordata)``), the value function's training data and the plant loop (whose state is
converted to the surrogate's every cycle).

Running cost (paper Eq. ``mpc_cost``), with
``d(a, b, beta) = 1 - exp(-beta |a - b|^2)``::

    c = w_v d(v, v_goal; 5) + w_w d(w, w_goal; 5) + w_tip [z_base-wheel < z_th] + c_u

``v`` is the base's forward speed (world-frame base velocity projected on the
horizontal heading direction), ``w`` the base's yaw rate (world z component of its
angular velocity). The control cost ``c_u`` uses MPPI's ``Sigma^-1`` metric; what
``u`` is, is a choice (``CostConfig.control_cost``):

- ``"perturbation"``: ``eps^T Sigma^-1 eps`` with ``eps`` the sampled perturbation
  (bounded, chi-square with nu degrees of freedom in expectation);
- ``"cross"``: ``beta (U - u_ref)^T Sigma^-1 eps``, the information-theoretic MPPI
  term that the importance weights call for (``U`` the nominal before the update,
  ``u_ref`` the passive command: wheels still, legs at the stance);
- ``"none"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from gcmpc.diablo.model import COMMON_SENSORS, SURROGATE_SENSORS
from gcmpc.mppi import sensor_slices

#: Sensors the task reads, and their sizes.
TASK_SENSORS: dict[str, int] = {**COMMON_SENSORS, **SURROGATE_SENSORS}

#: The 20 numbers of the observation o (paper Sec. 5.2), in order.
OBS_NAMES: tuple[str, ...] = (
    "z_base_wheel",
    "dx_base_wheel",
    "dy_base_wheel",
    "dz_base_wheel",
    "roll",
    "pitch",
    "yaw",
    "gyro_x",
    "gyro_y",
    "gyro_z",
    "left_r",
    "left_theta",
    "right_r",
    "right_theta",
    "left_r_vel",
    "left_theta_vel",
    "right_r_vel",
    "right_theta_vel",
    "left_wheel_vel",
    "right_wheel_vel",
)
OBS_DIM = len(OBS_NAMES)
#: o without the world yaw (``obs_yaw = "none"``): every other entry is already
#: invariant to the world heading (ZYX roll and pitch, body-frame gyro, velocities
#: in the heading frame, leg and wheel coordinates)
OBS_NAMES_NO_YAW: tuple[str, ...] = tuple(n for n in OBS_NAMES if n != "yaw")


@dataclass(frozen=True)
class SensorLayout:
    """Where each named sensor sits in ``sensordata``: name -> (start, size)."""

    slots: dict[str, tuple[int, int]]
    nsensordata: int

    def __post_init__(self) -> None:
        # columns() per tuple of names and rows() per spec, made once
        object.__setattr__(self, "_columns", {})
        object.__setattr__(self, "_rows", {})

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> SensorLayout:
        slots = {
            name: (sl.start, sl.stop - sl.start)
            for name, sl in sensor_slices(model).items()
        }
        missing = [n for n in TASK_SENSORS if n not in slots]
        if missing:
            raise ValueError(
                f"model lacks the sensors {missing} that the Diablo task reads; "
                "use gcmpc.diablo.model.load_surrogate() or add them to the MJCF"
            )
        for name, size in TASK_SENSORS.items():
            if slots[name][1] != size:
                raise ValueError(
                    f"sensor '{name}' has size {slots[name][1]}, expected {size}"
                )
        return cls(slots=slots, nsensordata=int(model.nsensordata))

    def columns(self, names: tuple[str, ...]) -> np.ndarray:
        """The ``sensordata`` columns of the size-1 sensors ``names``, in order:
        one gather for them all (made once per tuple)."""
        cols = self._columns.get(names)
        if cols is None:
            sizes = {n: self.slots[n][1] for n in names}
            if any(v != 1 for v in sizes.values()):
                raise ValueError(f"columns() takes size-1 sensors, got sizes {sizes}")
            cols = self._columns[names] = np.array([self.slots[n][0] for n in names])
        return cols

    def rows(self, sensordata: np.ndarray, spec: tuple) -> np.ndarray:
        """The sensor entries ``spec`` names (a sensor's name for all its
        entries, ``(name, i)`` for its ``i``-th) gathered in one indexing, one
        contiguous row each: shape ``(n,) + sensordata.shape[:-1]``. The rows are
        the same numbers as :meth:`get`'s columns; arithmetic on them makes no
        strided passes over ``sensordata`` (index arrays made once per spec)."""
        idx = self._rows.get(spec)
        if idx is None:
            cols = []
            for item in spec:
                name, i = (item, None) if isinstance(item, str) else item
                start, size = self.slots[name]
                cols += range(start, start + size) if i is None else [start + i]
            idx = self._rows[spec] = np.array(cols)
        nd = sensordata.ndim  # the sensors' axis first, then index it
        return sensordata.transpose((nd - 1, *range(nd - 1)))[idx]

    def get(self, sensordata: np.ndarray, name: str) -> np.ndarray:
        """``sensordata[..., slot]``; a size-1 sensor loses its last axis."""
        start, size = self.slots[name]
        if size == 1:
            return sensordata[..., start]
        return sensordata[..., start : start + size]


def _clip_unit(x: np.ndarray) -> np.ndarray:
    """``x`` clipped into [-1, 1] (``np.clip``'s numbers at a fraction of its
    call's cost on a few dozen entries)."""
    return np.maximum(np.minimum(x, 1.0), -1.0)


def _yaw_of(qw, qx, qy, qz) -> np.ndarray:
    """ZYX yaw of the unit quaternions with components ``(qw, qx, qy, qz)``."""
    return np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def quat_to_rpy(quat: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Roll, pitch, yaw (ZYX Euler) of unit quaternions ``(..., 4)``, (w, x, y, z);
    into ``out`` (``(..., 3)``, e.g. a view of a wider array) if given."""
    if out is None:
        out = np.empty(quat.shape[:-1] + (3,))
    _rpy_of(quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3], out)
    return out


def _rpy_of(qw, qx, qy, qz, out: np.ndarray) -> None:
    """:func:`quat_to_rpy` from the components, into ``out`` (``(..., 3)``)."""
    np.arctan2(
        2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy), out=out[..., 0]
    )
    np.arcsin(_clip_unit(2.0 * (qw * qy - qz * qx)), out=out[..., 1])
    np.arctan2(
        2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz), out=out[..., 2]
    )


def heading(layout: SensorLayout, sd: np.ndarray) -> np.ndarray:
    """The base's yaw in the world (rad), shape ``sd.shape[:-1]``."""
    q = layout.get(sd, "base_quat")
    return _yaw_of(q[..., 0], q[..., 1], q[..., 2], q[..., 3])


def _height_of(z_base, z_left, z_right) -> np.ndarray:
    return z_base - 0.5 * (z_left + z_right)


def base_height_above_wheels(layout: SensorLayout, sd: np.ndarray) -> np.ndarray:
    """``z_base - mean(z_axle)`` (m), shape ``sd.shape[:-1]``."""
    return _height_of(
        layout.get(sd, "base_pos")[..., 2],
        layout.get(sd, "left_axle_pos")[..., 2],
        layout.get(sd, "right_axle_pos")[..., 2],
    )


def _forward_of(qw, qx, qy, qz, vx, vy) -> np.ndarray:
    yaw = _yaw_of(qw, qx, qy, qz)
    return np.cos(yaw) * vx + np.sin(yaw) * vy


def forward_speed(layout: SensorLayout, sd: np.ndarray) -> np.ndarray:
    """Base velocity along its horizontal heading (m/s)."""
    q = layout.get(sd, "base_quat")
    v = layout.get(sd, "base_linvel")
    return _forward_of(q[..., 0], q[..., 1], q[..., 2], q[..., 3], v[..., 0], v[..., 1])


def _yaw_rate_of(qw, qx, qy, qz, gx, gy, gz) -> np.ndarray:
    # third row of the rotation matrix body -> world
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    return r20 * gx + r21 * gy + r22 * gz


def yaw_rate(layout: SensorLayout, sd: np.ndarray) -> np.ndarray:
    """World-z component of the base's angular velocity (rad/s)."""
    q = layout.get(sd, "base_quat")
    g = layout.get(sd, "base_gyro")
    return _yaw_rate_of(
        q[..., 0], q[..., 1], q[..., 2], q[..., 3], g[..., 0], g[..., 1], g[..., 2]
    )


def _up_of(qx, qy) -> np.ndarray:
    """The world z component of the base's z axis: the cosine of its tilt."""
    return 1.0 - 2.0 * (qx * qx + qy * qy)


def tilt(layout: SensorLayout, sd: np.ndarray) -> np.ndarray:
    """Angle (rad) between the base's z axis and the world's z axis."""
    q = layout.get(sd, "base_quat")
    return np.arccos(_clip_unit(_up_of(q[..., 1], q[..., 2])))


#: the heights of the base and of the two wheel axles, as :meth:`SensorLayout.rows`
#: names them
_HEIGHTS = (("base_pos", 2), ("left_axle_pos", 2), ("right_axle_pos", 2))
#: what the running cost reads, gathered in one indexing: the base's orientation,
#: its horizontal velocity, its gyro and the heights
_COST_ROWS = ("base_quat", ("base_linvel", 0), ("base_linvel", 1), "base_gyro") + (
    _HEIGHTS
)
#: what the tip-over test reads: the orientation's x, y and the heights
_FALL_ROWS = (("base_quat", 1), ("base_quat", 2)) + _HEIGHTS
#: what the observation reads but the gyro and the leg and wheel columns
_OBS_ROWS = (
    "base_quat",
    "base_linvel",
    "left_axle_linvel",
    "right_axle_linvel",
) + _HEIGHTS


def observation(
    layout: SensorLayout,
    sd: np.ndarray,
    out: np.ndarray | None = None,
    *,
    yaw: bool = True,
):
    """The 20-number observation o (``OBS_NAMES``), shape ``sd.shape[:-1] + (20,)``;
    with ``yaw=False`` the 19 numbers of ``OBS_NAMES_NO_YAW``.

    Frames: the base-minus-wheel velocity is expressed in the base's heading frame
    (yaw only), so that it does not depend on the direction of travel; roll, pitch,
    yaw are ZYX Euler angles of the base in the world; the angular velocity is the
    gyro's (body frame); leg coordinates are the surrogate's (r, theta) per side;
    wheel speeds are the wheel joints' velocities.
    """
    shape = sd.shape[:-1] + (OBS_DIM if yaw else OBS_DIM - 1,)
    if out is None:
        out = np.empty(shape)
    elif out.shape != shape:
        raise ValueError(f"out has shape {out.shape}, expected {shape}")
    (qw, qx, qy, qz, vx, vy, vz, lvx, lvy, lvz, rvx, rvy, rvz, zb, zl, zr) = (
        layout.rows(sd, _OBS_ROWS)
    )
    k = 7 if yaw else 6  # roll, pitch (and yaw)
    # roll, pitch, yaw straight into o's columns 4-6; without the yaw, the gyro
    # below takes column 6 once the heading's cos and sin are read from it
    _rpy_of(qw, qx, qy, qz, out[..., 4:7])
    psi = out[..., 6]
    c, s = np.cos(psi), np.sin(psi)
    dx = vx - 0.5 * (lvx + rvx)
    dy = vy - 0.5 * (lvy + rvy)
    out[..., 0] = _height_of(zb, zl, zr)
    out[..., 1] = c * dx + s * dy
    out[..., 2] = -s * dx + c * dy
    out[..., 3] = vz - 0.5 * (lvz + rvz)
    out[..., k : k + 3] = layout.get(sd, "base_gyro")
    out[..., k + 3 :] = sd[..., layout.columns(OBS_NAMES[10:])]
    return out


def dist(a: np.ndarray, b: np.ndarray, beta: float) -> np.ndarray:
    """The paper's ``d(a, b, beta) = 1 - exp(-beta |a - b|^2)``, per entry."""
    return 1.0 - np.exp(-beta * (a - b) ** 2)


@dataclass(frozen=True)
class CostConfig:
    """Weights of the running cost (paper Eq. mpc_cost) and the tip-over test."""

    w_v: float = 10.0
    w_w: float = 5.0
    beta_v: float = 5.0
    beta_w: float = 5.0
    w_tip: float = 3.0
    #: base height above the wheel axles (m) below which the tip cost fires
    z_th: float = 0.12
    #: "none" by default: with include_nominal the noise-free nominal pays no
    #: control cost, and both other forms made the robot fall at 0.32 s in our
    #: sweeps (docs/tuning.md)
    control_cost: Literal["perturbation", "cross", "none"] = "none"
    control_weight: float = 1.0
    #: the plant counts as fallen below this base-wheel height (m) ...
    z_fall: float = 0.08
    #: ... or beyond this tilt of the base (rad)
    max_tilt: float = 1.0

    def __post_init__(self) -> None:
        for name in ("w_v", "w_w", "beta_v", "beta_w", "w_tip", "control_weight"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"cost.{name} must be a finite number >= 0, got {v}")
        if self.control_cost not in ("perturbation", "cross", "none"):
            raise ValueError(
                "cost.control_cost must be 'perturbation', 'cross' or 'none', "
                f"got {self.control_cost!r}"
            )
        if not 0 < self.z_fall <= self.z_th:
            raise ValueError("need 0 < cost.z_fall <= cost.z_th")
        if not 0 < self.max_tilt < np.pi:
            raise ValueError("cost.max_tilt must be in (0, pi) rad")


#: the terms of :func:`stage_cost`, in the order :func:`stage_cost_terms` gives them
STAGE_COST_TERMS = ("speed", "yaw_rate", "tip")


def stage_cost_terms(
    layout: SensorLayout, sd: np.ndarray, goals: np.ndarray, cfg: CostConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The terms of :func:`stage_cost` (:data:`STAGE_COST_TERMS`): the forward
    speed's and the yaw rate's distance from the goal's, weighted, and the tip cost."""
    qw, qx, qy, qz, vx, vy, gx, gy, gz, zb, zl, zr = layout.rows(sd, _COST_ROWS)
    v = _forward_of(qw, qx, qy, qz, vx, vy)
    w = _yaw_rate_of(qw, qx, qy, qz, gx, gy, gz)
    return (
        cfg.w_v * dist(v, goals[..., 0], cfg.beta_v),
        cfg.w_w * dist(w, goals[..., 1], cfg.beta_w),
        cfg.w_tip * (_height_of(zb, zl, zr) < cfg.z_th),
    )


def stage_cost(
    layout: SensorLayout, sd: np.ndarray, goals: np.ndarray, cfg: CostConfig
) -> np.ndarray:
    """The state part of the running cost: ``sd (..., nsd)``, ``goals (..., >= 2)``;
    the sum of :func:`stage_cost_terms`."""
    c, cw, ctip = stage_cost_terms(layout, sd, goals, cfg)
    c += cw
    c += ctip
    return c


def max_stage_cost(cfg: CostConfig) -> float:
    """The largest value :func:`stage_cost` can take."""
    return cfg.w_v + cfg.w_w + cfg.w_tip


def fallen(layout: SensorLayout, sd: np.ndarray, cfg: CostConfig) -> np.ndarray:
    """Tip-over: base too low above the wheels (``z_fall``) or too tilted
    (``max_tilt``: the tilt's cosine below its cosine)."""
    qx, qy, zb, zl, zr = layout.rows(sd, _FALL_ROWS)
    return (_height_of(zb, zl, zr) < cfg.z_fall) | (
        _up_of(qx, qy) < math.cos(cfg.max_tilt)
    )
