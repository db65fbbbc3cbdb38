"""ORCA (van den Berg, Guy, Lin, Manocha, "Reciprocal n-body collision avoidance", 2011).

A vectorised numpy port of RVO2's `Agent::computeNewVelocity` for disk robots (and static
disk obstacles), run for every robot of every episode at once:

* per neighbour, a half-plane of allowed velocities (the ORCA line): the smallest change u
  of the relative velocity that leaves the truncated velocity obstacle; each robot takes
  half of it (reciprocity), a static obstacle leaves all of it to the robot;
* the new velocity is the one closest to the preferred velocity inside every half-plane and
  the speed disc (incremental 2-D LP, RVO2's `linearProgram1/2`);
* when the half-planes are infeasible (dense scenes), the velocity that minimises the largest
  violation of the robot-robot lines while keeping the obstacle lines hard (`linearProgram3`).

The LP is sequential per robot but vectorised over the (episode, robot) rows: each of the
L = obstacle + neighbour lines is one batched numpy step. Lines are kept in RVO2's order
(obstacles first, then neighbours nearest first), so results match RVO2 up to float32 error
(see tests/test_orca.py, which compares with the `pyrvo` binding when it is installed).

ORCA is *not* collision-free in dense, infeasible scenes with exact radii; inflate the radius
(`radius_margin`, default 10%) and keep the horizon short: a long one deadlocks (four robots
crossing at right angles jam at tau = 2 s, in RVO2 as here, and pass at tau = 1 s).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from gpg_mujoco.sim.observation import DENSE_MAX, dot_last, gather, kdtree, tree_knn

__all__ = ["ORCABaseline", "ORCAParams", "orca_lines", "orca_velocities", "solve_lines"]

_EPS = 1e-5  # RVO_EPSILON


@dataclass(frozen=True)
class ORCAParams:
    """RVO2's per-agent parameters (times in s, distances in m).

    time_horizon:      how far ahead robot-robot collisions are avoided (tau).
    time_horizon_obst: the same for static obstacles.
    neighbor_dist:     robots farther than this are ignored (None: 2 * max_speed * tau + 4r).
    max_neighbors:     at most this many nearest robots give a line.
    radius_margin:     fractional radius inflation (0.1 = 10%).
    """

    time_horizon: float = 1.0
    time_horizon_obst: float = 1.0
    neighbor_dist: float | None = None
    max_neighbors: int = 10
    radius_margin: float = 0.1

    def __post_init__(self) -> None:
        if not (self.time_horizon > 0 and self.time_horizon_obst > 0):
            raise ValueError("time_horizon and time_horizon_obst must be > 0")
        if self.max_neighbors < 0:
            raise ValueError(f"max_neighbors must be >= 0, got {self.max_neighbors}")
        if self.radius_margin < 0:
            raise ValueError(f"radius_margin must be >= 0, got {self.radius_margin}")


def _det(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


_dot = dot_last  # (a * b).sum(-1), the same numbers, several times faster on 2-D vectors


# ------------------------------------------------------------------------------------------
# ORCA lines
# ------------------------------------------------------------------------------------------


def _lines(rel_pos: np.ndarray, rel_vel: np.ndarray, vel: np.ndarray, combined: np.ndarray,
           tau: float, dt: float, share: float) -> tuple[np.ndarray, np.ndarray]:
    """RVO2's ORCA line for each (agent, neighbour) pair; arrays (..., 2); combined (...)."""
    inv_tau = 1.0 / tau
    dist_sq = _dot(rel_pos, rel_pos)
    r_sq = combined * combined
    # Not colliding: leave the truncated cone (cut-off circle or one of the legs).
    w = rel_vel - inv_tau * rel_pos
    w_len_sq = _dot(w, w)
    dot1 = _dot(w, rel_pos)
    on_circle = (dot1 < 0.0) & (dot1 * dot1 > r_sq * w_len_sq)
    w_len = np.sqrt(w_len_sq)
    unit_w = w / np.maximum(w_len, 1e-12)[..., None]
    dir_c = np.stack([unit_w[..., 1], -unit_w[..., 0]], -1)
    u_c = (combined * inv_tau - w_len)[..., None] * unit_w
    leg = np.sqrt(np.maximum(dist_sq - r_sq, 0.0))
    px, py = rel_pos[..., 0], rel_pos[..., 1]
    safe_d = np.maximum(dist_sq, 1e-12)
    left = _det(rel_pos, w) > 0.0
    dir_l = np.stack([px * leg - py * combined, px * combined + py * leg], -1) / safe_d[..., None]
    dir_r = -np.stack([px * leg + py * combined, -px * combined + py * leg], -1) \
        / safe_d[..., None]
    dir_leg = np.where(left[..., None], dir_l, dir_r)
    u_leg = _dot(rel_vel, dir_leg)[..., None] * dir_leg - rel_vel
    direction = np.where(on_circle[..., None], dir_c, dir_leg)
    u = np.where(on_circle[..., None], u_c, u_leg)
    # Colliding: leave the collision within one time step.
    colliding = dist_sq <= r_sq
    w2 = rel_vel - rel_pos / dt
    w2_len = np.sqrt(_dot(w2, w2))
    unit_w2 = w2 / np.maximum(w2_len, 1e-12)[..., None]
    dir2 = np.stack([unit_w2[..., 1], -unit_w2[..., 0]], -1)
    u2 = (combined / dt - w2_len)[..., None] * unit_w2
    direction = np.where(colliding[..., None], dir2, direction)
    u = np.where(colliding[..., None], u2, u)
    return vel + share * u, direction


