"""ORCA (numpy port of RVO2) and the VO safety layer (GPG+VO) in the MuJoCo world."""

from __future__ import annotations

import numpy as np
import pytest

from gpg_mujoco.baselines.experts import goal_seeking_action
from gpg_mujoco.baselines.orca import (
    ORCABaseline,
    ORCAParams,
    orca_lines,
    orca_velocities,
)
from gpg_mujoco.evaluation import rollout, summarize
from gpg_mujoco.safety import VOSafetyLayer, time_to_collision
from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.world import DiskWorld
from gpg_mujoco.tasks import task_config

R = 0.1


def naive(obs, world):
    """Labelled straight-to-goal: robot i drives to goals[i] at full speed."""
    c = world.config
    return goal_seeking_action(world.positions, world.goals, c.max_speed, c.control_timestep)


def head_on() -> tuple[np.ndarray, np.ndarray]:
    s = np.array([[-1.5, 0.0], [1.5, 0.0]])
    return s, s[::-1].copy()


def antipodal_circle(m: int = 8, radius: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    a = 2 * np.pi * np.arange(m) / m
    s = radius * np.stack([np.cos(a), np.sin(a)], axis=1)
    return s, -s


def swap(starts: np.ndarray, goals: np.ndarray, controller, dynamics="single_integrator",
         steps=300) -> dict:
    """Run a fixed scene; report collisions and the first step every robot is on ITS goal."""
    n = len(starts)
    cfg = WorldConfig(n_robots=n, dynamics=dynamics, sense_robots=min(2, n - 1),
                      degree=min(2, n - 1), episode_steps=steps)
    world = DiskWorld(cfg, goals=goals, starts=starts)
    obs = world.reset()
    collisions, arrived, min_d = 0, None, np.inf
    for k in range(steps):
        res = world.step(controller(obs, world))
        obs = res.observation
        collisions += int(res.info["collisions"][0])
        p = world.positions[0]
        min_d = min(min_d, float((np.linalg.norm(p[:, None] - p[None], axis=-1)
                                  + 1e9 * np.eye(n)).min()))
        on_goal = np.linalg.norm(p - goals, axis=1) <= cfg.goal_radius
        if arrived is None and on_goal.all():
            arrived = k + 1
    return {"collisions": collisions, "arrived_step": arrived, "min_distance": min_d}


# ------------------------------------------------------------------------------------------
# ORCA itself
# ------------------------------------------------------------------------------------------


def kinematic(starts, goals, steps=200, dt=0.05, params=None, sim=None):
    """Pure ORCA simulation (what RVO2's do_step does) with straight-to-goal preferences."""
    p = starts.astype(float).copy()
    v = np.zeros_like(p)
    min_d = np.inf
    rng = np.random.default_rng(0)
    for _ in range(steps):
        # Perturb the preferences a little, as RVO2's examples do: perfectly symmetric
        # scenes are ORCA's deadlocks.
        angle = rng.uniform(0, 2 * np.pi, len(p))
        pref = goal_seeking_action(p, goals, 1.0, dt) + 0.01 * np.stack(
            [np.cos(angle), np.sin(angle)], axis=1)
        if sim is not None:       # the same loop through RVO2
            for i in range(len(p)):
                sim.set_agent_pref_velocity(i, tuple(pref[i]))
            sim.do_step()
            p = np.array([sim.get_agent_position(i).to_tuple() for i in range(len(p))])
        else:
            v = orca_velocities(p, v, pref, R, 1.0, dt, params)
            p = p + v * dt
        min_d = min(min_d, float((np.linalg.norm(p[:, None] - p[None], axis=-1)
                                  + 1e9 * np.eye(len(p))).min()))
    return p, min_d


def test_head_on_lines_and_velocities_are_reciprocal() -> None:
    pos = np.array([[-1.0, 0.0], [1.0, 0.0]])
    vel = np.array([[1.0, 0.01], [-1.0, -0.01]])
    P, D, V, k = orca_lines(pos[None], vel[None], R, 0.05, ORCAParams(radius_margin=0.0), 1.0)
    assert k == 0 and V.all()
    # Mirror symmetry: robot 1's half-plane is robot 0's reflected through the origin.
    np.testing.assert_allclose(P[0, 1, 0], -P[0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(D[0, 1, 0], -D[0, 0, 0], atol=1e-12)
    new = orca_velocities(pos, vel, vel, R, 1.0, 0.05, ORCAParams(radius_margin=0.0))
    np.testing.assert_allclose(new[1], -new[0], atol=1e-12)
    # The new velocities satisfy both half-planes: det(d, p - v) <= 0.
    for i in range(2):
        d, q = D[0, i, 0], P[0, i, 0] - new[i]
        assert d[0] * q[1] - d[1] * q[0] <= 1e-12


@pytest.mark.parametrize("scene", ["head_on", "crossing"])
def test_kinematic_orca_is_collision_free(scene: str) -> None:
    if scene == "head_on":
        s, g = head_on()
    else:  # four robots crossing at a right angle in the middle
        s = np.array([[-2.0, 0.0], [2.0, 0.0], [0.0, -2.0], [0.0, 2.0]])
        g = -s
    p, min_d = kinematic(s, g, params=ORCAParams(time_horizon=1.0))
    assert min_d > 2 * R, min_d
    assert np.linalg.norm(p - g, axis=1).max() < 0.05


@pytest.mark.parametrize("tau,reaches", [(1.0, True), (2.0, False)])
def test_crossing_trajectory_matches_rvo2(tau: float, reaches: bool) -> None:
    """200 steps of a 4-robot crossing: same path as RVO2, including its deadlock at tau=2."""
    pyrvo = pytest.importorskip("pyrvo")
    s = np.array([[-2.0, 0.0], [2.0, 0.0], [0.0, -2.0], [0.0, 2.0]])
    r = R * 1.1
    sim = pyrvo.RVOSimulator(0.05, 3.0, 10, tau, 1.0, r, 1.0)
    for i in range(4):
        sim.add_agent(tuple(s[i]))
    ref, _ = kinematic(s, -s, sim=sim)
    ours, _ = kinematic(s, -s, params=ORCAParams(tau, 1.0, 3.0, 10, 0.1))
    np.testing.assert_allclose(ours, ref, atol=2e-3)
    assert (np.linalg.norm(ours + s, axis=1).max() < 0.05) == reaches


def test_matches_rvo2_binding() -> None:
    """Same velocities as RVO2 (pyrvo) up to float32 error, sparse and dense scenes."""
    pyrvo = pytest.importorskip("pyrvo")
    rng = np.random.default_rng(0)
    bad = total = 0
    for trial in range(60):
        n = int(rng.integers(2, 25))
        side = 0.8 if trial % 3 == 0 else rng.uniform(1.0, 4.0)   # every third: infeasible
        pos = rng.uniform(-side, side, (n, 2))
        vel = rng.uniform(-1, 1, (n, 2))
        pref = rng.uniform(-1, 1, (n, 2))
        dt, nd, mn, tau = 0.05, 3.0, 10, 2.0
        sim = pyrvo.RVOSimulator(dt, nd, mn, tau, 1.0, R, 1.0)
        for i in range(n):
            sim.add_agent(tuple(pos[i]), nd, mn, tau, 1.0, R, 1.0, tuple(vel[i]))
            sim.set_agent_pref_velocity(i, tuple(pref[i]))
        sim.do_step()
        ref = np.array([sim.get_agent_velocity(i).to_tuple() for i in range(n)])
        ours = orca_velocities(pos, vel, pref, R, 1.0, dt, ORCAParams(tau, 1.0, nd, mn, 0.0))
        err = np.abs(ref - ours).max(axis=1)
        bad += int((err > 1e-3).sum())
        total += n
    # Only degenerate least-violation optima may differ at float32 precision.
    assert bad <= 0.005 * total, (bad, total)


def test_time_to_collision() -> None:
    rel = np.array([[2.0, 0.0], [2.0, 0.0], [0.1, 0.0], [0.1, 0.0], [2.0, 1.0]])
    rv = np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [1.0, 0.0]])
    t = time_to_collision(rel, rv, 0.2)
    np.testing.assert_allclose(t[0], 1.8)
    assert t[1] == np.inf and t[2] == 0.0 and t[3] == np.inf and t[4] == np.inf


# ------------------------------------------------------------------------------------------
# Safety layer in the MuJoCo world
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("scene", ["head_on", "circle8"])
def test_safety_layer_prevents_swap_collisions(scene: str) -> None:
    s, g = head_on() if scene == "head_on" else antipodal_circle(8)
    bare = swap(s, g, naive)
    assert bare["collisions"] > 0, bare          # the scene really collides without the layer
    layer = VOSafetyLayer(naive, horizon=1.0, radius_margin=0.1)
    safe = swap(s, g, layer)
    assert safe["collisions"] == 0, safe
    assert safe["min_distance"] > 2 * R
    assert layer.total_interventions > 0
    assert safe["arrived_step"] is not None, safe  # everyone on its own goal, no deadlock
    assert layer.episode_interventions[0] == layer.total_interventions


@pytest.mark.parametrize("lag_compensation", [False, True])
def test_safety_layer_allows_for_servo_lag(lag_compensation: bool) -> None:
    """Two robots closing at 2 m/s are handed to the layer 4 cm apart. ORCA's velocities
    stop them in time only if the servo's lag is allowed for: commanded as is, a third of
    the next step is still driven at the old velocity and the discs touch."""
    s, g = head_on()
    world = DiskWorld(WorldConfig(n_robots=2, sense_robots=1, degree=1, episode_steps=200),
                      starts=s, goals=g)
    obs = world.reset()
    layer = VOSafetyLayer(naive, lag_compensation=lag_compensation)

    def gap() -> float:
        return float(np.linalg.norm(world.positions[0, 0] - world.positions[0, 1]) - 2 * R)

    while gap() > 0.1:
        obs = world.step(naive(obs, world)).observation
    assert world.episode_collisions[0] == 0 and gap() > 0.0
    gaps = []
    for _ in range(40):
        obs = world.step(layer(obs, world)).observation
        gaps.append(gap())
    if lag_compensation:
        assert world.episode_collisions[0] == 0
        assert min(gaps) > 0.015, min(gaps)  # the 10 % radius margin is kept, near enough
    else:
        assert world.episode_collisions[0] == 1 and min(gaps) < 0.0


def test_safety_layer_point_mass_head_on() -> None:
    s, g = head_on()
    assert swap(s, g, naive, dynamics="point_mass")["collisions"] > 0
    layer = VOSafetyLayer(naive)
    out = swap(s, g, layer, dynamics="point_mass")
    assert out["collisions"] == 0 and out["arrived_step"] is not None, out
    assert layer.total_interventions > 0


def test_safety_layer_is_transparent_when_safe() -> None:
    cfg = WorldConfig(n_robots=3, sense_robots=2, degree=2)
    starts = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]])
    world = DiskWorld(cfg, starts=starts, goals=starts + np.array([0.5, 0.0]))
    obs = world.reset()
    layer = VOSafetyLayer(naive, penalty=0.5)
    np.testing.assert_array_equal(layer(obs, world), naive(obs, world))
    assert layer.step_interventions.tolist() == [0]
    assert layer.penalty_reward().tolist() == [0.0]


