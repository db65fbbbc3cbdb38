"""The batched quadrotor world: B independent episodes of N quadrotors.

Each episode has its own MjData of one compiled arena and its own random stream (layout,
pad jitter, gusts), so an episode is the same whichever batch it runs in: one model shared
by several arenas would couple them through the constraint solver.

Per control step (`world.control_timestep`, default 10 Hz) the policy's normalised action
u (B, N, 3) becomes a desired acceleration a = u max_accel (minus the point-mass world's drag
a_max / v_max * v when `point_mass_drag`). The inner loop then runs at the physics rate
(default 500 Hz), vectorised over every vehicle of the batch:

1. velocity feedback (`velocity_feedback`): a_des = a + k_v (v_ref - v) with the point-mass
   ramp v_ref = v_0 + a t from the step's start, so a lagging vehicle asks for more and the
   velocity change over the step (what the point-mass policy plans with) is met;
2. `control.acceleration_to_commands`: collective thrust + desired attitude (tilt, thrust
   limits);
3. attitude loop (`control.sqrt_attitude_torque`) -> body torque (the preset's gains);
4. `control.mix` -> four rotor thrusts with roll/pitch > yaw > collective priority;
5. rotors: first-order lag per rotor (`rotor_tau`); each rotor pushes along the body z axis at
   its hub and twists by km / kf times its thrust;
6. aerodynamics: the preset's drag model (`aero_drag`), ground effect and downwash
   (gym-pybullet-drones' models), gusts, extra linear drag.

actuation "wrench" (default) does 5-6 in numpy and writes the total to `data.xfrc_applied`;
"rotors" writes the rotor commands to MuJoCo actuators that carry the lag and the forces;
"orientation" is the lumped model (thrust motor + native attitude servo inside
`mj_step(nstep=substeps)`, no rotors, no inner loop in Python, no aerodynamics but gusts and
`air_drag`; its site transmissions make a step O(N * nv), see benchmarks/bench_quadrotor.py).

Episodes start with a scripted take-off: from ground pads (the `starts` formation, in x-y) each
robot climbs to `takeoff_altitude` under a position PD loop through the same converter; control
passes to the policy once every robot hovers within `takeoff_tolerance` (or after
`takeoff_timeout`, reported in `info["takeoff_ok"]`). After take-off a robot *crashes* when it
touches anything (ground, a column, another robot; MuJoCo contacts checked every physics step,
at the end of each control step in "orientation" mode) or tilts beyond `crash_tilt_deg`. A
crashed robot's rotors stop: it falls under gravity and lies on the floor, still an obstacle
the others can hit, and no longer covers goals.

Observations are `observation.observe` of the 3-D world config on positions and velocities
delayed by `latency` control steps (a ring buffer), so features equal the 3-D point-mass
world's. Reward: eq. (2) in 3-D (goals within goal_radius of a non-crashed robot).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from gpg_mujoco.quadrotor.config import QuadrotorConfig
from gpg_mujoco.quadrotor.control import (
    acceleration_to_commands,
    mix,
    quat_to_mat,
    response_model,
    rotor_wrench,
    sqrt_attitude_torque,
    terminal_input,
    terminal_tables,
)
from gpg_mujoco.quadrotor.model import (
    GRAVITY,
    REFERENCE_AIR_DENSITY,
    compile_scene,
    get_preset,
)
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
        self.preset = dataclasses.replace(get_preset(config.preset).at_density(
            config.air_density), rotor_tau=config.rotor_tau)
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
        dt = wc.physics_timestep
        self._rotor_alpha = 1.0 if p.rotor_tau <= 0 else 1.0 - np.exp(-dt / p.rotor_tau)
        self._cos_crash = np.cos(config.crash_tilt)
        self._hubs = np.concatenate([p.rotor_positions, np.full((4, 1), p.rotor_z)], axis=1)
        # gym-pybullet-drones' lower clip of the rotor height in its ground-effect model
        self._gnd_clip = 0.25 * p.prop_radius * np.sqrt(15 * p.gnd_eff_coeff / 4)
        self._density_ratio = config.air_density / REFERENCE_AIR_DENSITY
        self._hover_margin = min(p.hover_thrust / 4, p.rotor_max_thrust - p.hover_thrust / 4)
        self._accel_per_margin = np.array(              # rad/s^2 per newton of rotor margin
            [4 * p.arm_length / np.sqrt(2.0), 4 * p.arm_length / np.sqrt(2.0),
             4 * p.torque_ratio]) / self._inertia
        if config.terminal_velocity:
            steps, tail = wc.control_substeps, int(round(config.terminal_return / dt))
            self._tilt_tables = terminal_tables(*response_model(*p.tilt_response), dt, steps,
                                                tail)
            self._z_tables = terminal_tables(*response_model(
                np.inf, 1.0 / max(p.thrust_response, 1e-6)), dt, steps, tail)
        if config.actuation == "rotors":       # every actuator is a rotor, in body order
            self._d_ctrl = [d.ctrl.reshape(n, 4) for d in self._datas]
            self._d_act = [d.act.reshape(n, 4) if p.rotor_tau > 0 else d.ctrl.reshape(n, 4)
                           for d in self._datas]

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
        self.rotor_thrust = np.zeros((bn, 4))        # actual (lagged) rotor thrusts, N
        self._rotor_cmd = np.zeros((bn, 4))
        self._accel_cmd = np.zeros((bn, 3))          # held for the control step
        self._accel_ff = np.zeros((bn, 3))           # the command with its lead
        self._accel_start = np.zeros((bn, 3))        # the vehicle's acceleration at the step
        self._since = np.zeros(bn)                   # s since the command
        self._v_ref = np.zeros((bn, 3))              # the velocity the lead should give
        self._v_end = np.zeros((bn, 3))              # the point-mass velocity at the step's end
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
        """Hold a desired acceleration (B, N, 3) for the coming control step."""
        self.last_accel_command = accel.reshape(self.batch_size, self.n, 3).copy()
        self._accel_cmd = accel.reshape(-1, 3).copy()
        # Where the vehicle was heading: the previous led command (a state-free recursion,
        # stable for a lead < period / 2; the measured acceleration would count the
        # attitude's momentum twice).
        self._accel_start = self._accel_ff.copy()
        self._accel_ff = self._accel_cmd
        lag, period = self.config.acceleration_lead, self.world_config.control_timestep
        if lag > 0:
            # horizontal only: it needs the tilt to change; the collective is fast
            self._accel_ff = self._accel_cmd.copy()
            self._accel_ff[:, :2] += lag / (period - lag) * (
                self._accel_cmd[:, :2] - self._accel_start[:, :2])
        self._since[:] = 0.0
        self._v_ref = self._qvel[:, :3].copy()
        self._v_end = self._v_ref + self._accel_cmd * self.world_config.control_timestep
        if self.config.actuation == "orientation":
            p = self.preset
            cmd = acceleration_to_commands(self._accel_cmd, p.mass, p.max_thrust,
                                           self.config.max_tilt)
            n = self.n
            thrust = np.where(self.crashed, 0.0, cmd.thrust)
            # A crashed robot's servo aims at its own attitude: it damps, it does not right it.
            quat = np.where(self.crashed[:, None], self._qpos[:, 3:7], cmd.quat)
            t_idx, q_idx = self.scene.thrust_ctrl[0], self.scene.quat_ctrl[0]
            for e, d in enumerate(self._datas):
                d.ctrl[t_idx] = thrust[e * n:(e + 1) * n]
                d.ctrl[q_idx] = quat[e * n:(e + 1) * n]

    def _rotor_commands(self, rot: np.ndarray, moving: np.ndarray, drag: np.ndarray
                        ) -> np.ndarray:
        """Steps 1-4 of the inner loop: rotor thrust commands (BN, 4) at this physics step.

        The vehicle knows its own drag model and cancels it (feed-forward of `drag`, as
        rotor-drag compensation does), so a policy sees the point-mass world's drag only. With
        `rotor_lag_compensation` the rotors are commanded what their lag turns into the wanted
        thrusts by the end of the physics step, as far as the rotor range allows, so the lag
        is felt as the slew limit (f_max - f) / tau rather than as a delay."""
        p, cfg = self.preset, self.config
        vel, omega = self._qvel[:, :3], self._qvel[:, 3:]
        accel = self._accel_ff - drag / p.mass
        ang_accel = self._ang_accel_now(omega)
        if cfg.terminal_velocity:
            accel = self._terminal_accel(rot, omega, ang_accel, accel, drag)
        elif cfg.velocity_feedback:
            accel = accel + p.k_velocity * (self._v_ref - vel)
        cmd = acceleration_to_commands(accel, p.mass, p.max_thrust, cfg.max_tilt)
        rot_des = quat_to_mat(cmd.quat)
        # The collective that gives the wanted vertical acceleration at the *actual* tilt:
        # while the attitude catches up, altitude is held and the lateral part follows the tilt.
        t_z = cmd.achievable[:, 2] + GRAVITY
        thrust = np.minimum(p.mass * t_z / np.maximum(rot[:, 2, 2], 0.5), p.max_thrust)
        # angular accelerations the rotors give around this collective without moving it, but
        # never less than around hover: attitude comes first (the mixer moves the collective)
        margin = np.maximum(np.minimum(thrust / 4, p.rotor_max_thrust - thrust / 4),
                            self._hover_margin)[:, None]
        tau = sqrt_attitude_torque(rot, rot_des, omega, self._inertia, p.k_angle, p.k_yaw,
                                   p.k_rate, p.authority * margin * self._accel_per_margin,
                                   lookahead=p.lookahead, accel_now=ang_accel)
        f = mix(thrust, tau, p)
        if cfg.rotor_lag_compensation and self._rotor_alpha < 1.0:
            # one speed-up factor per vehicle, the largest (up to the lag's inverse) that keeps
            # every rotor in range: the change keeps its direction, hence the mixer's priorities
            rotor = self.rotor_thrust
            step = f - rotor
            room = np.where(step > 0, p.rotor_max_thrust - rotor, rotor)
            k = np.min(np.where(np.abs(step) > 1e-12, room / np.maximum(np.abs(step), 1e-12),
                                np.inf), axis=1, keepdims=True)
            f = rotor + np.clip(k, 1.0, 1.0 / self._rotor_alpha) * step
        f[self.crashed | ~moving] = 0.0
        return f

    def _terminal_accel(self, rot: np.ndarray, omega: np.ndarray, ang_accel: np.ndarray,
                        ref: np.ndarray, drag: np.ndarray) -> np.ndarray:
        """`terminal_velocity`: the desired thrust acceleration (BN, 3, gravity excluded) whose
        plan ends the control period at the point-mass velocity v_0 + a T.

        The thrust acceleration h = (F / m) b3 - g e3 (F the rotors' present thrust, b3 the
        rotor axis) follows the desired one through the closed attitude loop (x, y: the
        preset's third-order `tilt_response`, state h, h', h'' from the tilt, the body rate
        and the angular acceleration the rotors give now) or the collective (z: a first-order
        lag `thrust_response`). The plan holds an input u until `terminal_return` s before the
        period's end and the command's own h (`ref`) after it, so the attitude is back at the
        command's when the next period starts; u is the least-squares solution for the
        period-end velocity with soft terms on u and the period-end h (`terminal_input`),
        re-planned every physics step from the measured state. Drag is taken as constant
        over the rest of the period."""
        p, dt = self.preset, self.world_config.physics_timestep
        steps = self.world_config.control_substeps
        left = np.clip(steps - np.rint(self._since / dt).astype(np.int64), 1, steps)
        f_m = (self.rotor_thrust.sum(axis=1) / p.mass)[:, None]
        b3 = rot[:, :, 2]
        wx, wy, wz = omega[:, 0:1], omega[:, 1:2], omega[:, 2:3]
        ax, ay = ang_accel[:, 0:1], ang_accel[:, 1:2]
        # d b3 / dt = R (w x e3), d^2 b3 / dt^2 = R (a x e3 + w x (w x e3))
        d1 = rot[:, :2, 0] * wy - rot[:, :2, 1] * wx
        d2 = (rot[:, :2, 0] * (ay + wz * wx) + rot[:, :2, 1] * (wz * wy - ax)
              - rot[:, :2, 2] * (wx * wx + wy * wy))
        state = np.stack([f_m * b3[:, :2], f_m * d1, f_m * d2], axis=-1)     # (BN, 2, 3)
        need = self._v_end - self._qvel[:, :3] - drag / p.mass * (left * dt)[:, None]
        (eff, eff_z), (settle, settle_z) = (np.square(p.terminal_effort),
                                            np.square(p.terminal_settle))
        out = np.empty_like(ref)
        out[:, :2] = terminal_input(self._tilt_tables, left[:, None], state, need[:, :2],
                                    ref[:, :2], eff, settle)
        # the linear model is optimistic about large tilt changes (the attitude loop
        # saturates): a capped deviation keeps the plan from winding up on them
        dev = out[:, :2] - ref[:, :2]
        size = np.sqrt((dev * dev).sum(axis=1, keepdims=True))
        out[:, :2] = ref[:, :2] + dev * np.minimum(1.0, p.terminal_reach
                                                   / np.maximum(size, 1e-12))
        hz = f_m[:, 0] * b3[:, 2] - GRAVITY
        out[:, 2] = terminal_input(self._z_tables, left, hz[:, None], need[:, 2], ref[:, 2],
                                   eff_z, settle_z)
        return out

    def _ang_accel_now(self, omega: np.ndarray) -> np.ndarray:
        """Body angular acceleration (BN, 3) the rotors' present thrusts give."""
        _, torque = rotor_wrench(self.rotor_thrust, self.preset)
        i_w = self._inertia * omega
        return (torque - np.cross(omega, i_w)) / self._inertia

    def _aero_force(self, rot: np.ndarray, rotor: np.ndarray, episodes: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Step 6: the preset's drag (BN, 3), the other aerodynamic and wind forces (BN, 3),
        both world frame, and the per-rotor ground-effect thrust gains (BN, 4) or None."""
        p, cfg = self.preset, self.config
        vel = self._qvel[:, :3]
        drag = np.zeros_like(vel)
        other = self._gust.copy()
        gain = None
        if cfg.aero_drag:
            if p.drag_model == "rpm":
                # gym-pybullet-drones' _drag: -DRAG_COEFF * v * sum of rotor speeds (rad/s),
                # per world axis as its LINK_FRAME round trip leaves it
                omega = (2 * np.pi / 60) * np.sqrt(rotor / p.kf).sum(axis=1, keepdims=True)
                drag = -self._density_ratio * np.asarray(p.drag_coeff) * omega * vel
            else:
                # AirSim's face drag: -rho k v|v| per body axis
                vb = np.einsum("nji,nj->ni", rot, vel)
                fb = -cfg.air_density * np.asarray(p.drag_coeff) * vb * np.abs(vb)
                drag = np.einsum("nij,nj->ni", rot, fb)
        if cfg.ground_effect:
            # gym-pybullet-drones' _groundEffect: f_k KF GND_EFF_COEFF (r / 4 h_k)^2 along the
            # body z at each rotor, h_k its hub height (clipped), only while not upside down
            hub_z = self._qpos[:, 2:3] + np.einsum("nj,kj->nk", rot[:, 2, :], self._hubs)
            h = np.maximum(hub_z, self._gnd_clip)
            gain = p.gnd_eff_coeff * (p.prop_radius / (4 * h)) ** 2
            gain[rot[:, 2, 2] <= 0] = 0.0
        if cfg.downwash:
            other[:, 2] += self._downwash(episodes)
        if cfg.air_drag > 0:
            other -= cfg.air_drag * vel
        return drag, other, gain

    def _downwash(self, episodes: np.ndarray) -> np.ndarray:
        """gym-pybullet-drones' _downwash: every vehicle within 10 m horizontally *above*
        another pushes it down by alpha exp(-(d_xy / beta)^2 / 2), alpha = c1 (r / 4 dz)^2,
        beta = c2 dz + c3. Its fit diverges as dz -> 0, so two guards: only a vehicle wholly
        below (dz > 2 robot_radius) is pushed, and by no more than the upper vehicle's
        thrust (the momentum its wake carries); a crashed vehicle's stopped rotors blow
        nothing."""
        p, n = self.preset, self.n
        c1, c2, c3 = p.dw_coeff
        out = np.zeros(self.batch_size * n)
        pos = self._qpos[:, :3]
        thrust = self.rotor_thrust.sum(axis=1)
        clear = 2 * self.world_config.robot_radius
        for e in episodes:
            rows = slice(e * n, (e + 1) * n)
            q = pos[rows]
            dz = q[None, :, 2] - q[:, None, 2]               # [i, j]: j above i
            dxy = np.linalg.norm(q[None, :, :2] - q[:, None, :2], axis=2)
            live = (dz > clear) & (dxy < 10) & ~self.crashed[rows][None, :]
            dz = np.where(live, dz, 1.0)
            alpha = c1 * (p.prop_radius / (4 * dz)) ** 2
            beta2 = np.maximum((c2 * dz + c3) ** 2, 1e-12)
            push = np.minimum(alpha * np.exp(-0.5 * dxy ** 2 / beta2), thrust[rows][None, :])
            out[rows] = -np.where(live, push, 0.0).sum(axis=1)
        return out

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
        cfg, wc = self.config, self.world_config
        episodes = np.flatnonzero(np.ones(self.batch_size, bool) if active is None else active)
        if not len(episodes):
            return
        self._update_gusts(episodes)
        if cfg.actuation == "orientation":
            extra = self._gust.copy()
            if cfg.air_drag > 0:
                extra -= cfg.air_drag * self._qvel[:, :3]
            extra[self.crashed] = 0.0
            self._xfrc[:, :3] = extra
            self._xfrc[:, 3:] = 0.0
            self._step_data(episodes, nstep)
            self._check_crashes(episodes)
            return
        p = self.preset
        xfrc, qpos = self._xfrc, self._qpos
        moving = np.repeat(np.isin(np.arange(self.batch_size), episodes), self.n)
        alpha, dt = self._rotor_alpha, wc.physics_timestep
        native = cfg.actuation == "rotors"
        for _ in range(nstep):
            rot = quat_to_mat(qpos[:, 3:7])
            if native:
                for e in episodes:
                    self.rotor_thrust[e * self.n:(e + 1) * self.n] = self._d_act[e]
            rotor = self.rotor_thrust
            drag, force, gain = self._aero_force(rot, rotor, episodes)
            cmd = self._rotor_commands(rot, moving, drag)
            force += drag
            if native:
                thrust = np.zeros(len(rotor))
                torque = np.zeros((len(rotor), 3))
                if gain is not None:
                    thrust, torque = rotor_wrench(rotor * gain, p)
                for e in episodes:
                    self._d_ctrl[e][:] = cmd[e * self.n:(e + 1) * self.n]
            else:
                thrust, torque = rotor_wrench(rotor if gain is None else rotor * (1 + gain), p)
            xfrc[:, :3] = force + rot[:, :, 2] * thrust[:, None]
            xfrc[:, 3:] = np.einsum("nij,nj->ni", rot, torque)
            self._step_data(episodes, 1)
            if not native:        # exact first-order lag over the step, as filterexact
                self.rotor_thrust = np.where(moving[:, None], rotor + alpha * (cmd - rotor),
                                             rotor)
                self.rotor_thrust[self.crashed] = 0.0
            # the point-mass velocity the loop aims at: with a lead, the old acceleration for
            # the lead time, the led command after it (the step mean is then the command)
            late = (self._since >= cfg.acceleration_lead)[:, None]
            model_acc = np.where(late, self._accel_ff, self._accel_start)
            self._v_ref[moving] += model_acc[moving] * dt
            self._since[moving] += dt
            if self.armed.any() or any(self._datas[e].ncon for e in episodes):
                self._check_crashes(episodes, rot)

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
            self.rotor_thrust[idx] = 0.0        # rotors off: it falls
            if self.config.actuation == "rotors":
                for i in idx:
                    e, k = divmod(int(i), n)
                    self._d_act[e][k] = 0.0
                    self._d_ctrl[e][k] = 0.0
            step = np.repeat(self.steps, self.n)
            self.crash_step[idx] = step[idx]
            for i in idx:
                self.crash_kind[i] = kinds[int(i)]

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
        nb = neighbourhoods(wc, pos, self.goals, self._no_obstacles, self._goal_trees,
                            velocities=vel)
        return observe(wc, pos, vel, self.goals, self._no_obstacles, nb)
