"""MJCF scenes for disk robots, generated in code with `mujoco.MjSpec`.

One compiled model holds B independent episodes ("arenas") side by side, far enough apart that
no contact can cross between them. Stepping B small episodes as one model is the fastest way to
simulate many of them (REFERENCE.md section 4), and the single-episode environments are the same
thing with B = 1.

Each robot is a body with two actuated slide joints, so `qpos` *is* the robot's planar position
inside its arena (the body frame sits at the arena origin). Goals are visual-only mocap bodies
and obstacles are collidable mocap bodies: both move per episode without recompiling.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from gpg_mujoco.config import WorldConfig

# Contact bits: robots collide with robots and with static things (obstacles, walls);
# static things never collide with each other; goals and the floor collide with nothing.
_ROBOT_TYPE, _ROBOT_AFFINITY = 1, 1 | 2
_STATIC_TYPE, _STATIC_AFFINITY = 2, 0

_AXES = (("x", [1, 0, 0]), ("y", [0, 1, 0]), ("z", [0, 0, 1]))

ROBOT_RGBA = (0.15, 0.45, 0.85, 1.0)
GOAL_RGBA = (0.95, 0.35, 0.2, 0.6)
OBSTACLE_RGBA = (0.35, 0.35, 0.35, 1.0)
WALL_RGBA = (0.5, 0.5, 0.55, 1.0)


@dataclass(frozen=True)
class SceneLayout:
    """Where each entity of each arena lives inside the compiled model."""

    batch_size: int
    n_robots: int
    n_obstacles: int
    arena_offsets: np.ndarray      # (B, 3) world position of each arena's origin
    goal_mocap: np.ndarray         # (B, N) mocap indices of the goal markers
    obstacle_mocap: np.ndarray     # (B, K) mocap indices of the obstacles
    robot_geoms: np.ndarray        # (B, N) geom ids of the robot disks
    goal_geoms: np.ndarray         # (B, N) geom ids of the goal markers


def _arena_spacing(config: WorldConfig) -> float:
    # Robots may leave a wall-less arena; leave generous room so arenas never touch.
    return 3.0 * config.arena + 10.0 * config.robot_radius


def arena_offsets(config: WorldConfig, batch_size: int) -> np.ndarray:
    cols = max(1, math.ceil(math.sqrt(batch_size)))
    spacing = _arena_spacing(config)
    idx = np.arange(batch_size)
    return np.stack([(idx % cols) * spacing, (idx // cols) * spacing,
                     np.zeros(batch_size)], axis=1)


def _memory_bytes(config: WorldConfig, batch_size: int) -> int:
    """Arena memory sized to the scene: MuJoCo's default over-allocates by ~50x at N=1000."""
    bodies = batch_size * (2 * config.n_robots + config.n_obstacles)
    # Contacts: a robot touches at most ~6 neighbours; budget 8 contacts per robot.
    contacts = 8 * batch_size * config.n_robots + 64
    return int(4 << 20) + bodies * 4096 + contacts * 2048


