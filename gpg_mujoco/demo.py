"""The `demo` verb: render the shipped GPG policy on the formation tasks into `videos/`.

`gpg-mujoco demo` (no arguments) picks the shipped policy by this rule:

1. the first of PREFERRED_POLICIES that holds a `policy.pt`:
   `assets/policies/transfer_free_goals_crowd_push` (the transfer policy fine-tuned in
   30-robot crowds with a push penalty, which bumps far less in large swarms), then
   `transfer_free_goals` (trained with 10 robots that see the nearest unoccupied goals);
2. otherwise the `assets/policies/single_integrator_*` directory holding a `policy.pt` that was
   trained with the most robots (the number after the last underscore);
3. otherwise it exits with status 2 and names the missing directory. It never falls back to
   a baseline: the demo shows the learned policy or nothing.

The policy, trained on small teams, then drives larger swarms unchanged (it is local and
permutation equivariant). For each demo task it writes `videos/<task>.mp4` (quadrotor tasks:
`videos/quadrotors_<task>.mp4`), the last frame as a .png beside it (`make stills` copies
those into the README's `docs/images/`; the demo itself writes only under --out-dir, whose
default `videos/` git ignores) and a small looping .gif, and prints the paths and the
coverage reached. --size, --stride, --fps and --no-gif apply to both domains. With the
defaults (480x480, a frame every 3 control steps played at 20 fps, i.e. 3x real time)
block_to_word takes well under a minute on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from gpg_mujoco.resources import policies_dir

POLICIES_DIR = policies_dir()
PREFERRED_POLICIES = ("transfer_free_goals_crowd_push", "transfer_free_goals")
POLICY_FAMILY = "single_integrator"

# (task, robots, control steps) rendered by default; block_to_word is the headline demo.
DEMOS: tuple[tuple[str, int, int | None], ...] = (
    ("block_to_word", 100, None),
    ("line_to_circle", 30, None),
)
# Demo tasks drawn with the transfer study's layout (gpg_mujoco.studies.transfer.layout): the start
# block 2 m below the formation and the study's horizon (transfer.CROSSINGS layout crossings;
# the video stops soon after the last goal is covered), so it shows what the table measures.
TRANSFER_LAYOUTS = {"block_to_word": "word", "line_to_circle": "circle"}
# Quadrotor demos: (quadrotors task, robots, control steps), flown by the shipped 3-D policy
# (trained on point masses, transferred unchanged) behind the decentralised 3-D ORCA layer
# (quadrotor/orca3d.py), since a quadrotor that touches another one crashes.
QUAD_POLICY = "transfer_free_goals_3d"
QUAD_DEMOS: tuple[tuple[str, int, int], ...] = (("cube", 50, 900), ("word_w", 50, 900))
# Per domain: control steps per frame and frames per second (both 3x real time).
STRIDE = {"disks": 3, "quadrotors": 2}
FPS = {"disks": 20.0, "quadrotors": 15.0}


class MissingPolicyError(FileNotFoundError):
    """No shipped policy to demo."""


def _trained_n(path: Path) -> int:
    m = re.search(r"_(\d+)$", path.name)
    return int(m.group(1)) if m else -1


def find_policy(policies_dir: Path = POLICIES_DIR) -> Path:
    """The shipped policy directory the demo uses (see the module docstring for the rule)."""
    for name in PREFERRED_POLICIES:
        if (policies_dir / name / "policy.pt").is_file():
            return policies_dir / name
    preferred = policies_dir / PREFERRED_POLICIES[0]
    candidates = sorted((p for p in policies_dir.glob(f"{POLICY_FAMILY}_*")
                         if (p / "policy.pt").is_file()),
                        key=lambda p: (_trained_n(p), p.name), reverse=True)
    if candidates:
        return candidates[0]
    raise MissingPolicyError(
        f"no shipped policy found: expected {preferred}/policy.pt (or another "
        f"{policies_dir}/{POLICY_FAMILY}_*/policy.pt). Train one first (gpg-mujoco train ...) "
        f"or pass --policy-dir DIR holding policy.pt; the demo does not substitute a baseline.")


def _metadata(policy_dir: Path) -> dict[str, Any]:
    path = policy_dir / "metadata.json"
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


class _GifFrames:
    """A frame callback keeping every other frame, shrunk to `side` pixels, for a small
    looping GIF played at half the video's frame rate."""

    def __init__(self, path: Path, side: int, fps: float) -> None:
        self.path, self.side, self.fps = path, side, fps
        self.frames: list[np.ndarray] = []

    def __call__(self, index: int, frame: np.ndarray) -> None:
        from PIL import Image

        if index % 2 == 0:
            h, w = frame.shape[:2]
            size = (self.side, max(2, round(self.side * h / w)))
            self.frames.append(np.asarray(Image.fromarray(frame).resize(
                size, Image.Resampling.LANCZOS)))

    def write(self) -> str | None:
        import imageio.v3 as iio3

        if not self.frames:
            return None
        frames = self.frames + [self.frames[-1]] * 10       # hold the final formation a moment
        iio3.imwrite(self.path, np.stack(frames), extension=".gif", duration=2000.0 / self.fps,
                     loop=0)
        return str(self.path)


