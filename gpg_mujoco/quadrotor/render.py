"""Offscreen video of a quadrotor swarm: a slowly orbiting 3-D camera around the formation.

Goal spheres turn from orange to green as they are covered (see-through, so robots inside
them stay visible); the caption gives task, N, time, coverage and crashes. Shares the mp4 /
GIF writer and caption font with `gpg_mujoco.render` (the disks' top-down renderer), which
(the package itself sets MUJOCO_GL=egl before MuJoCo is imported).
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from gpg_mujoco import render as disk_render
from gpg_mujoco.quadrotor.world import QuadrotorWorld

GOAL_UNCOVERED = (1.0, 0.55, 0.2, 0.45)
GOAL_COVERED = (0.2, 0.85, 0.35, 0.45)


class QuadrotorRenderer:
    """Frames of episode 0 of a `QuadrotorWorld` from a camera orbiting the goals.

    orbit_deg_per_s: azimuth rate of the camera (simulated time); elevation_deg: its pitch.
    """

    def __init__(self, world: QuadrotorWorld, width: int = 480, height: int = 480,
                 orbit_deg_per_s: float = 4.0, elevation_deg: float = -22.0,
                 caption: bool = True, title: str | None = None) -> None:
        disk_render.check_frame_size(width, height)
        self.world, self.width, self.height = world, width, height
        self.orbit, self.caption = float(orbit_deg_per_s), caption
        self.title = title or f"quadrotors ({world.config.preset})"
        model = world.model
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        try:
            self._renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as exc:  # pragma: no cover - depends on the machine's GL
            raise disk_render._backend_error(exc) from exc
        n = world.n
        self._goal_geoms = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM,
                                                       f"goal_0_{i}_marker") for i in range(n)])
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.elevation = float(elevation_deg)
        self._azimuth0 = 135.0
        self._framed = False
        self.option = mujoco.MjvOption()
        self._font_size = max(12, height // 32)
        self._font = disk_render._load_font(self._font_size)

    def _frame_camera(self) -> None:
        """Aim at the middle of the goals and the fleet, far enough to see both."""
        w = self.world
        pts = np.concatenate([w.goals[0], w.positions[0]]) + w.scene.arena_offsets[0]
        lo, hi = pts.min(0), pts.max(0)
        self.camera.lookat[:] = (lo + hi) / 2
        self.camera.distance = 1.2 * float(np.linalg.norm(hi - lo)) + 2.0
        self._framed = True

    def coverage(self) -> np.ndarray:
        w = self.world
        alive = np.where(w.crashed_mask[0][:, None], 1e6, w.positions[0])
        return disk_render._covered(alive, w.goals[0], w.world_config.goal_radius)

    def render(self) -> np.ndarray:
        w = self.world
        if not self._framed:
            self._frame_camera()
        t = float(w.steps[0]) * w.world_config.control_timestep
        self.camera.azimuth = (self._azimuth0 + self.orbit * t) % 360.0
        covered = self.coverage()
        w.model.geom_rgba[self._goal_geoms] = np.where(covered[:, None], GOAL_COVERED,
                                                       GOAL_UNCOVERED)
        m, d = w.model, w.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        self._renderer.update_scene(d, self.camera, scene_option=self.option)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        frame = self._renderer.render()
        if self.caption:
            frame = self._draw_caption(frame, t, int(covered.sum()))
        return frame

    def _draw_caption(self, frame: np.ndarray, t: float, k: int) -> np.ndarray:
        from PIL import Image, ImageDraw

        size = self._font_size
        band = int(2.9 * size)
        frame = frame.copy()
        frame[:band] = (frame[:band] * 0.25 + np.array([20, 24, 32]) * 0.75).astype(np.uint8)
        img = Image.fromarray(frame)
        draw = ImageDraw.Draw(img)
        pad = int(0.4 * size)
        n = self.world.n
        crashed = int(self.world.crashed_mask[0].sum())
        draw.text((pad, pad), self.title, font=self._font, fill=(255, 255, 255))
        draw.text((pad, pad + int(1.3 * size)),
                  f"N={n}   t={t:5.1f} s   covered {k}/{n} ({100 * k / n:.0f}%)   "
                  f"crashed {crashed}", font=self._font, fill=(225, 230, 240))
        return np.asarray(img)

    def close(self) -> None:
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> QuadrotorRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def quadrotor_video(world: QuadrotorWorld, controller: Any, out_path: str | os.PathLike[str],
                    steps: int | None = None, stride: int = 2, width: int = 480,
                    height: int = 480, fps: float | None = None, title: str | None = None,
                    hold_covered: int | None = 20, still_path: str | None = None,
                    progress: bool = True) -> dict[str, Any]:
    """Fly episode 0 from hand-over (call `world.reset()` first: it runs the take-off) and
    write it as mp4/GIF; stops `hold_covered` control steps after full coverage."""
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
    frames, held, last, info = 0, 0, None, {}
    with QuadrotorRenderer(world, width, height, title=title) as renderer:
        try:
            last = renderer.render()
            writer.append(last)
            frames += 1
            for k in tqdm(range(1, steps + 1), desc=f"render {Path(out_path).name}",
                          unit="step", disable=not progress, leave=False):
                r = world.step(controller(obs, world))
                obs, info = r.observation, r.info
                held = held + 1 if bool(info["all_covered"][0]) else 0
                done = bool(r.done[0]) or (hold_covered is not None and held >= hold_covered)
                if k % stride == 0 or k == steps or done:
                    last = renderer.render()
                    writer.append(last)
                    frames += 1
                if done:
                    break
        finally:
            writer.close()
    if still_path is not None and last is not None:
        import imageio.v3 as iio3

        iio3.imwrite(still_path, last)
    return {"path": str(out_path), "frames": frames, "steps": int(world.steps[0]),
            "coverage": float(info.get("coverage", [0.0])[0]),
            "crashed": int(world.crashed_mask[0].sum()), "fps": fps,
            "seconds": time.perf_counter() - start, "still": still_path}