def build_spec(config: WorldConfig, batch_size: int = 1) -> tuple[mujoco.MjSpec, SceneLayout]:
    """Build the MjSpec for `batch_size` arenas of `config`."""
    if not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    n, k, r = config.n_robots, config.n_obstacles, config.robot_radius
    spec = mujoco.MjSpec()
    spec.modelname = f"disks_{config.dynamics}_b{batch_size}_n{n}_o{k}"
    spec.option.timestep = config.physics_timestep
    spec.option.gravity = [0.0, 0.0, 0.0]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # No silent auto-reset on a blow-up: the world flags the episode instead.
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
    spec.memory = _memory_bytes(config, batch_size)
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 1280

    offsets = arena_offsets(config, batch_size)
    world = spec.worldbody
    extent = float(offsets[:, :2].max()) + _arena_spacing(config)
    world.add_light(pos=[extent / 2, extent / 2, 4.0 * extent + 10.0], dir=[0, 0, -1],
                    castshadow=False, type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    floor = world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
                           size=[extent + 10.0, extent + 10.0, 0.1],
                           pos=[extent / 2 - _arena_spacing(config) / 2,
                                extent / 2 - _arena_spacing(config) / 2, 0.0],
                           rgba=[0.93, 0.93, 0.9, 1.0])
    floor.contype, floor.conaffinity = 0, 0

    for b in range(batch_size):
        ox, oy, _ = offsets[b]
        for i in range(n):
            # In 3-D the z slide joint carries the height, so the body frame sits at z = 0.
            z0 = r if config.dim == 2 else 0.0
            body = world.add_body(name=f"robot_{b}_{i}", pos=[ox, oy, z0], mass=config.robot_mass)
            for axis, vec in _AXES[:config.dim]:
                j = body.add_joint(name=f"robot_{b}_{i}_slide_{axis}",
                                   type=mujoco.mjtJoint.mjJNT_SLIDE, axis=vec)
                if config.dynamics == "point_mass":
                    j.damping = [config.drag, 0.0, 0.0]  # linear drag (MuJoCo 4: polynomial)
            g = body.add_geom(name=f"robot_{b}_{i}_disk", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                              size=[r, 0, 0], rgba=list(ROBOT_RGBA))
            g.contype, g.conaffinity, g.condim = _ROBOT_TYPE, _ROBOT_AFFINITY, 1
            g.mass = config.robot_mass
        if config.walls:
            half, t = config.arena / 2, 0.05
            for w, (px, py, sx, sy) in enumerate(
                    [(0, half + t, half + 2 * t, t), (0, -half - t, half + 2 * t, t),
                     (half + t, 0, t, half + 2 * t), (-half - t, 0, t, half + 2 * t)]):
                g = world.add_geom(name=f"wall_{b}_{w}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                   pos=[ox + px, oy + py, r], size=[sx, sy, r],
                                   rgba=list(WALL_RGBA))
                g.contype, g.conaffinity, g.condim = _STATIC_TYPE, _STATIC_AFFINITY, 1

    # Mocap bodies after the robots so robot joint and body order stays simple.
    for b in range(batch_size):
        for i in range(n):
            body = world.add_body(name=f"goal_{b}_{i}", mocap=True, pos=offsets[b] + [0, 0, 0.002])
            if config.dim == 2:  # a flat disk on the floor
                shape, size = mujoco.mjtGeom.mjGEOM_CYLINDER, [config.goal_radius, 0.002, 0]
            else:  # a translucent sphere in the volume
                shape, size = mujoco.mjtGeom.mjGEOM_SPHERE, [config.goal_radius, 0, 0]
            g = body.add_geom(name=f"goal_{b}_{i}_marker", type=shape, size=size,
                              rgba=list(GOAL_RGBA))
            g.contype, g.conaffinity = 0, 0
    for b in range(batch_size):
        for o in range(k):
            body = world.add_body(name=f"obstacle_{b}_{o}", mocap=True,
                                  pos=offsets[b] + [0, 0, r])
            g = body.add_geom(name=f"obstacle_{b}_{o}_disk", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                              size=[config.obstacle_radius, 0, 0], rgba=list(OBSTACLE_RGBA))
            g.contype, g.conaffinity, g.condim = _STATIC_TYPE, _STATIC_AFFINITY, 1

    for b in range(batch_size):
        for i in range(n):
            for axis, _ in _AXES[:config.dim]:
                act = spec.add_actuator(name=f"robot_{b}_{i}_{axis}",
                                        target=f"robot_{b}_{i}_slide_{axis}",
                                        trntype=mujoco.mjtTrn.mjTRN_JOINT)
                if config.dynamics == "point_mass":
                    act.set_to_motor()
                    limit = config.robot_mass * config.max_accel
                else:
                    act.set_to_velocity(kv=config.velocity_gain * config.robot_mass)
                    limit = config.max_speed
                act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
                act.ctrlrange = [-limit, limit]

    goal_mocap = np.arange(batch_size * n).reshape(batch_size, n)
    obstacle_mocap = batch_size * n + np.arange(batch_size * k).reshape(batch_size, k)
    layout = SceneLayout(batch_size=batch_size, n_robots=n, n_obstacles=k, arena_offsets=offsets,
                         goal_mocap=goal_mocap, obstacle_mocap=obstacle_mocap,
                         robot_geoms=np.zeros((batch_size, n), int),
                         goal_geoms=np.zeros((batch_size, n), int))
    return spec, layout


_PHYSICS_FIELDS = ("n_robots", "dim", "dynamics", "robot_radius", "goal_radius", "max_speed",
                   "max_accel", "damping", "robot_mass", "velocity_gain", "physics_timestep",
                   "density", "n_obstacles", "obstacle_radius", "walls", "arena_size")


def _physics_key(config: WorldConfig) -> tuple:
    # Only fields that change the compiled model: tasks that differ in formations, sensing or
    # reward share one compiled scene.
    return tuple(getattr(config, f) for f in _PHYSICS_FIELDS)


@functools.lru_cache(maxsize=16)
def _compile_cached(key: tuple, batch_size: int) -> tuple[mujoco.MjModel, SceneLayout]:
    key = WorldConfig(**dict(zip(_PHYSICS_FIELDS, key, strict=True)), sense_robots=0,
                      sense_goals=1, sense_obstacles=0, degree=0)
    spec, layout = build_spec(key, batch_size)
    model = spec.compile()

    def ids(fmt: str) -> np.ndarray:
        return np.array([[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, fmt.format(b, i))
                          for i in range(key.n_robots)] for b in range(batch_size)], dtype=int)

    layout = SceneLayout(**{**layout.__dict__, "robot_geoms": ids("robot_{}_{}_disk"),
                            "goal_geoms": ids("goal_{}_{}_marker")})
    return model, layout


def compile_scene(config: WorldConfig, batch_size: int = 1) -> tuple[mujoco.MjModel, SceneLayout]:
    """Compile (once per physical configuration and batch size) and return model and layout.

    The returned model is shared between worlds with the same physics: treat it as read-only.
    """
    return _compile_cached(_physics_key(config), batch_size)
