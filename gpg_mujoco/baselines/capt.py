"""CAPT: Concurrent Assignment and Planning of Trajectories (Turpin, Michael, Kumar, IJRR 2014).

The centralised oracle of the benchmark. Two details make it collision-free and are easy to
get wrong, so they are spelled out here:

* the assignment minimises the sum of **squared** distances ||x_i(0) - g_j||^2 (the Euclidean
  sum does not give the guarantee);
* every robot follows its straight line with **one shared** time scaling beta(t), so all robots
  arrive together at t_f = max_i ||x_i(0) - g_phi(i)|| / v_max (each robot at its own top speed
  breaks the guarantee).

Under these, trajectories are collision-free when starts and goals are each pairwise more than
2*sqrt(2)*R apart (`separation_ok`). Works in 2-D and 3-D; pure numpy/scipy.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist, pdist

__all__ = [
    "SOLVERS",
    "CAPTController",
    "CAPTPlan",
    "CAPTSeparationWarning",
    "assign",
    "check_separation",
    "make_plan",
    "min_pairwise_distance",
    "plan_capt",
    "register_solver",
    "separation_ok",
    "squared_cost",
]

PROFILES = ("linear", "cubic")
DYNAMICS = ("single_integrator", "point_mass")

# ------------------------------------------------------------------------------------------
# Assignment
# ------------------------------------------------------------------------------------------

#: A solver maps an (N, N) cost matrix to `phi` with phi[i] = column assigned to row i.
Solver = Callable[[np.ndarray], np.ndarray]


def _solve_scipy(cost: np.ndarray) -> np.ndarray:
    rows, cols = linear_sum_assignment(cost)
    phi = np.empty(cost.shape[0], dtype=np.intp)
    phi[rows] = cols
    return phi


def _solve_lap(cost: np.ndarray) -> np.ndarray:
    try:
        import lap  # provided by the optional `lapx` package
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "solver='lap' needs the optional `lapx` package (import name `lap`): "
            "pip install lapx"
        ) from exc
    out = lap.lapjv(np.ascontiguousarray(cost, dtype=np.float64), extend_cost=True)
    x = out[1] if len(out) == 3 else out[0]  # (cost, x, y) or (x, y) with return_cost=False
    return np.asarray(x, dtype=np.intp)


#: Registry of assignment solvers; extend with `register_solver`.
SOLVERS: dict[str, Solver] = {"scipy": _solve_scipy, "lap": _solve_lap}


def register_solver(name: str, solver: Solver) -> None:
    """Add an assignment solver (cost matrix -> phi) under `name`, e.g. a GPU auction."""
    SOLVERS[name] = solver


def _as_points(a: Any, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise ValueError(f"{name} must have shape (N, 2) or (N, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def _check_pair(starts: Any, goals: Any) -> tuple[np.ndarray, np.ndarray]:
    s = _as_points(starts, "starts")
    g = _as_points(goals, "goals")
    if s.shape != g.shape:
        raise ValueError(f"starts {s.shape} and goals {g.shape} must have the same shape "
                         "(N robots, N goals)")
    return s, g


def squared_cost(starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Cost matrix D_ij = ||x_i - g_j||^2: the squared cost CAPT's guarantee rests on."""
    return cdist(starts, goals, metric="sqeuclidean")


def assign(starts: Any, goals: Any, solver: str = "scipy") -> np.ndarray:
    """Optimal unlabeled assignment minimising the sum of SQUARED distances.

    Returns `phi` (N,) of ints with phi[i] = index of the goal of robot i.
    """
    s, g = _check_pair(starts, goals)
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; available: {sorted(SOLVERS)}")
    if s.shape[0] == 0:
        return np.zeros(0, dtype=np.intp)
    phi = np.asarray(SOLVERS[solver](squared_cost(s, g)), dtype=np.intp)
    if phi.shape != (s.shape[0],) or np.unique(phi).size != s.shape[0]:
        raise RuntimeError(f"solver {solver!r} did not return a permutation: {phi}")
    return phi


# ------------------------------------------------------------------------------------------
# Separation condition
# ------------------------------------------------------------------------------------------


