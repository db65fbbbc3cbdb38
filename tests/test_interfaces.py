"""Registry, dm_env, gymnasium and PettingZoo conformance."""

import unittest
import warnings

import gymnasium as gym
import numpy as np
import pytest
from dm_env import test_utils
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from gpg_mujoco import suite
from gpg_mujoco.cli import main as cli_main
from gpg_mujoco.envs.gymnasium_env import DisksGymEnv, register_all
from gpg_mujoco.envs.pettingzoo_env import DisksParallelEnv


def test_registry_lists_the_paper_tasks():
    names = {t for _, t in suite.ALL_TASKS}
    for dyn in ("point_mass", "single_integrator", "obstacles"):
        for n in (3, 5, 10):
            assert f"{dyn}_{n}" in names
    assert set(suite.PAPER) <= set(suite.BENCHMARKING) <= set(suite.ALL_TASKS)
    assert ("disks", "line_to_circle") in suite.FORMATIONS


def test_unknown_names_raise_with_valid_list():
    with pytest.raises(ValueError, match="valid domains: \\['disks'"):
        suite.load("boxes", "x")
    with pytest.raises(ValueError, match="valid tasks: .*point_mass_3"):
        suite.load("disks", "point_mass_4")


@pytest.mark.parametrize("domain,task", [("disks", t) for t in
                                         ("point_mass_3", "obstacles_5", "single_integrator_10")])
def test_every_paper_task_loads_and_steps(domain, task):
    env = suite.load(domain, task, task_kwargs={"episode_steps": 3})
    ts = env.reset()
    spec = env.observation_spec()
    for key, s in spec.items():
        s.validate(ts.observation[key])
    for _ in range(3):
        ts = env.step(np.zeros(env.action_spec().shape))
    assert ts.last()


@pytest.mark.parametrize("task,kwargs", [
    ("obstacles_5", {}),
    ("obstacles_5", {"sense_robot_velocities": True, "sense_free_goals": True}),
    ("point_mass_3d_5", {"sense_robot_velocities": True})])
def test_dm_env_spec_and_features_follow_the_observation_layout(task, kwargs):
    """The spec lists exactly the observation's blocks, and the flat features are those
    blocks in `ObservationLayout` order (the one place the layout is written)."""
    env = suite.load("disks", task, task_kwargs={"episode_steps": 3, **kwargs})
    env.reset()
    rng = np.random.default_rng(0)
    ts = env.step(rng.uniform(-1, 1, env.action_spec().shape))
    spec = env.observation_spec()
    assert set(spec) == set(ts.observation)
    for key, s in spec.items():
        s.validate(ts.observation[key])
    n = env.config.n_robots
    flat = np.concatenate([ts.observation[name].reshape(n, -1)
                           for name, _ in env.world.layout.blocks], axis=1)
    np.testing.assert_array_equal(ts.observation["features"], flat.astype(np.float32))
    assert flat.shape[1] == env.world.layout.size


def test_task_kwargs_override_and_fixed_layouts():
    env = suite.load("disks", "block_to_word", task_kwargs={"n_robots": 40, "seed": 3})
    env.reset()
    assert env.world.goals.shape == (1, 40, 2)
    goals = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    env = suite.load("disks", "single_integrator_3", task_kwargs={"goals": goals})
    env.reset()
    np.testing.assert_array_equal(env.world.goals[0], goals)


class TestDmEnvConformance(test_utils.EnvironmentTestMixin, unittest.TestCase):
    """dm_env's own conformance suite."""

    def make_object_under_test(self):
        return suite.load("disks", "obstacles_3", task_kwargs={"episode_steps": 20})


def test_dm_env_truncates_at_time_limit_with_discount_one():
    env = suite.load("disks", "single_integrator_3", task_kwargs={"episode_steps": 2})
    env.reset()
    env.step(np.zeros((3, 2)))
    ts = env.step(np.zeros((3, 2)))
    assert ts.last() and ts.discount == 1.0
    assert env.step(np.zeros((3, 2))).first()  # stepping after LAST starts a new episode


def test_gymnasium_check_env_and_registration():
    ids = register_all()
    assert "gpg_mujoco/disks-single_integrator_5-v0" in ids
    env = gym.make("gpg_mujoco/disks-obstacles_5-v0", episode_steps=10, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped)
    obs, info = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape and obs.dtype == np.float32
    assert info["graph"].shape == (5, 3)
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert isinstance(r, float) and not term
    assert {"coverage", "collisions", "success", "positions"} <= set(info)


def test_gymnasium_same_seed_same_rollout():
    env = DisksGymEnv("single_integrator_5")
    outs = []
    for _ in range(2):
        obs, _ = env.reset(seed=11)
        traj = [obs]
        for t in range(5):
            traj.append(env.step(np.full((5, 2), 0.1 * t, dtype=np.float32))[0])
        outs.append(np.stack(traj))
    np.testing.assert_array_equal(outs[0], outs[1])


def test_gymnasium_rejects_bad_actions():
    env = DisksGymEnv("single_integrator_3")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full((3, 2), np.nan, dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((4, 2), dtype=np.float32))


def test_pettingzoo_parallel_api():
    env = DisksParallelEnv("single_integrator_3", episode_steps=30)
    parallel_api_test(env, num_cycles=40)


def test_cli_list(capsys):
    assert cli_main(["list"]) == 0
    out = capsys.readouterr().out
    assert "point_mass_3" in out and "block_to_word" in out


def test_gymnasium_render_shows_the_current_episode():
    env = DisksGymEnv("single_integrator_5", render_mode="rgb_array")
    env.reset(seed=0)
    a = env.render()
    env.reset(seed=1)  # new goals and starts: the frame must change with them
    b = env.render()
    env.close()
    assert a.shape == b.shape and a.dtype == np.uint8 and a.std() > 5
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 0.5
