"""GPG + VO: a velocity-obstacle safety layer that wraps any controller.

The paper's GPG+VO lets the learned policy drive and hands a robot to velocity obstacles only
when a collision is imminent. `VOSafetyLayer` does exactly that, for a whole batch at once:

1. the base controller proposes normalised actions (B, N, 2);
2. each robot's *commanded velocity* is derived from its action: single integrator,
   ``action * max_speed``; point mass, the velocity the command drives towards,
   ``action * max_accel * mass / drag`` (capped at max_speed);
3. a time-to-collision test against every other robot and obstacle, with the inflated radius
   ``R (1 + radius_margin)``, for both the current velocities and the commanded velocities:
   a robot is *at risk* when either pair of discs would touch within ``horizon`` seconds (or
   already overlap and approach);
4. only at-risk robots get the ORCA velocity closest to their commanded one (RVO2 semantics,
   see `baselines/orca.py`); everyone else keeps the base action untouched. The test is then
   repeated with the ORCA velocities in place of the base commands, and robots that became
   at risk join (a few passes), so no robot drives into a neighbour that ORCA slowed down.
   Point mass: the safe velocity becomes ``a = (drag v_safe + k (v_safe - v)) / max_accel``
   (the drag feed-forward term is what makes v_safe the steady state under the world's
   joint damping; set ``drag_feedforward=False`` for the bare ``k (v_safe - v) / max_accel``).
   Single integrator: ORCA's velocity is meant to hold over the next step, but the robot is
   a velocity servo that spends about a third of a control step still at its old velocity
   (`world.servo_lag`). So the layer commands ``(v_safe - alpha v) / (1 - alpha)``, whose
   mean over the step is v_safe, or as near as the speed limit allows
   (``lag_compensation=False`` commands v_safe itself, an ablation: in dense crowds it lets
   robots under ORCA graze each other by a millimetre).

The pair test is symmetric, so both robots of a risky pair switch to ORCA and the reciprocal
half-responsibility assumption holds between them.

Bookkeeping for evaluation and training (all per episode of the batch):
``step_interventions`` (B,) robots overridden at the last call, ``episode_interventions`` (B,)
their sum since the episode's reset (zeroed when ``world.steps[b] == 0``), ``last_mask`` (B, N),
``last_infeasible`` (B, N) the overridden robots whose ORCA program had no solution within the
speed limit at the last call (RVO2's least-violation fallback chose their velocity; in the
transfer study every contact left behind the layer came from such robots),
``total_interventions`` over the layer's life, and ``penalty_reward()`` / ``penalty_per_robot()``
= ``-penalty`` per intervention, to add to a training reward so the policy does not lean on
the backup (the paper penalises every intervention during training).
"""

from __future__ import annotations

import inspect
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from gpg_mujoco.baselines.orca import ORCAParams, orca_lines, solve_lines
from gpg_mujoco.sim.observation import DENSE_MAX, dot_last, kdtree, per_axis, row_norm
from gpg_mujoco.sim.world import saturate, servo_lag

if TYPE_CHECKING:
    from gpg_mujoco.controllers import Controller

__all__ = ["VOSafetyLayer", "check_layer_options", "time_to_collision"]


def time_to_collision(rel_pos: np.ndarray, rel_vel: np.ndarray, radius: np.ndarray | float
                      ) -> np.ndarray:
    """First time t >= 0 at which ||rel_pos - rel_vel t|| = radius (inf if never).

    rel_pos = p_other - p_self, rel_vel = v_self - v_other, arrays (..., 2). Discs that already
    overlap give 0 while approaching and inf while separating.
    """
    a = dot_last(rel_vel, rel_vel)
    b = dot_last(rel_pos, rel_vel)
    c = dot_last(rel_pos, rel_pos) - np.asarray(radius) ** 2
    disc = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (b - np.sqrt(np.maximum(disc, 0.0))) / a
    ahead = (b > 0.0) & (disc >= 0.0) & (a > 0.0)
    t = np.where(ahead, np.maximum(t, 0.0), np.inf)
    return np.where(c <= 0.0, np.where(b > 0.0, 0.0, np.inf), t)


def check_layer_options(options: dict[str, Any]) -> None:
    """Raise ValueError naming the allowed keywords if `options` holds one that
    `VOSafetyLayer` does not take (command-line `--vo` / `--compare` options)."""
    allowed = sorted(set(inspect.signature(VOSafetyLayer).parameters) - {"base_controller"})
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(f"unknown vo option(s) {unknown}; allowed {allowed}")