def _neighbours(pos: np.ndarray, k: int, max_dist: float) -> tuple[np.ndarray, np.ndarray]:
    """Up to k nearest other robots within max_dist, nearest first: idx (B,N,k), mask."""
    b, n = pos.shape[:2]
    k = min(k, n - 1)
    if k <= 0:
        return np.zeros((b, n, 0), dtype=np.int64), np.zeros((b, n, 0), dtype=bool)
    if n > DENSE_MAX:  # exact kNN from a KD-tree per episode: O(N k log N), not O(N^2)
        idx = np.empty((b, n, k), dtype=np.int64)
        dist = np.empty((b, n, k))
        for e in range(b):
            idx[e], dist[e] = tree_knn(kdtree(pos[e]), pos[e], k, exclude_self=True)
        return idx, dist < max_dist
    d = pos[:, :, None, :] - pos[:, None, :, :]
    d2 = np.einsum("bijk,bijk->bij", d, d)
    d2[:, np.arange(n), np.arange(n)] = np.inf
    if k < n - 1:
        idx = np.argpartition(d2, k - 1, axis=2)[:, :, :k]
    else:
        idx = np.broadcast_to(np.argsort(d2, axis=2)[:, :, :k], (b, n, k))
    dk = np.take_along_axis(d2, idx, 2)
    order = np.argsort(dk, axis=2, kind="stable")
    idx = np.take_along_axis(idx, order, 2)
    dk = np.take_along_axis(dk, order, 2)
    return idx, dk < max_dist * max_dist


