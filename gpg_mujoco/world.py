"""The batched disk-robot world: B independent episodes of N robots stepped as one MuJoCo model.

Data flows one way: formation -> scene -> physics -> observation/graph -> (policy) -> action ->
physics. This class owns the physics state and the per-episode bookkeeping (goals, obstacles,
contacts, step counters); observation and reward are pure functions of positions in
`observation.py` and `reward.py`. Every environment interface in the suite is this world with
B = 1; training uses it with B = hundreds.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

from gpg_mujoco import reward as rw
from gpg_mujoco.config import ConfigError, WorldConfig
from gpg_mujoco.formations import sample_formation, validate_positions
from gpg_mujoco.observation import (
    DENSE_MAX,
    ObservationLayout,
    PointIndex,
    neighbourhoods,
    observe,
    per_axis,
    row_norm,
)
from gpg_mujoco.scene import compile_scene

_MAX_OBSTACLE_TRIES = 50


def saturate(actions: np.ndarray) -> np.ndarray:
    """Normalised actions (..., dim) scaled into the unit ball: a real actuator caps the
    magnitude, not each axis."""
    return actions / per_axis(np.maximum(row_norm(actions), 1.0), actions.shape[-1])


def servo_lag(config: WorldConfig) -> float:
    """Weight alpha of the current velocity in a single-integrator robot's mean velocity over
    the next control step: mean = alpha * v_now + (1 - alpha) * v_commanded, free of contact.

    The robot is a velocity servo (kv = velocity_gain * mass) that MuJoCo's implicit-fast
    integrator steps as v' = (v + h g c) / (1 + h g) per physics step h, so after substep j
    v = c + (v_now - c) rho^j with rho = 1 / (1 + h g). At the defaults (g = 50/s, h = 10 ms,
    5 substeps) alpha = 0.347: a third of the step is still driven at the old velocity,
    which is what a controller that plans the next step's motion must allow for.
    """
    rho = 1.0 / (1.0 + config.physics_timestep * config.velocity_gain)
    n = config.control_substeps
    return rho * (1.0 - rho ** n) / (n * (1.0 - rho))


@dataclass
class StepResult:
    """What one control step of every episode returns (all arrays have leading dim B)."""

    observation: dict[str, np.ndarray]
    reward: np.ndarray          # (B,) training reward (eq. 2 unless config.reward == "shaped")
    done: np.ndarray            # (B,) episode over: time limit or physics blow-up
    info: dict[str, np.ndarray]


class DiskWorld:
    """B episodes of the same task in one compiled model, with per-episode reset.

    `goals` / `starts`, when given, are fixed (N, dim) layouts used at every reset instead of the
    configured formations (validated like the formations are).
    """

    def __init__(self, config: WorldConfig, batch_size: int = 1, seed: int | None = None,
                 goals: np.ndarray | None = None, starts: np.ndarray | None = None) -> None:
        self.config = config
        self.batch_size = batch_size
        shared, self.scene = compile_scene(config, batch_size)
        self.model = copy.copy(shared)  # private: goals and obstacles move via geom_pos
        self.data = mujoco.MjData(self.model)
        self.layout = ObservationLayout.from_config(config)
        self.rng = np.random.default_rng(config.seed if seed is None else seed)
        n = config.n_robots
        d = self.dim = config.dim
        self._fixed_goals = None if goals is None else validate_positions(
            goals, n, config.goal_separation, name="goals", dim=d)
        self._fixed_starts = None if starts is None else validate_positions(
            starts, n, config.start_separation, name="starts", dim=d)
        b, k = batch_size, config.n_obstacles
        self.goals = np.zeros((b, n, d))
        self.obstacles = np.zeros((b, k, d))
        self.steps = np.zeros(b, dtype=np.int64)
        self.episode_collisions = np.zeros(b, dtype=np.int64)
        # Distinct robot-robot and robot-obstacle pairs that have touched this episode: a pair
        # jammed against each other re-touches every few steps, which the onset count repeats.
        self.episode_pairs = np.zeros(b, dtype=np.int64)
        self._touched_dense = np.zeros((0, n, n), dtype=bool)  # (B, N, N) once dense contacts
        self._touched_codes: list[set[int]] = [set() for _ in range(b)]  # KD-tree pair codes
        self._touched_obstacles = np.zeros((b, n, k), dtype=bool)
        self._robot_contacts: np.ndarray | list[np.ndarray] = []
        self._obstacle_contacts = np.zeros((b, n, k), dtype=bool)
        self._unstable = np.zeros(b, dtype=bool)
        self._qpos = self.data.qpos.reshape(b, n, d)
        self._qvel = self.data.qvel.reshape(b, n, d)
        self._ctrl = self.data.ctrl.reshape(b, n, d)
        self.observation: dict[str, np.ndarray] = {}
        self._goal_trees: list = []   # per-episode PointIndex of the (static) goals, large N

    # State views ---------------------------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        """(B, N, dim) robot positions in each arena's frame (a copy)."""
        return self._qpos.copy()

    @property
    def velocities(self) -> np.ndarray:
        return self._qvel.copy()

    # Episodes ------------------------------------------------------------------------
    def _sample_obstacles(self, goals: np.ndarray, starts: np.ndarray) -> np.ndarray:
        """Obstacles uniform in the arena, clear of goals, starts and each other."""
        cfg = self.config
        k = cfg.n_obstacles
        if k == 0:
            return np.zeros((0, self.dim))
        half = cfg.arena / 2 - cfg.obstacle_radius
        clear = cfg.obstacle_radius + 2 * cfg.robot_radius + 0.05
        gap = 2 * cfg.obstacle_radius + 4 * cfg.robot_radius  # robots fit between obstacles
        placed: list[np.ndarray] = []
        fixed = np.concatenate([goals, starts])
        for _ in range(_MAX_OBSTACLE_TRIES):
            cand = self.rng.uniform(-half, half, size=(4 * k, 2))
            for c in cand:
                if np.min(np.linalg.norm(fixed - c, axis=1)) < clear:
                    continue
                if placed and np.min(np.linalg.norm(np.array(placed) - c, axis=1)) < gap:
                    continue
                placed.append(c)
                if len(placed) == k:
                    return np.array(placed)
        raise ConfigError(
            f"could not place n_obstacles={k} obstacles of obstacle_radius="
            f"{cfg.obstacle_radius} in an arena of side {cfg.arena:.2f} clear of goals and "
            f"starts; lower n_obstacles or obstacle_radius, or raise arena_size")

    def reset(self, episodes: np.ndarray | list[int] | None = None) -> dict[str, np.ndarray]:
        """Re-initialise the given episodes (all by default) and return the observation."""
        cfg, n = self.config, self.config.n_robots
        idx = range(self.batch_size) if episodes is None else np.asarray(episodes).ravel()
        for e in idx:
            goals = self._fixed_goals if self._fixed_goals is not None else sample_formation(
                cfg.goals, n, rng=self.rng, min_separation=cfg.goal_separation,
                default_scale=cfg.default_scale, dim=self.dim)
            starts = self._fixed_starts if self._fixed_starts is not None else sample_formation(
                cfg.starts, n, rng=self.rng, min_separation=cfg.start_separation,
                default_scale=cfg.default_scale, dim=self.dim)
            if goals.shape[1] != self.dim or starts.shape[1] != self.dim:
                raise ConfigError(f"formations must be {self.dim}-D for dim={self.dim}: goals "
                                  f"{cfg.goals.name!r} and starts {cfg.starts.name!r} gave "
                                  f"{goals.shape[1]}-D and {starts.shape[1]}-D points")
            self.goals[e] = goals
            self.obstacles[e] = self._sample_obstacles(goals, starts)
            self._qpos[e] = starts
            self._qvel[e] = 0.0
            self._ctrl[e] = 0.0
            self._place(e)
            self.steps[e] = 0
            self.episode_collisions[e] = 0
            self.episode_pairs[e] = 0
            self._touched_obstacles[e] = False
            self._touched_codes[e] = set()
            if len(self._touched_dense):
                self._touched_dense[e] = False
            self._unstable[e] = False
        # No mj_forward here: observations read qpos directly, and the renderer runs the
        # kinematics it needs. Only the reset episodes' observations are recomputed.
        if episodes is None or not self.observation:
            rows = np.arange(self.batch_size)
        else:
            rows = np.unique(np.asarray(list(idx), dtype=np.int64))
        pos = self._qpos[rows].copy()
        if not self.observation:
            self._last_pos = self._qpos.copy()
        self._last_pos[rows] = pos
        if cfg.n_robots > DENSE_MAX:
            if len(self._goal_trees) != self.batch_size:
                self._goal_trees = [None] * self.batch_size
            for e in rows:
                self._goal_trees[e] = PointIndex(self.goals[e])
        trees = [self._goal_trees[e] for e in rows] if self._goal_trees else None
        nb = neighbourhoods(cfg, pos, self.goals[rows], self.obstacles[rows], trees)
        obs = observe(cfg, pos, self._qvel[rows].copy(), self.goals[rows], self.obstacles[rows],
                      nb)
        # Robots spawned in contact are not collisions: only later onsets count.
        if len(rows) == self.batch_size:
            self._robot_contacts, self._obstacle_contacts = nb.robot_contacts, nb.obstacle_contacts
            self.observation = obs
        else:
            self._obstacle_contacts[rows] = nb.obstacle_contacts
            if isinstance(self._robot_contacts, np.ndarray):
                self._robot_contacts[rows] = nb.robot_contacts
            else:
                for j, e in enumerate(rows):
                    self._robot_contacts[e] = nb.robot_contacts[j]
            for key, value in obs.items():
                self.observation[key][rows] = value
        return self.observation

    def _place(self, e: int) -> None:
        """Move episode e's goal markers and obstacles (static world geoms) into place."""
        off = self.scene.arena_offsets[e]
        d = self.dim
        self.model.geom_pos[self.scene.goal_geoms[e], :d] = self.goals[e] + off[:d]
        if self.config.n_obstacles:
            self.model.geom_pos[self.scene.obstacle_geoms[e], :2] = self.obstacles[e] + off[:2]

    def set_obstacles(self, episode: int, obstacles: np.ndarray) -> None:
        """Place episode `episode`'s obstacles by hand (K, 2), e.g. for hand-made scenes."""
        obstacles = np.asarray(obstacles, dtype=np.float64)
        if obstacles.shape != self.obstacles.shape[1:] or not np.isfinite(obstacles).all():
            raise ValueError(f"obstacles must be a finite array of shape "
                             f"{self.obstacles.shape[1:]}, got {obstacles.shape}")
        self.obstacles[episode] = obstacles
        self._place(episode)
        self.reset_contacts()

    def reset_contacts(self) -> None:
        """Recompute contact state and observations from the current positions."""
        pos = self._qpos.copy()
        nb = neighbourhoods(self.config, pos, self.goals, self.obstacles,
                            self._goal_trees or None)
        self._robot_contacts, self._obstacle_contacts = nb.robot_contacts, nb.obstacle_contacts
        self.observation = observe(self.config, pos, self._qvel.copy(), self.goals,
                                   self.obstacles, nb)

    def _check_actions(self, actions: np.ndarray) -> np.ndarray:
        a = np.asarray(actions, dtype=np.float64)
        shape = (self.batch_size, self.config.n_robots, self.dim)
        if a.shape == shape[1:] and self.batch_size == 1:
            a = a[None]
        if a.shape != shape:
            raise ValueError(f"actions must have shape {shape} (batch, n_robots, dim)"
                             f"{' or ' + str(shape[1:]) if self.batch_size == 1 else ''}, "
                             f"got {np.shape(actions)}")
        if not np.isfinite(a).all():
            bad = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(f"actions must be finite; got {a[tuple(bad)]} at index "
                             f"{tuple(int(x) for x in bad)}")
        return saturate(a)

    def _count_first_touches(self, new_robot: np.ndarray | list[np.ndarray],
                             new_obstacle: np.ndarray) -> None:
        """Add to `episode_pairs` the pairs among this step's onsets that never touched before."""
        first = new_obstacle & ~self._touched_obstacles
        self._touched_obstacles |= new_obstacle
        self.episode_pairs += first.sum(axis=(1, 2))
        if isinstance(new_robot, np.ndarray):  # small episodes: dense (B, N, N) contacts
            if not len(self._touched_dense):
                self._touched_dense = np.zeros_like(new_robot)
            first = new_robot & ~self._touched_dense
            self._touched_dense |= new_robot
            self.episode_pairs += first.sum(axis=(1, 2))
            return
        for e, codes in enumerate(new_robot):  # large ones: sorted pair codes i * N + j
            if len(codes):
                seen = self._touched_codes[e]
                before = len(seen)
                seen.update(codes.tolist())
                self.episode_pairs[e] += len(seen) - before

    def step(self, actions: np.ndarray) -> StepResult:
        """Apply normalised actions (B, N, dim) for one control step of every episode."""
        cfg = self.config
        a = self._check_actions(actions)
        push = None
        if cfg.reward == "shaped" and cfg.push_penalty > 0:
            if not self.observation:
                raise RuntimeError("push_penalty is charged on the last observation: call "
                                   "reset() before step()")
            push = rw.push_into_neighbours(self.observation, a, cfg)  # what the robots saw
        limit = cfg.robot_mass * cfg.max_accel if cfg.dynamics == "point_mass" else cfg.max_speed
        self._ctrl[:] = a * limit
        mujoco.mj_step(self.model, self.data, nstep=cfg.control_substeps)
        self.steps += 1

        pos, vel = self._qpos.copy(), self._qvel.copy()
        unstable = ~(np.isfinite(pos).all(axis=(1, 2)) & np.isfinite(vel).all(axis=(1, 2)))
        unstable |= np.abs(pos).max(axis=(1, 2), initial=0.0) > 1e6
        if unstable.any():
            # Park the episode at its last finite state so NaNs neither reach observations
            # nor spread through the shared solver; it ends flagged and waits for a reset.
            self._qpos[unstable] = self._last_pos[unstable]
            self._qvel[unstable] = 0.0
            self._ctrl[unstable] = 0.0
            pos[unstable], vel[unstable] = self._last_pos[unstable], 0.0
        self._unstable |= unstable
        self._last_pos = pos

        nb = neighbourhoods(cfg, pos, self.goals, self.obstacles, self._goal_trees or None)
        new_robot = rw.new_contacts(nb.robot_contacts, self._robot_contacts)
        robot_part = rw.onsets_per_robot(new_robot, cfg.n_robots)
        new_obstacle = nb.obstacle_contacts & ~self._obstacle_contacts      # (B, N, K)
        self._count_first_touches(new_robot, new_obstacle)
        collisions = robot_part.sum(axis=1) // 2        # each onset counted for both robots
        obstacle_collisions = new_obstacle.sum(axis=(1, 2))
        per_robot = robot_part + new_obstacle.sum(axis=2)
        self._robot_contacts, self._obstacle_contacts = nb.robot_contacts, nb.obstacle_contacts
        self.episode_collisions += collisions + obstacle_collisions

        nearest = nb.goal_nearest_robot
        n_covered = (nearest <= cfg.goal_radius).sum(axis=1)
        all_covered = n_covered == cfg.n_robots
        if cfg.reward == "shaped":
            reward = rw.shaped_reward(nearest, collisions + obstacle_collisions,
                                      cfg.collision_penalty)
            if push is not None:
                reward -= cfg.push_penalty * push.sum(axis=1)
        else:
            reward = n_covered.astype(np.float64)
        done = (self.steps >= cfg.episode_steps) | self._unstable
        info = {
            "coverage_reward": n_covered.astype(np.float64),
            "coverage": n_covered / cfg.n_robots,
            "all_covered": all_covered,
            "collisions": collisions,
            "obstacle_collisions": obstacle_collisions,
            "collisions_per_robot": per_robot,  # (B, N) onsets each robot took part in
            "episode_collisions": self.episode_collisions.copy(),
            "episode_collided_pairs": self.episode_pairs.copy(),
            "success": all_covered & (self.episode_collisions == 0),
            "physics_unstable": self._unstable.copy(),
            "step": self.steps.copy(),
        }
        if push is not None:
            info["push_per_robot"] = push  # (B, N) `reward.push_into_neighbours`
        self.observation = observe(cfg, pos, vel, self.goals, self.obstacles, nb)
        return StepResult(self.observation, reward, done, info)
