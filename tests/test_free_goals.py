"""`sense_free_goals`: robots see the nearest goals no other robot occupies."""

from __future__ import annotations

import numpy as np
import pytest

from gpg_mujoco.controllers.scripted import local_greedy_controller
from gpg_mujoco.evaluation import rollout
from gpg_mujoco.sim import observation
from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.observation import ObservationLayout, neighbourhoods, observe


def layout(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    goals = np.stack(np.meshgrid(np.arange(n // 5) * 0.6, np.arange(5) * 0.6), -1)
    goals = goals.reshape(-1, 2)[:n]
    pos = rng.uniform(-3, 3, size=(n, 2))
    pos[: n // 2] = goals[: n // 2] + rng.uniform(-0.05, 0.05, size=(n // 2, 2))  # seated
    return pos, goals


def config(n: int, **kw) -> WorldConfig:
    return WorldConfig(n_robots=n, sense_goals=3, sense_robots=2, degree=2,
                       sense_free_goals=True, **kw)


def test_seated_robot_keeps_its_goal_and_others_skip_it():
    n = 10
    pos, goals = layout(n)
    nb = neighbourhoods(config(n), pos[None], goals[None], np.zeros((1, 0, 2)))
    seated = np.arange(n // 2)
    assert np.array_equal(nb.goal_idx[0, seated, 0], seated)  # own goal first
    taken = set(seated.tolist())
    for i in range(n):
        others = taken - {i}
        assert not others & set(nb.goal_idx[0, i].tolist()), i
    # the plain sensing does see the taken goals
    plain = neighbourhoods(config(n).replace(sense_free_goals=False), pos[None], goals[None],
                           np.zeros((1, 0, 2)))
    assert (plain.goal_dist <= nb.goal_dist + 1e-12).all()


def test_tree_path_matches_dense_path(monkeypatch):
    n = 40
    pos, goals = layout(n, seed=3)
    cfg = config(n)
    dense = neighbourhoods(cfg, pos[None], goals[None], np.zeros((1, 0, 2)))
    monkeypatch.setattr(observation, "DENSE_MAX", 4)
    tree = neighbourhoods(cfg, pos[None], goals[None], np.zeros((1, 0, 2)))
    np.testing.assert_array_equal(dense.goal_idx, tree.goal_idx)
    np.testing.assert_allclose(dense.goal_dist, tree.goal_dist)


@pytest.mark.parametrize("tree", [False, True])
def test_empty_slots_are_masked_not_nan(monkeypatch, tree):
    if tree:  # the KD-tree path, where fewer free goals than slots takes its own branch
        monkeypatch.setattr(observation, "DENSE_MAX", 1)
    n = 3
    goals = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    pos = goals + [0.0, 0.01]            # every goal taken; each robot sees only its own
    cfg = config(n, sense_clip=2.5)
    obs = observe(cfg, pos[None], np.zeros((1, n, 2)), goals[None], np.zeros((1, 0, 2)))
    assert np.isfinite(obs["features"]).all()
    np.testing.assert_array_equal(obs["goals_mask"][0], [[1, 0, 0]] * 3)
    assert np.abs(obs["goals"][0, :, 1:]).max() == 0.0


def test_layout_records_free_goals_only_when_set():
    assert "free_goals" not in ObservationLayout.from_config(WorldConfig()).to_dict()
    assert ObservationLayout.from_config(config(5)).to_dict()["free_goals"] == 1


@pytest.mark.parametrize("goals_name", ["grid", "random"])
def test_local_greedy_covers_a_small_swarm(goals_name):
    cfg = config(12, episode_steps=120).replace(goals={"name": goals_name})
    rec = rollout(lambda obs, world: local_greedy_controller(world), cfg, episodes=2, seed=1)
    assert min(r["coverage"] for r in rec) >= 0.9



def test_local_greedy_vo_keeps_a_crowd_apart():
    """The VO-filtered expert covers a 30-robot block -> word layout as the plain rule does,
    without the plain rule's contacts (28 onsets, 73 % of robots touched)."""
    from gpg_mujoco.studies import transfer

    cells = {m: transfer.transfer_cell({"formation": "word", "n_robots": 30, "method": m,
                                        "seed": 0, "crossings": 2.0})
             for m in ("local_greedy", "local_greedy_vo")}
    assert cells["local_greedy"]["collisions"] >= 10
    assert cells["local_greedy_vo"]["coverage"] == 1.0
    assert cells["local_greedy_vo"]["collisions"] <= 1
