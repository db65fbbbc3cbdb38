"""TorchRL environment over the batched world (optional extra: `pip install '.[torchrl]'`).

Laid out as TorchRL wraps VMAS: batch size [B], one agent group, "robots", of N robots with
per-robot ("robots", "observation") (B, N, F), ("robots", "action") (B, N, d) and
("robots", "reward") (B, N, 1) (the team reward, as every robot shares it), and done /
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
from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.world import DiskWorld

GROUP = "robots"


class DisksTorchRLEnv(EnvBase):
    """`num_envs` episodes of one disk-robot task as a batched TorchRL environment."""

    def __init__(self, task: str | None = None, num_envs: int = 1,
                 config: WorldConfig | None = None, device: str | torch.device = "cpu",
                 threads: int = 1, **overrides: Any) -> None:
        num_envs = check_num_envs(num_envs)
        config = env_config(task, config, overrides)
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
        result = self.world.step(actions.astype(np.float64))
        reward = torch.from_numpy(result.reward.astype(np.float32)).view(b, 1, 1).expand(
            b, n, 1).clone()
        terminated = torch.from_numpy(result.info["physics_unstable"].copy()).view(b, 1)
        truncated = torch.from_numpy(result.done & ~result.info["physics_unstable"]).view(b, 1)
        robots = self._robots()
        robots.set("reward", reward)
        return TensorDict({GROUP: robots, "done": terminated | truncated,
                           "terminated": terminated, "truncated": truncated},
                          batch_size=self.batch_size, device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self.world.seed_episodes(int(seed))
