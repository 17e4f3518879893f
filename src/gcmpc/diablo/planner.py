"""Upper layer: reference trajectories, Kanayama tracking control, goal sequences.

The upper layer turns a reference trajectory and the robot's planar pose into the
goal sequence ``g_0..g_H`` that the lower-layer MPC tracks and whose last entry
conditions the learned terminal value (paper, "Upper Layer" and Algorithm 2).

Conventions used throughout:

- A *pose* is ``(x, y, psi)``: planar position in metres and yaw in radians of the
  robot's unicycle point (the point whose velocity is the goal's ``v``, e.g. the
  midpoint of the wheel axles). Yaw need not be wrapped.
- A *reference* gives ``(x, y, psi, v, w)`` at time ``t``: the reference position,
  heading, forward speed (m/s) and yaw rate (rad/s).
- A *goal* row is ``[v, w]`` (flat ground) or ``[v, w, alpha]`` (sloped ground) with
  ``v`` in m/s, ``w`` in rad/s and ``alpha`` in **degrees**, positive uphill along
  the heading. Degrees match the paper's goal ranges (Table "Goal Variables":
  alpha in (-25, 25) deg). Slope functions (``slope_fn``, e.g.
  ``gcmpc.diablo.terrain.Terrain.slope_ahead``) return radians; the planners convert.

Kanayama control (Kanayama et al. 1990; gains from the paper's table) with the
pose error in the robot frame::

    e_x   =  cos(psi) (x_r - x) + sin(psi) (y_r - y)
    e_y   = -sin(psi) (x_r - x) + cos(psi) (y_r - y)
    e_psi =  wrap(psi_r - psi)
    v = v_r cos(e_psi) + Kx e_x
    w = w_r + v_r (Ky e_y + Kpsi sin(e_psi))
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from gcmpc.checks import nonnegative, positive, real

__all__ = [
    "ArcSlopeGoal",
    "RefPoint",
    "Reference",
    "Lemniscate",
    "ConstantVelocity",
    "StraightLine",
    "Kanayama",
    "Planner",
    "GoalPlan",
    "GoalPlanner",
    "UnicycleRollout",
    "simulate_unicycle",
    "start_warp",
    "wrap_angle",
    "unicycle_step",
]

SlopeFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``slope_fn(x, y, yaw) -> alpha``: arrays of equal shape in, slope angle in radians
along the heading (positive uphill) out, like ``Terrain.slope_ahead``."""

_TAU = 2.0 * math.pi


def wrap_angle(a: Any) -> Any:
    """Wrap angles to ``[-pi, pi)``; works on floats and arrays."""
    return (np.asarray(a) + np.pi) % _TAU - np.pi


def _sinc(h: float) -> float:
    """``sin(h) / h`` with the removable singularity at 0 filled in."""
    if abs(h) < 1e-4:
        return 1.0 - h * h / 6.0
    return math.sin(h) / h


def unicycle_step(
    pose: Sequence[float], v: float, w: float, dt: float
) -> tuple[float, float, float]:
    """Move a unicycle exactly along the arc of constant ``(v, w)`` for ``dt``.

    Args:
        pose: ``(x, y, psi)``.
        v: forward speed (m/s).
        w: yaw rate (rad/s).
        dt: duration (s).

    Returns:
        The new pose ``(x, y, psi)``; ``psi`` is not wrapped.
    """
    x, y, p = pose
    h = 0.5 * w * dt
    d = v * dt * _sinc(h)  # chord length of the arc
    pm = p + h  # the chord points along the mean heading
    return x + d * math.cos(pm), y + d * math.sin(pm), p + 2.0 * h


def _arc(
    t: np.ndarray, v: float, w: float, x0: float, y0: float, psi0: float
) -> tuple[np.ndarray, ...]:
    """Vectorised exact unicycle path of constant ``(v, w)`` from ``(x0, y0, psi0)``."""
    dpsi = w * t
    d = v * t * np.sinc(dpsi / _TAU)  # np.sinc(x) = sin(pi x) / (pi x)
    pm = psi0 + 0.5 * dpsi
    x = x0 + d * np.cos(pm)
    y = y0 + d * np.sin(pm)
    return x, y, psi0 + dpsi, np.full_like(t, v), np.full_like(t, w)


