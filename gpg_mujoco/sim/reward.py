"""The paper's reward and the per-step safety quantities, from positions alone.

- `coverage_reward`: eq. (2), the number of goals with at least one robot within R.
- `shaped_reward`: a dense training signal (never used in evaluation): minus the mean over
  goals of the distance to the nearest robot, minus `collision_penalty` per collision onset
  (and, where `push_penalty` is set, minus it times `push_into_neighbours`).
- Collisions (contact onsets at every physics step) are defined and counted in `contacts.py`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from gpg_mujoco.sim.observation import DENSE_MAX, sensed_surfaces, taken_by_others


def goal_robot_sq(goals: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Squared distances (B,G,N) from every goal (B,G,d) to every robot (B,N,d)."""
    diff = goals[:, :, None, :] - positions[:, None, :, :]
    return np.einsum("bgnd,bgnd->bgn", diff, diff)


def nearest_robot_distance(goals: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Distance from each goal to its nearest robot: goals (B,G,d), positions (B,N,d) -> (B,G)."""
    b, n = positions.shape[:2]
    if n <= DENSE_MAX and goals.shape[1] <= DENSE_MAX:
        return np.sqrt(goal_robot_sq(goals, positions).min(axis=2))
    return np.stack([cKDTree(positions[e]).query(goals[e], k=1)[0] for e in range(b)])


def coverage_reward(goals: np.ndarray, positions: np.ndarray, goal_radius: float) -> np.ndarray:
    """Eq. (2): number of goals with a robot within `goal_radius`, per episode (B,)."""
    return (nearest_robot_distance(goals, positions) <= goal_radius).sum(axis=1)


def difference_reward(goals: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Each robot's share (B, N) of the shaped reward's distance term: D_i = r - r_{-i}.

    r_{-i} is the reward with robot i removed, so D_i = (1/G) * sum over the goals whose
    nearest robot is i of (second-nearest distance - nearest distance) >= 0. Robot i moves
    D_i exactly as much as it moves the team's reward (r_{-i} does not depend on robot i),
    while D_i ignores every goal robot i is not nearest to, so most of the other robots'
    moves no longer reach robot i's credit (Wolpert and Tumer's difference rewards). It
    still depends on the runner-up of robot i's goals, and weighting each robot by its own
    D_i drops the cross-robot terms of the team gradient: faster, not unbiased. Needs N >= 2.
    """
    b, n = positions.shape[:2]
    if n < 2:
        raise ValueError(f"difference rewards need n_robots >= 2, got {n}")
    d = np.sqrt(goal_robot_sq(goals, positions))              # (B, G, N)
    two = np.partition(d, 1, axis=2)[..., :2]
    nearest = d.argmin(axis=2)                                # (B, G)
    gain = (two[..., 1] - two[..., 0]) / goals.shape[1]
    out = np.zeros((b, n))
    np.add.at(out, (np.arange(b)[:, None], nearest), gain)
    return out


def free_goal_progress(goals: np.ndarray, positions: np.ndarray, goal_radius: float,
                       cap: float) -> np.ndarray:
    """Each robot's share (B, N): minus its distance to the nearest goal no *other* robot
    occupies (the goal `sense_free_goals` shows it first), capped at `cap` (m).

    Difference rewards credit a goal to its nearest robot, so a robot queued behind seated
    robots earns nothing for approaching the free goals beyond them (their nearest robot is a
    seated neighbour) and holding still, with no contact, is its best reply: the crowd
    stage's stall. Here every robot answers for exactly one goal, the one it is heading for,
    and sitting on it is the best it can do, so neither hovering between goals nor waiting
    pays. Occupied: a goal's nearest robot is within `goal_radius`. Divided by the number of
    goals, as the difference reward's per-goal gains are, so a collision penalty weighs the
    same against either.
    """
    if not cap > 0:
        raise ValueError(f"cap must be > 0, got {cap!r}")
    return -np.minimum(free_goal_distances(goals, positions, goal_radius).min(axis=1),
                       cap) / goals.shape[1]


def free_goal_distances(goals: np.ndarray, positions: np.ndarray, goal_radius: float
                        ) -> np.ndarray:
    """(B, G, N): robot n's distance to goal g, inf where another robot occupies g (its
    nearest robot, within `goal_radius`). Each robot's nearest free goal is its argmin over G."""
    d = np.sqrt(goal_robot_sq(goals, positions))              # (B, G, N)
    taken = taken_by_others(d.min(axis=2), d.argmin(axis=2), positions.shape[1], goal_radius)
    return np.where(taken, np.inf, d)


def hold_reward(goals: np.ndarray, positions: np.ndarray, reward: str, goal_radius: float
                ) -> np.ndarray:
    """The reward (B,) the current state earns per step if every robot holds still.

    Collision-free by construction (nothing moves, nothing new touches): minus the mean goal
    distance for the shaped reward, the covered-goal count for eq. (2). A function of the
    state alone, so training may subtract its discounted sum as a policy-gradient baseline
    (for quadrotors only an approximation of their reward, which drops crashed robots and
    caps distances: still unbiased, as any function of the state is).
    """
    nearest = nearest_robot_distance(goals, positions)
    if reward == "shaped":
        return -nearest.mean(axis=1)
    return (nearest <= goal_radius).sum(axis=1).astype(np.float64)


def push_into_neighbours(observation: dict[str, np.ndarray], actions: np.ndarray,
                         config: Any) -> np.ndarray:
    """How hard each robot (B, N) drives into the neighbours it senses near contact.

    Sum over the sensed robots and obstacles j of max(0, a_i . u_ij) * closeness_ij, where
    a_i is the robot's saturated normalised action, u_ij the unit vector towards j, and
    closeness_ij = clip(1 - gap_ij / push_margin, 0, 1) for the surface gap gap_ij. Taken from
    the observation the action was chosen on (what the robot could see), and from the
    robot's own action only, so under a per-robot credit it answers for its own pushing;
    sliding past a neighbour (the tangential part) and holding still cost nothing.

    With push_headway = tau > 0, closeness to a sensed robot j moving at least
    push_moving_speed is at least clip(1 - t_ij / tau, 0, 1), where t_ij is the time until i
    touches j if i moves at its commanded velocity and j keeps its current one (v_j from the
    sensed relative velocities), infinite off a collision course: a robot closing fast on a
    slower one ahead is charged while there is room to brake, one passing a neighbour with
    room to spare, or moving with the crowd around it, is not (the commanded velocity inside
    the neighbour's velocity obstacle). Headways of 0.5 s and more were measured to stall
    robots behind seated rows (experiments/crowd_variants/transfer_free_goals_crowd_ttc.toml
    uses 0.25 s).
    """
    out = np.zeros(actions.shape[:2])
    headway = config.push_headway
    for block, (rel, dist, gap, mask) in sensed_surfaces(observation, config).items():
        toward = np.einsum("bnmd,bnd->bnm", rel, actions) / np.maximum(dist, 1e-9)
        close = np.clip(1.0 - gap / config.push_margin, 0.0, 1.0)
        if headway and block == "robots":
            v_other = observation["robots_velocity"] + observation["velocity"][:, :, None]
            w = config.max_speed * actions[:, :, None, :] - v_other  # relative to j
            soon = np.clip(1.0 - time_to_contact(rel, w, dist - gap) / headway, 0.0, 1.0)
            if config.push_moving_speed:  # seated robots exempt
                soon[np.linalg.norm(v_other, axis=-1) < config.push_moving_speed] = 0.0
            close = np.maximum(close, soon)
        out += (close * mask * np.maximum(toward, 0.0)).sum(axis=2)
    return out


def time_to_contact(rel: np.ndarray, closing: np.ndarray, radius: np.ndarray | float
                    ) -> np.ndarray:
    """Seconds until two disks touch (..., M): `rel` the vector from a robot to each other
    body, `closing` the robot's velocity relative to it, `radius` the sum of their radii.
    0 when they already overlap, inf when the relative motion misses (|rel - closing t| > radius
    for all t >= 0)."""
    pw = np.einsum("...d,...d->...", rel, closing)
    ww = np.einsum("...d,...d->...", closing, closing)
    pp = np.einsum("...d,...d->...", rel, rel)
    disc = pw * pw - ww * (pp - np.square(radius))
    hit = (pw > 0) & (disc >= 0) & (ww > 0)
    t = np.where(hit, (pw - np.sqrt(np.maximum(disc, 0.0))) / np.where(ww > 0, ww, 1.0), np.inf)
    return np.where(pp <= np.square(radius), 0.0, t)


def shaped_reward(nearest: np.ndarray, collisions: np.ndarray, collision_penalty: float
                  ) -> np.ndarray:
    """Dense training reward (B,): -mean_g min_n ||g - r_n|| - penalty * collision onsets.

    `nearest` (B,G) is each goal's distance to its nearest robot (`nearest_robot_distance`).
    """
    return -nearest.mean(axis=1) - collision_penalty * collisions
