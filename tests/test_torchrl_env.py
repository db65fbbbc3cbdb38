"""The TorchRL environment over the batched world: TorchRL's own spec check, partial resets,
and each episode equal to the same episode run alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("torchrl")  # the `torchrl` extra; `make setup` installs it

from torchrl.envs.utils import check_env_specs  # noqa: E402

from gpg_mujoco.envs.torchrl_env import DisksTorchRLEnv  # noqa: E402
from gpg_mujoco.sim.world import DiskWorld  # noqa: E402
from gpg_mujoco.tasks import task_config  # noqa: E402


def test_specs_pass_torchrls_check():
    env = DisksTorchRLEnv("obstacles_5", num_envs=3, episode_steps=5)
    env.set_seed(0)
    check_env_specs(env)
    td = env.rollout(12, break_when_any_done=False)
    assert td["next", "robots", "reward"].shape == (3, 12, 5, 1)
    assert td["robots", "graph"].shape == (3, 12, 5, env.config.degree + 1)
    # Every episode ends at its 5th step and TorchRL's partial reset starts the next one.
    assert td["next", "done"][:, :, 0].sum(0).tolist() == [0, 0, 0, 0, 3, 0, 0, 0, 0, 3, 0, 0]


def test_episodes_are_the_ones_run_alone():
    b, seed, steps = 2, 5, 4
    env = DisksTorchRLEnv("single_integrator_5", num_envs=b, episode_steps=steps)
    env.set_seed(seed)
    gen = torch.Generator().manual_seed(0)
    actions = torch.rand((2 * steps, b, 5, 2), generator=gen) * 2 - 1
    td = env.reset()
    obs = [td["robots", "observation"]]
    for a in actions:
        td.set(("robots", "action"), a)
        out, td = env.step_and_maybe_reset(td)
        obs.append(out["next", "robots", "observation"])
        if len(obs) == steps + 1:   # episodes (seed, 0..1) end; (seed, 2..3) start next
            starts = td["robots", "observation"]
    config = task_config("disks", "single_integrator_5", episode_steps=steps)
    for e in range(b):
        alone = DiskWorld(config, batch_size=1, seed=seed)
        for _ in range(e + 1):
            alone.reset()
        for t in range(steps):
            o = alone.step(actions[t, e][None].numpy().astype(np.float64)).observation
            np.testing.assert_array_equal(obs[t + 1][e].numpy(), o["features"][0])
        alone = DiskWorld(config, batch_size=1, seed=seed)
        for _ in range(b + e + 1):
            o = alone.reset()
        np.testing.assert_array_equal(starts[e].numpy(), o["features"][0])


def test_bad_num_envs_is_refused():
    with pytest.raises(ValueError, match="num_envs"):
        DisksTorchRLEnv("single_integrator_3", num_envs=0)
