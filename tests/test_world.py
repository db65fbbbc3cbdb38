"""The batched disk world: physics, observations, reward, collisions, errors, determinism."""

import time

import numpy as np
import pytest

from gpg_mujoco.sim import contacts as ct
from gpg_mujoco.sim import observation as obs_mod
from gpg_mujoco.sim import reward as rw
from gpg_mujoco.sim.config import ConfigError, WorldConfig
from gpg_mujoco.sim.world import DiskWorld, servo_lag


def cfg(**kw) -> WorldConfig:
    base = dict(n_robots=3, sense_robots=2, sense_goals=2, degree=2, episode_steps=50)
    base.update(kw)
    return WorldConfig(**base)


def test_coverage_reward_matches_eq2_on_hand_configuration():
    goals = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])
    robots = np.array([[[0.1, 0.0], [0.14, 0.0], [0.5, 0.5]]])  # two near goal 0, none else
    assert rw.coverage_reward(goals, robots, 0.15).tolist() == [1]
    robots = np.array([[[0.0, 0.0], [1.0, 0.149], [0.0, 1.151]]])
    assert rw.coverage_reward(goals, robots, 0.15).tolist() == [2]  # within R counts, beyond not
    robots = goals.copy()
    assert rw.coverage_reward(goals, robots, 0.15).tolist() == [3]


def test_world_reward_counts_covered_goals_and_success():
    goals = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]])
    starts = np.array([[0.05, 0.0], [2.0, 0.1], [-1.0, -1.0]])
    w = DiskWorld(cfg(), goals=goals, starts=starts)
    w.reset()
    res = w.step(np.zeros((1, 3, 2)))
    assert res.reward.tolist() == [2.0]
    assert res.info["coverage"][0] == pytest.approx(2 / 3)
    assert not res.info["success"][0]
    w2 = DiskWorld(cfg(), goals=goals, starts=goals + 0.01)
    w2.reset()
    res = w2.step(np.zeros((1, 3, 2)))
    assert res.reward.tolist() == [3.0] and res.info["success"][0]


def test_shaped_reward_definition():
    goals = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]])
    starts = np.array([[1.0, 0.0], [3.0, 0.0], [0.0, 0.0]])  # nearest dists 0, 0, 3 -> mean 1
    w = DiskWorld(cfg(reward="shaped", collision_penalty=2.0), goals=goals, starts=starts)
    w.reset()
    res = w.step(np.zeros((1, 3, 2)))
    assert res.reward[0] == pytest.approx(-1.0, abs=1e-6)
    assert res.info["coverage_reward"][0] == 2.0  # eq. (2) is still reported


def test_push_into_neighbours_charges_only_driving_into_a_near_neighbour():
    # Robot 0 at the origin, robot 1 to its right with a 0.05 m surface gap (radius 0.1),
    # robot 2 far above. Margin 0.1: closeness to robot 1 is 1 - 0.05 / 0.1 = 0.5.
    c = cfg(push_margin=0.1)
    pos = np.array([[[0.0, 0.0], [0.25, 0.0], [0.0, 3.0]]])
    obs = obs_mod.observe(c, pos, np.zeros_like(pos), pos + 10.0, np.zeros((1, 0, 2)))
    for action, want in (([1.0, 0.0], 0.5),        # straight at robot 1
                         ([0.6, 0.8], 0.5 * 0.6),  # partly at it
                         ([0.0, -1.0], 0.0),       # sliding past
                         ([-1.0, 0.0], 0.0),       # backing off
                         ([0.0, 0.0], 0.0)):       # holding still
        a = np.zeros((1, 3, 2))
        a[0, 0] = action
        push = rw.push_into_neighbours(obs, a, c)
        assert push[0, 0] == pytest.approx(want)
        assert push[0, 2] == 0.0  # robot 2 sees nobody near
    # Robot 1 driving back into robot 0 is charged the same; beyond the margin, nothing.
    a = np.zeros((1, 3, 2))
    a[0, 1] = [-1.0, 0.0]
    assert rw.push_into_neighbours(obs, a, c)[0, 1] == pytest.approx(0.5)
    assert rw.push_into_neighbours(obs, a, cfg(push_margin=0.04))[0, 1] == 0.0
    # In contact (gap <= 0) the closeness is 1, not more.
    touching = np.array([[[0.0, 0.0], [0.19, 0.0], [0.0, 3.0]]])
    obs = obs_mod.observe(c, touching, np.zeros_like(pos), pos + 10.0, np.zeros((1, 0, 2)))
    assert rw.push_into_neighbours(obs, a, c)[0, 1] == pytest.approx(1.0)


