"""Offscreen rendering of disk-robot worlds to frames, mp4 and GIF (and the `render` verb).

`DiskRenderer` wraps one `mujoco.Renderer` for a whole video. It renders a *private copy* of the
world's compiled model (the world's own model is cached and shared between worlds, so it is
never touched) with a private MjData into which the world writes the episode's state: on that
copy it places and colours each goal by whether a robot covers it, sizes the offscreen buffer
to the frame and lightens the scene for software rendering. The camera looks straight down and
frames the robots, goals and obstacles of one episode at its start; the caption (task, N,
simulated time, coverage) is drawn into the pixels with Pillow (a dependency of matplotlib).

Frame sizes must be multiples of 16 (libx264 with yuv420p wants even sizes and ffmpeg's macro
blocks are 16 px): other sizes are refused with a ValueError naming the nearest valid ones,
never silently rounded, so the video has exactly the size asked for.

`rollout_video` runs a controller `(observation, world) -> actions (B, N, 2)` in a world and
writes an mp4 (libx264, yuv420p) or a GIF, chosen by the file extension. `method_controller` and
`policy_controller` build the controllers the `render` verb offers.

Rendering runs headless with `MUJOCO_GL=egl` (the package's default; Mesa llvmpipe on CPU-only
machines). Software rendering costs ~40-100 ms per 480x480 frame for 100 robots.
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from scipy.spatial import cKDTree

from gpg_mujoco.controllers import Controller
from gpg_mujoco.sim.scene import ROBOT_RGBA
from gpg_mujoco.sim.world import DiskWorld

__all__ = [
    "GOAL_COVERED_RGBA",
    "GOAL_UNCOVERED_RGBA",
    "DiskRenderer",
    "RenderBackendError",
    "check_frame_size",
    "method_controller",
    "policy_controller",
    "rollout_video",
]


# Opaque colours (transparency costs a second, depth-sorted pass in software GL).
GOAL_UNCOVERED_RGBA = (0.98, 0.55, 0.35, 1.0)   # the scene's orange goal, made opaque
GOAL_COVERED_RGBA = (0.25, 0.78, 0.35, 1.0)     # green: a robot is within goal_radius
ROBOT_DRAW_RGBA = ROBOT_RGBA
TRAIL_SEGMENT_BUDGET = 20_000   # trail segments per frame, shared by all robots
MAX_FRAME_SIDE = 4096
# Camera rigs of the `render` verb. Quadrotors have all of them (quadrotor/render.py); disks,
# which live on a plane seen from above, have top and follow.
CAMERAS = ("orbit", "front", "top", "follow")
DISK_CAMERAS = ("top", "follow")
_BAND_LINES = 2                 # caption lines


class RenderBackendError(RuntimeError):
    """No OpenGL backend could create an offscreen context."""


def check_frame_size(width: int, height: int) -> tuple[int, int]:
    """Validate a frame size: positive multiples of 16, at most MAX_FRAME_SIDE; else ValueError."""
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer):
            raise ValueError(f"frame {name} must be an integer, got {v!r}")
        if not 16 <= v <= MAX_FRAME_SIDE or v % 16:
            lo, hi = max(16, v // 16 * 16), max(16, -(-v // 16) * 16)
            hint = f"; use {lo}" + (f" or {hi}" if hi != lo else "") if v > 0 else ""
            raise ValueError(
                f"frame {name} must be a multiple of 16 between 16 and {MAX_FRAME_SIDE} "
                f"(libx264/yuv420p and ffmpeg macro blocks), got {v}{hint}")
    return int(width), int(height)


def _backend_at_import() -> str | None:
    """The MUJOCO_GL value mujoco saw when it was first imported (it fixes the backend)."""
    try:
        from mujoco.rendering.classic import gl_context
    except ImportError:  # pragma: no cover - other mujoco layouts
        return None
    value = getattr(gl_context, "_MUJOCO_GL", None)
    return value if isinstance(value, str) else None


def _backend_error(exc: BaseException) -> RenderBackendError:
    backend = os.environ.get("MUJOCO_GL", "<unset>")
    used = _backend_at_import()
    late = ""
    if used is not None and used != backend.lower().strip():
        late = (f" Note: mujoco was first imported with MUJOCO_GL={used or '<unset>'} (so it "
                f"uses {used or 'glfw'}): import gpg_mujoco, or set MUJOCO_GL, before mujoco.")
    return RenderBackendError(
        f"could not create an offscreen OpenGL context with MUJOCO_GL={backend} "
        f"({type(exc).__name__}: {exc}).{late} Headless rendering needs Mesa's EGL: install "
        "libegl-mesa0 and libgl1-mesa-dri (apt) and use MUJOCO_GL=egl, or install libosmesa6 "
        "and set MUJOCO_GL=osmesa (set it before importing mujoco; note that osmesa without "
        "libosmesa6 breaks `import mujoco` itself). On a desktop with a display, "
        "MUJOCO_GL=glfw also works.")


def _load_font(size: int) -> Any:
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)   # Pillow >= 10.1 with FreeType
    except (TypeError, OSError, ImportError):       # pragma: no cover - old or minimal Pillow
        return ImageFont.load_default()


def _covered(positions: np.ndarray, goals: np.ndarray, radius: float) -> np.ndarray:
    """(N,) bool: goal j has a robot within `radius` (the world's coverage rule)."""
    if len(positions) == 0:
        return np.zeros(len(goals), dtype=bool)
    dist, _ = cKDTree(positions).query(goals, k=1)
    return dist <= radius


class DiskRenderer:
    """Top-down frames of one episode of a `DiskWorld`; reuse one renderer for a whole video.

    width, height: frame size in pixels, multiples of 16 (others raise ValueError).
    episode:       which arena of a batched world `render()` shows by default.
    trails:        draw each robot's recent path (`trail_length` rendered frames, fading).
    caption:       draw title, N, simulated time and coverage into the top of the frame.
    shadows:       MuJoCo shadows (about 3x slower in software GL).
    title:         caption title; defaults to the world's dynamics.
    camera:        "top" (the whole episode from above) or "follow" (eases towards the
                   robots alone, at the zoom "top" starts with or closer).

    The camera is framed on the robots, goals and obstacles of the episode when it is first
    rendered and again whenever that episode is back at step 0 (after a reset); `reframe()`
    forces it. Frames are fresh (H, W, 3) uint8 arrays.
    """

    def __init__(self, world: DiskWorld, width: int = 640, height: int = 640, episode: int = 0,
                 trails: bool = False, caption: bool = True, shadows: bool = False,
                 title: str | None = None, trail_length: int = 40,
                 min_marker_px: float = 1.5, camera: str = "top") -> None:
        self.width, self.height = check_frame_size(width, height)
        if camera not in DISK_CAMERAS:
            raise ValueError(f"camera must be one of {', '.join(DISK_CAMERAS)} for disks "
                             f"(seen from above), got {camera!r}")
        self.camera_mode = camera
        self.world = world
        self.config = world.config
        self.layout = world.scene
        self.episode = 0
        self.episode = self._check_episode(episode)
        self.trails = bool(trails)
        self.caption = bool(caption)
        self.shadows = bool(shadows)
        self.title = title if title is not None else self.config.dynamics
        self.min_marker_px = float(min_marker_px)
        self.marker_scale = 1.0
        n = self.config.n_robots
        # Trail samples per robot so that all trail segments fit the budget.
        self.trail_length = max(2, min(int(trail_length), 1 + TRAIL_SEGMENT_BUDGET // n))
        self._trail: list[np.ndarray] = []
        self._trail_step = -1

        self.model = self._private_model()
        self._base_size = self.model.geom_size.copy()
        # Every model geom can be visible at once (the scene never culls), plus trails and a
        # margin for MuJoCo's own decorations: nothing is dropped, even for 10,000 robots.
        self.max_geom = self.model.ngeom + (self.trail_length - 1) * n * self.trails + 256
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.option = mujoco.MjvOption()
        self._framed_episode: int | None = None
        self._data = mujoco.MjData(self.model)
        self._font_size, self._font = self._caption_font() if self.caption else (0, None)
        try:
            self._renderer = mujoco.Renderer(self.model, self.height, self.width,
                                             max_geom=self.max_geom)
        except Exception as exc:  # EGL/OSMesa missing, no device, bad driver ...
            raise _backend_error(exc) from exc

    # Setup ---------------------------------------------------------------------------
    def _check_episode(self, episode: int | None) -> int:
        e = self.episode if episode is None else episode
        if isinstance(e, bool) or not isinstance(e, int | np.integer) or not (
                0 <= e < self.world.batch_size):
            raise ValueError(f"episode must be an integer in [0, {self.world.batch_size - 1}], "
                             f"got {e!r}")
        return int(e)

    def _private_model(self) -> mujoco.MjModel:
        m = copy.deepcopy(self.world.model)
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, self.width)
        m.vis.global_.offheight = max(m.vis.global_.offheight, self.height)
        # Fewer triangles per sphere for big swarms: a robot is a few pixels wide there.
        n = self.config.n_robots
        m.vis.quality.numslices, m.vis.quality.numstacks = (
            (24, 12) if n <= 300 else (16, 8) if n <= 3000 else (12, 6))
        m.vis.quality.offsamples = 4 if n <= 3000 else 2
        # Soft, mostly ambient light so colours read as their RGB on a top-down view.
        m.vis.headlight.ambient[:] = 0.3
        m.vis.headlight.diffuse[:] = 0.2
        m.vis.headlight.specular[:] = 0.0
        if m.nlight:
            m.light_diffuse[:] = 0.45
            m.light_specular[:] = 0.08
        m.geom_rgba[self.layout.robot_geoms] = ROBOT_DRAW_RGBA
        m.geom_rgba[self.layout.goal_geoms] = GOAL_UNCOVERED_RGBA
        return m

    # Camera --------------------------------------------------------------------------
    def _band_fraction(self) -> float:
        if not self.caption:
            return 0.0
        return min(0.3, self._band_height() / self.height)

    def _caption_font(self) -> tuple[int, Any]:
        """Font size ~1/32 of the height, shrunk until the widest status line fits."""
        n = self.config.n_robots
        widest = max(self._title_line(10.0), self._status(n, 9999.99, n), key=len)
        size = max(10, round(self.height / 32))
        while True:
            font = _load_font(size)
            fits = font.getlength(widest) <= self.width - size
            if fits or size <= 6:
                return size, font
            size -= 1

    def _status(self, n: int, t: float, k: int) -> str:
        pct = f"{100 * k / n:.0f}" if n <= 200 else f"{100 * k / n:.1f}"
        return f"N={n}   t={t:.2f} s   covered {k}/{n} ({pct}%)"

    def _title_line(self, scale: float | None = None) -> str:
        scale = self.marker_scale if scale is None else scale
        return self.title + (f"   (markers x{scale:.1f})" if scale > 1.0 else "")

    def _band_height(self) -> int:
        size = self._font_size
        return int(_BAND_LINES * 1.3 * size + 0.8 * size)

    def reframe(self, episode: int | None = None) -> None:
        """Frame the camera on the episode's robots, goals and obstacles.

        2-D worlds are seen straight down (image right = +x, up = +y); 3-D worlds from above
        at an angle, the whole bounding sphere in view.
        """
        e = self._check_episode(episode)
        w, cfg = self.world, self.config
        pts = [w.positions[e], w.goals[e]]
        if cfg.n_obstacles:
            pts.append(w.obstacles[e])
        pts = np.concatenate(pts)
        centre, distance = self._view(pts)
        finite = pts[np.isfinite(pts).all(axis=1)]
        self._follow_size = float(np.ptp(finite, axis=0).max()) if len(finite) else 1.0
        d = getattr(w, "dim", 2)
        tan = math.tan(math.radians(self.model.vis.global_.fovy) / 2)
        if d == 2:
            self.camera.elevation, self.camera.azimuth = -90.0, 90.0
            near, far = 0.25 * distance, 4.0 * distance         # tight: no z-fighting of goals
            self._scale_markers(e, cfg.robot_radius * self.height / (2 * distance * tan))
        else:
            self.camera.elevation, self.camera.azimuth = -50.0, 120.0
            near, far = 0.05 * distance, 3.0 * distance
        self.camera.lookat[:] = centre
        self.camera.distance = distance
        extent = max(self.model.stat.extent, 1e-6)
        self.model.vis.map.znear = near / extent
        self.model.vis.map.zfar = far / extent
        self._framed_episode = e
        self._trail = []
        self._trail_step = -1

    def _view(self, pts: np.ndarray, min_size: float = 0.0) -> tuple[np.ndarray, float]:
        """(look-at point, distance) that shows all `pts` below the caption band."""
        cfg = self.config
        d = getattr(self.world, "dim", 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts) == 0:
            pts = np.zeros((1, d))
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = max(cfg.goal_radius, cfg.robot_radius, cfg.obstacle_radius * (cfg.n_obstacles > 0))
        size = np.maximum(hi - lo, max(4 * pad, min_size))
        half = size / 2 * 1.06 + 2 * pad + 0.02 * size.max()     # margin around the content
        band = self._band_fraction()
        tan = math.tan(math.radians(self.model.vis.global_.fovy) / 2)
        aspect = self.width / self.height
        centre = np.zeros(3)
        centre[:d] = (lo + hi) / 2
        if d == 2:
            view_h = 2 * half[1] / (1 - band)                   # content sits below the caption
            distance = max(view_h / 2 / tan, half[0] / (tan * aspect))
            centre[1] += band * view_h / 2
        else:
            radius = float(np.linalg.norm(half))
            distance = radius / math.sin(math.atan(tan * min(1.0, aspect) * (1 - band)))
        return centre, distance

    def _follow(self, e: int) -> None:
        """camera "follow": ease the view towards the robots alone (markers keep their size)."""
        start = self._follow_size
        centre, distance = self._view(self.world.positions[e], min_size=0.25 * start)
        ease = 0.5
        self.camera.lookat[:] += ease * (centre - np.asarray(self.camera.lookat))
        self.camera.distance += ease * (distance - self.camera.distance)

    def _scale_markers(self, e: int, radius_px: float) -> None:
        """Enlarge robot and goal markers whose robots would be under min_marker_px in radius.

        Huge swarms seen whole put a robot below one pixel; the caption then says "markers
        xK" so the picture is never mistaken for true scale.
        """
        scale = max(1.0, self.min_marker_px / max(radius_px, 1e-9))
        ids = np.concatenate([self.layout.robot_geoms, self.layout.goal_geoms])
        self.model.geom_size[ids, 0] = self._base_size[ids, 0] * scale
        self.marker_scale = scale

    # Drawing -------------------------------------------------------------------------
    def coverage(self, episode: int | None = None) -> np.ndarray:
        """(N,) bool: which goals of the episode are covered now."""
        e = self._check_episode(episode)
        return _covered(self.world.positions[e], self.world.goals[e], self.config.goal_radius)

    def _set_flags(self) -> None:
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.shadows
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False

    def _add_trails(self, e: int) -> None:
        step = int(self.world.steps[e])
        if step != self._trail_step:
            self._trail.append(self.world.positions[e])
            self._trail = self._trail[-self.trail_length:]
            self._trail_step = step
        if len(self._trail) < 2:
            return
        scene = self._renderer.scene
        d = self._trail[0].shape[1]
        hist = np.zeros((len(self._trail), self._trail[0].shape[0], 3))
        hist[..., :d] = np.stack(self._trail)                   # (L, N, 3)
        if d == 2:
            hist[..., 2] = 0.001                                # on the floor, under the goals
        floor = np.array([0.93, 0.93, 0.9])
        robot = np.array(ROBOT_DRAW_RGBA[:3])
        width = max(1.0, self.height / 240)
        count = len(hist) - 1
        for k in range(count):
            fade = (k + 1) / count                               # old segments fade out
            rgba = np.append(floor + (robot - floor) * (0.25 + 0.6 * fade), 1.0).astype(
                np.float32)
            a, b = hist[k], hist[k + 1]
            moved = np.flatnonzero(np.abs(b - a).sum(axis=1) > 1e-4)
            for i in moved:
                if scene.ngeom >= scene.maxgeom:
                    return
                g = scene.geoms[scene.ngeom]
                mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3),
                                    np.zeros(9), rgba)
                mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, width, a[i], b[i])
                scene.ngeom += 1

    def _draw_caption(self, frame: np.ndarray, e: int, covered: np.ndarray) -> np.ndarray:
        from PIL import Image, ImageDraw

        band = self._band_height()
        frame[:band] = (frame[:band] * 0.25 + np.array([20, 24, 32]) * 0.75).astype(np.uint8)
        img = Image.fromarray(frame)
        draw = ImageDraw.Draw(img)
        size = self._font_size
        pad = int(0.4 * size)
        n = self.config.n_robots
        t = float(self.world.steps[e]) * self.config.control_timestep
        k = int(covered.sum())
        title = self._title_line()
        draw.text((pad, pad), title, font=self._font, fill=(255, 255, 255))
        draw.text((pad, pad + int(1.3 * size)), self._status(n, t, k), font=self._font,
                  fill=(225, 230, 240))
        # Legend (robot, goal, covered goal), right-aligned on whichever line has room.
        items = (("robot", ROBOT_DRAW_RGBA), ("goal", GOAL_UNCOVERED_RGBA),
                 ("covered", GOAL_COVERED_RGBA))
        r = max(3, size // 3)
        widths = [draw.textlength(label, font=self._font) for label, _ in items]
        total = sum(widths) + len(items) * (2 * r + 4) + (len(items) - 1) * pad
        status = self._status(n, 9999.99, n)
        for line, text in ((1, status), (0, title)):
            y = pad + line * int(1.3 * size)
            x = self.width - pad - total
            if x < pad + draw.textlength(text, font=self._font) + size:
                continue
            cy = y + size // 2 + 1
            for (label, rgba), tw in zip(items, widths, strict=True):
                draw.ellipse((x, cy - r, x + 2 * r, cy + r),
                             fill=tuple(int(255 * c) for c in rgba[:3]))
                x += 2 * r + 4
                draw.text((x, y), label, font=self._font, fill=(225, 230, 240))
                x += tw + pad
            break
        return np.asarray(img)

    def render(self, episode: int | None = None) -> np.ndarray:
        """The current state of `episode` (default: the renderer's) as (H, W, 3) uint8."""
        if self._renderer is None:
            raise RuntimeError("DiskRenderer.render called after close()")
        e = self._check_episode(episode)
        if self._framed_episode != e or self.world.steps[e] == 0 and self._trail_step != 0:
            self.reframe(e)
        elif self.camera_mode == "follow":
            self._follow(e)
        covered = self.coverage(e)
        rgba = np.where(covered[:, None], GOAL_COVERED_RGBA, GOAL_UNCOVERED_RGBA)
        if getattr(self.world, "dim", 2) == 3:
            rgba[:, 3] = 0.35                  # goals are spheres robots fly into: see-through
        goal_ids = self.layout.goal_geoms
        self.model.geom_rgba[goal_ids] = rgba
        self.model.geom_pos[goal_ids, :self.world.goals.shape[2]] = self.world.goals[e]
        # Body, light and camera poses of the episode's state; no collisions.
        m, d = self.model, self.world.load_state(e, self._data)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_camlight(m, d)
        self._renderer.update_scene(d, self.camera, scene_option=self.option)
        self._set_flags()
        if self.trails:
            self._add_trails(e)
        else:
            self._trail_step = int(self.world.steps[e])
        frame = self._renderer.render()
        if self.caption:
            frame = self._draw_caption(frame, e, covered)
        return frame

    @property
    def scene(self) -> mujoco.MjvScene:
        """The MuJoCo scene of the last frame (geoms, camera)."""
        return self._renderer.scene

    def close(self) -> None:
        """Free the GL context; idempotent."""
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> DiskRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------------------------
# Controllers
# --------------------------------------------------------------------------------------------

METHODS = ("capt", "greedy", "hungarian")


def method_controller(world: DiskWorld, method: str) -> Controller:
    """A baseline controller by name, the same object `gpg-mujoco evaluate` judges.

    capt plans once per episode at its reset (squared-distance assignment, one shared time
    scaling; cubic profile for point masses); greedy / hungarian are the experts.
    """
    from gpg_mujoco.controllers import make_controller

    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {METHODS}")
    del world  # controllers read the world they are called with
    return make_controller(method)


def resolve_policy_path(path: str | os.PathLike[str]) -> Path:
    """A policy file, a directory holding `policy.pt`, or a shipped policy's name."""
    p = Path(path)
    if p.is_dir():
        p = p / "policy.pt"
    if not p.exists():
        if p.name == str(path):   # a bare name: look among the shipped policies
            from gpg_mujoco.resources import shipped_policy

            return shipped_policy(str(path))
        raise FileNotFoundError(f"no policy checkpoint at {p}")
    return p


def policy_controller(path: str | os.PathLike[str], world: DiskWorld) -> Controller:
    """Deterministic (mean) actions of a saved policy; checks its observation layout."""
    from gpg_mujoco import controllers
    from gpg_mujoco.gpg.policy import load_policy

    policy, _ = load_policy(resolve_policy_path(path), expected_obs_dim=world.layout.size,
                            expected_layout=world.layout.to_dict())
    policy.eval()
    return controllers.policy_controller(policy, deterministic=True)


# --------------------------------------------------------------------------------------------
# Videos
# --------------------------------------------------------------------------------------------


class _Writer:
    """mp4 (streamed through ffmpeg, libx264 + yuv420p) or GIF (collected, written at close)."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.fps = path, fps
        self.kind = path.suffix.lower()
        if self.kind not in (".mp4", ".gif"):
            raise ValueError(f"video path must end in .mp4 or .gif, got {path}")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.frames: list[np.ndarray] = []
        self._ffmpeg = None
        if self.kind == ".mp4":
            import imageio.v2 as iio

            self._ffmpeg = iio.get_writer(path, format="FFMPEG", mode="I", fps=fps,
                                          codec="libx264", pixelformat="yuv420p", quality=7,
                                          macro_block_size=16, ffmpeg_log_level="error")

    def append(self, frame: np.ndarray) -> None:
        if self._ffmpeg is not None:
            self._ffmpeg.append_data(frame)
        else:
            self.frames.append(frame)

    def close(self) -> None:
        if self._ffmpeg is not None:
            self._ffmpeg.close()
        elif self.frames:
            import imageio.v3 as iio3

            iio3.imwrite(self.path, np.stack(self.frames), extension=".gif",
                         duration=1000.0 / self.fps, loop=0)


def rollout_video(world: DiskWorld, controller: Controller, steps: int | None = None,
                  out_path: str | os.PathLike[str] = "videos/rollout.mp4",
                  fps: float | None = None, stride: int = 1, width: int = 480,
                  height: int = 480, trails: bool = False, progress: bool = True, *,
                  episode: int = 0, title: str | None = None, caption: bool = True,
                  still_path: str | os.PathLike[str] | None = None,
                  frame_callback: Callable[[int, np.ndarray], None] | None = None,
                  hold_covered: int | None = None, camera: str = "top") -> dict[str, Any]:
    """Run `controller` for `steps` control steps and write the episode as mp4 or GIF.

    Starts from the world's current state (it resets the world only if it never was): call
    `world.reset()` first for a fresh episode. Frames are the start state, every `stride`-th
    step and the last step, so there are 1 + ceil(steps / stride). `fps` defaults to real time
    (1 / (control timestep * stride)). Stops early if the physics of `episode` blows up.
    `still_path` saves the last frame as an image; `frame_callback(index, frame)` sees every
    frame. `hold_covered`: stop once every goal has stayed covered that many control steps
    (a finished formation is not worth a minute of still video). Returns path, frames,
    coverage (final fraction of covered goals), steps, fps, seconds (wall) and ms_per_frame
    (rendering only).
    """
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise ValueError(f"stride must be an integer >= 1, got {stride!r}")
    cfg = world.config
    steps = cfg.episode_steps if steps is None else steps
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ValueError(f"steps must be an integer >= 0, got {steps!r}")
    if hold_covered is not None and (isinstance(hold_covered, bool) or
                                     not isinstance(hold_covered, int) or hold_covered < 1):
        raise ValueError(f"hold_covered must be None or an integer >= 1, got {hold_covered!r}")
    fps = 1.0 / (cfg.control_timestep * stride) if fps is None else float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be > 0, got {fps!r}")
    check_frame_size(width, height)
    path = Path(out_path)
    if path.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"video path must end in .mp4 or .gif, got {path}")
    obs = world.observation if world.observation else world.reset()

    from tqdm.auto import tqdm

    start = time.perf_counter()
    render_s = 0.0
    frames = 0
    last = None
    taken = 0
    held = 0
    with DiskRenderer(world, width, height, episode=episode, trails=trails, caption=caption,
                      title=title, camera=camera) as renderer:
        writer = _Writer(path, fps)
        try:
            def emit() -> None:
                nonlocal frames, last, render_s
                t = time.perf_counter()
                last = renderer.render()
                render_s += time.perf_counter() - t
                writer.append(last)
                if frame_callback is not None:
                    frame_callback(frames, last)
                frames += 1

            emit()
            with tqdm(total=steps, desc=f"render {path.name}", unit="step",
                      disable=not progress, leave=False) as bar:
                for k in range(1, steps + 1):
                    result = world.step(controller(obs, world))
                    obs = result.observation
                    taken = k
                    bar.update(1)
                    unstable = bool(result.info["physics_unstable"][episode])
                    full = float(result.info["coverage"][episode]) >= 1.0
                    held = held + 1 if full else 0
                    done = hold_covered is not None and held >= hold_covered
                    if k % stride == 0 or k == steps or unstable or done:
                        emit()
                    if unstable or done:
                        break
        finally:
            writer.close()
        coverage = float(renderer.coverage(episode).mean())
    if still_path is not None and last is not None:
        import imageio.v3 as iio3

        Path(still_path).parent.mkdir(parents=True, exist_ok=True)
        iio3.imwrite(still_path, last)
    return {"path": str(path), "frames": frames, "coverage": coverage, "steps": taken,
            "fps": fps, "width": width, "height": height,
            "seconds": time.perf_counter() - start,
            "ms_per_frame": 1000.0 * render_s / max(frames, 1),
            "collisions": int(world.episode_collisions[episode]),
            "still": None if still_path is None else str(still_path)}


# --------------------------------------------------------------------------------------------
# The `render` verb
# --------------------------------------------------------------------------------------------


def frame_size(text: str) -> tuple[int, int]:
    """An argparse type: WxH, each a multiple of 16 between 16 and MAX_FRAME_SIDE."""
    import argparse

    w, sep, h = text.lower().partition("x")
    if not (sep and w.strip().isdigit() and h.strip().isdigit()):
        raise argparse.ArgumentTypeError(
            f"must be WIDTHxHEIGHT, e.g. 480x480 (multiples of 16, 16 to {MAX_FRAME_SIDE}), "
            f"got {text!r}")
    try:
        return check_frame_size(int(w), int(h))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


frame_size.__name__ = "WxH"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from gpg_mujoco.cli import add_layout_arguments, int_at_least, number_above

    parser.add_argument("--task", default="disks/block_to_word",
                        help="domain/task (see `gpg-mujoco list`), default disks/block_to_word")
    who = parser.add_mutually_exclusive_group()
    who.add_argument("--policy", default=None,
                     help="policy checkpoint, a directory holding policy.pt, or a shipped "
                          "policy's name (quadrotors: default the shipped 3-D policy, flown "
                          "behind ORCA-3D)")
    who.add_argument("--method", choices=METHODS, default=None,
                     help="disks: baseline controller when no policy is given (default capt)")
    parser.add_argument("--n-robots", type=int_at_least(1), default=None,
                        help="override the task's N")
    parser.add_argument("--text", default=None, metavar="WORD",
                        help="the word to spell, on a task whose goals are a word "
                             "(disks/block_to_word, quadrotors/word_w): same spacing of goals")
    parser.add_argument("--seed", type=int_at_least(0), default=0)
    add_layout_arguments(parser, "disks: your own goals (.npy or .csv, N x 2): N robots on the "
                                 "task's dynamics, starting in a block below them, for a horizon "
                                 "scaled to the layout (as evaluate --goals)")
    parser.add_argument("--steps", type=int_at_least(0), default=None,
                        help="control steps (default: the task's episode length)")
    parser.add_argument("--stride", type=int_at_least(1), default=2,
                        help="render every K control steps")
    parser.add_argument("--fps", type=number_above(0), default=None, help="default: real time")
    parser.add_argument("--out", default=None,
                        help="output .mp4 or .gif (default videos/<task, or the --goals file's "
                             "name>_<method>.mp4)")
    parser.add_argument("--still", default=None, help="also save the last frame (.png)")
    parser.add_argument("--size", type=frame_size, default=(480, 480), metavar="WxH",
                        help="frame size, multiples of 16 (default 480x480)")
    parser.add_argument("--camera", choices=CAMERAS, default=None,
                        help="quadrotors: orbit (default; swings within 35 deg of a planar "
                             "formation's face), front, top or follow (tracks the fleet); "
                             "disks: top (default) or follow")
    parser.add_argument("--trails", action="store_true", help="disks: draw robot trails")
    parser.add_argument("--no-caption", action="store_true")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def text_goals(domain: str, task: str, text: str, n_robots: int | None = None
               ) -> dict[str, Any]:
    """The `goals` override that spells `text` on a word task, at the task's own spacing
    of goals (so a longer word is drawn larger, not denser); ValueError naming --text."""
    from gpg_mujoco.sim.formations import FormationSpec, sample_formation
    from gpg_mujoco.tasks import any_task_config, domain_tasks, sensing_world

    tables = domain_tasks(domain)
    goals = tables.get(task, {}).get("goals")
    if not isinstance(goals, dict) or goals.get("name") != "text":
        words = [f"{domain}/{t}" for t, table in tables.items()
                 if isinstance(table.get("goals"), dict) and table["goals"].get("name") == "text"]
        what = goals.get("name") if isinstance(goals, dict) else "its own"
        raise ValueError(f"--text needs a task whose goals spell a word ({', '.join(words)}); "
                         f"{domain}/{task} has {what} goals")
    own = sensing_world(any_task_config(f"{domain}/{task}"))
    wc = own if n_robots is None else own.replace(n_robots=n_robots)

    def draw(spec: dict[str, Any], n: int) -> np.ndarray:
        flat = {k: v for k, v in spec.items() if k != "center"}   # the shape, not its place
        return sample_formation(FormationSpec.from_dict(flat), n, rng=np.random.default_rng(0),
                                min_separation=wc.goal_separation,
                                default_scale=wc.default_scale)

    spec = {**{k: v for k, v in goals.items() if k != "letters"}, "text": text}
    try:
        if "spacing" not in goals and "height" not in goals:   # sized by scale: keep spacing
            pts = draw(goals, own.n_robots)
            spec = {k: v for k, v in spec.items() if k != "scale"}
            spec["spacing"] = float(cKDTree(pts).query(pts, k=2)[0][:, 1].min())
        draw(spec, wc.n_robots)
    except ValueError as exc:
        raise ValueError(f"--text {text!r}: {exc}") from None
    return spec


def _split_task(task: str) -> tuple[str, str]:
    domain, _, name = task.rpartition("/")
    return (domain or "disks"), name


def check_output_path(path: str | os.PathLike[str], option: str) -> None:
    """Refuse an output file that could not be written, before any frame is rendered: an mp4
    streams to ffmpeg and a GIF is written only at the end, so either would fail late."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{option} {path} is a directory; give a file name")
    folder = path.parent
    existing = next(p for p in (folder, *folder.parents) if p.exists())
    if not existing.is_dir():
        raise ValueError(f"{option} {path}: {existing} is a file, not a directory")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as e:
        raise ValueError(f"{option} {path}: cannot write into {folder} "
                         f"({e.strerror or e})") from None


