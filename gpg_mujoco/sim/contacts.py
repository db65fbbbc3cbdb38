"""Contact onsets counted at every physics step, from the positions MuJoCo integrated.

The one definition of a collision in the suite, for every method alike (learned policies, CAPT,
ORCA, experts: they all move the same simulated robots):

- two robots are *in contact* when their centres are closer than
  `2 * robot_radius - collision_tolerance`; a robot and an obstacle when closer than
  `robot_radius + obstacle_radius - collision_tolerance` (walls bound the arena and are not
  counted);
- a *collision* is a contact onset: a pair in contact at a physics step that was not in contact
  at the physics step before. Robots spawned in contact are not collisions.

A control step holds `control_substeps` physics steps; counting only at control steps misses
contacts that begin and end in between (a grazing pass lasts a few milliseconds). The world hands
this module the positions after every physics step of the control step, so nothing is missed.

Candidate pairs are found once per control step from the positions at its start: a pair in
contact at any substep was within `contact + 2 * D` there, where D is the farthest any robot of
the episode moved from its start during the step (triangle inequality), so the candidates are
exact, not a speed bound that contact forces could break.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.observation import DENSE_MAX, kdtree


@dataclass
class StepContacts:
    """What one control step's physics steps did, per episode (leading dim B)."""

    robot_onsets: np.ndarray      # (B,) robot-robot onsets, summed over the physics steps
    obstacle_onsets: np.ndarray   # (B,) robot-obstacle onsets
    per_robot: np.ndarray         # (B, N) onsets each robot took part in (both kinds)
    # Robot pairs (i < j) with an onset, by code i * N + j: small episodes (N <= DENSE_MAX) a
    # (B, N * N) bool array indexed by code, large ones a sorted code array per episode.
    robot_pairs: np.ndarray | list[np.ndarray]
    obstacle_pairs: np.ndarray    # (B, N, K) bool: robot-obstacle pairs with an onset


def _sq_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distances of (broadcast) matching rows, summed axis by axis."""
    out = None
    for axis in range(a.shape[-1]):
        diff = a[..., axis] - b[..., axis]
        out = diff * diff if out is None else out + diff * diff
    return out


def _pair_sq_dist(path: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """(..., N, d) positions -> (..., P) squared distances of the pairs (i[p], j[p]), summed
    axis by axis as `_sq_dist` (same numbers); per-axis gathers are ~10x faster than fancy
    indexing of the robot axis."""
    out = None
    for axis in range(path.shape[-1]):
        x = np.ascontiguousarray(path[..., axis])
        diff = x[..., i] - x[..., j]
        out = diff * diff if out is None else out + diff * diff
    return out


def _onsets(inside: np.ndarray, axis: int = 1) -> np.ndarray:
    """Contact states of consecutive physics steps along `axis` -> onsets per entry."""
    now, before = [slice(None)] * inside.ndim, [slice(None)] * inside.ndim
    now[axis], before[axis] = slice(1, None), slice(None, -1)
    return (inside[tuple(now)] & ~inside[tuple(before)]).sum(axis=axis)


def _candidates(start: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """The robot pairs (i < j) of one large episode closer than `reach` at the step's start."""
    pairs = kdtree(start).query_pairs(reach, output_type="ndarray").astype(np.int64)
    pairs = pairs.reshape(-1, 2)
    return pairs.min(axis=1), pairs.max(axis=1)


def count_step(config: WorldConfig, path: np.ndarray, obstacles: np.ndarray) -> StepContacts:
    """Onsets over one control step.

    path: (B, S + 1, N, d) positions at the step's start and after each of its S physics steps;
    obstacles: (B, K, d).
    """
    b, _, n, _ = path.shape
    contact = 2 * config.robot_radius - config.collision_tolerance
    robot_onsets = np.zeros(b, dtype=np.int64)
    per_robot = np.zeros((b, n), dtype=np.int64)
    if n <= DENSE_MAX:  # every pair of every episode in one array: (B, S + 1, P)
        i, j = np.triu_indices(n, 1)
        onset = _onsets(_pair_sq_dist(path, i, j) < contact * contact)       # (B, P)
        robot_onsets = onset.sum(axis=1)
        rows = (np.arange(b) * n)[:, None]
        per_robot += np.bincount((rows + i).ravel(), onset.ravel(), b * n).reshape(b, n) \
            .astype(np.int64)
        per_robot += np.bincount((rows + j).ravel(), onset.ravel(), b * n).reshape(b, n) \
            .astype(np.int64)
        pairs: np.ndarray | list[np.ndarray] = np.zeros((b, n * n), dtype=bool)
        pairs[:, i * n + j] = onset > 0
    else:
        moved = np.sqrt(_sq_dist(path, path[:, :1]).max(axis=(1, 2)))      # (B,) D
        pairs = [np.zeros(0, dtype=np.int64)] * b
        for e in range(b):
            # The tree compares rounded distances: a hair of slack keeps every candidate.
            i, j = _candidates(path[e, 0], contact + 2 * moved[e] + 1e-9)
            onset = _onsets(_pair_sq_dist(path[e], i, j) < contact * contact, axis=0)
            if onset.any():
                robot_onsets[e] = onset.sum()
                per_robot[e] = (np.bincount(i, onset, minlength=n)
                                + np.bincount(j, onset, minlength=n))
                pairs[e] = np.sort(i[onset > 0] * n + j[onset > 0])
    k = obstacles.shape[1]
    if k:
        reach = config.robot_radius + config.obstacle_radius - config.collision_tolerance
        d2 = _sq_dist(path[:, :, :, None, :], obstacles[:, None, None, :, :])  # (B,S+1,N,K)
        onset = _onsets(d2 < reach * reach)                                   # (B, N, K)
        obstacle_onsets = onset.sum(axis=(1, 2))
        per_robot += onset.sum(axis=2)
        obstacle_pairs = onset > 0
    else:
        obstacle_onsets = np.zeros(b, dtype=np.int64)
        obstacle_pairs = np.zeros((b, n, 0), dtype=bool)
    return StepContacts(robot_onsets, obstacle_onsets, per_robot, pairs, obstacle_pairs)
