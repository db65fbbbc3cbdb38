"""What each robot has heard of every other robot's goal claim, relayed hop by hop.

The exchange of claims within a control step compares a mover's claim with those of the
movers two hops away (`claims.settle_conflicts`). Beyond them a robot learns of a claim
only as its neighbours pass it on: each control step every robot listens to its
`sense_robots` nearest robots (seated ones too: every robot relays) and keeps, for each
other robot, the newest claim of that robot heard so far. A claim made h hops away is
heard ceil(h / RATE) steps after it was made; the robots within two hops compare claims
within the step already.

A robot's claim is solved afresh each step from its neighbourhood, so a crowd's claims
change from step to step, and a claim heard late is often one its claimant has dropped: a
mover that gave way to such claims left the dense layouts slower than with no relay at all
(docs/results/local_matching.md). A claim heard counts only when its claimant had held it,
by the time it made it, for at least as many steps as the claim took to arrive: a claim that
has lasted as long as its journey is likely to last it out.

Each robot keeps one claim per robot, N entries, so an episode holds N^2, which limits the
relay to `MAX_ROBOTS`.
"""

from __future__ import annotations

import numpy as np

# Hops a claim crosses per control step: the two the exchange within a step reaches.
RATE = 2
# Control steps a claim is remembered; a claim older than this is forgotten. The swarms the
# suite runs are at most a few tens of hops across (`train/claims_snapshots.py`), so a
# connected swarm's claims arrive well within it.
DEPTH = 64
UNKNOWN = np.uint8(255)
# Robots an episode's relay holds: (N, N) ages and views per step.
MAX_ROBOTS = 4096


class ClaimRelay:
    """The claims one episode's robots have heard of each other, step by step.

    `record(step, claims, dist, graph)` after the claims of a step are settled, `heard(step)`
    at the next step. Recording a step again (the observation recomputed where the robots
    stand) replaces its record; time moves on only with the step number.
    """

    def __init__(self, n: int):
        if not (isinstance(n, int | np.integer) and 1 <= n <= MAX_ROBOTS):
            raise ValueError(f"a claim relay holds n in [1, {MAX_ROBOTS}] robots, got n={n!r}")
        self.n = int(n)
        # ages[j, i]: control steps since the claim of robot i that robot j knows was made.
        self.ages = np.full((n, n), UNKNOWN, dtype=np.uint8)
        self.goal = np.full((DEPTH, n), -1, dtype=np.int32)   # the claims of past steps
        self.dist = np.full((DEPTH, n), np.inf, dtype=np.float32)  # each claimant's distance then
        self.held = np.zeros((DEPTH, n), dtype=np.int64)       # steps it had held it then
        self._since = np.zeros(n, dtype=np.int64)             # the step each claim began
        self._last = np.full(n, -1, dtype=np.int64)           # the claims last passed on
        self.now: int | None = None                           # the latest step seen
        self._pending: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None

    def record(self, step: int, claims: np.ndarray, dist: np.ndarray, graph: np.ndarray) -> None:
        """This step's settled claims (N,) (-1: none), each robot's distance to its claim
        (N,), and whom each robot listens to: graph (N, k), its k nearest robots."""
        self._advance(step)
        self._pending = (int(step), np.asarray(claims).copy(), np.asarray(dist).copy(),
                         np.asarray(graph))

    def heard(self, step: int, rows: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """At `step`: the claim each robot j (of `rows`, all by default) knows of each robot
        i, goal (R, N) (-1: none heard, or held for fewer steps than it took to arrive:
        module docstring) and that claimant's distance to it then (R, N) (inf where none)."""
        self._advance(step)
        ages = self.ages if rows is None else self.ages[rows]
        age = ages.astype(np.int64)
        at = (step - age) % DEPTH * self.n + np.arange(self.n)   # into the (DEPTH, N) records
        known = (ages < UNKNOWN) & (np.take(self.held, at) >= age)
        goal = np.where(known, np.take(self.goal, at), -1)
        dist = np.where(known, np.take(self.dist, at), np.inf)
        return goal, dist

    def _advance(self, step: int) -> None:
        """Pass the pending record on when `step` is later than it: the robots' knowledge
        ages by the steps gone by, each robot's own claim is one step old, and RATE times
        every robot takes its neighbours' newer knowledge."""
        if self.now is not None and step < self.now:
            raise ValueError(f"a claim relay runs forward: step {step} after step {self.now}")
        self.now = int(step)
        if self._pending is None or step == self._pending[0]:
            return
        made, goal, dist, graph = self._pending
        self.goal[made % DEPTH], self.dist[made % DEPTH] = goal, dist
        changed = goal != self._last
        self._since[changed], self._last = made, goal.astype(np.int64)
        self.held[made % DEPTH] = made - self._since
        gone = step - made
        ages = np.minimum(self.ages.astype(np.int16) + gone, int(UNKNOWN)).astype(np.uint8)
        np.fill_diagonal(ages, min(gone, int(UNKNOWN)))
        for _ in range(RATE):
            new = ages.copy()
            for c in range(graph.shape[1]):
                np.minimum(new, ages[graph[:, c]], out=new)
            ages = new
        ages[ages >= DEPTH] = UNKNOWN
        self.ages, self._pending = ages, None
