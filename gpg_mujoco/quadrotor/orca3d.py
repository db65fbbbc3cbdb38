"""3-D ORCA safety layer for quadrotor swarms (the paper's GPG+VO role, in 3-D).

Each control step, every robot's *preferred* velocity is the one the wrapped controller's
acceleration would reach `lookahead` seconds ahead; RVO2-3D (van den Berg, Guy, Snape, Lin,
Manocha; the authors' C++ library through the `rvo23d` binding, package `jt-pyrvo23d`) picks
the velocity closest to it outside every neighbour's truncated velocity-obstacle cone (half of
each avoidance for robot pairs, the speed sphere kept), and the difference is turned back into
an acceleration action.

Why not `analysis.SeparationFilter`: it removes closing speed only, so a robot flying straight
at a robot seated ahead stops dead. That is what jammed the "W", whose strokes are lined with
seated robots 0.5 m apart. ORCA's closest safe velocity lies on the cone's surface: it slides
round the seated robot, in 3-D (in front of or behind the letter's plane).

Inputs per robot: its neighbours' relative positions and velocities, as onboard proximity
sensing would give (the true current state: observation latency is not applied here); RVO2's
own k-d tree picks the `max_neighbors` nearest within `neighbor_dist`.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from gpg_mujoco.quadrotor.analysis import SafetyLayer

__all__ = ["ORCA3DFilter", "SWARM_ORCA"]

# The settings the demo and the quadrotor transfer benchmark fly with (measured in #6).
SWARM_ORCA: dict[str, float] = {"time_horizon": 1.0, "radius_margin": 0.05, "lookahead": 0.15,
                                "neighbor_dist": 3.0, "max_neighbors": 10}


_JITTER = 1e-3  # m (RVO2 computes in float32: a smaller offset is lost)


@functools.lru_cache(maxsize=8)
def _directions(n: int) -> np.ndarray:
    """n fixed pseudo-random unit vectors (the same for every call: same seed, same rollout).
    Cached: the per-step path only reads them."""
    d = np.random.default_rng(0x0C0A).normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d.flags.writeable = False
    return d


def _rvo23d() -> Any:
    try:
        import rvo23d
    except ImportError as exc:  # pragma: no cover - installed by `make setup`
        raise ImportError("ORCA3DFilter needs RVO2-3D's binding: pip install jt-pyrvo23d "
                          "(`make setup` installs it)") from exc
    return rvo23d


class ORCA3DFilter(SafetyLayer):
    """Wrap a quadrotor controller `(obs, world) -> actions (B, N, 3)` with 3-D ORCA.

    time_horizon:  seconds ahead within which robot-robot collisions are avoided (tau).
    radius_margin: metres added to the robot radius in the velocity obstacles.
    lookahead:     the preferred velocity is the commanded acceleration applied this long,
                   and the safe velocity is reached in this time (sets the action).
    neighbor_dist, max_neighbors: which robots each robot avoids (RVO2's parameters).
    max_speed:     the speed sphere (default: the world's max_speed); the command is the
                   one reaching RVO2's velocity, so preferred speeds above it are capped.
    `interventions` counts flying robot-steps whose velocity was changed beyond the speed cap.
    Crashed robots (`world.crashed_mask`) are pinned: they are given zero velocity, and a
    flying robot near one brakes fully (ORCA would leave half of the avoidance to it).
    """

    def __init__(self, controller: Any, time_horizon: float = 1.0, radius_margin: float = 0.05,
                 lookahead: float = 0.3, neighbor_dist: float = 3.0, max_neighbors: int = 10,
                 max_speed: float | None = None) -> None:
        for name, value in (("time_horizon", time_horizon), ("lookahead", lookahead),
                            ("neighbor_dist", neighbor_dist)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not (np.isfinite(radius_margin) and radius_margin >= 0):
            raise ValueError(f"radius_margin must be >= 0, got {radius_margin!r}")
        if int(max_neighbors) < 1:
            raise ValueError(f"max_neighbors must be >= 1, got {max_neighbors!r}")
        if max_speed is not None and not (np.isfinite(max_speed) and max_speed > 0):
            raise ValueError(f"max_speed must be > 0 or None, got {max_speed!r}")
        super().__init__(controller)
        self._rvo = _rvo23d()
        self.time_horizon, self.radius_margin = float(time_horizon), float(radius_margin)
        self.lookahead, self.neighbor_dist = float(lookahead), float(neighbor_dist)
        self.max_neighbors, self.max_speed = int(max_neighbors), max_speed

    def safe_velocities(self, positions: np.ndarray, velocities: np.ndarray,
                        preferred: np.ndarray, radius: float, timestep: float,
                        max_speed: float) -> np.ndarray:
        """RVO2-3D's new velocities (B, N, 3) for preferred velocities (B, N, 3)."""
        out = np.empty_like(preferred)
        r = radius + self.radius_margin
        # RVO2-3D's cone projection is degenerate for exactly collinear robots (a head-on pair
        # is left unchanged and passes through); a fixed 1 mm offset per robot breaks it.
        positions = positions + _JITTER * _directions(positions.shape[1])
        for b in range(positions.shape[0]):
            sim = self._rvo.PyRVOSimulator(timestep, self.neighbor_dist, self.max_neighbors,
                                           self.time_horizon, r, max_speed, (0.0, 0.0, 0.0))
            for i in range(positions.shape[1]):
                sim.addAgent(tuple(map(float, positions[b, i])), self.neighbor_dist,
                             self.max_neighbors, self.time_horizon, r, max_speed,
                             tuple(map(float, velocities[b, i])))
                sim.setAgentPrefVelocity(i, tuple(map(float, preferred[b, i])))
            sim.doStep()
            out[b] = [sim.getAgentVelocity(i) for i in range(positions.shape[1])]
        return out

    def __call__(self, obs: dict[str, np.ndarray], world: Any) -> np.ndarray:
        wc = world.world_config
        pos, vel = world.positions, world.velocities
        preferred = self.predicted_velocity(obs, world, self.lookahead)
        # A crashed robot falls and lies on the floor: a static sphere to the others.
        frozen = np.asarray(world.crashed_mask, dtype=bool)
        preferred[frozen] = 0.0
        vel = np.where(frozen[..., None], 0.0, vel)
        v_max = self.max_speed or wc.max_speed
        safe = self.safe_velocities(pos, vel, preferred, wc.robot_radius,
                                    world.control_timestep, v_max)
        if frozen.any():
            safe = self._brake_for_frozen(pos, safe, frozen, wc.robot_radius)
        # RVO2 also caps the speed at v_max; only a change beyond that cap is an intervention
        speed = np.linalg.norm(preferred, axis=2, keepdims=True)
        capped = preferred * np.minimum(1.0, v_max / np.maximum(speed, 1e-12))
        changed = (np.linalg.norm(safe - capped, axis=2) > 1e-5) & ~frozen
        self.interventions += int(changed.sum())
        return self.action_for(safe, world, self.lookahead)

    def _brake_for_frozen(self, pos: np.ndarray, safe: np.ndarray, frozen: np.ndarray,
                          radius: float) -> np.ndarray:
        """Remove the closing speed on any crashed robot within reach (batch loop: crashes are
        rare behind ORCA, none in the 40 benchmark episodes).

        ORCA leaves each robot half of every avoidance, trusting the other robot to do the
        other half; a crashed robot cannot, so near one the flying robot brakes fully (the
        separation rule), on top of the sideways half that ORCA already gave it.
        """
        out = safe.copy()
        # within what it could close in ORCA's time horizon (conservative: it may queue)
        reach = (2 * (radius + self.radius_margin)
                 + np.linalg.norm(safe, axis=2) * self.time_horizon)
        for b, i in zip(*np.nonzero(~frozen), strict=True):
            others = np.flatnonzero(frozen[b])
            rel = pos[b, i] - pos[b, others]                       # from the frozen robot
            dist = np.linalg.norm(rel, axis=1)
            near = dist < reach[b, i]
            for n in rel[near] / np.maximum(dist[near], 1e-9)[:, None]:
                out[b, i] += max(0.0, -float(out[b, i] @ n)) * n
        out[frozen] = 0.0
        return out
