"""The BenchMARL task: what it exposes, a few MAPPO iterations that train, the wall-clock
stop, and the trained actor judged by the suite's rollout."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

pytest.importorskip("torchrl")  # the `torchrl` extra
# Not importorskip("benchmarl"): BenchMARL 1.5.2 imports only once the task module has aliased
# torchrl 0.15's renamed collector, so skip only where BenchMARL is not installed at all.
bt = pytest.importorskip("gpg_mujoco.envs.benchmarl_task", exc_type=ModuleNotFoundError)

from gpg_mujoco.envs.torchrl_env import GROUP  # noqa: E402
from gpg_mujoco.resources import policies_dir  # noqa: E402

# torchrl 0.15 announces that 0.16's collector will add an InitTracker; nothing here needs it.
pytestmark = pytest.mark.filterwarnings("ignore:The env passed to Collector:FutureWarning")


def _tiny(task, tmp_path, max_frames, curve):
    return bt.cpu_experiment(task, envs=4, epochs=2, minibatch=20, hidden=(16,),
                             critic_hidden=(16,), max_frames=max_frames,
                             folder=str(tmp_path), callbacks=[curve])


def test_task_senses_as_the_shipped_policy_and_exposes_only_features():
    meta = json.loads((policies_dir() / "single_integrator_5" / "metadata.json").read_text())
    task = bt.disks_task("single_integrator_5", reward="shaped", episode_steps=7)
    assert {k: task.config[k] for k in meta["task_overrides"]} == meta["task_overrides"]
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")()
    assert task.group_map(env) == {GROUP: [f"robot_{i}" for i in range(5)]}
    assert task.max_steps(env) == 7
    obs = task.observation_spec(env)
    assert list(obs.keys(True, True)) == [(GROUP, "observation")]
    assert obs[GROUP, "observation"].shape == (5, env.world.layout.size)
    assert task.action_spec(env)[GROUP, "action"].shape == (5, 2)
    # Judged on the task as the suite defines it, with only the sensing carried over.
    ev = task.evaluation_config()
    assert (ev.reward, ev.episode_steps, ev.sense_goals) == (
        "coverage", 200, meta["task_overrides"]["sense_goals"])
    assert ev.sense_free_goals == meta["task_overrides"].get("sense_free_goals", False)
    with pytest.raises(ValueError, match="unknown task"):
        bt.disks_task("no_such_task")
    with pytest.raises(ValueError, match="continuous"):
        task.get_env_fun(1, continuous_actions=False, seed=0, device="cpu")


def test_a_few_mappo_iterations_train_and_are_judged_by_the_rollout(tmp_path):
    torch.set_num_threads(1)
    task = bt.disks_task("single_integrator_5", reward="shaped", episode_steps=10)
    curve = bt.TrainingCurve(task, verbose=False)
    exp = _tiny(task, tmp_path, 3 * 40, curve)   # 4 envs x 10 steps a batch: 3 iterations
    before = [p.detach().clone() for p in exp.policy.parameters()]
    points = bt.run_experiment(exp, curve)
    assert [p["frames"] for p in points] == [40, 80, 120] == sorted({p["frames"] for p in points})
    assert all(torch.isfinite(torch.tensor(p["loss_critic"])) for p in points)
    assert any(not torch.equal(a, b) for a, b in zip(before, exp.policy.parameters(),
                                                     strict=True))
    summary, records = bt.evaluate_actor(exp.policy, task, episodes=4, batch_size=4)
    assert 0.0 <= summary["coverage_success"]["mean"] <= 1.0
    lo, hi = summary["coverage_success"]["ci95"]
    assert 0.0 <= lo <= summary["coverage_success"]["mean"] <= hi <= 1.0
    assert [r["steps"] for r in records] == [200] * 4   # the task's horizon, not training's


def test_the_curve_stops_the_run_at_its_budget(tmp_path):
    task = bt.disks_task("single_integrator_5", reward="shaped", episode_steps=10)
    curve = bt.TrainingCurve(task, max_frames=80, eval_episodes=2, verbose=False)
    exp = _tiny(task, tmp_path, 10**6, curve)    # BenchMARL alone would run 25 000 iterations
    points = bt.run_experiment(exp, curve)
    assert [p["frames"] for p in points] == [40, 80]
    # Evaluated at the first iteration and at the stop, on the suite's own definition.
    assert [0.0 <= p["coverage_success"] <= 1.0 for p in points] == [True, True]


def test_importing_the_package_never_imports_benchmarl():
    code = ("import sys, gpg_mujoco.evaluation, gpg_mujoco.envs.torchrl_env; "
            "sys.exit('benchmarl' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_a_per_robot_reward_is_an_env_option_that_evaluation_ignores():
    task = bt.disks_task("single_integrator_5", robot_reward="free_approach", reward="shaped",
                         episode_steps=5)
    assert task.config["robot_reward"] == "free_approach"
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")()
    assert env.robot_reward == "free_approach" and env.config.episode_steps == 5
    assert task.evaluation_config() == bt.disks_task("single_integrator_5").evaluation_config()
    assert "robot_reward" not in bt.disks_task("single_integrator_5").config   # default: team
    with pytest.raises(ValueError, match="shaped"):
        bt.disks_task("single_integrator_5", robot_reward="free_progress")
    with pytest.raises(ValueError, match="init_std"):
        bt.cpu_experiment(task, init_std=0.0)
