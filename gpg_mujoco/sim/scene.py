"""MJCF scenes for disk robots, generated in code with `mujoco.MjSpec`.

A scene is one episode's arena. A batched world steps B episodes of the same compiled model,
each from its own state, so an episode's trajectory is the same bit for bit whether it runs
alone or beside others (one model holding B arenas couples them: its constraint solve and its
world coordinates differ in the last bits with the batch, and crowds amplify that).

Each robot is a body with two actuated slide joints, so `qpos` *is* the robot's planar position.
Obstacles are mocap bodies: their poses live in the episode's state (`mocap_pos`), and MuJoCo's
collision pre-filter (each body's bounding volumes, built at compile time in the body's frame)
follows them. A static world geom moved through `model.geom_pos` after compiling would keep its
compile-time bounding volume, and robot-obstacle contacts would be culled. Goals are visual-only
world geoms, never moved in the physics model: the renderer places them in its own copy.

Scenes of `DISK_CACHE_MIN_ROBOTS` robots or more are compiled once and kept as MJB files in
`cache_dir()`: $GPG_MUJOCO_CACHE, else ~/.cache/gpg-mujoco/scenes (a 10,000-robot scene is
32 MB, and rebuilding it takes 25 s). The directory is capped at $GPG_MUJOCO_CACHE_MAX_MB
megabytes (default 1024): loading a scene marks it used, and after each new scene is written
the least recently used ones are deleted until the rest fit. Only the cache's own `disks_*`
files are counted and deleted. Clearing it (`rm -r ~/.cache/gpg-mujoco/scenes`, or the
$GPG_MUJOCO_CACHE directory) is always safe: a missing scene is rebuilt.
"""

from __future__ import annotations

import functools
import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from gpg_mujoco.sim.config import ConfigError, WorldConfig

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
    """Where each entity lives inside the compiled model."""

    n_robots: int
    n_obstacles: int
    robot_geoms: np.ndarray        # (N,) geom ids of the robot disks
    goal_geoms: np.ndarray         # (N,) geom ids of the goal markers (world body)
    obstacle_mocap: np.ndarray     # (K,) mocap ids of the obstacle bodies


def _memory_bytes(config: WorldConfig) -> int:
    """Arena memory sized to the scene: MuJoCo's default over-allocates by ~50x at N=1000."""
    bodies = config.n_robots + config.n_obstacles
    # Contacts: a disk touches at most 6 equal disks (12 spheres in 3-D), soft contacts a few
    # more in a squeeze; each contact is counted by both bodies, so half that per body.
    contacts = (8 if config.dim == 2 else 14) * bodies + 64
    # The broadphase allocates ~4 bytes per body pair (measured: 16 MB at 2,000 bodies).
    return int(2 << 20) + bodies * 1024 + contacts * 2048 + 5 * (bodies + 1) ** 2


def _layout(config: WorldConfig, model: mujoco.MjModel) -> SceneLayout:
    """Entity ids looked up by name, so the layout never depends on creation order."""

    def ids(obj: mujoco.mjtObj, fmt: str, count: int) -> np.ndarray:
        return np.array([mujoco.mj_name2id(model, obj, fmt.format(i)) for i in range(count)],
                        dtype=int)

    geom, body = mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_BODY
    k = config.n_obstacles
    return SceneLayout(n_robots=config.n_robots, n_obstacles=k,
                       robot_geoms=ids(geom, "robot_{}_disk", config.n_robots),
                       goal_geoms=ids(geom, "goal_{}_marker", config.n_robots),
                       obstacle_mocap=model.body_mocapid[ids(body, "obstacle_{}", k)])


