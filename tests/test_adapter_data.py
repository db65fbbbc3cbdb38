"""Every adapter exposes the same scene beside the local view (absolute positions and
velocities, goals, obstacles, radii: `DiskWorld.scene_state`), and obstacles can be placed
by hand through each of them like goals and starts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from gpg_mujoco import suite
from gpg_mujoco.envs.gymnasium_env import DisksGymEnv
from gpg_mujoco.envs.pettingzoo_env import DisksParallelEnv
from gpg_mujoco.envs.vector_env import DisksVectorEnv
from gpg_mujoco.sim.world import DiskWorld
from gpg_mujoco.tasks import task_config

GOALS = np.array([[1.5, 1.5], [-1.5, 1.5], [0.0, -1.5]])
STARTS = np.array([[1.5, -1.0], [-1.5, -1.0], [0.0, 0.5]])
OBSTACLES = np.array([[0.0, 1.0], [1.2, 0.0]])     # two of them, on a task that has none


def _check(scene, world, e=0):
    np.testing.assert_array_equal(scene["positions"], world.positions[e])
    np.testing.assert_array_equal(scene["velocities"], world.velocities[e])
    np.testing.assert_array_equal(scene["goals"], GOALS)
    np.testing.assert_array_equal(scene["obstacles"], OBSTACLES)
    cfg = world.config
    assert (scene["robot_radius"], scene["goal_radius"], scene["obstacle_radius"]) == (
        cfg.robot_radius, cfg.goal_radius, cfg.obstacle_radius)


def test_dm_env_gymnasium_and_pettingzoo_expose_one_scene():
    kw = {"goals": GOALS, "starts": STARTS, "obstacles": OBSTACLES}
    env = suite.load("disks", "single_integrator_3", task_kwargs=kw)
    env.reset()
    env.step(np.full((3, 2), 0.5))
    _check(env.scene_state(), env.physics)

    genv = DisksGymEnv("single_integrator_3", **kw)
    _, info = genv.reset(seed=0)
    _check(info, genv.world)
    _, _, _, _, info = genv.step(np.full((3, 2), 0.5, np.float32))
    _check(info, genv.world)
    assert info["positions"][0, 1] > STARTS[0, 1]      # it moved: a copy of this step

    penv = DisksParallelEnv("single_integrator_3", **kw)
    _, infos = penv.reset(seed=0)
    _, _, _, _, infos = penv.step({a: np.full(2, 0.5) for a in penv.agents})
    _check(infos["robot_0"]["scene"], penv.world)
    for i, agent in enumerate(penv.possible_agents):
        np.testing.assert_array_equal(infos[agent]["position"], penv.world.positions[0, i])
    assert infos["robot_0"]["scene"] is infos["robot_2"]["scene"]   # shared, not N copies


def test_hand_placed_obstacles_are_solid_and_sensed():
    cfg = task_config("disks", "single_integrator_3", n_obstacles=2, sense_obstacles=1)
    w = DiskWorld(cfg, batch_size=2, goals=GOALS, starts=STARTS, obstacles=OBSTACLES)
    w.reset()
    np.testing.assert_array_equal(w.obstacles, np.stack([OBSTACLES, OBSTACLES]))
    # Robot 2 (0, 0.5) senses the obstacle at (0, 1) 0.5 m ahead, and driving into it stops.
    np.testing.assert_allclose(w.observation["obstacles"][0, 2, 0], [0.0, 0.5])
    up = np.zeros((2, 3, 2))
    up[:, 2, 1] = 1.0
    for _ in range(20):
        w.step(up)
    gap = np.linalg.norm(w.positions[:, 2] - OBSTACLES[0], axis=1)
    assert (gap > cfg.robot_radius + cfg.obstacle_radius - 0.02).all()
    assert (w.episode_collisions > 0).all()


def test_vector_env_info_holds_the_batched_scene():
    env = DisksVectorEnv("obstacles_3", num_envs=2)
    _, info = env.reset(seed=0)
    for key in ("positions", "velocities", "goals", "obstacles", "robot_radius"):
        assert info[key].shape[0] == 2 and info[f"_{key}"].all()
    np.testing.assert_array_equal(info["obstacles"], env.world.obstacles)


@pytest.mark.parametrize("obstacles, message", [
    (np.zeros((2, 3)), r"obstacles must be a finite \(K, 2\) array"),
    (np.array([[0.0, np.nan]]), "finite"),
])
def test_bad_obstacles_are_refused(obstacles, message):
    cfg = task_config("disks", "single_integrator_3", n_obstacles=len(obstacles))
    with pytest.raises(ValueError, match=message):
        DiskWorld(cfg, obstacles=obstacles)
    with pytest.raises(ValueError, match="set n_obstacles=2"):
        DiskWorld(task_config("disks", "single_integrator_3"), obstacles=OBSTACLES)


def test_gymnasium_registry_still_builds():
    from gpg_mujoco.envs.gymnasium_env import register_all

    register_all()
    env = gym.make("gpg_mujoco/disks-obstacles_3-v0")
    _, info = env.reset(seed=1)
    assert info["obstacles"].shape == (env.unwrapped.config.n_obstacles, 2)


def test_task_names_with_the_domain_are_the_same_task():
    """"disks/obstacles_5", as the CLI and docs spell it, builds the same world as
    "obstacles_5"; another domain is refused in one line naming the parameter."""
    a, b = DisksGymEnv("disks/obstacles_5"), DisksGymEnv("obstacles_5")
    assert a.world.config == b.world.config
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    assert np.array_equal(oa, ob)
    with pytest.raises(ValueError, match="task: these environments wrap the disks domain"):
        DisksParallelEnv("quadrotors/cube")
