"""Leg kinematics of the Diablo: closed-chain plant <-> prismatic surrogate.

Conventions (see ``docs/robot.md``). Every leg joint turns about the base's +y axis.
A link at absolute angle ``q`` (relative to the base) points along
``u(q) = (-sin q, -cos q)`` in the base's sagittal (x, z) plane: ``q = 0`` is
straight down, ``q > 0`` swings the link towards -x. The plant's motor0 (crank) and
motor1 (thigh) angles are absolute angles of that kind, with zero = link straight
down. The parallelogram keeps the shank parallel to the crank, so the axle sits at

    p = L * u(q1) + L * u(q0) = 2 L cos((q1 - q0) / 2) * u((q0 + q1) / 2),  L = 0.14

from the hip, which gives the surrogate's leg coordinates

    r = 2 L cos((q1 - q0) / 2)      (hip-to-axle length)
    theta = (q0 + q1) / 2           (leg angle, same sign and zero as the joints).

The working branch has the knee bent with ``q1 - q0 = d`` in ``(0, pi)``; the
nominal stance ``r = 0.2, theta = 0`` is ``q0 = -0.7754, q1 = +0.7754``.

All functions are vectorised over numpy arrays (broadcasting like numpy ufuncs).
"""

from __future__ import annotations

import weakref

import mujoco
import numpy as np

#: thigh length and axle distance along the shank from the knee (m)
L = 0.14
#: crank length = distance from the knee to the coupler joint on the shank (m)
L_CRANK = 0.09
#: the leg's geometric reach (straight leg, singular)
R_REACH = 2.0 * L
#: commanded hip-to-axle range (m): r_max keeps off the straight-leg singularity,
#: r_min keeps the wheel clear of the hip
R_MIN = 0.12
R_MAX = 0.27
#: commanded leg angle range (rad): with r in [R_MIN, R_MAX] every theta in this
#: range keeps both motors inside their joint ranges
THETA_MAX = 0.44
#: nominal stance command (r [m], theta [rad]) used by the ``stand`` keyframes
NOMINAL_R = 0.2
NOMINAL_THETA = 0.0
NOMINAL_STANCE = (NOMINAL_R, NOMINAL_THETA)
WHEEL_RADIUS = 0.0935

#: motor joint ranges of the plant (rad), published values
MOTOR0_RANGE = (-3.53, 1.96)
MOTOR1_RANGE = (-1.39, 1.57)

SIDES = ("left", "right")


def _finite(name: str, *arrays: np.ndarray) -> None:
    for a in arrays:
        # the method, not np.all: a third of the cost on the few numbers here
        if not np.isfinite(a).all():
            raise ValueError(
                f"{name}: input contains NaN or inf; pass finite joint values"
            )


