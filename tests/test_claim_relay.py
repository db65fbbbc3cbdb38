"""The relay of goal claims (`claim_reach = "relay"`): claims heard hop by hop, RATE per step."""

from __future__ import annotations

import numpy as np
import pytest

from gpg_mujoco.sim.claims import _neighbours, claims
from gpg_mujoco.sim.config import ConfigError, WorldConfig
from gpg_mujoco.sim.relay import DEPTH, MAX_ROBOTS, RATE, ClaimRelay
from gpg_mujoco.sim.world import DiskWorld
from tests.test_local_matching import file_behind_row


def test_a_claim_is_heard_as_many_steps_late_as_its_hops_take():
    # a line of 21 robots, each listening to its two nearest: robot 10 hears at step s the
    # claim robot 10 +- h made at step s - ceil(h / RATE) (its distance then tells which);
    # robot 0 changes its claim every step, so none of its claims lasts its journey
    n = 21
    pos = np.stack([np.arange(n, dtype=float), np.zeros(n)], axis=1)
    graph = _neighbours(pos, 3)
    relay = ClaimRelay(n)
    steps = 30
    for s in range(steps):
        relay.heard(s)
        relay.record(s, np.r_[100 + s, np.arange(1, n)], np.full(n, float(s)), graph)
    goal, dist = relay.heard(steps)
    for h in range(1, 10):
        late = -(-h // RATE)
        for i in (10 - h, 10 + h):
            assert goal[10, i] == i and dist[10, i] == steps - late
    assert goal[10, 0] == -1 and goal[1, 0] == -1 and np.isinf(dist[10, 0])
    # recording a step again replaces its record; the relay does not run backwards
    relay.record(steps, np.zeros(n), np.zeros(n), graph)
    relay.record(steps, np.arange(n), np.full(n, -1.0), graph)
    assert (relay.heard(steps + 1)[1][10, 9:12] == -1).all()
    with pytest.raises(ValueError, match="forward"):
        relay.heard(steps - 1)
    # a robot no one relays to is never heard of; claims older than DEPTH are forgotten
    lonely = np.concatenate([pos, [[1000.0, 0.0]]])
    relay = ClaimRelay(n + 1)
    for s in range(DEPTH + 5):
        relay.record(s, np.arange(n + 1), np.zeros(n + 1), _neighbours(lonely, 3)[:, :1])
    goal, _ = relay.heard(DEPTH + 5)
    assert (goal[0, 1:] == -1).all() and goal[0, 0] == 0


def test_relay_sends_a_file_behind_a_claimed_row_on_as_the_claims_arrive():
    # the file of 12 robots behind a row of 6 goals (6 more 60 m on), each robot seeing 3
    # goals and its nearest robot: within two hops the back of the file never learns that
    # the front claims the near goals and no robot goes on. Through the relay nothing is heard
    # at first (the claims are the two hops'); once the front's claims have lasted their
    # journey to the back, the near row is claimed and the back goes on to the far goals
    pos, goals = file_behind_row()
    kw = {"cost": "squared", "rounds": 8}
    hops = claims(pos, goals, 0.1, 3, 1, reach="two_hops", **kw)
    assert len(np.unique(hops)) <= 4 and (hops < 6).all()
    relay = ClaimRelay(12)
    for s in range(16):
        out = claims(pos, goals, 0.1, 3, 1, reach="relay", relay=relay, step=s, **kw)
        if s < 2:
            assert out.tolist() == hops.tolist()
    assert set(range(6)) <= set(out.tolist())
    assert len(np.unique(out)) >= 10 and (out >= 6).sum() >= 4


def test_relay_option_is_checked_and_runs_in_the_world_independent_of_batching():
    with pytest.raises(ValueError, match="relay"):
        claims(*file_behind_row(), 0.1, 3, 1, reach="relay")
    with pytest.raises(ValueError, match="relay"):
        claims(*file_behind_row(), 0.1, 3, 1, relay=ClaimRelay(12))
    with pytest.raises(ValueError, match=r"n in \[1, "):
        ClaimRelay(MAX_ROBOTS + 1)
    with pytest.raises(ConfigError, match="claim_reach"):
        WorldConfig(n_robots=MAX_ROBOTS + 1, sense_goals=2, sense_free_goals=True,
                    goal_claims=4, claim_reach="relay")
    pos, goals = file_behind_row()
    cfg = WorldConfig(n_robots=12, sense_goals=3, sense_robots=1, degree=1,
                      sense_free_goals=True, min_goal_separation=0.29, goal_claims=3,
                      claim_cost="squared", claim_rounds=8, claim_reach="relay")
    firsts = []
    for batch in (1, 2):
        world = DiskWorld(cfg, batch_size=batch, goals=goals, starts=pos)
        for _ in range(2):                      # the relay starts afresh at each reset
            obs = world.reset()
            for _ in range(12):
                obs = world.step(np.zeros((batch, 12, 2))).observation
            firsts.append(obs["goals"][:, :, 0])
    for other in firsts[1:]:
        np.testing.assert_array_equal(other[0], firsts[0][0])
    np.testing.assert_array_equal(firsts[-1][1], firsts[0][0])
    assert (firsts[0][0][6:, 0] > 50).sum() >= 4       # the back of the file goes on
