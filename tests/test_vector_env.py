"""The gymnasium vector env over the batched world: spaces, NEXT_STEP autoreset, and each
sub-env's episodes equal to the same episodes run alone."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from gpg_mujoco.envs.gymnasium_env import register_all
from gpg_mujoco.envs.vector_env import DisksVectorEnv
from gpg_mujoco.sim.world import DiskWorld
from gpg_mujoco.tasks import task_config

STEPS = 4


def test_make_vec_gives_the_batched_env_with_batched_spaces():
    register_all()
    env = gym.make_vec("gpg_mujoco/disks-obstacles_3-v0", num_envs=5,
                       vectorization_mode="vector_entry_point")
    assert isinstance(env, DisksVectorEnv) and env.num_envs == 5
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert env.single_observation_space.shape == obs.shape[1:]
    assert env.action_space.shape == (5, 3, 2)
    assert info["obstacles"].shape == (5, env.config.n_obstacles, 2) and info["_obstacles"].all()
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and reward.shape == (5,)
    assert info["collisions"].shape == (5,)
    assert info["graph"].shape == (5, 3, env.config.degree + 1)


@pytest.mark.parametrize("task", ["single_integrator_5", "point_mass_3"])
def test_autoreset_next_step_and_every_episode_as_run_alone(task):
    b, seed = 3, 7
    env = DisksVectorEnv(task, num_envs=b, episode_steps=STEPS)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (2 * STEPS + 2, *env.action_space.shape))
    obs, _ = env.reset(seed=seed)
    seen = [obs]
    flags = []
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a)
        seen.append(obs)
        flags.append((reward.copy(), terminated | truncated))
    # Steps 1..4 play episodes (seed, 0..2); step 4 ends them; step 5 resets them (reward 0,
    # not done, the first observation of episodes (seed, 3..5)); steps 6..9 play those.
    assert [bool(f[1].all()) for f in flags][:STEPS + 1] == [False] * (STEPS - 1) + [True, False]
    assert (flags[STEPS][0] == 0).all() and flags[2 * STEPS][1].all()
    config = task_config("disks", task, episode_steps=STEPS)
    for e in range(b):
        for episode, first in ((e, 0), (b + e, STEPS + 1)):
            alone = DiskWorld(config, batch_size=1, seed=seed)
            for _ in range(episode + 1):       # the world numbers its resets 0, 1, ...
                o = alone.reset()
            np.testing.assert_array_equal(seen[first][e], o["features"][0])
            for t in range(first, first + STEPS):
                o = alone.step(actions[t][e][None]).observation
                np.testing.assert_array_equal(seen[t + 1][e], o["features"][0])


def test_bad_arguments_are_one_clear_error():
    with pytest.raises(ValueError, match="num_envs"):
        DisksVectorEnv("single_integrator_3", num_envs=0)
    env = DisksVectorEnv("single_integrator_3", num_envs=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="actions must have shape"):
        env.step(np.zeros((3, 3, 2)))
    with pytest.raises(ValueError, match="one integer"):
        env.reset(seed=[0, 1])