def _check_outputs(args: argparse.Namespace) -> None:
    if args.out is not None and Path(args.out).suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"--out must end in .mp4 or .gif, got {args.out}")
    for option, path in (("--out", args.out), ("--still", args.still)):
        if path is not None:
            check_output_path(path, option)


def _report(info: dict[str, Any], outcome: str) -> None:
    print(f"wrote {info['path']}: {info['frames']} frames {info['width']}x{info['height']} "
          f"@ {info['fps']:.1f} fps, {info['steps']} steps, coverage "
          f"{100 * info['coverage']:.1f}%, {outcome}, {info['ms_per_frame']:.0f} ms/frame")
    if info["still"]:
        print(f"wrote {info['still']}")


def run(args: argparse.Namespace) -> int:
    domain, name = _split_task(args.task)
    if domain not in ("disks", "quadrotors"):
        raise ValueError(f"--task {args.task}: unknown domain {domain!r}; render draws disks "
                         f"and quadrotors tasks (see gpg-mujoco list)")
    if args.text is not None and args.goals is not None:
        raise ValueError("--text and --goals both set the goals; give one")
    _check_outputs(args)
    if domain == "quadrotors":
        return _run_quadrotors(args, name)
    return _run_disks(args, name)


def _run_quadrotors(args: argparse.Namespace, name: str) -> int:
    from gpg_mujoco.quadrotor.render import render_task

    for option, given in (("--method", args.method), ("--goals", args.goals),
                          ("--starts", args.starts), ("--trails", args.trails or None)):
        if given is not None:
            raise ValueError(f"{option}: quadrotor tasks fly a policy (--policy, default the "
                             f"shipped 3-D one) behind ORCA-3D on the task's goals; {option} is "
                             f"for disks tasks")
    width, height = args.size
    goals = None if args.text is None else text_goals("quadrotors", name, args.text,
                                                       args.n_robots)
    label = "gpg" if args.policy is None else Path(args.policy).stem
    out = args.out or f"videos/quadrotors_{name}_{label}.mp4"
    info = render_task(name, out, policy=args.policy, n_robots=args.n_robots, goals=goals,
                       seed=args.seed, steps=args.steps, stride=args.stride, fps=args.fps,
                       width=width, height=height, camera=args.camera or "orbit",
                       caption=not args.no_caption, still_path=args.still,
                       progress=not args.quiet)
    _report(info, f"{info['crashed']} crashed")
    return 0