class VOSafetyLayer:
    """Controller wrapper: base actions, replaced by ORCA velocities only when at risk.

    Args:
        base_controller: any `(obs, world) -> actions (B, N, 2)` controller; None for a layer
            used only through `filter` (training, where the policy's sample is the proposal).
        horizon: seconds ahead a collision counts as imminent (also ORCA's time horizon
            unless `orca_params` is given).
        radius_margin: fractional radius inflation for both the test and ORCA (0.1 = 10%).
        orca_params: full ORCA parameters (overrides horizon/radius_margin for ORCA itself).
        penalty: training penalty per intervention (reward units, >= 0).
        gain: velocity-loop gain k (1/s) for point-mass robots.
        drag_feedforward: point mass: add drag * v_safe to the acceleration command.
        max_neighbors: robots giving ORCA lines (nearest first).
        symmetry_bias: an at-risk robot's preferred velocity is turned slightly to its right
            (by this fraction of its speed), which breaks the symmetric head-on deadlock.
        max_passes: after ORCA, robots put at risk by their neighbours' new velocities join
            and ORCA is solved again, up to this many times.
        lag_compensation: single integrator: command the velocity whose mean over the next
            control step is ORCA's, allowing for the servo's lag (`world.servo_lag`).
    """

    def __init__(self, base_controller: Controller | None, horizon: float = 1.0,
                 radius_margin: float = 0.1, orca_params: ORCAParams | None = None,
                 penalty: float = 0.0, gain: float = 4.0, drag_feedforward: bool = True,
                 max_neighbors: int = 10, symmetry_bias: float = 0.2,
                 max_passes: int = 4, lag_compensation: bool = True) -> None:
        def number(v: Any) -> bool:
            return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)

        def count(v: Any) -> bool:
            return isinstance(v, int) and not isinstance(v, bool) and v >= 1

        for name, value, ok, allowed in (
                ("horizon", horizon, number(horizon) and horizon > 0, "a number > 0 (s)"),
                ("radius_margin", radius_margin, number(radius_margin) and radius_margin >= 0,
                 "a number >= 0"),
                ("penalty", penalty, number(penalty) and penalty >= 0, "a number >= 0"),
                ("gain", gain, number(gain) and gain > 0, "a number > 0 (1/s)"),
                ("symmetry_bias", symmetry_bias, number(symmetry_bias), "a finite number"),
                ("max_neighbors", max_neighbors, count(max_neighbors), "an integer >= 1"),
                ("max_passes", max_passes, count(max_passes), "an integer >= 1"),
                ("drag_feedforward", drag_feedforward, isinstance(drag_feedforward, bool),
                 "true or false"),
                ("lag_compensation", lag_compensation, isinstance(lag_compensation, bool),
                 "true or false")):
            if not ok:
                raise ValueError(f"vo option {name} must be {allowed}, got {value!r}")
        self.base = base_controller
        self.horizon = float(horizon)
        self.radius_margin = float(radius_margin)
        self.params = orca_params or ORCAParams(time_horizon=horizon,
                                                time_horizon_obst=horizon,
                                                radius_margin=radius_margin,
                                                max_neighbors=max_neighbors)
        self.penalty = float(penalty)
        self.gain = float(gain)
        self.drag_feedforward = drag_feedforward
        self.symmetry_bias = float(symmetry_bias)
        self.max_passes = int(max_passes)
        self.lag_compensation = bool(lag_compensation)
        self.step_interventions = np.zeros(0, dtype=np.int64)
        self.episode_interventions = np.zeros(0, dtype=np.int64)
        self.last_mask = np.zeros((0, 0), dtype=bool)
        self.last_infeasible = np.zeros((0, 0), dtype=bool)
        self.total_interventions = 0
        self.calls = 0

    # Bookkeeping -------------------------------------------------------------------------
    def reset_counts(self) -> None:
        self.step_interventions = np.zeros(0, dtype=np.int64)
        self.episode_interventions = np.zeros(0, dtype=np.int64)
        self.last_mask = np.zeros((0, 0), dtype=bool)
        self.last_infeasible = np.zeros((0, 0), dtype=bool)
        self.total_interventions = 0
        self.calls = 0

    def penalty_reward(self) -> np.ndarray:
        """(B,) reward term of the last call: -penalty * robots overridden."""
        return -self.penalty * self.step_interventions.astype(np.float64)

    def penalty_per_robot(self) -> np.ndarray:
        """(B, N) per-robot reward term of the last call: -penalty where overridden."""
        return -self.penalty * self.last_mask.astype(np.float64)

    def stats(self) -> dict[str, Any]:
        return {"episode_interventions": self.episode_interventions.tolist(),
                "total_interventions": int(self.total_interventions), "calls": self.calls}

    # Control -----------------------------------------------------------------------------
    def commanded_velocity(self, cfg: Any, actions: np.ndarray) -> np.ndarray:
        """Velocity the (saturated) normalised actions ask for, m/s."""
        a = saturate(actions)  # what the world will apply
        if cfg.dynamics == "single_integrator":
            return a * cfg.max_speed
        v = a * cfg.max_accel * cfg.robot_mass / max(cfg.drag, 1e-9)
        cap = np.minimum(1.0, cfg.max_speed / np.maximum(row_norm(v), 1e-12))
        return v * per_axis(cap, v.shape[-1])

    def at_risk(self, world: Any, v_cmd: np.ndarray, pair_cache: dict | None = None,
                known: np.ndarray | None = None) -> np.ndarray:
        """(B, N) robots whose discs would touch within the horizon (current or commanded).

        `pair_cache`: a dict shared by calls on one unchanged world state (`filter`'s passes).
        `known` (B, N): robots already known to be at risk; the answer is its union with the
        new verdicts, so pairs of two known robots need no test."""
        cfg = world.config
        pos, vel = world.positions, world.velocities
        n = pos.shape[1]
        r = cfg.robot_radius * (1.0 + self.radius_margin)
        risk = np.zeros(pos.shape[:2], dtype=bool) if known is None else known.copy()
        if n > DENSE_MAX:
            risk |= self._robot_risk_sparse(pos, vel, v_cmd, r,
                                            {} if pair_cache is None else pair_cache, known)
        elif n > 1:
            cache = {} if pair_cache is None else pair_cache
            if "dense" not in cache:  # the current velocities' verdict: fixed within a call
                rel = pos[:, None, :, :] - pos[:, :, None, :]      # [b, i, j] = p_j - p_i
                eye = np.eye(n, dtype=bool)[None]
                rv = vel[:, :, None, :] - vel[:, None, :, :]       # v_i - v_j
                now = ((time_to_collision(rel, rv, 2.0 * r) <= self.horizon) & ~eye).any(2)
                cache["dense"] = (rel, eye, now)
            rel, eye, now = cache["dense"]
            rv = v_cmd[:, :, None, :] - v_cmd[:, None, :, :]
            risk |= now | ((time_to_collision(rel, rv, 2.0 * r) <= self.horizon) & ~eye).any(2)
        if cfg.n_obstacles:
            rel_o = world.obstacles[:, None, :, :] - pos[:, :, None, :]
            r_o = r + cfg.obstacle_radius * (1.0 + self.radius_margin)
            for v in (vel, v_cmd):
                ttc = time_to_collision(rel_o, np.broadcast_to(v[:, :, None, :], rel_o.shape),
                                        r_o)
                risk |= (ttc <= self.horizon).any(axis=2)
        return risk

    def _robot_risk_sparse(self, pos: np.ndarray, vel: np.ndarray, v_cmd: np.ndarray,
                           r: float, cache: dict, known: np.ndarray | None) -> np.ndarray:
        """The robot-robot part of `at_risk` over KD-tree pairs that can meet in the horizon.

        Two discs closer than 2r + horizon * (their top speeds) are the only ones that can
        touch within the horizon, so the dense N x N test is replaced by those pairs. Within
        one `filter` call positions and current velocities do not change, so `cache` keeps
        the pairs and their verdict under the current velocities for its later passes, and
        only pairs not yet known to meet, with a robot not yet `known`, are tested again.
        """
        risk = np.zeros(pos.shape[:2], dtype=bool)
        for b in range(pos.shape[0]):
            top = max(float(row_norm(vel[b]).max()), float(row_norm(v_cmd[b]).max()))
            reach = 2.0 * r + 2.0 * top * self.horizon + 1e-9
            cached = cache.get(b)
            if cached is None or cached[0] != reach:
                pairs = kdtree(pos[b]).query_pairs(reach, output_type="ndarray")
                i, j = pairs[:, 0], pairs[:, 1]
                rel = np.take(pos[b], j, axis=0) - np.take(pos[b], i, axis=0)
                hit_now = time_to_collision(
                    rel, np.take(vel[b], i, axis=0) - np.take(vel[b], j, axis=0), 2.0 * r
                ) <= self.horizon
                cached = cache[b] = (reach, i, j, rel, hit_now)
            _, i, j, rel, hit_now = cached
            if not len(i):
                continue
            test = ~hit_now if known is None else ~hit_now & ~(known[b, i] & known[b, j])
            t = np.flatnonzero(test)
            hit = hit_now.copy()
            hit[t] = time_to_collision(
                np.take(rel, t, axis=0),
                np.take(v_cmd[b], i[t], axis=0) - np.take(v_cmd[b], j[t], axis=0), 2.0 * r
            ) <= self.horizon
            risk[b, i[hit]] = True
            risk[b, j[hit]] = True
        return risk

    def __call__(self, obs: dict[str, np.ndarray], world: Any) -> np.ndarray:
        if self.base is None:
            raise ValueError("this VOSafetyLayer has no base controller; call filter(actions, "
                             "world) with the proposed actions instead")
        return self.filter(self.base(obs, world), world)

    def filter(self, actions: np.ndarray, world: Any) -> np.ndarray:
        """The proposed normalised actions (B, N, 2), with at-risk robots' replaced."""
        cfg = world.config
        actions = np.asarray(actions, dtype=np.float64)
        b, n = actions.shape[:2]
        if self.episode_interventions.shape != (b,):
            self.episode_interventions = np.zeros(b, dtype=np.int64)
        self.episode_interventions[np.asarray(world.steps) == 0] = 0
        v_cmd = self.commanded_velocity(cfg, actions)
        pairs: dict[int, tuple] = {}  # this call's KD-tree pairs: the positions stay put
        mask = self.at_risk(world, v_cmd, pairs)
        out = actions.copy()
        infeasible = np.zeros_like(mask)
        if mask.any():
            pos, vel = world.positions, world.velocities
            obstacles = world.obstacles if cfg.n_obstacles else None
            P, D, V, k = orca_lines(pos, vel, cfg.robot_radius, cfg.control_timestep,
                                    self.params, cfg.max_speed, obstacles, cfg.obstacle_radius)
            v_new = v_cmd.copy()
            solved = np.zeros_like(mask)
            for attempt in range(self.max_passes):
                # Each robot's LP depends only on its own lines and command, so a pass
                # solves just the robots that joined since the last one.
                todo = mask & ~solved
                pref = v_cmd[todo]
                if self.symmetry_bias:
                    # Keep-right bias: exactly head-on ORCA only slows both robots down (the
                    # half-plane is perpendicular to their line) and deadlocks; RVO2's
                    # examples perturb the preferred velocity for the same reason.
                    pref = pref + self.symmetry_bias * np.stack([pref[:, 1], -pref[:, 0]], -1)
                v_new[todo], infeasible[todo] = solve_lines(P[todo], D[todo], V[todo], k, pref,
                                                            cfg.max_speed, return_infeasible=True)
                solved |= todo
                # A robot judged safe against its neighbours' *base* commands may not be
                # safe against their ORCA velocities: re-test with the final velocities.
                if attempt == self.max_passes - 1:
                    break
                grown = self.at_risk(world, v_new, pairs, known=mask)
                if (grown == mask).all():
                    break
                mask = grown
            if cfg.dynamics == "single_integrator":
                v_out = v_new[mask]
                if self.lag_compensation:
                    # May exceed the speed limit; the world's saturation keeps its direction,
                    # which gives the reachable mean velocity nearest v_safe (the reachable
                    # ones form a disc around alpha v).
                    alpha = servo_lag(cfg)
                    v_out = (v_out - alpha * vel[mask]) / (1.0 - alpha)
                out[mask] = v_out / cfg.max_speed
            else:
                ff = cfg.drag / cfg.robot_mass if self.drag_feedforward else 0.0
                out[mask] = (ff * v_new[mask] + self.gain * (v_new[mask] - vel[mask])
                             ) / cfg.max_accel
        self.last_mask = mask
        self.last_infeasible = infeasible
        self.step_interventions = mask.sum(axis=1).astype(np.int64)
        self.episode_interventions += self.step_interventions
        self.total_interventions += int(self.step_interventions.sum())
        self.calls += 1
        return out