class CAPTSeparationWarning(UserWarning):
    """Starts or goals are closer than 2*sqrt(2)*R: CAPT's collision guarantee does not hold."""


def min_pairwise_distance(points: Any) -> float:
    """Smallest distance between two distinct points (inf for fewer than two)."""
    p = np.asarray(points, dtype=np.float64)
    if p.shape[0] < 2:
        return math.inf
    return float(pdist(p).min())


def required_separation(robot_radius: float) -> float:
    """CAPT's sufficient spacing of starts and of goals: 2*sqrt(2)*R."""
    return 2.0 * math.sqrt(2.0) * float(robot_radius)


def separation_ok(starts: Any, goals: Any, robot_radius: float) -> bool:
    """True iff starts and goals are each pairwise strictly more than 2*sqrt(2)*R apart."""
    need = required_separation(robot_radius)
    return bool(min_pairwise_distance(starts) > need and min_pairwise_distance(goals) > need)


def check_separation(starts: Any, goals: Any, robot_radius: float) -> bool:
    """Like `separation_ok`, but warns (`CAPTSeparationWarning`) when the condition fails."""
    need = required_separation(robot_radius)
    ds, dg = min_pairwise_distance(starts), min_pairwise_distance(goals)
    bad = [f"{name} min pairwise distance {d:.4g}" for name, d in (("starts", ds), ("goals", dg))
           if not d > need]
    if bad:
        warnings.warn(CAPTSeparationWarning(
            f"CAPT collision-free guarantee does not hold: {', '.join(bad)} <= required "
            f"2*sqrt(2)*R = {need:.4g} (R = {robot_radius:g})"), stacklevel=2)
        return False
    return True


# ------------------------------------------------------------------------------------------
# Plan
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CAPTPlan:
    """Straight-line paths with one shared time scaling beta(t); all robots arrive at t_f.

    x_i(t) = (1 - beta(t)) x_i(0) + beta(t) g_phi(i). `t` may be a float (arrays (N, d)) or an
    array of times (arrays (*t.shape, N, d)); times are clipped to [0, t_f], so the plan holds
    the starts before 0 and the goals after t_f.
    """

    starts: np.ndarray           # (N, d)
    goals_assigned: np.ndarray   # (N, d): goal of robot i in row i
    assignment: np.ndarray       # (N,): phi, indices into the original goal array
    t_f: float
    profile: str = "linear"
    v_max: float = 1.0
    a_max: float | None = None

    @property
    def n_robots(self) -> int:
        return int(self.starts.shape[0])

    @property
    def displacement(self) -> np.ndarray:
        """g_phi(i) - x_i(0), (N, d)."""
        return self.goals_assigned - self.starts

    @property
    def path_lengths(self) -> np.ndarray:
        return np.linalg.norm(self.displacement, axis=-1)

    def _s(self, t: Any) -> np.ndarray:
        if self.t_f <= 0.0:
            return np.ones_like(np.asarray(t, dtype=np.float64))
        return np.clip(np.asarray(t, dtype=np.float64) / self.t_f, 0.0, 1.0)

    def _inside(self, t: Any) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        return (t >= 0.0) & (t <= self.t_f) & (self.t_f > 0.0)

    def beta(self, t: Any) -> np.ndarray:
        """Shared progress in [0, 1]: t/t_f (linear) or 3s^2 - 2s^3 with s = t/t_f (cubic)."""
        s = self._s(t)
        return s if self.profile == "linear" else s * s * (3.0 - 2.0 * s)

    def beta_dot(self, t: Any) -> np.ndarray:
        if self.t_f <= 0.0:
            return np.zeros_like(np.asarray(t, dtype=np.float64))
        s = self._s(t)
        if self.profile == "linear":
            d = np.ones_like(s) / self.t_f
            # Velocity is 1/t_f on the closed interval [0, t_f], zero outside.
            return np.where(self._inside(t), d, 0.0)
        return 6.0 * s * (1.0 - s) / self.t_f

    def beta_ddot(self, t: Any) -> np.ndarray:
        if self.t_f <= 0.0 or self.profile == "linear":
            # The linear profile has impulses at 0 and t_f, i.e. zero acceleration in between.
            return np.zeros_like(np.asarray(t, dtype=np.float64))
        s = self._s(t)
        return np.where(self._inside(t), 6.0 * (1.0 - 2.0 * s) / self.t_f**2, 0.0)

    @staticmethod
    def _expand(b: np.ndarray) -> np.ndarray:
        return np.asarray(b)[..., None, None]

    def position(self, t: Any) -> np.ndarray:
        return self.starts + self._expand(self.beta(t)) * self.displacement

    def velocity(self, t: Any) -> np.ndarray:
        return self._expand(self.beta_dot(t)) * self.displacement

    def acceleration(self, t: Any) -> np.ndarray:
        return self._expand(self.beta_ddot(t)) * self.displacement


