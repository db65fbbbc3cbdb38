"""Measured acceleration tracking of the quadrotor inner loop (used by tests and benchmarks).

`step_response`: one quadrotor hovering after take-off gets a constant acceleration command;
the achieved acceleration is the finite difference of its simulated velocity at the physics
rate. Reports rise time (10-90 %), settling time (last entry into a +-5 % band of the step
size, every axis), steady-state error (mean over the last 20 % of the run) and overshoot.

`tracking_error`: piecewise-constant random commands at the control rate; the achieved mean
acceleration over each control period against the command (RMS, m/s^2).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from gpg_mujoco.quadrotor.config import QuadrotorConfig
from gpg_mujoco.quadrotor.model import GRAVITY
from gpg_mujoco.quadrotor.world import QuadrotorWorld


def _single(preset: str, actuation: str, physics_timestep: float, substeps: int,
            max_accel: float, altitude: float = 2.0, **extra: Any) -> QuadrotorWorld:
    cfg = QuadrotorConfig.from_dict({
        "n_robots": 1, "sense_robots": 0, "degree": 0, "sense_goals": 1, "preset": preset,
        "actuation": actuation, "physics_timestep": physics_timestep,
        "control_substeps": substeps, "max_accel": max_accel, "point_mass_drag": False,
        "takeoff_altitude": altitude, "takeoff_tolerance": 0.01, "takeoff_speed": 3.0,
        **extra})
    world = QuadrotorWorld(cfg)
    world.reset()
    return world


def step_response(preset: str = "crazyflie", actuation: str = "wrench",
                  accel: tuple[float, float, float] = (2.0, 0.0, 0.0), duration: float = 1.5,
                  physics_timestep: float = 0.002, band: float = 0.05,
                  control_hz: float = 10.0, **extra: Any) -> dict[str, Any]:
    """Step from hover to `accel` (m/s^2, world frame), re-sent at `control_hz` as a policy
    would; metrics of the achieved acceleration at the physics rate. `extra`: config fields."""
    a_cmd = np.asarray(accel, dtype=float)
    size = float(np.linalg.norm(a_cmd))
    substeps = max(1, int(round(1.0 / (control_hz * physics_timestep))))
    world = _single(preset, actuation, physics_timestep, substeps, max(size, 1e-9), **extra)
    steps = int(round(duration / physics_timestep))
    vel = [world.velocities[0, 0]]
    action = (a_cmd / size)[None, None] if size > 0 else np.zeros((1, 1, 3))
    for k in range(steps):
        if k % substeps == 0:       # a control step, taken one physics step at a time
            world._apply_accel(world.acceleration_command(action))
        world._physics(1)
        vel.append(world.velocities[0, 0])
    v = np.array(vel)
    acc = np.diff(v, axis=0) / physics_timestep             # (steps, 3)
    t = physics_timestep * np.arange(1, steps + 1)
    axis = int(np.argmax(np.abs(a_cmd)))
    proj = acc @ a_cmd / size                                # along the command
    i10 = int(np.argmax(proj >= 0.1 * size))
    i90 = int(np.argmax(proj >= 0.9 * size))
    err = np.linalg.norm(acc - a_cmd, axis=1)
    outside = np.flatnonzero(err > band * size)
    settle = t[outside[-1] + 1] if len(outside) and outside[-1] + 1 < steps else (
        t[0] if not len(outside) else float("nan"))
    tail = acc[int(0.8 * steps):]
    ss = tail.mean(axis=0) - a_cmd
    first = min(steps, substeps)
    return {
        "preset": preset, "actuation": actuation, "physics_hz": 1.0 / physics_timestep,
        "control_hz": control_hz, "command": a_cmd.tolist(), "axis": "xyz"[axis],
        "rise_time_s": float(t[i90] - t[i10]),
        "settling_time_s": float(settle), "settling_band": band,
        "steady_state_error": ss.tolist(),
        "steady_state_error_rel": float(np.linalg.norm(ss) / size),
        "overshoot_rel": float(max(0.0, proj.max() / size - 1.0)),
        "first_period_mean_accel": float(proj[:first].mean()),
        "altitude_change_m": float(world.positions[0, 0, 2] - 2.0) if axis != 2 else None,
        "final_tilt_deg": _tilt_deg(world),
        "time_s": t.tolist(), "accel_along_command": proj.tolist(),
    }


def _tilt_deg(world: QuadrotorWorld) -> float:
    q = world.quaternions[0, 0]
    b3z = 1 - 2 * (q[1] ** 2 + q[2] ** 2)
    return float(np.degrees(np.arccos(np.clip(b3z, -1.0, 1.0))))


def random_commands(seed: int, periods: int) -> np.ndarray:
    """(periods, 3) normalised commands, one per control period: uniform in the unit cube,
    scaled into the unit ball; the sequence both tracking measures run."""
    rng = np.random.default_rng(seed)
    out = np.empty((periods, 3))
    for k in range(periods):
        u = rng.uniform(-1, 1, size=3)
        out[k] = u / max(1.0, np.linalg.norm(u))
    return out


def tracking_error(preset: str = "crazyflie", actuation: str = "wrench",
                   control_hz: float = 10.0, physics_timestep: float = 0.002,
                   periods: int = 60, max_accel: float = 2.0, seed: int = 0,
                   **extra: Any) -> dict[str, Any]:
    """RMS error between random piecewise-constant commands and the achieved mean accel
    over each control period (the velocity change the point-mass policy plans with)."""
    substeps = int(round(1.0 / (control_hz * physics_timestep)))
    # 6 s of zero-mean random vertical commands random-walk the altitude by metres: start
    # high enough that no run meets the floor.
    world = _single(preset, actuation, physics_timestep, substeps, max_accel, altitude=10.0,
                    **extra)
    dt = world.control_timestep
    errs, cmds = [], []
    v0 = world.velocities[0, 0]
    for u in random_commands(seed, periods):
        world.step(u[None, None])
        v1 = world.velocities[0, 0]
        achieved = (v1 - v0) / dt
        v0 = v1
        cmds.append(u * max_accel)
        errs.append(achieved - u * max_accel)
    e = np.array(errs)
    c = np.array(cmds)
    return {"preset": preset, "actuation": actuation, "control_hz": control_hz,
            "physics_hz": 1.0 / physics_timestep, "periods": periods,
            "rms_error": float(np.sqrt((e ** 2).sum(axis=1).mean())),
            "rms_command": float(np.sqrt((c ** 2).sum(axis=1).mean())),
            "rms_error_per_axis": np.sqrt((e ** 2).mean(axis=0)).tolist(),
            "crashed": bool(world.crashed.any())}


def time_optimal_tilt_floor(max_angular_accel: float, control_hz: float = 10.0,
                            periods: int = 60, max_accel: float = 2.0, seed: int = 0,
                            dt: float = 5e-4) -> float:
    """`tracking_error`'s ratio (RMS error / command RMS) for an idealised vehicle: each tilt
    axis moves time-optimally (bang-bang at +-max_angular_accel, rest-to-rest switching
    curve), no rotor lag, exact vertical. A floor for any controller that does not overshoot
    its tilt to make up the lag; the same random commands as `tracking_error(seed=seed)`."""
    period = 1.0 / control_hz
    a_max = float(max_angular_accel)
    th, w = np.zeros(2), np.zeros(2)
    errs, cmds = [], []
    for u in random_commands(seed, periods):
        a = u * max_accel
        target = np.arctan(a[:2] / GRAVITY)
        mean = np.zeros(2)
        for _ in range(int(round(period / dt))):
            s = th - target + w * np.abs(w) / (2 * a_max)
            alpha = np.where(np.abs(s) < 1e-9, -w / dt, -a_max * np.sign(s))
            w += np.clip(alpha, -a_max, a_max) * dt
            th += w * dt
            mean += GRAVITY * np.tan(th) * dt / period
        errs.append(np.r_[mean - a[:2], 0.0])
        cmds.append(a)
    e, c = np.array(errs), np.array(cmds)
    return float(np.sqrt((e ** 2).sum(axis=1).mean() / (c ** 2).sum(axis=1).mean()))


# Swarm evaluation ----------------------------------------------------------------------------
class AssignedGoalController:
    """Baseline flight controller: goals assigned once at hand-over (squared-distance optimal
    assignment, as CAPT; *centralised*), then every robot flies on its own towards its goal
    with CAPT's shared time scaling, a local repulsion from robots closer than `margin`, and a
    velocity loop written as a point-mass acceleration action. Not a learned policy. It reads
    the same delayed state as the observations (`world.observed_state`)."""

    def __init__(self, speed_fraction: float = 0.8, tau: float = 1.0, k_v: float = 2.0,
                 margin: float = 0.25) -> None:
        self.speed_fraction, self.tau, self.k_v, self.margin = speed_fraction, tau, k_v, margin
        self.targets: np.ndarray | None = None

    def __call__(self, obs: dict[str, np.ndarray], world: QuadrotorWorld) -> np.ndarray:
        from scipy.optimize import linear_sum_assignment

        wc = world.world_config
        pos, vel = world.observed_state          # delayed by the task's latency
        if self.targets is None or world.steps[0] == 0:
            self.targets = np.empty_like(pos)
            for b in range(world.batch_size):
                d = world.goals[b][None] - pos[b][:, None]
                rows, cols = linear_sum_assignment(np.einsum("ijk,ijk->ij", d, d))
                self.targets[b, rows] = world.goals[b][cols]
        delta = self.targets - pos
        dist = np.linalg.norm(delta, axis=2, keepdims=True)
        v_max = self.speed_fraction * wc.max_speed
        t_f = np.maximum(dist.max(axis=1, keepdims=True) / v_max, self.tau)
        v = delta / t_f
        # Local separation: remove the closing velocity towards robots nearer than 2r + margin.
        rel = pos[:, :, None] - pos[:, None]
        dd = np.linalg.norm(rel, axis=3, keepdims=True)
        eye = np.eye(world.n, dtype=bool)[None, :, :, None]
        nrm = np.where(eye, 0.0, rel / np.maximum(dd, 1e-9))
        w = np.where(eye, 0.0, np.clip(1 - (dd - 2 * wc.robot_radius) / self.margin, 0, 1))
        closing = np.maximum(0.0, -(v[:, :, None] * nrm).sum(3, keepdims=True))
        v = v + (w * (closing + 0.2) * nrm).sum(axis=2)
        drag = wc.drag / wc.robot_mass
        acc = drag * v + self.k_v * (v - vel)
        return acc / wc.max_accel


def evaluate(controller: Any, config: QuadrotorConfig, seeds: list[int] | tuple[int, ...],
             hold_steps: int = 20) -> list[dict[str, Any]]:
    """Run one episode per seed; `controller(obs, world) -> actions (B, N, 3)`.

    Coverage is eq. (2) / N at the final step; `max_coverage` is the best over the episode;
    crashes are robots that crashed (one count per robot). An episode stops early once every
    goal has stayed covered for `hold_steps` control steps.

    Tracking of the commands this controller actually sends (not `tracking_error`'s random
    ones): over every control step and vehicle still flying after it, the mean acceleration
    over the period against the acceleration the world was told to hold (drag term included,
    what a point-mass policy plans with); `tracking_rms_error` / `tracking_rms_command`.
    """
    out = []
    for seed in seeds:
        world = QuadrotorWorld(config, seed=seed)
        obs = world.reset()
        if hasattr(controller, "targets"):
            controller.targets = None
        held, best, t0 = 0, 0.0, time.perf_counter()
        first_full = None
        sq_err = sq_cmd = samples = 0.0
        while True:
            v0 = world.velocities[0]
            r = world.step(controller(obs, world))
            obs = r.observation
            flying = ~world.crashed_mask[0]
            achieved = (world.velocities[0] - v0) / world.control_timestep
            cmd = world.last_accel_command[0]
            sq_err += float(((achieved - cmd)[flying] ** 2).sum())
            sq_cmd += float((cmd[flying] ** 2).sum())
            samples += int(flying.sum())
            cov = float(r.info["coverage"][0])
            best = max(best, cov)
            held = held + 1 if r.info["all_covered"][0] else 0
            if r.info["all_covered"][0] and first_full is None:
                first_full = int(world.steps[0])
            if r.done[0] or held >= hold_steps:
                break
        out.append({"seed": seed, "n_robots": world.n, "coverage": cov, "max_coverage": best,
                    "crashed_robots": int(r.info["n_crashed"][0]),
                    "crash_kinds": {k: int(r.info[f"crashes_{k}"][0]) for k in
                                    ("ground", "robot", "column", "tilt")},
                    "success": bool(r.info["success"][0]),
                    "time_to_full_coverage_s": (None if first_full is None else
                                                first_full * world.control_timestep),
                    "takeoff_s": float(world.takeoff_time[0]),
                    "control_steps": int(world.steps[0]),
                    "tracking_rms_error": math.sqrt(sq_err / max(samples, 1)),
                    "tracking_rms_command": math.sqrt(sq_cmd / max(samples, 1)),
                    "wall_s": time.perf_counter() - t0})
    return out


# The filter settings the demo and the quadrotor transfer benchmark fly with: margin in metres
# beyond contact, no push apart (robots may sit on neighbouring goals; a push keeps them off).
SWARM_SEPARATION = {"margin": 0.6, "push": 0.0, "lookahead": 0.3}


class SafetyLayer:
    """Base of the quadrotor safety layers: wraps a controller, forwards its `targets` (the
    assigned-goal baseline's memory, reset per episode by `evaluate`) and counts interventions."""

    def __init__(self, controller: Any) -> None:
        self.controller = controller
        self.interventions = 0

    @property
    def targets(self) -> Any:
        return getattr(self.controller, "targets", None)

    @targets.setter
    def targets(self, value: Any) -> None:
        if hasattr(self.controller, "targets"):
            self.controller.targets = value

    @staticmethod
    def _drag(world: QuadrotorWorld) -> float:
        """The drag term of the world's action -> acceleration map (0 without point_mass_drag)."""
        wc = world.world_config
        return wc.drag / wc.robot_mass if world.config.point_mass_drag else 0.0

    def predicted_velocity(self, obs: dict[str, np.ndarray], world: QuadrotorWorld,
                           lookahead: float) -> np.ndarray:
        """The velocity the wrapped controller's action reaches in `lookahead` s (B, N, 3),
        under the world's own action -> acceleration map (`acceleration_command`).

        Uses the true current state, not the delayed observation: the safety layer stands for
        onboard proximity sensing, which the latency option does not model."""
        u = np.asarray(self.controller(obs, world), dtype=float)
        u = u / np.maximum(np.linalg.norm(u, axis=2, keepdims=True), 1.0)
        vel = world.velocities
        return vel + (u * world.world_config.max_accel - self._drag(world) * vel) * lookahead

    def action_for(self, velocity: np.ndarray, world: QuadrotorWorld, lookahead: float
                   ) -> np.ndarray:
        """The normalised acceleration action that reaches `velocity` in `lookahead` s. It
        may exceed norm 1; the world then scales it down, so the velocity is reached later."""
        wc = world.world_config
        vel = world.velocities
        acc = (velocity - vel) / lookahead + self._drag(world) * vel
        return acc / wc.max_accel


class SeparationFilter(SafetyLayer):
    """Decentralised safety layer around any controller (the paper's GPG+VO role).

    Each robot predicts its velocity `lookahead` seconds ahead under the commanded action,
    removes the component closing on any robot nearer than 2 r + margin (plus a small
    push apart), and turns the corrected velocity back into an acceleration action. Uses only
    neighbours' relative positions and velocities; `interventions` counts modified actions.
    """

    def __init__(self, controller: Any, margin: float = 0.6, push: float = 0.3,
                 lookahead: float = 0.3) -> None:
        super().__init__(controller)
        self.margin, self.push, self.lookahead = margin, push, lookahead

    def __call__(self, obs: dict[str, np.ndarray], world: QuadrotorWorld) -> np.ndarray:
        wc = world.world_config
        pos, vel = world.positions, world.velocities
        v_next = self.predicted_velocity(obs, world, self.lookahead)
        rel = pos[:, :, None] - pos[:, None]                    # i - j
        dd = np.linalg.norm(rel, axis=3, keepdims=True)
        eye = np.eye(world.n, dtype=bool)[None, :, :, None]
        nrm = np.where(eye, 0.0, rel / np.maximum(dd, 1e-9))
        w = np.where(eye, 0.0, np.clip(1 - (dd - 2 * wc.robot_radius) / self.margin, 0, 1))
        rel_v = v_next[:, :, None] - vel[:, None]                # own next vs neighbour now
        closing = np.maximum(0.0, -(rel_v * nrm).sum(3, keepdims=True))
        corr = (w * (closing + self.push * w) * nrm).sum(axis=2)
        touched = np.linalg.norm(corr, axis=2) > 1e-9
        self.interventions += int(touched.sum())
        return self.action_for(v_next + corr, world, self.lookahead)


def paired_point_mass_comparison(controller: Any, config: QuadrotorConfig,
                                 seeds: list[int] | tuple[int, ...]) -> list[dict[str, Any]]:
    """The same controller on the quadrotors and on the 3-D point masses of the same episode.

    For each seed the quadrotor episode is reset (take-off included); the point-mass episode
    then starts where the quadrotors were handed over, with the same goals, control rate and
    episode length. Returns per-seed final coverage and collisions of both (point masses:
    collision onsets; quadrotors: crashed robots).
    """
    from gpg_mujoco.sim.world import DiskWorld

    out = []
    wc = config.world
    for seed in seeds:
        quad = QuadrotorWorld(config, seed=seed)
        q_obs = quad.reset()
        pm_cfg = wc.replace(physics_timestep=0.01,
                            control_substeps=max(1, round(wc.control_timestep / 0.01)))
        pm = DiskWorld(pm_cfg, seed=seed, goals=quad.goals[0], starts=quad.positions[0])
        p_obs = pm.reset()
        for _ in range(wc.episode_steps):
            rq = quad.step(controller(q_obs, quad))
            rp = pm.step(controller(p_obs, pm))
            q_obs, p_obs = rq.observation, rp.observation
        out.append({"seed": seed, "n_robots": quad.n,
                    "quad_coverage": float(rq.info["coverage"][0]),
                    "quad_crashed_robots": int(rq.info["n_crashed"][0]),
                    "point_mass_coverage": float(rp.info["coverage"][0]),
                    "point_mass_collisions": int(rp.info["episode_collisions"][0])})
    return out