def render_demo(task: str, n_robots: int, policy_dir: Path, out_dir: Path, *,
                steps: int | None = None, width: int = 480, height: int = 480,
                stride: int = 3, fps: float = 20.0, gif: bool = True, gif_side: int = 240,
                seed: int = 0, progress: bool = True, hold_covered: int | None = 40
                ) -> dict[str, Any]:
    """Render one task with the policy; returns rollout_video's dict plus still/gif paths.

    The video ends `hold_covered` control steps after every goal is covered (None: never)."""
    from gpg_mujoco.gpg.policy import load_policy
    from gpg_mujoco.render import policy_controller, resolve_policy_path, rollout_video
    from gpg_mujoco.sim.world import DiskWorld
    from gpg_mujoco.studies import transfer
    from gpg_mujoco.tasks import sensing_of, task_config

    _, ckpt = load_policy(resolve_policy_path(policy_dir))
    config = task_config("disks", task, n_robots=n_robots, **sensing_of(ckpt["metadata"]))
    layout: dict[str, np.ndarray] = {}
    if task in TRANSFER_LAYOUTS:
        goals, starts = transfer.layout(TRANSFER_LAYOUTS[task], n_robots, seed, config)
        layout = {"goals": goals, "starts": starts}
        config = config.replace(episode_steps=transfer.episode_steps(
            goals, starts, config, crossings=transfer.CROSSINGS))
    world = DiskWorld(config, batch_size=1, seed=seed, **layout)
    world.reset()
    controller = policy_controller(policy_dir, world)
    gif = _GifFrames(out_dir / f"{task}.gif", gif_side, fps) if gif else None
    out_dir.mkdir(parents=True, exist_ok=True)
    info = rollout_video(world, controller, steps=steps, out_path=out_dir / f"{task}.mp4",
                         fps=fps, stride=stride, width=width, height=height,
                         progress=progress, title=f"{task}  GPG ({policy_dir.name})",
                         still_path=out_dir / f"{task}.png", frame_callback=gif,
                         hold_covered=hold_covered)
    info["gif"] = gif.write() if gif else None
    info["task"], info["n_robots"] = task, n_robots
    return info


def render_quadrotor_demo(task: str, n_robots: int, steps: int, policy_dir: Path,
                          out_dir: Path, *, width: int = 480, height: int = 480,
                          stride: int = 2, fps: float = 15.0, gif: bool = True,
                          gif_side: int = 240, seed: int = 0, progress: bool = True
                          ) -> dict[str, Any]:
    """Fly one quadrotor task with the 3-D policy (+ 3-D ORCA safety layer) into out_dir:
    quadrotors_<task>.mp4, .png (the last frame) and, unless gif=False, a small .gif."""
    from gpg_mujoco.quadrotor.render import render_task

    out_dir.mkdir(parents=True, exist_ok=True)
    stem = out_dir / f"quadrotors_{task}"
    frames = _GifFrames(stem.with_suffix(".gif"), gif_side, fps) if gif else None
    info = render_task(task, stem.with_suffix(".mp4"), policy=policy_dir, n_robots=n_robots,
                       seed=seed, steps=steps, stride=stride, fps=fps, width=width,
                       height=height, still_path=stem.with_suffix(".png"), progress=progress,
                       frame_callback=frames)
    info["gif"] = frames.write() if frames else None
    return info


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from gpg_mujoco.cli import int_at_least, number_above
    from gpg_mujoco.render import frame_size

    parser.add_argument("--policy-dir", default=None,
                        help=f"policy directory with policy.pt (default: the first of "
                             f"{', '.join(PREFERRED_POLICIES)} under {POLICIES_DIR}, else "
                             f"the largest {POLICY_FAMILY}_*)")
    parser.add_argument("--out-dir", default="videos", help="where to write (default videos/)")
    parser.add_argument("--tasks", nargs="+", default=None, metavar="TASK",
                        help=f"demo tasks: disks names, or quadrotors/NAME flown by the 3-D "
                             f"policy (default: {' '.join(t for t, _, _ in DEMOS)} and "
                             f"{' '.join('quadrotors/' + t for t, _, _ in QUAD_DEMOS)})")
    parser.add_argument("--size", type=frame_size, default=(480, 480), metavar="WxH",
                        help="frame size, multiples of 16 (default 480x480)")
    parser.add_argument("--stride", type=int_at_least(1), default=None,
                        help=f"render every K control steps (default {STRIDE['disks']} for "
                             f"disks, {STRIDE['quadrotors']} for quadrotors)")
    parser.add_argument("--fps", type=number_above(0), default=None,
                        help=f"frame rate of the videos (default {FPS['disks']:g} for disks, "
                             f"{FPS['quadrotors']:g} for quadrotors: 3x real time)")
    parser.add_argument("--no-gif", action="store_true", help="skip the small GIFs")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--no-quadrotors", action="store_true",
                        help=f"skip the quadrotor videos ({' '.join(t for t, _, _ in QUAD_DEMOS)})")