def test_push_headway_charges_a_collision_course_by_its_time_to_contact():
    # Robot 1 sits 0.05 m (surface gap) right of robot 0. A fixed 0.05 m margin charges
    # nothing there; a 0.1 s headway charges 1 - t / 0.1 for a contact t seconds ahead.
    pos = np.array([[[0.0, 0.0], [0.25, 0.0], [0.0, 3.0]]])
    fixed = cfg(push_margin=0.05, sense_robot_velocities=True)
    timed = fixed.replace(push_headway=0.1)

    def push(action, vel_1=(0.0, 0.0), c=timed):
        vel = np.zeros_like(pos)
        vel[0, 1] = vel_1
        obs = obs_mod.observe(c, pos, vel, pos + 10.0, np.zeros((1, 0, 2)))
        a = np.zeros((1, 3, 2))
        a[0, 0] = action
        return rw.push_into_neighbours(obs, a, c)[0, 0]

    assert timed.max_speed == 1.0
    assert push([1.0, 0.0]) == pytest.approx(0.5)            # contact in 0.05 s
    assert push([1.0, 0.0], c=fixed) == pytest.approx(0.0, abs=1e-12)
    assert push([0.5, 0.0]) == pytest.approx(0.0, abs=1e-12)  # in 0.1 s: at the horizon
    assert push([0.0, 1.0]) == 0.0                            # passing by
    assert push([0.6, 0.8]) == pytest.approx(0.0, abs=1e-12)  # grazing it, 0.15 s ahead
    assert push([-1.0, 0.0]) == 0.0                           # backing off
    # Robot 1 moving away as fast as robot 0 follows: never closer, nothing charged.
    assert push([1.0, 0.0], vel_1=(1.0, 0.0)) == pytest.approx(0.0, abs=1e-12)
    # Robot 1 coming head on at 0.5 m/s: closing at 1.5 m/s, contact in 1/30 s.
    assert push([1.0, 0.0], vel_1=(-0.5, 0.0)) == pytest.approx(1.0 - 1.0 / 3.0)
    # push_moving_speed: only neighbours at least that fast are charged by the headway.
    moving_only = timed.replace(push_moving_speed=0.2)
    assert push([1.0, 0.0], c=moving_only) == pytest.approx(0.0, abs=1e-12)  # robot 1 rests
    assert push([1.0, 0.0], vel_1=(-0.5, 0.0), c=moving_only) == pytest.approx(2.0 / 3.0)
    with pytest.raises(ConfigError, match="push_moving_speed must be a finite number >= 0"):
        cfg(push_moving_speed=float("nan"))
    with pytest.raises(ConfigError, match="push_headway must be a finite number >= 0"):
        cfg(push_headway=-0.1, sense_robot_velocities=True)
    with pytest.raises(ConfigError, match="push_headway reads the action as a velocity"):
        cfg(push_headway=0.1, sense_robot_velocities=True, dynamics="point_mass")
    with pytest.raises(ConfigError, match="push_headway needs the neighbours' velocities"):
        cfg(push_headway=0.1)


def test_time_to_contact_of_two_disks():
    rel = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.1, 0.0], [1.0, 0.0]])
    closing = np.array([[2.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, 0.0], [1.0, 1.0]])
    t = rw.time_to_contact(rel, closing, 0.2)
    assert t[0] == pytest.approx(0.4)     # head on: (1 - 0.2) / 2
    assert t[1] == np.inf                 # sideways: the gap never closes
    assert t[2] == np.inf                 # moving apart
    assert t[3] == 0.0                    # already overlapping
    # At 45 degrees the closest approach is 1 / sqrt(2) > 0.2: a miss.
    assert t[4] == np.inf


