"""Acceleration -> (thrust, attitude) converter, the geometric attitude loop and the rotor
mixer, all vectorised over vehicles.

Conventions (z up, ZYX Euler angles, AirSim's API): positive pitch tilts the rotor axis towards
+x (accelerates forward, +x body); positive roll tilts it towards -y (accelerates right, -y
body). Quaternions are w-first, as in MuJoCo.

The exact map (differential flatness, Mellinger & Kumar 2011): t = a_d + g e3,
thrust T = m |t|, rotor axis b3_d = t / |t|; with yaw psi,
roll = asin((t_x sin psi - t_y cos psi) / |t|) and pitch = atan2(t_x cos psi + t_y sin psi, t_z),
so that Rz(psi) Ry(pitch) Rx(roll) e3 = b3_d exactly. Limits, applied in this order:
1. t_z >= min_vertical_fraction * g (the rotors cannot pull down; a_z >= -(1 - f) g);
2. tilt: |t_xy| <= t_z tan(max_tilt) (horizontal part shortened, vertical part kept);
3. thrust: m |t| <= max_thrust, shortening the horizontal part first (altitude has priority),
   then the vertical part if even m t_z exceeds it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gpg_mujoco.quadrotor.model import GRAVITY, ROTOR_SPIN, QuadrotorPreset


@dataclass(frozen=True)
class Commands:
    """Converter output, all with the leading shape of the input accelerations."""

    thrust: np.ndarray       # (...,) N
    quat: np.ndarray         # (..., 4) desired attitude, w-first
    roll: np.ndarray         # (...,) rad
    pitch: np.ndarray        # (...,) rad
    achievable: np.ndarray   # (..., 3) the acceleration the clipped command asks for


def acceleration_to_commands(accel: np.ndarray, mass: float, max_thrust: float,
                             max_tilt: float = math.radians(30.0), yaw: float | np.ndarray = 0.0,
                             min_vertical_fraction: float = 0.1,
                             gravity: float = GRAVITY) -> Commands:
    """Map desired accelerations (..., 3) in m/s^2 (world frame, z up) to thrust + attitude."""
    a = np.asarray(accel, dtype=np.float64)
    t = a.copy()
    t[..., 2] += gravity
    tz = np.maximum(t[..., 2], min_vertical_fraction * gravity)
    txy = t[..., :2]
    h = np.linalg.norm(txy, axis=-1)
    h_max = tz * math.tan(max_tilt)
    # Thrust limit: |t| <= T_max / m. Vertical part first, horizontal part gets the rest.
    t_cap = max_thrust / mass
    tz = np.minimum(tz, t_cap)
    h_max = np.minimum(h_max, np.sqrt(np.maximum(t_cap**2 - tz**2, 0.0)))
    scale = np.where(h > h_max, h_max / np.maximum(h, 1e-12), 1.0)
    txy = txy * scale[..., None]
    t = np.concatenate([txy, tz[..., None]], axis=-1)
    norm = np.linalg.norm(t, axis=-1)
    psi = np.broadcast_to(np.asarray(yaw, dtype=np.float64), norm.shape)
    s, c = np.sin(psi), np.cos(psi)
    roll = np.arcsin(np.clip((t[..., 0] * s - t[..., 1] * c) / norm, -1.0, 1.0))
    pitch = np.arctan2(t[..., 0] * c + t[..., 1] * s, t[..., 2])
    quat = euler_zyx_to_quat(roll, pitch, psi)
    achievable = t.copy()
    achievable[..., 2] -= gravity
    return Commands(mass * norm, quat, roll, pitch, achievable)


def euler_zyx_to_quat(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Quaternion (w-first) of Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack([cy * cp * cr + sy * sp * sr,
                     cy * cp * sr - sy * sp * cr,
                     cy * sp * cr + sy * cp * sr,
                     sy * cp * cr - cy * sp * sr], axis=-1)


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4), w-first."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def roll_pitch_of(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ZYX roll and pitch (rad) of quaternions (..., 4)."""
    r = quat_to_mat(q)
    pitch = np.arcsin(np.clip(-r[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    return roll, pitch


def attitude_error(rot: np.ndarray, rot_des: np.ndarray) -> np.ndarray:
    """e_R = vee(R_d^T R - R^T R_d) / 2 (N, 3): the SO(3) attitude error both loops act on."""
    e = np.matmul(rot_des.transpose(0, 2, 1), rot)       # R_d^T R
    e_r = np.empty(rot.shape[:-2] + (3,))
    e_r[:, 0] = e[:, 2, 1] - e[:, 1, 2]
    e_r[:, 1] = e[:, 0, 2] - e[:, 2, 0]
    e_r[:, 2] = e[:, 1, 0] - e[:, 0, 1]
    e_r *= 0.5
    return e_r


def gyroscopic(omega: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """omega x (I omega) (N, 3): the torque both attitude loops add to cancel body coupling."""
    i_w = inertia * omega
    gyro = np.empty_like(omega)
    gyro[:, 0] = omega[:, 1] * i_w[:, 2] - omega[:, 2] * i_w[:, 1]
    gyro[:, 1] = omega[:, 2] * i_w[:, 0] - omega[:, 0] * i_w[:, 2]
    gyro[:, 2] = omega[:, 0] * i_w[:, 1] - omega[:, 1] * i_w[:, 0]
    return gyro


def attitude_torque(rot: np.ndarray, rot_des: np.ndarray, omega: np.ndarray,
                    inertia: np.ndarray, k_r: float, k_w: float,
                    max_torque: float = np.inf) -> np.ndarray:
    """Geometric SO(3) attitude loop (Lee et al. 2010), body-frame torque (N, 3).

    e_R = vee(R_d^T R - R^T R_d) / 2, tau = I (-k_R e_R - k_w omega) + omega x I omega, with
    the norm capped at max_torque (direction kept, like the native orientation servo). The
    rotor-level vehicles leave the cap at infinity: their mixer saturates per rotor instead.
    """
    e_r = attitude_error(rot, rot_des)
    tau = inertia * (-k_r * e_r - k_w * omega) + gyroscopic(omega, inertia)
    if not np.isfinite(max_torque):
        return tau
    norm = np.linalg.norm(tau, axis=1, keepdims=True)
    return tau * np.minimum(1.0, max_torque / np.maximum(norm, 1e-15))


def _braking_rate(err: np.ndarray, accel: np.ndarray, k: float) -> np.ndarray:
    """ArduPilot's sqrt_controller: k err near zero, sqrt(2 a (err - a / 2k^2)) beyond a / k^2."""
    linear = accel / (k * k)
    return np.where(err <= linear, k * err,
                    np.sqrt(2.0 * accel * np.maximum(err - 0.5 * linear, 0.0)))


def sqrt_attitude_torque(rot: np.ndarray, rot_des: np.ndarray, omega: np.ndarray,
                         inertia: np.ndarray, k_angle: float, k_yaw: float, k_rate: float,
                         max_accel: np.ndarray, lookahead: float = 0.0,
                         accel_now: np.ndarray | None = None) -> np.ndarray:
    """Near-time-optimal attitude loop, body-frame torque (N, 3).

    The angle error e_R (as in `attitude_torque`) and the body rate are predicted `lookahead`
    s ahead under the angular acceleration the rotors give now (`accel_now`, (N, 3): the
    torque a lagging rotor still delivers), which keeps the loop damped across the rotor lag.
    The predicted error asks for the body rate that can still be braked to zero at the
    angular acceleration a = max_accel ((3,) or (N, 3)) when the error closes: k e near zero,
    sqrt(2 a (|e| - a / 2k^2)) beyond a / k^2 (ArduPilot's square-root controller), with
    k = k_angle for the roll/pitch error vector and k_yaw for yaw. Roll and pitch share one
    rotor margin in the X layout (|a_x| / A_x + |a_y| / A_y <= 1), so their braking plans on
    what that margin gives along the error. A proportional rate loop (k_rate) follows, its
    angular acceleration clipped to the same limits. Why not a linear PD: it either saturates
    the rotors on large errors or is slow on small ones; and a, set below the rotors' full
    authority, leaves them room to overdrive their lag.
    """
    e_r = attitude_error(rot, rot_des)
    w_eff = omega
    if lookahead > 0:
        acc = np.zeros_like(omega) if accel_now is None else accel_now
        e_r += lookahead * omega + 0.5 * lookahead ** 2 * acc
        w_eff = omega + lookahead * acc
    a = np.broadcast_to(np.asarray(max_accel, dtype=np.float64), omega.shape)
    a = np.maximum(a, 1e-9)
    # roll/pitch as one vector: the braking plans on what the shared margin gives along it
    e_rp = e_r[:, :2]
    mag = np.linalg.norm(e_rp, axis=1)
    d = e_rp / np.maximum(mag, 1e-12)[:, None]
    a_rp = 1.0 / np.maximum(np.abs(d[:, 0]) / a[:, 0] + np.abs(d[:, 1]) / a[:, 1], 1e-12)
    omega_d = np.empty_like(omega)
    omega_d[:, :2] = -d * _braking_rate(mag, a_rp, k_angle)[:, None]
    omega_d[:, 2] = -np.sign(e_r[:, 2]) * _braking_rate(np.abs(e_r[:, 2]), a[:, 2], k_yaw)
    alpha = k_rate * (omega_d - w_eff)
    share = np.abs(alpha[:, 0]) / a[:, 0] + np.abs(alpha[:, 1]) / a[:, 1]
    alpha[:, :2] /= np.maximum(share, 1.0)[:, None]
    alpha[:, 2] = np.clip(alpha[:, 2], -a[:, 2], a[:, 2])
    return inertia * alpha + gyroscopic(omega, inertia)


def mix(thrust: np.ndarray, torque: np.ndarray, preset: QuadrotorPreset) -> np.ndarray:
    """Rotor thrusts (..., 4) in [0, rotor_max_thrust] for a collective thrust (...,) and a
    body torque (..., 3), X layout (model.ROTOR_LAYOUT, model.ROTOR_SPIN).

    The exact inverse of f -> (sum f, sum y f, -sum x f, km/kf sum s f) when every rotor
    fits; otherwise the priority is roll/pitch, then yaw, then collective: tilt errors grow
    into position errors and crashes, a yaw error is harmless for a point-mass policy, and a
    collective error only changes the climb rate briefly.
    1. roll/pitch: the zero-sum rotor differences, scaled down (direction kept) only if their
       spread alone exceeds the rotor range;
    2. yaw: scaled down to the largest part that still fits beside roll/pitch;
    3. collective: clipped to the band that keeps every rotor in range, i.e. reduced (or
       raised near idle) rather than clipping the torques.
    """
    f_max = preset.rotor_max_thrust
    pos = preset.rotor_positions
    a2 = 4.0 * (preset.arm_length ** 2 / 2.0)          # sum of y_k^2 (= sum of x_k^2)
    tau = np.asarray(torque, dtype=np.float64)
    rp = (tau[..., 0:1] * pos[:, 1] - tau[..., 1:2] * pos[:, 0]) / a2
    spread = rp.max(axis=-1, keepdims=True) - rp.min(axis=-1, keepdims=True)
    rp *= np.minimum(1.0, f_max / np.maximum(spread, 1e-300))
    u = tau[..., 2:3] / (4.0 * preset.torque_ratio)     # yaw part per rotor, times spin
    yaw = ROTOR_SPIN * u
    up = yaw > 0
    room = (f_max - np.where(up, rp, -np.inf).max(axis=-1, keepdims=True)
            + np.where(~up, rp, np.inf).min(axis=-1, keepdims=True))
    scale = np.clip(room / np.maximum(2.0 * np.abs(u), 1e-300), 0.0, 1.0)
    diff = rp + yaw * scale
    lo = -diff.min(axis=-1, keepdims=True)
    hi = f_max - diff.max(axis=-1, keepdims=True)
    collective = np.clip(np.asarray(thrust, dtype=np.float64)[..., None] / 4.0, lo,
                         np.maximum(lo, hi))
    return np.clip(collective + diff, 0.0, f_max)


def rotor_wrench(rotor_thrust: np.ndarray, preset: QuadrotorPreset) -> tuple[np.ndarray,
                                                                              np.ndarray]:
    """Collective thrust (...,) and body torque (..., 3) of rotor thrusts (..., 4)."""
    pos = preset.rotor_positions
    f = np.asarray(rotor_thrust, dtype=np.float64)
    torque = np.stack([f @ pos[:, 1], -(f @ pos[:, 0]),
                       preset.torque_ratio * (f @ ROTOR_SPIN)], axis=-1)
    return f.sum(axis=-1), torque


def response_model(omega: float, zeta: float, pole: float = math.inf
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (A, B) of a unit-gain closed loop h = G(s) u: with a finite `pole`,
    G = omega^2 pole / ((s^2 + 2 zeta omega s + omega^2)(s + pole)), state (h, h', h'');
    with pole = inf, G = omega^2 / (s^2 + 2 zeta omega s + omega^2), state (h, h'); with
    omega = inf, a first-order lag G = zeta / (s + zeta), state (h,) (zeta is then 1 / tau)."""
    if math.isinf(omega):
        return np.array([[-zeta]]), np.array([zeta])
    if math.isinf(pole):
        return (np.array([[0.0, 1.0], [-omega ** 2, -2 * zeta * omega]]),
                np.array([0.0, omega ** 2]))
    c2 = 2 * zeta * omega + pole
    c1 = omega ** 2 + 2 * zeta * omega * pole
    c0 = omega ** 2 * pole
    return (np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-c0, -c1, -c2]]),
            np.array([0.0, 0.0, c0]))


@dataclass(frozen=True)
class TerminalTables:
    """Period-end predictions of a linear response model, one row per number of physics steps
    left in the control period (index 1..steps; row 0 unused). With the model's state s (n,)
    now, the input u held for the first `steps left - tail` steps (all of them when no more
    than `tail` are left) and the reference c after it:
    velocity gained = vel_state @ s + vel_u u + vel_c c, period-end h = end_state @ s +
    end_u u + end_c c."""

    vel_state: np.ndarray   # (steps + 1, n)
    vel_u: np.ndarray       # (steps + 1,)
    vel_c: np.ndarray
    end_state: np.ndarray   # (steps + 1, n)
    end_u: np.ndarray
    end_c: np.ndarray


def terminal_tables(a: np.ndarray, b: np.ndarray, dt: float, steps: int, tail: int
                    ) -> TerminalTables:
    """`TerminalTables` of the model s' = a s + b u, h = s[0], v' = h, discretised exactly
    (zero-order hold over each physics step of dt)."""
    from scipy.linalg import expm

    n = len(b)
    m = np.zeros((n + 2, n + 2))            # augmented (v, s, u)
    m[0, 1] = 1.0
    m[1:n + 1, 1:n + 1] = a
    m[1:n + 1, n + 1] = b
    e = expm(m * dt)
    ad, bd = e[:n + 1, :n + 1], e[:n + 1, n + 1]
    powers = [np.eye(n + 1)]
    for _ in range(steps):
        powers.append(ad @ powers[-1])
    g = np.array([p @ bd for p in powers[:steps]])       # g[i] = Ad^i Bd, (steps, n + 1)
    vs, vu, vc = np.zeros((steps + 1, n)), np.zeros(steps + 1), np.zeros(steps + 1)
    es, eu, ec = np.zeros((steps + 1, n)), np.zeros(steps + 1), np.zeros(steps + 1)
    for left in range(1, steps + 1):
        held = left - tail if left > tail else left
        q = g[left - held:left].sum(axis=0)             # the input's steps come first
        r = g[:left - held].sum(axis=0)
        vs[left], es[left] = powers[left][0, 1:], powers[left][1, 1:]
        vu[left], eu[left] = q[0], q[1]
        vc[left], ec[left] = r[0], r[1]
    return TerminalTables(vs, vu, vc, es, eu, ec)


def terminal_input(tables: TerminalTables, left: np.ndarray, state: np.ndarray,
                   need: np.ndarray, ref: np.ndarray, effort: float, settle: float
                   ) -> np.ndarray:
    """The input u (...,) whose plan (`TerminalTables`) gains the velocity `need` (...,) by the
    period's end from the model state `state` (..., n), `left` (...,) physics steps before it,
    least squares with two soft terms: effort (u - ref)^2 and settle (end h - ref)^2, ref the
    command's own value (weights in s^2). Near the end the input loses its grip on the
    period's velocity and the soft terms take over: u -> ref."""
    t = tables
    vu, eu = t.vel_u[left], t.end_u[left]
    miss = need - (t.vel_state[left] * state).sum(axis=-1) - t.vel_c[left] * ref
    off = ref - (t.end_state[left] * state).sum(axis=-1) - t.end_c[left] * ref
    return (vu * miss + effort * ref + settle * eu * off) / (vu * vu + effort + settle * eu * eu)
