"""CAPT oracle and simple experts: optimality, the collision-free guarantee, limits, tracking."""

from __future__ import annotations

import importlib.util
import itertools
import math
import warnings

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from gpg_mujoco.baselines.capt import (
    SOLVERS,
    CAPTController,
    CAPTPlan,
    CAPTSeparationWarning,
    assign,
    check_separation,
    final_time,
    make_plan,
    plan_capt,
    register_solver,
    separation_ok,
)
from gpg_mujoco.baselines.experts import (
    greedy_assignment,
    greedy_expert,
    hungarian_expert,
)

R = 0.1
SEP = 2.0 * math.sqrt(2.0) * R


# ------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------


def sample_separated(rng: np.random.Generator, n: int, sep: float, side: float = 2.0,
                     d: int = 2) -> np.ndarray:
    """Random sequential sampling of n points in [0, side]^d, pairwise > sep apart."""
    pts: list[np.ndarray] = []
    while len(pts) < n:
        for p in rng.uniform(0.0, side, size=(64, d)):
            if all(np.linalg.norm(p - q) > sep for q in pts):
                pts.append(p)
                if len(pts) == n:
                    break
    return np.array(pts)


def clip_norm(a: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    return a * np.minimum(1.0, 1.0 / np.maximum(n, 1e-12))


def min_distance_over_time(traj: np.ndarray) -> float:
    """traj (T, N, d): the smallest pairwise robot distance over all samples."""
    iu = np.triu_indices(traj.shape[1], 1)
    diff = traj[:, iu[0]] - traj[:, iu[1]]
    return float(np.linalg.norm(diff, axis=-1).min())


def exact_min_distance_linear(plan: CAPTPlan) -> float:
    """Closed form: shared beta makes x_i - x_j affine in beta, so minimise over beta in [0,1]."""
    iu = np.triu_indices(plan.n_robots, 1)
    a = plan.starts[iu[0]] - plan.starts[iu[1]]
    b = plan.goals_assigned[iu[0]] - plan.goals_assigned[iu[1]]
    w = b - a
    ww = np.einsum("pd,pd->p", w, w)
    beta = np.clip(-np.einsum("pd,pd->p", a, w) / np.maximum(ww, 1e-300), 0.0, 1.0)
    return float(np.linalg.norm(a + beta[:, None] * w, axis=-1).min())


def euclidean_assignment(s: np.ndarray, g: np.ndarray) -> np.ndarray:
    """The common mistake: plain (non-squared) distance cost."""
    rows, cols = linear_sum_assignment(cdist(s, g))
    return cols[np.argsort(rows)]


@pytest.fixture(scope="module")
def separated_instances() -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(12345)
    return [(sample_separated(rng, 20, SEP), sample_separated(rng, 20, SEP))
            for _ in range(100)]


# ------------------------------------------------------------------------------------------
# assignment
# ------------------------------------------------------------------------------------------


def test_assignment_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    for k in range(200):
        n = int(rng.integers(1, 7))
        d = 2 if k % 2 else 3
        s, g = rng.normal(size=(n, d)), rng.normal(size=(n, d))
        cost = cdist(s, g, "sqeuclidean")
        best = min(cost[np.arange(n), list(p)].sum() for p in itertools.permutations(range(n)))
        phi = assign(s, g)
        assert sorted(phi.tolist()) == list(range(n))
        assert cost[np.arange(n), phi].sum() == pytest.approx(best, rel=1e-12, abs=1e-12)


def test_solver_registry_and_errors() -> None:
    rng = np.random.default_rng(1)
    s, g = rng.normal(size=(8, 2)), rng.normal(size=(8, 2))
    with pytest.raises(ValueError, match="unknown solver"):
        assign(s, g, solver="nope")
    with pytest.raises(ValueError, match="same shape"):
        assign(s, g[:5])
    calls: list[int] = []

    def counting(cost: np.ndarray) -> np.ndarray:
        calls.append(cost.shape[0])
        return SOLVERS["scipy"](cost)

    register_solver("counting", counting)
    try:
        np.testing.assert_array_equal(assign(s, g, solver="counting"), assign(s, g))
        assert calls == [8]
    finally:
        SOLVERS.pop("counting")
    if importlib.util.find_spec("lap") is None:
        with pytest.raises(ImportError, match="pip install lapx"):
            assign(s, g, solver="lap")
    else:
        np.testing.assert_array_equal(assign(s, g, solver="lap"), assign(s, g))


# ------------------------------------------------------------------------------------------
# the collision-free guarantee, and that the test can fail
# ------------------------------------------------------------------------------------------


def test_capt_collision_free_under_separation(separated_instances) -> None:
    for s, g in separated_instances:
        assert separation_ok(s, g, R)
        plan = plan_capt(s, g, v_max=1.0)
        t = np.linspace(0.0, plan.t_f, 400)
        assert min_distance_over_time(plan.position(t)) >= 2 * R
        assert exact_min_distance_linear(plan) >= 2 * R
        # The cubic profile traces the same paths with the same shared progress.
        cubic = plan_capt(s, g, v_max=1.0, a_max=2.0, profile="cubic")
        tc = np.linspace(0.0, cubic.t_f, 400)
        assert min_distance_over_time(cubic.position(tc)) >= 2 * R


def test_euclidean_cost_collides_on_same_instances(separated_instances) -> None:
    """Same checker, wrong (non-squared) cost: at least one collision, so the check has teeth."""
    collided = 0
    for s, g in separated_instances:
        plan = make_plan(s, g[euclidean_assignment(s, g)], v_max=1.0)
        t = np.linspace(0.0, plan.t_f, 400)
        collided += min_distance_over_time(plan.position(t)) < 2 * R
    assert collided >= 1


def test_per_robot_speed_collides_on_same_instances(separated_instances) -> None:
    """Right assignment, but each robot at its own v_max (no shared beta): collisions appear."""
    collided = 0
    for s, g in separated_instances:
        plan = plan_capt(s, g, v_max=1.0)
        lengths = np.maximum(plan.path_lengths, 1e-12)
        t = np.linspace(0.0, plan.t_f, 400)
        beta = np.clip(t[:, None] / lengths[None, :], 0.0, 1.0)          # (T, N)
        traj = plan.starts + beta[..., None] * plan.displacement
        collided += min_distance_over_time(traj) < 2 * R
    assert collided >= 1


# ------------------------------------------------------------------------------------------
# timing and limits
# ------------------------------------------------------------------------------------------


def test_linear_plan_arrives_together_at_vmax() -> None:
    rng = np.random.default_rng(3)
    s, g = rng.uniform(0, 4, size=(15, 2)), rng.uniform(0, 4, size=(15, 2))
    v_max = 0.7
    plan = plan_capt(s, g, v_max=v_max)
    lengths = plan.path_lengths
    assert plan.t_f == pytest.approx(lengths.max() / v_max, rel=1e-15)
    np.testing.assert_allclose(plan.position(plan.t_f), g[plan.assignment], atol=1e-12)
    np.testing.assert_allclose(plan.position(0.0), s, atol=1e-12)
    np.testing.assert_allclose(plan.position(plan.t_f + 5.0), g[plan.assignment], atol=1e-12)
    before = np.linalg.norm(plan.position(0.99 * plan.t_f) - plan.goals_assigned, axis=-1)
    assert np.all(before > 0)       # nobody is early: shared progress
    speeds = np.linalg.norm(plan.velocity(0.5 * plan.t_f), axis=-1)
    np.testing.assert_allclose(speeds, lengths / plan.t_f, rtol=1e-12)
    assert speeds.max() == pytest.approx(v_max, rel=1e-12)
    assert int(np.argmax(speeds)) == int(np.argmax(lengths))
    np.testing.assert_allclose(plan.velocity(plan.t_f + 1.0), 0.0)


@pytest.mark.parametrize("v_max, a_max", [(1.0, 10.0), (1.0, 0.2)])
def test_cubic_plan_respects_limits(v_max: float, a_max: float) -> None:
    rng = np.random.default_rng(4)
    s, g = rng.uniform(0, 3, size=(10, 3)), rng.uniform(0, 3, size=(10, 3))
    plan = plan_capt(s, g, v_max=v_max, a_max=a_max, profile="cubic")
    t = np.linspace(0.0, plan.t_f, 4001)
    vmax_seen = np.linalg.norm(plan.velocity(t), axis=-1).max()
    amax_seen = np.linalg.norm(plan.acceleration(t), axis=-1).max()
    assert vmax_seen <= v_max * (1 + 1e-9)
    assert amax_seen <= a_max * (1 + 1e-9)
    # t_f is the smallest feasible one: one of the two limits is tight.
    assert math.isclose(vmax_seen, v_max, rel_tol=1e-6) or math.isclose(amax_seen, a_max,
                                                                         rel_tol=1e-6)
    np.testing.assert_allclose(plan.velocity(0.0), 0.0, atol=1e-12)
    np.testing.assert_allclose(plan.velocity(plan.t_f), 0.0, atol=1e-12)
    np.testing.assert_allclose(plan.position(plan.t_f), plan.goals_assigned, atol=1e-12)
    # Derivatives are consistent with the positions (central differences).
    h = 1e-5 * plan.t_f
    tm = 0.3 * plan.t_f
    fd_v = (plan.position(tm + h) - plan.position(tm - h)) / (2 * h)
    fd_a = (plan.velocity(tm + h) - plan.velocity(tm - h)) / (2 * h)
    np.testing.assert_allclose(plan.velocity(tm), fd_v, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(plan.acceleration(tm), fd_a, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("drag, a_max", [(2.0, 2.0), (0.5, 2.0), (2.0, 20.0)])
def test_cubic_plan_with_drag_uses_the_whole_actuator(drag: float, a_max: float) -> None:
    # A linearly damped robot's actuator supplies a + drag * v: the plan keeps that within
    # a_max along the longest path and touches it (t_f is the smallest such time).
    rng = np.random.default_rng(5)
    s, g = rng.uniform(0, 4, size=(8, 2)), rng.uniform(0, 4, size=(8, 2))
    plan = plan_capt(s, g, v_max=1.0, a_max=a_max, profile="cubic", drag=drag)
    t = np.linspace(0.0, plan.t_f, 20001)
    k = int(np.argmax(np.linalg.norm(plan.goals_assigned - plan.starts, axis=1)))
    direction = (plan.goals_assigned[k] - plan.starts[k]) / np.linalg.norm(
        plan.goals_assigned[k] - plan.starts[k])
    a = plan.acceleration(t)[:, k] @ direction
    v = plan.velocity(t)[:, k] @ direction
    demand = np.abs(a + drag * v)
    assert demand.max() <= a_max * (1 + 1e-9)
    assert demand.max() == pytest.approx(a_max, rel=1e-6) or v.max() == pytest.approx(1.0)
    plain = plan_capt(s, g, v_max=1.0, a_max=a_max, profile="cubic")
    assert plan.t_f >= plain.t_f


def test_capt_baseline_plans_at_the_robots_own_limits() -> None:
    from gpg_mujoco.controllers.scripted import CAPTBaseline
    from gpg_mujoco.evaluation import load_task
    from gpg_mujoco.sim.world import DiskWorld

    for task in ("disks/line_to_circle", "disks/point_mass_5"):
        cfg = load_task(task)
        world = DiskWorld(cfg, seed=3)
        world.reset()
        capt = CAPTBaseline()
        capt(world.observation, world)
        plan = capt.plans[0]
        longest = float(np.linalg.norm(plan.plan.goals_assigned - plan.plan.starts, axis=1).max())
        if cfg.dynamics == "single_integrator":
            assert plan.plan.t_f == pytest.approx(longest / cfg.max_speed, rel=1e-12)
        else:
            assert plan.plan.a_max == cfg.max_accel and plan.plan.v_max == cfg.max_speed
            drag = cfg.drag / cfg.robot_mass
            assert plan.plan.t_f == pytest.approx(
                final_time(longest, cfg.max_speed, cfg.max_accel, "cubic", drag), rel=1e-12)


def test_degenerate_plan_already_at_goals() -> None:
    s = np.array([[0.0, 0.0], [1.0, 0.0]])
    plan = plan_capt(s, s[::-1], v_max=1.0)
    assert plan.t_f == 0.0
    np.testing.assert_allclose(plan.position(0.0), s)
    np.testing.assert_allclose(plan.velocity(0.0), 0.0)


# ------------------------------------------------------------------------------------------
# separation warning
# ------------------------------------------------------------------------------------------


def test_separation_warning() -> None:
    good_s = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    good_g = good_s + 3.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_separation(good_s, good_g, R)
        plan_capt(good_s, good_g, v_max=1.0, robot_radius=R)
    bad_g = np.array([[3.0, 3.0], [3.0 + 0.9 * SEP, 3.0], [5.0, 5.0]])
    assert not separation_ok(good_s, bad_g, R)
    with pytest.warns(CAPTSeparationWarning, match=r"goals min pairwise distance .* required"):
        plan_capt(good_s, bad_g, v_max=1.0, robot_radius=R)
    assert issubclass(CAPTSeparationWarning, Warning)


# ------------------------------------------------------------------------------------------
# tracking controller
# ------------------------------------------------------------------------------------------


def test_controller_single_integrator_reaches_goals() -> None:
    rng = np.random.default_rng(5)
    s, g = sample_separated(rng, 12, SEP, side=3.0), sample_separated(rng, 12, SEP, side=3.0)
    max_speed, dt = 1.0, 0.05
    plan = plan_capt(s, g, v_max=0.8 * max_speed, robot_radius=R)   # headroom for feedback
    ctrl = CAPTController(plan, "single_integrator", max_speed=max_speed)
    x = s + rng.normal(scale=0.03, size=s.shape)                     # start slightly off-plan
    for k in range(int(math.ceil((plan.t_f + 3.0) / dt))):
        u = ctrl.action(k * dt, x, None)
        assert np.all(np.linalg.norm(u, axis=-1) <= 1 + 1e-12)
        x = x + clip_norm(u) * max_speed * dt
    assert np.linalg.norm(x - plan.goals_assigned, axis=-1).max() < 0.01


def test_controller_point_mass_reaches_goals() -> None:
    from gpg_mujoco.sim.config import WorldConfig

    cfg = WorldConfig(n_robots=8, dynamics="point_mass", max_speed=1.0, max_accel=2.0,
                      damping=0.5, robot_mass=1.0)
    rng = np.random.default_rng(6)
    s, g = sample_separated(rng, 8, SEP, side=3.0), sample_separated(rng, 8, SEP, side=3.0)
    plan = plan_capt(s, g, v_max=0.8 * cfg.max_speed, a_max=0.8 * cfg.max_accel,
                     profile="cubic")
    ctrl = CAPTController.from_config(plan, cfg)
    x, v, dt = s.copy(), np.zeros_like(s), 0.01
    drag = cfg.damping / cfg.robot_mass
    for k in range(int(math.ceil((plan.t_f + 4.0) / dt))):
        a = clip_norm(ctrl.action(k * dt, x, v)) * cfg.max_accel - drag * v
        v = v + a * dt
        x = x + v * dt
    assert np.linalg.norm(x - plan.goals_assigned, axis=-1).max() < 0.01
    with pytest.raises(ValueError, match="velocities"):
        ctrl.action(0.0, s)


# ------------------------------------------------------------------------------------------
# experts
# ------------------------------------------------------------------------------------------


def _run_expert(expert, x: np.ndarray, g: np.ndarray, steps: int = 200) -> np.ndarray:
    max_speed, dt = 1.0, 0.05
    for _ in range(steps):
        u = expert(x, g, max_speed, dt)
        assert u.shape == x.shape and np.all(np.linalg.norm(u, axis=-1) <= 1 + 1e-12)
        x = x + clip_norm(u) * max_speed * dt
    return x


@pytest.mark.parametrize("expert", [hungarian_expert, greedy_expert])
def test_experts_reach_all_goals(expert) -> None:
    rng = np.random.default_rng(7)
    s, g = rng.uniform(0, 3, size=(6, 2)), rng.uniform(0, 3, size=(6, 2))
    x = _run_expert(expert, s, g)
    # every goal covered by a distinct robot within 1 cm
    d = cdist(x, g)
    rows, cols = linear_sum_assignment(d)
    assert d[rows, cols].max() < 0.01


def _greedy_reference(p: np.ndarray, g: np.ndarray) -> np.ndarray:
    d = cdist(p, g)
    phi = np.full(len(p), -1)
    used = set()
    for flat in np.argsort(d, axis=None, kind="stable"):
        i, j = divmod(int(flat), len(g))
        if phi[i] < 0 and j not in used:
            phi[i] = j
            used.add(j)
    return phi


def test_greedy_assignment_distinct_and_matches_sorted_pairs() -> None:
    rng = np.random.default_rng(8)
    for _ in range(50):
        n = int(rng.integers(1, 30))
        p, g = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
        phi = greedy_assignment(p, g)
        assert sorted(phi.tolist()) == list(range(n))
        np.testing.assert_array_equal(phi, _greedy_reference(p, g))
    p, g = rng.uniform(size=(1000, 2)), rng.uniform(size=(1000, 2))
    assert np.unique(greedy_assignment(p, g)).size == 1000


@pytest.mark.parametrize("expert", [hungarian_expert, greedy_expert])
def test_experts_batched(expert) -> None:
    rng = np.random.default_rng(9)
    p, g = rng.normal(size=(4, 7, 3)), rng.normal(size=(4, 7, 3))
    out = expert(p, g, 1.0, 0.05)
    assert out.shape == p.shape
    for b in range(4):
        np.testing.assert_allclose(out[b], expert(p[b], g[b], 1.0, 0.05))
    # on arrival the command shrinks so the robot stops on its goal
    np.testing.assert_allclose(expert(g[0], g[0], 1.0, 0.05), 0.0)