def start_warp(t: np.ndarray, start_s: float) -> tuple[np.ndarray, np.ndarray]:
    """A reference's own time ``tau`` and its rate ``dtau/dt`` at times ``t`` when
    it starts from rest: constant acceleration of ``tau`` over ``start_s`` seconds
    (``tau = t^2 / (2 start_s)``, rate ``t / start_s``), then ``tau = t - start_s / 2``
    at rate 1; ``t <= 0`` is the start. ``start_s = 0`` is ``tau = t``."""
    t = np.asarray(t, dtype=float)
    if start_s == 0.0:
        return t, np.ones_like(t)
    tc = np.clip(t, 0.0, start_s)
    return tc * tc / (2.0 * start_s) + np.maximum(t - start_s, 0.0), tc / start_s


def _check_range(name: str, rng: Sequence[float] | None) -> tuple[float, float] | None:
    if rng is None:
        return None
    if len(rng) != 2:
        raise ValueError(f"{name} must be a pair (low, high) or None, got {rng!r}.")
    lo, hi = float(rng[0]), float(rng[1])
    if math.isnan(lo) or math.isnan(hi) or lo > hi:
        raise ValueError(f"{name} must satisfy low <= high, got ({lo}, {hi}).")
    return lo, hi


def _intersect(name: str, *ranges: tuple[float, float] | None) -> tuple[float, float]:
    lo, hi = -math.inf, math.inf
    for rng in ranges:
        if rng is not None:
            lo, hi = max(lo, rng[0]), min(hi, rng[1])
    if lo > hi:
        raise ValueError(f"the Kanayama and planner {name}s do not overlap.")
    return lo, hi


def _check_pose(pose: Any) -> tuple[float, float, float]:
    if isinstance(pose, tuple) and len(pose) == 3:  # fast path for the hot loop
        x, y, p = (float(a) for a in pose)
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(p):
            return x, y, p
    arr = np.asarray(pose, dtype=float)
    if arr.shape != (3,):
        raise ValueError(
            f"pose must be (x, y, psi) with shape (3,), got shape {arr.shape}."
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"pose must be finite, got {arr.tolist()}.")
    return float(arr[0]), float(arr[1]), float(arr[2])


def _check_horizon(H: Any, dt: Any) -> tuple[int, float]:
    try:
        ok = not isinstance(H, bool) and int(H) == H and H >= 1
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ValueError(f"horizon H must be an integer >= 1, got {H!r}.")
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        dt = math.nan
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(
            f"dt must be a positive finite time step in seconds, got {dt}."
        )
    return int(H), dt


# --- references


@dataclass(frozen=True)
class RefPoint:
    """One reference sample: position (m), heading (rad), speed (m/s), yaw rate."""

    x: float
    y: float
    psi: float
    v: float
    w: float

    def as_array(self) -> np.ndarray:
        """``[x, y, psi, v, w]``, shape (5,)."""
        return np.array([self.x, self.y, self.psi, self.v, self.w])