def final_time(max_length: float, v_max: float, a_max: float | None = None,
               profile: str = "linear", drag: float = 0.0) -> float:
    """Smallest shared t_f such that the longest path D respects the limits.

    linear: t_f = D / v_max. cubic: peak speed 1.5 D / t_f <= v_max and the actuator's
    acceleration a(t) + drag * v(t) <= a_max along the path (drag in 1/s: a linearly damped
    robot spends part of its actuator on holding speed; with drag = 0 the bound is the peak
    acceleration 6 D / t_f^2, so t_f = max(1.5 D / v_max, sqrt(6 D / a_max))).
    """
    if profile not in PROFILES:
        raise ValueError(f"profile must be one of {PROFILES}, got {profile!r}")
    if not v_max > 0:
        raise ValueError(f"v_max must be > 0, got {v_max!r}")
    if a_max is not None and not a_max > 0:
        raise ValueError(f"a_max must be > 0 or None, got {a_max!r}")
    if not (math.isfinite(drag) and drag >= 0):
        raise ValueError(f"drag must be a finite number >= 0 (1/s), got {drag!r}")
    D = float(max_length)
    if profile == "linear":
        return D / v_max
    t_f = 1.5 * D / v_max
    if a_max is None or D == 0:
        return t_f
    t_f = max(t_f, math.sqrt(6.0 * D / a_max))
    if drag == 0:
        return t_f

    def demand(t: float) -> float:
        # Smoothstep: a = A (1 - 2 tau), v = V tau (1 - tau), A = 6 D / t^2, V = 6 D / t; the
        # actuator's largest demand is in the first half, at tau* = 1/2 - 1/(drag t) or 0.
        acc, vel = 6.0 * D / t ** 2, 6.0 * D / t
        tau = min(0.5, max(0.0, 0.5 - 1.0 / (drag * t)))
        return acc * (1 - 2 * tau) + drag * vel * tau * (1 - tau)

    lo, hi = t_f, t_f
    while demand(hi) > a_max:
        hi *= 2.0
    for _ in range(100):  # bisection to machine precision: demand falls as t grows
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if demand(mid) > a_max else (lo, mid)
    return hi


def make_plan(starts: Any, goals_assigned: Any, v_max: float, a_max: float | None = None,
              profile: str = "linear", assignment: Any = None, drag: float = 0.0) -> CAPTPlan:
    """Build a shared-time-scaled plan for a GIVEN assignment (row i of goals_assigned is
    robot i's goal). Lets tests and ablations plug in non-CAPT assignments."""
    s, g = _check_pair(starts, goals_assigned)
    D = float(np.linalg.norm(g - s, axis=-1).max()) if s.shape[0] else 0.0
    t_f = final_time(D, v_max, a_max, profile, drag)
    phi = np.arange(s.shape[0]) if assignment is None else np.asarray(assignment, dtype=np.intp)
    return CAPTPlan(starts=s.copy(), goals_assigned=g.copy(), assignment=phi, t_f=t_f,
                    profile=profile, v_max=float(v_max),
                    a_max=None if a_max is None else float(a_max))


