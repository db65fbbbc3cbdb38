"""The batched disk-robot world: B independent episodes of N robots on one compiled model.

Data flows one way: formation -> scene -> physics -> observation/graph -> (policy) -> action ->
physics. This class owns the physics state and the per-episode bookkeeping (goals, obstacles,
contacts, step counters); observation, reward and contact counting are pure functions of
positions in `observation.py`, `reward.py` and `contacts.py`. Every environment interface in
the suite is this world with B = 1; training uses it with B = hundreds.

Each episode has its own state vector, and a control step of all of them is one
`mujoco.rollout` call (C, no Python per episode or per physics step) that returns the state
after every physics step. So an episode's trajectory does not depend on which episodes share
its batch (a test checks bit-identity through contacts), and contacts are counted at every
physics step. The rollout starts each control step from (qpos, qvel) with a fresh solver warm
start, so that pair *is* the whole state: an episode restored from it continues bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import mujoco
import mujoco.rollout
import numpy as np

from gpg_mujoco.sim import contacts as ct
from gpg_mujoco.sim import reward as rw
from gpg_mujoco.sim.config import ConfigError, WorldConfig
from gpg_mujoco.sim.formations import sample_formation, validate_positions
from gpg_mujoco.sim.observation import (
    DENSE_MAX,
    Neighbourhoods,
    ObservationLayout,
    PointIndex,
    neighbourhoods,
    observe,
    per_axis,
    row_norm,
)
from gpg_mujoco.sim.relay import ClaimRelay
from gpg_mujoco.sim.scene import compile_scene

_MAX_OBSTACLE_TRIES = 50
_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS  # time, qpos, qvel: all a disk world carries
_FATAL_WARNINGS = (mujoco.mjtWarning.mjWARN_CONTACTFULL, mujoco.mjtWarning.mjWARN_CNSTRFULL,
                   mujoco.mjtWarning.mjWARN_BADCTRL)


def saturate(actions: np.ndarray) -> np.ndarray:
    """Normalised actions (..., dim) scaled into the unit ball: a real actuator caps the
    magnitude, not each axis. Rows too long to square (|a| > 1e150) are scaled down first,
    so they saturate at norm 1 instead of overflowing to a zero action."""
    d = actions.shape[-1]
    peak = np.abs(actions).max(axis=-1)
    huge = peak > 1e150
    if huge.any():
        actions = actions / per_axis(np.where(huge, peak, 1.0), d)
    return actions / per_axis(np.maximum(row_norm(actions), 1.0), d)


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

    Episodes are numbered in the order they are reset (all B at once count in slot order),
    and episode k draws its layout from its own generator seeded with (seed, k): so an
    episode depends on (seed, k) alone, not on the batch size or the slot it lands in.
    `seed_episodes` restarts the numbering from a new seed.
    """

    def __init__(self, config: WorldConfig, batch_size: int = 1, seed: int | None = None,
                 goals: np.ndarray | None = None,
                 starts: np.ndarray | Callable[[np.ndarray, np.random.Generator], np.ndarray]
                 | None = None, threads: int = 1, obstacles: np.ndarray | None = None) -> None:
        for name, value in (("batch_size", batch_size), ("threads", threads)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        self.config = config
        self.batch_size = b = int(batch_size)
        self.model, self.scene = compile_scene(config)  # shared and read-only
        self.layout = ObservationLayout.from_config(config)
        self.seed_episodes(config.seed if seed is None else seed)
        n = config.n_robots
        d = self.dim = config.dim
        self._fixed_goals = None if goals is None else validate_positions(
            goals, n, config.goal_separation, name="goals", dim=d)
        # `starts` may also be a rule, starts(goals, rng) -> (N, d), drawn per episode from the
        # episode's own generator (e.g. `transfer.start_block`: clear of any goals).
        self._starts_rule = starts if callable(starts) else None
        self._fixed_starts = None if starts is None or callable(starts) else validate_positions(
            starts, n, config.start_separation, name="starts", dim=d)
        k = config.n_obstacles
        self._fixed_obstacles = None
        if obstacles is not None:
            fixed = np.asarray(obstacles, dtype=np.float64)
            if fixed.ndim != 2 or fixed.shape[1] != d or not np.isfinite(fixed).all():
                raise ValueError(f"obstacles must be a finite (K, {d}) array of centres, got "
                                 f"shape {fixed.shape}")
            if len(fixed) != k:
                raise ValueError(f"obstacles: {len(fixed)} given but the scene has "
                                 f"n_obstacles={k}; set n_obstacles={len(fixed)}")
            self._fixed_obstacles = fixed
        self.goals = np.zeros((b, n, d))
        self.obstacles = np.zeros((b, k, d))
        self.steps = np.zeros(b, dtype=np.int64)
        # Per episode, a seed for whatever else must be random in it (a stochastic policy's
        # noise), drawn from the episode's own generator after its layout.
        self.episode_seed = np.zeros(b, dtype=np.int64)
        self.episode_collisions = np.zeros(b, dtype=np.int64)
        # Distinct robot-robot and robot-obstacle pairs that have touched this episode: a pair
        # jammed against each other re-touches every few steps, which the onset count repeats.
        self.episode_pairs = np.zeros(b, dtype=np.int64)
        # Pair codes i * N + j that touched: (B, N * N) bool for small episodes, sets for large.
        self._touched_dense = np.zeros((b, n * n if n <= DENSE_MAX else 0), dtype=bool)
        self._touched_codes: list[set[int]] = [set() for _ in range(b)]
        self._touched_obstacles = np.zeros((b, n, k), dtype=bool)
        self._unstable = np.zeros(b, dtype=bool)
        # Per-episode physics state (time, qpos, qvel) and the rollout's buffers.
        nq = n * d
        self._state = np.zeros((b, mujoco.mj_stateSize(self.model, _STATE)))
        self._qpos = self._state[:, 1:1 + nq].reshape(b, n, d)
        self._qvel = self._state[:, 1 + nq:1 + 2 * nq].reshape(b, n, d)
        self._ctrl = np.zeros((b, n, d))
        spec = mujoco.mjtState.mjSTATE_CTRL
        if k:  # obstacle poses travel with each episode's controls
            spec |= mujoco.mjtState.mjSTATE_MOCAP_POS
        self._control_spec = int(spec)
        substeps = config.control_substeps
        self._control = np.zeros((b, substeps, mujoco.mj_stateSize(self.model, spec)))
        self._path = np.zeros((b, substeps, self._state.shape[1]))
        self._models = [self.model] * b
        # Episodes are independent, so `threads` > 1 steps them in parallel (MuJoCo's own
        # pool) with bit-identical results; 1 steps them on the calling thread. One large
        # episode's physics is a single MjData, which MuJoCo steps on one thread (its own
        # thread pool solves constraint islands in parallel, and bought nothing on these
        # scenes), so there the threads serve sensing: contact counting beside the
        # neighbour search, and each KD-tree query split over them (same answers).
        self.threads = int(threads)
        self._rollout = mujoco.rollout.Rollout(nthread=0 if threads == 1 else int(threads))
        self._scratch = [mujoco.MjData(self.model) for _ in range(int(threads))]
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.observation: dict[str, np.ndarray] = {}
        self._goal_trees: list = []   # per-episode PointIndex of the (static) goals, large N
        # Per-episode relay of goal claims (claim_reach = "relay"): what each robot has heard.
        self._relays: list[ClaimRelay] = []

    def seed_episodes(self, seed: int | list[int] | tuple[int, ...], first: int = 0) -> None:
        """Number the episodes reset from now on first, first + 1, ... under `seed` (an
        int >= 0 or a sequence of them): episode k is laid out from the generator seeded
        (*seed, k), so a chunk of an evaluation can start at its own episode."""
        values = list(seed) if isinstance(seed, list | tuple | np.ndarray) else [seed]
        if not values or not all(isinstance(v, int | np.integer) and not isinstance(v, bool)
                                 and v >= 0 for v in values):
            raise ValueError(f"seed must be an integer >= 0 or a sequence of them, got {seed!r}")
        if isinstance(first, bool) or not isinstance(first, int | np.integer) or first < 0:
            raise ValueError(f"first must be an integer >= 0 (an episode index), got {first!r}")
        self._seed = [int(v) for v in values]
        self._episodes_started = int(first)

    # State views ---------------------------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        """(B, N, dim) robot positions in each arena's frame (a copy)."""
        return self._qpos.copy()

    @property
    def velocities(self) -> np.ndarray:
        return self._qvel.copy()

    @property
    def substep_positions(self) -> np.ndarray:
        """(B, control_substeps, N, dim): positions after each physics step of the last
        control step (what its contacts were counted on; a copy)."""
        b, n, d = self._qpos.shape
        return self._path[:, :, 1:1 + n * d].reshape(b, -1, n, d).copy()

    # Episodes ------------------------------------------------------------------------
    def _sample_obstacles(self, goals: np.ndarray, starts: np.ndarray,
                          rng: np.random.Generator) -> np.ndarray:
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
            cand = rng.uniform(-half, half, size=(4 * k, 2))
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
            rng = np.random.default_rng([*self._seed, self._episodes_started])
            self._episodes_started += 1
            goals = self._fixed_goals if self._fixed_goals is not None else sample_formation(
                cfg.goals, n, rng=rng, min_separation=cfg.goal_separation,
                default_scale=cfg.default_scale, dim=self.dim)
            if self._starts_rule is not None:
                starts = validate_positions(self._starts_rule(goals, rng), n,
                                            cfg.start_separation, name="starts", dim=self.dim)
            elif self._fixed_starts is not None:
                starts = self._fixed_starts
            else:
                starts = sample_formation(cfg.starts, n, rng=rng,
                                          min_separation=cfg.start_separation,
                                          default_scale=cfg.default_scale, dim=self.dim)
            if goals.shape[1] != self.dim or starts.shape[1] != self.dim:
                raise ConfigError(f"formations must be {self.dim}-D for dim={self.dim}: goals "
                                  f"{cfg.goals.name!r} and starts {cfg.starts.name!r} gave "
                                  f"{goals.shape[1]}-D and {starts.shape[1]}-D points")
            self.goals[e] = goals
            self.obstacles[e] = (self._fixed_obstacles if self._fixed_obstacles is not None
                                 else self._sample_obstacles(goals, starts, rng))
            self.episode_seed[e] = rng.integers(2 ** 62)
            self._state[e] = 0.0
            self._qpos[e] = starts
            self._ctrl[e] = 0.0
            self._place(e)
            self.steps[e] = 0
            self.episode_collisions[e] = 0
            self.episode_pairs[e] = 0
            self._touched_obstacles[e] = False
            self._touched_codes[e] = set()
            self._touched_dense[e] = False
            self._unstable[e] = False
            if cfg.claim_reach == "relay":
                if len(self._relays) != self.batch_size:
                    self._relays = [ClaimRelay(n) for _ in range(self.batch_size)]
                self._relays[e] = ClaimRelay(n)
        # Only the reset episodes' observations are recomputed.
        if episodes is None or not self.observation:
            rows = np.arange(self.batch_size)
        else:
            rows = np.unique(np.asarray(list(idx), dtype=np.int64))
        pos = self._qpos[rows].copy()
        if cfg.n_robots > DENSE_MAX:
            if len(self._goal_trees) != self.batch_size:
                self._goal_trees = [None] * self.batch_size
            for e in rows:
                self._goal_trees[e] = PointIndex(self.goals[e], self._pool, self.threads)
        trees = [self._goal_trees[e] for e in rows] if self._goal_trees else None
        vel = self._qvel[rows]                  # rows index an array: a copy
        relays = [self._relays[e] for e in rows] if self._relays else None
        nb = neighbourhoods(cfg, pos, self.goals[rows], self.obstacles[rows], trees,
                            self._pool, self.threads, vel, relays, self.steps[rows])
        obs = observe(cfg, pos, vel, self.goals[rows], self.obstacles[rows], nb)
        if len(rows) == self.batch_size:
            self.observation = obs
        else:
            for key, value in obs.items():
                self.observation[key][rows] = value
        return self.observation

    def _place(self, e: int) -> None:
        """Put episode e's obstacle poses into its controls (mocap bodies, z at the disks')."""
        if self.config.n_obstacles:
            mocap = self._control[e, :, self.model.nu:].reshape(
                self.config.control_substeps, self.config.n_obstacles, 3)
            ids = self.scene.obstacle_mocap
            mocap[:, ids, :2] = self.obstacles[e]
            mocap[:, ids, 2] = self.config.robot_radius

    def scene_state(self, episode: int) -> dict[str, Any]:
        """What every adapter exposes beside the local view: absolute positions and
        velocities (N, d), goals (N, d), obstacles (K, d) and the radii, for episode
        `episode` (copies)."""
        cfg = self.config
        return {"positions": self._qpos[episode].copy(), "velocities": self._qvel[episode].copy(),
                "goals": self.goals[episode].copy(), "obstacles": self.obstacles[episode].copy(),
                "robot_radius": cfg.robot_radius, "goal_radius": cfg.goal_radius,
                "obstacle_radius": cfg.obstacle_radius}

    def set_obstacles(self, episode: int, obstacles: np.ndarray) -> None:
        """Place episode `episode`'s obstacles by hand (K, 2), e.g. for hand-made scenes."""
        obstacles = np.asarray(obstacles, dtype=np.float64)
        if obstacles.shape != self.obstacles.shape[1:] or not np.isfinite(obstacles).all():
            raise ValueError(f"obstacles must be a finite array of shape "
                             f"{self.obstacles.shape[1:]}, got {obstacles.shape}")
        self.obstacles[episode] = obstacles
        self._place(episode)
        self.reset_contacts()

    def claim_relay(self, episode: int) -> ClaimRelay | None:
        """Episode `episode`'s relay of goal claims (`claim_reach = "relay"`), else None: what
        a caller that recomputes the claims of the current step passes on to them."""
        return self._relays[episode] if self._relays else None

    def reset_contacts(self) -> None:
        """Recompute observations from the current positions (after moving things by hand).

        Contact state needs no recomputing: each step compares its physics steps with the
        positions it starts from."""
        pos = self._qpos.copy()
        nb = self._neighbourhoods(pos)
        self.observation = observe(self.config, pos, self._qvel.copy(), self.goals,
                                   self.obstacles, nb)

    def load_state(self, episode: int, data: mujoco.MjData) -> mujoco.MjData:
        """Write episode `episode`'s state (qpos, qvel, obstacle poses) into `data`, an MjData
        of this world's model (or a copy of it), for a renderer or a probe; returns `data`."""
        mujoco.mj_setState(self.model, data, self._state[episode], _STATE)
        if self.config.n_obstacles:
            data.mocap_pos[self.scene.obstacle_mocap] = self._control[
                episode, 0, self.model.nu:].reshape(-1, 3)
        return data

    def _check_actions(self, actions: np.ndarray) -> np.ndarray:
        if np.iscomplexobj(actions):
            raise ValueError(f"actions must be real numbers, got complex values "
                             f"({np.asarray(actions).dtype})")
        try:
            a = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"actions must be an array of real numbers: {exc}") from None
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

    def _count_first_touches(self, contacts: ct.StepContacts) -> None:
        """Add to `episode_pairs` the pairs with an onset this step that never touched before."""
        first = contacts.obstacle_pairs & ~self._touched_obstacles
        self._touched_obstacles |= contacts.obstacle_pairs
        self.episode_pairs += first.sum(axis=(1, 2))
        if isinstance(contacts.robot_pairs, np.ndarray):
            first = contacts.robot_pairs & ~self._touched_dense
            self._touched_dense |= contacts.robot_pairs
            self.episode_pairs += first.sum(axis=1)
            return
        for e, codes in enumerate(contacts.robot_pairs):
            if len(codes):
                seen = self._touched_codes[e]
                before = len(seen)
                seen.update(codes.tolist())
                self.episode_pairs[e] += len(seen) - before

    def _neighbourhoods(self, positions: np.ndarray) -> Neighbourhoods:
        return neighbourhoods(self.config, positions, self.goals, self.obstacles,
                              self._goal_trees or None, self._pool, self.threads, self._qvel,
                              self._relays or None, self.steps)

    def simulate(self) -> np.ndarray:
        """The physics of one control step from the current state and controls, without
        committing it: (B, control_substeps, nstate) states after each physics step. `step`
        calls it; benchmarks time it alone.

        MuJoCo drops contacts or constraints silently (with a warning) when its arena is
        full, and zeroes a control it finds bad: robots would pass through each other or
        freeze. Either is refused here rather than measured."""
        self._rollout.rollout(self._models, self._scratch, self._state, self._control,
                              control_spec=self._control_spec, skip_checks=True,
                              nstep=self.config.control_substeps, state=self._path)
        for data in self._scratch:
            for kind in _FATAL_WARNINGS:
                if data.warning[kind].number:
                    raise RuntimeError(
                        f"MuJoCo warning {kind.name} in a control step (a "
                        f"{self.config.n_robots}-robot scene, arena "
                        f"{self.model.narena / 2**20:.0f} MiB): the physics would silently "
                        f"drop contacts or controls, so the episode is not measured; "
                        f"report it with the task and N")
        return self._path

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
        b, n, d = self._qpos.shape
        self._ctrl[:] = a * limit
        nu = self.model.nu
        self._control[:, :, :nu] = self._ctrl.reshape(b, 1, nu)
        start = self._qpos.copy()
        states = self.simulate()
        self._state[:] = states[:, -1]
        self.steps += 1

        path = np.empty((b, cfg.control_substeps + 1, n, d))
        path[:, 0] = start
        path[:, 1:] = states[:, :, 1:1 + n * d].reshape(b, -1, n, d)  # substep_positions
        unstable = ~np.isfinite(states).all(axis=(1, 2))
        unstable |= np.abs(path).max(axis=(1, 2, 3), initial=0.0) > 1e6
        if unstable.any():
            # Park the episode where the step began; it ends flagged and waits for a reset.
            self._qpos[unstable] = start[unstable]
            self._qvel[unstable] = 0.0
            self._ctrl[unstable] = 0.0
            path[unstable] = start[unstable][:, None]
        self._unstable |= unstable
        pos, vel = self._qpos.copy(), self._qvel.copy()

        if self._pool is None:
            contacts = ct.count_step(cfg, path, self.obstacles)
            nb = self._neighbourhoods(pos)
        else:  # two independent reads of the new positions, side by side
            counting = self._pool.submit(ct.count_step, cfg, path, self.obstacles)
            nb = self._neighbourhoods(pos)
            contacts = counting.result()
        self._count_first_touches(contacts)
        collisions = contacts.robot_onsets
        obstacle_collisions = contacts.obstacle_onsets
        per_robot = contacts.per_robot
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