def test_world_charges_push_penalty_in_the_shaped_reward():
    goals = np.array([[0.0, 3.0], [3.0, 3.0], [-3.0, 3.0]])
    starts = np.array([[0.0, 0.0], [0.25, 0.0], [-2.0, -2.0]])
    actions = np.zeros((1, 3, 2))
    actions[0, 0] = [2.0, 0.0]  # saturates to norm 1, straight at robot 1
    rewards = {}
    for penalty in (0.0, 3.0):
        w = DiskWorld(cfg(reward="shaped", push_penalty=penalty), goals=goals, starts=starts)
        w.reset()
        res = w.step(actions)
        rewards[penalty] = res.reward[0]
        assert ("push_per_robot" in res.info) == (penalty > 0)
    assert res.info["push_per_robot"][0].tolist() == pytest.approx([0.5, 0.0, 0.0])
    assert rewards[0.0] - rewards[3.0] == pytest.approx(3.0 * 0.5)
    # The coverage reward (eq. 2) is never charged.
    w = DiskWorld(cfg(push_penalty=3.0), goals=goals, starts=starts)
    w.reset()
    assert "push_per_robot" not in w.step(actions).info


def test_difference_reward_hand_example_and_alignment():
    goals = np.array([[[0.0, 0.0], [4.0, 0.0]]])
    robots = np.array([[[0.0, 1.0], [0.0, 3.0], [4.0, 0.5]]])
    d = rw.difference_reward(goals, robots)[0]
    # goal 0: robot 0 at 1, runner-up robot 1 at 3; goal 1: robot 2 at 0.5, runner-up robot 0
    assert d.tolist() == pytest.approx([(3 - 1) / 2, 0.0, (np.sqrt(17) - 0.5) / 2])
    # robot i moves its share exactly as much as the team's reward (r_{-i} ignores robot i)
    team = lambda p: -rw.nearest_robot_distance(goals, p).mean()  # noqa: E731
    moved = robots.copy()
    moved[0, 0] += (0.1, -0.2)
    assert (rw.difference_reward(goals, moved)[0, 0] - d[0]) == pytest.approx(
        team(moved) - team(robots))
    with pytest.raises(ValueError, match="n_robots >= 2"):
        rw.difference_reward(goals, robots[:, :1])


def test_free_goal_progress_credits_the_queued_robot():
    """A robot seated on goal 0 sits 0.6 m from the free goal 1; a robot queued 2 m behind
    it gets nothing from the difference reward, while its progress share counts its distance
    to goal 1, the nearest goal no other robot occupies."""
    goals = np.array([[[0.0, 0.0], [0.6, 0.0], [5.0, 0.0]]])
    robots = np.array([[[0.05, 0.0], [2.6, 0.0], [5.0, 1.0]]])  # seated, queued, unseated
    assert rw.difference_reward(goals, robots)[0, 1] == 0.0
    share = rw.free_goal_progress(goals, robots, goal_radius=0.15, cap=2.5)[0]
    # robot 0 its own goal (0.05); robot 1 goal 1 (2.0: goal 0 is taken); robot 2 goal 2
    assert share.tolist() == pytest.approx([-0.05 / 3, -2.0 / 3, -1.0 / 3])
    closer = robots.copy()
    closer[0, 1, 0] -= 0.5
    assert rw.free_goal_progress(goals, closer, 0.15, 2.5)[0, 1] == pytest.approx(-1.5 / 3)
    seated = robots.copy()
    seated[0, 1] = (0.62, 0.0)  # on goal 1 now: as good as it gets, no gain from hovering
    assert rw.free_goal_progress(goals, seated, 0.15, 2.5)[0, 1] == pytest.approx(-0.02 / 3)
    assert rw.free_goal_progress(goals, robots, 0.15, 1.5)[0].tolist() == pytest.approx(
        [-0.05 / 3, -1.5 / 3, -1.0 / 3])  # capped
    with pytest.raises(ValueError, match="cap"):
        rw.free_goal_progress(goals, robots, 0.15, 0.0)


