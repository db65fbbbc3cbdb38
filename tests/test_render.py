"""Rendering: frames, goal colouring, videos, the `render` verb and the demo's policy rule.

Renders headless with MUJOCO_GL=egl (the package default), at tiny sizes so the whole file
runs in well under a minute on two CPU cores.
"""

from __future__ import annotations

import argparse
import os

# mujoco fixes its GL backend when first imported: choose EGL before anything imports it.
os.environ.setdefault("MUJOCO_GL", "egl")

import imageio.v3 as iio  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from gpg_mujoco import cli, demo  # noqa: E402
from gpg_mujoco import render as rd  # noqa: E402
from gpg_mujoco.sim.scene import GOAL_RGBA  # noqa: E402
from gpg_mujoco.sim.world import DiskWorld  # noqa: E402
from gpg_mujoco.tasks import task_config  # noqa: E402

SIDE = 160


def _line_world(covered: int) -> DiskWorld:
    """10 goals on a line; the first `covered` robots start on their goals, the rest 3 m away."""
    cfg = task_config("disks", "single_integrator_10")
    goals = np.stack([np.arange(10) * 0.8 - 3.6, np.zeros(10)], axis=1)
    starts = goals + [0.0, 3.0]
    starts[:covered] = goals[:covered]
    world = DiskWorld(cfg, batch_size=1, seed=0, goals=goals, starts=starts)
    world.reset()
    return world


def _orange(frame: np.ndarray) -> np.ndarray:
    f = frame.astype(int)
    return (f[..., 0] - f[..., 2] > 80) & (f[..., 0] - f[..., 1] > 40)


def _green(frame: np.ndarray) -> np.ndarray:
    f = frame.astype(int)
    return (f[..., 1] - f[..., 0] > 60) & (f[..., 1] - f[..., 2] > 40)


def _greedy(world: DiskWorld) -> rd.Controller:
    return rd.method_controller(world, "greedy")


def test_frames_show_goals_and_covered_goals_change_colour():
    frames = {}
    for covered in (0, 3):
        world = _line_world(covered)
        with rd.DiskRenderer(world, SIDE, SIDE, caption=False) as r:
            frames[covered] = r.render()
            assert r.coverage().sum() == covered
        # The world's shared (cached) model is never recoloured.
        np.testing.assert_allclose(world.model.geom_rgba[world.scene.goal_geoms],
                                   np.tile(GOAL_RGBA, (10, 1)), atol=1e-6)
    for f in frames.values():
        assert f.shape == (SIDE, SIDE, 3) and f.dtype == np.uint8
        assert f.std() > 10, "frame is blank"
    assert _orange(frames[0]).sum() > 50, "uncovered goal markers not visible"
    assert _green(frames[0]).sum() == 0
    assert _green(frames[3]).sum() > 5, "covered goals are not drawn in the covered colour"
    assert _orange(frames[3]).sum() < _orange(frames[0]).sum()


def test_caption_is_drawn_in_the_top_band():
    world = _line_world(0)
    with rd.DiskRenderer(world, SIDE, SIDE, caption=False) as r:
        bare = r.render()
    with rd.DiskRenderer(world, SIDE, SIDE, caption=True, title="unit") as r:
        cap = r.render()
        band = r._band_height()
    assert 0 < band < SIDE // 3
    assert cap[:band].mean() < 110 < bare[:band].mean()       # dark band over a light floor
    assert (cap[:band].max(axis=2) > 200).sum() > 30           # light text on it


def test_rollout_mp4_decodes_with_expected_frames(tmp_path):
    world = DiskWorld(task_config("disks", "single_integrator_10"), seed=1)
    world.reset()
    out = tmp_path / "clip.mp4"
    info = rd.rollout_video(world, _greedy(world), steps=7, out_path=out, width=SIDE,
                            height=SIDE, progress=False, still_path=tmp_path / "last.png")
    assert info["frames"] == 8 and info["steps"] == 7
    assert 0.0 <= info["coverage"] <= 1.0
    video = iio.imread(out, plugin="FFMPEG", index=None)
    assert video.shape == (8, SIDE, SIDE, 3)
    assert video.reshape(8, -1).std(axis=1).min() > 10
    meta = iio.immeta(out, plugin="FFMPEG")
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    assert iio.imread(tmp_path / "last.png").shape == (SIDE, SIDE, 3)


def test_gif_stride_and_capt_with_trails(tmp_path):
    world = DiskWorld(task_config("disks", "single_integrator_10"), seed=2)
    world.reset()
    out = tmp_path / "clip.gif"
    info = rd.rollout_video(world, rd.method_controller(world, "capt"), steps=7, stride=3,
                            out_path=out, width=SIDE, height=SIDE, trails=True,
                            progress=False)
    assert info["frames"] == 1 + 3          # start, steps 3 and 6, and the last step 7
    assert iio.imread(out, index=None).shape == (4, SIDE, SIDE, 3)


