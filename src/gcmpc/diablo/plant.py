"""The Diablo plant: the closed-chain robot in MuJoCo, seen through the surrogate.

Each control cycle the loop (:func:`gcmpc.loop.run_episode`) reads the plant's state
converted to the surrogate's (FK, dFK), and the surrogate command it gets back goes
through IK to the plant's joint commands; the plant runs its own, finer timestep.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from gcmpc.diablo import kinematics
from gcmpc.diablo.cost import SensorLayout
from gcmpc.diablo.model import load_plant, load_surrogate
from gcmpc.loop import MujocoPlant
from gcmpc.mppi import state_layout


class DiabloPlant(MujocoPlant):
    """The plant model and data, with the surrogate view of its state.

    Args:
        terrain: a :class:`gcmpc.diablo.terrain.Terrain` (None: flat ground).
        plant_dt: the plant's timestep (s).
    """

    def __init__(self, terrain=None, *, plant_dt: float = 0.001) -> None:
        self.terrain = terrain
        self.model = load_plant(terrain, timestep=plant_dt)
        self.data = mujoco.MjData(self.model)
        # the surrogate (nominal terrain, same dt as the plant) only evaluates
        # sensors of the converted state
        self.view_model = load_surrogate(terrain, timestep=plant_dt)
        self.view_data = mujoco.MjData(self.view_model)
        self.layout = SensorLayout.from_model(self.view_model)
        self._body = self.model.body("base").id
        self._state = np.empty(
            mujoco.mj_stateSize(self.view_model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        )
        self._qpos = state_layout(self.view_model)["qpos"]
        self.reset()

    def reset(self, pose: tuple[float, float, float] | None = None) -> None:
        """Stand the robot at ``pose`` = (x, y, yaw) on the ground, at rest (None:
        the origin, facing +x)."""
        m, d = self.model, self.data
        if pose is None:
            pose = (0.0, 0.0, 0.0)
        key = m.key("stand").id
        mujoco.mj_resetDataKeyframe(m, d, key)
        x, y, yaw = pose
        z0 = float(d.qpos[2])
        ground = 0.0
        if self.terrain is not None:
            ground = float(np.max(self._ground_under(x, y, yaw, plant=True)))
        d.qpos[0:3] = (x, y, z0 + ground + 0.002)
        d.qpos[3:7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        mujoco.mj_forward(m, d)

    def _ground_under(self, x, y, yaw, *, plant: bool) -> np.ndarray:
        # height under both wheels, the highest decides the spawn height
        dy = 0.246
        xs = np.array([x - dy * math.sin(yaw), x + dy * math.sin(yaw), x])
        ys = np.array([y + dy * math.cos(yaw), y - dy * math.cos(yaw), y])
        h = self.terrain.height(xs, ys)
        if plant and hasattr(self.terrain, "plant_height"):
            h = self.terrain.plant_height(xs, ys)
        return np.asarray(h)

    def mpc_state(self) -> np.ndarray:
        """The plant's state as the surrogate's full physics state (a view buffer)."""
        return kinematics.plant_to_surrogate(
            self.model, self.data, self.view_model, out=self._state
        )

    def sensors(self, state: np.ndarray | None = None) -> np.ndarray:
        """Surrogate sensors of the converted plant state (nsensordata,).

        Args:
            state: the converted state if the caller has it (saves a conversion).
        """
        mujoco.mj_setState(
            self.view_model,
            self.view_data,
            self.mpc_state() if state is None else state,
            mujoco.mjtState.mjSTATE_FULLPHYSICS,
        )
        mujoco.mj_forward(self.view_model, self.view_data)
        return self.view_data.sensordata

    def pose(self, state: np.ndarray | None = None) -> tuple[float, float, float]:
        """The base's (x, y, yaw): the plant's now or, given a surrogate state (one
        the MPC predicts), that state's (the base's coordinates are the same in
        both models)."""
        q = self.data.qpos if state is None else state[self._qpos]
        w, x, y, z = q[3:7]
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return float(q[0]), float(q[1]), yaw

    def spin(self, yaw_rate: float) -> None:
        """Add ``yaw_rate`` (rad/s, about the world's z) to the robot's spin, as an
        impulse would: the base turns faster about the vertical and each wheel's
        speed changes by what rolling along its new path needs, so that the wheels
        neither slip nor skid at the kick (a spin on the spot on top of the
        motion). Training's spin kicks (:class:`gcmpc.diablo.task.SpinKicks`)."""
        m, d = self.model, self.data
        rot = d.xmat[self._body].reshape(3, 3)
        # the free joint's angular velocity is in the base's frame
        d.qvel[3:6] += yaw_rate * rot[2, :]
        fwd = rot[:2, 0] / np.linalg.norm(rot[:2, 0])  # the heading, horizontal
        base = d.xpos[self._body, :2]
        for side in ("left", "right"):
            wheel = m.body(f"{side}_wheel").id
            off = d.xpos[wheel, :2] - base
            # the wheel centre's extra velocity w z x off, along the heading
            v_fwd = yaw_rate * float(-off[1] * fwd[0] + off[0] * fwd[1])
            d.qvel[m.jnt_dofadr[m.joint(f"{side}_wheel").id]] += (
                v_fwd / kinematics.WHEEL_RADIUS
            )
        mujoco.mj_forward(m, d)

    def set_command(self, u_surrogate: np.ndarray) -> None:
        self.data.ctrl[:] = kinematics.surrogate_to_plant_ctrl(u_surrogate)
