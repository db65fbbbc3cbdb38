"""Offscreen video of a quadrotor swarm, drawn so that a viewer can follow it at 480p.

At true scale a Crazyflie is 3-7 pixels wide when a whole formation is in view, so the
renderer draws every vehicle K times larger (the caption says "vehicles xK"), never so large
that seated neighbours would overlap, and shrinks the goal markers to opaque dots smaller than
a vehicle: orange while open, green once covered (the world's coverage rule). A crashed
vehicle turns red. The scene gets a sky dome, a sun that casts shadows, and a camera that keeps
the formation legible all clip long (`CAMERAS`): a planar formation is never seen edge-on.

Everything is changed on a private copy of the world's compiled model (the world's own model is
cached and shared), into whose MjData the world's state of episode 0 is copied for each frame.
Shares the mp4 / GIF writer, frame-size check and caption font with `gpg_mujoco.render`.
"""

from __future__ import annotations

import copy
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from gpg_mujoco import render as disk_render
from gpg_mujoco.quadrotor.world import QuadrotorWorld

# orbit: swings within ORBIT_SWING_DEG of a planar formation's face (full turns for a solid
# one); front: fixed, facing it; top: straight down; follow: tracks the fleet's centre.
CAMERAS = disk_render.CAMERAS
GOAL_UNCOVERED = (1.0, 0.5, 0.1, 1.0)
GOAL_COVERED = (0.2, 0.75, 0.3, 1.0)
CRASHED_RGBA = (0.85, 0.1, 0.1, 1.0)
SKY_RGBA = (0.42, 0.62, 0.9, 1.0)
HAZE_RGBA = (0.86, 0.9, 0.95, 1.0)
FLOOR_RGBA = (0.8, 0.81, 0.78, 1.0)
SKY_DROP = 0.5                  # dome centre below the camera, in dome radii
ORBIT_SWING_DEG = 35.0          # keeps a letter's plane within 35 deg of the view axis
ORBIT_PERIOD_S = 40.0           # one swing there and back, simulated seconds
ORBIT_DEG_PER_S = 6.0           # full turns around a solid formation
VEHICLE_PX = 0.045              # drawn vehicle span, fraction of the frame height, at least
PLANAR = 0.08                   # a formation this thin (smallest / largest extent) is planar


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)


