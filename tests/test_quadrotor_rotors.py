"""Rotor-level quadrotors: mixer and its saturation priorities, rotor lag, aerodynamics, the
falling crash, the two presets, and MuJoCo rotor actuators against the numpy loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gpg_mujoco.quadrotor import AIRSIM, CRAZYFLIE, QuadrotorConfig, QuadrotorWorld
from gpg_mujoco.quadrotor.analysis import step_response
from gpg_mujoco.quadrotor.control import mix, rotor_wrench
from gpg_mujoco.quadrotor.model import REFERENCE_AIR_DENSITY, ROTOR_LAYOUT, ROTOR_SPIN
from gpg_mujoco.sim.config import ConfigError

P = CRAZYFLIE
F_MAX = P.rotor_max_thrust


def _world(n: int = 1, **kw) -> QuadrotorWorld:
    base = {"n_robots": n, "sense_robots": min(2, n - 1), "degree": min(2, n - 1),
            "sense_goals": 1, "episode_steps": 1000, "starts": {"name": "line", "spacing": 1.0},
            "goals": {"name": "random", "center": [0.0, 0.0, 2.0]}}
    base.update(kw)
    return QuadrotorWorld(QuadrotorConfig.from_dict(base), seed=0)


# Mixer ------------------------------------------------------------------------------------
def test_presets_carry_their_published_numbers():
    assert P.thrust_to_weight == pytest.approx(2.25)
    assert P.max_rpm == pytest.approx(21714, abs=1)             # gym-pybullet-drones MAX_RPM
    assert P.torque_ratio == pytest.approx(7.94e-12 / 3.16e-10)
    assert AIRSIM.rotor_max_thrust == pytest.approx(4.179446, rel=1e-5)   # RotorParams
    assert AIRSIM.max_tilt_deg == pytest.approx(math.degrees(math.pi / 5.5))
    assert AIRSIM.inertia == pytest.approx((6.721e-3, 8.041e-3, 1.428e-2), rel=1e-3)


def test_hover_splits_thrust_evenly():
    f = mix(np.array(P.hover_thrust), np.zeros(3), P)
    np.testing.assert_allclose(f, P.hover_thrust / 4, rtol=1e-12)


def test_pure_roll_torque_raises_two_rotors_and_lowers_two():
    tau = np.array([2e-3, 0.0, 0.0])
    f = mix(np.array(P.hover_thrust), tau, P)
    hover = P.hover_thrust / 4
    up = ROTOR_LAYOUT[:, 1] > 0                                 # +roll: the +y side rises
    assert (f[up] > hover).all() and (f[~up] < hover).all()
    np.testing.assert_allclose(f[up] - hover, hover - f[~up], rtol=1e-12)
    thrust, torque = rotor_wrench(f, P)
    assert thrust == pytest.approx(P.hover_thrust)
    np.testing.assert_allclose(torque, tau, atol=1e-15)


def test_pure_yaw_torque_raises_the_diagonal_pair():
    f = mix(np.array(P.hover_thrust), np.array([0.0, 0.0, 1e-4]), P)
    up = np.flatnonzero(f > P.hover_thrust / 4)
    assert len(up) == 2 and (ROTOR_SPIN[up] > 0).all()
    np.testing.assert_allclose(ROTOR_LAYOUT[up[0]], -ROTOR_LAYOUT[up[1]])   # diagonal
    _, torque = rotor_wrench(f, P)
    np.testing.assert_allclose(torque, [0.0, 0.0, 1e-4], atol=1e-15)


def test_mixer_is_the_exact_inverse_inside_the_rotor_range():
    rng = np.random.default_rng(0)
    thrust = rng.uniform(0.3, 0.7, 200) * P.max_thrust
    tau = rng.uniform(-1, 1, (200, 3)) * [1e-3, 1e-3, 2e-4]
    f = mix(thrust, tau, P)
    assert (f > 0).all() and (f < F_MAX).all()
    t2, tau2 = rotor_wrench(f, P)
    np.testing.assert_allclose(t2, thrust, rtol=1e-12)
    np.testing.assert_allclose(tau2, tau, atol=1e-15)


def test_saturation_keeps_roll_pitch_and_reduces_the_collective():
    tau = np.array([3e-3, -2e-3, 0.0])
    f = mix(np.array(P.max_thrust), tau, P)                     # full thrust and a big torque
    thrust, torque = rotor_wrench(f, P)
    np.testing.assert_allclose(torque, tau, atol=1e-15)          # roll/pitch kept exactly
    assert thrust < P.max_thrust - 1e-3 and f.max() == pytest.approx(F_MAX)
    # yaw gives way before roll/pitch
    f = mix(np.array(P.max_thrust), np.array([3e-3, -2e-3, 5e-3]), P)
    thrust2, torque2 = rotor_wrench(f, P)
    np.testing.assert_allclose(torque2[:2], tau[:2], atol=1e-15)
    assert 0 <= torque2[2] < 5e-3
    # roll/pitch beyond the rotors' range: scaled down, direction kept
    f = mix(np.array(P.hover_thrust), np.array([0.3, 0.1, 0.0]), P)
    _, torque3 = rotor_wrench(f, P)
    assert (f >= 0).all() and (f <= F_MAX + 1e-15).all()
    np.testing.assert_allclose(torque3[1] / torque3[0], 1 / 3, rtol=1e-9)


# Rotors, aerodynamics --------------------------------------------------------------------
@pytest.mark.parametrize("actuation", ["wrench", "rotors"])
def test_every_rotor_lags_first_order(actuation):
    w = _world(actuation=actuation, aero_drag=False, rotor_lag_compensation=False,
               velocity_feedback=False)
    w.reset()
    f0 = w.rotor_thrust[0].copy()
    if actuation == "rotors":
        f0 = w._d_act[0][0].copy()
    a_z = 1.5
    w._apply_accel(np.array([[[0.0, 0.0, a_z]]]))
    dt, k = w.world_config.physics_timestep, 10
    for _ in range(k):
        w._physics(1)
    f_cmd = P.mass * (9.81 + a_z) / 4
    expected = f_cmd + (f0 - f_cmd) * math.exp(-k * dt / P.rotor_tau)
    actual = w._d_act[0][0] if actuation == "rotors" else w.rotor_thrust[0]   # MuJoCo's state
    np.testing.assert_allclose(actual, expected, rtol=2e-3)


def test_mujoco_rotor_actuators_fly_like_the_numpy_rotors():
    r_np = step_response("crazyflie", "wrench", accel=(1.0, -1.0, 0.5), duration=0.4)
    r_mj = step_response("crazyflie", "rotors", accel=(1.0, -1.0, 0.5), duration=0.4)
    np.testing.assert_allclose(r_mj["accel_along_command"], r_np["accel_along_command"],
                               atol=1e-3)


def test_drag_is_on_by_default_with_the_published_coefficient():
    w = _world()
    w.reset()
    assert w.config.aero_drag
    v = np.array([1.0, -0.5, 0.2])
    w._qvel[0, :3] = v
    rot = np.eye(3)[None]
    drag, _, _ = w._aero_force(rot, w.rotor_thrust, np.arange(1))
    omega = (2 * math.pi / 60) * np.sqrt(w.rotor_thrust[0] / P.kf).sum()
    np.testing.assert_allclose(drag[0], -np.array(P.drag_coeff) * omega * v, rtol=1e-12)


def test_ground_effect_and_downwash_follow_gym_pybullet_drones():
    w = _world(2, ground_effect=True, downwash=True, starts={"name": "line", "spacing": 1.0})
    w.reset()
    w._qpos[:, :3] = [[0.0, 0.0, 0.3], [0.0, 0.0, 1.1]]           # 1 right above 0
    rot = np.broadcast_to(np.eye(3), (2, 3, 3))
    _, other, gain = w._aero_force(rot, w.rotor_thrust, np.arange(1))
    np.testing.assert_allclose(gain[0], 11.36859 * (P.prop_radius / (4 * 0.3)) ** 2)
    alpha = 2267.18 * (P.prop_radius / (4 * 0.8)) ** 2
    assert alpha < w.rotor_thrust[1].sum()                       # below the momentum cap
    assert other[0, 2] == pytest.approx(-alpha)                  # centred below: exp(0) = 1
    assert other[1, 2] == 0.0                                    # nobody above robot 1
    w._qpos[1, 2] = 0.3 + 1e-4                                   # level: the fit diverges
    _, other, _ = w._aero_force(rot, w.rotor_thrust, np.arange(1))
    assert other[0, 2] == 0.0 and other[1, 2] == 0.0


def test_air_density_scales_rotors_and_drag():
    w = _world(air_density=0.9)
    r = 0.9 / REFERENCE_AIR_DENSITY
    assert w.preset.rotor_max_thrust == pytest.approx(r * F_MAX)
    w.reset()
    v = np.array([1.0, 0.0, 0.0])
    w._qvel[0, :3] = v
    drag, _, _ = w._aero_force(np.eye(3)[None], w.rotor_thrust, np.arange(1))
    omega = (2 * math.pi / 60) * np.sqrt(w.rotor_thrust[0] / (r * P.kf)).sum()
    np.testing.assert_allclose(drag[0], -r * np.array(P.drag_coeff) * omega * v, rtol=1e-12)
    with pytest.raises(ConfigError, match="air_density"):
        QuadrotorConfig.from_dict({"air_density": 0.0})
    with pytest.raises(ConfigError, match="rotor_tau"):
        QuadrotorConfig.from_dict({"rotor_tau": -0.1})
    with pytest.raises(ConfigError, match="acceleration_lead"):
        QuadrotorConfig.from_dict({"acceleration_lead": 0.2})


# Crash ------------------------------------------------------------------------------------
def test_a_crashed_vehicle_falls_and_lies_on_the_ground():
    w = _world(2)
    w.reset()
    ang = math.radians(85)                                       # tilt crash in mid-air
    w._qpos[0, 3:] = [math.cos(ang / 2), math.sin(ang / 2), 0.0, 0.0]
    w._push([0])
    z0 = w.positions[0, 0, 2]
    assert z0 > 0.9
    for _ in range(30):                                          # 3 s
        r = w.step(np.zeros((1, 2, 3)))
    assert w.crashed[0] and w.crash_kind[0] == "tilt" and not w.crashed[1]
    assert r.info["n_crashed"][0] == 1 and r.info["crashes_tilt"][0] == 1
    assert w.positions[0, 0, 2] == pytest.approx(w.world_config.robot_radius, abs=5e-3)
    assert np.linalg.norm(w.velocities[0, 0]) < 0.05
    assert not w.rotor_thrust[0].any()


def test_a_vehicle_that_hits_a_crashed_one_on_the_ground_crashes():
    w = _world(2)
    w.reset()
    ang = math.radians(85)
    w._qpos[0, 3:] = [math.cos(ang / 2), math.sin(ang / 2), 0.0, 0.0]
    w._push([0])
    for _ in range(30):
        w.step(np.zeros((1, 2, 3)))
    for _ in range(60):
        delta = w.positions[0, 0] - w.positions[0, 1]
        u = np.zeros((1, 2, 3))
        u[0, 1] = delta / max(np.linalg.norm(delta), 1e-9)
        w.step(u)
        if w.crashed[1]:
            break
    assert w.crash_kind[1] == "robot"


# Presets ----------------------------------------------------------------------------------
def test_presets_respond_differently():
    cf = step_response("crazyflie", "wrench", accel=(2.0, 0.0, 0.0), duration=0.6)
    air = step_response("airsim", "wrench", accel=(2.0, 0.0, 0.0), duration=0.6)
    assert cf["rise_time_s"] < 0.8 * air["rise_time_s"]
    assert cf["first_period_mean_accel"] > 1.15 * air["first_period_mean_accel"]