def test_counts_reset_per_episode_and_penalty() -> None:
    s, g = head_on()
    cfg = WorldConfig(n_robots=2, sense_robots=1, degree=1, episode_steps=60)
    world = DiskWorld(cfg, starts=s, goals=g)
    obs = world.reset()
    layer = VOSafetyLayer(naive, penalty=0.5)
    for _ in range(60):
        obs = world.step(layer(obs, world)).observation
    first = int(layer.episode_interventions[0])
    assert first > 0
    assert layer.penalty_per_robot().shape == (1, 2)
    obs = world.reset()
    layer(obs, world)
    assert layer.episode_interventions[0] == layer.step_interventions[0]
    assert layer.total_interventions == first + layer.step_interventions[0]
    np.testing.assert_allclose(layer.penalty_reward(), -0.5 * layer.step_interventions)


def test_random_scenes_with_obstacles() -> None:
    """Batched rollouts: the layer removes the naive controller's collisions, obstacles too."""
    cfg = task_config("disks", "obstacles_10", episode_steps=160)
    bare = summarize(rollout(naive, cfg, episodes=8, seed=1, batch_size=8))
    layer = VOSafetyLayer(naive)
    safe = summarize(rollout(layer, cfg, episodes=8, seed=1, batch_size=8))
    assert bare["collisions"]["mean"] > 0
    assert safe["collisions"]["mean"] == 0
    assert safe["coverage_success"]["mean"] == 1.0
    assert layer.total_interventions > 0


