"""Gymnasium vector environment over the batched world: B episodes stepped by one DiskWorld.

A user's own PPO then runs at the world's speed instead of stepping B Python environments:
one `mujoco.rollout` call steps every episode, and episodes never share physics, so sub-env e
behaves exactly as the single-episode `DisksGymEnv` would on the same episode.

Semantics are gymnasium 1.x's default, `AutoresetMode.NEXT_STEP`: the step that ends an
episode returns its last observation with terminated/truncated set; the next `step` ignores
that sub-env's action, resets it and returns its first observation with reward 0. After
`reset(seed=s)` the episodes are numbered as everywhere in the suite: the B first episodes
are (s, 0) ... (s, B - 1), and each autoreset takes the next number, in sub-env order.

Per-robot data travel in `info` as (B, ...) arrays, each with its gymnasium `_key` mask:
"graph" and the scene (`DiskWorld.scene_state`, batched: positions, velocities, goals,
obstacles, radii) and the world's step info.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from gpg_mujoco.envs.common import check_num_envs, env_config
from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.world import DiskWorld


class DisksVectorEnv(gym.vector.VectorEnv):
    """`num_envs` episodes of one disk-robot task; observations (B, N, F), actions (B, N, d)."""

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, task: str | None = None, num_envs: int = 1,
                 config: WorldConfig | None = None, render_mode: str | None = None,
                 threads: int = 1, **overrides: Any) -> None:
        num_envs = check_num_envs(num_envs)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        config = env_config(task, config, overrides)
        self.config = config
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.world = DiskWorld(config, self.num_envs, threads=threads)
        n, d = config.n_robots, config.dim
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf,
                                                       (n, self.world.layout.size), np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (n, d), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / config.control_timestep)}
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)
        self._renderer = None

    def _info(self, step_info: dict[str, np.ndarray] | None) -> dict[str, Any]:
        w, ones = self.world, np.ones(self.num_envs, dtype=bool)
        cfg, b = self.config, self.num_envs
        info: dict[str, Any] = {"graph": w.observation["graph"].copy(), "positions": w.positions,
                                "velocities": w.velocities, "goals": w.goals.copy(),
                                "obstacles": w.obstacles.copy(),
                                "robot_radius": np.full(b, cfg.robot_radius),
                                "goal_radius": np.full(b, cfg.goal_radius),
                                "obstacle_radius": np.full(b, cfg.obstacle_radius)}
        info.update(step_info or {})
        for key in list(info):
            info[f"_{key}"] = ones
        return info

    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every sub-env; `seed` (an int, not a list per sub-env) renumbers episodes."""
        super().reset(seed=None)
        if seed is not None:
            if isinstance(seed, list | tuple):
                raise ValueError("seed must be one integer for the whole batch (episode k of "
                                 "seed s is laid out from (s, k)), not one per sub-env")
            self.world.seed_episodes(seed)
        obs = self.world.reset()
        self._needs_reset[:] = False
        return obs["features"].copy(), self._info(None)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                 np.ndarray, dict[str, Any]]:
        actions = np.asarray(actions)
        if actions.shape != self.action_space.shape:
            raise ValueError(f"actions must have shape {self.action_space.shape} (num_envs, "
                             f"n_robots, dim), got {actions.shape}")
        again = np.flatnonzero(self._needs_reset)
        result = self.world.step(actions)     # every episode; the finished ones are reset next
        reward = result.reward.astype(np.float64)
        terminated = result.info["physics_unstable"].copy()
        truncated = result.done & ~terminated
        if len(again):
            self.world.reset(again)
            reward[again] = 0.0
            terminated[again] = False
            truncated[again] = False
        self._needs_reset = terminated | truncated
        info = self._info(result.info)
        if len(again):  # the reset sub-envs' step info describes no step
            for key in result.info:
                info[f"_{key}"] = ~np.isin(np.arange(self.num_envs), again)
        return (self.world.observation["features"].copy(), reward, terminated, truncated, info)

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode != "rgb_array":
            return None
        from gpg_mujoco.render import DiskRenderer

        if self._renderer is None:
            self._renderer = DiskRenderer(self.world)
        return tuple(self._renderer.render(episode=e) for e in range(self.num_envs))

    def close(self, **kwargs: Any) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
