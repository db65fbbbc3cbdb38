"""Scripted controllers: the experts DAgger imitates and the references a policy is judged
against. Each reads the world it is called with (positions, velocities, goals, obstacles) and
returns normalised actions (B, N, d); all but `CAPTBaseline` are memoryless, so they label any
state DAgger visits.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gpg_mujoco.baselines.capt import CAPTController, assign, plan_capt
from gpg_mujoco.baselines.experts import goal_seeking_action, greedy_assignment
from gpg_mujoco.sim.claims import claims
from gpg_mujoco.sim.observation import PointIndex, free_goal_knn, kdtree
from gpg_mujoco.sim.world import DiskWorld, saturate


def velocity_command(world: DiskWorld, v_des: np.ndarray, k_v: float = 4.0) -> np.ndarray:
    """Normalised action that makes the robots track the desired velocity v_des (B, N, 2) m/s.

    Single integrator: the action *is* a velocity, u = v_des / max_speed. Point mass: a
    first-order velocity loop with drag feed-forward, u = (drag v_des + k_v (v_des - v)) / a_max.
    """
    cfg = world.config
    if cfg.dynamics == "single_integrator":
        return v_des / cfg.max_speed
    drag = cfg.drag / cfg.robot_mass
    acc = drag * v_des + k_v * (v_des - world.velocities)
    return acc / cfg.max_accel


def _assign_batch(pos: np.ndarray, goals: np.ndarray, greedy: bool = False) -> np.ndarray:
    """Goal of each robot (B, N, d) under the squared-distance (or greedy) assignment."""
    pick = greedy_assignment if greedy else assign
    return np.stack([goals[b][pick(pos[b], goals[b])] for b in range(pos.shape[0])])


def _goal_seeking(delta: np.ndarray, speed: float, tau: float) -> np.ndarray:
    """Velocity (m/s) towards targets at `speed`, slowing to stop on them within tau."""
    return speed * goal_seeking_action(np.zeros_like(delta), delta, speed, tau)


def avoid_obstacles(world: DiskWorld, v: np.ndarray, margin: float = 0.3,
                    push: float = 0.0) -> np.ndarray:
    """Remove the velocity component into nearby obstacles and slide along them instead.

    With `push` > 0 (m/s) a robot inside the margin is also pushed away from the obstacle, at
    up to `push` at contact (the restoring force `separate_robots` explains)."""
    cfg = world.config
    if cfg.n_obstacles == 0:
        return v
    pos = world.positions
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    away = np.zeros_like(v)
    for k in range(cfg.n_obstacles):
        rel = pos - world.obstacles[:, None, k, :]
        dist = np.linalg.norm(rel, axis=-1, keepdims=True)
        n = rel / np.maximum(dist, 1e-9)
        clearance = dist - (cfg.obstacle_radius + cfg.robot_radius)
        w = np.clip(1.0 - clearance / margin, 0.0, 1.0)
        inward = np.maximum(0.0, -(v * n).sum(-1, keepdims=True))
        t = np.concatenate([-n[..., 1:], n[..., :1]], axis=-1)
        side = np.where((v * t).sum(-1, keepdims=True) >= 0, 1.0, -1.0)
        v = v + w * inward * (n + side * t)
        if push:
            away += w * push * n
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.minimum(1.0, speed / np.maximum(norm, 1e-9)) + away


def separate_robots(world: DiskWorld, v: np.ndarray, margin: float = 0.12,
                    push: float = 0.0) -> np.ndarray:
    """Remove the approaching component of velocity between robots closer than 2r + margin.

    With `push` > 0 (m/s) such robots are also pushed apart, at up to `push` at contact
    (linear in the gap, as the removal is). Removal alone leaves contact marginally stable:
    a robot that imitates it with a small bias towards a neighbour drifts into it, while the
    push gives the imitated behaviour a restoring force. Sparse over the pairs within reach
    (KD-tree per episode), so it runs at any N.
    """
    cfg = world.config
    pos = world.positions
    reach = 2 * cfg.robot_radius + margin
    out = v.copy()
    for b in range(pos.shape[0]):
        pairs = kdtree(pos[b]).query_pairs(reach, output_type="ndarray")
        if not len(pairs):
            continue
        i, j = pairs[:, 0], pairs[:, 1]
        rel = pos[b, i] - pos[b, j]                                     # i - j
        dist = np.linalg.norm(rel, axis=-1, keepdims=True)
        n = rel / np.maximum(dist, 1e-9)
        w = np.clip(1.0 - (dist - 2 * cfg.robot_radius) / margin, 0.0, 1.0)
        # i is pushed along +n when closing on j, j along -n when closing on i
        close_i = np.maximum(0.0, -(v[b, i] * n).sum(-1, keepdims=True))
        close_j = np.maximum(0.0, (v[b, j] * n).sum(-1, keepdims=True))
        np.add.at(out[b], i, w * (close_i + push) * n)
        np.add.at(out[b], j, -w * (close_j + push) * n)
    return out


def nearest_free_goals(world: DiskWorld) -> tuple[np.ndarray, np.ndarray]:
    """Each robot's nearest goal that no other robot occupies (B,N,d), and whether it has one.

    A robot on a goal keeps it. This is what `sense_free_goals` lets a robot see: its first
    goal slot.
    """
    cfg = world.config
    pos = world.positions
    target = pos.copy()
    found = np.zeros(pos.shape[:2], dtype=bool)
    for b in range(pos.shape[0]):
        occupant, nearest = PointIndex(pos[b]).query(world.goals[b], 1, bound=cfg.goal_radius)
        idx, dist = free_goal_knn(world.goals[b], nearest[:, 0], occupant[:, 0], pos[b], 1,
                                  cfg.goal_radius)
        found[b] = np.isfinite(dist[:, 0])
        target[b, found[b]] = world.goals[b, idx[found[b], 0]]
    return target, found


def local_greedy_controller(world: DiskWorld, tau: float = 0.15, robot_margin: float = 0.12,
                            obstacle_margin: float = 0.3, safety: bool = True,
                            robot_push: float = 0.0, obstacle_push: float = 0.0) -> np.ndarray:
    """Decentralised reference and imitation expert: full speed to the nearest free goal.

    Every input is local (the nearest unoccupied goal, the robots about to touch, nearby
    obstacles), so a policy with `sense_free_goals` can represent it exactly, at any N:
    unlike the assignment experts, it does not ask a robot to know where the whole swarm is.
    """
    cfg = world.config
    target, _ = nearest_free_goals(world)
    v = _goal_seeking(target - world.positions, cfg.max_speed, tau)
    if safety:
        v = avoid_obstacles(world, v, margin=obstacle_margin, push=obstacle_push)
        v = separate_robots(world, v, margin=robot_margin, push=robot_push)
    return velocity_command(world, v)


def local_matching_targets(world: DiskWorld, sense_goals: int = 32, sense_robots: int = 32,
                           unmatched: str = "far", cost: str = "greedy",
                           hand_off: float = 0.0, rounds: int = 1,
                           seat_speed: float = 0.0, reach: str = "two_hops") -> np.ndarray:
    """Each robot's goal under an assignment of its own neighbourhood (B, N, d): its
    `sense_goals` nearest free goals and `sense_robots` nearest robots not on a goal, at
    `cost`, with `hand_off`, `rounds`, `seat_speed` and `reach` (`claims.claims`; a robot on a goal
    keeps it unless handed on or, with `seat_speed`, passing through). A robot with no free
    goal left stays put."""
    out = world.positions.copy()
    cfg = world.config
    speeds = np.linalg.norm(world.velocities, axis=-1) if seat_speed else [None] * world.batch_size
    for b in range(world.batch_size):
        mine = claims(world.positions[b], world.goals[b], cfg.goal_radius, sense_goals,
                      sense_robots, unmatched, cost=cost, hand_off=hand_off,
                      clearance=2 * cfg.robot_radius, rounds=rounds, speeds=speeds[b],
                      seat_speed=seat_speed, reach=reach)
        out[b, mine >= 0] = world.goals[b, mine[mine >= 0]]
    return out


def local_matching_controller(world: DiskWorld, sense_goals: int = 32, sense_robots: int = 32,
                              unmatched: str = "far", tau: float = 0.15,
                              robot_margin: float = 0.12, obstacle_margin: float = 0.3,
                              safety: bool = True, robot_push: float = 0.0,
                              obstacle_push: float = 0.0, cost: str = "greedy",
                              hand_off: float = 0.0, rounds: int = 1,
                              seat_speed: float = 0.0, reach: str = "two_hops") -> np.ndarray:
    """Decentralised reference: full speed to the goal of an assignment of the robot's own
    neighbourhood (`local_matching_targets`), with `local_greedy_controller`'s safety
    rules. Memoryless, so also a DAgger expert: the goal it heads for is the first goal slot
    of a policy that senses `goal_claims = sense_goals = sense_robots` with the same
    `claim_cost`, `claim_hand_off`, `claim_rounds`, `claim_seat_speed` and `claim_reach`."""
    cfg = world.config
    target = local_matching_targets(world, sense_goals, sense_robots, unmatched, cost, hand_off,
                                    rounds, seat_speed, reach)
    v = _goal_seeking(target - world.positions, cfg.max_speed, tau)
    if safety:
        v = avoid_obstacles(world, v, margin=obstacle_margin, push=obstacle_push)
        v = separate_robots(world, v, margin=robot_margin, push=robot_push)
    return velocity_command(world, v)


# `local_assignment`: the claims of the shipped claims policy (squared cost, hand-off, one
# exchange of claims between neighbours, seated only once slower than 0.75 m/s).
ASSIGNMENT_CLAIMS = {"cost": "squared", "hand_off": 0.5, "rounds": 2, "seat_speed": 0.75}


def local_assignment_controller(world: DiskWorld, **kwargs: Any) -> np.ndarray:
    """`local_matching_controller` at CAPT's cost with hand-offs and an exchange of claims
    (`ASSIGNMENT_CLAIMS`)."""
    return local_matching_controller(world, **{**ASSIGNMENT_CLAIMS, **kwargs})


def local_greedy_vo_expert(world: DiskWorld, horizon: float = 1.0, radius_margin: float = 0.1,
                           lag_compensation: bool = True, **greedy_kwargs: Any) -> np.ndarray:
    """`local_greedy_controller` behind the VO safety layer (GPG+VO's backup, `safety.py`).

    The nearest-free-goal rule alone jams in crowds (at N = 100 on the transfer study's
    block-start layouts 0.89-1 of the robots touch another); behind velocity obstacles it
    covers the same goals with next to no contact. Still decentralised: ORCA uses each
    robot's nearby robots and their velocities (`sense_robot_velocities` shows a policy
    those of the robots it senses), so it is a DAgger expert a student can see enough to
    follow (how far that carries to large N:
    experiments/crowd_variants/transfer_free_goals_vo*.toml).
    `lag_compensation=False` runs the layer without its allowance for the servo's lag (the
    ablation two experiment recipes train with).
    """
    from gpg_mujoco.safety import VOSafetyLayer

    layer = VOSafetyLayer(lambda obs, w: local_greedy_controller(w, **greedy_kwargs),
                          horizon=horizon, radius_margin=radius_margin,
                          lag_compensation=lag_compensation)
    labels = layer({}, world)
    # Labels as the world applies them: a lag-compensated command may exceed the unit disc
    # (the uncompensated layer's never do).
    return saturate(labels) if lag_compensation else labels


def capt_replan_expert(world: DiskWorld, tau: float = 0.5, speed_fraction: float = 1.0,
                       safety: bool = True, shared: bool = True,
                       greedy: bool = False, robot_margin: float = 0.12,
                       obstacle_margin: float = 0.3, robot_push: float = 0.0,
                       obstacle_push: float = 0.0) -> np.ndarray:
    """Collision-aware imitation expert, re-planned from the current state every call.

    CAPT from the current positions: squared-distance assignment and one shared time scaling
    (every robot moves at dist_i / t_f with t_f = max_j dist_j / v), so robots arrive together;
    near the goals the speed decays as dist / tau. With shared=False every robot moves at its
    own top speed (easier to imitate from local views); greedy=True uses the greedy
    nearest-pair assignment instead of the optimal one. Adds a sliding rule around obstacles
    and removes closing velocity between robots about to touch. Memoryless: DAgger-friendly.
    """
    cfg = world.config
    pos = world.positions
    target = _assign_batch(pos, world.goals, greedy=greedy)
    delta = target - pos
    dist = np.linalg.norm(delta, axis=-1, keepdims=True)
    v_max = cfg.max_speed * speed_fraction
    longest = dist.max(axis=1, keepdims=True) if shared else dist
    t_f = np.maximum(longest / v_max, tau)
    v = delta / t_f
    if safety:
        v = avoid_obstacles(world, v, margin=obstacle_margin, push=obstacle_push)
        v = separate_robots(world, v, margin=robot_margin, push=robot_push)
    return velocity_command(world, v)


def hungarian_controller(world: DiskWorld, tau: float | None = None) -> np.ndarray:
    """Full-speed straight to the squared-distance assignment (re-solved each call)."""
    cfg = world.config
    pos = world.positions
    delta = _assign_batch(pos, world.goals) - pos
    return velocity_command(world, _goal_seeking(delta, cfg.max_speed,
                                                 tau or cfg.control_timestep))


def greedy_controller(world: DiskWorld, tau: float | None = None) -> np.ndarray:
    cfg = world.config
    pos = world.positions
    delta = _assign_batch(pos, world.goals, greedy=True) - pos
    return velocity_command(world, _goal_seeking(delta, cfg.max_speed,
                                                 tau or cfg.control_timestep))


class CAPTBaseline:
    """The CAPT oracle: one plan per episode from its start, tracked open-loop in time.

    Planned at the robots' own limits, as the learned policies run: single integrators at
    max_speed; point masses to the actuator's max_accel, drag included (`final_time`). The
    tracking loop has no headroom left, so a robot that lags its plan saturates: CAPT's time
    is what the simulated robots achieve (`time_to_goals`), not the plan's t_f.
    """

    def __init__(self) -> None:
        self.plans: dict[int, CAPTController] = {}

    def __call__(self, obs: dict[str, np.ndarray], world: DiskWorld) -> np.ndarray:
        cfg = world.config
        pos, vel = world.positions, world.velocities
        out = np.zeros_like(pos)
        point_mass = cfg.dynamics == "point_mass"
        for b in range(world.batch_size):
            if world.steps[b] == 0 or b not in self.plans:
                plan = plan_capt(pos[b], world.goals[b], v_max=cfg.max_speed,
                                 a_max=cfg.max_accel if point_mass else None,
                                 profile="cubic" if point_mass else "linear",
                                 drag=cfg.drag / cfg.robot_mass if point_mass else 0.0)
                self.plans[b] = CAPTController.from_config(plan, cfg.replace(
                    damping=cfg.drag) if point_mass else cfg)
            t = world.steps[b] * cfg.control_timestep
            out[b] = self.plans[b](t, pos[b], vel[b])
        return out
