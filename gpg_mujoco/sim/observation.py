"""Local views and the communication graph, batched over episodes with no per-robot loops.

Each robot sees its own velocity and the positions, *relative to itself*, of its M nearest
robots, goals and obstacles (the paper uses absolute positions; relative ones are what lets a
policy trained in a small arena run in a large one). The communication graph is a fixed-degree
neighbour index: row n holds n itself, then its `degree` nearest robots.

Small episodes use dense distance matrices (fast for B x N x N with N <= DENSE_MAX); large ones
use exact KD-trees (pykdtree for k-nearest queries, about 1.6x faster than scipy's cKDTree at
N = 10^4; scipy for the rare all-pairs query), so cost per robot stays flat as N grows.
"""

from __future__ import annotations

import math
from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np
from pykdtree.kdtree import KDTree
from scipy.spatial import cKDTree

from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.relay import ClaimRelay

DENSE_MAX = 128  # above this many robots per episode, neighbour search uses a KD-tree
_MIN_SPLIT = 2000  # fewer query points than this are not worth a hand-off to other threads


@dataclass(frozen=True)
class ObservationLayout:
    """Column layout of the flat per-robot feature vector; stored with every checkpoint."""

    dim: int                # 2 for disks, 3 for 3-D worlds
    sense_robots: int
    sense_goals: int
    sense_obstacles: int
    free_goals: bool = False  # goal slots hold the nearest *unoccupied* goals
    robot_velocities: bool = False  # a last block: the sensed robots' relative velocities

    @classmethod
    def from_config(cls, config: WorldConfig) -> ObservationLayout:
        return cls(config.dim, config.sense_robots, config.sense_goals, config.sense_obstacles,
                   config.sense_free_goals, config.sense_robot_velocities)

    @property
    def shapes(self) -> dict[str, tuple[int, ...]]:
        """Each block's shape per robot, in feature order: the one statement of the layout
        that `blocks`, `observe`'s flat features and the dm_env spec are read from."""
        d, mr, mg, mo = self.dim, self.sense_robots, self.sense_goals, self.sense_obstacles
        shapes = {"velocity": (d,), "robots": (mr, d), "robots_mask": (mr,),
                  "goals": (mg, d), "goals_mask": (mg,),
                  "obstacles": (mo, d), "obstacles_mask": (mo,)}
        if self.robot_velocities:  # the sensed robots' velocities relative to the robot's own
            shapes["robots_velocity"] = (mr, d)
        return shapes

    @property
    def blocks(self) -> list[tuple[str, int]]:
        """(name, width) of each block of the flat feature vector, in order."""
        return [(name, math.prod(shape)) for name, shape in self.shapes.items()]

    @property
    def size(self) -> int:
        return sum(w for _, w in self.blocks)

    def to_dict(self) -> dict[str, int]:
        out = {"dim": self.dim, "sense_robots": self.sense_robots,
               "sense_goals": self.sense_goals, "sense_obstacles": self.sense_obstacles}
        # Options only when set, so layouts saved before them still match.
        if self.free_goals:
            out["free_goals"] = 1
        if self.robot_velocities:
            out["robot_velocities"] = 1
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
    return _drop_self(i, d) if exclude_self else (i, d)


