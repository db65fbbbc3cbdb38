"""Goal claims: which goal a robot takes, from an assignment of its own neighbourhood.

The nearest-free-goal rule sends a crowd at the same few goals, so a formation fills one goal
at a time from where the crowd meets it. A robot that assigns its k nearest robots (those not
on a goal) to its k nearest free goals, and takes the goal that assignment gives it, spreads
the crowd over the goals it can see. Every input is the robot's own view, so the rule is
decentralised at any N. Measured in docs/results/local_matching.md.

Two costs (`config.CLAIM_COSTS`):
- "greedy": the closest pair first, as `baselines.experts.greedy_assignment` does for a whole
  swarm. Along a line of goals the front of a crowd takes the near goals, so the robots behind
  it run into robots already seated: dense layouts jam.
- "squared": the assignment of least summed squared distance, CAPT's cost. It sends the front
  of a crowd deepest, so a robot's straight line seldom crosses a goal filled before it.

Each neighbourhood solves its own assignment, so neighbours' solutions disagree: two robots
that see different crowds claim the same goal, and the farther one learns it has lost only
when the nearer one sits down. `rounds` > 1 passes the claims between neighbours: a robot
whose claim a nearer neighbour shares gives it up, and the robots that gave theirs up solve
their neighbourhoods again among themselves, without the goals their neighbours kept. Each
round is one exchange of claims with the movers two hops away in the graph of each mover's
`sense_robots` nearest movers (`reach = "two_hops"`).

Two hops see a crowd, not a formation. A block of 1000 robots below a word 130 m wide sends
more robots to the near letters than they have goals: a robot streaming in behind others
cannot see that those ahead, farther than two hops, already claim every goal it sees, and
learns it only once they sit down, 100 m from the goals still free. `reach = "swarm"`
compares every mover's claim with every other's: each goal's nearest claimant keeps it, and
the others take the nearest goals no claimant kept, at any distance. That is the claims
relayed through the swarm taken as settled within the step: an upper bound on what such a
relay buys. `reach = "relay"` is that relay, hop by hop (`relay.py`): two hops compared
within the step as over two hops, and beyond them the claims each robot has heard of, as
many steps late as their hops take: a mover gives way to a claim heard of that was nearer
to its goal, and one that gave way takes the nearest goals it could keep. Measured in
docs/results/local_matching.md.

A robot within goal_radius of a goal sits on it and keeps it. `seat_speed` > 0 asks more: a
robot keeps its goal only while it is slower than that. Under CAPT's cost the front of a crowd
is sent deepest, so its robots drive through goals on their way; where being on a goal is
enough, each such robot is seated on the first goal it crosses, and the far goals are left to
the back of the crowd (the grid's robots drove 1.3x CAPT's trips). A robot passing at speed is
a mover like any other; one that has stopped on its goal keeps it.

And one repair, `hand_off`: a goal ringed by seated robots (the middle of a tight cluster) can
no longer be reached. The seated robot that stands first on a mover's straight line to its
claim, when it is within `hand_off` metres of that claim, moves into it and leaves its own
goal, which lies on the mover's side, free.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from functools import partial

import numpy as np
from scipy.optimize import linear_sum_assignment

from gpg_mujoco.sim.config import CLAIM_COSTS, CLAIM_REACHES, is_finite_number
from gpg_mujoco.sim.observation import PointIndex, pairwise_sq
from gpg_mujoco.sim.relay import ClaimRelay

UNMATCHED = ("far", "near")
# Seated robots nearest a mover that `hand_off` checks its straight line against: enough for
# the ring of a tight cluster or the stretch of a wall in front of it (a goal ringed farther
# out is reached once the mover has come closer), and one small KD query per mover.
BLOCKERS = 16
# Neighbourhoods whose cost tables `assign` builds at once: a chunk's tables stay in cache,
# where the whole swarm's at N = 10,000 (80 MB) are written to fresh memory at every call.
CHUNK = 256


def claims(positions: np.ndarray, goals: np.ndarray, goal_radius: float, sense_goals: int,
           sense_robots: int, unmatched: str = "far",
           occupancy: tuple[np.ndarray, np.ndarray] | None = None, cost: str = "greedy",
           hand_off: float = 0.0, clearance: float = 0.0, rounds: int = 1,
           speeds: np.ndarray | None = None, seat_speed: float = 0.0,
           reach: str = "two_hops", relay: ClaimRelay | None = None,
           step: int = 0) -> np.ndarray:
    """Index (N,) of the goal each robot of one episode claims; -1 where no goal is free.

    A robot within goal_radius of a goal keeps it (unless `hand_off` moves it on), and with
    `seat_speed` > 0 only while its speed (`speeds`, (N,) m/s) is below it. Every other
    robot assigns itself and its `sense_robots` nearest robots not on a goal to its
    `sense_goals` nearest free goals, at `cost`. Left without a goal (more robots than free
    goals around it), it takes the sensed free goal farthest from those robots' centre
    ("far": on along the formation, past the crowd) or its nearest ("near"). `occupancy`: each
    goal's nearest-robot distance and index (G,), (G,), where the caller has them already (the
    observation's neighbourhoods do); else found here. `hand_off` > 0 needs `clearance`, the
    centre distance at which two robots touch (2 robot radii). `rounds`: exchanges of claims
    between neighbouring movers (module docstring; 1: none), each comparing the claims of
    the movers within `reach` ("two_hops", "swarm", or "relay": two hops within the step and
    beyond them the claims the episode's `relay` has passed on by control step `step`; the
    claims settled here are recorded in it).
    """
    if unmatched not in UNMATCHED:
        raise ValueError(f"unmatched must be one of {UNMATCHED}, got {unmatched!r}")
    if cost not in CLAIM_COSTS:
        raise ValueError(f"cost must be one of {CLAIM_COSTS}, got {cost!r}")
    if reach not in CLAIM_REACHES:
        raise ValueError(f"reach must be one of {CLAIM_REACHES}, got {reach!r}")
    if (reach == "relay") != (relay is not None):
        raise ValueError("reach='relay' and a relay go together: the episode's ClaimRelay "
                         f"(sim/relay.py) with reach='relay' only, got reach={reach!r}")
    for name, k in (("sense_goals", sense_goals), ("sense_robots", sense_robots),
                    ("rounds", rounds)):
        if not (isinstance(k, int | np.integer) and not isinstance(k, bool) and k >= 1):
            raise ValueError(f"{name} must be an integer >= 1, got {k!r}")
    if not (is_finite_number(hand_off) and hand_off >= 0):
        raise ValueError(f"hand_off must be a distance >= 0 (0: off), got {hand_off!r}")
    if hand_off and not (is_finite_number(clearance) and clearance > 0):
        raise ValueError(f"hand_off needs clearance > 0 (2 robot radii), got {clearance!r}")
    if not (is_finite_number(seat_speed) and seat_speed >= 0):
        raise ValueError(f"seat_speed must be a speed >= 0 m/s (0: off), got {seat_speed!r}")
    n = len(positions)
    if seat_speed and (speeds is None or np.shape(speeds) != (n,)):
        raise ValueError(f"seat_speed needs speeds, one per robot ({n},), got "
                         f"{None if speeds is None else np.shape(speeds)}")
    out = np.full(n, -1, dtype=np.int64)
    if not n or not len(goals):
        return out
    if occupancy is None:
        occupant, nearest = PointIndex(positions).query(goals, 1, bound=goal_radius)
        nearest, occupant = nearest[:, 0], occupant[:, 0]
    else:
        nearest, occupant = occupancy
    taken, seated = seats(nearest, occupant, n, goal_radius, speeds, seat_speed)
    out[occupant[taken]] = np.flatnonzero(taken)
    free, movers = np.flatnonzero(~taken), np.flatnonzero(~seated)
    if len(free) and len(movers):
        ri = _neighbours(positions[movers], min(sense_robots + 1, len(movers)))
        out[movers] = free[match_locally(positions[movers], goals[free],
                                         min(sense_goals, len(free)), ri, unmatched, cost)]
        if reach == "relay":
            settle = partial(settle_relayed, heard=relay.heard(step, movers))
        else:
            settle = settle_conflicts if reach == "two_hops" else settle_swarm
        for _ in range(rounds - 1):
            if not settle(positions, goals, out, movers, free, sense_goals, ri, unmatched, cost):
                break
        if hand_off:
            hand_over(positions, goals, out, seated, hand_off, clearance)
    if relay is not None:
        held = out >= 0
        dist = np.full(n, np.inf)
        dist[held] = np.linalg.norm(goals[out[held]] - positions[held], axis=1)
        relay.record(step, out, dist, _neighbours(positions, min(sense_robots + 1, n)))
    return out


def seats(nearest: np.ndarray, occupant: np.ndarray, n: int, goal_radius: float,
          speeds: np.ndarray | None = None, seat_speed: float = 0.0
          ) -> tuple[np.ndarray, np.ndarray]:
    """(goals held (G,), robots seated (n,)) from each goal's nearest-robot distance and index:
    a goal is held by the robot within goal_radius of it, with `seat_speed` > 0 only while
    that robot is slower (`speeds`, (n,) m/s). Seated robots keep their goals; the rest move."""
    taken = nearest <= goal_radius
    if seat_speed:
        taken[taken] = speeds[occupant[taken]] < seat_speed
    seated = np.zeros(n, dtype=bool)
    seated[occupant[taken]] = True
    return taken, seated


def match_locally(robots: np.ndarray, goals: np.ndarray, k: int, ri: np.ndarray,
                  unmatched: str, cost: str = "greedy") -> np.ndarray:
    """Index into `goals` of each robot's goal (M,) under the assignment of its neighbourhood
    at `cost`: its nearest `robots` ri (M, kr), itself first (`_neighbours`), and its k
    nearest `goals`."""
    gi, _ = PointIndex(goals).query(robots, k)
    return gi[np.arange(len(robots)), assign(robots, goals, gi, ri, unmatched, cost)]


def _neighbours(robots: np.ndarray, kr: int) -> np.ndarray:
    """Each robot's kr nearest robots (M, kr), itself first."""
    m = len(robots)
    ri, _ = PointIndex(robots).query(robots, kr)
    for r in np.flatnonzero(ri[:, 0] != np.arange(m)):  # a tie at zero distance put another
        ri[r] = np.concatenate([[r], ri[r][ri[r] != r]])[:kr]    # robot first: itself first
    return ri


