"""The batched quadrotor world: B independent episodes of N quadrotors.

Each episode has its own MjData of one compiled arena and its own random stream (layout,
pad jitter, gusts), so an episode is the same whichever batch it runs in: one model shared
by several arenas would couple them through the constraint solver.

Per control step (`world.control_timestep`, default 10 Hz) the policy's normalised action
u (B, N, 3) becomes a desired acceleration a = u max_accel (minus the point-mass world's drag
a_max / v_max * v when `point_mass_drag`), which `control.acceleration_to_commands` turns into
collective thrust + attitude. The inner loop then runs at the physics rate (default 500 Hz):

- actuation "wrench" (default): a vectorised numpy geometric SO(3) loop writes thrust (along the
  robot's *actual* rotor axis, through a first-order motor filter) and torques (norm-capped at
  the preset's torque limit) to `data.xfrc_applied` before every `mj_step(nstep=1)`;
- actuation "orientation": the thrust motor and MuJoCo's native orientation servo run inside
  `mj_step(nstep=substeps)`; no Python per physics step. Its site transmissions make every step
  O(N * nv), i.e. quadratic in N (see benchmarks/bench_quadrotor.py for the measurements).

Episodes start with a scripted take-off: from ground pads (the `starts` formation, in x-y) each
robot climbs to `takeoff_altitude` under a position PD loop through the same converter; control
passes to the policy once every robot hovers within `takeoff_tolerance` (or after
`takeoff_timeout`, reported in `info["takeoff_ok"]`). After take-off a robot *crashes* when it
touches anything (ground, a column, another robot; MuJoCo contacts checked every physics step in
"wrench" mode, at the end of each control step in "orientation" mode) or tilts beyond
`crash_tilt_deg`. A crashed robot is frozen where it crashed (pose pinned, no forces), still
visible to the others, and no longer covers goals.

Observations are `observation.observe` of the 3-D world config on positions and velocities
delayed by `latency` control steps (a ring buffer), so features equal the 3-D point-mass
world's. Reward: eq. (2) in 3-D (goals within goal_radius of a non-crashed robot).
"""

from __future__ import annotations

import mujoco
import numpy as np

from gpg_mujoco.quadrotor.config import QuadrotorConfig
from gpg_mujoco.quadrotor.control import acceleration_to_commands, attitude_torque, quat_to_mat
from gpg_mujoco.quadrotor.model import GRAVITY, compile_scene, get_preset
from gpg_mujoco.sim import reward as rw
from gpg_mujoco.sim.config import ConfigError, FormationSpec
from gpg_mujoco.sim.formations import sample_formation, validate_positions
from gpg_mujoco.sim.observation import (
    DENSE_MAX,
    ObservationLayout,
    PointIndex,
    neighbourhoods,
    observe,
)
from gpg_mujoco.sim.world import StepResult

CRASH_KINDS = ("ground", "robot", "column", "tilt")
_FAR = 1e6