def test_orca_baseline_controller() -> None:
    cfg = task_config("disks", "single_integrator_10", episode_steps=160)
    s = summarize(rollout(ORCABaseline(), cfg, episodes=8, seed=2, batch_size=8))
    assert s["collisions"]["mean"] == 0
    assert s["coverage_success"]["mean"] == 1.0


def test_dense_jittery_controller() -> None:
    """A noisy goal seeker in a dense swarm. Regression: with a single pass (max_passes=1) one
    robot drove into a neighbour that ORCA had slowed down (1 onset here); re-testing with the
    ORCA velocities (default) leaves none."""
    cfg = task_config("disks", "random_swarm", n_robots=30, density=1.5, episode_steps=200)
    rng = np.random.default_rng(0)

    def jitter(obs, world):
        return naive(obs, world) + rng.normal(0, 0.8, (world.batch_size, 30, 2))

    bare = summarize(rollout(jitter, cfg, episodes=8, seed=0, batch_size=8))
    assert bare["collisions"]["mean"] > 10
    rng = np.random.default_rng(0)
    out = summarize(rollout(VOSafetyLayer(jitter), cfg, episodes=8, seed=0, batch_size=8))
    assert out["collisions"]["mean"] == 0, out["collisions"]


def test_sparse_vo_and_orca_neighbours_match_dense(monkeypatch):
    """The KD-tree paths of the VO layer (large N) give the dense paths' answers."""
    from gpg_mujoco.baselines import orca

    rng = np.random.default_rng(0)
    n = 60
    pos = rng.uniform(0, 4, size=(2, n, 2))
    vel = rng.uniform(-1, 1, size=(2, n, 2)) * 0.7
    v_cmd = rng.uniform(-1, 1, size=(2, n, 2)) * 0.7

    class FakeWorld:
        config = WorldConfig(n_robots=n)
        positions, velocities = pos, vel

    layer = VOSafetyLayer(lambda obs, world: v_cmd)
    dense_risk = layer.at_risk(FakeWorld, v_cmd)
    dense_nb = orca._neighbours(pos, 10, 1.5)
    monkeypatch.setattr("gpg_mujoco.safety.DENSE_MAX", 4)
    monkeypatch.setattr(orca, "DENSE_MAX", 4)
    assert dense_risk.any() and not dense_risk.all()
    np.testing.assert_array_equal(layer.at_risk(FakeWorld, v_cmd), dense_risk)
    sparse_nb = orca._neighbours(pos, 10, 1.5)
    np.testing.assert_array_equal(np.sort(sparse_nb[0], -1), np.sort(dense_nb[0], -1))
    np.testing.assert_array_equal(sparse_nb[1], dense_nb[1])


