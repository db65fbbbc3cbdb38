"""Quadrotor presets and the MjSpec scene: B arenas of N free-flying quadrotors in one model.

Each quadrotor is a free body with explicit mass and inertia (the preset's numbers, not the
geoms'), one collision sphere (radius `robot_radius`: sphere-sphere and sphere-plane contacts
are the cheapest colliders, and a crashed vehicle rests on it) and visual-only (contype 0)
body, arms and four propellers in the X layout, the two front propellers coloured so that
heading and tilt read at a glance. Four rotor sites per body sit at the rotor hubs.

Rotor order, positions and spin are gym-pybullet-drones' CF2X for every preset (z up, x
forward): rotor k at (+-, +-) arm / sqrt 2 = (+x -y), (-x -y), (-x +y), (+x +y), reaction yaw
torques -, +, -, + (km / kf) f_k, so diagonal rotors spin alike.

Actuation (the inner loop lives in world.py):
- "wrench": no actuators; the world's vectorised numpy loop sums the four rotor thrusts and
  reaction torques (and the aerodynamic forces) into `data.xfrc_applied` every physics step;
- "rotors": one MuJoCo motor per rotor on its site (gear: thrust along the site's z axis plus
  the reaction torque km / kf), ctrlrange [0, rotor max thrust], first-order rotor lag as
  the actuator's `filterexact` dynamics; the world writes rotor commands every physics step;
- "orientation": lumped, no rotors: a collective thrust motor and MuJoCo's native orientation
  servo (geodesic SO(3) PD, quaternion input), run by `mj_step(nstep)` with no Python per
  physics step. The fast, coarse option.

Goals are visual-only mocap spheres; optional columns (vertical cylinders from the ground to
`column_height`) are collidable mocap bodies, moved per episode without recompiling.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import mujoco
import numpy as np

GRAVITY = 9.81
REFERENCE_AIR_DENSITY = 1.225      # kg/m^3: the density the presets' coefficients hold at

_ROBOT_TYPE, _ROBOT_AFFINITY = 1, 1 | 2
_STATIC_TYPE, _STATIC_AFFINITY = 2, 1

ROBOT_RGBA = (0.15, 0.45, 0.85, 1.0)
ROTOR_RGBA = (0.1, 0.1, 0.1, 0.6)
FRONT_ROTOR_RGBA = (0.95, 0.3, 0.15, 0.8)
GOAL_RGBA = (0.95, 0.35, 0.2, 0.6)
COLUMN_RGBA = (0.35, 0.35, 0.35, 1.0)

# gym-pybullet-drones' CF2X rotor layout in units of arm / sqrt 2, and reaction-torque signs.
ROTOR_LAYOUT = np.array([[1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]])
ROTOR_SPIN = np.array([-1.0, 1.0, -1.0, 1.0])
DRAG_MODELS = ("rpm", "quadratic")


@dataclass(frozen=True)
class QuadrotorPreset:
    """One airframe: physical parameters (SI units, inertia diagonal in the body frame) and
    the inner-loop gains tuned for it. Rotor coefficients hold at REFERENCE_AIR_DENSITY."""

    name: str
    mass: float                          # kg
    inertia: tuple[float, float, float]  # kg m^2
    arm_length: float                    # m, centre to rotor axis
    prop_radius: float                   # m
    kf: float                            # N / rpm^2: rotor thrust f = kf rpm^2
    km: float                            # N m / rpm^2: reaction torque kf / km * f
    max_rpm: float                       # rotor speed limit
    rotor_tau: float                     # s, first-order lag of each rotor's thrust
    max_tilt_deg: float                  # the converter's roll/pitch limit
    drag_model: str                      # "rpm" (gym-pybullet-drones) or "quadratic" (AirSim)
    drag_coeff: tuple[float, float, float]  # per body axis, see world._aero_force
    k_angle: float                       # s^-1, roll/pitch error -> body rate (linear part)
    k_yaw: float                         # s^-1, yaw error -> yaw rate (linear part)
    k_rate: float                        # s^-1, body rate error -> angular acceleration
    authority: float                     # share of the torque authority the braking plans on
    lookahead: float                     # s, the braking acts on the error this far ahead
    k_velocity: float                    # s^-1, inner velocity loop on the command's ramp
    # The terminal-velocity planner (QuadrotorConfig.terminal_velocity, world._terminal_accel):
    # response models of the closed loops from desired to actual thrust acceleration (lateral:
    # fitted to measured 1-4 m/s^2 steps and reversals of the attitude loop), the plan's
    # return time, soft weights and deviation cap (tuned on analysis.tracking_error, seeds 0-3).
    tilt_response: tuple[float, float, float] = (60.0, 0.5, 60.0)  # omega, zeta, pole (1/s)
    thrust_response: float = 0.004       # s, time constant of the vertical (collective) loop
    terminal_return: float = 0.03        # s before the period's end the plan returns
    terminal_effort: tuple[float, float] = (0.04, 0.01)  # s, weight^(1/2) of (u - command)^2,
    #                                      lateral and vertical
    terminal_settle: tuple[float, float] = (0.01, 0.01)  # s, the same of (period-end h -
    #                                      command)^2
    terminal_reach: float = 0.6          # m/s^2, largest lateral |u - command| the plan asks
    k_attitude: float = 544.0            # s^-2, the lumped "orientation" servo's kp / I_xx
    gnd_eff_coeff: float = 11.36859      # gym-pybullet-drones' CF2X ground-effect coefficient
    dw_coeff: tuple[float, float, float] = (2267.18, 0.16, -0.11)  # its CF2X downwash fit
    rotor_z: float = 0.0                 # m, rotor plane above the centre of mass (visuals)

    @property
    def rotor_max_thrust(self) -> float:
        return self.kf * self.max_rpm ** 2

    @property
    def max_thrust(self) -> float:
        return 4.0 * self.rotor_max_thrust

    @property
    def thrust_to_weight(self) -> float:
        return self.max_thrust / (self.mass * GRAVITY)

    @property
    def hover_thrust(self) -> float:
        return self.mass * GRAVITY

    @property
    def torque_ratio(self) -> float:
        """km / kf (m): reaction yaw torque per newton of rotor thrust."""
        return self.km / self.kf

    @property
    def rotor_positions(self) -> np.ndarray:
        """(4, 2) rotor hub x-y positions in the body frame."""
        return ROTOR_LAYOUT * (self.arm_length / math.sqrt(2.0))

    @property
    def max_torque(self) -> float:
        """Roll/pitch torque reachable at hover without changing the collective (N m): the
        lumped "orientation" servo's cap."""
        f_hover = self.hover_thrust / 4
        margin = min(f_hover, self.rotor_max_thrust - f_hover)
        return 4.0 * margin * self.arm_length / math.sqrt(2.0)

    @property
    def attitude_kp(self) -> float:
        return self.k_attitude * self.inertia[0]

    @property
    def max_angular_accel(self) -> np.ndarray:
        """(3,) rad/s^2 the rotors give each body axis around hover without moving the
        collective: roll/pitch from max_torque, yaw from km / kf on the same thrust margin."""
        f_hover = self.hover_thrust / 4
        margin = min(f_hover, self.rotor_max_thrust - f_hover)
        yaw = 4.0 * margin * self.torque_ratio
        return np.array([self.max_torque, self.max_torque, yaw]) / np.asarray(self.inertia)

    def at_density(self, air_density: float) -> QuadrotorPreset:
        """The preset in air of `air_density`: rotor thrust and torque scale with the density
        ratio (AirSim's RotorActuator does the same)."""
        r = air_density / REFERENCE_AIR_DENSITY
        return dataclasses.replace(self, kf=self.kf * r, km=self.km * r)


