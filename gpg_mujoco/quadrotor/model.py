"""Quadrotor presets and the MjSpec scene: B arenas of N free-flying quadrotors in one model.

Each quadrotor is a free body with explicit mass and inertia (the preset's numbers, not the
geoms'), one collision sphere (radius `robot_radius`: sphere-sphere and sphere-plane contacts
are the cheapest colliders) and visual-only arms and rotors. Two actuators per quadrotor run
inside `mj_step`, so the inner loop costs no Python per physics step:

- thrust: a motor on the body's `imu` site with gear along the body z axis (force always along
  the *actual* rotor axis), ctrlrange [0, max_thrust], optionally through a first-order motor
  filter (time constant `motor_tau`);
- attitude: MuJoCo's native `orientation` actuator (geodesic SO(3) PD servo on the imu site
  relative to a level world `ref` site, quaternion input, damping ratio 1), torque norm capped
  at the preset's `max_torque`. Its gain is k_R * I_xx with the inertia-normalised k_R of
  RotorPy's SE(3) controller (544 s^-2; damping ratio 1 gives k_omega ~ 46.6 s^-1), gains
  that fly both 30 g and 1.3 kg vehicles once normalised.

Goals are visual-only mocap spheres; optional columns (vertical cylinders from the ground to
`column_height`) are collidable mocap bodies, moved per episode without recompiling.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import mujoco
import numpy as np

GRAVITY = 9.81

_ROBOT_TYPE, _ROBOT_AFFINITY = 1, 1 | 2
_STATIC_TYPE, _STATIC_AFFINITY = 2, 1

ROBOT_RGBA = (0.15, 0.45, 0.85, 1.0)
ROTOR_RGBA = (0.1, 0.1, 0.1, 0.6)
GOAL_RGBA = (0.95, 0.35, 0.2, 0.6)
COLUMN_RGBA = (0.35, 0.35, 0.35, 1.0)


@dataclass(frozen=True)
class QuadrotorPreset:
    """Physical parameters of one airframe (SI units; inertia is the diagonal, body frame)."""

    name: str
    mass: float                     # kg
    inertia: tuple[float, float, float]   # kg m^2
    arm_length: float               # m, centre to rotor axis (visuals only)
    rotor_radius: float             # m (visuals only)
    thrust_to_weight: float         # max collective thrust / weight
    max_torque: float               # N m, norm cap of the attitude servo's torque
    k_attitude: float = 544.0       # s^-2: servo kp = k_attitude * inertia[0]
    motor_tau: float = 0.0          # s, first-order thrust filter (0: none)

    @property
    def max_thrust(self) -> float:
        return self.thrust_to_weight * self.mass * GRAVITY

    @property
    def hover_thrust(self) -> float:
        return self.mass * GRAVITY

    @property
    def attitude_kp(self) -> float:
        return self.k_attitude * self.inertia[0]


# Crazyflie 2.x: mass/inertia of its system identification (Forster, ETH Zurich, 2015);
# thrust/weight 2.25 as in gym-pybullet-drones' CF2X (4 x ~0.15 N); 5e-3 N m torque authority
# (two motors at +-0.15 N on a 32.5 mm lever arm give ~1e-2 N m; half of it is usable around
# hover). Menagerie's cf2.xml uses 1e-5 N m, ~500x too little. Motor lag: an assumed 20 ms
# first-order thrust response (brushed coreless motors + 45 mm props).
CRAZYFLIE = QuadrotorPreset("crazyflie", mass=0.027, inertia=(2.4e-5, 2.4e-5, 3.2e-5),
                            arm_length=0.046, rotor_radius=0.023, thrust_to_weight=2.25,
                            max_torque=5e-3, motor_tau=0.02)

# AirSim's generic quadrotor: 1 kg, arm 0.2275 m, 4 rotors of 4.18 N max (thrust/weight 1.70),
# 5 ms motor filter. Inertia from its body box (0.18 x 0.11 x 0.04 m, 0.78 kg) plus four
# 55 g motors on the diagonals; roll/pitch torque cap 2 x 4.18 N x 0.2275 m x cos 45 = 1.34 N m.
AIRSIM = QuadrotorPreset("airsim", mass=1.0, inertia=(6.6e-3, 7.9e-3, 1.43e-2),
                         arm_length=0.2275, rotor_radius=0.12, thrust_to_weight=1.70,
                         max_torque=1.34, motor_tau=0.005)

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


def arena_offsets(batch_size: int, spacing: float) -> np.ndarray:
    cols = max(1, math.ceil(math.sqrt(batch_size)))
    idx = np.arange(batch_size)
    return np.stack([(idx % cols) * spacing, (idx // cols) * spacing,
                     np.zeros(batch_size)], axis=1).astype(float)


def build_spec(preset: QuadrotorPreset, n_robots: int, batch_size: int = 1, *,
               robot_radius: float = 0.1, goal_radius: float = 0.15,
               physics_timestep: float = 0.002, arena_spacing: float = 50.0,
               n_columns: int = 0, column_radius: float = 0.2, column_height: float = 8.0,
               actuation: str = "orientation", visuals: bool = True,
               air_density: float = 0.0) -> mujoco.MjSpec:
    """MjSpec of `batch_size` arenas of `n_robots` quadrotors of `preset`.

    actuation "orientation": thrust motor + native orientation servo (the default);
    "wrench": no actuators, thrust and torques come from `data.xfrc_applied` (benchmarking).
    """
    if actuation not in ("orientation", "wrench"):
        raise ValueError(f"actuation must be 'orientation' or 'wrench', got {actuation!r}")
    n, b_total = n_robots, batch_size
    spec = mujoco.MjSpec()
    spec.modelname = f"quadrotors_{preset.name}_b{batch_size}_n{n}"
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.option.timestep = physics_timestep
    spec.option.gravity = [0.0, 0.0, -GRAVITY]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
    if air_density > 0:
        spec.option.density = air_density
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

    arm, rot = preset.arm_length, preset.rotor_radius
    for b in range(b_total):
        for i in range(n):
            body = world.add_body(name=f"quad_{b}_{i}", pos=list(offsets[b] + [0, 0, 1.0]))
            body.mass = preset.mass
            body.inertia = list(preset.inertia)
            body.ipos = [0.0, 0.0, 0.0]
            body.iquat = [1.0, 0.0, 0.0, 0.0]
            body.explicitinertial = True
            body.add_freejoint(name=f"quad_{b}_{i}_free")
            g = body.add_geom(name=f"quad_{b}_{i}_hull", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                              size=[robot_radius, 0, 0], rgba=[0.15, 0.45, 0.85, 0.15])
            g.contype, g.conaffinity, g.condim = _ROBOT_TYPE, _ROBOT_AFFINITY, 3
            g.group = 3
            if visuals:
                for k, ang in enumerate((math.pi / 4, -math.pi / 4)):
                    half = [arm, 0.1 * arm, 0.05 * arm]
                    v = body.add_geom(name=f"quad_{b}_{i}_arm{k}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                      size=half, rgba=list(ROBOT_RGBA),
                                      quat=[math.cos(ang / 2), 0, 0, math.sin(ang / 2)])
                    v.contype = v.conaffinity = 0
                for k in range(4):
                    ang = math.pi / 4 + k * math.pi / 2
                    v = body.add_geom(name=f"quad_{b}_{i}_rotor{k}",
                                      type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                                      size=[rot, 0.002 + 0.01 * arm, 0],
                                      pos=[arm * math.cos(ang), arm * math.sin(ang), 0.05 * arm],
                                      rgba=list(ROTOR_RGBA))
                    v.contype = v.conaffinity = 0
            body.add_site(name=f"quad_{b}_{i}_imu", size=[0.005, 0, 0])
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

    if actuation == "orientation":
        for b in range(b_total):
            for i in range(n):
                site = f"quad_{b}_{i}_imu"
                t = spec.add_actuator(name=f"quad_{b}_{i}_thrust", target=site,
                                      trntype=mujoco.mjtTrn.mjTRN_SITE)
                t.set_to_motor()
                t.gear = [0, 0, 1, 0, 0, 0]
                t.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
                t.ctrlrange = [0.0, preset.max_thrust]
                if preset.motor_tau > 0:
                    t.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
                    t.dynprm = [preset.motor_tau] + [0.0] * 9
                a = spec.add_actuator(name=f"quad_{b}_{i}_attitude", target=site,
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
    air_density: float


@functools.lru_cache(maxsize=8)
def _compile(key: _Key) -> tuple[mujoco.MjModel, QuadScene]:
    spec = build_spec(key.preset, key.n_robots, key.batch_size, robot_radius=key.robot_radius,
                      goal_radius=key.goal_radius, physics_timestep=key.physics_timestep,
                      arena_spacing=key.arena_spacing, n_columns=key.n_columns,
                      column_radius=key.column_radius, column_height=key.column_height,
                      actuation=key.actuation, visuals=key.visuals, air_density=key.air_density)
    model = spec.compile()
    b, n, c = key.batch_size, key.n_robots, key.n_columns
    goal_mocap = np.arange(b * n).reshape(b, n)
    column_mocap = b * n + np.arange(b * c).reshape(b, c)
    if key.actuation == "orientation":
        # Per quadrotor: thrust (1 control) then attitude quaternion (4 controls).
        base = 5 * np.arange(b * n).reshape(b, n)
        thrust_ctrl = base
        quat_ctrl = base[..., None] + 1 + np.arange(4)
        assert model.nu == 5 * b * n, model.nu
    else:
        thrust_ctrl = np.zeros((b, n), int)
        quat_ctrl = np.zeros((b, n, 4), int)
    body_ids = np.array([[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"quad_{e}_{i}")
                          for i in range(n)] for e in range(b)], dtype=int)
    scene = QuadScene(b, n, c, arena_offsets(b, key.arena_spacing), goal_mocap, column_mocap,
                      thrust_ctrl, quat_ctrl, body_ids)
    return model, scene


def compile_scene(preset: QuadrotorPreset, n_robots: int, batch_size: int = 1,
                  **kwargs) -> tuple[mujoco.MjModel, QuadScene]:
    """Compiled (cached) model and layout; the model is shared: treat it as read-only."""
    defaults = dict(robot_radius=0.1, goal_radius=0.15, physics_timestep=0.002,
                    arena_spacing=50.0, n_columns=0, column_radius=0.2, column_height=8.0,
                    actuation="orientation", visuals=True, air_density=0.0)
    unknown = sorted(set(kwargs) - set(defaults))
    if unknown:
        raise TypeError(f"unknown scene argument(s) {unknown}")
    defaults.update(kwargs)
    return _compile(_Key(preset, n_robots, batch_size, **defaults))