def _basis(azimuth: float, elevation: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, up) of a MuJoCo free camera."""
    a, e = math.radians(azimuth), math.radians(elevation)
    f = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    r = _unit(np.cross(f, [0.0, 0.0, 1.0]))
    return f, r, np.cross(r, f)


def fit_view(points: np.ndarray, centre: np.ndarray, azimuth: float, elevation: float,
             fovy_deg: float, aspect: float, top_free: float = 1.0
             ) -> tuple[np.ndarray, float]:
    """(look-at point, distance) of the nearest view from this direction in which every
    point lies inside the frame; `top_free` is the fraction of the upper half of the frame
    left to content (a caption band covers the rest). The look-at point starts at `centre`
    and moves so the content is centred in the free part of the frame."""
    f, r, u = _basis(azimuth, elevation)
    tv = math.tan(math.radians(fovy_deg) / 2)
    th, tu = tv * aspect, tv * max(top_free, 0.05)
    c = np.asarray(centre, dtype=float).copy()
    if len(points) == 0:
        return c, 1.0

    def need(c: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        p = points - c
        x, y, z = p @ r, p @ u, p @ f
        d = max(float(np.concatenate([np.abs(x) / th - z, y / tu - z, -y / tv - z]).max()),
                1e-3)
        depth = np.maximum(d + z, 1e-3)
        return d, x / depth, y / depth                 # tangents of the view angles

    for _ in range(4):
        d, ax, ay = need(c)
        c = c + d * ((ax.max() + ax.min()) / 2 * r
                     + (ay.max() * tv + ay.min() * tu) / (tu + tv) * u)
    return c, need(c)[0]


class QuadrotorRenderer:
    """Frames of episode 0 of a `QuadrotorWorld`; reuse one renderer for a whole video.

    camera: one of CAMERAS. shadows: the sun's shadows (about 2x the cost in software GL).
    vehicle_px: drawn vehicle span at least this fraction of the frame height (the vehicles
    are enlarged up to the point where seated neighbours would touch).
    """

    def __init__(self, world: QuadrotorWorld, width: int = 480, height: int = 480,
                 camera: str = "orbit", caption: bool = True, title: str | None = None,
                 shadows: bool = True, vehicle_px: float = VEHICLE_PX) -> None:
        disk_render.check_frame_size(width, height)
        if camera not in CAMERAS:
            raise ValueError(f"camera must be one of {', '.join(CAMERAS)}, got {camera!r}")
        self.world, self.width, self.height = world, width, height
        self.camera_mode, self.caption, self.shadows = camera, bool(caption), bool(shadows)
        self.title = title or f"quadrotors ({world.config.preset})"
        self.model = model = copy.deepcopy(world.model)
        self._data = mujoco.MjData(model)
        self._find_geoms()
        self._font_size, self._font = self._caption_font() if self.caption else (0, None)
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.option = mujoco.MjvOption()
        self.option.sitegroup[:] = 0                    # imu and rotor sites: no pixels
        self._frame_scene(float(vehicle_px))
        try:
            self._renderer = mujoco.Renderer(model, height=height, width=width,
                                             max_geom=model.ngeom + model.nsite + 64)
        except Exception as exc:  # pragma: no cover - depends on the machine's GL
            raise disk_render._backend_error(exc) from exc

    # Setup ----------------------------------------------------------------------------------
    def _find_geoms(self) -> None:
        """Each vehicle's visible geoms and each goal's marker, found by body, not by name."""
        m, w = self.model, self.world
        hidden = m.geom_group >= 3                      # the collision hull is group 3
        body_of = m.geom_bodyid
        self._vehicle_geoms = [np.flatnonzero((body_of == b) & ~hidden)
                               for b in w.scene.body_ids[0]]
        self._all_vehicle_geoms = np.concatenate(self._vehicle_geoms)
        self._owner = np.full(m.ngeom, -1)
        for i, ids in enumerate(self._vehicle_geoms):
            self._owner[ids] = i
        goal_body = {int(mid): b for b, mid in enumerate(m.body_mocapid) if mid >= 0}
        self._goal_geoms = np.array([np.flatnonzero(body_of == goal_body[int(k)])[0]
                                     for k in w.scene.goal_mocap[0]], dtype=int)
        self._base_rgba = m.geom_rgba.copy()
        ids = self._vehicle_geoms[0]
        self.vehicle_radius = float(max((np.linalg.norm(m.geom_pos[ids], axis=1)
                                         + m.geom_rbound[ids]).max(), 1e-3))

    def _frame_scene(self, vehicle_px: float) -> None:
        """Aim the camera at the goals and the fleet, scale the vehicles, light the scene."""
        w, m = self.world, self.model
        off = w.scene.arena_offsets[0]
        goals = w.goals[0] + off
        fleet = w.positions[0] + off
        pads = np.c_[w.pads[0] + off[:2], np.full(len(w.pads[0]), off[2])]
        pts = np.concatenate([goals, fleet, pads])
        pts = pts[np.isfinite(pts).all(axis=1)]
        lo, hi = pts.min(0), pts.max(0)
        self.centre = (lo + hi) / 2
        self.radius = max(float(np.linalg.norm(hi - lo)) / 2, 1.0)
        self.face_azimuth, self.planar = self._face(goals)
        self.elevation = -89.9 if self.camera_mode == "top" else {
            "vertical": -8.0 if self.camera_mode == "front" else -12.0,
            "horizontal": -50.0}.get(self.planar or "", -25.0)
        aspect, band = self.width / self.height, self._band_fraction()
        fovy = float(m.vis.global_.fovy)
        views = [fit_view(pts, self.centre, az, self.elevation, fovy, aspect, 1 - 2 * band)
                 for az in self._azimuths()]
        self.centre = np.mean([c for c, _ in views], axis=0)
        self.distance = 1.05 * max(d for _, d in views) + 0.3
        ppm = self.height / (2 * self.distance * math.tan(math.radians(fovy) / 2))
        k_max = max(1.0, 0.45 * _typical_spacing(goals) / self.vehicle_radius)
        self.vehicle_scale = min(k_max, max(1.0, vehicle_px * self.height
                                            / (2 * self.vehicle_radius * ppm)))
        ids = self._all_vehicle_geoms
        k = self.vehicle_scale
        m.geom_pos[ids] *= k
        m.geom_size[ids] *= k
        boxes = ids[m.geom_type[ids] == mujoco.mjtGeom.mjGEOM_BOX]
        m.geom_size[boxes] = np.maximum(m.geom_size[boxes], 0.1 * k * self.vehicle_radius)
        goal_r = min(w.world_config.goal_radius, 0.35 * self.vehicle_scale * self.vehicle_radius)
        m.geom_size[self._goal_geoms, 0] = goal_r
        self.camera.lookat[:] = self.centre
        self.camera.distance = self.distance
        self.camera.elevation = self.elevation
        self.camera.azimuth = self.azimuth_at(0.0)
        self._follow = None
        self._light(m)

    def _light(self, m: mujoco.MjModel) -> None:
        """A high sun slightly behind the camera's side, its shadow box fitted to the scene."""
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, self.width)
        m.vis.global_.offheight = max(m.vis.global_.offheight, self.height)
        m.vis.quality.offsamples = 4
        n = self.world.n
        m.vis.quality.numslices, m.vis.quality.numstacks = (16, 8) if n <= 200 else (10, 6)
        m.vis.headlight.ambient[:] = 0.3
        m.vis.headlight.diffuse[:] = 0.25
        m.vis.headlight.specular[:] = 0.0
        reach = self.distance + 3 * self.radius
        self.sky_radius = 2.5 * reach
        extent = max(float(m.stat.extent), 1e-6)
        m.vis.map.znear = max(0.05, 0.02 * self.distance) / extent
        m.vis.map.zfar = (2.0 * self.sky_radius + 60.0) / extent
        m.vis.map.fogstart = (1 - SKY_DROP) * self.sky_radius / extent
        m.vis.map.fogend = 1.05 * self.sky_radius / extent
        m.vis.rgba.fog[:] = HAZE_RGBA
        floor = np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)
        m.geom_rgba[floor] = FLOOR_RGBA
        m.geom_size[floor, :2] = np.maximum(m.geom_size[floor, :2], 1.5 * self.sky_radius)
        if m.nlight:
            f, _, _ = _basis(self.face_azimuth, -60.0)
            sun = _unit(np.array([0.35 * f[0], 0.35 * f[1], -1.0]))
            m.light_dir[0] = sun
            m.light_pos[0] = self.centre - 40.0 * sun
            m.light_castshadow[0] = self.shadows
            m.light_diffuse[0] = 0.5
            m.light_specular[0] = 0.1
            m.vis.map.shadowclip = 1.3 * self.radius / extent
            m.vis.quality.shadowsize = 2048

    @staticmethod
    def _face(goals: np.ndarray) -> tuple[float, str | None]:
        """(azimuth facing the formation, "vertical" / "horizontal" / None): a planar
        formation is faced along its normal, from the side where its drawing reads."""
        if len(goals) < 3:
            return 90.0, None
        centred = goals - goals.mean(0)
        _, s, vt = np.linalg.svd(centred, full_matrices=False)
        if s[0] <= 0 or s[-1] / s[0] > PLANAR:
            return 90.0, None
        normal = vt[-1]
        if abs(normal[2]) > 0.7:
            return 90.0, "horizontal"
        if normal[1] < 0 or (abs(normal[1]) < 1e-9 and normal[0] < 0):
            normal = -normal
        return math.degrees(math.atan2(normal[1], normal[0])), "vertical"

    def _azimuths(self) -> list[float]:
        if self.camera_mode == "orbit":
            if self.planar == "vertical":
                return [self.face_azimuth + d for d in np.linspace(-ORBIT_SWING_DEG,
                                                                   ORBIT_SWING_DEG, 9)]
            return list(np.linspace(0, 360, 25))
        return [self.azimuth_at(0.0)]

    def azimuth_at(self, t: float) -> float:
        """The camera's azimuth (degrees) at simulated time t."""
        if self.camera_mode == "top":
            return 90.0
        if self.camera_mode == "orbit":
            if self.planar == "vertical":
                swing = math.sin(2 * math.pi * t / ORBIT_PERIOD_S)
                return self.face_azimuth + ORBIT_SWING_DEG * swing
            return (self.face_azimuth + 45.0 + ORBIT_DEG_PER_S * t) % 360.0
        return self.face_azimuth if self.planar == "vertical" else self.face_azimuth + 30.0

    def _track(self) -> None:
        """follow: ease the view towards the flying vehicles' centre and spread."""
        w = self.world
        alive = ~w.crashed_mask[0]
        pts = (w.positions[0] + w.scene.arena_offsets[0])[alive]
        if len(pts) == 0:
            return
        aspect, band = self.width / self.height, self._band_fraction()
        centre, dist = fit_view(pts, (pts.min(0) + pts.max(0)) / 2, self.camera.azimuth,
                                self.elevation, float(self.model.vis.global_.fovy), aspect,
                                1 - 2 * band)
        dist *= 1.1
        dist = max(dist, 6.0 * self.vehicle_scale * self.vehicle_radius + 2.0)
        if self._follow is None:
            self._follow = (centre, dist)
        c0, d0 = self._follow
        self._follow = (c0 + 0.25 * (centre - c0), d0 + 0.25 * (dist - d0))
        self.camera.lookat[:], self.camera.distance = self._follow

    # Drawing --------------------------------------------------------------------------------
    def coverage(self) -> np.ndarray:
        """(N,) bool: goals with a flying (not crashed) vehicle within goal_radius."""
        w = self.world
        alive = np.where(w.crashed_mask[0][:, None], 1e6, w.positions[0])
        return disk_render._covered(alive, w.goals[0], w.world_config.goal_radius)

    def _sync(self, covered: np.ndarray) -> None:
        m, d, src = self.model, self._data, self.world.data
        d.qpos[:] = src.qpos
        d.mocap_pos[:] = src.mocap_pos
        d.mocap_quat[:] = src.mocap_quat
        m.geom_rgba[self._goal_geoms] = np.where(covered[:, None], GOAL_COVERED, GOAL_UNCOVERED)
        ids = self._all_vehicle_geoms
        crashed = self.world.crashed_mask[0][self._owner[ids]]
        m.geom_rgba[ids] = np.where(crashed[:, None], CRASHED_RGBA, self._base_rgba[ids])
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)

    def _update_scene(self, t: float) -> mujoco.MjvScene:
        if self.camera_mode == "follow":
            self._track()
        self.camera.azimuth = self.azimuth_at(t)
        self._renderer.update_scene(self._data, self.camera, scene_option=self.option)
        scene = self._renderer.scene
        scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.shadows
        scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        scene.flags[mujoco.mjtRndFlag.mjRND_FOG] = True
        return scene

    def _add_sky(self, scene: mujoco.MjvScene) -> None:
        """A dome around the camera, mirrored (negative size) so its inside faces the camera
        and back-face culling stays on for the whole scene. Its centre sits
        below the camera, so the horizon is farther than the zenith and the fog (which
        starts beyond the scene) pales it: a sky from pale at the horizon to blue above."""
        if scene.ngeom >= scene.maxgeom:
            return
        head = np.mean([scene.camera[k].pos for k in range(2)], axis=0)
        g = scene.geoms[scene.ngeom]
        r = self.sky_radius
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([-r, r, r]),
                            head - [0.0, 0.0, SKY_DROP * r],
                            np.eye(3).ravel(), np.array(SKY_RGBA, dtype=np.float32))
        g.emission = 0.3
        g.castshadow = 0
        g.category = mujoco.mjtCatBit.mjCAT_DECOR
        g.segid = -1
        scene.ngeom += 1

    def render(self) -> np.ndarray:
        """The current state of episode 0 as a fresh (H, W, 3) uint8 frame."""
        if self._renderer is None:
            raise RuntimeError("QuadrotorRenderer.render called after close()")
        w = self.world
        t = float(w.steps[0]) * w.world_config.control_timestep
        covered = self.coverage()
        self._sync(covered)
        self._add_sky(self._update_scene(t))
        frame = self._renderer.render()
        if self.caption:
            frame = self._draw_caption(frame, t, int(covered.sum()))
        return frame

    def vehicle_pixels(self) -> np.ndarray:
        """(N,) pixels showing each vehicle in the current frame, below the caption band
        (a segmentation pass: what a viewer actually sees of each one)."""
        t = float(self.world.steps[0]) * self.world.world_config.control_timestep
        self._sync(self.coverage())
        self._update_scene(t)
        self._renderer.enable_segmentation_rendering()
        try:
            seg = self._renderer.render()
        finally:
            self._renderer.disable_segmentation_rendering()
        ids, kinds = seg[..., 0], seg[..., 1]
        band = self._band_height() if self.caption else 0
        ids, kinds = ids[band:], kinds[band:]
        geom = (kinds == mujoco.mjtObj.mjOBJ_GEOM) & (ids >= 0)
        owner = self._owner[ids[geom]]
        return np.bincount(owner[owner >= 0], minlength=self.world.n)

    # Caption --------------------------------------------------------------------------------
    def _status(self, t: float, k: int) -> str:
        n = self.world.n
        crashed = int(self.world.crashed_mask[0].sum())
        text = (f"N={n}   t={t:5.1f} s   covered {k}/{n} ({100 * k / n:.0f}%)   "
                f"crashed {crashed}")
        return text + (f"   vehicles x{self.vehicle_scale:.1f}"
                       if self.vehicle_scale > 1.05 else "")

    def _caption_font(self) -> tuple[int, Any]:
        """Font about 1/32 of the height, shrunk until the widest line fits."""
        self.vehicle_scale = 10.0
        widest = max(self.title, self._status(9999.9, self.world.n), key=len)
        size = max(10, round(self.height / 32))
        while True:
            font = disk_render._load_font(size)
            if font.getlength(widest) <= self.width - size or size <= 6:
                return size, font
            size -= 1

    def _band_height(self) -> int:
        return int(2.9 * self._font_size) if self.caption else 0

    def _band_fraction(self) -> float:
        return min(0.3, self._band_height() / self.height)

    def _draw_caption(self, frame: np.ndarray, t: float, k: int) -> np.ndarray:
        from PIL import Image, ImageDraw

        size, band = self._font_size, self._band_height()
        frame = frame.copy()
        frame[:band] = (frame[:band] * 0.25 + np.array([20, 24, 32]) * 0.75).astype(np.uint8)
        img = Image.fromarray(frame)
        draw = ImageDraw.Draw(img)
        pad = int(0.4 * size)
        draw.text((pad, pad), self.title, font=self._font, fill=(255, 255, 255))
        draw.text((pad, pad + int(1.3 * size)), self._status(t, k), font=self._font,
                  fill=(225, 230, 240))
        return np.asarray(img)

    def close(self) -> None:
        """Free the GL context; idempotent."""
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> QuadrotorRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _typical_spacing(points: np.ndarray) -> float:
    """Median distance from a point to its nearest neighbour (inf for a single point)."""
    if len(points) < 2:
        return math.inf
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(points).query(points, k=2)
    return float(np.median(dist[:, 1]))


