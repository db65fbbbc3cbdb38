"""Simple reference controllers and imitation experts for the goal-coverage tasks.

Both experts command a velocity: the returned normalised action (norm <= 1) means
`action * max_speed` m/s, which is exactly the single-integrator world's action. They accept
one scene `(N, d)` or a batch `(B, N, d)` and return actions of the same shape.

* `hungarian_expert`: centralised; re-solves the squared-distance (CAPT) assignment every call,
  so it is the natural teacher for imitation learning (it is memoryless, hence DAgger-friendly).
* `greedy_expert`: a decentralised-style heuristic; each robot heads for its nearest unclaimed
  goal, claims resolved by distance. Cheaper and sub-optimal: a reference point between the
  oracle and learned policies.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.distance import cdist

from gpg_mujoco.baselines.capt import assign

__all__ = ["goal_seeking_action", "greedy_assignment", "greedy_expert", "hungarian_expert"]


def goal_seeking_action(positions: np.ndarray, targets: np.ndarray, max_speed: float,
                        control_dt: float) -> np.ndarray:
    """Full speed towards each target, slowing so as to stop on it rather than overshoot.

    command = min(1, dist / (max_speed * control_dt)) * direction.
    """
    if not (max_speed > 0 and control_dt > 0):
        raise ValueError("max_speed and control_dt must be > 0")
    delta = np.asarray(targets, dtype=np.float64) - np.asarray(positions, dtype=np.float64)
    dist = np.linalg.norm(delta, axis=-1, keepdims=True)
    scale = np.minimum(1.0, dist / (max_speed * control_dt))
    return np.where(dist > 0, delta / np.maximum(dist, 1e-300), 0.0) * scale


def greedy_assignment(positions: Any, goals: Any) -> np.ndarray:
    """Greedy matching by distance: the closest robot-goal pair claims first, and so on.

    Returns phi with phi[i] = goal of robot i. Computed as rounds of mutual nearest neighbours
    (every such pair is exactly what the sorted-pairs greedy would claim), which is vectorised
    and typically needs few rounds; O(N^2) memory, fine for N <= a few thousand.
    """
    p = np.asarray(positions, dtype=np.float64)
    g = np.asarray(goals, dtype=np.float64)
    if p.ndim != 2 or p.shape != g.shape:
        raise ValueError(f"positions {p.shape} and goals {g.shape} must both be (N, d)")
    n = p.shape[0]
    dist = cdist(p, g)
    phi = np.full(n, -1, dtype=np.intp)
    robots = np.arange(n)
    free_goals = np.arange(n)
    while robots.size:
        sub = dist[np.ix_(robots, free_goals)]
        r_best = np.argmin(sub, axis=1)          # each robot's nearest free goal
        g_best = np.argmin(sub, axis=0)          # each goal's nearest free robot
        mutual = g_best[r_best] == np.arange(robots.size)
        phi[robots[mutual]] = free_goals[r_best[mutual]]
        taken = np.zeros(free_goals.size, dtype=bool)
        taken[r_best[mutual]] = True
        robots = robots[~mutual]
        free_goals = free_goals[~taken]
    return phi


def _batched(fn: Any, positions: Any, goals: Any) -> np.ndarray:
    p = np.asarray(positions, dtype=np.float64)
    g = np.asarray(goals, dtype=np.float64)
    if p.shape != g.shape or p.ndim not in (2, 3):
        raise ValueError(f"positions {p.shape} and goals {g.shape} must both be (N, d) or "
                         "(B, N, d)")
    if p.ndim == 2:
        return fn(p, g)
    return np.stack([fn(p[b], g[b]) for b in range(p.shape[0])])


def hungarian_expert(positions: Any, goals: Any, max_speed: float = 1.0,
                     control_dt: float = 0.05, solver: str = "scipy") -> np.ndarray:
    """Centralised expert: optimal squared-distance assignment, then straight to the goal."""
    def one(p: np.ndarray, g: np.ndarray) -> np.ndarray:
        return goal_seeking_action(p, g[assign(p, g, solver=solver)], max_speed, control_dt)
    return _batched(one, positions, goals)


def greedy_expert(positions: Any, goals: Any, max_speed: float = 1.0,
                  control_dt: float = 0.05) -> np.ndarray:
    """Greedy heuristic expert: nearest-unclaimed-goal assignment, then straight to the goal."""
    def one(p: np.ndarray, g: np.ndarray) -> np.ndarray:
        return goal_seeking_action(p, g[greedy_assignment(p, g)], max_speed, control_dt)
    return _batched(one, positions, goals)