def _fk(q0: np.ndarray, q1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return R_REACH * np.cos(0.5 * (q1 - q0)), 0.5 * (q0 + q1)


def _dfk(
    q0: np.ndarray, q1: np.ndarray, dq0: np.ndarray, dq1: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    return -L * np.sin(0.5 * (q1 - q0)) * (dq1 - dq0), 0.5 * (dq0 + dq1)


def fk(q0: np.ndarray, q1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics of one or many legs.

    Args:
        q0: crank (motor0) angles (rad), any shape.
        q1: thigh (motor1) angles (rad), broadcastable with ``q0``.

    Returns:
        ``(r, theta)``: hip-to-axle length (m) and leg angle (rad), broadcast shape.
    """
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    _finite("fk", q0, q1)
    return _fk(q0, q1)


def dfk(
    q0: np.ndarray, q1: np.ndarray, dq0: np.ndarray, dq1: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Differential forward kinematics: joint rates -> ``(dr, dtheta)``.

    Args:
        q0, q1: crank and thigh angles (rad).
        dq0, dq1: their rates (rad/s); all four broadcast together.

    Returns:
        ``(dr, dtheta)`` in m/s and rad/s.
    """
    q0, q1, dq0, dq1 = (np.asarray(a, dtype=float) for a in (q0, q1, dq0, dq1))
    _finite("dfk", q0, q1, dq0, dq1)
    return _dfk(q0, q1, dq0, dq1)


def clamp_leg(r: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clamp leg commands into the reachable box ``[R_MIN, R_MAX] x [-THETA_MAX,
    THETA_MAX]``."""
    return np.clip(r, R_MIN, R_MAX), np.clip(theta, -THETA_MAX, THETA_MAX)


def ik(r: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse kinematics on the knee-bent branch (``q1 - q0`` in ``(0, pi)``).

    Out-of-range commands are clamped, not rejected: ``r`` into ``[R_MIN, R_MAX]``
    and ``theta`` into ``[-THETA_MAX, THETA_MAX]`` (MPPI samples can leave the box;
    the plant then gets the nearest reachable command). Inside the box the result is
    exact and both motors stay inside their joint ranges.

    Args:
        r: hip-to-axle lengths (m), any shape.
        theta: leg angles (rad), broadcastable with ``r``.

    Returns:
        ``(q0, q1)``: crank (motor0) and thigh (motor1) angles (rad).

    Raises:
        ValueError: if ``r`` or ``theta`` contains NaN or inf.
    """
    r = np.asarray(r, dtype=float)
    theta = np.asarray(theta, dtype=float)
    _finite("ik", r, theta)
    r, theta = clamp_leg(r, theta)
    half = np.arccos(r / R_REACH)
    return theta - half, theta + half


def _wheel_offset(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Surrogate wheel angle minus plant wheel angle for the same absolute wheel
    rotation relative to the base.

    The plant's wheel joint hangs on the shank (absolute angle q0), the surrogate's on
    the slide link (absolute angle theta), so ``phi_s + theta = phi_p + q0``.
    """
    return 0.5 * (q0 - q1)


class _Layout:
    """Addresses of the named joints of a plant or surrogate model."""

    def __init__(self, model: mujoco.MjModel, names: tuple[str, ...]) -> None:
        self.qpos = {}
        self.dof = {}
        for n in names:
            try:
                j = model.joint(n)
            except KeyError as exc:
                raise ValueError(
                    f"model has no joint '{n}'; use gcmpc.diablo.model loaders"
                ) from exc
            self.qpos[n] = int(j.qposadr[0])
            self.dof[n] = int(j.dofadr[0])
        root = model.joint(0)
        if root.type[0] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError("the first joint of the model must be the base free joint")
        self.root_qpos = int(root.qposadr[0])
        self.root_dof = int(root.dofadr[0])

    def qpos_of(self, joint: str) -> np.ndarray:
        """The qpos addresses of ``joint`` on each side (:data:`SIDES`), (2,)."""
        return np.array([self.qpos[f"{s}_{joint}"] for s in SIDES])

    def dof_of(self, joint: str) -> np.ndarray:
        """The dof addresses of ``joint`` on each side (:data:`SIDES`), (2,)."""
        return np.array([self.dof[f"{s}_{joint}"] for s in SIDES])


_PLANT_JOINTS = tuple(
    f"{s}_{j}" for s in SIDES for j in ("motor0", "motor1", "coupler", "knee", "wheel")
)
_SURR_JOINTS = tuple(f"{s}_{j}" for s in SIDES for j in ("hip", "leg", "wheel"))
_FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS


class _Conversion:
    """What :func:`plant_to_surrogate` needs of one plant and surrogate pair, made
    once: both sides' joint addresses as index arrays, the surrogate's scratch
    data and state size."""

    def __init__(self, plant: mujoco.MjModel, surrogate: mujoco.MjModel) -> None:
        play = _Layout(plant, _PLANT_JOINTS)
        slay = _Layout(surrogate, _SURR_JOINTS)
        self.root_p = slice(play.root_qpos, play.root_qpos + 7)
        self.root_s = slice(slay.root_qpos, slay.root_qpos + 7)
        self.twist_p = slice(play.root_dof, play.root_dof + 6)
        self.twist_s = slice(slay.root_dof, slay.root_dof + 6)
        # plant qpos of motor0, motor1 (both sides) and qvel of the same, then the
        # wheels': gathered in one index each
        self.q_motors = np.concatenate([play.qpos_of("motor0"), play.qpos_of("motor1")])
        self.v_motors = np.concatenate([play.dof_of("motor0"), play.dof_of("motor1")])
        self.q_wheel_p, self.v_wheel_p = play.qpos_of("wheel"), play.dof_of("wheel")
        self.q_leg, self.q_hip = slay.qpos_of("leg"), slay.qpos_of("hip")
        self.v_leg, self.v_hip = slay.dof_of("leg"), slay.dof_of("hip")
        self.q_wheel_s, self.v_wheel_s = slay.qpos_of("wheel"), slay.dof_of("wheel")
        self.data = mujoco.MjData(surrogate)
        self.nstate = mujoco.mj_stateSize(surrogate, _FULLPHYSICS)


# per plant model, per surrogate model: the conversion between them
_cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _conversion(plant: mujoco.MjModel, surrogate: mujoco.MjModel) -> _Conversion:
    per_plant = _cache.get(plant)
    if per_plant is None:
        per_plant = _cache[plant] = weakref.WeakKeyDictionary()
    conv = per_plant.get(surrogate)
    if conv is None:
        conv = per_plant[surrogate] = _Conversion(plant, surrogate)
    return conv


def plant_to_surrogate(
    plant_model: mujoco.MjModel,
    plant_data: mujoco.MjData,
    surrogate_model: mujoco.MjModel,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """The plant's state as the surrogate's full physics state.

    Base pose and twist (free joint qpos/qvel) are copied; per leg ``r, theta`` and
    their rates come from FK/dFK of the motor joints; the wheel angle and speed are
    converted so that the wheel's rotation *relative to the base* (and its rate)
    agrees: ``phi_s = phi_p + (q0 - q1) / 2``, ``dphi_s = dphi_p + (dq0 - dq1) / 2``.
    The time is copied too. Both legs are converted at once (a control cycle's
    first step: a few dozen NumPy calls on two numbers each).

    Args:
        plant_model, plant_data: the closed-chain plant and its current state.
        surrogate_model: the prismatic-leg model whose state is wanted.
        out: optional ``(mj_stateSize(surrogate_model, mjSTATE_FULLPHYSICS),)``
            array to write into.

    Returns:
        The surrogate's state: ``out``, or a new array.

    Raises:
        ValueError: if the plant's motor joints are not finite.
    """
    c = _conversion(plant_model, surrogate_model)
    qp, vp = plant_data.qpos, plant_data.qvel
    q = qp[c.q_motors]  # (4,): motor0 left, right, motor1 left, right
    dq = vp[c.v_motors]
    _finite("plant_to_surrogate", q, dq)
    q0, q1, dq0, dq1 = q[:2], q[2:], dq[:2], dq[2:]
    sd = c.data
    qs, vs = sd.qpos, sd.qvel
    qs[c.root_s] = qp[c.root_p]
    vs[c.twist_s] = vp[c.twist_p]
    qs[c.q_leg], qs[c.q_hip] = _fk(q0, q1)
    vs[c.v_leg], vs[c.v_hip] = _dfk(q0, q1, dq0, dq1)
    qs[c.q_wheel_s] = qp[c.q_wheel_p] + _wheel_offset(q0, q1)
    vs[c.v_wheel_s] = vp[c.v_wheel_p] + 0.5 * (dq0 - dq1)
    sd.time = plant_data.time
    state = np.empty(c.nstate) if out is None else out
    mujoco.mj_getState(surrogate_model, sd, state, _FULLPHYSICS)
    return state


def surrogate_to_plant_ctrl(u: np.ndarray) -> np.ndarray:
    """Surrogate controls -> plant controls.

    Args:
        u: ``(..., 6)`` in the surrogate's actuator order ``[left_wheel_vel,
            right_wheel_vel, left_r, left_theta, right_r, right_theta]``.

    Returns:
        ``(..., 6)`` in the plant's order ``[left_wheel_vel, right_wheel_vel,
        left_motor0, left_motor1, right_motor0, right_motor1]``: wheel speeds pass
        through, leg commands go through :func:`ik` (clamped into reach).

    Raises:
        ValueError: wrong last dimension or non-finite values.
    """
    u = np.asarray(u, dtype=float)
    if u.shape[-1:] != (6,):
        raise ValueError(f"surrogate control must have 6 entries, got shape {u.shape}")
    out = np.empty_like(u)
    out[..., 0:2] = u[..., 0:2]
    _finite("surrogate_to_plant_ctrl", u[..., 0:2])
    out[..., 2], out[..., 3] = ik(u[..., 2], u[..., 3])
    out[..., 4], out[..., 5] = ik(u[..., 4], u[..., 5])
    return out


def surrogate_ctrl_from_plant(u_plant: np.ndarray) -> np.ndarray:
    """Plant controls -> surrogate controls (wheel speeds pass through, FK of the
    motor commands); the inverse of :func:`surrogate_to_plant_ctrl` inside reach.

    Args:
        u_plant: ``(..., 6)`` in the plant's actuator order.

    Returns:
        ``(..., 6)`` in the surrogate's actuator order.
    """
    u = np.asarray(u_plant, dtype=float)
    if u.shape[-1:] != (6,):
        raise ValueError(f"plant control must have 6 entries, got shape {u.shape}")
    _finite("surrogate_ctrl_from_plant", u)
    out = np.empty_like(u)
    out[..., 0:2] = u[..., 0:2]
    out[..., 2], out[..., 3] = fk(u[..., 2], u[..., 3])
    out[..., 4], out[..., 5] = fk(u[..., 4], u[..., 5])
    return out


def nominal_surrogate_ctrl() -> np.ndarray:
    """The nominal stance command in surrogate order: wheels still, both legs at
    ``NOMINAL_STANCE`` (without the gravity-sag offset the keyframe ctrl carries)."""
    return np.array([0.0, 0.0, NOMINAL_R, NOMINAL_THETA, NOMINAL_R, NOMINAL_THETA])
