"""Rollout backends: chunk planning, mixed-layout batches, and Ray == in-process."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest
import torch

from gpg_mujoco.evaluation import load_task
from gpg_mujoco.gpg.policy import PolicyConfig, build_policy, load_policy
from gpg_mujoco.gpg.rollouts import (
    InProcessRollouts,
    RayRollouts,
    _RolloutWorker,
    make_backend,
    plan_chunks,
)
from gpg_mujoco.gpg.training import load_spec, train

torch.set_num_threads(1)


def small_config(task: str = "disks/single_integrator_3", steps: int = 6):
    return load_task(task, episode_steps=steps)


def small_policy(config) -> torch.nn.Module:
    torch.manual_seed(0)
    from gpg_mujoco.sim.world import DiskWorld

    obs_dim = DiskWorld(config, batch_size=1).reset()["features"].shape[-1]
    return build_policy(PolicyConfig.from_dict({"kind": "gnn", "hidden": [8], "taps": 2}),
                        obs_dim, config.dim)


def test_plan_chunks_splits_evenly_and_validates():
    a, b = small_config(), small_config("disks/point_mass_3")
    chunks = plan_chunks([a, b], batch_episodes=7, chunks=2)
    assert [c.episodes for c in chunks] == [2, 2, 2, 1]
    assert [c.config for c in chunks] == [a, a, b, b]
    with pytest.raises(ValueError, match="batch_episodes"):
        plan_chunks([a, b], batch_episodes=3, chunks=2)
    with pytest.raises(ValueError, match="rollout_chunks"):
        plan_chunks([a], batch_episodes=4, chunks=0)
    with pytest.raises(ValueError, match="n_robots"):
        plan_chunks([a, small_config("disks/single_integrator_5")], batch_episodes=4)
    with pytest.raises(ValueError, match="unknown rollout backend"):
        make_backend("mpi", plan_chunks([a], 2), small_policy(a))


def test_chunks_are_seeded_apart_and_merged_in_order():
    cfg = small_config()
    policy = small_policy(cfg)
    one = InProcessRollouts(plan_chunks([cfg], 4, chunks=1)).collect(policy, [1, 0, 1, 0])
    two = InProcessRollouts(plan_chunks([cfg], 4, chunks=2)).collect(policy, [1, 0, 1, 0])
    assert one["features"].shape == two["features"].shape == (6, 4, 3, one["features"].shape[-1])
    assert two["episodes"] == 4 and two["rewards"].shape == (6, 4)
    # chunks get their own seeds: the two halves are different episodes
    assert not torch.equal(two["features"][0, :2], two["features"][0, 2:])
    again = InProcessRollouts(plan_chunks([cfg], 4, chunks=2)).collect(policy, [1, 0, 1, 0])
    assert torch.equal(two["actions"], again["actions"])


def test_mixed_layout_stage_trains_on_every_task(tmp_path):
    spec = {"defaults": {"task": "disks/single_integrator_3",
                         "tasks": ["disks/single_integrator_3", "disks/point_mass_3"],
                         "batch_episodes": 4, "world": {"episode_steps": 5}, "iterations": 1,
                         "policy": {"kind": "gnn", "hidden": [8], "taps": 2}}}
    stages = load_spec(spec)
    assert [c.dynamics for c in stages[0].world_configs()] == ["single_integrator",
                                                               "point_mass"]
    path = train(stages, tmp_path, progress=False)
    policy, ckpt = load_policy(path)
    assert ckpt["metadata"]["finished"]


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             ignore_reinit_error=True)
    yield ray
    ray.shutdown()


def test_ray_rollouts_equal_in_process(local_ray):
    cfg = small_config()
    policy = small_policy(cfg)
    chunks = plan_chunks([cfg, small_config("disks/point_mass_3")], 6, chunks=2)
    local = InProcessRollouts(chunks).collect(policy, [2, 0, 0, 5])
    remote_backend = make_backend("ray", chunks, policy, actors=2)
    try:
        remote = remote_backend.collect(policy, [2, 0, 0, 5])
    finally:
        remote_backend.close()
    for k in ("features", "graph", "actions"):
        assert torch.equal(local[k], remote[k]), k
    np.testing.assert_array_equal(local["rewards"], remote["rewards"])
    assert local["final_coverage"] == remote["final_coverage"]


def test_training_on_ray_gives_the_same_weights(local_ray, tmp_path):
    spec = {"defaults": {"task": "disks/single_integrator_3", "batch_episodes": 4,
                         "rollout_chunks": 2, "world": {"episode_steps": 5}, "iterations": 2,
                         "seed": 4, "policy": {"kind": "gnn", "hidden": [8], "taps": 2}}}
    a = train(load_spec(spec), tmp_path / "a", progress=False)
    b = train(load_spec(spec), tmp_path / "b", progress=False, backend="ray", actors=2)
    wa, wb = load_policy(a)[0].state_dict(), load_policy(b)[0].state_dict()
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


class _DiesOnce(_RolloutWorker):
    """A rollout actor whose process exits, as a crash would, in the middle of iteration 1's
    collect, once: the first actor to remove the file `flag` dies."""

    flag = ""

    def collect(self, weights, seed, *args, **kwargs):
        if seed[-1] == 1:
            try:
                os.remove(self.flag)
            except FileNotFoundError:
                pass
            else:
                os._exit(1)
        return super().collect(weights, seed, *args, **kwargs)


def test_training_on_ray_survives_a_dead_actor(local_ray, tmp_path, monkeypatch):
    """An actor dies mid-iteration: Ray restarts it and re-runs its chunks, and the run ends
    with the weights of an undisturbed one."""
    from ray import cloudpickle

    spec = {"defaults": {"task": "disks/single_integrator_3", "batch_episodes": 4,
                         "rollout_chunks": 2, "world": {"episode_steps": 5}, "iterations": 3,
                         "seed": 4, "policy": {"kind": "gnn", "hidden": [8], "taps": 2}}}
    calm = train(load_spec(spec), tmp_path / "calm", progress=False)
    flag = tmp_path / "die"
    flag.touch()
    monkeypatch.setattr(_DiesOnce, "flag", str(flag))
    monkeypatch.setattr(RayRollouts, "worker_class", _DiesOnce)
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the actor is this file's
    try:
        hit = train(load_spec(spec), tmp_path / "hit", progress=False, backend="ray",
                    actors=2)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert not flag.exists()  # an actor did die
    wa, wb = load_policy(calm)[0].state_dict(), load_policy(hit)[0].state_dict()
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_vo_expert_labels_are_bounded_and_steer_apart():
    """local_greedy_vo as a DAgger expert: unit-bounded labels, and for two robots closing in
    on each other at speed (0.7 m apart, 2 m/s) it changes what the plain rule commands."""
    from gpg_mujoco.controllers import expert
    from gpg_mujoco.sim.config import WorldConfig
    from gpg_mujoco.sim.world import DiskWorld

    cfg = WorldConfig(n_robots=2, sense_robots=1, degree=1, sense_free_goals=True,
                      arena_size=10.0)
    world = DiskWorld(cfg, batch_size=1, goals=np.array([[2.0, 0.0], [-2.0, 0.0]]),
                      starts=np.array([[-0.6, 0.0], [0.6, 0.0]]))
    world.reset()
    for _ in range(3):  # both robots gather speed towards each other
        world.step(np.array([[1.0, 0.0], [-1.0, 0.0]]))
    plain = expert("local_greedy")(world)
    vo = expert("local_greedy_vo")(world)
    assert vo.shape == plain.shape == (1, 2, 2) and np.isfinite(vo).all()
    assert np.linalg.norm(vo, axis=-1).max() <= 1.0 + 1e-9
    assert np.abs(vo - plain).max() > 0.05


def test_safety_in_the_loop_keeps_the_proposal_and_charges_each_override():
    """GPG+VO in training: the recorded actions are the policy's own samples, the layer's
    overrides change what the robots do, and each overridden robot-step costs exactly
    `penalty` in the team reward and in that robot's share (the penalty leaves the
    trajectories themselves unchanged)."""
    from gpg_mujoco.gpg.rollouts import collect
    from gpg_mujoco.sim.world import DiskWorld

    cfg = load_task("disks/train_free_block_word_30", episode_steps=12, reward="shaped")
    policy = small_policy(cfg)
    batches = {}
    for name, safety in (("bare", None), ("free", {"penalty": 0.0}),
                         ("charged", {"penalty": 0.3})):
        world = DiskWorld(cfg, batch_size=2, seed=0)
        batches[name] = collect(policy, world, [5], extras=("robot",), safety=safety)
    bare, free, charged = batches["bare"], batches["free"], batches["charged"]
    assert charged["interventions"] == free["interventions"] > 0
    assert bare["interventions"] == 0.0
    assert torch.equal(free["actions"], charged["actions"])
    assert torch.equal(free["features"], charged["features"])
    assert torch.equal(bare["actions"][0], free["actions"][0])  # same state, same sample
    assert not torch.equal(bare["features"], free["features"])  # the overrides acted
    overridden = free["interventions"] * 2  # robot-steps over both episodes
    np.testing.assert_allclose((free["rewards"] - charged["rewards"]).sum(), 0.3 * overridden)
    gap = free["robot_rewards"] - charged["robot_rewards"]
    np.testing.assert_allclose(gap.sum(), 0.3 * overridden)
    assert set(np.round(np.unique(gap), 12)) <= {0.0, 0.3}


def test_push_penalty_charges_each_robot_its_own_push_and_leaves_trajectories_alone():
    """With push_penalty the episodes are the same (the penalty is reward only); the team
    reward drops by the penalty times the robots' summed push, each robot's share by its own."""
    from gpg_mujoco.gpg.rollouts import collect
    from gpg_mujoco.sim.world import DiskWorld

    base = load_task("disks/train_free_block_word_30", episode_steps=20, reward="shaped")
    policy = small_policy(base)
    got = {}
    for penalty in (0.0, 2.0):
        world = DiskWorld(base.replace(push_penalty=penalty), batch_size=2, seed=0)
        got[penalty] = collect(policy, world, [3], extras=("robot",))
    free, charged = got[0.0], got[2.0]
    assert torch.equal(free["actions"], charged["actions"])
    assert torch.equal(free["features"], charged["features"])
    assert free["push"] == 0.0 and charged["push"] > 0  # the block start is crowded
    team_gap = free["rewards"] - charged["rewards"]           # (T, B)
    robot_gap = free["robot_rewards"] - charged["robot_rewards"]  # (T, B, N)
    assert (robot_gap >= -1e-12).all()
    np.testing.assert_allclose(team_gap, robot_gap.sum(axis=2), atol=1e-9)
    np.testing.assert_allclose(robot_gap.mean(), 2.0 * charged["push"], rtol=1e-9)