@runtime_checkable
class Reference(Protocol):
    """What the planners need from a reference trajectory."""

    def at(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(x, y, psi, v, w)``, each of ``t``'s shape."""
        ...

    def sample(self, t: float) -> RefPoint: ...

    @property
    def duration(self) -> float | None: ...


class _ReferenceMixin:
    """``sample`` on top of a vectorised ``at``."""

    kind: str = ""

    def at(self, t: np.ndarray) -> tuple[np.ndarray, ...]:  # pragma: no cover
        raise NotImplementedError

    def sample(self, t: float) -> RefPoint:
        """The reference at one time ``t`` (s)."""
        vals = self.at(np.asarray(float(t)))
        return RefPoint(*(float(a) for a in vals))


@dataclass(frozen=True)
class Lemniscate(_ReferenceMixin):
    """The paper's figure eight (Eqs. fig_eight_state, fig_eight_ctrl).

    ``x = x0 + r sin(4 pi t / T)``, ``y = y0 + r cos(2 pi t / T) - r``. The curve
    starts at ``(x0, y0)`` heading along +x, first runs the upper lobe clockwise,
    crosses itself at ``(x0, y0 - r)`` and runs the lower lobe counter-clockwise;
    one period ``T`` is one episode (``duration``). The heading is the tangent
    direction ``atan2(dy/dt, dx/dt)`` from analytic derivatives; on this curve it
    stays within about +-2.68 rad, so it is continuous without unwrapping. The
    speed never vanishes (it lies between about ``0.70 * 2 pi r / T`` and
    ``2.24 * 2 pi r / T``).

    By default ``v`` and ``w`` are the analytic speed ``|p'(t)|`` and yaw rate
    ``(x' y'' - y' x'') / |p'|^2``. With ``finite_difference=True`` they are the
    paper's forward differences with step ``fd_dt``:
    ``v = |p(t + dt) - p(t)| / dt``, ``w = wrap(psi(t + dt) - psi(t)) / dt``, which
    agree with the analytic forms to O(dt).

    With ``start_s > 0`` the curve is run in its own time ``tau`` that starts from
    rest (:func:`start_warp`): the same path, its speed and yaw rate scaled from 0
    up to the paper's over ``start_s`` seconds, and one period lasts ``T + start_s
    / 2``. ``start_s = 0`` (default) is the paper's curve, at speed from t = 0.

    Attributes:
        r: size (m): the half-width of the eight; its height is ``2 r``.
        T: period (s).
        x0, y0: start point (m).
        finite_difference: use the paper's finite differences for ``v`` and ``w``.
        fd_dt: the finite-difference step (s).
        start_s: time to reach the curve's speed from rest (s); 0: at once.
    """

    r: float = 2.0
    T: float = 40.0
    x0: float = 0.0
    y0: float = 0.0
    finite_difference: bool = False
    fd_dt: float = 0.01
    start_s: float = 0.0
    kind: str = field(default="lemniscate", init=False, repr=False)

    def __post_init__(self) -> None:
        positive("Lemniscate r", self.r)
        positive("Lemniscate T", self.T)
        real("Lemniscate x0", self.x0)
        real("Lemniscate y0", self.y0)
        positive("Lemniscate fd_dt", self.fd_dt)
        nonnegative("Lemniscate start_s", self.start_s)  # 0: at speed at once

    @property
    def duration(self) -> float:
        return float(self.T) + 0.5 * self.start_s

    def _geometry(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """``x, y, psi`` and the tangent ``(x', y') / (r om)`` at times ``t``."""
        th = (_TAU / self.T) * np.asarray(t, dtype=float)
        s1, c1 = np.sin(th), np.cos(th)
        s2 = 2.0 * s1 * c1  # sin 2th
        c2 = 1.0 - 2.0 * s1 * s1  # cos 2th
        x = self.x0 + self.r * s2
        y = (self.y0 - self.r) + self.r * c1
        # x' = 2 r om cos 2th, y' = -r om sin th; atan2 ignores the factor r om.
        dx, dy = 2.0 * c2, -s1
        return x, y, np.arctan2(dy, dx), dx, dy, s2, c1

    def position(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x, y)`` at times ``t``."""
        return self._geometry(start_warp(t, self.start_s)[0])[:2]

    def heading(self, t: np.ndarray) -> np.ndarray:
        """Tangent heading ``atan2(y', x')`` at times ``t``."""
        return self._geometry(start_warp(t, self.start_s)[0])[2]

    def at(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(x, y, psi, v, w)`` at times ``t`` (any shape)."""
        tau, rate = start_warp(t, self.start_s)
        x, y, psi, dx, dy, s2, c1 = self._geometry(tau)
        if self.finite_difference:
            # the paper's differences in the curve's own time, at its rate
            h = self.fd_dt
            x1, y1, psi1 = self._geometry(tau + h)[:3]
            v = np.hypot(x1 - x, y1 - y) / h
            w = wrap_angle(psi1 - psi) / h
        else:
            om = _TAU / self.T
            sp2 = dx * dx + dy * dy
            v = (self.r * om) * np.sqrt(sp2)
            # w = (x' y'' - y' x'') / |p'|^2 with x'' = -4 r om^2 sin 2th and
            # y'' = -r om^2 cos th; the common factors leave one om.
            w = om * (4.0 * dy * s2 - dx * c1) / sp2
        if self.start_s:  # in the curve's own time, at its rate (1 without a start)
            v *= rate
            w *= rate
        return x, y, psi, v, w


@dataclass(frozen=True)
class ConstantVelocity(_ReferenceMixin):
    """The unicycle path of constant ``(v, w)`` from ``(x0, y0, psi0)`` at t = 0.

    A circle of radius ``v / w`` (a straight line when ``w == 0``); the heading
    ``psi0 + w t`` is not wrapped.

    Attributes:
        v: forward speed (m/s).
        w: yaw rate (rad/s).
        x0, y0, psi0: pose at t = 0.
        length_s: optional episode length (s), reported as ``duration``.
    """

    v: float
    w: float
    x0: float = 0.0
    y0: float = 0.0
    psi0: float = 0.0
    length_s: float | None = None
    kind: str = field(default="constant_velocity", init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("v", "w", "x0", "y0", "psi0"):
            real(f"ConstantVelocity {name}", getattr(self, name))
        if self.length_s is not None:
            positive("ConstantVelocity length_s", self.length_s)

    @property
    def duration(self) -> float | None:
        return self.length_s

    def at(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(x, y, psi, v, w)`` at times ``t`` (any shape)."""
        t = np.asarray(t, dtype=float)
        return _arc(t, self.v, self.w, self.x0, self.y0, self.psi0)


@dataclass(frozen=True)
class StraightLine(_ReferenceMixin):
    """Drive straight at speed ``v`` from ``(x0, y0)`` along ``psi0``.

    The default drives along +x from the origin, the direction of
    ``gcmpc.diablo.terrain.RampCourse``. With ``start_s > 0`` the reference starts at
    rest and reaches ``v`` at constant acceleration ``v / start_s`` (distance
    ``v t^2 / (2 start_s)``, then ``v (t - start_s / 2)``), so that a robot standing
    still at t = 0 is not asked for full speed at once: an inverted pendulum must
    first roll back to lean forward, and a step in the goal speed makes that
    manoeuvre large enough to tip it backwards.

    Attributes:
        v: forward speed (m/s).
        x0, y0, psi0: pose at t = 0.
        length_s: optional episode length (s), reported as ``duration``.
        start_s: time to reach ``v`` from rest (s); 0 starts at full speed.
    """

    v: float = 1.0
    x0: float = 0.0
    y0: float = 0.0
    psi0: float = 0.0
    length_s: float | None = None
    start_s: float = 0.0
    kind: str = field(default="straight_line", init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("v", "x0", "y0", "psi0"):
            real(f"StraightLine {name}", getattr(self, name))
        if self.length_s is not None:
            positive("StraightLine length_s", self.length_s)
        nonnegative("StraightLine start_s", self.start_s)  # 0: at speed at once

    @property
    def duration(self) -> float | None:
        return self.length_s

    def at(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(x, y, psi, v, w)`` at times ``t`` (any shape)."""
        t = np.asarray(t, dtype=float)
        if self.start_s == 0.0:
            return _arc(t, self.v, 0.0, self.x0, self.y0, self.psi0)
        tau, rate = start_warp(t, self.start_s)
        d, speed = self.v * tau, self.v * rate
        x = self.x0 + d * math.cos(self.psi0)
        y = self.y0 + d * math.sin(self.psi0)
        return x, y, np.full_like(t, self.psi0), speed, np.zeros_like(t)


# --- Kanayama


@dataclass(frozen=True)
class Kanayama:
    """Kanayama tracking control for a unicycle (gains: the paper's table).

    Attributes:
        Kx, Ky, Kpsi: gains on the along-track, cross-track and heading errors.
        v_range: optional ``(v_min, v_max)`` (m/s) to clip ``v`` to, e.g. the goal
            range the value was trained on. ``None`` (default): no clipping.
        w_range: optional ``(w_min, w_max)`` (rad/s), usually ``(-w_max, w_max)``.
            ``None`` (default): no clipping.
    """

    Kx: float = 3.0
    Ky: float = 3.0
    Kpsi: float = 2.0
    v_range: tuple[float, float] | None = None
    w_range: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("Kx", "Ky", "Kpsi"):
            positive(f"Kanayama gain {name}", getattr(self, name))
        object.__setattr__(self, "v_range", _check_range("v_range", self.v_range))
        object.__setattr__(self, "w_range", _check_range("w_range", self.w_range))

    @staticmethod
    def errors(pose: Any, ref: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose error in the robot frame.

        Args:
            pose: ``(..., 3)`` array of ``(x, y, psi)``.
            ref: ``(..., >=3)`` array starting ``(x_r, y_r, psi_r)``, or a
                :class:`RefPoint`.

        Returns:
            ``(e_x, e_y, e_psi)``, each of the broadcast leading shape; ``e_psi`` in
            ``[-pi, pi)``.
        """
        pose = np.asarray(pose, dtype=float)
        ref = ref.as_array() if isinstance(ref, RefPoint) else np.asarray(ref, float)
        dx = ref[..., 0] - pose[..., 0]
        dy = ref[..., 1] - pose[..., 1]
        c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
        e_x = c * dx + s * dy
        e_y = -s * dx + c * dy
        e_psi = wrap_angle(ref[..., 2] - pose[..., 2])
        return e_x, e_y, e_psi

    def control(self, pose: Any, ref: Any) -> tuple[np.ndarray, np.ndarray]:
        """Commanded ``(v, w)`` for poses tracking reference samples.

        Args:
            pose: ``(..., 3)`` array of ``(x, y, psi)``.
            ref: ``(..., 5)`` array of ``(x_r, y_r, psi_r, v_r, w_r)``, or a
                :class:`RefPoint`. Broadcasts against ``pose``.

        Returns:
            ``(v, w)`` arrays of the broadcast leading shape, clipped to
            ``v_range`` / ``w_range`` where set.
        """
        ref = ref.as_array() if isinstance(ref, RefPoint) else np.asarray(ref, float)
        e_x, e_y, e_psi = self.errors(pose, ref)
        v_r, w_r = ref[..., 3], ref[..., 4]
        v = v_r * np.cos(e_psi) + self.Kx * e_x
        w = w_r + v_r * (self.Ky * e_y + self.Kpsi * np.sin(e_psi))
        if self.v_range is not None:
            v = np.clip(v, *self.v_range)
        if self.w_range is not None:
            w = np.clip(w, *self.w_range)
        return v, w


# --- planners


@runtime_checkable
class Planner(Protocol):
    """An upper layer: the goal sequence for the MPC's horizon, each control cycle."""

    @property
    def goal_dim(self) -> int: ...

    def goals(self, t: float, pose: Any, *, H: int, dt: float) -> np.ndarray:
        """``(H + 1, goal_dim)`` goals ``g_0..g_H`` for knots at ``t + k dt``."""
        ...


@dataclass(frozen=True)
class GoalPlan:
    """A planned horizon: goals and the unicycle prediction behind them.

    Attributes:
        goals: ``(H + 1, goal_dim)`` rows ``[v, w]`` or ``[v, w, alpha_deg]``.
        poses: ``(H + 1, 3)`` predicted poses ``(x, y, psi)`` at ``t + k dt``.
        refs: ``(H + 1, 5)`` reference samples ``(x, y, psi, v, w)`` at ``t + k dt``.
    """

    goals: np.ndarray
    poses: np.ndarray
    refs: np.ndarray


def _slope_deg(slope_fn: SlopeFn, xs: Any, ys: Any, ps: Any) -> np.ndarray:
    alpha = np.asarray(
        slope_fn(np.asarray(xs), np.asarray(ys), np.asarray(ps)), dtype=float
    )
    if alpha.shape != np.shape(xs):
        raise ValueError(
            f"slope_fn returned shape {alpha.shape} for {np.shape(xs)} poses; it must "
            "return one slope angle (radians) per pose."
        )
    if not np.isfinite(alpha).all():
        raise ValueError("slope_fn returned non-finite slope angles.")
    return np.degrees(alpha)


class ArcSlopeGoal:
    """A constant ``(v, w)`` goal whose alpha is the ground's slope along the
    heading, at the poses predicted along the arc of constant ``(v, w)`` from the
    current pose: goals ``[v, w, alpha_deg]`` with alpha meaning at every knot what
    it means to :class:`GoalPlanner` at inference (training episodes with
    ``slope_goal = "heading"``).

    Args:
        v, w: the goal speed (m/s) and yaw rate (rad/s).
        slope_fn: ``slope_fn(x, y, yaw) -> radians``, e.g. ``terrain.slope_ahead``.
    """

    goal_dim = 3

    def __init__(self, v: float, w: float, slope_fn: SlopeFn) -> None:
        self.v = real("v", v)
        self.w = real("w", w)
        self.slope_fn = slope_fn

    def goals(self, t: float, pose: Any, *, H: int, dt: float) -> np.ndarray:
        H, dt = _check_horizon(H, dt)
        x, y, p = _check_pose(pose)
        xs, ys, ps, _, _ = _arc(np.arange(H + 1) * dt, self.v, self.w, x, y, p)
        out = np.empty((H + 1, 3))
        out[:, 0], out[:, 1] = self.v, self.w
        out[:, 2] = _slope_deg(self.slope_fn, xs, ys, ps)
        return out


class GoalPlanner:
    """Kanayama feedback over the horizon: the inference-time upper layer.

    Each control cycle, starting from the measured pose at time ``t``, for
    ``k = 0..H``: ``(v_k, w_k) = Kanayama(pose_k, ref(t + k dt))`` (clipped to
    ``v_range`` / ``w_range`` where set), the goal row is ``[v_k, w_k]`` (plus
    ``alpha_k`` in degrees from ``slope_fn`` at ``pose_k``), and the unicycle moves
    exactly along the arc of ``(v_k, w_k)`` for ``dt`` to ``pose_{k+1}``, i.e. the
    prediction assumes the robot follows each goal over its knot interval. ``dt``
    is the MPC's knot interval.

    Args:
        reference: the trajectory to follow.
        kanayama: the tracking law; its clip ranges and the planner's both apply.
        slope_fn: ``slope_fn(x, y, yaw) -> radians`` (e.g. ``terrain.slope_ahead``);
            adds the ``alpha`` column in degrees.
        goal_dim: 2 (``[v, w]``) or 3 (``[v, w, alpha]``). ``None``: 3 with a
            ``slope_fn``, 2 without. 3 without a ``slope_fn`` emits ``alpha = 0``
            (flat ground for a value trained with slopes).
        v_range: optional ``(v_min, v_max)`` (m/s) clip for the emitted and
            predicted ``v``, e.g. the trained goal range ``(0, 1)``.
        w_range: optional ``(w_min, w_max)`` (rad/s) clip, e.g. ``(-1.2, 1.2)``.
    """

    def __init__(
        self,
        reference: Reference,
        *,
        kanayama: Kanayama | None = None,
        slope_fn: SlopeFn | None = None,
        goal_dim: int | None = None,
        v_range: Sequence[float] | None = None,
        w_range: Sequence[float] | None = None,
    ) -> None:
        if not callable(getattr(reference, "at", None)):
            raise ValueError("reference must have a vectorised at(t) method.")
        self.reference = reference
        self.kanayama = Kanayama() if kanayama is None else kanayama
        self.slope_fn = slope_fn
        if goal_dim is None:
            goal_dim = 2 if slope_fn is None else 3
        if goal_dim not in (2, 3):
            raise ValueError(f"goal_dim must be 2 or 3, got {goal_dim!r}.")
        if goal_dim == 2 and slope_fn is not None:
            raise ValueError("goal_dim=2 has no slope column; drop slope_fn or use 3.")
        self._goal_dim = int(goal_dim)
        self.v_range = _check_range("v_range", v_range)
        self.w_range = _check_range("w_range", w_range)
        # Effective clip bounds: the Kanayama law's and the planner's together.
        self._v_lo, self._v_hi = _intersect(
            "v_range", self.kanayama.v_range, self.v_range
        )
        self._w_lo, self._w_hi = _intersect(
            "w_range", self.kanayama.w_range, self.w_range
        )

    @property
    def goal_dim(self) -> int:
        return self._goal_dim

    def plan(self, t: float, pose: Any, *, H: int, dt: float) -> GoalPlan:
        """The goals ``g_0..g_H`` and the predicted poses and reference behind them.

        Args:
            t: current time (s) on the reference's clock.
            pose: measured ``(x, y, psi)``.
            H: MPC horizon in knots (>= 1); ``H + 1`` goals are returned.
            dt: knot interval (s).

        Returns:
            A :class:`GoalPlan`.
        """
        goals, poses, ref_cols = self._solve(t, pose, H, dt)
        return GoalPlan(goals=goals, poses=poses, refs=np.stack(ref_cols, axis=-1))

    def goals(self, t: float, pose: Any, *, H: int, dt: float) -> np.ndarray:
        """``(H + 1, goal_dim)`` goals for knots at ``t + k dt``; see :meth:`plan`
        (the control loop's every cycle: no :class:`GoalPlan` made)."""
        return self._solve(t, pose, H, dt)[0]

    def _solve(
        self, t: float, pose: Any, H: int, dt: float
    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
        """The goals, the predicted poses and the reference's columns."""
        H, dt = _check_horizon(H, dt)
        t = real("t", t)
        x, y, p = _check_pose(pose)
        n = H + 1
        ref_cols = self.reference.at(t + np.arange(n) * dt)
        pr = np.asarray(ref_cols[2], dtype=float)
        xr, yr, vr, wr, cr, sr = (
            np.asarray(a, dtype=float).tolist()
            for a in (ref_cols[0], ref_cols[1], ref_cols[3], ref_cols[4])
            + (np.cos(pr), np.sin(pr))
        )
        Kx, Ky, Kp = self.kanayama.Kx, self.kanayama.Ky, self.kanayama.Kpsi
        v_lo, v_hi, w_lo, w_hi = self._v_lo, self._v_hi, self._w_lo, self._w_hi
        cos, sin = math.cos, math.sin
        out = np.empty((n, 5))
        rows = []
        # Scalar loop (each step depends on the last). Only cos/sin of e_psi enter
        # the law, so no wrapping is needed: cos(psi_r - psi) and sin(psi_r - psi)
        # come from the angle-difference identities, and the heading's (c, s) is
        # carried by rotation, leaving two trig calls per step.
        c, s = cos(p), sin(p)
        for k in range(n):
            dx, dy = xr[k] - x, yr[k] - y
            ex = c * dx + s * dy
            ey = c * dy - s * dx
            ce = cr[k] * c + sr[k] * s  # cos(e_psi)
            se = sr[k] * c - cr[k] * s  # sin(e_psi)
            vk = vr[k]
            v = vk * ce + Kx * ex
            w = wr[k] + vk * (Ky * ey + Kp * se)
            v = v_lo if v < v_lo else (v_hi if v > v_hi else v)
            w = w_lo if w < w_lo else (w_hi if w > w_hi else w)
            rows.append((v, w, x, y, p))
            # Exact arc of constant (v, w) over dt (see unicycle_step): the chord
            # d along the mean heading p + h, then the heading turns by 2 h.
            h = 0.5 * w * dt
            sh, ch = sin(h), cos(h)
            d = v * dt * (sh / h if abs(h) > 1e-4 else 1.0 - h * h / 6.0)
            cm, sm = c * ch - s * sh, s * ch + c * sh
            x += d * cm
            y += d * sm
            c, s = cm * ch - sm * sh, sm * ch + cm * sh
            p += 2.0 * h
        out[:] = rows
        goals = np.empty((n, self._goal_dim))
        goals[:, :2] = out[:, :2]
        poses = out[:, 2:]
        if self._goal_dim == 3:
            if self.slope_fn is None:
                goals[:, 2] = 0.0
            else:
                goals[:, 2] = _slope_deg(
                    self.slope_fn, poses[:, 0], poses[:, 1], poses[:, 2]
                )
        return goals, poses, ref_cols


# --- simulation


@dataclass(frozen=True)
class UnicycleRollout:
    """A simulated ideal unicycle run.

    Attributes:
        t: ``(N + 1,)`` times.
        poses: ``(N + 1, 3)`` poses ``(x, y, psi)``.
        controls: ``(N, 2)`` commanded ``(v, w)``, each held over one step.
        refs: ``(N + 1, 5)`` reference samples at ``t``.
    """

    t: np.ndarray
    poses: np.ndarray
    controls: np.ndarray
    refs: np.ndarray

    @property
    def position_error(self) -> np.ndarray:
        """``(N + 1,)`` distance (m) from the reference position."""
        d = self.poses[:, :2] - self.refs[:, :2]
        return np.hypot(d[:, 0], d[:, 1])

    @property
    def heading_error(self) -> np.ndarray:
        """``(N + 1,)`` wrapped heading error ``psi_r - psi`` (rad)."""
        return wrap_angle(self.refs[:, 2] - self.poses[:, 2])


def simulate_unicycle(
    controller: Kanayama | Planner,
    reference: Reference | None,
    pose0: Any,
    duration: float,
    dt: float,
) -> UnicycleRollout:
    """Run an ideal unicycle that follows its commands exactly (tests and plots).

    Each step the command is held for ``dt`` and the pose moves along the exact arc.
    With a :class:`Kanayama` the command is its control law on ``reference``; with
    a planner it is the first goal row ``[v, w]`` (the Kanayama command at the
    current pose, for a :class:`GoalPlanner`).

    Args:
        controller: a :class:`Kanayama` or a planner with ``goals``.
        reference: the reference to track and record; may be ``None`` for a
            :class:`GoalPlanner` (its own reference is used).
        pose0: initial ``(x, y, psi)``.
        duration: simulated time (s); ``round(duration / dt)`` steps.
        dt: step (s).

    Returns:
        A :class:`UnicycleRollout`.
    """
    if reference is None:
        reference = getattr(controller, "reference", None)
        if reference is None:
            raise ValueError("simulate_unicycle needs a reference for this controller.")
    pose = _check_pose(pose0)
    dt = positive("dt", dt)
    duration = positive("duration", duration)
    n = int(round(duration / dt))
    t = np.arange(n + 1) * dt
    refs = np.stack(reference.at(t), axis=-1)
    poses = np.empty((n + 1, 3))
    controls = np.empty((n, 2))
    poses[0] = pose
    for i in range(n):
        if isinstance(controller, Kanayama):
            v, w = controller.control(poses[i], refs[i])
        else:
            v, w = controller.goals(float(t[i]), poses[i], H=1, dt=dt)[0, :2]
        controls[i] = float(v), float(w)
        poses[i + 1] = unicycle_step(poses[i], float(v), float(w), dt)
    return UnicycleRollout(t=t, poses=poses, controls=controls, refs=refs)
