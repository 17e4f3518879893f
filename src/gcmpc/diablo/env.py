"""A Gymnasium environment for the Diablo goal-conditioned locomotion task.

``gymnasium.make("gcmpc.diablo.env:gcmpc/Diablo-v0", task="flat")`` in a fresh
interpreter (Gymnasium imports the module before the id; since Gymnasium 1.0 it
loads no plugins by itself), or ``gymnasium.make("gcmpc/Diablo-v0")`` after
``import gcmpc.diablo.env``.

- observation: the 20-number o of :mod:`gcmpc.diablo.cost` joined with the goal g
  (``[v, w]`` flat, ``[v, w, alpha_deg]`` slope), float64;
- action: the surrogate command in the MPC's order (wheel speed L, R in rad/s, then
  r, theta per side), within the surrogate's control range;
- reward: minus the running cost's state part (paper Eq. mpc_cost without the MPPI
  control term, which has no meaning outside MPPI);
- ``terminated`` on tip-over, ``truncated`` at the time limit (10 s, the paper's
  episode length).

The goal is drawn per episode uniformly from the paper's ranges (Table Goal
Variables) unless ``reset(options={"goal": [...]})`` fixes it; on the slope task the
terrain is an inclined plane of angle alpha (bumpy if ``domain_randomization``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from gcmpc.diablo.cost import CostConfig
from gcmpc.diablo.task import DiabloTask


class DiabloEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        task: str = "flat",
        *,
        time_limit_s: float = 10.0,
        control_period: float = 0.01,
        plant_dt: float = 0.001,
        domain_randomization: bool = False,
        cost: CostConfig | None = None,
        render_mode: str | None = None,
    ) -> None:
        from gcmpc.diablo.model import load_surrogate
        from gcmpc.diablo.plant import DiabloPlant

        if render_mode not in (None, "rgb_array"):
            raise ValueError("render_mode must be None or 'rgb_array'")
        self.task = task
        self.time_limit_s = float(time_limit_s)
        self.control_period = float(control_period)
        self.plant_dt = float(plant_dt)
        self.domain_randomization = bool(domain_randomization)
        self.cost = cost or CostConfig()
        self.render_mode = render_mode
        self._substeps = int(round(control_period / plant_dt))
        self._Plant = DiabloPlant
        self.plant = DiabloPlant(None, plant_dt=plant_dt) if task == "flat" else None
        self._task = DiabloTask(kind=task, cost=self.cost)
        gdim = self._task.goal_space.dim
        lo = np.full(self._task.obs_dim + gdim, -np.inf)
        hi = np.full(self._task.obs_dim + gdim, np.inf)
        self.observation_space = gym.spaces.Box(lo, hi, dtype=np.float64)
        sm = load_surrogate(None)
        self.action_space = gym.spaces.Box(
            sm.actuator_ctrlrange[:, 0].copy(),
            sm.actuator_ctrlrange[:, 1].copy(),
            dtype=np.float64,
        )
        self.goal = np.zeros(gdim)
        self._renderer = None
        self._steps = 0

    # -- gymnasium API -------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        space = self._task.goal_space
        lo, hi = np.array(space.low), np.array(space.high)
        if "goal" in options:
            goal = np.asarray(options["goal"], dtype=float)
            if goal.shape != lo.shape:
                raise ValueError(f"goal must have {lo.size} numbers, got {goal}")
        else:
            goal = self.np_random.uniform(lo, hi)
        self.goal = goal
        if self.task == "slope":
            from gcmpc.diablo.terrain import Bumpy, Slope

            terrain = Slope(alpha_deg=float(goal[2]))
            if self.domain_randomization:
                terrain = Bumpy(terrain, seed=int(self.np_random.integers(2**31)))
            self.plant = self._Plant(terrain, plant_dt=self.plant_dt)
        self.plant.reset((0.0, 0.0, 0.0))
        self._steps = 0
        return self._obs(), {"goal": goal.copy()}

    def step(self, action):
        a = np.asarray(action, dtype=float)
        if a.shape != self.action_space.shape or not np.all(np.isfinite(a)):
            raise ValueError(
                f"action must be {self.action_space.shape[0]} finite numbers, got {a}"
            )
        a = np.clip(a, self.action_space.low, self.action_space.high)
        self.plant.set_command(a)
        self.plant.step(self._substeps)
        self._steps += 1
        sd = self.plant.sensors()
        reward = -float(self._task.stage_cost(sd, self.goal))
        terminated = bool(self._task.fallen(sd))
        truncated = self._steps * self.control_period >= self.time_limit_s - 1e-9
        return self._obs(sd), reward, terminated, truncated, {}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        import mujoco

        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.plant.model, 240, 320)
        self._renderer.update_scene(self.plant.data)
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -----------------------------------------------------------------------------
    def _obs(self, sd=None) -> np.ndarray:
        if sd is None:
            sd = self.plant.sensors()
        o = self._task.observation(sd)
        return np.concatenate([o, self.goal]).astype(np.float64)


def register_envs() -> None:
    """Register ``gcmpc/Diablo-v0`` with gymnasium (idempotent)."""
    if "gcmpc/Diablo-v0" not in gym.registry:
        gym.register(
            id="gcmpc/Diablo-v0",
            entry_point="gcmpc.diablo.env:DiabloEnv",
            max_episode_steps=None,
        )


register_envs()