def assign(robots: np.ndarray, goals: np.ndarray, gi: np.ndarray, ri: np.ndarray,
           unmatched: str, cost: str) -> np.ndarray:
    """Own robot's slot in gi (M,) under the assignment at `cost` of each neighbourhood: robots
    ri (M, kr), itself first, against goals gi (M, k). Chunks of neighbourhoods run in
    `threads()` threads (each neighbourhood is solved alone, so the result is the same)."""

    def solve(lo: int) -> np.ndarray:
        gp, rp = goals[gi[lo:lo + CHUNK]], robots[ri[lo:lo + CHUNK]]  # (C, k, d), (C, kr, d)
        d2 = pairwise_sq(rp, gp)                                      # (C, kr, k)
        part = _greedy(np.sqrt(d2)) if cost == "greedy" else _least_squares(d2)
        left = part < 0
        if left.any():
            if unmatched == "far":
                centre = rp[left].mean(axis=1, keepdims=True)
                part[left] = np.argmax(((gp[left] - centre) ** 2).sum(-1), axis=1)
            else:
                part[left] = 0
        return part

    chunks = range(0, len(gi), CHUNK)
    n = min(threads(), len(chunks))
    if n <= 1:
        parts = [solve(lo) for lo in chunks]
    else:
        with ThreadPoolExecutor(n) as pool:
            parts = list(pool.map(solve, chunks))
    return np.concatenate([np.empty(0, dtype=np.int64), *parts])


