"""3-D ORCA safety layer for quadrotors (RVO2-3D through `rvo23d`)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("rvo23d")

from gpg_mujoco.quadrotor import QuadrotorConfig  # noqa: E402
from gpg_mujoco.quadrotor.analysis import SeparationFilter  # noqa: E402
from gpg_mujoco.quadrotor.orca3d import ORCA3DFilter  # noqa: E402

R = 0.1


def closest_approach(p: np.ndarray, v: np.ndarray, horizon: float) -> float:
    """Smallest distance between robots 0 and 1 moving straight at v for `horizon` s."""
    dp, dv = p[1] - p[0], v[1] - v[0]
    t = np.clip(-(dp @ dv) / max(dv @ dv, 1e-12), 0.0, horizon)
    return float(np.linalg.norm(dp + t * dv))


def fake_world(pos: np.ndarray, vel: np.ndarray, crashed: tuple[int, ...] = ()
               ) -> SimpleNamespace:
    cfg = QuadrotorConfig.from_dict({"n_robots": 3})
    mask = np.zeros((1, len(pos)), dtype=bool)
    mask[0, list(crashed)] = True
    return SimpleNamespace(config=cfg, world_config=cfg.world, positions=pos[None],
                           velocities=vel[None], control_timestep=cfg.world.control_timestep,
                           n=len(pos), crashed_mask=mask)


def test_head_on_pair_turns_aside_and_clears():
    f = ORCA3DFilter(lambda o, w: np.zeros((1, 2, 3)), time_horizon=2.0)
    p = np.array([[-1.0, 0.0, 2.0], [1.0, 0.0, 2.0]])
    pref = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    assert closest_approach(p, pref, 2.0) < 2 * R          # on a collision course
    v = f.safe_velocities(p[None], pref[None], pref[None], R, 0.1, 1.5)[0]
    assert closest_approach(p, v, 2.0) >= 2 * R - 1e-6     # ... and no longer
    assert np.linalg.norm(v[:, 1:], axis=1).min() > 1e-3  # by turning aside, not only braking


def test_far_robots_keep_their_velocity():
    f = ORCA3DFilter(lambda o, w: np.zeros((1, 2, 3)), neighbor_dist=2.0)
    p = np.array([[0.0, 0.0, 2.0], [10.0, 0.0, 2.0]])
    pref = np.array([[0.5, 0.2, 0.0], [0.0, -0.3, 0.1]])
    v = f.safe_velocities(p[None], pref[None], pref[None], R, 0.1, 1.5)[0]
    np.testing.assert_allclose(v, pref, atol=1e-5)


def test_slides_round_a_seated_robot_where_separation_filter_stops():
    """A robot flying at a hovering one: ORCA steers it round, the separation filter only brakes."""
    pos = np.array([[0.0, 0.0, 2.0], [0.8, 0.0, 2.0]])
    vel = np.array([[0.8, 0.0, 0.0], [0.0, 0.0, 0.0]])

    def towards_x(obs, world):  # robot 0 accelerates along +x, robot 1 holds
        return np.array([[[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])

    world = fake_world(pos, vel)
    wc = world.world_config
    drag = wc.drag / wc.robot_mass

    def next_velocity(action: np.ndarray, lookahead: float = 0.3) -> np.ndarray:
        return vel + (action[0] * wc.max_accel - drag * vel) * lookahead

    orca = ORCA3DFilter(towards_x, time_horizon=1.0)
    v_orca = next_velocity(orca(None, world))
    sep = SeparationFilter(towards_x, margin=0.6, push=0.0)
    v_sep = next_velocity(sep(None, world))
    assert orca.interventions == 2      # reciprocal: the hovering robot steps half aside
    # the separation filter only scales the closing speed down: no way round, it queues
    assert v_sep[0, 0] <= next_velocity(towards_x(None, world))[0, 0]
    assert np.linalg.norm(v_sep[0, 1:]) < 1e-9
    assert np.linalg.norm(v_orca[0, 1:]) > 0.1          # ORCA: sideways, round the robot
    assert closest_approach(pos, v_orca, 1.0) >= 2 * R


def test_bad_parameters_are_named():
    with pytest.raises(ValueError, match="time_horizon"):
        ORCA3DFilter(lambda o, w: None, time_horizon=0.0)
    with pytest.raises(ValueError, match="radius_margin"):
        ORCA3DFilter(lambda o, w: None, radius_margin=-0.1)
    with pytest.raises(ValueError, match="max_neighbors"):
        ORCA3DFilter(lambda o, w: None, max_neighbors=0)


def test_crashed_robot_is_avoided_in_full():
    """A crashed (pinned) robot takes no half of the avoidance: the flyer must clear it alone."""
    pos = np.array([[0.0, 0.0, 2.0], [0.8, 0.0, 2.0]])
    vel = np.array([[0.8, 0.0, 0.0], [0.0, 0.0, 0.0]])

    def both_fly_at_each_other(obs, world):
        return np.array([[[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]])

    world = fake_world(pos, vel, crashed=(1,))
    wc = world.world_config
    orca = ORCA3DFilter(both_fly_at_each_other)
    action = orca(None, world)[0]
    v = vel + (action * wc.max_accel - wc.drag / wc.robot_mass * vel) * 0.15
    assert orca.interventions == 1                       # the flyer only, not the crashed one
    assert np.allclose(v[1], 0.0, atol=1e-9)             # the crashed robot is held still
    static = np.array([v[0], np.zeros(3)])
    assert closest_approach(pos, static, 1.0) >= 2 * R   # the flyer alone clears it