def quadrotor_video(world: QuadrotorWorld, controller: Any, out_path: str | os.PathLike[str],
                    steps: int | None = None, stride: int = 2, width: int = 480,
                    height: int = 480, fps: float | None = None, title: str | None = None,
                    hold_covered: int | None = 20, still_path: str | os.PathLike[str] | None = None,
                    progress: bool = True, *, camera: str = "orbit", caption: bool = True,
                    shadows: bool = True,
                    frame_callback: Callable[[int, np.ndarray], None] | None = None
                    ) -> dict[str, Any]:
    """Fly episode 0 from hand-over (call `world.reset()` first: it runs the take-off) and
    write it as mp4/GIF; stops `hold_covered` control steps after full coverage.
    `frame_callback(index, frame)` sees every frame. Returns path, frames, steps, coverage,
    crashed, fps, seconds (wall), ms_per_frame (rendering only) and still."""
    from tqdm.auto import tqdm

    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise ValueError(f"stride must be an integer >= 1, got {stride!r}")
    wc = world.world_config
    steps = wc.episode_steps if steps is None else steps
    fps = 1.0 / (wc.control_timestep * stride) if fps is None else float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be > 0, got {fps!r}")
    obs = world.observation if world.observation else world.reset()
    start = time.perf_counter()
    writer = disk_render._Writer(Path(out_path), fps)
    frames, held, last, info, render_s = 0, 0, None, {}, 0.0
    with QuadrotorRenderer(world, width, height, camera=camera, caption=caption, title=title,
                           shadows=shadows) as renderer:
        def emit() -> None:
            nonlocal frames, last, render_s
            t0 = time.perf_counter()
            last = renderer.render()
            render_s += time.perf_counter() - t0
            writer.append(last)
            if frame_callback is not None:
                frame_callback(frames, last)
            frames += 1

        try:
            emit()
            for k in tqdm(range(1, steps + 1), desc=f"render {Path(out_path).name}",
                          unit="step", disable=not progress, leave=False):
                r = world.step(controller(obs, world))
                obs, info = r.observation, r.info
                held = held + 1 if bool(info["all_covered"][0]) else 0
                done = bool(r.done[0]) or (hold_covered is not None and held >= hold_covered)
                if k % stride == 0 or k == steps or done:
                    emit()
                if done:
                    break
        finally:
            writer.close()
        coverage = float(info["coverage"][0]) if "coverage" in info else float(
            renderer.coverage().mean())
    if still_path is not None and last is not None:
        import imageio.v3 as iio3

        Path(still_path).parent.mkdir(parents=True, exist_ok=True)
        iio3.imwrite(still_path, last)
    return {"path": str(out_path), "frames": frames, "steps": int(world.steps[0]),
            "coverage": coverage, "crashed": int(world.crashed_mask[0].sum()), "fps": fps,
            "width": width, "height": height, "seconds": time.perf_counter() - start,
            "ms_per_frame": 1000.0 * render_s / max(frames, 1),
            "still": None if still_path is None else str(still_path)}