@pytest.mark.parametrize("dense_max", [128, 1])  # dense contacts, then KD-tree pair codes
def test_collision_onsets_counted_once_per_contact(monkeypatch, dense_max):
    monkeypatch.setattr(obs_mod, "DENSE_MAX", dense_max)
    monkeypatch.setattr(ct, "DENSE_MAX", dense_max)
    goals = np.array([[5.0, 0.0], [-5.0, 0.0], [0.0, 5.0]])
    starts = np.array([[-0.5, 0.0], [0.5, 0.0], [0.0, -3.0]])
    w = DiskWorld(cfg(), goals=goals, starts=starts)
    w.reset()
    push = np.array([[[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0]]])
    total, per_robot = 0, np.zeros((1, 3), dtype=int)
    for _ in range(30):  # pushing into each other: one onset, then sustained contact
        res = w.step(push)
        total += int(res.info["collisions"][0])
        per_robot += res.info["collisions_per_robot"]
    assert total == 1
    assert res.info["episode_collisions"][0] == 1
    assert per_robot.tolist() == [[1, 1, 0]]  # the onset counts for both robots in it
    pos = w.positions[0]
    assert np.linalg.norm(pos[0] - pos[1]) > 0.15  # MuJoCo contact keeps the disks apart
    for _ in range(10):  # separate, then meet again: a second onset
        w.step(-push)
    for _ in range(20):
        res = w.step(push)
        total += int(res.info["collisions"][0])
    assert total == 2
    assert res.info["episode_collided_pairs"][0] == 1  # the same pair both times
    climb = push + np.array([[[0.0, 0.0], [0.0, 0.0], [0.0, 1.0]]])
    for _ in range(300):  # robot 2 drives up into the pair: its first touches are new pairs
        res = w.step(climb)
        if res.info["collisions_per_robot"][0, 2]:
            break
    met = int(res.info["collisions_per_robot"][0, 2])
    assert met >= 1
    assert res.info["episode_collided_pairs"][0] == 1 + met
    w.reset()
    assert w.step(np.zeros((1, 3, 2))).info["episode_collided_pairs"][0] == 0


def test_obstacles_block_robots_and_count_contacts():
    c = cfg(n_robots=1, sense_robots=0, degree=0, sense_goals=1, n_obstacles=1,
            sense_obstacles=1, obstacle_radius=0.3)
    w = DiskWorld(c, goals=np.array([[5.0, 0.0]]), starts=np.array([[-1.0, 0.0]]))
    w.reset()
    w.set_obstacles(0, [[0.0, 0.0]])
    onsets = 0
    for _ in range(60):
        res = w.step(np.array([[[1.0, 0.0]]]))
        onsets += int(res.info["obstacle_collisions"][0])
    assert w.positions[0, 0, 0] < -0.35  # stopped by the obstacle
    assert onsets == 1
    o = res.observation
    assert o["obstacles"][0, 0, 0, 0] == pytest.approx(-w.positions[0, 0, 0], abs=1e-9)


def test_dynamics_limits():
    w = DiskWorld(cfg(dynamics="point_mass"))
    w.reset()
    for _ in range(80):
        w.step(np.tile([[3.0, 0.0]], (1, 3, 1)))  # saturates at norm 1
    assert np.allclose(w.velocities[0, :, 0], 1.0, atol=0.01)  # drag sets top speed max_speed
    w = DiskWorld(cfg(dynamics="single_integrator", max_speed=0.8))
    w.reset()
    for _ in range(5):
        w.step(np.tile([[0.6, 0.8]], (1, 3, 1)) * 0.5)
    assert np.allclose(w.velocities[0], [0.24, 0.32], atol=0.01)


@pytest.mark.parametrize("gain, substeps", [(50.0, 5), (20.0, 3)])
def test_servo_lag_is_the_single_integrators_one_step_response(gain, substeps):
    """Mean velocity over a control step = alpha v_now + (1 - alpha) v_commanded, free of
    contact: the VO layer's lag compensation rests on it."""
    c = cfg(dynamics="single_integrator", velocity_gain=gain, control_substeps=substeps)
    w = DiskWorld(c)
    w.reset()
    alpha = servo_lag(c)
    assert 0.0 < alpha < 1.0
    for command in ([0.5, 0.0], [0.5, 0.0], [-0.3, 0.4], [0.0, 0.0]):
        v_now, before = w.velocities[0].copy(), w.positions[0].copy()
        w.step(np.tile([command], (1, 3, 1)))
        mean = (w.positions[0] - before) / c.control_timestep
        np.testing.assert_allclose(mean, alpha * v_now + (1 - alpha) * np.array(command)
                                   * c.max_speed, atol=1e-9)


