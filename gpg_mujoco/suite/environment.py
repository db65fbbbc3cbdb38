"""dm_env interface: one episode of a task, i.e. the batched world with B = 1.

Observations are a dict of per-robot arrays (leading dim N) plus the communication graph and
the flat feature matrix the policies take. The team reward is the paper's eq. (2) unless the
task asks for the shaped training reward. A physics blow-up terminates the episode (discount 0)
and sets `last_info["physics_unstable"]`; reaching the time limit truncates it (discount 1).
"""

from __future__ import annotations

from typing import Any

import dm_env
import numpy as np
from dm_env import specs

from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.world import DiskWorld


class DisksEnvironment(dm_env.Environment):
    """A dm_env over one episode of N disk robots."""

    def __init__(self, config: WorldConfig, seed: int | None = None,
                 goals: np.ndarray | None = None, starts: np.ndarray | None = None,
                 task_name: str = "", obstacles: np.ndarray | None = None) -> None:
        self.config = config
        self.task_name = task_name
        self.world = DiskWorld(config, batch_size=1, seed=seed, goals=goals, starts=starts,
                               obstacles=obstacles)
        self.last_info: dict[str, Any] = {}
        self._needs_reset = True

    @property
    def physics(self) -> DiskWorld:
        """The underlying world (model, per-episode state, goals), e.g. for rendering."""
        return self.world

    def scene_state(self) -> dict[str, Any]:
        """Absolute positions, velocities, goals, obstacles and radii of the episode (what
        the gymnasium and PettingZoo adapters put in `info`)."""
        return self.world.scene_state(0)

    def _obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {k: v[0].copy() for k, v in obs.items()}

    def reset(self) -> dm_env.TimeStep:
        self._needs_reset = False
        self.last_info = {}
        return dm_env.restart(self._obs(self.world.reset()))

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        if self._needs_reset:
            return self.reset()
        result = self.world.step(np.asarray(action)[None])
        self.last_info = {k: v[0] for k, v in result.info.items()}
        obs = self._obs(result.observation)
        reward = float(result.reward[0])
        if result.info["physics_unstable"][0]:
            self._needs_reset = True
            return dm_env.termination(reward, obs)
        if result.done[0]:
            self._needs_reset = True
            return dm_env.truncation(reward, obs)
        return dm_env.transition(reward, obs)

    def observation_spec(self) -> dict[str, specs.Array]:
        """The observation's blocks (`ObservationLayout.shapes`), the graph and the flat
        features, for one episode of N robots."""
        n = self.config.n_robots
        spec: dict[str, specs.Array] = {
            name: specs.Array((n, *shape), np.float64, name)
            for name, shape in self.world.layout.shapes.items()}
        spec["graph"] = specs.BoundedArray((n, self.config.degree + 1), np.int64, 0, n - 1,
                                           "graph")
        spec["features"] = specs.Array((n, self.world.layout.size), np.float32, "features")
        return spec

    def action_spec(self) -> specs.BoundedArray:
        n = self.config.n_robots
        return specs.BoundedArray((n, self.config.dim), np.float64, -1.0, 1.0, "action")

    def reward_spec(self) -> specs.Array:
        return specs.Array((), np.float64, "reward")