def _run_disks(args: argparse.Namespace, name: str) -> int:
    from gpg_mujoco.cli import OwnLayout
    from gpg_mujoco.tasks import task_config

    camera = args.camera or "top"
    if camera not in DISK_CAMERAS:
        raise ValueError(f"--camera {camera}: disks tasks are drawn from above; choose "
                         f"{' or '.join(DISK_CAMERAS)} (orbit and front are for quadrotors)")
    overrides: dict[str, Any] = {} if args.n_robots is None else {"n_robots": args.n_robots}
    if args.text is not None:
        overrides["goals"] = text_goals("disks", name, args.text, args.n_robots)
    if args.policy is not None:  # the task must sense what the policy was trained on
        from gpg_mujoco.gpg.policy import load_policy
        from gpg_mujoco.tasks import sensing_of

        overrides.update(sensing_of(load_policy(resolve_policy_path(args.policy))[1]["metadata"]))
    config = task_config("disks", name, **overrides)
    own = OwnLayout.read(args.goals, args.starts)
    layouts: dict[str, Any] = {}
    if own is not None:
        config, starts = own.fit(config, task=args.task, n_robots=args.n_robots)
        layouts = {"goals": own.goals, "starts": starts}
    world = DiskWorld(config, batch_size=1, seed=args.seed, **layouts)
    world.reset()
    if args.policy is not None:
        controller = policy_controller(args.policy, world)
        label = Path(args.policy).stem if Path(args.policy).is_file() else Path(args.policy).name
    else:
        label = args.method or "capt"
        controller = method_controller(world, label)
    where = f"disks/{name}" if own is None else f"{own.name} (disks/{name})"
    out = args.out or f"videos/{name if own is None else own.name}_{label}.mp4"
    width, height = args.size
    info = rollout_video(world, controller, steps=args.steps, out_path=out, fps=args.fps,
                         stride=args.stride, width=width, height=height,
                         trails=args.trails, progress=not args.quiet,
                         title=f"{where}  [{label}]", caption=not args.no_caption,
                         still_path=args.still, camera=camera)
    _report(info, f"{info['collisions']} collisions")
    return 0