def test_trails_and_batched_world_show_only_the_episode():
    world = DiskWorld(task_config("disks", "single_integrator_10"), batch_size=3, seed=0)
    world.reset()
    control = _greedy(world)
    with rd.DiskRenderer(world, SIDE, SIDE, episode=1, trails=True) as r:
        for _ in range(4):
            r.render()
            world.step(control(world.observation, world))
        frame = r.render()
        scene = r.scene
        assert frame.std() > 10
        assert scene.ngeom < scene.maxgeom, "scene full: geoms may have been dropped"
        lines, robots, goals = 0, {}, {}
        for i in range(scene.ngeom):
            g = scene.geoms[i]
            if g.type == mujoco.mjtGeom.mjGEOM_LINE:
                lines += 1
            elif g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                robots.update({g.objid: g.pos[:2].copy()} if g.objid in world.scene.robot_geoms
                              else {})
                goals.update({g.objid: g.pos[:2].copy()} if g.objid in world.scene.goal_geoms
                             else {})
        assert lines >= 10 * 3               # 10 robots, 4 recorded moves
        # Episode 1's robots and goals, where episode 1 has them (the others differ).
        np.testing.assert_allclose([robots[i] for i in world.scene.robot_geoms],
                                   world.positions[1], atol=1e-6)
        np.testing.assert_allclose([goals[i] for i in world.scene.goal_geoms],
                                   world.goals[1], atol=1e-6)
        assert not np.allclose(world.positions[0], world.positions[1], atol=0.1)
        # Back at step 0 the camera reframes and the trails restart.
        world.reset()
        r.render()
        assert len(r._trail) == 1


def test_max_geom_covers_every_geom_and_trail():
    world = DiskWorld(task_config("disks", "block_to_word", n_robots=300), seed=0)
    world.reset()
    with rd.DiskRenderer(world, 64, 64, trails=True, trail_length=40) as r:
        assert r.max_geom >= world.model.ngeom + (r.trail_length - 1) * 300
        assert r.trail_length == 40
    # Big swarms keep trails within the segment budget instead of overflowing the scene.
    assert 1 + rd.TRAIL_SEGMENT_BUDGET // 10_000 == 3


@pytest.mark.parametrize("size", [(150, 160), (160, 100), (0, 160), (8192, 160)])
def test_frame_sizes_not_multiple_of_16_are_refused(size):
    world = _line_world(0)
    with pytest.raises(ValueError, match="multiple of 16"):
        rd.DiskRenderer(world, *size)
    with pytest.raises(ValueError, match="multiple of 16"):
        rd.rollout_video(world, _greedy(world), steps=1, out_path="unused.mp4",
                         width=size[0], height=size[1], progress=False)


def test_refusal_names_nearest_sizes():
    with pytest.raises(ValueError, match="use 144 or 160"):
        rd.check_frame_size(150, 160)