def test_observation_is_relative_and_graph_has_self_and_nearest():
    goals = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]])
    starts = np.array([[1.0, 1.0], [1.5, 1.0], [-1.0, 1.0]])
    w = DiskWorld(cfg(degree=1, sense_robots=2), goals=goals, starts=starts)
    o = w.reset()
    assert o["graph"][0].tolist() == [[0, 1], [1, 0], [2, 0]]
    np.testing.assert_allclose(o["robots"][0, 0], [[0.5, 0.0], [-2.0, 0.0]])
    np.testing.assert_allclose(o["goals"][0, 1, 0], [0.5, -1.0])
    layout = w.layout
    assert o["features"].shape == (1, 3, layout.size)
    assert layout.to_dict() == {"dim": 2, "sense_robots": 2, "sense_goals": 2,
                                "sense_obstacles": 0}


def test_sensed_robot_velocities_are_relative_and_appended():
    """The option adds v_j - v_i of each sensed robot as the last block; the columns before
    it are exactly the layout without the option, so older checkpoints read the same."""
    goals = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]])
    starts = np.array([[1.0, 1.0], [1.5, 1.0], [-1.0, 1.0]])
    plain = DiskWorld(cfg(degree=1, sense_robots=2), goals=goals, starts=starts)
    w = DiskWorld(cfg(degree=1, sense_robots=2, sense_robot_velocities=True), goals=goals,
                  starts=starts)
    plain.reset(), w.reset()
    action = np.array([[0.5, 0.0], [-0.5, 0.2], [0.0, 0.0]])
    p, o = plain.step(action).observation, w.step(action).observation
    assert w.layout.size == plain.layout.size + 2 * 2
    assert w.layout.blocks[-1] == ("robots_velocity", 4)
    assert w.layout.to_dict() == {**plain.layout.to_dict(), "robot_velocities": 1}
    np.testing.assert_array_equal(o["features"][..., :plain.layout.size], p["features"])
    vel = w.velocities[0]
    for i in range(3):
        for slot, j in enumerate(o["graph"][0, i, 1:]):  # degree 1: the nearest robot
            np.testing.assert_allclose(o["robots_velocity"][0, i, slot], vel[j] - vel[i])
    # robot 0 senses 1 then 2; the features carry them flat, in that order
    np.testing.assert_allclose(o["features"][0, 0, -4:],
                               np.concatenate([vel[1] - vel[0], vel[2] - vel[0]]), rtol=1e-6)
    assert np.abs(o["robots_velocity"]).max() > 0.1


def test_sense_range_masks_far_entities():
    goals = np.array([[0.0, 0.0], [9.0, 0.0], [0.0, 9.0]])
    starts = np.array([[1.0, 0.0], [1.5, 0.0], [8.0, 8.0]])
    w = DiskWorld(cfg(sense_range=2.0, arena_size=20.0), goals=goals, starts=starts)
    o = w.reset()
    assert o["robots_mask"][0, 0].tolist() == [1.0, 0.0]
    assert np.all(o["robots"][0, 0, 1] == 0.0)


@pytest.mark.parametrize("reward", ["coverage", "shaped"])
@pytest.mark.parametrize("half", [5.0, 3.5, 1.0])
def test_dense_and_kdtree_neighbourhoods_agree(monkeypatch, reward, half):
    rng = np.random.default_rng(3)
    c = cfg(n_robots=60, sense_robots=3, degree=3, sense_goals=2, reward=reward)
    # half-width of the robots' square: 1.0 crowds some robots against more than 3 others
    pos = rng.uniform(-half, half, (2, 60, 2))
    goals = rng.uniform(-5, 5, (2, 60, 2))
    goals[:, :20] = pos[:, :20] + rng.uniform(-0.1, 0.1, (2, 20, 2))  # some goals covered
    obst = np.zeros((2, 0, 2))
    dense = obs_mod.neighbourhoods(c, pos, goals, obst)
    monkeypatch.setattr(obs_mod, "DENSE_MAX", 10)
    tree = obs_mod.neighbourhoods(c, pos, goals, obst)
    np.testing.assert_array_equal(dense.robot_idx, tree.robot_idx)
    np.testing.assert_array_equal(dense.goal_idx, tree.goal_idx)
    covered = dense.goal_nearest_robot <= c.goal_radius
    assert covered.sum() >= 20
    np.testing.assert_array_equal(covered, tree.goal_nearest_robot <= c.goal_radius)
    if reward == "shaped":  # the shaped reward needs every goal's distance
        np.testing.assert_allclose(dense.goal_nearest_robot, tree.goal_nearest_robot)
    else:                   # coverage needs them only within goal_radius
        np.testing.assert_allclose(dense.goal_nearest_robot[covered],
                                   tree.goal_nearest_robot[covered])