def render_task(task: str, out_path: str | os.PathLike[str], *,
                policy: str | os.PathLike[str] | None = None, n_robots: int | None = None,
                goals: dict[str, Any] | None = None, seed: int = 0, steps: int | None = None,
                stride: int = 2, fps: float | None = None, width: int = 480,
                height: int = 480, camera: str = "orbit", caption: bool = True,
                still_path: str | os.PathLike[str] | None = None, progress: bool = True,
                hold_covered: int | None = 20,
                frame_callback: Callable[[int, np.ndarray], None] | None = None
                ) -> dict[str, Any]:
    """Fly `quadrotors/task` with a policy (default the shipped 3-D one) behind the 3-D ORCA
    layer (a quadrotor that touches another one crashes) and write the video; `goals`
    replaces the task's goal formation (a formation table), `steps` its episode length."""
    from gpg_mujoco.controllers import policy_controller
    from gpg_mujoco.demo import QUAD_POLICY
    from gpg_mujoco.gpg.policy import load_policy
    from gpg_mujoco.quadrotor.orca3d import SWARM_ORCA, ORCA3DFilter
    from gpg_mujoco.suite.quadrotors import task_config
    from gpg_mujoco.tasks import sensing_of

    if camera not in CAMERAS:
        raise ValueError(f"--camera must be one of {', '.join(CAMERAS)}, got {camera!r}")
    path = disk_render.resolve_policy_path(QUAD_POLICY if policy is None else policy)
    net, ckpt = load_policy(path)
    net.eval()
    overrides: dict[str, Any] = dict(sensing_of(ckpt["metadata"]))
    for key, value in (("n_robots", n_robots), ("episode_steps", steps), ("goals", goals)):
        if value is not None:
            overrides[key] = value
    world = QuadrotorWorld(task_config(task, **overrides), seed=seed)
    world.reset()                                       # scripted take-off
    controller = ORCA3DFilter(policy_controller(net), **SWARM_ORCA)
    word = f" \"{goals['text']}\"" if goals and "text" in goals else ""
    title = f"quadrotors/{task}{word}  GPG + ORCA-3D ({path.parent.name})"
    info = quadrotor_video(world, controller, out_path, stride=stride, width=width,
                           height=height, fps=fps, title=title, hold_covered=hold_covered,
                           still_path=still_path, progress=progress, camera=camera,
                           caption=caption, frame_callback=frame_callback)
    info["task"], info["n_robots"] = f"quadrotors/{task}", world.n
    return info
