"""`local_matching`: each robot takes its goal from a greedy matching of its own neighbourhood."""

from __future__ import annotations

import numpy as np
import pytest

from gpg_mujoco.baselines.experts import greedy_assignment
from gpg_mujoco.controllers import make_controller
from gpg_mujoco.controllers.scripted import (
    local_matching_controller,
    local_matching_targets,
    nearest_free_goals,
)
from gpg_mujoco.evaluation import rollout
from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.world import DiskWorld


def jittered_grid(rows: int, cols: int, spacing: float, origin: tuple[float, float],
                  rng: np.random.Generator) -> np.ndarray:
    grid = np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), -1).reshape(-1, 2)
    return origin + spacing * (grid + rng.uniform(-0.2, 0.2, size=grid.shape))


def world_at(pos: np.ndarray, goals: np.ndarray) -> DiskWorld:
    cfg = WorldConfig(n_robots=len(pos), sense_goals=3, sense_robots=2, degree=2,
                      sense_free_goals=True)
    world = DiskWorld(cfg, batch_size=1, goals=goals, starts=pos)
    world.reset()
    return world


def test_whole_swarm_in_view_gives_the_global_greedy_matching():
    rng = np.random.default_rng(0)
    pos = jittered_grid(3, 4, 0.6, (0.0, 0.0), rng)
    goals = jittered_grid(3, 4, 0.9, (1.0, 3.0), rng)
    world = world_at(pos, goals)
    target = local_matching_targets(world, sense_goals=12, sense_robots=11)
    phi = greedy_assignment(world.positions[0], goals)
    np.testing.assert_allclose(target[0], goals[phi])


def test_a_crowd_spreads_over_the_goals_instead_of_rushing_the_nearest():
    # six robots side by side below a row of six goals: the nearest-free-goal rule sends
    # several at the same goal, the local matching gives each its own
    pos = np.stack([np.arange(6) * 0.3, np.zeros(6)], axis=1)
    goals = np.stack([1.0 + np.arange(6) * 0.6, np.full(6, 3.0)], axis=1)
    world = world_at(pos, goals)
    nearest, _ = nearest_free_goals(world)
    assert len({tuple(g) for g in nearest[0].round(6)}) < 6
    target = local_matching_targets(world, sense_goals=6, sense_robots=5)
    assert len({tuple(g) for g in target[0].round(6)}) == 6


def test_a_robot_on_a_goal_keeps_it_and_others_do_not_take_it():
    pos = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]])
    goals = np.array([[0.0, 0.0], [0.0, 2.0], [3.0, 3.0]])
    world = world_at(pos, goals)
    target = local_matching_targets(world, sense_goals=3, sense_robots=2)[0]
    np.testing.assert_allclose(target[0], goals[0])
    assert {tuple(t) for t in target[1:]} == {tuple(goals[1]), tuple(goals[2])}


def test_decentralised_robots_beyond_the_neighbourhood_do_not_matter():
    rng = np.random.default_rng(1)
    pos = jittered_grid(2, 4, 0.6, (0.0, 0.0), rng)
    goals = jittered_grid(2, 4, 0.6, (0.0, 2.5), rng)
    far_pos, far_goals = pos.copy(), goals.copy()
    far_pos[-1] = [60.0, 60.0]   # robot 7 and goal 7 move far away
    far_goals[-1] = [-60.0, 60.0]
    kw = {"sense_goals": 3, "sense_robots": 3}
    near = local_matching_targets(world_at(pos, goals), **kw)[0]
    moved = local_matching_targets(world_at(far_pos, far_goals), **kw)[0]
    checked = 0
    for i in range(7):  # a robot whose neighbourhood held neither robot 7 nor goal 7
        d_r = np.linalg.norm(pos - pos[i], axis=1)
        d_g = np.linalg.norm(goals - pos[i], axis=1)
        sees_robot = d_r[7] <= np.sort(d_r)[3]
        sees_goal = d_g[7] <= np.sort(d_g)[2]
        if sees_robot or sees_goal:
            continue
        # robot i's matching uses only the distances among what robot i senses
        np.testing.assert_allclose(near[i], moved[i])
        checked += 1
    assert checked >= 2


