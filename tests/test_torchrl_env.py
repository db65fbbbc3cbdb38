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


def _step_both(robot_reward, steps=3, **overrides):
    """The env with `robot_reward` and the same episode run alone in a DiskWorld, stepped
    with the same random actions: yields (env reward (N,), world before, world result)."""
    config = task_config("disks", "single_integrator_5", reward="shaped", sense_free_goals=True,
                         **overrides)
    env = DisksTorchRLEnv(config=config, robot_reward=robot_reward)
    env.set_seed(3)
    alone = DiskWorld(config, batch_size=1, seed=3)
    alone.reset()
    td = env.reset()
    gen = torch.Generator().manual_seed(1)
    for _ in range(steps):
        a = torch.rand((1, 5, 2), generator=gen) * 2 - 1
        td.set(("robots", "action"), a)
        before = alone.positions.copy()
        res = alone.step(a.numpy().astype(np.float64))
        out, td = env.step_and_maybe_reset(td)
        yield out["next", "robots", "reward"][0, :, 0].numpy(), before, res, alone


def test_team_reward_is_the_default_and_every_robot_gets_it():
    for reward, _, res, _ in _step_both("team"):
        np.testing.assert_allclose(reward, np.full(5, res.reward[0]), rtol=1e-6)


@pytest.mark.parametrize("robot_reward", ["difference", "free_progress"])
def test_per_robot_rewards_are_each_robots_share_minus_its_own_collisions(robot_reward):
    from gpg_mujoco.sim import reward as rw
    for reward, _, res, w in _step_both(robot_reward, collision_penalty=2.0):
        share = (rw.difference_reward(w.goals, w.positions) if robot_reward == "difference"
                 else rw.free_goal_progress(w.goals, w.positions, w.config.goal_radius, 2.5))
        want = share - 2.0 * res.info["collisions_per_robot"]
        np.testing.assert_allclose(reward, want[0], rtol=1e-5, atol=1e-6)


def test_free_approach_credits_each_robot_with_how_much_closer_it_came():
    from gpg_mujoco.sim import reward as rw
    for reward, before, _res, w in _step_both("free_approach", collision_penalty=0.0):
        d = np.sqrt(rw.goal_robot_sq(w.goals, before))[0]               # (G, N) as it acted
        taken = rw.taken_by_others(d.min(0)[None], d.argmin(0)[None], 5, w.config.goal_radius)
        free = np.where(taken[0], np.inf, d)
        target = free.argmin(0)
        after = np.linalg.norm(w.goals[0, target] - w.positions[0], axis=-1)
        np.testing.assert_allclose(reward, free.min(0) - after, rtol=1e-5, atol=1e-6)
    # Holding still earns nothing; heading straight for the goal earns the distance covered.
    env = DisksTorchRLEnv("single_integrator_5", robot_reward="free_approach", reward="shaped")
    env.set_seed(0)
    td = env.reset()
    td.set(("robots", "action"), torch.zeros((1, 5, 2)))
    out, td = env.step_and_maybe_reset(td)
    np.testing.assert_allclose(out["next", "robots", "reward"].numpy(), 0.0, atol=1e-6)
    target, dist = env._free_target()
    heading = env.world.goals[0, target[0]] - env.world.positions[0]
    td.set(("robots", "action"), torch.from_numpy(
        heading / np.linalg.norm(heading, axis=-1, keepdims=True)).float()[None])
    out, _ = env.step_and_maybe_reset(td)
    r = out["next", "robots", "reward"][0, :, 0].numpy()
    assert (r > 0).all() and (r <= env.config.max_speed * env.config.control_timestep).all()


def test_bad_robot_rewards_are_refused():
    with pytest.raises(ValueError, match="robot_reward must be one of"):
        DisksTorchRLEnv("single_integrator_5", robot_reward="mine", reward="shaped")
    with pytest.raises(ValueError, match="shaped"):
        DisksTorchRLEnv("single_integrator_5", robot_reward="free_progress")  # eq. (2) reward
    with pytest.raises(ValueError, match="progress_cap"):
        DisksTorchRLEnv("single_integrator_5", robot_reward="free_approach", reward="shaped",
                        progress_cap=0.0)