def threads() -> int:
    """Threads for the neighbourhoods' assignments: OMP_NUM_THREADS, the usual knob for
    numerical threads (1 when unset; Ray's workers set it to 1). SciPy's assignment releases
    the GIL, so a single large swarm (N = 10,000, where the claims are most of a control
    step) uses the cores a machine has; the claims do not depend on it."""
    value = os.environ.get("OMP_NUM_THREADS", "1")
    if not value.strip().isdigit() or int(value) < 1:
        raise ValueError(f"OMP_NUM_THREADS must be an integer >= 1, got {value!r}")
    return int(value)


def settle_conflicts(positions: np.ndarray, goals: np.ndarray, out: np.ndarray,
                     movers: np.ndarray, free: np.ndarray, k: int, ri: np.ndarray,
                     unmatched: str, cost: str) -> bool:
    """One exchange of claims, in place on `out`, over two hops of the movers' neighbourhood
    graph ri (M, kr): each mover's kr nearest movers, itself first (`_neighbours`; the movers
    stand still between exchanges, so one search serves every round), and theirs. A mover
    whose claim a mover within two hops shares, nearer to the goal, gives it up; those that
    gave theirs up assign themselves (their kr nearest such robots) to those of their k + kr
    nearest free goals that no mover within two hops kept (the nearest k of them, and as many
    for every such neighbourhood). False when no claim was given up.

    Two hops, because a crowd's neighbourhoods overlap little at one: on validation seeds
    (docs/results/local_matching.md) one hop left the time to 95 % where it was, two took
    most of what the whole swarm's claims would."""
    mp, mine = positions[movers], out[movers]
    kr = ri.shape[1]
    order = _nearer_first(np.linalg.norm(goals[mine] - mp, axis=1))
    lose = np.empty(len(movers), dtype=bool)
    for lo in range(0, len(movers), CHUNK):
        own = slice(lo, lo + CHUNK)
        lose[own] = _beaten_within_two_hops(ri, mine, order, own)[1]
    if not lose.any():
        return False
    losers = np.flatnonzero(lose)
    q = min(k + kr, len(free))
    ci, _ = PointIndex(goals[free]).query(mp[losers], q)        # (L, q), nearest first
    ci = free[ci]
    barred = np.empty(ci.shape, dtype=bool)
    for lo in range(0, len(losers), CHUNK):
        own = slice(lo, lo + CHUNK)
        hop = _two_hops(ri, losers[own])
        kept = np.where(lose[hop], -1, mine[hop])                # claims kept within two hops
        barred[own] = _member(ci[own], kept, len(goals))
    n_open = q - barred.sum(axis=1)
    ok = n_open > 0                 # a loser whose every candidate a neighbour kept keeps its
    if not ok.any():                # claim for this step
        return True
    losers, ci, barred = losers[ok], ci[ok], barred[ok]
    open_ = np.argsort(barred, axis=1, kind="stable")[:, :min(k, int(n_open[ok].min()))]
    gi = np.take_along_axis(ci, open_, axis=1)                   # first open goals in order
    _take_goals(out, movers[losers], mp[losers], goals, gi, kr, unmatched, cost)
    return True