def test_filter_is_the_layer_without_its_base() -> None:
    s, g = head_on()
    cfg = WorldConfig(n_robots=2, sense_robots=1, degree=1)
    world = DiskWorld(cfg, starts=s, goals=g)
    obs = world.reset()
    wrapped, bare = VOSafetyLayer(naive), VOSafetyLayer(None)
    for _ in range(40):  # drive head on until the layer steps in
        np.testing.assert_array_equal(wrapped(obs, world), bare.filter(naive(obs, world), world))
        assert bare.step_interventions.tolist() == wrapped.step_interventions.tolist()
        if wrapped.step_interventions[0]:
            break
        obs = world.step(naive(obs, world)).observation
    assert bare.step_interventions.tolist() == [2]
    with pytest.raises(ValueError, match="no base controller"):
        bare(obs, world)


@pytest.mark.parametrize("dense_max", [128, 4])  # dense pair test, then KD-tree pairs
def test_risk_passes_reuse_pairs_and_skip_known_robots(monkeypatch, dense_max):
    """`filter`'s later passes share one cache of pairs and test only pairs with a robot not
    yet known to be at risk: every pass's answer is the full test's, united with `known`."""
    monkeypatch.setattr("gpg_mujoco.safety.DENSE_MAX", dense_max)
    rng = np.random.default_rng(1)
    n = 60
    pos = rng.uniform(0, 4, size=(2, n, 2))
    vel = rng.uniform(-1, 1, size=(2, n, 2)) * 0.7

    class FakeWorld:
        config = WorldConfig(n_robots=n)
        positions, velocities = pos, vel

    layer = VOSafetyLayer(None)
    cache: dict = {}
    for _ in range(3):
        v = rng.uniform(-1, 1, size=(2, n, 2)) * 0.7
        known = rng.uniform(size=(2, n)) < 0.5
        full = layer.at_risk(FakeWorld, v)
        assert full.any() and not full.all()
        np.testing.assert_array_equal(layer.at_risk(FakeWorld, v, cache), full)
        np.testing.assert_array_equal(layer.at_risk(FakeWorld, v, cache, known), full | known)
    with pytest.raises(ValueError, match="max_passes must be an integer >= 1"):
        VOSafetyLayer(None, max_passes=0)


