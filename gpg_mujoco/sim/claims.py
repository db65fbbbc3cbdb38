"""Goal claims: which free goal a robot takes, from a greedy matching of its own neighbourhood.

The nearest-free-goal rule sends a crowd at the same few goals, so a formation fills one goal
at a time from where the crowd meets it. A robot that matches its k nearest robots (those not
on a goal) to its k nearest free goals greedily by distance, the closest pair first as
`baselines.experts.greedy_assignment` does for a whole swarm, and takes the goal that matching
gives it, spreads the crowd over the goals it can see. Every input is the robot's own view, so
the rule is decentralised at any N. Measured in docs/results/local_matching.md.
"""

from __future__ import annotations

import numpy as np

from gpg_mujoco.sim.observation import PointIndex, pairwise_sq

UNMATCHED = ("far", "near")


def claims(positions: np.ndarray, goals: np.ndarray, goal_radius: float, sense_goals: int,
           sense_robots: int, unmatched: str = "far",
           occupancy: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Index (N,) of the goal each robot of one episode claims; -1 where no goal is free.

    A robot within goal_radius of a goal keeps it. Every other robot matches itself and its
    `sense_robots` nearest robots not on a goal with its `sense_goals` nearest free goals.
    Left without a goal (more robots than free goals around it), it takes the sensed free goal
    farthest from those robots' centre ("far": on along the formation, past the crowd) or its
    nearest ("near"). `occupancy`: each goal's nearest-robot distance and index (G,), (G,),
    where the caller has them already (the observation's neighbourhoods do); else found here.
    """
    if unmatched not in UNMATCHED:
        raise ValueError(f"unmatched must be one of {UNMATCHED}, got {unmatched!r}")
    for name, k in (("sense_goals", sense_goals), ("sense_robots", sense_robots)):
        if not (isinstance(k, int | np.integer) and not isinstance(k, bool) and k >= 1):
            raise ValueError(f"{name} must be an integer >= 1, got {k!r}")
    n = len(positions)
    out = np.full(n, -1, dtype=np.int64)
    if not n or not len(goals):
        return out
    if occupancy is None:
        occupant, nearest = PointIndex(positions).query(goals, 1, bound=goal_radius)
        nearest, occupant = nearest[:, 0], occupant[:, 0]
    else:
        nearest, occupant = occupancy
    taken = nearest <= goal_radius
    seated = np.zeros(n, dtype=bool)
    seated[occupant[taken]] = True
    out[occupant[taken]] = np.flatnonzero(taken)
    free, movers = np.flatnonzero(~taken), np.flatnonzero(~seated)
    if len(free) and len(movers):
        out[movers] = free[match_locally(positions[movers], goals[free],
                                         min(sense_goals, len(free)),
                                         min(sense_robots + 1, len(movers)), unmatched)]
    return out


def match_locally(robots: np.ndarray, goals: np.ndarray, k: int, kr: int, unmatched: str
                  ) -> np.ndarray:
    """Index into `goals` of each robot's goal (M,) under the greedy matching of its
    neighbourhood: its kr nearest `robots` (itself first) and its k nearest `goals`.

    Batched over the M neighbourhoods as rounds of mutual nearest pairs: each such pair is
    what the sorted-pairs greedy claims next, so a round claims them all at once.
    """
    m = len(robots)
    gi, _ = PointIndex(goals).query(robots, k)
    ri, _ = PointIndex(robots).query(robots, kr)
    for r in np.flatnonzero(ri[:, 0] != np.arange(m)):  # a tie at zero distance put another
        ri[r] = np.concatenate([[r], ri[r][ri[r] != r]])[:kr]    # robot first: itself first
    gp, rp = goals[gi], robots[ri]                                # (M, k, d), (M, kr, d)
    d = np.sqrt(pairwise_sq(rp, gp))                              # (M, kr, k)
    mine = np.full(m, -1)
    live = np.arange(m)            # neighbourhoods whose own robot is still unmatched
    for _ in range(min(k, kr)):    # matched robots and claimed goals are set to inf in d
        rb = np.argmin(d, axis=2)                                 # robot's nearest open goal
        gb = np.argmin(d, axis=1)                                 # goal's nearest open robot
        best = np.take_along_axis(d, rb[:, :, None], 2)[:, :, 0]
        mutual = (np.take_along_axis(gb, rb, axis=1) == np.arange(kr)) & np.isfinite(best)
        got = mutual[:, 0]
        mine[live[got]] = rb[got, 0]
        keep = ~got & np.isfinite(best[:, 0])   # own robot unmatched, a goal still open
        if not keep.any():
            break
        live, d, mutual, rb = live[keep], d[keep], mutual[keep], rb[keep]
        hood, robot = np.nonzero(mutual)
        d[hood, robot, :] = np.inf
        d[hood, :, rb[hood, robot]] = np.inf
    left = mine < 0
    if left.any():
        if unmatched == "far":
            centre = rp[left].mean(axis=1, keepdims=True)
            mine[left] = np.argmax(((gp[left] - centre) ** 2).sum(-1), axis=1)
        else:
            mine[left] = 0
    return gi[np.arange(m), mine]