def _drop_self(i: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Remove each query's own index from its k+1 nearest (coincident points may reorder it)."""
    q, k1 = i.shape
    if k1 and (i[:, 0] == np.arange(q)).all():  # the usual case: each query is its own nearest
        return i[:, 1:], d[:, 1:]
    own = i == np.arange(q)[:, None]
    own[own.sum(1) == 0, -1] = True
    return i[~own].reshape(q, k1 - 1), d[~own].reshape(q, k1 - 1)


class PointIndex:
    """Exact k-nearest queries over a fixed point set (P, d), for large episodes.

    Wraps pykdtree, whose queries are about 1.6x faster than scipy's cKDTree here and whose
    build is cheap enough to redo every step. Slots beyond the points found (k > P, or beyond
    `bound`) come back with distance inf and index 0, so gathers stay in range.

    With a `pool` (a thread pool of K workers) a query of many points is split into K
    contiguous parts answered side by side: pykdtree releases the GIL while it searches, and
    each query point's answer does not depend on the others, so the result is the same array.
    """

    def __init__(self, points: np.ndarray, pool: Executor | None = None, parts: int = 1
                 ) -> None:
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self._tree = KDTree(self.points) if len(self.points) else None
        self._pool, self._parts = pool, parts

    def __len__(self) -> int:
        return len(self.points)

    def query(self, queries: np.ndarray, k: int, bound: float | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """(indices (Q,k) int64, distances (Q,k)) of the k nearest points, nearest first."""
        q = len(queries)
        kk = min(k, len(self))
        if kk == 0 or q == 0:
            return np.zeros((q, k), dtype=np.int64), np.full((q, k), np.inf)
        # pykdtree prunes with a strict "<"; nudge the bound so "<= bound" is kept exactly.
        ub = None if bound is None else float(np.nextafter(bound, np.inf))
        queries = np.ascontiguousarray(queries, dtype=np.float64)
        if self._pool is None or self._parts < 2 or q < _MIN_SPLIT:
            d, i = self._tree.query(queries, k=kk, distance_upper_bound=ub)
        else:
            found = list(self._pool.map(
                lambda part: self._tree.query(part, k=kk, distance_upper_bound=ub),
                np.array_split(queries, self._parts)))
            d = np.concatenate([f[0].reshape(-1, kk) for f in found])
            i = np.concatenate([f[1].reshape(-1, kk) for f in found])
        d, i = d.reshape(q, kk), i.reshape(q, kk).astype(np.int64)
        if bound is not None:  # slots beyond the bound: pykdtree's index is P there
            i[~np.isfinite(d)] = 0
        if kk == k:  # the usual case: no padding, the query's own arrays are the answer
            return i, d
        idx = np.zeros((q, k), dtype=np.int64)
        dist = np.full((q, k), np.inf)
        idx[:, :kk], dist[:, :kk] = i, d
        return idx, dist

    def knn_excluding_self(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest *other* points of every point (queries are the points themselves)."""
        i, d = self.query(self.points, min(k + 1, len(self)))
        i, d = _drop_self(i, d)
        if i.shape[1] < k:  # fewer other points than k: pad with empty slots
            pad = k - i.shape[1]
            i = np.concatenate([i, np.zeros((len(i), pad), dtype=np.int64)], axis=1)
            d = np.concatenate([d, np.full((len(d), pad), np.inf)], axis=1)
        return i, d


def _relative(points: np.ndarray, idx: np.ndarray, dist: np.ndarray, origin: np.ndarray,
              config: WorldConfig) -> tuple[np.ndarray, np.ndarray]:
    """Relative vectors to the selected points, zeroed and masked beyond sense_range.

    An infinite distance marks an empty slot (fewer unoccupied goals than slots)."""
    k, d = idx.shape[2], points.shape[2]
    rel = gather(points, idx)
    rel -= per_slot(origin, k)
    limit = np.inf if config.sense_range is None else config.sense_range
    valid = np.isfinite(dist) & (dist <= limit)
    mask = valid.astype(float)
    all_valid = valid.all()
    if not all_valid:
        rel *= per_axis(mask, d)
    if config.sense_clip is not None:
        norm = dist if all_valid else np.where(valid, dist, 1.0)
        rel *= per_axis(np.minimum(1.0, config.sense_clip / np.maximum(norm, 1e-12)), d)
    return rel, mask


# numpy broadcasts over a trailing axis of length 2-3 slowly (its inner loop is that short):
# a product or difference with an explicitly repeated operand is about 3x faster at N = 1000
# and gives the same numbers bit for bit.
def per_axis(x: np.ndarray, d: int) -> np.ndarray:
    """x (..., k) -> (..., k, d): each entry repeated along a new last axis of length d."""
    return np.repeat(x, d, axis=-1).reshape(*x.shape, d)


def per_slot(origin: np.ndarray, k: int) -> np.ndarray:
    """origin (B, Q, d) -> (B, Q, k, d): each query's row repeated for its k slots."""
    b, q, d = origin.shape
    return np.repeat(origin, k, axis=1).reshape(b, q, k, d)


def dot_last(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(x * y).sum(-1) summed axis by axis, the order numpy's reduction uses on a 2-3 long
    axis (so the same numbers), without that reduction's slow short inner loop."""
    out = x[..., 0] * y[..., 0]
    for axis in range(1, x.shape[-1]):
        out += x[..., axis] * y[..., axis]
    return out


def row_norm(v: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis: np.linalg.norm's numbers for d <= 3, faster."""
    return np.sqrt(dot_last(v, v))


def gather(points: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """points (B,P,d), idx (B,Q,k) -> (B,Q,k,d) (a new array).

    One `take` over the flattened episodes: about 8x faster than fancy indexing."""
    b, p, d = points.shape
    flat = idx if b == 1 else idx + (np.arange(b) * p)[:, None, None]
    return np.take(points.reshape(b * p, d), flat.reshape(-1), axis=0).reshape(*idx.shape, d)


@dataclass
class Neighbourhoods:
    """Every proximity query one control step's observation needs, computed once from
    positions (contacts are counted at every physics step, in `contacts.py`)."""

    robot_idx: np.ndarray       # (B,N,k) nearest other robots, k = max(sense_robots, degree)
    robot_dist: np.ndarray
    goal_idx: np.ndarray        # (B,N,sense_goals)
    goal_dist: np.ndarray
    obstacle_idx: np.ndarray    # (B,N,sense_obstacles)
    obstacle_dist: np.ndarray
    goal_nearest_robot: np.ndarray  # (B,G) distance from each goal to its nearest robot


def kdtree(points: np.ndarray) -> cKDTree:
    # Unbalanced trees build ~2x faster and query as fast on spread-out points.
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


def taken_by_others(nearest: np.ndarray, occupant: np.ndarray, n_robots: int,
                    goal_radius: float) -> np.ndarray:
    """(B, G, N): goal g is occupied by a robot other than robot i.

    nearest/occupant (B, G): each goal's nearest-robot distance and index; a goal is occupied
    when that robot is within `goal_radius`. The one definition of "free" that the free-goal
    observation and the free-goal credit (`reward.free_goal_progress`) share.
    """
    return (nearest <= goal_radius)[:, :, None] & (
        occupant[:, :, None] != np.arange(n_robots)[None, None, :])


def free_goal_knn(goals: np.ndarray, nearest: np.ndarray, occupant: np.ndarray,
                  positions: np.ndarray, m: int, goal_radius: float,
                  pool: Executor | None = None, parts: int = 1
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The m nearest goals of one episode that no *other* robot occupies (KD-tree path).

    nearest/occupant: each goal's nearest robot distance and index. A robot on a goal keeps
    seeing that goal first (it lies within goal_radius, closer than any other goal given the
    goal separation); slots beyond the free goals get distance inf.
    """
    n = len(positions)
    taken = nearest <= goal_radius
    free = np.flatnonzero(~taken)
    k = min(m, len(free))
    if k == m:  # the usual case: the query's own arrays are the answer
        i, dist = PointIndex(goals[free], pool, parts).query(positions, k)
        idx = free[i]
    else:
        idx = np.zeros((n, m), dtype=np.int64)
        dist = np.full((n, m), np.inf)
        if k:
            i, d = PointIndex(goals[free], pool, parts).query(positions, k)
            idx[:, :k], dist[:, :k] = free[i], d
    own = np.flatnonzero(taken)
    if len(own) and m:  # occupants: their own goal first, the rest shifted right
        robots = occupant[own]
        rows_i, rows_d = idx.take(robots, axis=0), dist.take(robots, axis=0)
        rows_i[:, 1:], rows_d[:, 1:] = rows_i[:, :-1].copy(), rows_d[:, :-1].copy()
        rows_i[:, 0] = own
        rows_d[:, 0] = row_norm(goals.take(own, axis=0) - positions.take(robots, axis=0))
        idx[robots], dist[robots] = rows_i, rows_d
    return idx, dist


def neighbourhoods(config: WorldConfig, positions: np.ndarray, goals: np.ndarray,
                   obstacles: np.ndarray, goal_trees: list[PointIndex] | None = None,
                   pool: Executor | None = None, parts: int = 1,
                   velocities: np.ndarray | None = None,
                   relays: list[ClaimRelay] | None = None,
                   steps: np.ndarray | None = None) -> Neighbourhoods:
    """kNN of robots/goals/obstacles, goal coverage distances and contacts, batched.

    `goal_trees` (one PointIndex per episode) may be passed for large episodes: goals do not
    move within an episode, so their trees are built once at reset.

    Large episodes compute only what the step needs: `goal_nearest_robot` is exact within
    `goal_radius` (coverage and occupancy) and, unless the reward is the shaped one (which
    needs every distance), inf beyond it. `pool` / `parts`: split the large episodes' queries
    over a thread pool (see `PointIndex`); the answers are the same. `velocities` (B,N,d):
    what `claim_seat_speed` reads (a robot passing through a goal does not keep it).
    `relays`, `steps` (B,): each episode's relay of claims and control step, what
    `claim_reach = "relay"` reads and writes (`relay.py`).
    """
    b, n = positions.shape[:2]
    speeds = None
    if config.claim_seat_speed:    # WorldConfig allows it only with goal claims on
        if velocities is None:
            raise ValueError("claim_seat_speed > 0 reads the robots' speeds: pass velocities")
        speeds = np.linalg.norm(velocities, axis=-1)
    relayed = config.claim_reach == "relay"
    if relayed and (relays is None or steps is None or len(relays) != b or len(steps) != b):
        raise ValueError("claim_reach='relay' reads each episode's relay of claims: pass "
                         f"relays and steps, one per episode ({b})")
    k_rob = max(config.sense_robots, config.degree)
    if n <= DENSE_MAX:
        rr = pairwise_sq(positions, positions)
        rr[:, np.arange(n), np.arange(n)] = np.inf
        r_idx, r_dist = _select(rr, k_rob)
        rg = pairwise_sq(positions, goals)
        nearest = np.sqrt(rg.min(axis=1))
        if config.sense_free_goals:
            occupant = rg.argmin(axis=1)                                   # (B,G)
            taken = taken_by_others(nearest, occupant, n, config.goal_radius)  # (B,G,N)
            rg = np.where(taken.transpose(0, 2, 1), np.inf, rg)
        g_idx, g_dist = _select(rg, config.sense_goals)
        if config.goal_claims and config.sense_goals:
            for e in range(b):
                claim_first(g_idx[e], g_dist[e], positions[e], goals[e], config,
                            (nearest[e], occupant[e]), None if speeds is None else speeds[e],
                            relays[e] if relayed else None, int(steps[e]) if relayed else 0)
    else:
        r_idx = np.empty((b, n, k_rob), dtype=np.int64)
        r_dist = np.empty((b, n, k_rob))
        g_idx = np.empty((b, n, config.sense_goals), dtype=np.int64)
        g_dist = np.empty((b, n, config.sense_goals))
        nearest = np.empty(goals.shape[:2])
        bound = None if config.reward == "shaped" else config.goal_radius
        for e in range(b):
            robots = PointIndex(positions[e], pool, parts)
            r_idx[e], r_dist[e] = robots.knn_excluding_self(k_rob)
            occupant, near = robots.query(goals[e], 1, bound=bound)
            nearest[e], occupant = near[:, 0], occupant[:, 0]
            if config.sense_free_goals:  # the free goals change every step: no cached tree
                g_idx[e], g_dist[e] = free_goal_knn(goals[e], nearest[e], occupant,
                                                    positions[e], config.sense_goals,
                                                    config.goal_radius, pool, parts)
                if config.goal_claims and config.sense_goals:
                    claim_first(g_idx[e], g_dist[e], positions[e], goals[e], config,
                                (nearest[e], occupant), None if speeds is None else speeds[e],
                                relays[e] if relayed else None, int(steps[e]) if relayed else 0)
            else:
                goal_tree = PointIndex(goals[e]) if goal_trees is None else goal_trees[e]
                g_idx[e], g_dist[e] = goal_tree.query(positions[e], config.sense_goals)
    k = obstacles.shape[1]
    if k:
        ro = pairwise_sq(positions, obstacles)
        o_idx, o_dist = _select(ro, config.sense_obstacles)
    else:
        o_idx, o_dist = _select(np.zeros((b, n, 0)), 0)
    return Neighbourhoods(r_idx, r_dist, g_idx, g_dist, o_idx, o_dist, nearest)


def config_claims(positions: np.ndarray, goals: np.ndarray, config: WorldConfig,
                  occupancy: tuple[np.ndarray, np.ndarray] | None = None,
                  speeds: np.ndarray | None = None, relay: ClaimRelay | None = None,
                  step: int = 0) -> np.ndarray:
    """Each robot's claimed goal (N,) in one episode under `config`'s claim options
    (`claims.claims` with k = goal_claims goals and robots); -1 where none is free.
    `relay`, `step`: the episode's relay of claims and its control step (`claim_reach =
    "relay"`)."""
    from gpg_mujoco.sim.claims import claims

    return claims(positions, goals, config.goal_radius, config.goal_claims,
                  config.goal_claims, occupancy=occupancy, cost=config.claim_cost,
                  hand_off=config.claim_hand_off, clearance=2 * config.robot_radius,
                  rounds=config.claim_rounds, speeds=speeds, seat_speed=config.claim_seat_speed,
                  reach=config.claim_reach, relay=relay, step=step)


def claim_first(idx: np.ndarray, dist: np.ndarray, positions: np.ndarray, goals: np.ndarray,
                config: WorldConfig, occupancy: tuple[np.ndarray, np.ndarray],
                speeds: np.ndarray | None = None, relay: ClaimRelay | None = None,
                step: int = 0) -> None:
    """`goal_claims`: put each robot's claimed goal (`claims.claims`) in its first goal slot,
    in place on one episode's (N, M) slots; the others keep their order by distance (the
    last drops out when the claim was not among them). `occupancy`: each goal's nearest-robot
    distance and index, as the neighbourhood search found them; `speeds` (N,): the robots'
    speeds, for `claim_seat_speed`; `relay`, `step`: as `config_claims` takes them."""
    mine = config_claims(positions, goals, config, occupancy, speeds, relay, step)
    rows = np.flatnonzero((mine >= 0) & (idx[:, 0] != mine))
    if not len(rows):
        return
    c = mine[rows]
    old_i, old_d = idx[rows], dist[rows]
    cand_i = np.concatenate([c[:, None], old_i], axis=1)               # (R, M + 1)
    cand_d = np.concatenate([row_norm(goals[c] - positions[rows])[:, None], old_d], axis=1)
    dup = np.concatenate([np.zeros((len(rows), 1), dtype=bool), old_i == c[:, None]], 1)
    order = np.argsort(dup, axis=1, kind="stable")[:, :idx.shape[1]]  # the duplicate last
    idx[rows] = np.take_along_axis(cand_i, order, axis=1)
    dist[rows] = np.take_along_axis(cand_d, order, axis=1)


def sensed_surfaces(observation: dict[str, np.ndarray], config: WorldConfig
                    ) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """For each sensed block with slots ("robots", "obstacles"): the relative vectors
    (B,N,M,d), their centre distances and surface gaps (distance minus both radii), and the
    mask, all (B,N,M). What a robot can tell about how near it is to touching something."""
    out = {}
    for block, reach in (("robots", 2 * config.robot_radius),
                         ("obstacles", config.robot_radius + config.obstacle_radius)):
        rel = observation[block]
        if rel.shape[2]:
            dist = np.linalg.norm(rel, axis=-1)
            out[block] = (rel, dist, dist - reach, observation[block + "_mask"])
    return out


def observe(config: WorldConfig, positions: np.ndarray, velocities: np.ndarray,
            goals: np.ndarray, obstacles: np.ndarray, nb: Neighbourhoods | None = None
            ) -> dict[str, np.ndarray]:
    """Per-robot local observations and the neighbour graph for a batch of episodes.

    positions, velocities: (B,N,d); goals: (B,N,d); obstacles: (B,K,d).
    Returns a dict of float arrays (B,N,...) plus "graph" (B,N,degree+1) int64 and
    "features" (B,N,layout.size) float32, the flat vector the policies take.
    """
    if nb is None:
        nb = neighbourhoods(config, positions, goals, obstacles, velocities=velocities)
    b, n = positions.shape[:2]
    ms = config.sense_robots
    rob, rob_mask = _relative(positions, nb.robot_idx[:, :, :ms], nb.robot_dist[:, :, :ms],
                              positions, config)
    goal, goal_mask = _relative(goals, nb.goal_idx, nb.goal_dist, positions, config)
    obst, obst_mask = _relative(obstacles, nb.obstacle_idx, nb.obstacle_dist, positions, config)
    graph = np.concatenate([np.broadcast_to(np.arange(n), (b, n))[..., None],
                            nb.robot_idx[:, :, :config.degree]], axis=2)
    out = {"velocity": velocities, "robots": rob, "robots_mask": rob_mask, "goals": goal,
           "goals_mask": goal_mask, "obstacles": obst, "obstacles_mask": obst_mask,
           "graph": graph}
    if config.sense_robot_velocities:  # v_j - v_i of each sensed robot j, zero where masked
        rel_vel = gather(velocities, nb.robot_idx[:, :, :ms])
        rel_vel -= per_slot(velocities, ms)
        rel_vel *= per_axis(rob_mask, velocities.shape[2])
        out["robots_velocity"] = rel_vel
    blocks = ObservationLayout.from_config(config).shapes
    out["features"] = np.concatenate([out[name].reshape(b, n, -1) for name in blocks], axis=2,
                                     dtype=np.float32)
    return out
