"""Contact onsets at physics-step resolution (`contacts.py`), and solid obstacles."""

import numpy as np
import pytest

from gpg_mujoco.sim import contacts as ct
from gpg_mujoco.sim import observation as obs_mod
from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.world import DiskWorld


def cfg(**kw) -> WorldConfig:
    base = dict(n_robots=3, sense_robots=2, sense_goals=2, degree=2, episode_steps=50)
    base.update(kw)
    return WorldConfig(**base)


def brute_force_onsets(path: np.ndarray, contact: float) -> tuple[np.ndarray, list[list[int]]]:
    """Onsets per episode and the pair codes with one, by looping over pairs and steps."""
    b, s1, n, _ = path.shape
    counts, codes = np.zeros(b, dtype=int), []
    for e in range(b):
        hit = []
        for i in range(n):
            for j in range(i + 1, n):
                d = np.linalg.norm(path[e, :, i] - path[e, :, j], axis=1) < contact
                k = int((d[1:] & ~d[:-1]).sum())
                counts[e] += k
                if k:
                    hit.append(i * n + j)
        codes.append(hit)
    return counts, codes


def codes(pairs) -> list[list[int]]:
    """Pair codes with an onset, per episode, from either of StepContacts' forms."""
    if isinstance(pairs, np.ndarray):
        return [np.flatnonzero(row).tolist() for row in pairs]
    return [p.tolist() for p in pairs]


@pytest.mark.parametrize("half", [5.0, 3.5, 1.0])
def test_dense_and_kdtree_paths_count_the_brute_force_onsets(monkeypatch, half):
    rng = np.random.default_rng(3)
    c = cfg(n_robots=60, sense_robots=3, degree=3)
    start = rng.uniform(-half, half, (2, 60, 2))
    path = start[:, None] + np.cumsum(rng.normal(0, 0.03, (2, 6, 60, 2)), axis=1)
    path[:, 0] = start
    want, hit = brute_force_onsets(path, 2 * c.robot_radius)
    results = []
    for dense_max in (128, 10):  # the dense all-pairs array, then KD-tree candidates
        monkeypatch.setattr(ct, "DENSE_MAX", dense_max)
        res = ct.count_step(c, path, np.zeros((2, 0, 2)))
        np.testing.assert_array_equal(res.robot_onsets, want)
        np.testing.assert_array_equal(res.per_robot.sum(axis=1), 2 * want)
        assert codes(res.robot_pairs) == hit
        results.append(res.per_robot)
    assert want.sum() > 0
    np.testing.assert_array_equal(results[0], results[1])


def test_a_contact_between_control_steps_is_counted():
    # In contact only at the third of five physics steps: a count at control steps sees none.
    c = cfg(n_robots=2, sense_robots=1, degree=1, sense_goals=1)
    x = np.array([0.5, 0.3, 0.15, 0.3, 0.5, 0.7])
    path = np.zeros((1, 6, 2, 2))
    path[0, :, 1, 0] = x
    res = ct.count_step(c, path, np.zeros((1, 0, 2)))
    assert res.robot_onsets.tolist() == [1]
    assert res.per_robot.tolist() == [[1, 1]]
    assert codes(res.robot_pairs) == [[1]]
    obstacles = np.array([[[0.0, 0.5]]])  # robot 0 sits 0.5 from it; robot 1 never touches
    path[0, 2, 0, 1] = 0.2                # robot 0 grazes it at one physics step
    res = ct.count_step(c.replace(n_obstacles=1, obstacle_radius=0.25), path, obstacles)
    assert res.obstacle_onsets.tolist() == [1]
    assert res.obstacle_pairs[0].tolist() == [[True], [False]]


def test_the_kdtree_path_uses_the_dense_paths_exact_test(monkeypatch):
    # Two robots whose squared distance is just under (2r)^2 but whose rounded distance is
    # exactly 2r: the dense path calls it a contact, so the KD-tree path must too.
    n = 200
    c = cfg(n_robots=n)
    h = float.fromhex
    a = [h("-0x1.1371added7bb4p+0"), h("-0x1.1dc6f37b83e80p-4")]
    b = [h("-0x1.3df5fe76e9f00p+0"), h("-0x1.731999507fa54p-3")]
    far = np.stack(np.meshgrid(np.arange(14.0) + 20, np.arange(15.0)), -1).reshape(-1, 2)
    now = np.concatenate([[a, b], far[:n - 2]])
    before = now.copy()
    before[1] += [0.0, -0.3]
    path = np.stack([before, now])[None]
    assert n > ct.DENSE_MAX
    d2 = obs_mod.pairwise_sq(now[None], now[None])[0]
    i, j = np.nonzero(np.triu(d2 < (2 * c.robot_radius) ** 2, 1))
    assert (i * n + j).tolist() == [1]
    assert codes(ct.count_step(c, path, np.zeros((1, 0, 2))).robot_pairs) == [[1]]
    monkeypatch.setattr(ct, "DENSE_MAX", 1000)
    assert codes(ct.count_step(c, path, np.zeros((1, 0, 2))).robot_pairs) == [[1]]


