"""The batched quadrotor world: B episodes of N quadrotors in one MuJoCo model.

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

from gpg_mujoco import reward as rw
from gpg_mujoco.config import ConfigError, FormationSpec
from gpg_mujoco.formations import sample_formation, validate_positions
from gpg_mujoco.observation import (
    DENSE_MAX,
    ObservationLayout,
    PointIndex,
    neighbourhoods,
    observe,
)
from gpg_mujoco.quadrotor.config import QuadrotorConfig
from gpg_mujoco.quadrotor.control import acceleration_to_commands, attitude_torque, quat_to_mat
from gpg_mujoco.quadrotor.model import GRAVITY, compile_scene, get_preset
from gpg_mujoco.world import StepResult

CRASH_KINDS = ("ground", "robot", "column", "tilt")
_FAR = 1e6


class QuadrotorWorld:
    """B quadrotor episodes of one task in one compiled model (reset() resets all of them).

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
            self.preset, n, b, robot_radius=wc.robot_radius, goal_radius=wc.goal_radius,
            physics_timestep=wc.physics_timestep, arena_spacing=config.arena_spacing,
            n_columns=config.n_columns, column_radius=config.column_radius,
            column_height=config.column_height, actuation=config.actuation)
        self.data = mujoco.MjData(self.model)
        self.layout = ObservationLayout.from_config(wc)
        self.rng = np.random.default_rng(wc.seed if seed is None else seed)
        self._fixed_goals = None if goals is None else validate_positions(
            goals, n, wc.goal_separation, name="goals", dim=3)
        self._fixed_starts = None if starts is None else validate_positions(
            starts, n, wc.start_separation, name="starts", dim=2)

        bn = b * n
        body0 = int(self.scene.body_ids[0, 0])
        assert np.array_equal(self.scene.body_ids.ravel(), body0 + np.arange(bn))
        self._qpos = self.data.qpos[:7 * bn].reshape(bn, 7)
        self._qvel = self.data.qvel[:6 * bn].reshape(bn, 6)
        self._xfrc = self.data.xfrc_applied[body0:body0 + bn]
        self._offsets = np.repeat(self.scene.arena_offsets, n, axis=0)     # (BN, 3)
        # geom id -> flat robot index (hull geoms), and the kinds of the other colliders.
        self._geom_robot = np.full(self.model.ngeom, -1, dtype=np.int64)
        for e in range(b):
            for i in range(n):
                gid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"quad_{e}_{i}_hull")
                self._geom_robot[gid] = e * n + i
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
        return (self._qpos[:, :3] - self._offsets).reshape(self.batch_size, self.n, 3)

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
    def _sample_goals(self) -> np.ndarray:
        wc, cfg, n = self.world_config, self.config, self.n
        if self._fixed_goals is not None:
            return self._fixed_goals.copy()
        spec = wc.goals
        kw = dict(rng=self.rng, min_separation=wc.goal_separation,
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

    def _sample_pads(self) -> np.ndarray:
        wc = self.world_config
        if self._fixed_starts is not None:
            return self._fixed_starts.copy()
        spec = wc.starts
        pads = sample_formation(FormationSpec(spec.name, spec.scale, tuple(spec.center[:2]),
                                              dict(spec.params)), self.n, rng=self.rng,
                                min_separation=wc.start_separation,
                                default_scale=wc.default_scale, dim=2)
        jitter = self.config.pad_jitter
        if jitter > 0:
            pads = pads + self.rng.uniform(-jitter, jitter, size=pads.shape)
            pads = validate_positions(pads, self.n, wc.start_separation,
                                      name="starts (after pad_jitter)", dim=2)
        return pads

    def _sample_columns(self, goals: np.ndarray, pads: np.ndarray) -> np.ndarray:
        cfg, wc = self.config, self.world_config
        k = cfg.n_columns
        if k == 0:
            return np.zeros((0, 2))
        pts = np.concatenate([goals[:, :2], pads])
        lo, hi = pts.min(0) - 1.0, pts.max(0) + 1.0
        clear = cfg.column_radius + 2 * wc.robot_radius + 0.1
        placed: list[np.ndarray] = []
        for _ in range(200):
            for c in self.rng.uniform(lo, hi, size=(4 * k, 2)):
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
    def seed_episodes(self, seed: int | list[int]) -> None:
        """Restart the world's one random stream (layouts, pad jitter, gusts) from `seed`.

        Unlike the disk world, the quadrotors' episodes share that stream and one compiled
        model, so an episode here depends on its batch."""
        self.rng = np.random.default_rng(seed)

    def reset(self) -> dict[str, np.ndarray]:
        """New layouts for every episode, scripted take-off, then the first observation."""
        cfg, wc = self.config, self.world_config
        b, n = self.batch_size, self.n
        mujoco.mj_resetData(self.model, self.data)
        self._reset_state()
        for e in range(b):
            goals = self._sample_goals()
            pads = self._sample_pads()
            self.goals[e], self.pads[e] = goals, pads
            self.columns[e] = self._sample_columns(goals, pads)
            off = self.scene.arena_offsets[e]
            self.data.mocap_pos[self.scene.goal_mocap[e]] = goals + off
            if cfg.n_columns:
                self.data.mocap_pos[self.scene.column_mocap[e], :2] = self.columns[e] + off[:2]
                self.data.mocap_pos[self.scene.column_mocap[e], 2] = 0.0
        pads = self.pads.reshape(-1, 2)
        self._qpos[:, :2] = pads + self._offsets[:, :2]
        self._qpos[:, 2] = wc.robot_radius
        self._qpos[:, 3:] = [1.0, 0.0, 0.0, 0.0]
        self._qvel[:] = 0.0
        self.steps[:] = 0
        self._unstable[:] = False
        if n > DENSE_MAX:
            self._goal_trees = [PointIndex(self.goals[e]) for e in range(b)]
        else:
            self._goal_trees = None
        mujoco.mj_forward(self.model, self.data)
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
            self._physics(wc.control_substeps)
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
            ctrl = self.data.ctrl
            ctrl[self.scene.thrust_ctrl.ravel()] = np.where(self.crashed, 0.0, cmd.thrust)
            ctrl[self.scene.quat_ctrl.reshape(-1, 4)] = cmd.quat

    def _update_gusts(self) -> None:
        cfg = self.config
        if cfg.gust_std <= 0:
            return
        dt = self.world_config.control_timestep
        phi = np.exp(-dt / cfg.gust_tau)
        sigma = cfg.gust_std * self.preset.mass * GRAVITY
        self._gust = phi * self._gust + sigma * np.sqrt(1 - phi * phi) * self.rng.standard_normal(
            self._gust.shape)

    def _physics(self, nstep: int) -> None:
        """Advance nstep physics steps with the current commands, detecting crashes."""
        m, d = self.model, self.data
        cfg = self.config
        mass = self.preset.mass
        self._update_gusts()
        extra = self._gust.copy()
        if cfg.actuation == "orientation":
            if cfg.air_drag > 0:
                extra -= cfg.air_drag * self._qvel[:, :3]
            extra[self.crashed] = 0.0
            self._xfrc[:, :3] = extra
            self._xfrc[:, 3:] = 0.0
            mujoco.mj_step(m, d, nstep=nstep)
            self._check_crashes()
            self._pin_frozen()
            return
        xfrc, qpos, qvel = self._xfrc, self._qpos, self._qvel
        alpha, active = self._motor_alpha, ~self.crashed
        any_crashed = bool(self.crashed.any())
        for _ in range(nstep):
            rot = quat_to_mat(qpos[:, 3:7])
            tau = attitude_torque(rot, self._rot_des, qvel[:, 3:], self._inertia, self._k_r,
                                  self._k_w, self.preset.max_torque)
            self._thrust += alpha * (self._thrust_cmd - self._thrust)
            force = rot[:, :, 2] * self._thrust[:, None] + extra
            if cfg.air_drag > 0:
                force -= cfg.air_drag * qvel[:, :3]
            xfrc[:, :3] = force
            xfrc[:, 3:] = np.einsum("nij,nj->ni", rot, tau)
            if any_crashed:
                xfrc[~active] = 0.0
                xfrc[~active, 2] = mass * GRAVITY
            mujoco.mj_step(m, d)
            if d.ncon or self.armed.any():
                self._check_crashes(rot)
                if self._new_crash.any():
                    active = ~self.crashed
                    any_crashed = True
            if any_crashed:
                self._pin_frozen()

    def _check_crashes(self, rot: np.ndarray | None = None) -> None:
        d = self.data
        new = np.zeros_like(self.crashed)
        kinds: dict[int, str] = {}
        ncon = d.ncon
        if ncon:
            geom = d.contact.geom[:ncon]
            r = self._geom_robot[geom]                     # (ncon, 2)
            for side in (0, 1):
                idx = r[:, side]
                ok = idx >= 0
                ok[ok] = self.armed[idx[ok]] & ~self.crashed[idx[ok]]
                for c in np.flatnonzero(ok):
                    i = int(idx[c])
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