def settle_swarm(positions: np.ndarray, goals: np.ndarray, out: np.ndarray,
                 movers: np.ndarray, free: np.ndarray, k: int, ri: np.ndarray,
                 unmatched: str, cost: str) -> bool:
    """One exchange of claims over the whole swarm, in place on `out` (`reach = "swarm"`):
    each claimed goal stays with its nearest claimant (the lower index on a tie); the others
    assign themselves (their kr nearest such robots, kr = ri.shape[1]) to the k nearest
    free goals no claimant kept, however far. False when no claim was given up; a mover
    keeps its claim for this step when no free goal is left unclaimed."""
    mp, mine = positions[movers], out[movers]
    dist = np.linalg.norm(goals[mine] - mp, axis=1)
    rank = np.lexsort((np.arange(len(movers)), dist))            # nearer first, then index
    _, first = np.unique(mine[rank], return_index=True)          # each goal's first claimant
    lose = np.ones(len(movers), dtype=bool)
    lose[rank[first]] = False
    if not lose.any():
        return False
    kept = np.zeros(len(goals), dtype=bool)
    kept[mine[~lose]] = True
    open_ = free[~kept[free]]
    if not len(open_):
        return True
    losers = np.flatnonzero(lose)
    q = min(k, len(open_))
    gi, _ = PointIndex(goals[open_]).query(mp[losers], q)
    gi = open_[gi.reshape(len(losers), q)]
    _take_goals(out, movers[losers], mp[losers], goals, gi, ri.shape[1], unmatched, cost)
    return True


