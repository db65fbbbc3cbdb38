"""TorchRL environment over the batched world (optional extra: `pip install '.[torchrl]'`).

Laid out as TorchRL wraps VMAS: batch size [B], one agent group, "robots", of N robots with
per-robot ("robots", "observation") (B, N, F), ("robots", "action") (B, N, d) and
("robots", "reward") (B, N, 1) (by default the team reward, as every robot shares it;
`robot_reward` gives each robot a share of the shaped reward instead), and done /
terminated / truncated (B, 1) at the root. ("robots", "graph") (B, N, degree + 1) is the
neighbour index (the robot itself first) for GNN policies; ("robots", "position") the
absolute positions. TorchRL's partial resets ("_reset") reset only those episodes, each of
which is the same episode it would be alone (episode k of `set_seed(s)` is laid out from
(s, k)).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from gpg_mujoco.envs.common import check_num_envs, env_config
from gpg_mujoco.sim import reward as rw
from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.world import DiskWorld

GROUP = "robots"
# ("robots", "reward") of each robot: "team" (the default) copies the world's reward to every
# robot; the others need the shaped reward and give robot i its own share of it, minus the
# collision penalty for each onset robot i took part in (what GPG's `credit` options train
# on, gpg/training.py): "difference" `reward.difference_reward` (D_i = r - r_without_i),
# "free_progress" `reward.free_goal_progress` (minus robot i's distance to its nearest free
# goal, capped at `progress_cap`); "free_approach" how much closer (m) robot i came this step
# to the goal that was its nearest free goal when it acted (free_progress's capped distance,
# not divided by the number of goals, before the step minus after it, with the goal held
# fixed over the step: a potential difference, so an action is credited at once with what it
# did, not through a critic's estimate of the distances still to come).
ROBOT_REWARDS = ("team", "difference", "free_progress", "free_approach")


def check_robot_reward(config: WorldConfig, robot_reward: str, progress_cap: float) -> None:
    """Refuse a `robot_reward` the world cannot give (ValueError naming the option)."""
    if robot_reward not in ROBOT_REWARDS:
        raise ValueError(f"robot_reward must be one of {ROBOT_REWARDS}, got {robot_reward!r}")
    if robot_reward != "team" and (config.reward != "shaped" or config.n_robots < 2):
        raise ValueError(f"robot_reward {robot_reward!r} splits the shaped reward among 2 or "
                         f"more robots: set reward='shaped' (got {config.reward!r}, "
                         f"n_robots={config.n_robots})")
    if not (isinstance(progress_cap, int | float) and progress_cap > 0):
        raise ValueError(f"progress_cap must be a number > 0, got {progress_cap!r}")


class DisksTorchRLEnv(EnvBase):
    """`num_envs` episodes of one disk-robot task as a batched TorchRL environment.

    `robot_reward` (one of ROBOT_REWARDS, default "team") chooses each robot's reward;
    `progress_cap` (m) caps the distance "free_progress" charges (2.5, GPG's cap)."""

    def __init__(self, task: str | None = None, num_envs: int = 1,
                 config: WorldConfig | None = None, device: str | torch.device = "cpu",
                 threads: int = 1, robot_reward: str = "team", progress_cap: float = 2.5,
                 **overrides: Any) -> None:
        num_envs = check_num_envs(num_envs)
        config = env_config(task, config, overrides)
        check_robot_reward(config, robot_reward, progress_cap)
        self.robot_reward, self.progress_cap = robot_reward, float(progress_cap)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.config = config
        self.world = DiskWorld(config, num_envs, threads=threads)
        b, n, d = num_envs, config.n_robots, config.dim
        f = self.world.layout.size
        self.observation_spec = Composite(
            {GROUP: Composite(
                {"observation": Unbounded((b, n, f), dtype=torch.float32),
                 "graph": Bounded(0, n - 1, (b, n, config.degree + 1), dtype=torch.int64),
                 "position": Unbounded((b, n, d), dtype=torch.float32)},
                shape=(b, n))},
            shape=(b,))
        self.action_spec = Composite(
            {GROUP: Composite({"action": Bounded(-1.0, 1.0, (b, n, d), dtype=torch.float32)},
                              shape=(b, n))}, shape=(b,))
        self.reward_spec = Composite(
            {GROUP: Composite({"reward": Unbounded((b, n, 1), dtype=torch.float32)},
                              shape=(b, n))}, shape=(b,))
        self.done_spec = Composite(
            {key: Categorical(2, (b, 1), dtype=torch.bool)
             for key in ("done", "terminated", "truncated")}, shape=(b,))

    def _robots(self) -> TensorDict:
        w, b, n = self.world, self.batch_size[0], self.config.n_robots
        obs = w.observation
        return TensorDict(
            {"observation": torch.from_numpy(obs["features"].copy()),
             "graph": torch.from_numpy(obs["graph"].astype(np.int64)),
             "position": torch.from_numpy(w.positions.astype(np.float32))},
            batch_size=(b, n), device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        b = self.batch_size[0]
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(b).cpu().numpy()
            self.world.reset(np.flatnonzero(mask))
        else:
            self.world.reset()
        false = torch.zeros((b, 1), dtype=torch.bool, device=self.device)
        return TensorDict({GROUP: self._robots(), "done": false, "terminated": false.clone(),
                           "truncated": false.clone()}, batch_size=self.batch_size,
                          device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        b, n = self.batch_size[0], self.config.n_robots
        actions = tensordict.get((GROUP, "action")).detach().cpu().numpy()
        if self.robot_reward == "free_approach":  # each robot's goal as it acts
            self._target, self._before = self._free_target()
        result = self.world.step(actions.astype(np.float64))
        if self.robot_reward == "team":
            reward = torch.from_numpy(result.reward.astype(np.float32)).view(b, 1, 1).expand(
                b, n, 1).clone()
        else:
            reward = torch.from_numpy(self._robot_rewards(result).astype(np.float32)).view(
                b, n, 1)
        terminated = torch.from_numpy(result.info["physics_unstable"].copy()).view(b, 1)
        truncated = torch.from_numpy(result.done & ~result.info["physics_unstable"]).view(b, 1)
        robots = self._robots()
        robots.set("reward", reward)
        return TensorDict({GROUP: robots, "done": terminated | truncated,
                           "terminated": terminated, "truncated": truncated},
                          batch_size=self.batch_size, device=self.device)

    def _robot_rewards(self, result: Any) -> np.ndarray:
        """Each robot's share (B, N) of the shaped reward of the state just reached, minus
        collision_penalty per onset it took part in (and push_penalty times its pushing)."""
        w, cfg = self.world, self.config
        if self.robot_reward == "difference":
            share = rw.difference_reward(w.goals, w.positions)
        elif self.robot_reward == "free_approach":
            goal = np.take_along_axis(w.goals, self._target[..., None], axis=1)  # (B, N, d)
            after = np.minimum(np.linalg.norm(goal - w.positions, axis=-1), self.progress_cap)
            before = np.minimum(self._before, self.progress_cap)
            share = np.where(np.isfinite(self._before), before - after, 0.0)
        else:
            share = rw.free_goal_progress(w.goals, w.positions, cfg.goal_radius,
                                          self.progress_cap)
        share = share - cfg.collision_penalty * result.info["collisions_per_robot"]
        push = result.info.get("push_per_robot")
        return share if push is None else share - cfg.push_penalty * push

    def _free_target(self) -> tuple[np.ndarray, np.ndarray]:
        """Each robot's nearest goal that no other robot occupies (B, N) and its distance
        (B, N; inf where every goal is taken), as `reward.free_goal_progress` defines it."""
        free = rw.free_goal_distances(self.world.goals, self.world.positions,
                                      self.config.goal_radius)                # (B, G, N)
        return free.argmin(axis=1), free.min(axis=1)

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self.world.seed_episodes(int(seed))