def airsim_inertia(mass: float = 1.0, arm: float = 0.2275, box: tuple = (0.18, 0.11, 0.04),
                   motor_mass: float = 0.055, rotor_z: float = 0.025
                   ) -> tuple[float, float, float]:
    """AirSim's MultiRotorParams::computeInertiaMatrix for its generic quad: a body box of the
    mass left after four point-mass motors at the rotor hubs."""
    box_mass = mass - 4 * motor_mass
    bx, by, bz = box
    ixx = box_mass / 12 * (by ** 2 + bz ** 2)
    iyy = box_mass / 12 * (bx ** 2 + bz ** 2)
    izz = box_mass / 12 * (bx ** 2 + by ** 2)
    for x, y in ROTOR_LAYOUT * (arm / math.sqrt(2.0)):
        ixx += motor_mass * (y ** 2 + rotor_z ** 2)
        iyy += motor_mass * (x ** 2 + rotor_z ** 2)
        izz += motor_mass * (x ** 2 + y ** 2)
    return (float(ixx), float(iyy), float(izz))


def _airsim_quadratic_drag(cd: float = 1.3 / 4, box: tuple = (0.18, 0.11, 0.04),
                           prop_diameter: float = 0.2286, prop_height: float = 0.01
                           ) -> tuple[float, float, float]:
    """AirSim's MultiRotorPhysicsBody drag factors (m^2) per body axis: Cd / 2 times the box
    face plus four propeller discs (pi D^2, AirSim's expression) or their edges (pi D h)."""
    bx, by, bz = box
    edge = 4 * math.pi * prop_diameter * prop_height
    disc = 4 * math.pi * prop_diameter ** 2
    return (cd / 2 * (by * bz + edge), cd / 2 * (bx * bz + edge), cd / 2 * (bx * by + disc))