def build_spec(config: WorldConfig) -> mujoco.MjSpec:
    """Build the MjSpec of one arena of `config`."""
    n, k, r = config.n_robots, config.n_obstacles, config.robot_radius
    spec = mujoco.MjSpec()
    spec.modelname = f"disks_{config.dynamics}_n{n}_o{k}"
    spec.option.timestep = config.physics_timestep
    spec.option.gravity = [0.0, 0.0, 0.0]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # No silent auto-reset on a blow-up: the world flags the episode instead.
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
    spec.memory = _memory_bytes(config)
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 1280

    world = spec.worldbody
    extent = config.arena
    world.add_light(pos=[0.0, 0.0, 4.0 * extent + 10.0], dir=[0, 0, -1], castshadow=False,
                    type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    floor = world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
                           size=[extent + 10.0, extent + 10.0, 0.1], pos=[0.0, 0.0, 0.0],
                           rgba=[0.93, 0.93, 0.9, 1.0])
    floor.contype, floor.conaffinity = 0, 0

    # In 3-D the z slide joint carries the height, so the body frame sits at z = 0.
    z0 = r if config.dim == 2 else 0.0
    for i in range(n):
        body = world.add_body(name=f"robot_{i}", pos=[0.0, 0.0, z0], mass=config.robot_mass)
        for axis, vec in _AXES[:config.dim]:
            j = body.add_joint(name=f"robot_{i}_slide_{axis}", type=mujoco.mjtJoint.mjJNT_SLIDE,
                               axis=vec)
            if config.dynamics == "point_mass":
                j.damping = [config.drag, 0.0, 0.0]  # linear drag (MuJoCo 4: polynomial)
        g = body.add_geom(name=f"robot_{i}_disk", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                          size=[r, 0, 0], rgba=list(ROBOT_RGBA))
        g.contype, g.conaffinity, g.condim = _ROBOT_TYPE, _ROBOT_AFFINITY, 1
        g.mass = config.robot_mass
    if config.walls:
        half, t = config.arena / 2, 0.05
        for w, (px, py, sx, sy) in enumerate(
                [(0, half + t, half + 2 * t, t), (0, -half - t, half + 2 * t, t),
                 (half + t, 0, t, half + 2 * t), (-half - t, 0, t, half + 2 * t)]):
            g = world.add_geom(name=f"wall_{w}", type=mujoco.mjtGeom.mjGEOM_BOX,
                               pos=[px, py, r], size=[sx, sy, r], rgba=list(WALL_RGBA))
            g.contype, g.conaffinity, g.condim = _STATIC_TYPE, _STATIC_AFFINITY, 1

    z_goal = 0.002 if config.dim == 2 else 0.0
    for i in range(n):
        if config.dim == 2:  # a flat disk on the floor
            shape, size = mujoco.mjtGeom.mjGEOM_CYLINDER, [config.goal_radius, 0.002, 0]
        else:  # a translucent sphere in the volume
            shape, size = mujoco.mjtGeom.mjGEOM_SPHERE, [config.goal_radius, 0, 0]
        g = world.add_geom(name=f"goal_{i}_marker", type=shape, size=size,
                           pos=[0.0, 0.0, z_goal], rgba=list(GOAL_RGBA))
        g.contype, g.conaffinity = 0, 0
    for o in range(k):
        body = world.add_body(name=f"obstacle_{o}", mocap=True, pos=[0.0, 0.0, r])
        g = body.add_geom(name=f"obstacle_{o}_disk", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                          size=[config.obstacle_radius, 0, 0], rgba=list(OBSTACLE_RGBA))
        g.contype, g.conaffinity, g.condim = _STATIC_TYPE, _STATIC_AFFINITY, 1

    for i in range(n):
        for axis, _ in _AXES[:config.dim]:
            act = spec.add_actuator(name=f"robot_{i}_{axis}", target=f"robot_{i}_slide_{axis}",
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
CACHE_MAX_MB = 1024.0  # the scene cache's default cap ($GPG_MUJOCO_CACHE_MAX_MB overrides)


def cache_dir() -> Path:
    """Where compiled large scenes are kept: $GPG_MUJOCO_CACHE or ~/.cache/gpg-mujoco/scenes."""
    env = os.environ.get("GPG_MUJOCO_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "gpg-mujoco" / "scenes"


def cache_max_bytes() -> int:
    """The cache's size cap: $GPG_MUJOCO_CACHE_MAX_MB megabytes (2**20 bytes), else 1024."""
    env = os.environ.get("GPG_MUJOCO_CACHE_MAX_MB")
    if env is None or not env.strip():
        return int(CACHE_MAX_MB * 2**20)
    try:
        mb = float(env)
    except ValueError:
        mb = float("nan")
    if not (np.isfinite(mb) and mb >= 0):
        raise ConfigError(f"GPG_MUJOCO_CACHE_MAX_MB must be a number of megabytes >= 0, "
                          f"got {env!r}")
    return int(mb * 2**20)


def _evict(budget: int) -> None:
    """Delete least recently used cache files (oldest mtime first) until the rest fit `budget`.

    Another process may be reading, writing or evicting the same files: a file that vanishes
    is skipped, and a reader that loses its file rebuilds the scene.
    """
    files = []
    for f in cache_dir().glob("disks_*"):
        try:
            st = f.stat()
        except OSError:
            continue
        files.append((st.st_mtime, st.st_size, f))
    total = sum(size for _, size, _ in files)
    for _, size, f in sorted(files, key=lambda t: t[:2]):
        if total <= budget:
            break
        try:
            f.unlink()
        except FileNotFoundError:
            pass
        except OSError:
            continue
        total -= size


def _cache_path(key: tuple) -> Path:
    # The scene code itself is part of the key, so editing this file invalidates the cache.
    digest = hashlib.sha256(Path(__file__).read_bytes())
    digest.update(repr((key, mujoco.__version__)).encode())
    return cache_dir() / f"disks_{digest.hexdigest()[:24]}.mjb"


def _compile(config: WorldConfig) -> mujoco.MjModel:
    """Compile, going through the on-disk cache for large scenes.

    MjSpec editing costs grow with the square of the element count (25 s to build 10,000
    robots, vs 1 s to compile), so large compiled models are saved as MJB and reloaded.
    """
    if config.n_robots < DISK_CACHE_MIN_ROBOTS:
        return build_spec(config).compile()
    budget = cache_max_bytes()
    path = _cache_path(_physics_key(config))
    if path.exists():
        try:
            model = mujoco.MjModel.from_binary_path(str(path))
        except Exception:  # a corrupt cache entry is rebuilt, never trusted
            path.unlink(missing_ok=True)
        else:
            try:
                os.utime(path)  # the mtime is the last use: eviction spares it longest
            except OSError:
                pass
            return model
    model = build_spec(config).compile()
    if budget == 0:  # a cache of 0 MB keeps nothing
        return model
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        mujoco.mj_saveModel(model, str(tmp), None)
        os.replace(tmp, path)
        _evict(budget)
    except OSError:
        pass  # an unwritable cache only costs time
    return model


@functools.lru_cache(maxsize=16)
def _compile_cached(key: tuple) -> tuple[mujoco.MjModel, SceneLayout]:
    config = WorldConfig(**dict(zip(_PHYSICS_FIELDS, key, strict=True)), sense_robots=0,
                         sense_goals=1, sense_obstacles=0, degree=0)
    model = _compile(config)
    return model, _layout(config, model)


def _physical_memory() -> int:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # not a POSIX system: no limit known
        return 0


def check_memory(config: WorldConfig) -> None:
    """Refuse, at once, a scene that cannot fit: MuJoCo's arena grows with the square of the
    body count (5 GB at 30,000 robots), and building 10^7 robots would allocate for minutes
    before the machine ran out."""
    need = _memory_bytes(config)
    have = _physical_memory()
    if have and need > 0.75 * have:
        raise ConfigError(
            f"n_robots={config.n_robots}: the scene needs an estimated {need / 2**30:.1f} GiB "
            f"(MuJoCo's arena grows with the square of the bodies), more than 3/4 of this "
            f"machine's {have / 2**30:.1f} GiB; use fewer robots")


def compile_scene(config: WorldConfig) -> tuple[mujoco.MjModel, SceneLayout]:
    """Compile (once per physical configuration) and return model and layout.

    The returned model is shared, read-only, by every world with the same physics: a world's
    per-episode entities (robot state, obstacle poses) live in its own state arrays.
    """
    check_memory(config)
    return _compile_cached(_physics_key(config))