def test_world_counts_a_grazing_pass_no_control_step_sees():
    # Two robots pass each other 0.199 m apart (2r = 0.2) at full speed: the overlap lasts
    # ~20 ms, less than a 50 ms control step. Starts are scanned until the graze falls
    # between control steps; the world must count it there, once.
    c = cfg(n_robots=2, sense_robots=1, degree=1, sense_goals=1, episode_steps=100)
    found = False
    for shift in np.linspace(0.0, 0.05, 11):
        starts = np.array([[-1.0 - shift, 0.0], [1.0 + shift, 0.199]])
        w = DiskWorld(c, goals=np.array([[5.0, 5.0], [-5.0, -5.0]]), starts=starts)
        w.reset()
        seen, total = False, 0
        for _ in range(50):
            res = w.step(np.array([[[1.0, 0.0], [-1.0, 0.0]]]))
            total += int(res.info["collisions"][0])
            pos = w.positions[0]
            seen |= np.linalg.norm(pos[0] - pos[1]) < 2 * c.robot_radius
        assert total == 1 and res.info["episode_collisions"][0] == 1
        found |= not seen
    assert found  # at least one pass touched only between control steps


@pytest.mark.parametrize("dynamics", ["single_integrator", "point_mass"])
@pytest.mark.parametrize("batch_size", [1, 4])
def test_obstacles_are_solid_at_every_physics_step(dynamics, batch_size):
    # Robots driven straight into obstacles at full power for 3 s, obstacles placed after
    # compiling (as every episode does). The deepest robot-obstacle overlap at any physics
    # step stays within MuJoCo's soft-contact penetration: measured 9-12 mm, about one physics
    # step of travel at full speed (1 m/s x 10 ms; MuJoCo finds a contact at the start of a
    # step) and the servo's steady push. Obstacles moved through geom_pos let robots 0.25-0.40
    # m inside, their compile-time bounding volumes culling the pair.
    c = cfg(n_robots=4, dynamics=dynamics, sense_robots=1, degree=1, n_obstacles=4,
            sense_obstacles=1, obstacle_radius=0.3, episode_steps=60)
    starts = np.array([[-3.0, -3.0], [-3.0, -1.0], [-3.0, 1.0], [-3.0, 3.0]])
    w = DiskWorld(c, batch_size=batch_size, starts=starts, goals=-starts)
    w.reset()
    for e in range(batch_size):  # each episode meets its obstacles at another angle
        angle = np.radians(-40 + 25 * e)
        w.set_obstacles(e, starts + 1.0 * np.array([np.cos(angle), np.sin(angle)]))
    reach = c.robot_radius + c.obstacle_radius
    deepest = 0.0
    touched = np.zeros(batch_size, dtype=bool)
    for _ in range(60):
        aim = w.obstacles - w.positions  # robot i drives at obstacle i's centre
        res = w.step(aim / np.linalg.norm(aim, axis=-1, keepdims=True))
        touched |= res.info["episode_collisions"] > 0
        sub = w.substep_positions                                          # (B, S, N, 2)
        gap = np.linalg.norm(sub - w.obstacles[:, None], axis=-1) - reach   # (B, S, N)
        deepest = max(deepest, float(-gap.min()))
    assert touched.all() and (res.info["episode_collided_pairs"] >= 4).all()
    limit = 1.5 * c.max_speed * c.physics_timestep
    assert deepest < limit, f"a robot sank {deepest * 1000:.1f} mm into an obstacle"


def test_a_full_mujoco_arena_is_refused_not_measured(monkeypatch):
    # MuJoCo drops constraints (with only a warning) when its arena is full: robots would
    # then pass through each other. The world refuses to go on.
    from gpg_mujoco.sim import scene

    monkeypatch.setattr(scene, "_memory_bytes", lambda config: 60_000)
    scene._compile_cached.cache_clear()
    try:
        w = DiskWorld(WorldConfig(n_robots=30, density=5.0))
        w.reset()
        with pytest.raises(RuntimeError, match="mjWARN_CNSTRFULL"):
            for _ in range(60):
                w.step(-w.positions[0])
    finally:
        scene._compile_cached.cache_clear()