class QuadrotorWorld:
    """B quadrotor episodes of one task (reset() resets all of them); episode k after
    `seed_episodes(seed)` is laid out from the generator seeded (*seed, k).

    `goals` (N, 3) / `starts` (N, 2: ground pads), when given, replace the formations.
    """

    def __init__(self, config: QuadrotorConfig, batch_size: int = 1, seed: int | None = None,
                 goals: np.ndarray | None = None, starts: np.ndarray | None = None) -> None:
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
        self.config = config
        self.world_config = wc = config.world
        self.preset = get_preset(config.preset)
        self.batch_size = b = batch_size
        self.n = n = wc.n_robots
        self.dim = 3
        self.model, self.scene = compile_scene(
            self.preset, n, 1, robot_radius=wc.robot_radius, goal_radius=wc.goal_radius,
            physics_timestep=wc.physics_timestep, arena_spacing=config.arena_spacing,
            n_columns=config.n_columns, column_radius=config.column_radius,
            column_height=config.column_height, actuation=config.actuation)
        self._datas = [mujoco.MjData(self.model) for _ in range(b)]
        self.data = self._datas[0]            # episode 0's physics: what the renderer draws
        self.layout = ObservationLayout.from_config(wc)
        self.seed_episodes(wc.seed if seed is None else seed)
        self._rngs = [np.random.default_rng(0) for _ in range(b)]  # set per episode by reset
        self._fixed_goals = None if goals is None else validate_positions(
            goals, n, wc.goal_separation, name="goals", dim=3)
        self._fixed_starts = None if starts is None else validate_positions(
            starts, n, wc.start_separation, name="starts", dim=2)

        bn = b * n
        body0 = int(self.scene.body_ids[0, 0])
        assert np.array_equal(self.scene.body_ids.ravel(), body0 + np.arange(n))
        # The world's (BN, .) state arrays, copied to and from each episode's MjData around
        # its steps (_push / _pull): the inner loop stays vectorised over the whole batch.
        self._qpos = np.zeros((bn, 7))
        self._qvel = np.zeros((bn, 6))
        self._xfrc = np.zeros((bn, 6))
        self._d_qpos = [d.qpos[:7 * n].reshape(n, 7) for d in self._datas]
        self._d_qvel = [d.qvel[:6 * n].reshape(n, 6) for d in self._datas]
        self._d_xfrc = [d.xfrc_applied[body0:body0 + n] for d in self._datas]
        self._offset = self.scene.arena_offsets[0]
        # geom id -> robot index in its episode (hull geoms), and the kinds of the others.
        self._geom_robot = np.full(self.model.ngeom, -1, dtype=np.int64)
        for i in range(n):
            gid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"quad_0_{i}_hull")
            self._geom_robot[gid] = i
        self._floor_geom = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")

        p = self.preset
        self._inertia = np.asarray(p.inertia)
        self._k_r = p.k_attitude
        self._k_w = 2.0 * np.sqrt(p.k_attitude)          # damping ratio 1
        dt = wc.physics_timestep
        self._motor_alpha = 1.0 if p.motor_tau <= 0 else 1.0 - np.exp(-dt / p.motor_tau)
        self._cos_crash = np.cos(config.crash_tilt)

        self.goals = np.zeros((b, n, 3))
        self.pads = np.zeros((b, n, 2))
        self.columns = np.zeros((b, config.n_columns, 2))
        self._no_obstacles = np.zeros((b, 0, 3))
        self.steps = np.zeros(b, dtype=np.int64)
        self.time = 0.0
        self.takeoff_time = np.zeros(b)
        self.takeoff_ok = np.zeros(b, dtype=bool)
        self._unstable = np.zeros(b, dtype=bool)
        self.observation: dict[str, np.ndarray] = {}
        self._goal_trees: list | None = None
        self._reset_state()

    # State ---------------------------------------------------------------------------
    def _reset_state(self) -> None:
        b, n = self.batch_size, self.n
        bn = b * n
        self.crashed = np.zeros(bn, dtype=bool)
        self.crash_kind = np.full(bn, "", dtype=object)
        self.crash_step = np.full(bn, -1, dtype=np.int64)
        self._new_crash = np.zeros(bn, dtype=bool)
        self.armed = np.zeros(bn, dtype=bool)
        self._frozen_qpos = np.zeros((bn, 7))
        self._thrust = np.zeros(bn)                   # filtered (actual) thrust, N
        self._thrust_cmd = np.zeros(bn)
        self._rot_des = np.broadcast_to(np.eye(3), (bn, 3, 3)).copy()
        self._quat_des = np.tile([1.0, 0.0, 0.0, 0.0], (bn, 1))
        self._gust = np.zeros((bn, 3))
        self._history: list[tuple[np.ndarray, np.ndarray]] = []
        self.last_accel_command = np.zeros((b, n, 3))

    @property
    def positions(self) -> np.ndarray:
        """(B, N, 3) robot positions in each arena's frame (a copy)."""
        return (self._qpos[:, :3] - self._offset).reshape(self.batch_size, self.n, 3)

    @property
    def velocities(self) -> np.ndarray:
        """(B, N, 3) world-frame linear velocities (a copy)."""
        return self._qvel[:, :3].reshape(self.batch_size, self.n, 3).copy()

    @property
    def observed_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(positions, velocities) as the robots observe them: `latency` control steps old."""
        pos, vel = self._history[0]
        return pos.copy(), vel.copy()

    @property
    def quaternions(self) -> np.ndarray:
        return self._qpos[:, 3:7].reshape(self.batch_size, self.n, 4).copy()

    @property
    def crashed_mask(self) -> np.ndarray:
        return self.crashed.reshape(self.batch_size, self.n).copy()

    @property
    def control_timestep(self) -> float:
        return self.world_config.control_timestep

    # Layouts -------------------------------------------------------------------------
    def _sample_goals(self, rng: np.random.Generator) -> np.ndarray:
        wc, cfg, n = self.world_config, self.config, self.n
        if self._fixed_goals is not None:
            return self._fixed_goals.copy()
        spec = wc.goals
        kw = dict(rng=rng, min_separation=wc.goal_separation,
                  default_scale=wc.default_scale)
        if spec.name in ("cube",) or (spec.name == "random" and cfg.goal_plane == "horizontal"):
            goals = sample_formation(spec, n, dim=3, **kw)
        else:
            center = tuple(spec.center) + (0.0,) * (3 - len(spec.center))
            flat = sample_formation(FormationSpec(spec.name, spec.scale, (0.0, 0.0),
                                                  dict(spec.params)), n, dim=2, **kw)
            if cfg.goal_plane == "vertical":     # x-y drawing -> x-z plane at y = center y
                goals = np.stack([flat[:, 0] + center[0], np.full(n, center[1]),
                                  flat[:, 1] + center[2]], axis=1)
            else:
                goals = np.concatenate([flat + center[:2], np.full((n, 1), center[2])], 1)
        low = goals[:, 2].min()
        if low < cfg.min_goal_altitude:
            goals[:, 2] += cfg.min_goal_altitude - low
        return goals

    def _sample_pads(self, rng: np.random.Generator) -> np.ndarray:
        wc = self.world_config
        if self._fixed_starts is not None:
            return self._fixed_starts.copy()
        spec = wc.starts
        pads = sample_formation(FormationSpec(spec.name, spec.scale, tuple(spec.center[:2]),
                                              dict(spec.params)), self.n, rng=rng,
                                min_separation=wc.start_separation,
                                default_scale=wc.default_scale, dim=2)
        jitter = self.config.pad_jitter
        if jitter > 0:
            pads = pads + rng.uniform(-jitter, jitter, size=pads.shape)
            pads = validate_positions(pads, self.n, wc.start_separation,
                                      name="starts (after pad_jitter)", dim=2)
        return pads

    def _sample_columns(self, goals: np.ndarray, pads: np.ndarray,
                        rng: np.random.Generator) -> np.ndarray:
        cfg, wc = self.config, self.world_config
        k = cfg.n_columns
        if k == 0:
            return np.zeros((0, 2))
        pts = np.concatenate([goals[:, :2], pads])
        lo, hi = pts.min(0) - 1.0, pts.max(0) + 1.0
        clear = cfg.column_radius + 2 * wc.robot_radius + 0.1
        placed: list[np.ndarray] = []
        for _ in range(200):
            for c in rng.uniform(lo, hi, size=(4 * k, 2)):
                if np.min(np.linalg.norm(pts - c, axis=1)) < clear:
                    continue
                if placed and np.min(np.linalg.norm(np.array(placed) - c, axis=1)) < (
                        2 * cfg.column_radius + 4 * wc.robot_radius):
                    continue
                placed.append(c)
                if len(placed) == k:
                    return np.array(placed)
        raise ConfigError(f"could not place n_columns={k} columns of column_radius="
                          f"{cfg.column_radius} clear of goals and pads; lower n_columns")

    # Episodes ------------------------------------------------------------------------
    def seed_episodes(self, seed: int | list[int] | tuple[int, ...]) -> None:
        """Number the episodes reset from now on 0, 1, ... under `seed` (an int >= 0 or a
        sequence of them): episode k's layout and gusts come from the generator (*seed, k)."""
        values = list(seed) if isinstance(seed, list | tuple | np.ndarray) else [seed]
        if not values or not all(isinstance(v, int | np.integer) and not isinstance(v, bool)
                                 and v >= 0 for v in values):
            raise ValueError(f"seed must be an integer >= 0 or a sequence of them, got {seed!r}")
        self._seed = [int(v) for v in values]
        self._episodes_started = 0

    def _push(self, episodes: np.ndarray | range) -> None:
        """World state arrays -> the episodes' MjData."""
        n = self.n
        for e in episodes:
            self._d_qpos[e][:] = self._qpos[e * n:(e + 1) * n]
            self._d_qvel[e][:] = self._qvel[e * n:(e + 1) * n]

    def _pull(self, episodes: np.ndarray | range) -> None:
        """The episodes' MjData -> world state arrays."""
        n = self.n
        for e in episodes:
            self._qpos[e * n:(e + 1) * n] = self._d_qpos[e]
            self._qvel[e * n:(e + 1) * n] = self._d_qvel[e]

    def reset(self) -> dict[str, np.ndarray]:
        """New layouts for every episode, scripted take-off, then the first observation."""
        cfg, wc = self.config, self.world_config
        b, n = self.batch_size, self.n
        self._reset_state()
        off = self._offset
        for e, d in enumerate(self._datas):
            mujoco.mj_resetData(self.model, d)
            rng = self._rngs[e] = np.random.default_rng([*self._seed, self._episodes_started])
            self._episodes_started += 1
            goals = self._sample_goals(rng)
            pads = self._sample_pads(rng)
            self.goals[e], self.pads[e] = goals, pads
            self.columns[e] = self._sample_columns(goals, pads, rng)
            d.mocap_pos[self.scene.goal_mocap[0]] = goals + off
            if cfg.n_columns:
                d.mocap_pos[self.scene.column_mocap[0], :2] = self.columns[e] + off[:2]
                d.mocap_pos[self.scene.column_mocap[0], 2] = 0.0
        pads = self.pads.reshape(-1, 2)
        self._qpos[:, :2] = pads + off[:2]
        self._qpos[:, 2] = wc.robot_radius
        self._qpos[:, 3:] = [1.0, 0.0, 0.0, 0.0]
        self._qvel[:] = 0.0
        self.steps[:] = 0
        self._unstable[:] = False
        if n > DENSE_MAX:
            self._goal_trees = [PointIndex(self.goals[e]) for e in range(b)]
        else:
            self._goal_trees = None
        self._push(range(b))
        for d in self._datas:
            mujoco.mj_forward(self.model, d)
        self._takeoff()
        self._history = [(self.positions, self.velocities)]
        self.observation = self._observe()
        return self.observation

    def _takeoff(self) -> None:
        """Climb from the pads to takeoff_altitude under a position PD loop (not the policy)."""
        cfg, wc = self.config, self.world_config
        b, n = self.batch_size, self.n
        target = np.concatenate([self.pads, np.full((b, n, 1), cfg.takeoff_altitude)], axis=2)
        arm_height = wc.robot_radius + 0.5 * (cfg.takeoff_altitude - wc.robot_radius)
        done = np.zeros(b, dtype=bool)
        t, dt = 0.0, wc.control_timestep
        kp, kd = 4.0, 4.0
        a_lim = max(wc.max_accel, 2.0)
        while t < cfg.takeoff_timeout - 1e-9:
            err = target - self.positions
            vel = self.velocities
            v_des = kp / kd * err
            sp = np.linalg.norm(v_des, axis=2, keepdims=True)
            v_des *= np.minimum(1.0, cfg.takeoff_speed / np.maximum(sp, 1e-9))
            acc = kd * (v_des - vel)
            na = np.linalg.norm(acc, axis=2, keepdims=True)
            acc *= np.minimum(1.0, a_lim / np.maximum(na, 1e-9))
            self._apply_accel(acc)
            self._physics(wc.control_substeps, active=~done)   # a hovering episode waits
            t += dt
            self.armed |= self._qpos[:, 2] >= arm_height
            close = (np.linalg.norm(target - self.positions, axis=2) < cfg.takeoff_tolerance)
            slow = np.linalg.norm(self.velocities, axis=2) < cfg.takeoff_tolerance
            ok = (close & slow) | self.crashed.reshape(b, n)
            newly = ok.all(axis=1) & ~done
            self.takeoff_time[newly] = t
            self.takeoff_ok[newly] = True
            done |= newly
            if done.all():
                break
        self.takeoff_time[~done] = t
        self.armed[:] = True               # from hand-over on, any contact is a crash
        self.time = 0.0

    # Control -------------------------------------------------------------------------
    def _apply_accel(self, accel: np.ndarray) -> None:
        p = self.preset
        cmd = acceleration_to_commands(accel.reshape(-1, 3), p.mass, p.max_thrust,
                                       self.config.max_tilt)
        self.last_accel_command = accel.reshape(self.batch_size, self.n, 3).copy()
        self._thrust_cmd = cmd.thrust
        self._quat_des = cmd.quat
        self._rot_des = quat_to_mat(cmd.quat)
        if self.config.actuation == "orientation":
            n = self.n
            thrust = np.where(self.crashed, 0.0, cmd.thrust)
            t_idx, q_idx = self.scene.thrust_ctrl[0], self.scene.quat_ctrl[0]
            for e, d in enumerate(self._datas):
                d.ctrl[t_idx] = thrust[e * n:(e + 1) * n]
                d.ctrl[q_idx] = cmd.quat[e * n:(e + 1) * n]

    def _update_gusts(self, episodes: np.ndarray) -> None:
        """Advance the gust force of the given episodes, each from its own stream."""
        cfg = self.config
        if cfg.gust_std <= 0:
            return
        dt = self.world_config.control_timestep
        phi = np.exp(-dt / cfg.gust_tau)
        sigma = cfg.gust_std * self.preset.mass * GRAVITY
        n = self.n
        for e in episodes:
            rows = slice(e * n, (e + 1) * n)
            self._gust[rows] = phi * self._gust[rows] + sigma * np.sqrt(1 - phi * phi) * (
                self._rngs[e].standard_normal((n, 3)))

    def _step_data(self, episodes: np.ndarray, nstep: int) -> None:
        """Write the episodes' applied forces, advance their MjData nstep steps, read back."""
        n, m = self.n, self.model
        for e in episodes:
            self._d_xfrc[e][:] = self._xfrc[e * n:(e + 1) * n]
            mujoco.mj_step(m, self._datas[e], nstep=nstep)
        self._pull(episodes)

    def _physics(self, nstep: int, active: np.ndarray | None = None) -> None:
        """Advance the `active` episodes (all by default) nstep physics steps with the
        current commands, detecting crashes; the others do not move."""
        cfg = self.config
        mass = self.preset.mass
        episodes = np.flatnonzero(np.ones(self.batch_size, bool) if active is None else active)
        if not len(episodes):
            return
        self._update_gusts(episodes)
        extra = self._gust.copy()
        if cfg.actuation == "orientation":
            if cfg.air_drag > 0:
                extra -= cfg.air_drag * self._qvel[:, :3]
            extra[self.crashed] = 0.0
            self._xfrc[:, :3] = extra
            self._xfrc[:, 3:] = 0.0
            self._step_data(episodes, nstep)
            self._check_crashes(episodes)
            self._pin_frozen()
            return
        xfrc, qpos, qvel = self._xfrc, self._qpos, self._qvel
        moving = np.repeat(np.isin(np.arange(self.batch_size), episodes), self.n)
        alpha, active_rows = self._motor_alpha, ~self.crashed
        any_crashed = bool(self.crashed.any())
        for _ in range(nstep):
            rot = quat_to_mat(qpos[:, 3:7])
            tau = attitude_torque(rot, self._rot_des, qvel[:, 3:], self._inertia, self._k_r,
                                  self._k_w, self.preset.max_torque)
            self._thrust += np.where(moving, alpha * (self._thrust_cmd - self._thrust), 0.0)
            force = rot[:, :, 2] * self._thrust[:, None] + extra
            if cfg.air_drag > 0:
                force -= cfg.air_drag * qvel[:, :3]
            xfrc[:, :3] = force
            xfrc[:, 3:] = np.einsum("nij,nj->ni", rot, tau)
            if any_crashed:
                xfrc[~active_rows] = 0.0
                xfrc[~active_rows, 2] = mass * GRAVITY
            self._step_data(episodes, 1)
            if self.armed.any() or any(self._datas[e].ncon for e in episodes):
                self._check_crashes(episodes, rot)
                if self._new_crash.any():
                    active_rows = ~self.crashed
                    any_crashed = True
            if any_crashed:
                self._pin_frozen()

    def _check_crashes(self, episodes: np.ndarray, rot: np.ndarray | None = None) -> None:
        n = self.n
        new = np.zeros_like(self.crashed)
        kinds: dict[int, str] = {}
        for e in episodes:
            d = self._datas[e]
            ncon = d.ncon
            if not ncon:
                continue
            geom = d.contact.geom[:ncon]
            r = self._geom_robot[geom]                     # (ncon, 2), robot in episode e
            for side in (0, 1):
                idx = r[:, side]
                ok = idx >= 0
                ok[ok] = self.armed[e * n + idx[ok]] & ~self.crashed[e * n + idx[ok]]
                for c in np.flatnonzero(ok):
                    i = e * n + int(idx[c])
                    if r[c, 1 - side] >= 0:
                        kind = "robot"
                    elif geom[c, 1 - side] == self._floor_geom:
                        kind = "ground"
                    else:
                        kind = "column"
                    new[i] = True
                    kinds.setdefault(i, kind)
        # Tilt: angle between the rotor axis and world z.
        b3z = (quat_to_mat(self._qpos[:, 3:7])[:, 2, 2] if rot is None else rot[:, 2, 2])
        tilted = (b3z < self._cos_crash) & self.armed & ~self.crashed
        for i in np.flatnonzero(tilted):
            new[i] = True
            kinds.setdefault(int(i), "tilt")
        self._new_crash |= new
        if new.any():
            idx = np.flatnonzero(new)
            self.crashed[idx] = True
            self._frozen_qpos[idx] = self._qpos[idx]
            self._frozen_qpos[idx, 3:] /= np.linalg.norm(self._frozen_qpos[idx, 3:], axis=1,
                                                         keepdims=True)
            self._thrust[idx] = 0.0
            step = np.repeat(self.steps, self.n)
            self.crash_step[idx] = step[idx]
            for i in idx:
                self.crash_kind[i] = kinds[int(i)]

    def _pin_frozen(self) -> None:
        if not self.crashed.any():
            return
        idx = np.flatnonzero(self.crashed)
        self._qpos[idx] = self._frozen_qpos[idx]
        self._qvel[idx] = 0.0
        self._push(np.unique(idx // self.n))

    # Policy interface ------------------------------------------------------------------
    def _check_actions(self, actions: np.ndarray) -> np.ndarray:
        a = np.asarray(actions, dtype=np.float64)
        shape = (self.batch_size, self.n, 3)
        if a.shape == shape[1:] and self.batch_size == 1:
            a = a[None]
        if a.shape != shape:
            raise ValueError(f"actions must have shape {shape} (batch, n_robots, 3), "
                             f"got {np.shape(actions)}")
        if not np.isfinite(a).all():
            raise ValueError("actions must be finite")
        norm = np.linalg.norm(a, axis=2, keepdims=True)
        return a / np.maximum(norm, 1.0)

    def acceleration_command(self, actions: np.ndarray) -> np.ndarray:
        """Desired acceleration (B, N, 3) of normalised actions, as the point-mass world has
        it: u max_accel, minus the drag (a_max / v_max) v when point_mass_drag is on."""
        wc = self.world_config
        acc = self._check_actions(actions) * wc.max_accel
        if self.config.point_mass_drag:
            acc = acc - (wc.drag / wc.robot_mass) * self.velocities
        return acc

    def step(self, actions: np.ndarray) -> StepResult:
        """One control step of every episode with normalised actions (B, N, 3)."""
        wc = self.world_config
        self._new_crash[:] = False
        self._apply_accel(self.acceleration_command(actions))
        self._physics(wc.control_substeps)
        self.steps += 1
        self.time += wc.control_timestep
        unstable = ~np.isfinite(self._qpos).all(axis=1).reshape(self.batch_size, self.n).all(1)
        if unstable.any():      # pragma: no cover - guarded by the implicit integrator
            self._unstable |= unstable
        pos, vel = self.positions, self.velocities
        self._history.append((pos, vel))
        if len(self._history) > self.config.latency + 1:
            self._history.pop(0)
        self.observation = self._observe()

        crashed = self.crashed.reshape(self.batch_size, self.n)
        masked = np.where(crashed[..., None], _FAR, pos)
        nearest = rw.nearest_robot_distance(self.goals, masked)
        n_covered = (nearest <= wc.goal_radius).sum(axis=1)
        all_covered = n_covered == self.n
        new = self._new_crash.reshape(self.batch_size, self.n).sum(axis=1)
        n_crashed = crashed.sum(axis=1)
        if wc.reward == "shaped":
            reward = -np.minimum(nearest, 10.0).mean(axis=1) - wc.collision_penalty * new
        else:
            reward = n_covered.astype(np.float64)
        kinds = self.crash_kind.reshape(self.batch_size, self.n)
        info = {
            "coverage_reward": n_covered.astype(np.float64),
            "coverage": n_covered / self.n,
            "all_covered": all_covered,
            "crashes": new,
            "n_crashed": n_crashed,
            "success": all_covered & (n_crashed == 0),
            "physics_unstable": self._unstable.copy(),
            "step": self.steps.copy(),
            "takeoff_time": self.takeoff_time.copy(),
            "takeoff_ok": self.takeoff_ok.copy(),
        }
        for k in CRASH_KINDS:
            info[f"crashes_{k}"] = (kinds == k).sum(axis=1)
        done = (self.steps >= wc.episode_steps) | self._unstable | (n_crashed == self.n)
        return StepResult(self.observation, reward, done, info)

    def _observe(self) -> dict[str, np.ndarray]:
        """Observation of the state `latency` control steps ago (the oldest buffered one)."""
        pos, vel = self._history[0]
        wc = self.world_config
        nb = neighbourhoods(wc, pos, self.goals, self._no_obstacles, self._goal_trees)
        return observe(wc, pos, vel, self.goals, self._no_obstacles, nb)
