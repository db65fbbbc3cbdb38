"""PettingZoo ParallelEnv adapter: one agent per robot, all sharing the team reward.

Agents never leave mid-episode (robots do not die), so `agents` stays `possible_agents` until
the episode ends, when it empties as the PettingZoo API expects.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from pettingzoo import ParallelEnv

from gpg_mujoco.envs.common import env_config
from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.world import DiskWorld


class DisksParallelEnv(ParallelEnv):
    """N disk robots as N PettingZoo agents named robot_0 ... robot_{N-1}."""

    metadata = {"render_modes": [], "name": "gpg_mujoco_disks_v0", "is_parallelizable": True}

    def __init__(self, task: str = "single_integrator_5", config: WorldConfig | None = None,
                 goals: np.ndarray | None = None, starts: np.ndarray | None = None,
                 obstacles: np.ndarray | None = None, **overrides: Any) -> None:
        self.config = env_config(task, config, overrides, obstacles)
        self.world = DiskWorld(self.config, 1, goals=goals, starts=starts, obstacles=obstacles)
        self.possible_agents = [f"robot_{i}" for i in range(self.config.n_robots)]
        self.agents: list[str] = []
        d = self.world.layout.size
        self._obs_space = gym.spaces.Box(-np.inf, np.inf, (d,), np.float32)
        self._act_space = gym.spaces.Box(-1.0, 1.0, (self.config.dim,), np.float32)

    def observation_space(self, agent: str) -> gym.spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> gym.spaces.Box:
        return self._act_space

    def _split(self, features: np.ndarray) -> dict[str, np.ndarray]:
        return {a: features[i].copy() for i, a in enumerate(self.possible_agents)}

    def _infos(self, extra: dict[str, Any]) -> dict[str, dict[str, Any]]:
        """Per agent: its neighbours, own position and velocity; and the scene (goals,
        obstacles, every robot's position, radii), one array shared by all agents' infos."""
        graph = self.world.observation["graph"][0]
        scene = self.world.scene_state(0)
        return {a: {"neighbours": graph[i].copy(), "position": scene["positions"][i],
                    "velocity": scene["velocities"][i], "scene": scene, **extra}
                for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        if seed is not None:
            self.world.seed_episodes(seed)
            self._act_space.seed(seed)
            self._obs_space.seed(seed)
        self.agents = list(self.possible_agents)
        obs = self.world.reset()
        return self._split(obs["features"][0]), self._infos({})

    def step(self, actions: dict[str, np.ndarray]):
        """One control step; `actions` holds exactly one (dim,) action per live agent, so a
        misspelt or missing agent name is named here instead of being dropped or failing in
        numpy."""
        if not self.agents:
            raise ValueError("step() called with no live agents: call reset() first (the "
                             "episode ended or never started)")
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict agent -> action, got "
                             f"{type(actions).__name__}")

        def listed(names: list[str]) -> str:
            return f"{names[:5]}{' ...' if len(names) > 5 else ''}"

        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions missing for agents {listed(missing)}")
        extra = sorted(str(a) for a in set(actions) - set(self.agents))
        if extra:
            raise ValueError(f"actions for unknown agent(s) {listed(extra)}; the agents are "
                             f"robot_0 ... robot_{len(self.possible_agents) - 1}")
        shape = (self.config.dim,)
        bad = [name for name in self.possible_agents
               if np.shape(actions[name]) != shape]
        if bad:
            raise ValueError(f"actions of agents {listed(bad)} must have shape {shape}, got "
                             f"{np.shape(actions[bad[0]])} for {bad[0]}")
        try:
            a = np.stack([np.asarray(actions[name], dtype=np.float64) for name in
                          self.possible_agents])
        except (TypeError, ValueError) as e:
            raise ValueError(f"actions must be arrays of numbers: {e}") from None
        bad = [name for name, row in zip(self.possible_agents, a, strict=True)
               if not np.isfinite(row).all()]
        if bad:
            raise ValueError(f"actions of agents {listed(bad)} must be finite, got "
                             f"{a[self.possible_agents.index(bad[0])].tolist()} for {bad[0]}")
        result = self.world.step(a[None])
        obs = self._split(result.observation["features"][0])
        reward = float(result.reward[0])
        term = bool(result.info["physics_unstable"][0])
        trunc = bool(result.done[0]) and not term
        infos = self._infos({"coverage": float(result.info["coverage"][0])})
        rewards = dict.fromkeys(self.possible_agents, reward)
        terms = dict.fromkeys(self.possible_agents, term)
        truncs = dict.fromkeys(self.possible_agents, trunc)
        if term or trunc:
            self.agents = []
        return obs, rewards, terms, truncs, infos
