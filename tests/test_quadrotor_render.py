"""Quadrotor videos: what a viewer sees (vehicle pixels, goal markers, cameras), the `render`
options of both domains, and the demo's outputs.

Headless with MUJOCO_GL=egl; worlds of a few vehicles, so the file runs in about a minute.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math  # noqa: E402
import subprocess  # noqa: E402
from pathlib import Path  # noqa: E402

import imageio.v3 as iio  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from gpg_mujoco import cli, demo  # noqa: E402
from gpg_mujoco import render as rd  # noqa: E402
from gpg_mujoco.quadrotor.render import (  # noqa: E402
    CAMERAS,
    ORBIT_SWING_DEG,
    QuadrotorRenderer,
    quadrotor_video,
)
from gpg_mujoco.quadrotor.world import QuadrotorWorld  # noqa: E402
from gpg_mujoco.suite.quadrotors import task_config as quad_task  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def word_world() -> QuadrotorWorld:
    world = QuadrotorWorld(quad_task("word_w", n_robots=12), seed=0)
    world.reset()
    return world


def test_vehicles_cover_a_minimum_pixel_area_at_480p(word_world):
    with QuadrotorRenderer(word_world, 480, 480) as renderer:
        drawn = renderer.vehicle_pixels()
        goal_r = renderer.model.geom_size[renderer._goal_geoms, 0]
        vehicle_r = renderer.vehicle_scale * renderer.vehicle_radius
    with QuadrotorRenderer(word_world, 480, 480, vehicle_px=0.0) as renderer:
        true_scale = renderer.vehicle_pixels()
        assert renderer.vehicle_scale == 1.0
    assert drawn.min() >= 40, drawn                       # every vehicle, not only the mean
    assert drawn.sum() >= 5 * true_scale.sum()            # true scale: a few pixels each
    assert (goal_r < 0.5 * vehicle_r).all()               # goal markers: dots under vehicles


def test_frames_show_sky_open_goals_and_the_caption(word_world):
    with QuadrotorRenderer(word_world, 160, 160) as renderer:
        frame = renderer.render().astype(int)
    band = renderer._band_height()
    r, g, b = frame[band:, :, 0], frame[band:, :, 1], frame[band:, :, 2]
    assert ((b > r + 40) & (b > 120)).mean() > 0.1, "no blue sky above the horizon"
    assert (frame[band:] < 8).all(axis=2).mean() < 0.01, "black void in the frame"
    orange = (r > 180) & (g > 60) & (g < 170) & (b < 90)
    assert orange.sum() > 10, "open goals not visible"
    assert frame[:band].mean() < frame[band:].mean()      # dark caption band on top


def test_orbit_never_sees_the_letter_edge_on(word_world):
    with QuadrotorRenderer(word_world, 96, 96) as renderer:
        assert renderer.planar == "vertical"
        normal = renderer.face_azimuth
        off = [abs((renderer.azimuth_at(t) - normal + 180) % 360 - 180)
               for t in np.linspace(0, 200, 401)]
    assert max(off) <= ORBIT_SWING_DEG + 1e-6 < 50 and max(off) > 20   # swings, stays legible
    # The W is drawn in the x-z plane: faced from -y, so it reads left to right.
    assert math.isclose(normal % 360, 90.0, abs_tol=1e-6)


def test_solid_formations_turn_all_the_way_round():
    world = QuadrotorWorld(quad_task("cube", n_robots=12), seed=0)
    world.reset()
    with QuadrotorRenderer(world, 96, 96) as renderer:
        assert renderer.planar is None
        az = [renderer.azimuth_at(t) for t in (0.0, 15.0, 30.0)]
    assert len({round(a) for a in az}) == 3


def test_each_camera_gives_its_own_view(word_world):
    frames, views = {}, {}
    for camera in CAMERAS:
        with QuadrotorRenderer(word_world, 96, 96, camera=camera, caption=False) as renderer:
            frames[camera] = renderer.render().astype(int)
            views[camera] = (renderer.camera.elevation, renderer.azimuth_at(10.0))
    assert views["top"][0] < -80 and views["front"][1] == views["front"][1]
    assert views["orbit"][1] != views["front"][1]          # orbit moves, front stays
    for a in CAMERAS:
        for b in CAMERAS:
            if a < b:
                assert np.abs(frames[a] - frames[b]).mean() > 1.0, (a, b)


def test_follow_tracks_the_fleet(word_world):
    with QuadrotorRenderer(word_world, 96, 96, camera="follow") as renderer:
        renderer.render()
        fleet = word_world.positions[0].mean(0)
        lookat = np.array(renderer.camera.lookat)
    with QuadrotorRenderer(word_world, 96, 96, camera="front") as renderer:
        renderer.render()
        whole = np.array(renderer.camera.lookat)
    assert np.linalg.norm(lookat - fleet) < np.linalg.norm(whole - fleet)


def test_crashed_vehicles_turn_red_and_leave_the_coverage(word_world):
    with QuadrotorRenderer(word_world, 96, 96) as renderer:
        ids = renderer._vehicle_geoms[0]
        mask = word_world.crashed_mask[0]
        saved = mask.copy()
        try:
            word_world.crashed[0] = True
            renderer.render()
            assert renderer.model.geom_rgba[ids, 0].min() > 0.8      # red
            assert "crashed 1" in renderer._status(0.0, 0)
        finally:
            word_world.crashed[:len(saved)] = saved


def test_video_writes_frames_at_the_asked_rate(tmp_path):
    world = QuadrotorWorld(quad_task("random_10", n_robots=4, episode_steps=6), seed=0)
    world.reset()
    hover = lambda obs, w: np.zeros((1, 4, 3))  # noqa: E731 - zero acceleration: hover
    out = tmp_path / "quad.mp4"
    seen = []
    info = quadrotor_video(world, hover, out, stride=2, width=96, height=64, fps=7.0,
                           hold_covered=None, progress=False, camera="top",
                           frame_callback=lambda i, f: seen.append(f.shape))
    assert info["frames"] == 4 and info["crashed"] == 0 and seen == [(64, 96, 3)] * 4
    assert iio.imread(out, plugin="FFMPEG", index=None).shape == (4, 64, 96, 3)
    assert iio.immeta(out, plugin="FFMPEG")["fps"] == pytest.approx(7.0)
    assert info["ms_per_frame"] > 0


# The render verb on quadrotors, and options of both domains ---------------------------------


def test_cli_renders_a_quadrotor_task_with_its_options(tmp_path, capsys):
    out, still = tmp_path / "q.mp4", tmp_path / "q.png"
    assert cli.main(["render", "--task", "quadrotors/random_10", "--n-robots", "5", "--steps",
                     "4", "--stride", "2", "--fps", "5", "--size", "96x64", "--camera",
                     "front", "--out", str(out), "--still", str(still), "--quiet"]) == 0
    assert iio.imread(out, plugin="FFMPEG", index=None).shape == (3, 64, 96, 3)
    assert iio.immeta(out, plugin="FFMPEG")["fps"] == pytest.approx(5.0)
    assert iio.imread(still).shape == (64, 96, 3)
    printed = capsys.readouterr().out
    assert "crashed" in printed and "5.0 fps" in printed


def test_text_spells_the_word_at_the_tasks_spacing():
    spec = rd.text_goals("quadrotors", "word_w", "HI")
    assert spec["text"] == "HI" and "scale" not in spec and spec["spacing"] > 0.2
    config = quad_task("word_w", goals=spec, n_robots=40)
    world = QuadrotorWorld(config, seed=0)
    world.reset()
    goals = world.goals[0]
    assert np.ptp(goals[:, 1]) < 1e-9                       # still in the vertical plane
    assert rd.text_goals("disks", "block_to_word", "AB")["text"] == "AB"
    words = rd.text_goals("disks", "block_to_random_word", "AB")   # a word, not random letters
    assert words["text"] == "AB" and "letters" not in words


def test_disks_follow_camera_moves_with_the_robots():
    from gpg_mujoco.sim.world import DiskWorld
    from gpg_mujoco.tasks import task_config

    world = DiskWorld(task_config("disks", "block_to_word", n_robots=20), seed=0)
    world.reset()
    with rd.DiskRenderer(world, 96, 96, camera="follow") as follow, \
            rd.DiskRenderer(world, 96, 96) as top:
        top.render()
        for _ in range(10):
            follow.render()
        robots = world.positions[0].mean(0)
        near = np.linalg.norm(np.array(follow.camera.lookat)[:2] - robots)
        far = np.linalg.norm(np.array(top.camera.lookat)[:2] - robots)
        assert near < far and follow.camera.distance < top.camera.distance


def _one_line(argv, capsys):
    try:
        rc = cli.main(argv)
    except SystemExit as exc:                              # argparse's usage errors
        rc = exc.code
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("argv, words", [
    (["--task", "quadrotors/cube", "--camera", "spin"], ["--camera", "orbit", "follow"]),
    (["--task", "disks/block_to_word", "--camera", "orbit"], ["--camera", "top", "follow"]),
    (["--task", "disks/block_to_word", "--camera", "front"], ["--camera", "top or follow"]),
    (["--size", "100x100"], ["--size", "multiple of 16"]),
    (["--size", "480"], ["--size", "WIDTHxHEIGHT"]),
    (["--size", "0x480"], ["--size", "multiple of 16"]),
    (["--size", "8192x480"], ["--size", "4096"]),
    (["--fps", "-2"], ["--fps", "> 0"]),
    (["--n-robots", "0"], ["--n-robots", ">= 1"]),
    (["--task", "quadrotors/cube", "--text", "HI"], ["--text", "quadrotors/word_w", "cube"]),
    (["--task", "disks/line_to_circle", "--text", "HI"], ["--text", "disks/block_to_word"]),
    (["--task", "quadrotors/word_w", "--text", "a~b"], ["--text", "unsupported"]),
    (["--task", "quadrotors/word_w", "--text", " "], ["--text", "nothing to draw"]),
    (["--task", "quadrotors/cube", "--goals", "g.npy"], ["--goals", "disks"]),
    (["--task", "quadrotors/cube", "--trails"], ["--trails", "disks"]),
    (["--task", "quadrotors/nope"], ["unknown task 'nope'"]),
])
def test_bad_render_options_are_one_line(argv, words, capsys, tmp_path):
    line = _one_line(["render", *argv, "--out", str(tmp_path / "v.mp4"), "--quiet"], capsys)
    for word in words:
        assert word in line, line


# The demo -------------------------------------------------------------------------------------


def test_demo_passes_its_options_to_quadrotor_tasks(monkeypatch, tmp_path, capsys):
    calls = []

    def fake(task, n, steps, policy_dir, out_dir, **kw):
        calls.append(kw)
        return {"steps": 1, "coverage": 1.0, "crashed": 0, "path": str(out_dir / "v.mp4"),
                "still": str(out_dir / "v.png"), "gif": None}

    monkeypatch.setattr(demo, "render_quadrotor_demo", fake)
    assert cli.main(["demo", "--tasks", "quadrotors/cube", "--out-dir", str(tmp_path),
                     "--stride", "5", "--fps", "9", "--size", "160x96", "--no-gif",
                     "--quiet"]) == 0
    assert calls == [{"width": 160, "height": 96, "stride": 5, "fps": 9.0, "gif": False,
                      "progress": False}]
    assert cli.main(["demo", "--tasks", "quadrotors/cube", "--out-dir", str(tmp_path),
                     "--quiet"]) == 0
    assert calls[1]["stride"] == demo.STRIDE["quadrotors"] and calls[1]["gif"] is True


def test_demo_writes_only_under_its_out_dir_which_git_ignores(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(demo, "QUAD_DEMOS", (("random_10", 5, 2),))
    monkeypatch.chdir(tmp_path)
    assert cli.main(["demo", "--tasks", "quadrotors/random_10", "--size", "64x64",
                     "--quiet"]) == 0
    written = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")
                     if p.is_file())
    assert written == [f"videos/quadrotors_random_10.{ext}" for ext in ("gif", "mp4", "png")]
    names = [f"videos/{stem}.{ext}" for stem in
             [t for t, _, _ in demo.DEMOS] + [f"quadrotors_{t}" for t, _, _ in demo.QUAD_DEMOS]
             for ext in ("mp4", "png", "gif")]
    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    ignored = subprocess.run(["git", "check-ignore", *names], cwd=REPO, capture_output=True,
                             text=True).stdout.split()
    assert sorted(ignored) == sorted(names)                # never a tracked file