def plan_capt(starts: Any, goals: Any, v_max: float, a_max: float | None = None,
              profile: str = "linear", solver: str = "scipy",
              robot_radius: float | None = None, drag: float = 0.0) -> CAPTPlan:
    """Solve CAPT: squared-cost assignment + shared time scaling.

    Use profile="linear" for velocity-controlled robots and "cubic" for second-order ones
    (zero velocity at both ends, accelerations bounded by a_max). When `robot_radius` is given
    the separation condition is checked and a `CAPTSeparationWarning` is emitted if it fails.
    """
    s, g = _check_pair(starts, goals)
    if robot_radius is not None:
        check_separation(s, g, robot_radius)
    phi = assign(s, g, solver=solver)
    return make_plan(s, g[phi], v_max, a_max=a_max, profile=profile, assignment=phi, drag=drag)


# ------------------------------------------------------------------------------------------
# Tracking controller
# ------------------------------------------------------------------------------------------


def _clip_norm(a: np.ndarray, limit: float = 1.0) -> np.ndarray:
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    return a * np.minimum(1.0, limit / np.maximum(n, 1e-12))


class CAPTController:
    """Feedforward + feedback tracking of a `CAPTPlan`, returning the world's normalised actions.

    single_integrator: u = (v_plan(t) + kp (x_plan(t) - x)) / max_speed.
        kp (1/s) defaults to 2: fast enough to remove drift within ~1.5 s, and kp * dt stays
        well below 1 for control steps up to 0.1 s, so the discrete loop does not overshoot.
    point_mass: u = (a_plan(t) + kp (x_plan - x) + kd (v_plan - v) + drag * v) / max_accel.
        kp = 4 (1/s^2) and kd = 4 (1/s) make the error dynamics critically damped
        (kd = 2 sqrt(kp), time constant 0.5 s). `drag` (= damping / mass, 1/s) optionally
        cancels the world's linear joint damping.
    Actions are clipped to norm 1 (the world saturates them anyway).
    """

    def __init__(self, plan: CAPTPlan, dynamics: str = "single_integrator",
                 max_speed: float = 1.0, max_accel: float = 2.0, kp: float | None = None,
                 kd: float | None = None, drag: float = 0.0) -> None:
        if dynamics not in DYNAMICS:
            raise ValueError(f"dynamics must be one of {DYNAMICS}, got {dynamics!r}")
        if not (max_speed > 0 and max_accel > 0):
            raise ValueError("max_speed and max_accel must be > 0")
        self.plan = plan
        self.dynamics = dynamics
        self.max_speed = float(max_speed)
        self.max_accel = float(max_accel)
        self.kp = float(kp if kp is not None else (2.0 if dynamics == "single_integrator" else 4.0))
        self.kd = float(kd if kd is not None else 4.0)
        self.drag = float(drag)

    @classmethod
    def from_config(cls, plan: CAPTPlan, config: Any, **gains: float) -> CAPTController:
        """Controller matching a `WorldConfig` (dynamics, limits, damping/mass as drag)."""
        drag = gains.pop("drag", None)
        if drag is None:
            drag = (config.damping / config.robot_mass) if config.dynamics == "point_mass" else 0.0
        return cls(plan, dynamics=config.dynamics, max_speed=config.max_speed,
                   max_accel=config.max_accel, drag=drag, **gains)

    def action(self, t: float, positions: Any, velocities: Any = None) -> np.ndarray:
        """Normalised actions (N, d) at plan time `t` (seconds since the plan started)."""
        x = np.asarray(positions, dtype=np.float64)
        x_ref = self.plan.position(t)
        v_ref = self.plan.velocity(t)
        if x.shape != x_ref.shape:
            raise ValueError(f"positions shape {x.shape} != plan shape {x_ref.shape}")
        if self.dynamics == "single_integrator":
            u = (v_ref + self.kp * (x_ref - x)) / self.max_speed
        else:
            if velocities is None:
                raise ValueError("point_mass control needs the robots' velocities")
            v = np.asarray(velocities, dtype=np.float64)
            a = (self.plan.acceleration(t) + self.kp * (x_ref - x) + self.kd * (v_ref - v)
                 + self.drag * v)
            u = a / self.max_accel
        return _clip_norm(u)

    __call__ = action
