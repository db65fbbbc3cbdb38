"""experiments/crowd_variants/widen_policy.py: a policy given the sensed robots' velocities
acts as before, and a fine-tuning stage that senses them accepts it as --init."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from gpg_mujoco.gpg.policy import load_policy
from gpg_mujoco.gpg.training import load_spec, train
from gpg_mujoco.sim.world import DiskWorld
from gpg_mujoco.tasks import sensing_of, task_config

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location(
    "widen_policy", ROOT / "experiments" / "crowd_variants" / "widen_policy.py")
widen_policy = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(widen_policy)


def spec(**over) -> dict:
    defaults = {"task": "disks/single_integrator_3", "batch_episodes": 2,
                "world": {"episode_steps": 6},
                "seed": 1, "policy": {"kind": "gnn", "hidden": [8], "taps": 2},
                "iterations": 1, "lr": 1e-2}
    defaults.update(over)
    return {"defaults": defaults}


def test_widened_policy_acts_as_before_and_fine_tunes_with_velocities(tmp_path):
    train(load_spec(spec()), tmp_path / "base", progress=False)
    assert widen_policy.main([str(tmp_path / "base"), "--out", str(tmp_path / "wide")]) == 0
    base, _ = load_policy(tmp_path / "base" / "policy.pt")
    wide, ckpt = load_policy(tmp_path / "wide" / "policy.pt")
    assert sensing_of(ckpt["metadata"])["sense_robot_velocities"] is True
    sensed = sensing_of(ckpt["metadata"])["sense_robots"]
    assert wide.obs_dim == base.obs_dim + 2 * sensed  # a 2-D velocity per sensed robot

    cfg = task_config("disks", "single_integrator_3")
    worlds = [DiskWorld(cfg.replace(sense_robot_velocities=v), batch_size=2, seed=4)
              for v in (False, True)]
    obs = [w.reset() for w in worlds]
    rng = np.random.default_rng(0)
    for _ in range(3):  # move, so the sensed velocities are not zero
        a = rng.uniform(-1, 1, (2, 3, 2))
        obs = [w.step(a).observation for w in worlds]
    assert np.abs(obs[1]["robots_velocity"]).max() > 0
    with torch.no_grad():
        acts = [p(torch.from_numpy(o["features"]), torch.from_numpy(o["graph"]))
                for p, o in zip((base, wide), obs, strict=True)]
    torch.testing.assert_close(acts[1], acts[0], rtol=1e-6, atol=1e-6)

    over = {"task_overrides": {"sense_robot_velocities": True}}
    train(load_spec(spec(**over)), tmp_path / "tuned", progress=False,
          init_policy=str(tmp_path / "wide" / "policy.pt"))
    with pytest.raises(ValueError, match="observation layout mismatch"):
        train(load_spec(spec()), tmp_path / "refused", progress=False,
              init_policy=str(tmp_path / "wide" / "policy.pt"))
    with pytest.raises(SystemExit, match="without robot velocities"):
        widen_policy.main([str(tmp_path / "wide"), "--out", str(tmp_path / "twice")])
