"""Local views and the communication graph, batched over episodes with no per-robot loops.

Each robot sees its own velocity and the positions, *relative to itself*, of its M nearest
robots, goals and obstacles (the paper uses absolute positions; relative ones are what lets a
policy trained in a small arena run in a large one). The communication graph is a fixed-degree
neighbour index: row n holds n itself, then its `degree` nearest robots.

Small episodes use dense distance matrices (fast for B x N x N with N <= DENSE_MAX); large ones
use an exact KD-tree, so cost per robot stays flat as N grows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from gpg_mujoco.config import WorldConfig

DENSE_MAX = 128  # above this many robots per episode, neighbour search uses a KD-tree


@dataclass(frozen=True)
class ObservationLayout:
    """Column layout of the flat per-robot feature vector; stored with every checkpoint."""

    dim: int                # 2 for disks, 3 for 3-D worlds
    sense_robots: int
    sense_goals: int
    sense_obstacles: int
    free_goals: bool = False  # goal slots hold the nearest *unoccupied* goals

    @classmethod
    def from_config(cls, config: WorldConfig) -> ObservationLayout:
        return cls(config.dim, config.sense_robots, config.sense_goals, config.sense_obstacles,
                   config.sense_free_goals)

    @property
    def blocks(self) -> list[tuple[str, int]]:
        """(name, width) of each block, in order: velocity, robots, goals, obstacles + masks."""
        d = self.dim
        return [("velocity", d),
                ("robots", d * self.sense_robots), ("robots_mask", self.sense_robots),
                ("goals", d * self.sense_goals), ("goals_mask", self.sense_goals),
                ("obstacles", d * self.sense_obstacles),
                ("obstacles_mask", self.sense_obstacles)]

    @property
    def size(self) -> int:
        return sum(w for _, w in self.blocks)

    def to_dict(self) -> dict[str, int]:
        out = {"dim": self.dim, "sense_robots": self.sense_robots,
               "sense_goals": self.sense_goals, "sense_obstacles": self.sense_obstacles}
        if self.free_goals:  # only when set, so layouts saved before the option still match
            out["free_goals"] = 1
        return out


def _select(dist2: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k smallest entries of each row of dist2 (B,Q,P), nearest first."""
    b, q, p = dist2.shape
    if k == 0:
        return np.zeros((b, q, 0), dtype=np.int64), np.zeros((b, q, 0))
    if p <= 16 or k >= p:  # tiny rows: a full sort beats partition + sort
        idx = np.argsort(dist2, axis=2)[:, :, :k]
        return idx, np.sqrt(np.take_along_axis(dist2, idx, axis=2))
    idx = np.argpartition(dist2, k - 1, axis=2)[:, :, :k]
    d2 = np.take_along_axis(dist2, idx, axis=2)
    order = np.argsort(d2, axis=2, kind="stable")
    return np.take_along_axis(idx, order, axis=2), np.sqrt(np.take_along_axis(d2, order, 2))


def pairwise_sq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distances (B,P,Q) between a (B,P,d) and b (B,Q,d)."""
    out = np.zeros((a.shape[0], a.shape[1], b.shape[1]))
    for axis in range(a.shape[2]):  # per-axis broadcasting beats a 4-D einsum for d <= 3
        diff = a[:, :, None, axis] - b[:, None, :, axis]
        out += diff * diff
    return out


def knn(points: np.ndarray, queries: np.ndarray, k: int, exclude_self: bool
        ) -> tuple[np.ndarray, np.ndarray]:
    """k nearest `points` of each query, batched: points (B,P,d), queries (B,Q,d).

    Returns (indices (B,Q,k), distances (B,Q,k)), nearest first. With `exclude_self`, points
    and queries are the same set and each query's own entry is skipped.
    """
    b, p = points.shape[:2]
    q = queries.shape[1]
    if k == 0:
        return np.zeros((b, q, 0), dtype=np.int64), np.zeros((b, q, 0))
    if p <= DENSE_MAX:
        dist2 = pairwise_sq(queries, points)
        if exclude_self:
            dist2[:, np.arange(q), np.arange(q)] = np.inf
        return _select(dist2, k)
    out_i = np.empty((b, q, k), dtype=np.int64)
    out_d = np.empty((b, q, k))
    for e in range(b):  # large episodes: B is small, the tree does the work
        out_i[e], out_d[e] = tree_knn(cKDTree(points[e]), queries[e], k, exclude_self)
    return out_i, out_d


def tree_knn(tree: cKDTree, queries: np.ndarray, k: int, exclude_self: bool
             ) -> tuple[np.ndarray, np.ndarray]:
    """k nearest tree points of each query (Q,d); `exclude_self` skips the query's own index."""
    q = len(queries)
    extra = 1 if exclude_self else 0
    d, i = tree.query(queries, k=k + extra)
    d, i = d.reshape(q, k + extra), i.reshape(q, k + extra)
    if exclude_self:
        # Drop the query itself wherever it appears (coincident points may reorder it).
        own = i == np.arange(q)[:, None]
        own[own.sum(1) == 0, -1] = True
        i, d = i[~own].reshape(q, k), d[~own].reshape(q, k)
    return i, d


