"""Quadrotor domain: converter, inner-loop step response, latency, take-off, crashes, registry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gpg_mujoco import suite
from gpg_mujoco.quadrotor import CRAZYFLIE, QuadrotorConfig, QuadrotorWorld
from gpg_mujoco.quadrotor.analysis import step_response
from gpg_mujoco.quadrotor.control import acceleration_to_commands, quat_to_mat, roll_pitch_of
from gpg_mujoco.quadrotor.model import GRAVITY
from gpg_mujoco.sim.config import ConfigError
from gpg_mujoco.sim.observation import ObservationLayout, observe
from gpg_mujoco.suite import quadrotors
from gpg_mujoco.tasks import task_config as disk_task_config

M, TMAX = CRAZYFLIE.mass, CRAZYFLIE.max_thrust


def _world(n: int = 3, **kw) -> QuadrotorWorld:
    base = {"n_robots": n, "sense_robots": min(2, n - 1), "degree": min(2, n - 1),
            "episode_steps": 1000, "starts": {"name": "grid", "spacing": 1.0},
            "goals": {"name": "random", "center": [0.0, 0.0, 2.0]}}
    base.update(kw)
    return QuadrotorWorld(QuadrotorConfig.from_dict(base), seed=0)


# Converter --------------------------------------------------------------------------------
def test_hover_command_is_level_with_weight_thrust():
    c = acceleration_to_commands(np.zeros(3), M, TMAX)
    assert c.thrust == pytest.approx(M * GRAVITY)
    np.testing.assert_allclose(c.quat, [1, 0, 0, 0], atol=1e-12)
    assert c.roll == pytest.approx(0) and c.pitch == pytest.approx(0)


def test_lateral_acceleration_signs_and_exact_thrust_axis():
    # +x: positive pitch, rotor axis towards +x; +y: negative roll (positive roll is -y).
    cx = acceleration_to_commands(np.array([1.0, 0, 0]), M, TMAX)
    assert cx.pitch > 0 and abs(cx.roll) < 1e-12
    assert cx.pitch == pytest.approx(math.atan2(1.0, GRAVITY))
    cy = acceleration_to_commands(np.array([0, 1.0, 0]), M, TMAX)
    assert cy.roll < 0 and abs(cy.pitch) < 1e-12
    rng = np.random.default_rng(0)
    a = rng.uniform(-2, 2, size=(100, 3))
    c = acceleration_to_commands(a, M, TMAX, yaw=rng.uniform(-3, 3, size=100))
    t = a + [0, 0, GRAVITY]
    b3 = quat_to_mat(c.quat)[:, :, 2]
    np.testing.assert_allclose(b3, t / np.linalg.norm(t, axis=1, keepdims=True), atol=1e-12)
    np.testing.assert_allclose(c.thrust, M * np.linalg.norm(t, axis=1), rtol=1e-12)
    roll, pitch = roll_pitch_of(c.quat)
    np.testing.assert_allclose(roll, c.roll, atol=1e-12)
    np.testing.assert_allclose(pitch, c.pitch, atol=1e-12)


def test_tilt_and_thrust_limits():
    c = acceleration_to_commands(np.array([50.0, 0, 0]), M, TMAX, max_tilt=math.radians(30))
    assert c.pitch == pytest.approx(math.radians(30))
    assert c.achievable[2] == pytest.approx(0.0)           # altitude kept
    c = acceleration_to_commands(np.array([0, 0, 100.0]), M, TMAX)
    assert c.thrust == pytest.approx(TMAX)
    c = acceleration_to_commands(np.array([0, 0, -100.0]), M, TMAX)
    assert c.thrust > 0                                     # rotors never pull down


# Inner loop -------------------------------------------------------------------------------
@pytest.mark.parametrize("actuation", ["wrench", "rotors", "orientation"])
def test_acceleration_step_response_settles(actuation):
    # Without drag, so that the final tilt is exactly the command's. The velocity feedback
    # overshoots the acceleration on purpose inside the first control period (to make up
    # its lag); what must not overshoot is the velocity change per control period.
    r = step_response("crazyflie", actuation, accel=(2.0, 0.0, 0.0), duration=1.0,
                      aero_drag=False)
    assert r["rise_time_s"] < 0.25
    assert r["settling_time_s"] < 0.4
    assert r["steady_state_error_rel"] < 0.01
    per_period = np.reshape(r["accel_along_command"], (-1, 50)).mean(axis=1)
    assert per_period.max() / 2.0 - 1.0 < 0.05
    assert abs(r["altitude_change_m"]) < 0.1
    assert r["final_tilt_deg"] == pytest.approx(math.degrees(math.atan2(2.0, GRAVITY)), abs=0.5)


def test_airsim_step_response_settles():
    r = step_response("airsim", "wrench", accel=(0.0, 2.0, 0.0), duration=1.0)
    assert r["settling_time_s"] < 0.5 and r["steady_state_error_rel"] < 0.01


# Episodes ---------------------------------------------------------------------------------
def test_takeoff_reaches_altitude_before_handover():
    w = _world(4, takeoff_altitude=1.5)
    w.reset()
    assert w.takeoff_ok.all() and 0 < w.takeoff_time[0] < 10
    z = w.positions[0, :, 2]
    np.testing.assert_allclose(z, 1.5, atol=w.config.takeoff_tolerance)
    np.testing.assert_allclose(w.positions[0, :, :2], w.pads[0], atol=0.05)
    assert np.linalg.norm(w.velocities, axis=2).max() < w.config.takeoff_tolerance
    assert not w.crashed.any() and w.armed.all() and w.steps[0] == 0


def test_latency_delays_observations_by_exact_steps():
    lat = 3
    w = _world(3, latency=lat)
    obs = w.reset()
    wc = w.world_config
    history = [(w.positions, w.velocities)]
    observed = [obs["features"].copy()]
    rng = np.random.default_rng(1)
    for _ in range(8):
        r = w.step(rng.uniform(-0.5, 0.5, size=(1, 3, 3)))
        history.append((w.positions, w.velocities))
        observed.append(r.observation["features"].copy())
    empty = np.zeros((1, 0, 3))
    for t, feats in enumerate(observed):
        pos, vel = history[max(0, t - lat)]
        expected = observe(wc, pos, vel, w.goals, empty)["features"]
        np.testing.assert_array_equal(feats, expected)
        if t >= lat + 1:   # and not the current state
            cur = observe(wc, *history[t], w.goals, empty)["features"]
            assert not np.array_equal(feats, cur)


def test_ground_contact_after_takeoff_is_a_crash_and_stays_down():
    w = _world(3)
    w.reset()
    down = np.zeros((1, 3, 3))
    down[0, 0, 2] = -1.0                     # robot 0 dives; the others hover
    for _ in range(40):
        r = w.step(down)
    assert w.crashed_mask[0].tolist() == [True, False, False]
    assert w.crash_kind[0] == "ground"
    assert r.info["crashes_ground"][0] == 1 and r.info["n_crashed"][0] == 1
    down_at = w.positions[0, 0].copy()
    assert down_at[2] < w.world_config.robot_radius + 0.02
    w.step(np.ones((1, 3, 3)))              # its rotors are off: a command cannot lift it
    np.testing.assert_allclose(w.positions[0, 0], down_at, atol=1e-3)
    assert not w.rotor_thrust[0].any()


def test_robot_robot_contact_is_a_crash():
    w = _world(2, sense_robots=1, degree=1, starts={"name": "line", "spacing": 0.6})
    w.reset()
    rel = w.positions[0, 1] - w.positions[0, 0]
    u = np.stack([rel, -rel])[None] / np.linalg.norm(rel)
    for _ in range(20):
        r = w.step(u)
    assert w.crashed.all() and set(w.crash_kind) == {"robot"}
    assert r.info["crashes_robot"][0] == 2 and r.done[0]


def test_tilt_beyond_limit_is_a_crash():
    w = _world(2, sense_robots=1, degree=1)
    w.reset()
    ang = math.radians(85)                  # past crash_tilt_deg = 80
    w._qpos[0, 3:] = [math.cos(ang / 2), math.sin(ang / 2), 0.0, 0.0]
    w._push([0])
    r = w.step(np.zeros((1, 2, 3)))
    assert w.crash_kind[0] == "tilt" and not w.crashed[1]
    assert r.info["crashes_tilt"][0] == 1


def test_column_contact_is_a_crash():
    w = _world(2, sense_robots=1, degree=1, n_columns=1)
    w.reset()
    p0 = w.positions[0, 0]
    col = w.scene.column_mocap[0, 0]
    w.data.mocap_pos[col, :2] = p0[:2] + w.scene.arena_offsets[0, :2] + [0.6, 0.0]
    u = np.zeros((1, 2, 3))
    u[0, 0, 0] = 1.0
    for _ in range(30):
        w.step(u)
    assert w.crash_kind[0] == "column" and not w.crashed[1]


@pytest.mark.parametrize("actuation", ["wrench", "orientation"])
def test_an_episode_is_bit_identical_alone_and_in_any_batch(actuation):
    # Gusts and jittered pads draw from the episode's own stream; everybody then flies into
    # the fleet's centre, so the episode runs through robot-robot contacts and crashes.
    c = QuadrotorConfig.from_dict({
        "n_robots": 4, "sense_robots": 2, "degree": 2, "episode_steps": 1000,
        "starts": {"name": "grid", "spacing": 1.0}, "pad_jitter": 0.2, "gust_std": 0.05,
        "goals": {"name": "random", "center": [0.0, 0.0, 2.0]}, "actuation": actuation})
    runs = []
    for b, slot in ((1, 0), (3, 2)):
        w = QuadrotorWorld(c, batch_size=b, seed=5)
        for _ in range(3 if b == 1 else 1):      # alone: episode 2 is the third reset
            w.reset()
        path, kinds = [w.positions[slot]], []
        for _ in range(25):
            centre = w.positions.mean(axis=1, keepdims=True)
            w.step(centre - w.positions)
            path.append(w.positions[slot])
        kinds = w.crash_kind.reshape(b, -1)[slot].tolist()
        runs.append((np.array(path), kinds, w.takeoff_time[slot], w.goals[slot].copy()))
    assert "robot" in runs[1][1]                  # the test runs through contacts
    np.testing.assert_array_equal(runs[1][0], runs[0][0])
    assert runs[1][1:3] == runs[0][1:3]
    np.testing.assert_array_equal(runs[1][3], runs[0][3])


def test_coverage_reward_counts_goals_reached_by_flying_robots():
    goals = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [5.0, 5.0, 3.0]])
    w = _world(3, takeoff_altitude=1.0)
    w._fixed_goals = goals
    w._fixed_starts = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    w.reset()
    r = w.step(np.zeros((1, 3, 3)))
    assert r.reward[0] == 2 and r.info["coverage"][0] == pytest.approx(2 / 3)


def test_feature_layout_matches_point_mass_3d():
    pm = disk_task_config("disks", "point_mass_3d_5")
    env = quadrotors.SUITE["cube"](n_robots=12)
    assert env.world.layout == ObservationLayout.from_config(pm)
    ts = env.reset()
    assert ts.observation["features"].shape == (12, env.world.layout.size)
    assert ts.observation["graph"].shape == (12, pm.degree + 1)


def test_config_validation():
    with pytest.raises(ConfigError, match="preset"):
        QuadrotorConfig.from_dict({"preset": "boeing"})
    with pytest.raises(ConfigError, match="latency"):
        QuadrotorConfig.from_dict({"latency": -1})
    with pytest.raises(ConfigError, match="unknown quadrotor task parameter"):
        QuadrotorConfig.from_dict({"rotor_count": 6})


# Registry ---------------------------------------------------------------------------------
def test_registry_loads_tasks():
    names = set(quadrotors.SUITE)
    assert {"random_10", "cube", "word_w"} <= names
    env = quadrotors.SUITE["word_w"](n_robots=20)
    env.world.reset()
    g = env.world.goals[0]
    assert np.ptp(g[:, 1]) == 0 and g[:, 2].min() >= 1.5 - 1e-9     # vertical x-z plane
    cube = quadrotors.task_config("cube", n_robots=24)
    assert cube.world.goals.name == "cube" and cube.world.n_robots == 24
    with pytest.raises(ValueError, match="unknown task"):
        quadrotors.task_config("nope")
    if "quadrotors" in suite.TASKS_BY_DOMAIN:   # once registered in suite._DOMAINS
        env = suite.load("quadrotors", "random_10")
        ts = env.reset()
        ts = env.step(np.zeros((10, 3)))
        assert ts.reward is not None


def test_point_mass_policy_runs_on_quadrotor_observations():
    torch = pytest.importorskip("torch")
    from gpg_mujoco.controllers import policy_controller
    from gpg_mujoco.gpg.policy import PolicyConfig, build_policy

    pm = disk_task_config("disks", "point_mass_3d_5")
    torch.manual_seed(0)
    policy = build_policy(PolicyConfig(), ObservationLayout.from_config(pm).size, 3)
    env = quadrotors.SUITE["cube"](n_robots=12, episode_steps=5)
    obs = env.world.reset()
    actions = policy_controller(policy)(obs, env.world)
    assert actions.shape == (1, 12, 3)
    env.world.step(actions)


def test_baseline_covers_small_cube_without_crashes():
    from gpg_mujoco.quadrotor.analysis import AssignedGoalController, evaluate

    cfg = quadrotors.task_config("cube", n_robots=12, episode_steps=150)
    (run,) = evaluate(AssignedGoalController(), cfg, [0])
    assert run["coverage"] == 1.0 and run["crashed_robots"] == 0
    # the baseline's commands, smooth in time, are tracked well inside the 30 % the random
    # commands of tracking_error are held to
    assert 0.0 < run["tracking_rms_error"] < 0.3 * run["tracking_rms_command"]