def test_solve_lines_flags_infeasible_programs() -> None:
    """A robot whose inflated disc overlaps neighbours on both sides must move away from
    both within one step: no velocity does, so its program is flagged infeasible (and solved
    by the least-violation fallback); its neighbours, squeezed on one side only, are not.
    The flag changes none of the velocities."""
    from gpg_mujoco.baselines.orca import solve_lines

    params = ORCAParams(radius_margin=0.1)  # combined inflated radius 0.22 m
    pos = np.array([[[0.0, 0.0], [0.21, 0.0], [-0.21, 0.0], [5.0, 5.0]]])
    vel = np.zeros_like(pos)
    P, D, V, k = orca_lines(pos, vel, R, 0.05, params, 1.0)
    pref = np.array([[[0.0, 0.5], [0.3, 0.0], [-0.3, 0.0], [0.5, 0.0]]])
    v, infeasible = solve_lines(P, D, V, k, pref, 1.0, return_infeasible=True)
    assert infeasible.tolist() == [[True, False, False, False]]
    np.testing.assert_array_equal(v, solve_lines(P, D, V, k, pref, 1.0))


def test_safety_layer_reports_infeasible_programs() -> None:
    """`last_infeasible` marks the overridden robots whose ORCA program had no solution: the
    middle robot of a tight row, whose inflated disc (50 % margin) overlaps both neighbours
    as they drive at it from either side."""
    starts = np.array([[-0.27, 0.0], [0.0, 0.0], [0.27, 0.0]])
    cfg = WorldConfig(n_robots=3, sense_robots=2, degree=2)
    goals = np.array([[3.0, 0.0], [0.0, 3.0], [-3.0, 0.0]])
    world = DiskWorld(cfg, starts=starts, goals=goals)
    obs = world.reset()
    layer = VOSafetyLayer(naive, radius_margin=0.5)
    layer(obs, world)
    assert layer.last_mask.tolist() == [[True, True, True]]
    assert layer.last_infeasible.tolist() == [[False, True, False]]
    far = DiskWorld(cfg, starts=10 * starts, goals=10 * starts + np.array([0.0, 3.0]))
    layer(far.reset(), far)
    assert not layer.last_mask.any() and not layer.last_infeasible.any()