def test_missing_gl_backend_says_what_to_install(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("Cannot initialize a EGL device display")

    monkeypatch.setattr(mujoco, "Renderer", broken)
    with pytest.raises(rd.RenderBackendError, match="libegl-mesa0") as err:
        rd.DiskRenderer(_line_world(0), SIDE, SIDE)
    assert "MUJOCO_GL=osmesa" in str(err.value) and "libosmesa6" in str(err.value)


def test_bad_video_extension_and_episode():
    world = _line_world(0)
    with pytest.raises(ValueError, match=r"\.mp4 or \.gif"):
        rd.rollout_video(world, _greedy(world), steps=1, out_path="x.avi", progress=False)
    with pytest.raises(ValueError, match="episode"):
        rd.DiskRenderer(world, SIDE, SIDE, episode=1)


def test_cli_render_writes_a_video(tmp_path, capsys):
    out = tmp_path / "cli.mp4"
    rc = cli.main(["render", "--task", "disks/single_integrator_10", "--method", "greedy",
                   "--steps", "4", "--stride", "2", "--size", f"{SIDE}x{SIDE}",
                   "--out", str(out), "--quiet", "--still", str(tmp_path / "s.png")])
    assert rc == 0
    assert out.stat().st_size > 1000 and (tmp_path / "s.png").exists()
    assert iio.imread(out, plugin="FFMPEG", index=None).shape == (3, SIDE, SIDE, 3)
    assert "coverage" in capsys.readouterr().out


def _save_random_policy(path):
    from gpg_mujoco.gpg.policy import PolicyConfig, build_policy, save_policy
    from gpg_mujoco.sim.observation import ObservationLayout

    layout = ObservationLayout.from_config(task_config("disks", "single_integrator_10"))
    cfg = PolicyConfig(hidden=(8,), taps=2)
    save_policy(path, build_policy(cfg, layout.size, 2), cfg,
                {"observation_layout": layout.to_dict(), "task": "disks/single_integrator_10"})


def test_cli_render_with_a_policy(tmp_path):
    _save_random_policy(tmp_path / "pol" / "policy.pt")
    out = tmp_path / "pol.gif"
    rc = cli.main(["render", "--task", "disks/single_integrator_10", "--policy",
                   str(tmp_path / "pol"), "--steps", "2", "--size", "64x64",
                   "--out", str(out), "--quiet"])
    assert rc == 0 and out.exists()


def test_demo_policy_rule(tmp_path, capsys):
    root = tmp_path / "policies"
    with pytest.raises(demo.MissingPolicyError, match="transfer_free_goals"):
        demo.find_policy(root)
    for name in ("single_integrator_3", "single_integrator_5", "point_mass_10"):
        (root / name).mkdir(parents=True)
        (root / name / "policy.pt").write_bytes(b"")
    assert demo.find_policy(root).name == "single_integrator_5"
    (root / "single_integrator_10").mkdir()
    (root / "single_integrator_10" / "policy.pt").write_bytes(b"")
    assert demo.find_policy(root).name == "single_integrator_10"
    (root / "transfer_free_goals").mkdir()
    (root / "transfer_free_goals" / "policy.pt").write_bytes(b"")
    assert demo.find_policy(root).name == "transfer_free_goals"
    (root / "transfer_free_goals_crowd_push").mkdir()
    (root / "transfer_free_goals_crowd_push" / "policy.pt").write_bytes(b"")
    assert demo.find_policy(root).name == "transfer_free_goals_crowd_push"
    args = argparse.Namespace(policy_dir=str(tmp_path / "nowhere"), out_dir=str(tmp_path),
                              tasks=None, width=64, height=64, stride=3, no_gif=True,
                              quiet=True)
    assert demo.run(args) == 2
    assert "policy.pt" in capsys.readouterr().err


def test_demo_renders_video_still_and_gif(tmp_path):
    _save_random_policy(tmp_path / "single_integrator_10" / "policy.pt")
    info = demo.render_demo("block_to_word", 100, tmp_path / "single_integrator_10",
                            tmp_path / "videos", steps=3, width=96, height=96, stride=3,
                            gif_side=48, progress=False)
    assert info["frames"] == 2
    for key in ("path", "still", "gif"):
        assert (tmp_path / "videos").joinpath(f"block_to_word{info[key][-4:]}").exists()


# Your own goals: `render --goals FILE [--starts FILE]` draws exactly those goals.
OWN = np.c_[np.linspace(-2.0, 2.0, 6), [2.0, 3.0, 2.0, 3.0, 2.0, 3.0]]


def _own_files(tmp_path):
    np.savetxt(tmp_path / "my_goals.csv", OWN, delimiter=",", header="x,y")
    np.save(tmp_path / "starts.npy", OWN - [0.0, 5.0])
    return str(tmp_path / "my_goals.csv"), str(tmp_path / "starts.npy")


def test_cli_render_draws_your_goals_from_your_or_the_rules_starts(tmp_path, monkeypatch):
    seen = []
    real = rd.rollout_video

    def spy(world, controller, **kw):
        seen.append((world.goals[0].copy(), world.positions[0].copy(), kw["title"]))
        return real(world, controller, **kw)

    monkeypatch.setattr(rd, "rollout_video", spy)
    goals, starts = _own_files(tmp_path)
    base = ["render", "--task", "disks/single_integrator_5", "--method", "capt", "--goals",
            goals, "--steps", "2", "--size", "64x64", "--quiet"]
    assert cli.main([*base, "--out", str(tmp_path / "a.gif")]) == 0
    assert cli.main([*base, "--starts", starts, "--out", str(tmp_path / "b.gif")]) == 0
    (g_rule, p_rule, title), (g_given, p_given, _) = seen
    np.testing.assert_allclose(g_rule, OWN)
    np.testing.assert_allclose(g_given, OWN)
    assert p_rule.shape == (6, 2) and p_rule[:, 1].max() < OWN[:, 1].min() - 1.9  # the block
    np.testing.assert_array_equal(p_given, OWN - [0.0, 5.0])
    assert title.startswith("my_goals (disks/single_integrator_5)")
    assert (tmp_path / "a.gif").exists() and (tmp_path / "b.gif").exists()


@pytest.mark.parametrize("goals, starts, message", [
    (None, "starts.npy", "--starts needs --goals"),
    ("g3.csv", None, "--goals"),
    ("my_goals.csv", "five.csv", "--starts"),
    ("missing.csv", None, "cannot read it"),
    ("wide.csv", None, "N x 2 or N x 3"),
])
def test_cli_render_refuses_a_bad_layout_in_one_line(goals, starts, message, tmp_path,
                                                     capsys):
    _own_files(tmp_path)
    np.savetxt(tmp_path / "g3.csv", np.c_[OWN, np.ones(6)], delimiter=",")
    np.savetxt(tmp_path / "five.csv", OWN[:5] - [0.0, 5.0], delimiter=",")
    np.savetxt(tmp_path / "wide.csv", np.ones((6, 4)), delimiter=",")
    argv = ["render", "--task", "disks/single_integrator_5", "--method", "capt",
            "--out", str(tmp_path / "v.gif"), "--quiet"]
    for option, name in (("--goals", goals), ("--starts", starts)):
        if name is not None:
            argv += [option, str(tmp_path / name)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    if goals == "g3.csv":
        assert "3-D" in err and "2-D" in err
    if starts == "five.csv":
        assert "5 x 2" in err and "6 x 2" in err
    assert not (tmp_path / "v.gif").exists()