def orca_lines(positions: np.ndarray, velocities: np.ndarray, radius: float, dt: float,
               params: ORCAParams, max_speed: float, obstacles: np.ndarray | None = None,
               obstacle_radius: float = 0.0
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """ORCA half-planes of every robot: points, directions (B,N,L,2), valid (B,N,L), n_obst.

    The first `n_obst` lines (static disk obstacles, full responsibility) are hard; the rest
    (robots, half responsibility) may be relaxed by the least-violation fallback. A velocity
    v satisfies line l when det(direction_l, point_l - v) <= 0.
    """
    pos = np.asarray(positions, dtype=np.float64)
    vel = np.asarray(velocities, dtype=np.float64)
    b, n = pos.shape[:2]
    r = radius * (1.0 + params.radius_margin)
    reach = params.neighbor_dist
    if reach is None:
        reach = 2.0 * max_speed * params.time_horizon + 4.0 * r
    idx, mask = _neighbours(pos, params.max_neighbors, reach)
    rel_pos = gather(pos, idx) - pos[:, :, None, :]
    rel_vel = vel[:, :, None, :] - gather(vel, idx)
    comb = np.full(idx.shape, 2.0 * r)
    p_rob, d_rob = _lines(rel_pos, rel_vel, vel[:, :, None, :], comb, params.time_horizon, dt,
                          0.5)
    k = 0 if obstacles is None else np.asarray(obstacles).shape[1]
    if k:
        obs = np.asarray(obstacles, dtype=np.float64)
        rel_o = obs[:, None, :, :] - pos[:, :, None, :]
        comb_o = np.full(rel_o.shape[:3], r + obstacle_radius * (1.0 + params.radius_margin))
        reach_o = max_speed * params.time_horizon_obst + comb_o
        mask_o = _dot(rel_o, rel_o) < reach_o * reach_o
        p_obs, d_obs = _lines(rel_o, vel[:, :, None, :], vel[:, :, None, :], comb_o,
                              params.time_horizon_obst, dt, 1.0)
        p_rob = np.concatenate([p_obs, p_rob], axis=2)
        d_rob = np.concatenate([d_obs, d_rob], axis=2)
        mask = np.concatenate([mask_o, mask], axis=2)
    return p_rob, d_rob, mask, k


# ------------------------------------------------------------------------------------------
# 2-D linear programs (RVO2's linearProgram1/2/3), vectorised over rows
# ------------------------------------------------------------------------------------------


def _lp1(P: np.ndarray, D: np.ndarray, V: np.ndarray, i: int, radius: np.ndarray,
         opt: np.ndarray, dir_opt: bool) -> tuple[np.ndarray, np.ndarray]:
    """Best point on line i inside the disc and lines < i: (ok (A,), result (A,2))."""
    p, d = P[:, i], D[:, i]
    dot = _dot(p, d)
    disc = dot * dot + radius * radius - _dot(p, p)
    ok = disc >= 0.0
    s = np.sqrt(np.maximum(disc, 0.0))
    t_left, t_right = -dot - s, -dot + s
    if i > 0:
        Dj, Pj, vj = D[:, :i], P[:, :i], V[:, :i]
        denom = _det(d[:, None, :], Dj)
        numer = _det(Dj, p[:, None, :] - Pj)
        par = np.abs(denom) <= _EPS
        ok &= ~(vj & par & (numer < 0.0)).any(axis=1)
        t = numer / np.where(par, 1.0, denom)
        use = vj & ~par
        t_right = np.minimum(t_right, np.where(use & (denom >= 0.0), t, np.inf).min(axis=1))
        t_left = np.maximum(t_left, np.where(use & (denom < 0.0), t, -np.inf).max(axis=1))
        ok &= t_left <= t_right
    if dir_opt:
        t = np.where(_dot(opt, d) > 0.0, t_right, t_left)
    else:
        t = np.clip(_dot(d, opt - p), t_left, np.maximum(t_left, t_right))
    return ok, p + t[:, None] * d


def _lp2(P: np.ndarray, D: np.ndarray, V: np.ndarray, radius: np.ndarray, opt: np.ndarray,
         dir_opt: bool) -> tuple[np.ndarray, np.ndarray]:
    """Velocity closest to opt (or furthest along opt) inside all valid lines and the disc.

    Returns (fail (A,) index of the first infeasible line, L if none; result (A,2)).
    """
    a, n_lines = V.shape
    if dir_opt:
        result = opt * radius[:, None]
    else:
        norm = np.sqrt(_dot(opt, opt))
        result = np.where((norm > radius)[:, None],
                          opt / np.maximum(norm, 1e-12)[:, None] * radius[:, None], opt)
    fail = np.full(a, n_lines, dtype=np.int64)
    active = np.ones(a, dtype=bool)
    for i in range(n_lines):
        viol = active & V[:, i] & (_det(D[:, i], P[:, i] - result) > 0.0)
        if not viol.any():
            continue
        rows = np.flatnonzero(viol)
        ok, res = _lp1(P[rows], D[rows], V[rows], i, radius[rows], opt[rows], dir_opt)
        result[rows[ok]] = res[ok]
        bad = rows[~ok]
        fail[bad] = i
        active[bad] = False
    return fail, result


def _lp3(P: np.ndarray, D: np.ndarray, V: np.ndarray, n_obst: int, begin: np.ndarray,
         radius: np.ndarray, result: np.ndarray) -> np.ndarray:
    """Least-violation fallback: minimise the largest violation of the robot lines."""
    a, n_lines = V.shape
    result = result.copy()
    distance = np.zeros(a)
    for i in range(int(begin.min()), n_lines):
        viol = (begin <= i) & V[:, i] & (_det(D[:, i], P[:, i] - result) > distance)
        if not viol.any():
            continue
        rows = np.flatnonzero(viol)
        di, pi = D[rows, i], P[rows, i]
        # Lines j in [n_obst, i) projected on line i: the bisectors of the violations.
        Pj, Dj, Vj = P[rows, n_obst:i], D[rows, n_obst:i], V[rows, n_obst:i]
        det_ij = _det(di[:, None, :], Dj)
        par = np.abs(det_ij) <= _EPS
        same = par & (_dot(di[:, None, :], Dj) > 0.0)
        t = _det(Dj, pi[:, None, :] - Pj) / np.where(par, 1.0, det_ij)
        proj_p = np.where(par[..., None], 0.5 * (pi[:, None, :] + Pj),
                          pi[:, None, :] + t[..., None] * di[:, None, :])
        proj_d = Dj - di[:, None, :]
        proj_d = proj_d / np.maximum(np.sqrt(_dot(proj_d, proj_d)), 1e-12)[..., None]
        proj_v = Vj & ~same
        PP = np.concatenate([P[rows, :n_obst], proj_p], axis=1)
        DD = np.concatenate([D[rows, :n_obst], proj_d], axis=1)
        VV = np.concatenate([V[rows, :n_obst], proj_v], axis=1)
        opt = np.stack([-di[:, 1], di[:, 0]], axis=1)
        fail, res = _lp2(PP, DD, VV, radius[rows], opt, True)
        ok = fail >= VV.shape[1]
        result[rows[ok]] = res[ok]
        distance[rows] = _det(di, pi - result[rows])
    return result


def solve_lines(points: np.ndarray, directions: np.ndarray, valid: np.ndarray, n_obst: int,
                pref_velocities: np.ndarray, max_speed: float | np.ndarray,
                return_infeasible: bool = False
                ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """New velocities (..., 2) from ORCA lines (..., L, 2), as RVO2 computes them.

    `return_infeasible`: also return a bool array (...) marking the rows whose lines leave no
    velocity within the speed limit, which the least-violation fallback solved instead. In a
    packed crowd that is where ORCA stops guaranteeing anything."""
    shape = pref_velocities.shape
    n_lines = points.shape[-2]
    P = points.reshape(-1, n_lines, 2)
    D = directions.reshape(-1, n_lines, 2)
    V = valid.reshape(-1, n_lines)
    opt = np.asarray(pref_velocities, dtype=np.float64).reshape(-1, 2)
    radius = np.broadcast_to(np.asarray(max_speed, dtype=np.float64), shape[:-1]).reshape(-1)
    fail, result = _lp2(P, D, V, radius, opt, False)
    bad = fail < n_lines
    if bad.any():
        rows = np.flatnonzero(bad)
        result[rows] = _lp3(P[rows], D[rows], V[rows], n_obst, fail[rows], radius[rows],
                            result[rows])
    if return_infeasible:
        return result.reshape(shape), bad.reshape(shape[:-1])
    return result.reshape(shape)


def orca_velocities(positions: np.ndarray, velocities: np.ndarray, pref_velocities: np.ndarray,
                    radius: float, max_speed: float, dt: float,
                    params: ORCAParams | None = None, obstacles: np.ndarray | None = None,
                    obstacle_radius: float = 0.0) -> np.ndarray:
    """ORCA-safe velocities (B,N,2) for robots at `positions` moving at `velocities`.

    pref_velocities: what each robot would like to do (m/s). 2-D inputs (N,2) are one episode.
    """
    params = params or ORCAParams()
    pos = np.asarray(positions, dtype=np.float64)
    single = pos.ndim == 2
    if single:
        pos = pos[None]
        velocities = np.asarray(velocities)[None]
        pref_velocities = np.asarray(pref_velocities)[None]
        obstacles = None if obstacles is None else np.asarray(obstacles)[None]
    P, D, V, k = orca_lines(pos, velocities, radius, dt, params, max_speed, obstacles,
                            obstacle_radius)
    out = solve_lines(P, D, V, k, np.asarray(pref_velocities, dtype=np.float64), max_speed)
    return out[0] if single else out


# ------------------------------------------------------------------------------------------
# A stand-alone ORCA baseline controller
# ------------------------------------------------------------------------------------------


class ORCABaseline:
    """Decentralised ORCA: prefer the straight line to the CAPT-assigned goal, avoid with ORCA.

    The assignment (squared distances) is solved once per episode, at its first step. Works as
    an `evaluation` controller `(obs, world) -> actions`; point-mass robots track the ORCA
    velocity with a = (drag v_safe + k (v_safe - v)) / max_accel.
    """

    def __init__(self, params: ORCAParams | None = None, speed_fraction: float = 1.0,
                 gain: float = 4.0) -> None:
        self.params = params or ORCAParams()
        self.speed_fraction = speed_fraction
        self.gain = gain
        self.targets: np.ndarray | None = None

    def __call__(self, obs: dict[str, np.ndarray], world: Any) -> np.ndarray:
        cfg = world.config
        pos, vel = world.positions, world.velocities
        if self.targets is None or self.targets.shape != pos.shape:
            self.targets = np.zeros_like(pos)
            fresh = np.arange(len(pos))
        else:
            fresh = np.flatnonzero(world.steps == 0)
        for b in fresh:
            d = world.goals[b][None, :, :] - pos[b][:, None, :]
            rows, cols = linear_sum_assignment(np.einsum("ijk,ijk->ij", d, d))
            self.targets[b, rows] = world.goals[b][cols]
        v_max = self.speed_fraction * cfg.max_speed
        delta = self.targets - pos
        dist = np.linalg.norm(delta, axis=-1, keepdims=True)
        pref = delta / np.maximum(dist / v_max, cfg.control_timestep)
        safe = orca_velocities(pos, vel, pref, cfg.robot_radius, v_max, cfg.control_timestep,
                               self.params, world.obstacles if cfg.n_obstacles else None,
                               cfg.obstacle_radius)
        return velocity_to_action(cfg, safe, vel, self.gain)


def velocity_to_action(cfg: Any, v_safe: np.ndarray, v: np.ndarray, gain: float = 4.0
                       ) -> np.ndarray:
    """Normalised action tracking v_safe: v/max_speed, or a = (drag v_s + k (v_s - v))/a_max."""
    if cfg.dynamics == "single_integrator":
        return v_safe / cfg.max_speed
    drag = cfg.drag / cfg.robot_mass
    return (drag * v_safe + gain * (v_safe - v)) / cfg.max_accel
