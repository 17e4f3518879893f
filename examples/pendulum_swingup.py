"""Swing a pendulum up with gcmpc's MPPI: bring your own model and cost.

Run it with ``python examples/pendulum_swingup.py``; it takes a few seconds and
prints the final angle. The pendulum hangs down at angle 0 and is upright at
angle pi; its motor is too weak to lift it directly, so MPPI must pump energy in.

Three things are needed to control any MuJoCo model:

1. an ``MjModel`` (here an inline MJCF string),
2. a running cost ``cost(batch) -> (K, H)`` evaluated on all rollouts at once,
   reading named sensors from ``batch.sensordata`` (and optionally
   ``batch.states``, ``batch.controls``, ``batch.noise``, ``batch.goals``),
3. an ``MPPIConfig`` (samples, horizon, control period, noise, temperature...).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from gcmpc.mppi import MPPI, MPPIConfig, RolloutBatch, sensor_slice

PENDULUM_XML = """
<mujoco model="pendulum">
  <option timestep="0.01"/>
  <worldbody>
    <body name="pole">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.05"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.03" mass="0.5"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="hinge" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
  <sensor>
    <jointpos name="angle" joint="hinge"/>
    <jointvel name="angvel" joint="hinge"/>
  </sensor>
</mujoco>
"""


def make_costs(model: mujoco.MjModel):
    """Running and terminal cost on the named sensors, vectorised over (K, H)."""
    angle = sensor_slice(model, "angle")
    angvel = sensor_slice(model, "angvel")

    def running_cost(batch: RolloutBatch) -> np.ndarray:
        th = batch.sensordata[:, :-1, angle.start]  # (K, H): sensors of x_0..x_{H-1}
        dth = batch.sensordata[:, :-1, angvel.start]
        u = batch.controls[..., 0]  # (K, H)
        return (1.0 + np.cos(th)) + 0.01 * dth**2 + 0.01 * u**2

    def terminal_cost(batch: RolloutBatch) -> np.ndarray:
        th = batch.sensordata[:, -1, angle.start]  # (K,): sensors of x_H
        dth = batch.sensordata[:, -1, angvel.start]
        return 10.0 * (1.0 + np.cos(th)) + 0.1 * dth**2

    return running_cost, terminal_cost


def main(seconds: float = 6.0, seed: int = 0) -> float:
    model = mujoco.MjModel.from_xml_string(PENDULUM_XML)
    data = mujoco.MjData(model)
    running_cost, terminal_cost = make_costs(model)
    config = MPPIConfig(
        num_samples=32,
        horizon=40,  # 40 knots x 0.02 s = 0.8 s lookahead
        control_period=0.02,  # each knot held for 2 physics steps of 0.01 s
        noise_sigma=(0.5,),  # covariance of the torque noise
        temperature=1.0,
        gamma=1.0,
        seed=seed,
    )
    nstate = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state = np.empty(nstate)
    hold = round(config.control_period / model.opt.timestep)
    with MPPI(model, running_cost, config=config, terminal_cost=terminal_cost) as mppi:
        for _ in range(round(seconds / config.control_period)):
            mujoco.mj_getState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
            u, info = mppi.step(state)
            data.ctrl[:] = u
            mujoco.mj_step(model, data, nstep=hold)
    angle = math.remainder(float(data.qpos[0]), 2 * math.pi)
    print(
        f"final angle {angle:+.3f} rad (upright is +-pi = {math.pi:.3f}), "
        f"angular velocity {data.qvel[0]:+.3f} rad/s, last cost {info.cost:.3f}, "
        f"ESS {info.ess:.1f}, {1e3 * info.compute_time:.2f} ms per cycle"
    )
    return angle


if __name__ == "__main__":
    main()
