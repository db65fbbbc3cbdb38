"""A learned policy as a controller: features and graph in, the policy's actions out."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from gpg_mujoco.sim.world import DiskWorld

if TYPE_CHECKING:
    from gpg_mujoco.controllers import Controller


def policy_controller(policy: torch.nn.Module, deterministic: bool = True,
                      generator: torch.Generator | None = None) -> Controller:
    """Wrap a GraphPolicy/MLPPolicy as a controller (mean action when deterministic).

    Sampled actions draw each episode's noise from a generator seeded by the world's
    `episode_seed` when the episode starts, so a stochastic evaluation is reproducible and
    episode i's actions do not depend on the batch; `generator` instead draws all noise from
    one stream (training batches, whose seeds are per chunk)."""
    streams: dict[int, tuple[int, torch.Generator]] = {}

    def episode_noise(world: DiskWorld, shape: torch.Size) -> torch.Tensor:
        noise = torch.empty(shape, dtype=torch.float32)
        for e in range(shape[0]):
            seed = int(world.episode_seed[e])
            if world.steps[e] == 0 or streams.get(e, (None,))[0] != seed:
                streams[e] = (seed, torch.Generator().manual_seed(seed))
            noise[e] = torch.randn(shape[1:], generator=streams[e][1])
        return noise

    def control(obs: dict[str, np.ndarray], world: DiskWorld) -> np.ndarray:
        feats = torch.from_numpy(obs["features"])
        graph = torch.from_numpy(obs["graph"])
        if deterministic or generator is not None:
            a = policy.act(feats, graph, deterministic=deterministic, generator=generator)
        else:
            mean = policy.act(feats, graph, deterministic=True)
            with torch.no_grad():
                a = mean + episode_noise(world, mean.shape).to(mean.dtype) * policy.log_std.exp()
        return a.numpy().astype(np.float64)

    return control