def _relative(points: np.ndarray, idx: np.ndarray, dist: np.ndarray, origin: np.ndarray,
              config: WorldConfig) -> tuple[np.ndarray, np.ndarray]:
    """Relative vectors to the selected points, zeroed and masked beyond sense_range.

    An infinite distance marks an empty slot (fewer unoccupied goals than slots)."""
    rel = _gather(points, idx) - origin[:, :, None, :]
    limit = np.inf if config.sense_range is None else config.sense_range
    valid = np.isfinite(dist) & (dist <= limit)
    mask = valid.astype(float)
    if not valid.all():
        rel = rel * mask[..., None]
    if config.sense_clip is not None:
        norm = np.maximum(np.where(valid, dist, 1.0), 1e-12)[..., None]
        rel = rel * np.minimum(1.0, config.sense_clip / norm)
    return rel, mask


def _gather(points: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """points (B,P,d), idx (B,Q,k) -> (B,Q,k,d)."""
    b = points.shape[0]
    return points[np.arange(b)[:, None, None], idx]


@dataclass
class Neighbourhoods:
    """Every proximity query one control step needs, computed once from positions.

    Robot contacts are a dense upper-triangular bool array (B,N,N) for small episodes and, for
    large ones, per-episode sorted pair codes i * N + j (i < j); `reward.onsets` takes either.
    """

    robot_idx: np.ndarray       # (B,N,k) nearest other robots, k = max(sense_robots, degree)
    robot_dist: np.ndarray
    goal_idx: np.ndarray        # (B,N,sense_goals)
    goal_dist: np.ndarray
    obstacle_idx: np.ndarray    # (B,N,sense_obstacles)
    obstacle_dist: np.ndarray
    goal_nearest_robot: np.ndarray  # (B,G) distance from each goal to its nearest robot
    robot_contacts: np.ndarray | list[np.ndarray]
    obstacle_contacts: np.ndarray   # (B,N,K) bool


def kdtree(points: np.ndarray) -> cKDTree:
    # Unbalanced trees build ~2x faster and query as fast on spread-out points.
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


def free_goal_knn(goals: np.ndarray, nearest: np.ndarray, occupant: np.ndarray,
                  positions: np.ndarray, m: int, goal_radius: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The m nearest goals of one episode that no *other* robot occupies (KD-tree path).

    nearest/occupant: each goal's nearest robot distance and index. A robot on a goal keeps
    seeing that goal first (it lies within goal_radius, closer than any other goal given the
    goal separation); slots beyond the free goals get distance inf.
    """
    n = len(positions)
    taken = nearest <= goal_radius
    free = np.flatnonzero(~taken)
    idx = np.zeros((n, m), dtype=np.int64)
    dist = np.full((n, m), np.inf)
    k = min(m, len(free))
    if k:
        i, d = tree_knn(kdtree(goals[free]), positions, k, exclude_self=False)
        idx[:, :k], dist[:, :k] = free[i], d
    own = np.flatnonzero(taken)
    if len(own):  # occupants: their own goal first, the rest shifted right
        robots = occupant[own]
        idx[robots, 1:], dist[robots, 1:] = idx[robots, :-1], dist[robots, :-1]
        idx[robots, 0] = own
        dist[robots, 0] = np.linalg.norm(goals[own] - positions[robots], axis=-1)
    return idx, dist


def neighbourhoods(config: WorldConfig, positions: np.ndarray, goals: np.ndarray,
                   obstacles: np.ndarray, goal_trees: list[cKDTree] | None = None
                   ) -> Neighbourhoods:
    """kNN of robots/goals/obstacles, goal coverage distances and contacts, batched.

    `goal_trees` (one per episode) may be passed for large episodes: goals do not move
    within an episode, so their KD-trees are built once at reset.
    """
    b, n = positions.shape[:2]
    k_rob = max(config.sense_robots, config.degree)
    contact = 2 * config.robot_radius - config.collision_tolerance
    if n <= DENSE_MAX:
        rr = pairwise_sq(positions, positions)
        contacts = rr < contact * contact
        contacts &= np.triu(np.ones((n, n), dtype=bool), k=1)
        rr[:, np.arange(n), np.arange(n)] = np.inf
        r_idx, r_dist = _select(rr, k_rob)
        rg = pairwise_sq(positions, goals)
        nearest = np.sqrt(rg.min(axis=1))
        if config.sense_free_goals:
            occupant = rg.argmin(axis=1)                                   # (B,G)
            taken = (nearest <= config.goal_radius)[:, None, :] & (
                occupant[:, None, :] != np.arange(n)[None, :, None])       # (B,N,G)
            rg = np.where(taken, np.inf, rg)
        g_idx, g_dist = _select(rg, config.sense_goals)
    else:
        r_idx = np.empty((b, n, k_rob), dtype=np.int64)
        r_dist = np.empty((b, n, k_rob))
        g_idx = np.empty((b, n, config.sense_goals), dtype=np.int64)
        g_dist = np.empty((b, n, config.sense_goals))
        nearest = np.empty(goals.shape[:2])
        contacts = []
        for e in range(b):
            robots = kdtree(positions[e])
            r_idx[e], r_dist[e] = tree_knn(robots, positions[e], k_rob, exclude_self=True)
            nearest[e], occupant = robots.query(goals[e], k=1)
            if config.sense_free_goals:  # the free goals change every step: no cached tree
                g_idx[e], g_dist[e] = free_goal_knn(goals[e], nearest[e], occupant,
                                                    positions[e], config.sense_goals,
                                                    config.goal_radius)
            else:
                goal_tree = kdtree(goals[e]) if goal_trees is None else goal_trees[e]
                g_idx[e], g_dist[e] = tree_knn(goal_tree, positions[e], config.sense_goals,
                                               exclude_self=False)
            pairs = robots.query_pairs(contact, output_type="ndarray")
            contacts.append(np.sort(pairs.min(1).astype(np.int64) * n + pairs.max(1)))
    k = obstacles.shape[1]
    if k:
        ro = pairwise_sq(positions, obstacles)
        o_idx, o_dist = _select(ro, config.sense_obstacles)
        thr = config.robot_radius + config.obstacle_radius - config.collision_tolerance
        o_contacts = ro < thr * thr
    else:
        o_idx, o_dist = _select(np.zeros((b, n, 0)), 0)
        o_contacts = np.zeros((b, n, 0), dtype=bool)
    return Neighbourhoods(r_idx, r_dist, g_idx, g_dist, o_idx, o_dist, nearest, contacts,
                          o_contacts)


def observe(config: WorldConfig, positions: np.ndarray, velocities: np.ndarray,
            goals: np.ndarray, obstacles: np.ndarray, nb: Neighbourhoods | None = None
            ) -> dict[str, np.ndarray]:
    """Per-robot local observations and the neighbour graph for a batch of episodes.

    positions, velocities: (B,N,d); goals: (B,N,d); obstacles: (B,K,d).
    Returns a dict of float arrays (B,N,...) plus "graph" (B,N,degree+1) int64 and
    "features" (B,N,layout.size) float32, the flat vector the policies take.
    """
    if nb is None:
        nb = neighbourhoods(config, positions, goals, obstacles)
    b, n = positions.shape[:2]
    ms = config.sense_robots
    rob, rob_mask = _relative(positions, nb.robot_idx[:, :, :ms], nb.robot_dist[:, :, :ms],
                              positions, config)
    goal, goal_mask = _relative(goals, nb.goal_idx, nb.goal_dist, positions, config)
    obst, obst_mask = _relative(obstacles, nb.obstacle_idx, nb.obstacle_dist, positions, config)
    graph = np.concatenate([np.broadcast_to(np.arange(n), (b, n))[..., None],
                            nb.robot_idx[:, :, :config.degree]], axis=2)
    features = np.concatenate(
        [velocities, rob.reshape(b, n, -1), rob_mask, goal.reshape(b, n, -1), goal_mask,
         obst.reshape(b, n, -1), obst_mask], axis=2).astype(np.float32)
    return {"velocity": velocities, "robots": rob, "robots_mask": rob_mask, "goals": goal,
            "goals_mask": goal_mask, "obstacles": obst, "obstacles_mask": obst_mask,
            "graph": graph, "features": features}