@pytest.mark.parametrize("kwargs, name", [({"unmatched": "nearest"}, "unmatched"),
                                          ({"sense_goals": 0}, "sense_goals"),
                                          ({"sense_robots": 1.5}, "sense_robots")])
def test_bad_options_name_the_parameter(kwargs, name):
    world = world_at(np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]]), np.ones((3, 2)) *
                     np.arange(3)[:, None] + [1.0, 0.0])
    with pytest.raises(ValueError, match=name):
        local_matching_controller(world, **kwargs)


def test_covers_a_block_start_faster_than_the_nearest_free_goal_rule():
    from gpg_mujoco.studies.transfer import base_config, episode_steps, layout

    base = base_config("curve", 40, None)
    goals, starts = layout("curve", 40, 0, base)
    cfg = base.replace(episode_steps=episode_steps(goals, starts, base, 4.0))
    times = {}
    for method in ("local_greedy", "local_matching"):
        rec = rollout(make_controller(method), cfg, episodes=1, seed=0, batch_size=1,
                      goals=goals, starts=starts)[0]
        assert rec["coverage"] == 1.0
        times[method] = rec["time_to_95"]
    assert times["local_matching"] < 0.9 * times["local_greedy"], times


def claims_config(n: int, **kw) -> WorldConfig:
    return WorldConfig(n_robots=n, sense_goals=4, sense_robots=3, degree=3,
                       sense_free_goals=True, goal_claims=8, **kw)