# Crazyflie 2.x in gym-pybullet-drones' CF2X model (assets/cf2x.urdf): every physical number
# but rotor_tau is from there; see docs/models/crazyflie.md. Gains tuned on the tracking
# benchmark (benchmarks/bench_quadrotor.py) for its ~530 rad/s^2 of angular acceleration.
CRAZYFLIE = QuadrotorPreset(
    "crazyflie", mass=0.027, inertia=(1.4e-5, 1.4e-5, 2.17e-5), arm_length=0.0397,
    prop_radius=2.31348e-2, kf=3.16e-10, km=7.94e-12,
    max_rpm=math.sqrt(2.25 * 0.027 * GRAVITY / (4 * 3.16e-10)), rotor_tau=0.02,
    max_tilt_deg=30.0, drag_model="rpm", drag_coeff=(9.1785e-7, 9.1785e-7, 10.311e-7),
    k_angle=60.0, k_yaw=5.0, k_rate=100.0, authority=0.75, lookahead=0.004, k_velocity=5.0)

# AirSim's generic quadrotor (MultiRotorParams::setupFrameGenericQuad, RotorParams, simple_flight
# angle limit); see docs/models/airsim.md. A tenth of the Crazyflie's angular acceleration:
# slower gains, and no velocity feedback (it would only ring on so slow an attitude).
_AIRSIM_RPM = 6396.667
AIRSIM = QuadrotorPreset(
    "airsim", mass=1.0, inertia=airsim_inertia(), arm_length=0.2275, prop_radius=0.2286 / 2,
    kf=0.109919 * REFERENCE_AIR_DENSITY * 0.2286 ** 4 / 3600,
    km=0.040164 * REFERENCE_AIR_DENSITY * 0.2286 ** 5 / (2 * math.pi * 3600),
    max_rpm=_AIRSIM_RPM, rotor_tau=0.005, max_tilt_deg=math.degrees(math.pi / 5.5),
    drag_model="quadratic", drag_coeff=_airsim_quadratic_drag(),
    k_angle=60.0, k_yaw=3.0, k_rate=120.0, authority=0.9, lookahead=0.004, k_velocity=0.0,
    tilt_response=(50.0, 0.6, 40.0),
    rotor_z=0.025)