def test_same_seed_same_rollout_and_batch_independence():
    c = cfg(n_robots=5, sense_robots=2, degree=2, n_obstacles=2, sense_obstacles=1)
    actions = np.random.default_rng(0).uniform(-1, 1, (20, 2, 5, 2))
    runs = []
    for _ in range(2):
        w = DiskWorld(c, batch_size=2, seed=7)
        w.reset()
        for a in actions:
            w.step(a)
        runs.append((w.positions, w.goals.copy()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    w3 = DiskWorld(c, batch_size=2, seed=8)
    w3.reset()
    assert not np.allclose(w3.goals, runs[0][1])


def test_per_episode_reset_leaves_other_episodes_alone():
    w = DiskWorld(cfg(), batch_size=3, seed=1)
    w.reset()
    for _ in range(5):
        w.step(np.full((3, 3, 2), 0.3))
    before = w.positions
    w.reset([1])
    after = w.positions
    np.testing.assert_array_equal(before[[0, 2]], after[[0, 2]])
    assert w.steps.tolist() == [5, 0, 5]


def test_episode_ends_at_time_limit():
    w = DiskWorld(cfg(episode_steps=3))
    w.reset()
    dones = [bool(w.step(np.zeros((1, 3, 2))).done[0]) for _ in range(3)]
    assert dones == [False, False, True]


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_actions_are_refused(bad):
    w = DiskWorld(cfg())
    w.reset()
    a = np.zeros((1, 3, 2))
    a[0, 1, 0] = bad
    with pytest.raises(ValueError, match="finite"):
        w.step(a)


def test_wrong_action_shape_is_refused():
    w = DiskWorld(cfg())
    w.reset()
    with pytest.raises(ValueError, match=r"shape \(1, 3, 2\)"):
        w.step(np.zeros((3, 3)))


def test_physics_blow_up_ends_episode_with_flag():
    w = DiskWorld(cfg(), batch_size=2)
    w.reset()
    w._qvel[0] = np.nan  # episode 0 blows up; episode 1 keeps going, untouched
    res = w.step(np.zeros((2, 3, 2)))
    assert res.info["physics_unstable"].tolist() == [True, False]
    assert res.done.tolist() == [True, False]
    assert np.isfinite(res.observation["features"]).all()
    assert np.isfinite(w.positions).all() and np.isfinite(w.velocities).all()
    w.reset([0])
    res = w.step(np.full((2, 3, 2), 0.5))
    assert not res.info["physics_unstable"].any() and np.isfinite(w.positions).all()


@pytest.mark.parametrize("kw,match", [
    (dict(n_robots=0), "n_robots"),
    (dict(robot_radius=-0.1), "robot_radius"),
    (dict(goal_radius=0.0), "goal_radius"),
    (dict(sense_robots=3), r"sense_robots must be in \[0, n_robots - 1\]"),
    (dict(sense_goals=4), "sense_goals"),
    (dict(degree=5), "degree"),
    (dict(sense_obstacles=1), "sense_obstacles"),
    (dict(dynamics="teleport"), "dynamics"),
    (dict(push_penalty=-1.0), "push_penalty"),
    (dict(push_penalty=float("nan")), "push_penalty"),
    (dict(push_margin=0.0), "push_margin"),
    (dict(goals={"name": "spiral"}), "spiral"),
])
def test_bad_config_errors_name_the_parameter(kw, match):
    with pytest.raises(ConfigError, match=match):
        DiskWorld(cfg(**kw)).reset()


def test_impossible_spawn_layout_fails_fast():
    c = cfg(n_robots=200, sense_robots=2, degree=2, density=50.0)  # far too dense
    t = time.perf_counter()
    with pytest.raises(ConfigError, match="min_separation|scale"):
        DiskWorld(c).reset()
    assert time.perf_counter() - t < 5.0


def test_user_layouts_are_validated():
    with pytest.raises(ConfigError, match="goals"):
        DiskWorld(cfg(), goals=np.zeros((3, 2)))
    with pytest.raises(ConfigError, match="starts"):
        DiskWorld(cfg(), starts=np.zeros((2, 2)))


def test_three_d_point_masses_fly_in_a_volume():
    c = cfg(n_robots=4, dim=3, dynamics="point_mass", density=0.3,
            goals={"name": "random", "center": [0.0, 0.0, 2.0]},
            starts={"name": "random", "center": [0.0, 0.0, 2.0]})
    w = DiskWorld(c, seed=0)
    o = w.reset()
    assert o["features"].shape == (1, 4, w.layout.size) and w.layout.dim == 3
    assert o["goals"].shape == (1, 4, 2, 3)
    z0 = w.positions[0, :, 2].copy()
    for _ in range(20):
        res = w.step(np.tile([0.0, 0.0, 1.0], (1, 4, 1)))
    assert np.all(w.positions[0, :, 2] > z0 + 0.3)
    goals = w.goals[0]
    assert rw.coverage_reward(goals[None], goals[None], 0.15).tolist() == [4]
    assert res.info["coverage"].shape == (1,)
    with pytest.raises(ValueError, match=r"shape \(1, 4, 3\)"):
        w.step(np.zeros((1, 4, 2)))
    with pytest.raises(ConfigError, match="2-D only"):
        cfg(dim=3, n_obstacles=1)


@pytest.mark.parametrize("b, d", [(1, 2), (3, 2), (2, 3)])
def test_fast_array_helpers_give_numpys_numbers_bit_for_bit(b, d):
    # The sensing path replaces broadcasting over the short coordinate axis, fancy indexing
    # by faster forms; results (and so every rollout) must not move by one ulp.
    rng = np.random.default_rng(7)
    points = rng.normal(size=(b, 50, d)) * 10.0
    idx = rng.integers(0, 50, size=(b, 40, 4))
    ref = points[np.arange(b)[:, None, None], idx]
    assert np.array_equal(obs_mod.gather(points, idx), ref)
    origin = rng.normal(size=(b, 40, d))
    assert np.array_equal(ref - obs_mod.per_slot(origin, 4), ref - origin[:, :, None, :])
    scale = rng.uniform(size=(b, 40, 4))
    assert np.array_equal(ref * obs_mod.per_axis(scale, d), ref * scale[..., None])
    assert np.array_equal(obs_mod.row_norm(ref), np.linalg.norm(ref, axis=-1))


@pytest.mark.parametrize("dynamics", ["single_integrator", "point_mass"])
def test_an_episode_is_bit_identical_alone_and_in_any_batch(dynamics):
    # ... and stepped on one thread or two. Everybody drives into the centre of a small
    # arena with obstacles: contacts all along.
    c = cfg(n_robots=10, dynamics=dynamics, sense_robots=2, degree=2, n_obstacles=2,
            sense_obstacles=1, density=2.0)
    alone = DiskWorld(c, batch_size=1, seed=4)
    alone.reset()
    runs = {}
    for b, slot, threads in ((1, 0, 1), (3, 2, 1), (8, 5, 2)):
        w = DiskWorld(c, batch_size=b, seed=11, threads=threads)
        w.reset()
        w._state[slot] = alone._state[0]
        w.goals[slot] = alone.goals[0]
        w.set_obstacles(slot, alone.obstacles[0])
        path = []
        for _ in range(80):
            w.step(-w.positions)
            path.append(w.positions[slot])
        runs[b] = (np.array(path), int(w.episode_collisions[slot]), int(w.episode_pairs[slot]))
    assert runs[1][1] > 5  # the test runs through contacts
    for b in (3, 8):
        np.testing.assert_array_equal(runs[b][0], runs[1][0])
        assert runs[b][1:] == runs[1][1:]