def block_layout(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    pos = jittered_grid(side, side, 0.4, (0.0, 0.0), rng)[:n]
    goals = np.stack([np.linspace(-4, 8, n), 5 + 0.5 * np.sin(np.arange(n))], axis=1)
    pos[: n // 4] = goals[: n // 4] + 0.02   # a quarter already on their goals
    return pos, goals


@pytest.mark.parametrize("tree", [False, True])
def test_goal_claims_put_the_claimed_goal_first(monkeypatch, tree):
    from gpg_mujoco.sim import observation
    from gpg_mujoco.sim.claims import claims
    from gpg_mujoco.sim.observation import neighbourhoods

    if tree:
        monkeypatch.setattr(observation, "DENSE_MAX", 4)
    n = 30
    pos, goals = block_layout(n, 0)
    cfg = claims_config(n)
    nb = neighbourhoods(cfg, pos[None], goals[None], np.zeros((1, 0, 2)))
    plain = neighbourhoods(cfg.replace(goal_claims=0), pos[None], goals[None],
                           np.zeros((1, 0, 2)))
    mine = claims(pos, goals, cfg.goal_radius, 8, 8)
    np.testing.assert_array_equal(nb.goal_idx[0, :, 0], mine)
    np.testing.assert_allclose(nb.goal_dist[0, :, 0],
                               np.linalg.norm(goals[mine] - pos, axis=1))
    moved = 0
    for i in range(n):
        row, base = nb.goal_idx[0, i].tolist(), plain.goal_idx[0, i].tolist()
        assert len(set(row)) == len(row)                  # no goal twice
        rest = [g for g in base if g != mine[i]]
        assert row[1:] == rest[:len(row) - 1]             # the others by distance
        moved += row[0] != base[0]
    assert moved >= 5   # the claims do reorder a crowd's goals


def test_goal_claims_match_the_local_matching_rule():
    n = 30
    pos, goals = block_layout(n, 1)
    cfg = claims_config(n)
    world = DiskWorld(cfg, batch_size=1, goals=goals, starts=pos)
    obs = world.reset()
    target = local_matching_targets(world, sense_goals=8, sense_robots=8)[0]
    rel = target - world.positions[0]
    clip = np.minimum(1.0, cfg.sense_clip / np.linalg.norm(rel, axis=1)) if cfg.sense_clip \
        else np.ones(n)
    np.testing.assert_allclose(obs["goals"][0, :, 0], rel * clip[:, None], atol=1e-12)


@pytest.mark.parametrize("kw, name", [({"goal_claims": -1}, "goal_claims"),
                                      ({"goal_claims": 2.5}, "goal_claims"),
                                      ({"goal_claims": 4, "sense_free_goals": False},
                                       "sense_free_goals")])
def test_goal_claims_bad_values_name_the_parameter(kw, name):
    from gpg_mujoco.sim.config import ConfigError

    with pytest.raises(ConfigError, match=name):
        WorldConfig(n_robots=5, sense_goals=2, **{"sense_free_goals": True, **kw})


def test_squared_cost_sends_the_front_of_a_file_deepest():
    # two robots in file behind each other, two goals ahead on the same line: closest pair
    # first seats the front robot on the near goal, in the back robot's way; CAPT's cost
    # sends the front robot on to the far goal, so neither path crosses a seated robot
    from gpg_mujoco.sim.claims import claims

    pos = np.array([[0.0, 0.0], [0.0, 1.0]])
    goals = np.array([[0.0, 2.0], [0.0, 3.0]])
    greedy = claims(pos, goals, 0.15, 2, 1, cost="greedy")
    squared = claims(pos, goals, 0.15, 2, 1, cost="squared")
    assert greedy.tolist() == [1, 0]
    assert squared.tolist() == [0, 1]


def test_squared_cost_with_the_whole_swarm_in_view_is_the_optimal_assignment():
    from scipy.optimize import linear_sum_assignment

    from gpg_mujoco.sim.claims import claims

    rng = np.random.default_rng(3)
    pos = jittered_grid(3, 4, 0.6, (0.0, 0.0), rng)
    goals = jittered_grid(3, 4, 0.9, (1.0, 3.0), rng)
    mine = claims(pos, goals, 0.15, 12, 11, cost="squared")
    rows, cols = linear_sum_assignment(((pos[:, None] - goals[None]) ** 2).sum(-1))
    np.testing.assert_array_equal(mine[rows], cols)


def test_a_robot_passing_through_a_goal_at_speed_does_not_keep_it():
    # the front robot of a file crosses the near goal on its way: being on it seats it there
    # and sends the back robot past it to the far goal; with seat_speed only a robot that has
    # stopped keeps its goal, and the squared cost sends the front robot on, as CAPT would
    from gpg_mujoco.sim.claims import claims

    pos = np.array([[0.0, 0.0], [0.0, -1.0]])
    goals = np.array([[0.0, 0.05], [0.0, 1.0]])
    kw = {"cost": "squared"}
    fast, slow = np.array([1.0, 1.0]), np.array([0.1, 1.0])
    assert claims(pos, goals, 0.15, 2, 1, **kw).tolist() == [0, 1]
    assert claims(pos, goals, 0.15, 2, 1, speeds=fast, seat_speed=0.5, **kw).tolist() == [1, 0]
    assert claims(pos, goals, 0.15, 2, 1, speeds=slow, seat_speed=0.5, **kw).tolist() == [0, 1]


def test_seat_speed_reaches_the_observation_from_the_robots_velocities():
    # the same file in a world: the observation's first goal slot is the claim, which reads
    # the robots' speeds there; the scripted rule with the same seat_speed agrees
    pos = np.array([[0.0, 0.0], [0.0, -1.0]])
    goals = np.array([[0.0, 0.05], [0.0, 1.0]])
    kw = {"n_robots": 2, "sense_goals": 2, "sense_robots": 1, "degree": 1,
          "sense_free_goals": True, "dynamics": "single_integrator", "goal_claims": 2,
          "claim_cost": "squared", "claim_seat_speed": 0.5}
    for speed, first in ((1.0, 1), (0.0, 0)):
        world = DiskWorld(WorldConfig(**kw), batch_size=1, goals=goals, starts=pos)
        world.reset()
        world._qvel[0] = [[0.0, speed], [0.0, 1.0]]
        world.reset_contacts()
        obs = world.observation
        np.testing.assert_allclose(obs["goals"][0, 0, 0], goals[first] - pos[0], atol=1e-12)
        target = local_matching_targets(world, 2, 1, cost="squared", seat_speed=0.5)[0]
        np.testing.assert_allclose(target[0], goals[first])
    with pytest.raises(ValueError, match="velocities"):
        from gpg_mujoco.sim.observation import neighbourhoods

        neighbourhoods(WorldConfig(**kw), pos[None], goals[None], np.zeros((1, 0, 2)))


def ringed_goal() -> tuple[np.ndarray, np.ndarray]:
    """Seven goals of a hexagonal cluster (0.3 m apart), six ring robots seated on them and
    one robot outside, beyond ring goal 1; the centre goal 0 is free."""
    angles = np.arange(6) * np.pi / 3
    goals = np.vstack([[0.0, 0.0], 0.3 * np.stack([np.cos(angles), np.sin(angles)], 1)])
    pos = np.vstack([goals[1:], [[0.75, 0.02]]])
    return pos, goals


def test_hand_off_moves_the_seated_robot_in_the_way_into_a_ringed_goal():
    from gpg_mujoco.sim.claims import claims

    pos, goals = ringed_goal()
    kw = {"sense_goals": 7, "sense_robots": 6, "cost": "squared"}
    plain = claims(pos, goals, 0.15, **kw)
    assert plain[6] == 0 and plain[:6].tolist() == [1, 2, 3, 4, 5, 6]
    handed = claims(pos, goals, 0.15, hand_off=0.5, clearance=0.2, **kw)
    # the ring robot on goal 1, first on the outside robot's line to the centre, moves in
    assert handed[0] == 0 and handed[1:6].tolist() == [2, 3, 4, 5, 6]
    # out of reach: no hand-off
    far = claims(pos, goals, 0.15, hand_off=0.25, clearance=0.2, **kw)
    np.testing.assert_array_equal(far, plain)


def test_hand_off_fills_a_ringed_goal_without_pushing_through_the_ring():
    # the scripted rule on the ringed cluster: without hand-off the outside robot can only
    # shove its way through the ring to the centre; with it the ring robot steps in and the
    # outsider takes the goal it left, touching no one
    pos, goals = ringed_goal()
    cfg = WorldConfig(n_robots=7, sense_goals=3, sense_robots=2, degree=2,
                      sense_free_goals=True, min_goal_separation=0.29, episode_steps=200)
    runs = {}
    for name, ctrl in (("plain", lambda obs, w: local_matching_controller(w, cost="squared")),
                       ("hand_off", make_controller("local_assignment"))):
        runs[name] = rollout(ctrl, cfg, episodes=1, seed=0, batch_size=1, goals=goals,
                             starts=pos)[0]
    assert runs["hand_off"]["strict_success"] and runs["hand_off"]["collisions"] == 0
    assert runs["plain"]["collisions"] > 0
    assert runs["hand_off"]["time_to_95"] < 0.5 * runs["plain"]["time_to_95"]


def test_hand_off_moves_one_seated_robot_per_goal():
    # two outsiders on opposite sides of the ring both claim the ringed centre, each blocked
    # by a different ring robot: only one ring robot moves in, the other keeps its seat
    from gpg_mujoco.sim.claims import claims

    pos, goals = ringed_goal()
    pos = np.vstack([pos, [[-0.75, -0.02]]])          # a second outsider, beyond ring goal 4
    mine = claims(pos, goals, 0.15, 7, 6, cost="squared", hand_off=0.5, clearance=0.2)
    assert mine[6] == 0 and mine[7] == 0               # both outsiders claim the centre
    ring = mine[:6]
    assert (ring == 0).sum() == 1                       # one hand-off for the goal
    moved = int(np.flatnonzero(ring == 0)[0])
    assert moved in (0, 3)                              # the ring robot on goal 1 or on goal 4
    keep = [i for i in range(6) if i != moved]
    np.testing.assert_array_equal(ring[keep], np.array(keep) + 1)


@pytest.mark.parametrize("unmatched, left_over", [("far", 1), ("near", 0)])
def test_squared_cost_left_over_robot_takes_the_unmatched_rule(unmatched, left_over):
    # three robots, two goals: the assignment leaves the middle robot over; it heads for the
    # goal farthest from its neighbours' centre ("far") or its nearest ("near")
    from gpg_mujoco.sim.claims import claims

    pos = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    goals = np.array([[0.0, 1.0], [2.5, 1.0]])
    mine = claims(pos, goals, 0.15, 2, 2, unmatched=unmatched, cost="squared")
    assert mine.tolist() == [0, left_over, 1]


@pytest.mark.parametrize("kw, name", [({"claim_cost": "hungarian"}, "claim_cost"),
                                      ({"claim_hand_off": -0.1}, "claim_hand_off"),
                                      ({"claim_hand_off": float("nan")}, "claim_hand_off"),
                                      ({"goal_claims": 0, "claim_cost": "squared"},
                                       "goal_claims"),
                                      ({"claim_rounds": 0}, "claim_rounds"),
                                      ({"claim_rounds": 9}, "claim_rounds"),
                                      ({"claim_rounds": 1.5}, "claim_rounds"),
                                      ({"goal_claims": 0, "claim_rounds": 2}, "goal_claims"),
                                      ({"claim_reach": "all"}, "claim_reach"),
                                      ({"goal_claims": 0, "claim_reach": "swarm"}, "goal_claims"),
                                      ({"claim_seat_speed": -0.5}, "claim_seat_speed"),
                                      ({"claim_seat_speed": float("inf")}, "claim_seat_speed"),
                                      ({"goal_claims": 0, "claim_seat_speed": 0.5},
                                       "goal_claims")])
def test_claim_options_bad_values_name_the_parameter(kw, name):
    from gpg_mujoco.sim.config import ConfigError

    with pytest.raises(ConfigError, match=name):
        WorldConfig(n_robots=5, sense_goals=2, sense_free_goals=True,
                    **{"goal_claims": 4, **kw})


@pytest.mark.parametrize("kwargs, name", [({"cost": "optimal"}, "cost"),
                                          ({"hand_off": -1.0}, "hand_off"),
                                          ({"hand_off": 0.5, "clearance": 0.0}, "clearance"),
                                          ({"rounds": 0}, "rounds"),
                                          ({"seat_speed": -1.0}, "seat_speed"),
                                          ({"seat_speed": 0.5}, "speeds"),
                                          ({"reach": "three_hops"}, "reach")])
def test_claims_bad_arguments_name_the_parameter(kwargs, name):
    from gpg_mujoco.sim.claims import claims

    pos, goals = ringed_goal()
    with pytest.raises(ValueError, match=name):
        claims(pos, goals, 0.15, 4, 4, **kwargs)


def test_squared_claims_with_hand_off_reach_the_observation():
    # the sensing option runs the same rule as the scripted method: on the ringed cluster the
    # ring robot in the outsider's way is shown the ringed goal first, not its own seat
    from gpg_mujoco.controllers.scripted import ASSIGNMENT_CLAIMS

    pos, goals = ringed_goal()
    kw = {"n_robots": 7, "sense_goals": 3, "sense_robots": 2, "degree": 2,
          "sense_free_goals": True, "min_goal_separation": 0.29, "goal_claims": 7}
    cfg = WorldConfig(**kw, claim_cost=ASSIGNMENT_CLAIMS["cost"],
                      claim_hand_off=ASSIGNMENT_CLAIMS["hand_off"],
                      claim_rounds=ASSIGNMENT_CLAIMS["rounds"])
    world = DiskWorld(cfg, batch_size=1, goals=goals, starts=pos)
    obs = world.reset()
    target = local_matching_targets(world, sense_goals=7, sense_robots=7,
                                    **ASSIGNMENT_CLAIMS)[0]
    np.testing.assert_allclose(obs["goals"][0, :, 0], target - world.positions[0], atol=1e-12)
    np.testing.assert_allclose(target[0], goals[0])          # ring robot 0 moves in
    plain = DiskWorld(WorldConfig(**kw, claim_cost="squared"), batch_size=1, goals=goals,
                      starts=pos).reset()
    np.testing.assert_allclose(plain["goals"][0, 0, 0], goals[1] - world.positions[0, 0],
                               atol=1e-12)                   # without: its own seat


def test_claim_rounds_pass_a_shared_claim_to_the_farther_robot():
    # each robot senses one goal, the same one: alone, both claim it; after one exchange the
    # farther robot gives it up for the next free goal, and the nearer keeps it
    from gpg_mujoco.sim.claims import claims

    pos = np.array([[0.0, 0.0], [0.3, 0.0]])
    goals = np.array([[0.0, 1.0], [3.0, 1.0]])
    assert claims(pos, goals, 0.15, 1, 1, cost="squared").tolist() == [0, 0]
    assert claims(pos, goals, 0.15, 1, 1, cost="squared", rounds=2).tolist() == [0, 1]


@pytest.mark.parametrize("sense_robots, gives_up", [(1, False), (2, True)])
def test_claim_rounds_see_a_shared_claim_two_hops_away_not_three(sense_robots, gives_up):
    # a chain with widening gaps: with 1 neighbour each, robot 0 is three hops from robot 3;
    # with 2, robot 3's neighbour robot 1 has robot 0 as a neighbour. Robots 0 and 3 claim the
    # far goal 0, robot 0 the nearer; robot 3 gives it up only when it can hear of robot 0
    from gpg_mujoco.sim.claims import _neighbours, settle_conflicts

    pos = np.array([[0.0, 0.0], [1.0, 0.0], [2.2, 0.0], [3.6, 0.0]])
    goals = np.array([[1.7, 10.0], [1.0, -0.5], [2.2, -0.5], [3.6, -0.5]])
    out = np.array([0, 1, 2, 0])
    changed = settle_conflicts(pos, goals, out, np.arange(4), np.arange(4), 1,
                               _neighbours(pos, sense_robots + 1), "far", "squared")
    assert changed == gives_up
    assert out.tolist() == ([0, 1, 2, 3] if gives_up else [0, 1, 2, 0])


def file_behind_row() -> tuple[np.ndarray, np.ndarray]:
    """A file of 12 robots 1 m apart behind a row of 6 goals, and 6 more goals 60 m on."""
    pos = np.array([[-1.0 * i, 0.0] for i in range(1, 13)])
    goals = np.array([[0.5 * i, 0.0] for i in range(6)] + [[60 + 0.5 * i, 0.0] for i in range(6)])
    return pos, goals


def test_swarm_reach_sends_a_file_behind_a_claimed_row_on_to_the_far_goals():
    # a file of 12 robots, each seeing 3 goals and its nearest robot, behind a row of 6 near
    # goals with 6 more 60 m on: within two hops the back of the file never learns that the
    # front claims every near goal, and several robots keep claiming one goal. Compared over
    # the swarm, the 6 nearest robots keep the near goals and the rest go on, one goal each
    from gpg_mujoco.sim.claims import claims

    pos, goals = file_behind_row()
    hops = claims(pos, goals, 0.1, 3, 1, cost="squared", rounds=8, reach="two_hops")
    swarm = claims(pos, goals, 0.1, 3, 1, cost="squared", rounds=8, reach="swarm")
    assert len(np.unique(hops)) < 12
    assert sorted(swarm.tolist()) == list(range(12))
    assert set(swarm[:6].tolist()) == set(range(6))
    # in one exchange each claimed goal stays with its nearest claimant, and the others move
    # to goals nobody kept: robot 0 alone claims goal 1, robots 1-11 goal 0
    first = claims(pos, goals, 0.1, 3, 1, cost="squared")
    assert first.tolist() == [1] + [0] * 11
    once = claims(pos, goals, 0.1, 3, 1, cost="squared", rounds=2, reach="swarm")
    assert once[:2].tolist() == [1, 0] and not np.isin(once[2:], [0, 1]).any()


def test_claim_reach_reaches_the_observation():
    # the policy's first goal slot shows the claim under claim_reach, as the scripted rule has
    pos, goals = file_behind_row()
    kw = {"n_robots": 12, "sense_goals": 3, "sense_robots": 1, "degree": 1,
          "sense_free_goals": True, "min_goal_separation": 0.29, "goal_claims": 3,
          "claim_cost": "squared", "claim_rounds": 8}
    for reach in ("two_hops", "swarm"):
        world = DiskWorld(WorldConfig(**kw, claim_reach=reach), batch_size=1, goals=goals,
                          starts=pos)
        obs = world.reset()
        target = local_matching_targets(world, sense_goals=3, sense_robots=3, cost="squared",
                                        rounds=8, reach=reach)[0]
        np.testing.assert_allclose(obs["goals"][0, :, 0], target - world.positions[0],
                                   atol=1e-12)
    assert (obs["goals"][0, 6:, 0, 0] > 50).all()   # under "swarm" the back goes on


def test_claim_rounds_spread_a_block_start_over_more_goals():
    # the transfer study's block below a curve: one neighbourhood's assignment leaves most of
    # the block claiming the same few goals; an exchange of claims spreads it further
    from gpg_mujoco.sim.claims import claims
    from gpg_mujoco.studies.transfer import base_config, layout

    cfg = base_config("curve", 100, None)
    goals, starts = layout("curve", 100, 0, cfg)
    kw = {"cost": "squared", "hand_off": 0.5, "clearance": 2 * cfg.robot_radius}
    once = claims(starts, goals, cfg.goal_radius, 32, 32, **kw)
    twice = claims(starts, goals, cfg.goal_radius, 32, 32, rounds=2, **kw)
    assert len(np.unique(twice)) > len(np.unique(once))
    assert np.bincount(twice).max() < np.bincount(once).max()   # the most on one goal


def test_local_assignment_runs_the_shipped_claims_policy_rule():
    # the scripted rule and the shipped policy's sensing are one setting, stated twice
    import json

    from gpg_mujoco.controllers.scripted import ASSIGNMENT_CLAIMS
    from gpg_mujoco.resources import shipped_policy

    meta = json.loads((shipped_policy("transfer_free_goals_claims").parent
                       / "metadata.json").read_text())["task_overrides"]
    assert {"cost": meta["claim_cost"], "hand_off": meta["claim_hand_off"],
            "rounds": meta.get("claim_rounds", 1),
            "seat_speed": meta.get("claim_seat_speed", 0.0)} == ASSIGNMENT_CLAIMS


@pytest.mark.parametrize("cost", ["greedy", "squared"])
def test_claims_are_the_same_in_any_number_of_threads(monkeypatch, cost):
    # a block of 600 below a curve is three chunks of neighbourhoods: threads split them
    from gpg_mujoco.sim import claims as module
    from gpg_mujoco.studies.transfer import base_config, layout

    cfg = base_config("curve", 600, None)
    goals, starts = layout("curve", 600, 0, cfg)
    monkeypatch.setattr(module, "CHUNK", 200)
    kw = {"cost": cost, "hand_off": 0.5, "clearance": 2 * cfg.robot_radius, "rounds": 2}
    runs = {}
    for n in ("1", "3"):
        monkeypatch.setenv("OMP_NUM_THREADS", n)
        runs[n] = module.claims(starts, goals, cfg.goal_radius, 32, 32, **kw)
    assert np.array_equal(runs["1"], runs["3"])
    assert len(np.unique(runs["1"])) > 32     # more than one neighbourhood's worth of goals
    for bad in ("0", "two"):
        monkeypatch.setenv("OMP_NUM_THREADS", bad)
        with pytest.raises(ValueError, match="OMP_NUM_THREADS must be an integer >= 1"):
            module.claims(starts, goals, cfg.goal_radius, 32, 32, **kw)
