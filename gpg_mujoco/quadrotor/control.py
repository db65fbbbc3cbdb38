"""Acceleration -> (thrust, attitude) converter and the geometric attitude loop, vectorised.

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

from gpg_mujoco.quadrotor.model import GRAVITY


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


def attitude_torque(rot: np.ndarray, rot_des: np.ndarray, omega: np.ndarray,
                    inertia: np.ndarray, k_r: float, k_w: float, max_torque: float
                    ) -> np.ndarray:
    """Geometric SO(3) attitude loop (Lee et al. 2010), body-frame torque (N, 3).

    e_R = vee(R_d^T R - R^T R_d) / 2, tau = I (-k_R e_R - k_w omega) + omega x I omega, with
    the norm capped at max_torque (direction kept, like the native orientation servo).
    """
    e = np.matmul(rot_des.transpose(0, 2, 1), rot)       # R_d^T R
    e_r = np.empty_like(omega)
    e_r[:, 0] = e[:, 2, 1] - e[:, 1, 2]
    e_r[:, 1] = e[:, 0, 2] - e[:, 2, 0]
    e_r[:, 2] = e[:, 1, 0] - e[:, 0, 1]
    e_r *= 0.5
    i_w = inertia * omega
    gyro = np.empty_like(omega)                           # omega x (I omega)
    gyro[:, 0] = omega[:, 1] * i_w[:, 2] - omega[:, 2] * i_w[:, 1]
    gyro[:, 1] = omega[:, 2] * i_w[:, 0] - omega[:, 0] * i_w[:, 2]
    gyro[:, 2] = omega[:, 0] * i_w[:, 1] - omega[:, 1] * i_w[:, 0]
    tau = inertia * (-k_r * e_r - k_w * omega) + gyro
    norm = np.linalg.norm(tau, axis=1, keepdims=True)
    return tau * np.minimum(1.0, max_torque / np.maximum(norm, 1e-15))
