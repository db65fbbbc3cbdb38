"""MJCF scenes for disk robots, generated in code with `mujoco.MjSpec`.

One compiled model holds B independent episodes ("arenas") side by side, far enough apart that
no contact can cross between them. Stepping B small episodes as one model is the fastest way to
simulate many of them (REFERENCE.md section 4), and the single-episode environments are the same
thing with B = 1.

Each robot is a body with two actuated slide joints, so `qpos` *is* the robot's planar position
inside its arena (the body frame sits at the arena origin). Goals (visual only) and obstacles
(collidable) are geoms of the static world body, moved per episode through `model.geom_pos`
(each world owns a copy of the model). They are not bodies because MuJoCo's broadphase memory
grows with the square of the body count: mocap goals made it 2.5x larger at 2,000 robots.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path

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
    robot_geoms: np.ndarray        # (B, N) geom ids of the robot disks
    goal_geoms: np.ndarray         # (B, N) geom ids of the goal markers (world body)
    obstacle_geoms: np.ndarray     # (B, K) geom ids of the obstacles (world body)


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
    bodies = batch_size * config.n_robots
    # Contacts: a robot touches at most ~6 neighbours; budget 8 contacts per robot.
    contacts = 8 * batch_size * config.n_robots + 64
    # The broadphase allocates ~4 bytes per body pair (measured: 16 MB at 2,000 bodies).
    return int(2 << 20) + bodies * 1024 + contacts * 2048 + 5 * (bodies + 1) ** 2


def _layout(config: WorldConfig, batch_size: int, model: mujoco.MjModel) -> SceneLayout:
    """Entity ids looked up by name, so the layout never depends on creation order."""

    def ids(fmt: str, count: int) -> np.ndarray:
        return np.array([[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, fmt.format(b, i))
                          for i in range(count)] for b in range(batch_size)],
                        dtype=int).reshape(batch_size, count)

    return SceneLayout(batch_size=batch_size, n_robots=config.n_robots,
                       n_obstacles=config.n_obstacles,
                       arena_offsets=arena_offsets(config, batch_size),
                       robot_geoms=ids("robot_{}_{}_disk", config.n_robots),
                       goal_geoms=ids("goal_{}_{}_marker", config.n_robots),
                       obstacle_geoms=ids("obstacle_{}_{}_disk", config.n_obstacles))


def build_spec(config: WorldConfig, batch_size: int = 1) -> mujoco.MjSpec:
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

    # Goals and obstacles: static world geoms placed per episode via model.geom_pos.
    z_goal = 0.002 if config.dim == 2 else 0.0
    for b in range(batch_size):
        for i in range(n):
            if config.dim == 2:  # a flat disk on the floor
                shape, size = mujoco.mjtGeom.mjGEOM_CYLINDER, [config.goal_radius, 0.002, 0]
            else:  # a translucent sphere in the volume
                shape, size = mujoco.mjtGeom.mjGEOM_SPHERE, [config.goal_radius, 0, 0]
            g = world.add_geom(name=f"goal_{b}_{i}_marker", type=shape, size=size,
                               pos=offsets[b] + [0, 0, z_goal], rgba=list(GOAL_RGBA))
            g.contype, g.conaffinity = 0, 0
        for o in range(k):
            g = world.add_geom(name=f"obstacle_{b}_{o}_disk", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                               pos=offsets[b] + [0, 0, r], size=[config.obstacle_radius, 0, 0],
                               rgba=list(OBSTACLE_RGBA))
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

    return spec


_PHYSICS_FIELDS = ("n_robots", "dim", "dynamics", "robot_radius", "goal_radius", "max_speed",
                   "max_accel", "damping", "robot_mass", "velocity_gain", "physics_timestep",
                   "density", "n_obstacles", "obstacle_radius", "walls", "arena_size")


def _physics_key(config: WorldConfig) -> tuple:
    # Only fields that change the compiled model: tasks that differ in formations, sensing or
    # reward share one compiled scene.
    return tuple(getattr(config, f) for f in _PHYSICS_FIELDS)


DISK_CACHE_MIN_ROBOTS = 2000  # smaller scenes compile in well under a second


def cache_dir() -> Path:
    """Where compiled large scenes are kept: $GPG_MUJOCO_CACHE or ~/.cache/gpg-mujoco."""
    env = os.environ.get("GPG_MUJOCO_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "gpg-mujoco" / "scenes"


def _cache_path(key: tuple, batch_size: int) -> Path:
    # The scene code itself is part of the key, so editing this file invalidates the cache.
    digest = hashlib.sha256(Path(__file__).read_bytes())
    digest.update(repr((key, batch_size, mujoco.__version__)).encode())
    return cache_dir() / f"disks_{digest.hexdigest()[:24]}.mjb"


def _compile(config: WorldConfig, batch_size: int) -> mujoco.MjModel:
    """Compile, going through the on-disk cache for large scenes.

    MjSpec editing costs grow with the square of the element count (25 s to build 10,000
    robots, vs 1 s to compile), so large compiled models are saved as MJB and reloaded.
    """
    if config.n_robots * batch_size < DISK_CACHE_MIN_ROBOTS:
        return build_spec(config, batch_size).compile()
    path = _cache_path(_physics_key(config), batch_size)
    if path.exists():
        try:
            return mujoco.MjModel.from_binary_path(str(path))
        except Exception:  # a corrupt cache entry is rebuilt, never trusted
            path.unlink(missing_ok=True)
    model = build_spec(config, batch_size).compile()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        mujoco.mj_saveModel(model, str(tmp), None)
        os.replace(tmp, path)
    except OSError:
        pass  # an unwritable cache only costs time
    return model


@functools.lru_cache(maxsize=16)
def _compile_cached(key: tuple, batch_size: int) -> tuple[mujoco.MjModel, SceneLayout]:
    config = WorldConfig(**dict(zip(_PHYSICS_FIELDS, key, strict=True)), sense_robots=0,
                         sense_goals=1, sense_obstacles=0, degree=0)
    model = _compile(config, batch_size)
    return model, _layout(config, batch_size, model)


def compile_scene(config: WorldConfig, batch_size: int = 1) -> tuple[mujoco.MjModel, SceneLayout]:
    """Compile (once per physical configuration and batch size) and return model and layout.

    The returned model is shared between worlds with the same physics: copy it before writing
    (DiskWorld does, since it moves goals and obstacles through `geom_pos`).
    """
    return _compile_cached(_physics_key(config), batch_size)
