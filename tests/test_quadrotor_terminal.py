"""The terminal-velocity planner of the quadrotor inner loop (QuadrotorConfig.terminal_velocity):
it tracks 10 Hz commands better than the shipped velocity feedback, settles a lateral step
without crashing, leaves the default loop alone, and rejects bad option values."""

from __future__ import annotations

import numpy as np
import pytest

from gpg_mujoco.quadrotor import QuadrotorConfig
from gpg_mujoco.quadrotor.analysis import step_response, tracking_error
from gpg_mujoco.quadrotor.control import response_model, terminal_input, terminal_tables
from gpg_mujoco.sim.config import ConfigError


def _ratio(r: dict) -> float:
    return r["rms_error"] / r["rms_command"]


def test_planner_tracks_better_than_the_shipped_loop():
    shipped = tracking_error("crazyflie", seed=0, periods=30)
    planned = tracking_error("crazyflie", seed=0, periods=30, terminal_velocity=True)
    assert not planned["crashed"]
    assert _ratio(planned) < _ratio(shipped) - 0.03
    assert planned["rms_error_per_axis"][2] < shipped["rms_error_per_axis"][2]


def test_lateral_step_settles_without_crash():
    r = step_response("crazyflie", accel=(2.0, 0.0, 0.0), duration=1.0, terminal_velocity=True)
    assert np.isfinite(r["settling_time_s"]) and r["settling_time_s"] < 0.2
    # the shipped loop gains 1.54 m/s^2 x 100 ms in the first period; the capped plan more
    assert 1.6 < r["first_period_mean_accel"] <= 2.0
    assert r["overshoot_rel"] < 0.6
    assert r["steady_state_error_rel"] < 0.05
    assert r["final_tilt_deg"] < 20.0


def test_tables_predict_the_model_exactly():
    """A hold-then-return plan simulated step by step gains what the tables say."""
    a, b = response_model(60.0, 0.5, 60.0)
    dt, steps, tail = 0.002, 50, 15
    t = terminal_tables(a, b, dt, steps, tail)
    from scipy.linalg import expm

    m = np.zeros((5, 5))
    m[0, 1] = 1.0
    m[1:4, 1:4] = a
    m[1:4, 4] = b
    e = expm(m * dt)
    s0, u, c = np.array([0.3, -2.0, 50.0]), 1.7, 0.4
    for left in (50, 30, 15, 7, 1):
        x = np.r_[0.0, s0]
        held = left - tail if left > tail else left
        for j in range(left):
            x = e[:4, :4] @ x + e[:4, 4] * (u if j < held else c)
        assert x[0] == pytest.approx(t.vel_state[left] @ s0 + t.vel_u[left] * u
                                     + t.vel_c[left] * c)
        assert x[1] == pytest.approx(t.end_state[left] @ s0 + t.end_u[left] * u
                                     + t.end_c[left] * c)
    # with no soft terms the chosen input meets the wanted velocity exactly
    u = terminal_input(t, np.array([40]), s0[None], np.array([0.05]), np.array([c]), 0.0, 0.0)
    gained = t.vel_state[40] @ s0 + t.vel_u[40] * u[0] + t.vel_c[40] * c
    assert gained == pytest.approx(0.05)


def test_option_is_off_by_default():
    cfg = QuadrotorConfig()
    assert cfg.terminal_velocity is False
    assert cfg.terminal_return == pytest.approx(0.03)          # the preset's


@pytest.mark.parametrize("kw, match", [
    ({"terminal_velocity": "yes"}, r"^terminal_velocity must be true or false, got 'yes'$"),
    ({"terminal_return": -0.01}, r"^terminal_return must be in \[0, control_timestep = 0\.1\) s"),
    ({"terminal_return": 0.1}, r"^terminal_return must be in \[0, control_timestep = 0\.1\) s"),
    ({"terminal_return": True}, r"^terminal_return must be in"),
])
def test_bad_option_values_are_rejected(kw, match):
    with pytest.raises(ConfigError, match=match) as info:
        QuadrotorConfig.from_dict(kw)
    assert isinstance(info.value, ValueError) and "\n" not in str(info.value)