def settle_relayed(positions: np.ndarray, goals: np.ndarray, out: np.ndarray,
                   movers: np.ndarray, free: np.ndarray, k: int, ri: np.ndarray,
                   unmatched: str, cost: str, heard: tuple[np.ndarray, np.ndarray]) -> bool:
    """One exchange of claims, in place on `out` (`reach = "relay"`): `settle_conflicts`'s
    within two hops, and beyond them the claims each mover has heard of (`heard`: goal and
    claimant's distance then, (M, N): each mover's of every robot, `ClaimRelay.heard`). A
    mover gives its claim up also to a claim heard of that was nearer to the goal; those that
    gave theirs up assign themselves (their kr nearest such robots) to the k nearest free
    goals they could keep, however far: none that a claim kept within two hops holds, and
    none that a claimant heard of is as near to (a farther one will hear of them and give
    way). False when no claim was given up; a mover with no such goal left keeps its claim
    this step."""
    hgoal, hdist = heard
    mp, mine = positions[movers], out[movers]
    m, kr = len(movers), ri.shape[1]
    dist = np.linalg.norm(goals[mine] - mp, axis=1)
    order = _nearer_first(dist)
    lose = np.empty(m, dtype=bool)
    beyond = np.empty((m, len(positions)), dtype=np.int64)     # claims heard past two hops
    for lo in range(0, m, CHUNK):
        own = slice(lo, lo + CHUNK)
        hop, beaten = _beaten_within_two_hops(ri, mine, order, own)
        rows = beyond[own]                                      # a view: filled in place
        rows[:] = hgoal[own]
        rows[np.arange(len(hop))[:, None], movers[hop]] = -1    # within two hops: this step's
        lose[own] = beaten | ((rows == mine[own, None]) & (hdist[own] < dist[own, None])).any(1)
    if not lose.any():
        return False
    losers = np.flatnonzero(lose)
    g, at = len(goals), np.arange(len(losers))[:, None]
    barred = np.zeros((len(losers), g + 1), dtype=bool)       # column g: no claim (-1)
    hop = _two_hops(ri, losers)
    barred[at, np.where(lose[hop], -1, mine[hop])] = True       # kept within two hops
    nearest_heard = np.full((len(losers), g + 1), np.inf)       # each goal's claim heard of
    np.minimum.at(nearest_heard, (np.broadcast_to(at, beyond[losers].shape), beyond[losers]),
                  hdist[losers])
    d = np.sqrt(pairwise_sq(mp[losers][None], goals[free][None])[0])       # (L, F)
    # a goal is open to a loser that no kept claim within two hops holds, and that no
    # claimant heard of is nearer to
    d = np.where(barred[:, free] | (nearest_heard[:, free] <= d), np.inf, d)
    n_open = np.isfinite(d).sum(axis=1)
    ok = n_open > 0
    if not ok.any():
        return True
    losers, d, n_open = losers[ok], d[ok], n_open[ok]
    q = min(k, int(n_open.min()))
    near = np.argpartition(d, q - 1, axis=1)[:, :q] if q < len(free) else \
        np.broadcast_to(np.arange(len(free)), d.shape)
    near = np.take_along_axis(near, np.argsort(np.take_along_axis(d, near, 1), 1), 1)
    gi = free[near]                                             # nearest open goals in order
    _take_goals(out, movers[losers], mp[losers], goals, gi, kr, unmatched, cost)
    return True


def _nearer_first(dist: np.ndarray) -> np.ndarray:
    """Each mover's place (M,) when the movers are ranked by `dist` to their claims, nearer
    first, then by index: who keeps a goal two movers claim."""
    order = np.empty(len(dist), dtype=np.int64)
    order[np.lexsort((np.arange(len(dist)), dist))] = np.arange(len(dist))
    return order


def _beaten_within_two_hops(ri: np.ndarray, mine: np.ndarray, order: np.ndarray,
                            own: slice) -> tuple[np.ndarray, np.ndarray]:
    """For the movers `own`: those within two hops of each (`_two_hops`), and whether one of
    them claims its goal and comes first in `order` (`_nearer_first`)."""
    hop = _two_hops(ri, np.arange(len(mine))[own])
    return hop, ((mine[hop] == mine[own, None]) & (order[hop] < order[own, None])).any(1)