def split_tasks(names: list[str]) -> tuple[list[str], list[str]]:
    """(disks task names, quadrotors task names) of `--tasks`: "NAME" and "disks/NAME" are
    disks tasks, "quadrotors/NAME" quadrotor ones; another domain is refused."""
    disks, quads = [], []
    for name in names:
        domain, _, task = name.rpartition("/")
        if domain in ("", "disks"):
            disks.append(task)
        elif domain == "quadrotors":
            quads.append(task)
        else:
            raise ValueError(f"--tasks {name}: unknown domain {domain!r}; give disks task "
                             f"names or quadrotors/NAME")
    return disks, quads


def run(args: argparse.Namespace) -> int:
    demos = {t: (n, s) for t, n, s in DEMOS}
    quad_demos = {t: (n, s) for t, n, s in QUAD_DEMOS}
    tasks, quad_tasks = split_tasks(args.tasks or list(demos))
    if tasks:
        try:
            policy_dir = Path(args.policy_dir) if args.policy_dir else find_policy()
            if not (policy_dir / "policy.pt").is_file():
                raise MissingPolicyError(f"{policy_dir} holds no policy.pt")
        except MissingPolicyError as exc:
            print(f"gpg-mujoco demo: {exc}", file=sys.stderr)
            return 2
    if args.tasks is None and not args.no_quadrotors:
        quad_tasks = list(quad_demos)
    quad_dir = POLICIES_DIR / QUAD_POLICY
    if args.tasks is not None and quad_tasks and not (quad_dir / "policy.pt").is_file():
        raise MissingPolicyError(f"quadrotor demos need the shipped 3-D policy at "
                                 f"{quad_dir}/policy.pt")
    # Every task is looked up before the first video, so a typo fails at once.
    from gpg_mujoco.suite.quadrotors import task_config as quad_task_config
    from gpg_mujoco.tasks import task_config

    for task in tasks:
        if task not in demos:
            demos[task] = (task_config("disks", task).n_robots, None)
    for task in quad_tasks:
        if task not in quad_demos:
            config = quad_task_config(task)
            quad_demos[task] = (config.n_robots, config.episode_steps)
    if tasks:
        meta = _metadata(policy_dir)
        trained = meta.get("task") or meta.get("curriculum") or policy_dir.name
        print(f"policy: {policy_dir} (trained on {trained})")
    out_dir = Path(args.out_dir)
    width, height = args.size
    for task in tasks:
        n, steps = demos[task]
        info = render_demo(task, n, policy_dir, out_dir, steps=steps, width=width,
                           height=height, stride=args.stride or STRIDE["disks"],
                           fps=args.fps or FPS["disks"], gif=not args.no_gif,
                           progress=not args.quiet)
        print(f"{task}: {n} robots, {info['steps']} steps, coverage "
              f"{100 * info['coverage']:.1f}%, {info['collisions']} collisions")
        for key in ("path", "still", "gif"):
            if info.get(key):
                print(f"  wrote {Path(info[key]).resolve()}")
    if quad_tasks:
        if not (quad_dir / "policy.pt").is_file():
            print(f"quadrotors: skipped, no shipped 3-D policy at {quad_dir}")
            return 0
        for task in quad_tasks:
            n, steps = quad_demos[task]
            info = render_quadrotor_demo(task, n, steps, quad_dir, out_dir, width=width,
                                         height=height,
                                         stride=args.stride or STRIDE["quadrotors"],
                                         fps=args.fps or FPS["quadrotors"],
                                         gif=not args.no_gif, progress=not args.quiet)
            print(f"quadrotors/{task}: {n} quadrotors, {info['steps']} control steps, "
                  f"coverage {100 * info['coverage']:.1f}%, {info['crashed']} crashed")
            for key in ("path", "still", "gif"):
                if info.get(key):
                    print(f"  wrote {Path(info[key]).resolve()}")
    return 0