PRESETS: dict[str, QuadrotorPreset] = {p.name: p for p in (CRAZYFLIE, AIRSIM)}


def get_preset(name: str | QuadrotorPreset) -> QuadrotorPreset:
    if isinstance(name, QuadrotorPreset):
        return name
    if name not in PRESETS:
        raise ValueError(f"unknown quadrotor preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]


@dataclass(frozen=True)
class QuadScene:
    """Where each entity of each arena lives inside the compiled model."""

    batch_size: int
    n_robots: int
    n_columns: int
    arena_offsets: np.ndarray   # (B, 3)
    goal_mocap: np.ndarray      # (B, N)
    column_mocap: np.ndarray    # (B, C)
    thrust_ctrl: np.ndarray     # (B, N) index into data.ctrl of each thrust command
    quat_ctrl: np.ndarray       # (B, N, 4) indices into data.ctrl of each attitude quaternion
    body_ids: np.ndarray        # (B, N)
    rotor_ctrl: np.ndarray      # (B, N, 4) indices into data.ctrl / data.act of rotor commands


def arena_offsets(batch_size: int, spacing: float) -> np.ndarray:
    cols = max(1, math.ceil(math.sqrt(batch_size)))
    idx = np.arange(batch_size)
    return np.stack([(idx % cols) * spacing, (idx // cols) * spacing,
                     np.zeros(batch_size)], axis=1).astype(float)


ACTUATIONS = ("wrench", "rotors", "orientation")


def _add_visuals(body: mujoco.MjsBody, name: str, preset: QuadrotorPreset,
                 robot_radius: float) -> None:
    """Body, arms and propellers, drawn at least as large as the collision sphere so that a
    vehicle looks as big as the space it occupies (visual only: contype 0)."""
    reach = preset.arm_length + preset.prop_radius
    s = max(1.0, 0.9 * robot_radius / reach)
    arm, prop = s * preset.arm_length, s * preset.prop_radius
    thick = 0.06 * arm
    geoms = [body.add_geom(name=f"{name}_core", type=mujoco.mjtGeom.mjGEOM_BOX,
                           size=[0.3 * arm, 0.2 * arm, 1.5 * thick], rgba=list(ROBOT_RGBA))]
    for k, ang in enumerate((math.pi / 4, -math.pi / 4)):
        geoms.append(body.add_geom(name=f"{name}_arm{k}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                   size=[arm, thick, thick], rgba=list(ROBOT_RGBA),
                                   quat=[math.cos(ang / 2), 0, 0, math.sin(ang / 2)]))
    for k, (x, y) in enumerate(ROTOR_LAYOUT * (arm / math.sqrt(2.0))):
        rgba = FRONT_ROTOR_RGBA if x > 0 else ROTOR_RGBA
        geoms.append(body.add_geom(name=f"{name}_rotor{k}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                                   size=[prop, 0.5 * thick, 0], pos=[x, y, 2 * thick],
                                   rgba=list(rgba)))
    for g in geoms:
        g.contype = g.conaffinity = 0


def build_spec(preset: QuadrotorPreset, n_robots: int, batch_size: int = 1, *,
               robot_radius: float = 0.1, goal_radius: float = 0.15,
               physics_timestep: float = 0.002, arena_spacing: float = 50.0,
               n_columns: int = 0, column_radius: float = 0.2, column_height: float = 8.0,
               actuation: str = "wrench", visuals: bool = True) -> mujoco.MjSpec:
    """MjSpec of `batch_size` arenas of `n_robots` quadrotors of `preset` (see the module
    docstring for the actuation modes; `preset` already at the task's air density)."""
    if actuation not in ACTUATIONS:
        raise ValueError(f"actuation must be one of {ACTUATIONS}, got {actuation!r}")
    n, b_total = n_robots, batch_size
    spec = mujoco.MjSpec()
    spec.modelname = f"quadrotors_{preset.name}_b{batch_size}_n{n}"
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.option.timestep = physics_timestep
    spec.option.gravity = [0.0, 0.0, -GRAVITY]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
    bodies = batch_size * (2 * n + n_columns)
    spec.memory = int(4 << 20) + bodies * 6144 + (8 * batch_size * n + 64) * 2048
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 1280

    offsets = arena_offsets(batch_size, arena_spacing)
    world = spec.worldbody
    extent = float(offsets[:, :2].max()) + arena_spacing
    world.add_light(pos=[extent / 2, extent / 2, 4.0 * extent + 10.0], dir=[0, 0, -1],
                    castshadow=False, type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    floor = world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
                           size=[extent, extent, 0.1],
                           pos=[extent / 2 - arena_spacing / 2, extent / 2 - arena_spacing / 2, 0],
                           rgba=[0.93, 0.93, 0.9, 1.0])
    floor.contype, floor.conaffinity = _STATIC_TYPE, _STATIC_AFFINITY
    world.add_site(name="ref", pos=[0, 0, 0], size=[0.01, 0, 0])

    hubs = preset.rotor_positions
    for b in range(b_total):
        for i in range(n):
            name = f"quad_{b}_{i}"
            body = world.add_body(name=name, pos=list(offsets[b] + [0, 0, 1.0]))
            body.mass = preset.mass
            body.inertia = list(preset.inertia)
            body.ipos = [0.0, 0.0, 0.0]
            body.iquat = [1.0, 0.0, 0.0, 0.0]
            body.explicitinertial = True
            body.add_freejoint(name=f"{name}_free")
            # condim 6: rolling friction stops a crashed vehicle rolling away on the floor.
            g = body.add_geom(name=f"{name}_hull", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                              size=[robot_radius, 0, 0], rgba=[0.15, 0.45, 0.85, 0.15],
                              friction=[1.0, 0.005, 0.005])
            g.contype, g.conaffinity, g.condim = _ROBOT_TYPE, _ROBOT_AFFINITY, 6
            g.group = 3
            if visuals:
                _add_visuals(body, name, preset, robot_radius)
            body.add_site(name=f"{name}_imu", size=[0.005, 0, 0])
            for k, (x, y) in enumerate(hubs):
                body.add_site(name=f"{name}_rotor{k}_site", pos=[x, y, preset.rotor_z],
                              size=[0.003, 0, 0])
    for b in range(b_total):
        for i in range(n):
            g_body = world.add_body(name=f"goal_{b}_{i}", mocap=True, pos=list(offsets[b]))
            g = g_body.add_geom(name=f"goal_{b}_{i}_marker", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                                size=[goal_radius, 0, 0], rgba=list(GOAL_RGBA))
            g.contype = g.conaffinity = 0
    for b in range(b_total):
        for c in range(n_columns):
            c_body = world.add_body(name=f"column_{b}_{c}", mocap=True,
                                    pos=list(offsets[b] + [0, 0, -10.0 * column_height]))
            g = c_body.add_geom(name=f"column_{b}_{c}_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                                size=[column_radius, column_height / 2, 0],
                                pos=[0, 0, column_height / 2], rgba=list(COLUMN_RGBA))
            g.contype, g.conaffinity, g.condim = _STATIC_TYPE, _STATIC_AFFINITY, 3

    for b in range(b_total):
        for i in range(n):
            name = f"quad_{b}_{i}"
            if actuation == "rotors":
                for k in range(4):
                    r = spec.add_actuator(name=f"{name}_rotor{k}", target=f"{name}_rotor{k}_site",
                                          trntype=mujoco.mjtTrn.mjTRN_SITE)
                    r.set_to_motor()
                    r.gear = [0, 0, 1, 0, 0, float(ROTOR_SPIN[k]) * preset.torque_ratio]
                    r.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
                    r.ctrlrange = [0.0, preset.rotor_max_thrust]
                    if preset.rotor_tau > 0:
                        r.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
                        r.dynprm = [preset.rotor_tau] + [0.0] * 9
            elif actuation == "orientation":
                site = f"{name}_imu"
                t = spec.add_actuator(name=f"{name}_thrust", target=site,
                                      trntype=mujoco.mjtTrn.mjTRN_SITE)
                t.set_to_motor()
                t.gear = [0, 0, 1, 0, 0, 0]
                t.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
                t.ctrlrange = [0.0, preset.max_thrust]
                if preset.rotor_tau > 0:
                    t.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
                    t.dynprm = [preset.rotor_tau] + [0.0] * 9
                a = spec.add_actuator(name=f"{name}_attitude", target=site,
                                      refsite="ref", trntype=mujoco.mjtTrn.mjTRN_SITE)
                a.set_to_orientation(kp=preset.attitude_kp, dampratio=1.0,
                                     ctrlspec=int(mujoco.mjtCtrlChart.mjCHART_QUAT))
                a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
                a.forcerange = [0.0, preset.max_torque]
    return spec


@dataclass(frozen=True)
class _Key:
    preset: QuadrotorPreset
    n_robots: int
    batch_size: int
    robot_radius: float
    goal_radius: float
    physics_timestep: float
    arena_spacing: float
    n_columns: int
    column_radius: float
    column_height: float
    actuation: str
    visuals: bool


@functools.lru_cache(maxsize=8)
def _compile(key: _Key) -> tuple[mujoco.MjModel, QuadScene]:
    spec = build_spec(key.preset, key.n_robots, key.batch_size, robot_radius=key.robot_radius,
                      goal_radius=key.goal_radius, physics_timestep=key.physics_timestep,
                      arena_spacing=key.arena_spacing, n_columns=key.n_columns,
                      column_radius=key.column_radius, column_height=key.column_height,
                      actuation=key.actuation, visuals=key.visuals)
    model = spec.compile()
    b, n, c = key.batch_size, key.n_robots, key.n_columns
    goal_mocap = np.arange(b * n).reshape(b, n)
    column_mocap = b * n + np.arange(b * c).reshape(b, c)
    thrust_ctrl = np.zeros((b, n), int)
    quat_ctrl = np.zeros((b, n, 4), int)
    rotor_ctrl = np.zeros((b, n, 4), int)
    if key.actuation == "orientation":
        # Per quadrotor: thrust (1 control) then attitude quaternion (4 controls).
        base = 5 * np.arange(b * n).reshape(b, n)
        thrust_ctrl = base
        quat_ctrl = base[..., None] + 1 + np.arange(4)
        assert model.nu == 5 * b * n, model.nu
    elif key.actuation == "rotors":
        rotor_ctrl = np.arange(4 * b * n).reshape(b, n, 4)
        assert model.nu == 4 * b * n, model.nu
    body_ids = np.array([[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"quad_{e}_{i}")
                          for i in range(n)] for e in range(b)], dtype=int)
    scene = QuadScene(b, n, c, arena_offsets(b, key.arena_spacing), goal_mocap, column_mocap,
                      thrust_ctrl, quat_ctrl, body_ids, rotor_ctrl)
    return model, scene


def compile_scene(preset: QuadrotorPreset, n_robots: int, batch_size: int = 1,
                  **kwargs) -> tuple[mujoco.MjModel, QuadScene]:
    """Compiled (cached) model and layout; the model is shared: treat it as read-only."""
    defaults = dict(robot_radius=0.1, goal_radius=0.15, physics_timestep=0.002,
                    arena_spacing=50.0, n_columns=0, column_radius=0.2, column_height=8.0,
                    actuation="wrench", visuals=True)
    unknown = sorted(set(kwargs) - set(defaults))
    if unknown:
        raise TypeError(f"unknown scene argument(s) {unknown}")
    defaults.update(kwargs)
    return _compile(_Key(preset, n_robots, batch_size, **defaults))