def _take_goals(out: np.ndarray, robots: np.ndarray, positions: np.ndarray,
                goals: np.ndarray, gi: np.ndarray, kr: int, unmatched: str, cost: str) -> None:
    """In place on `out`: the movers that gave their claims up (`robots`, at `positions`)
    each take the goal of gi (L, q) that the assignment of it and its kr nearest such robots
    gives it, at `cost`."""
    slot = assign(positions, goals, gi, _neighbours(positions, min(kr, len(robots))),
                  unmatched, cost)
    out[robots] = gi[np.arange(len(robots)), slot]


def _two_hops(ri: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The movers within two hops of each of `rows` (R, kr^2): its neighbours ri and theirs,
    itself first. Built a chunk of rows at a time by the callers (kr^2 = 1089 per row)."""
    return ri[ri[rows]].reshape(len(rows), -1)


def _greedy(d: np.ndarray) -> np.ndarray:
    """Own robot's goal slot (M,) under each neighbourhood's closest-pair-first matching of
    d (M, kr, k), -1 where it is left over. Batched as rounds of mutual nearest pairs: each
    such pair is what the sorted-pairs greedy claims next, so a round claims them all."""
    m, kr, k = d.shape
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
    return mine


def _least_squares(d2: np.ndarray) -> np.ndarray:
    """Own robot's goal slot (M,) under each neighbourhood's assignment of least summed
    squared distance d2 (M, kr, k), -1 where it is left over (kr > k)."""
    mine = np.full(len(d2), -1)
    for i, c in enumerate(d2):
        rows, cols = linear_sum_assignment(c)
        if len(rows) and rows[0] == 0:  # rows come sorted: the own robot is row 0
            mine[i] = cols[0]
    return mine


def _member(a: np.ndarray, b: np.ndarray, size: int) -> np.ndarray:
    """a[i, j] in b[i] for every row (a, b of values in [-1, size)), without the (R, A, B)
    table of a broadcast comparison: rows are offset apart and searched in one sorted array
    (each row sorted on its own: the offsets keep the rows in order)."""
    off = np.arange(len(a))[:, None] * (size + 1)
    flat = (np.sort(b, axis=1) + 1 + off).ravel()
    key = (a + 1 + off).ravel()
    at = np.minimum(np.searchsorted(flat, key), len(flat) - 1)
    return (flat[at] == key).reshape(a.shape)


def hand_over(positions: np.ndarray, goals: np.ndarray, out: np.ndarray, seated: np.ndarray,
              reach: float, clearance: float) -> None:
    """In place on `out`: for each mover whose straight line to its claim passes within
    `clearance` of a seated robot nearer than the claim, the first such robot claims that
    goal when it is within `reach` of it. One hand-off per seated robot and per goal.

    The repair for ringed goals (module docstring): the robot already beside the goal fills
    it, and the seat it leaves is the mover's nearest free goal at its next claim. The mover
    keeps its claim this step, so it follows the seated robot in rather than turning away."""
    movers, sat = np.flatnonzero(~seated & (out >= 0)), np.flatnonzero(seated)
    if not len(movers) or not len(sat):
        return
    q = min(BLOCKERS, len(sat))
    oi, _ = PointIndex(positions[sat]).query(positions[movers], q)
    start = positions[movers]
    to = goals[out[movers]] - start
    length = np.linalg.norm(to, axis=1)
    u = to / np.maximum(length, 1e-12)[:, None]
    rel = positions[sat[oi]] - start[:, None]                    # (R, q, d)
    along = np.einsum("rqd,rd->rq", rel, u)
    off2 = (rel ** 2).sum(-1) - along ** 2
    on_line = (along > 0) & (along < length[:, None]) & (off2 < clearance ** 2)
    along = np.where(on_line, along, np.inf)
    first = np.argmin(along, axis=1)
    rows = np.flatnonzero(np.isfinite(along[np.arange(len(movers)), first]))
    blocker = sat[oi[rows, first[rows]]]
    goal = out[movers[rows]]
    near = np.linalg.norm(positions[blocker] - goals[goal], axis=1) < reach
    blocker, goal = blocker[near], goal[near]
    _, once = np.unique(blocker, return_index=True)              # first mover per blocker
    blocker, goal = blocker[np.sort(once)], goal[np.sort(once)]
    _, once = np.unique(goal, return_index=True)                 # then one blocker per goal
    out[blocker[np.sort(once)]] = goal[np.sort(once)]
