"""Gymnasium interface: Box (N, d) observations, Box (N, dim) actions, scalar team reward.

The graph and the scene (absolute positions and velocities, goals, obstacles, radii:
`DiskWorld.scene_state`) travel in `info`, with the step's contacts, since a gymnasium
observation is one array. Ids are registered as `gpg_mujoco/disks-<task>-v0`.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from gpg_mujoco.envs.common import env_config
from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.world import DiskWorld
from gpg_mujoco.tasks import domain_tasks


class DisksGymEnv(gym.Env):
    """One episode of a disk-robot task as a gymnasium environment."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, task: str | None = None, config: WorldConfig | None = None,
                 render_mode: str | None = None, goals: np.ndarray | None = None,
                 starts: np.ndarray | None = None, obstacles: np.ndarray | None = None,
                 **overrides: Any) -> None:
        config = env_config(task, config, overrides, obstacles)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = config
        self.task = task or ""
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / config.control_timestep)}
        self.world = DiskWorld(config, 1, goals=goals, starts=starts, obstacles=obstacles)
        n = config.n_robots
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (n, self.world.layout.size),
                                                np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (n, config.dim), np.float32)
        self._renderer = None

    def _info(self, step_info: dict[str, np.ndarray] | None) -> dict[str, Any]:
        obs = self.world.observation
        info: dict[str, Any] = {"graph": obs["graph"][0].copy(), **self.world.scene_state(0)}
        if step_info is not None:
            info.update({k: (v[0].item() if np.ndim(v[0]) == 0 else v[0].copy())
                         for k, v in step_info.items()})
        return info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self.world.seed_episodes(seed)
        obs = self.world.reset()
        return obs["features"][0].copy(), self._info(None)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        result = self.world.step(np.asarray(action)[None])
        terminated = bool(result.info["physics_unstable"][0])
        truncated = bool(result.done[0]) and not terminated
        return (result.observation["features"][0].copy(), float(result.reward[0]), terminated,
                truncated, self._info(result.info))

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        from gpg_mujoco.render import DiskRenderer

        if self._renderer is None:
            self._renderer = DiskRenderer(self.world)
        return self._renderer.render(episode=0)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def register_all() -> list[str]:
    """Register every disks task as `gpg_mujoco/disks-<task>-v0`; returns the ids.

    `gym.make(id)` gives one episode; `gym.make_vec(id, num_envs=B,
    vectorization_mode="vector_entry_point")` gives B episodes in one batched world
    (`envs.vector_env.DisksVectorEnv`)."""
    from gpg_mujoco.envs.vector_env import DisksVectorEnv

    ids = []
    for task in domain_tasks("disks"):
        env_id = f"gpg_mujoco/disks-{task}-v0"
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=DisksGymEnv, kwargs={"task": task},
                         vector_entry_point=DisksVectorEnv, disable_env_checker=True)
        ids.append(env_id)
    return ids
