"""Shared evaluation metrics: every method (GPG, VPG, CAPT, experts) is judged by one rollout.

A *controller* is any callable ``(obs: dict, world: DiskWorld) -> actions (B, N, 2)``, by name
from `gpg_mujoco.controllers` (learned policies, baselines, experts) or your own. `rollout`
runs episodes batched in one `DiskWorld` and always judges with the unshaped eq. (2) reward
(``config.reward`` is forced to "coverage"), whatever reward a policy was trained on.

Per-episode definitions (all collisions are contact *onsets*, robot-robot plus robot-obstacle):

* ``collided_pairs``: distinct robot-robot and robot-obstacle pairs that touched at least
  once. Two robots jammed against each other touch, part and touch again every few steps;
  each touch is an onset, so ``collisions`` / ``collided_pairs`` says how much of the count
  is such re-contact.
* ``coverage_success``: every goal has a robot within R at the final control step.
* ``strict_success``: coverage_success AND zero collisions in the episode (the paper's success).
* ``coverage``: fraction of goals covered at the final step.
* ``time_to_goals``: first simulated second at which all goals are covered (NaN if never);
  ``time_to_95`` likewise for 95% of the goals.
* ``interventions``: robot-steps whose command the VO safety layer replaced (GPG+VO only).
* ``decision_time``: mean wall seconds per controller call (one call acts for the whole batch
  of ``batch_size`` episodes; ``decision_time_per_episode`` divides by the batch).

`summarize` reports means with 95% intervals: a Wilson score interval for success rates and a
normal approximation (mean +- 1.96 s / sqrt(n)) for the other metrics.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from gpg_mujoco.controllers import METHODS, Controller, load_controller, make_controller
from gpg_mujoco.protocol import SPLITS, split_seed
from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.world import DiskWorld

# ------------------------------------------------------------------------------------------
# Versions and tasks
# ------------------------------------------------------------------------------------------


def code_version() -> str:
    """Package version plus the checked-out commit (read from .git, no subprocess)."""
    from gpg_mujoco import __version__

    root = Path(__file__).resolve().parent.parent / ".git"
    try:
        head = (root / "HEAD").read_text().strip()
        if head.startswith("ref:"):
            ref = head.split(None, 1)[1]
            path = root / ref
            if path.exists():
                sha = path.read_text().strip()
            else:  # packed refs
                sha = next((line.split()[0] for line in (root / "packed-refs").read_text()
                            .splitlines() if line.endswith(ref)), "")
        else:
            sha = head
        return f"{__version__}+g{sha[:10]}" if sha else __version__
    except OSError:
        return __version__


def parse_task(task: str) -> tuple[str, str]:
    """'disks/single_integrator_5' -> ('disks', 'single_integrator_5')."""
    if "/" not in task:
        raise ValueError(f"task must be 'domain/name' (e.g. disks/single_integrator_5), "
                         f"got {task!r}")
    domain, name = task.split("/", 1)
    return domain, name


def load_task(task: str, **overrides: Any) -> WorldConfig:
    from gpg_mujoco.tasks import task_config

    domain, name = parse_task(task)
    if domain == "quadrotors":
        raise ValueError(f"{task} is a quadrotor task, and this path drives disk worlds: load it "
                         f"with gpg_mujoco.suite.quadrotors.task_config, evaluate a policy on it "
                         f"with benchmarks/bench_quadrotor.py --transfer --policy CKPT")
    return task_config(domain, name, **overrides)


# ------------------------------------------------------------------------------------------
# Rollout and summary
# ------------------------------------------------------------------------------------------


def load_points(path: str | Path, name: str = "--goals") -> np.ndarray:
    """An (N, 2) or (N, 3) array of positions from a .npy file or a .csv (comma-separated,
    one point per row, `#` comments)."""
    path = Path(path)
    if path.suffix not in (".npy", ".csv"):
        raise ValueError(f"{name} {path}: give a .npy or .csv file")
    try:
        if path.suffix == ".npy":
            pts = np.load(path, allow_pickle=False)
        else:
            pts = np.loadtxt(path, delimiter=",", ndmin=2, comments="#")
    except OSError as exc:
        raise ValueError(f"{name} {path}: cannot read it ({exc.strerror or exc})") from exc
    except ValueError as exc:
        raise ValueError(f"{name} {path}: not numbers ({exc}); a .csv holds one x,y[,z] point "
                         f"per row, with # for comments and headers") from exc
    pts = np.asarray(pts, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3) or len(pts) < 1 or not np.isfinite(
            pts).all():
        raise ValueError(f"{name} {path}: must hold N x 2 or N x 3 finite numbers, got shape "
                         f"{pts.shape}")
    return pts


def custom_layout(config: WorldConfig, goals: np.ndarray, starts: np.ndarray | None = None,
                  crossings: float | None = None
                  ) -> tuple[WorldConfig, np.ndarray | Callable]:
    """A task on your own goals, set up as the transfer study sets up its formations:
    n_robots from the goals; starts, unless given, a compact block below the goals drawn per
    episode (`transfer.start_block`), so none falls inside the goal area; the horizon long
    enough to cross the layout `crossings` times (`transfer.episode_steps`).

        config, starts = custom_layout(load_task("disks/single_integrator_5"), goals)
        records = rollout(controller, config, 20, seed, goals=goals, starts=starts)
    """
    from gpg_mujoco.studies import transfer

    goals = np.asarray(goals, dtype=np.float64)
    if goals.ndim != 2 or goals.shape[1] != config.dim:
        raise ValueError(f"goals must be (N, {config.dim}) for this {config.dim}-D task, got "
                         f"{goals.shape}")
    config = config.replace(n_robots=len(goals))
    if starts is None:
        rule = lambda g, rng: transfer.start_block(g, rng, config)  # noqa: E731
        probe = transfer.start_block(goals, np.random.default_rng(0), config)
    else:
        rule = probe = np.asarray(starts, dtype=np.float64)
        if rule.shape != goals.shape:
            raise ValueError(f"starts must match the goals' shape {goals.shape}, got "
                             f"{rule.shape}")
    steps = transfer.episode_steps(goals, probe, config, crossings or transfer.CROSSINGS)
    config = config.replace(episode_steps=steps)
    # Walled tasks: the arena must hold the layout (the block may be drawn up to a quarter
    # of the goals' width sideways).
    reach = float(max(np.abs(goals).max(), np.abs(probe).max()) + 0.25 * np.ptp(goals[:, 0]))
    if config.walls and 2 * reach + 1.0 > config.arena:
        config = config.replace(arena_size=2 * reach + 1.0)
    return config, rule


def rollout(controller: Controller, config: WorldConfig, episodes: int = 100, seed: int = 0,
            batch_size: int = 50, method: str = "controller", task: str | None = None,
            progress: bool = False, goals: np.ndarray | None = None,
            starts: np.ndarray | Callable | None = None, trace_every: int = 0,
            coverage_at: tuple[int, ...] = (), first_episode: int = 0, threads: int = 1
            ) -> list[dict[str, Any]]:
    """Run `episodes` episodes of `config` (unshaped reward) and return one record each.

    The episodes are first_episode, first_episode + 1, ... of `seed` (default from 0), so a
    long evaluation can be cut into chunks that give the same records as one run.
    Episodes are run in chunks of `batch_size` in one DiskWorld seeded with `seed`, so episode
    i is laid out from (seed, i) whatever the batch size, every method meets the same layouts,
    and `suite.load(..., task_kwargs={"seed": seed})` or a gymnasium `reset(seed=seed)` starts
    with episode 0. Episodes never share physics, so each record is the same for any batch size.
    With `trace_every` = k > 0 each record also holds "coverage_trace", the fraction of goals
    covered after every k-th control step (coverage over time), and with `coverage_at` (control
    steps) "coverage_at", the [step, coverage] pairs at exactly those steps.
    `threads` (the world's, see `DiskWorld`) steps the batch's episodes, or one large
    episode's sensing, on that many threads; the records are the same for any value.
    """
    if not isinstance(trace_every, int) or trace_every < 0:
        raise ValueError(f"trace_every must be an integer >= 0 (steps), got {trace_every!r}")
    cfg = config.replace(reward="coverage")
    batch_size = max(1, min(batch_size, episodes))
    layouts = {k: v for k, v in (("goals", goals), ("starts", starts)) if v is not None}
    world = DiskWorld(cfg, batch_size=batch_size, seed=seed, threads=threads, **layouts)
    world.seed_episodes(seed, first_episode)
    dt = cfg.control_timestep
    version = code_version()
    records: list[dict[str, Any]] = []
    bar = tqdm(total=episodes, desc=f"evaluate {method}", disable=not progress, leave=False)
    chunk = 0
    while len(records) < episodes:
        obs = world.reset()
        b = batch_size
        first_cover = np.full(b, np.nan)
        first_95 = np.full(b, np.nan)
        finished = np.zeros(b, dtype=bool)
        final: dict[str, np.ndarray] = {}
        robot_coll = np.zeros(b, dtype=np.int64)
        obst_coll = np.zeros(b, dtype=np.int64)
        touched = np.zeros((b, cfg.n_robots), dtype=bool)  # robots in >= 1 contact onset
        path = np.zeros(b)       # mean distance a robot travels (control-step displacements)
        path_95 = np.zeros(b)    # the same until 95 % coverage: without the jitter on a goal
        pos = world.positions
        trace: list[np.ndarray] = []
        at: dict[int, np.ndarray] = {}
        wall = 0.0
        calls = 0
        # Huge swarms: one episode takes minutes, so show progress per control step too.
        steps_bar = tqdm(total=cfg.episode_steps, desc=f"  {cfg.n_robots} robots", unit="step",
                         disable=not progress or cfg.n_robots * b < 1000, leave=False)
        while not finished.all():
            t0 = time.perf_counter()
            actions = controller(obs, world)
            wall += time.perf_counter() - t0
            calls += 1
            res = world.step(actions)
            obs = res.observation
            info = res.info
            live = ~finished
            prev, pos = pos, world.positions
            moved = np.linalg.norm(pos - prev, axis=2).mean(axis=1)
            path += np.where(live, moved, 0.0)
            path_95 += np.where(live & np.isnan(first_95), moved, 0.0)
            robot_coll += np.where(live, info["collisions"], 0)
            obst_coll += np.where(live, info["obstacle_collisions"], 0)
            touched |= live[:, None] & (info["collisions_per_robot"] > 0)
            newly = live & info["all_covered"] & np.isnan(first_cover)
            first_cover[newly] = info["step"][newly] * dt
            near = live & (info["coverage"] >= 0.95) & np.isnan(first_95)
            first_95[near] = info["step"][near] * dt
            if trace_every and calls % trace_every == 0:
                trace.append(info["coverage"].copy())
            if calls in coverage_at:
                at[calls] = info["coverage"].copy()
            ending = live & res.done
            for key in ("all_covered", "coverage", "episode_collisions",
                        "episode_collided_pairs", "physics_unstable", "step"):
                final.setdefault(key, np.zeros_like(info[key]))
                final[key][ending] = info[key][ending]
            finished |= res.done
            steps_bar.update(1)
        interventions = getattr(controller, "episode_interventions", None)
        steps_bar.close()
        for e in range(b):
            if len(records) == episodes:
                break
            covered = bool(final["all_covered"][e]) and not bool(final["physics_unstable"][e])
            collisions = int(robot_coll[e] + obst_coll[e])
            records.append({
                "method": method, "task": task, "n_robots": cfg.n_robots,
                "seed": seed, "chunk": chunk, "episode": first_episode + len(records),
                "coverage_success": covered,
                "strict_success": covered and collisions == 0,
                "coverage": float(final["coverage"][e]),
                "collisions": collisions,
                "robot_collisions": int(robot_coll[e]),
                "obstacle_collisions": int(obst_coll[e]),
                "collided_pairs": int(final["episode_collided_pairs"][e]),
                # Share of robots in at least one onset: tells a few jams (many onsets among
                # a few robots) from contact spread over the whole swarm.
                "robots_touched": float(touched[e].mean()),
                "time_to_goals": float(first_cover[e]),
                "time_to_95": float(first_95[e]),
                "path_length": float(path[e]),
                # A planner slower than CAPT drives farther or waits: this against CAPT's says
                # which (NaN where 95 % was never reached, as time_to_95).
                "path_to_95": float(path_95[e]) if np.isfinite(first_95[e]) else math.nan,
                "interventions": (int(interventions[e]) if interventions is not None
                                  and len(interventions) == b else 0),
                "decision_time": wall / calls,
                "decision_time_per_episode": wall / calls / b,
                "physics_unstable": bool(final["physics_unstable"][e]),
                "steps": int(final["step"][e]),
                "code_version": version,
            })
            if trace_every:  # episodes of one chunk share a horizon: cut each at its end
                steps_e = int(final["step"][e]) // trace_every
                records[-1]["coverage_trace"] = [float(t[e]) for t in trace[:steps_e]]
            if coverage_at:
                records[-1]["coverage_at"] = [[k, float(v[e])] for k, v in sorted(at.items())
                                              if k <= int(final["step"][e])]
            bar.update(1)
        chunk += 1
    bar.close()
    return records


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score 95% interval of a binomial proportion k/n."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def mean_ci(values: Sequence[float | None]) -> dict[str, Any]:
    """Mean and normal-approximation 95 % interval of the finite values (None, NaN and inf
    are left out: an episode that never got there has no time)."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"mean": math.nan, "ci95": [math.nan, math.nan], "n": 0}
    m = float(x.mean())
    half = 1.96 * float(x.std(ddof=1)) / math.sqrt(x.size) if x.size > 1 else 0.0
    return {"mean": m, "ci95": [m - half, m + half], "n": int(x.size)}


def summarize(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Means and 95% intervals (Wilson for success rates, normal approx. for the rest)."""
    if not records:
        raise ValueError("summarize needs at least one record")
    n = len(records)
    out: dict[str, Any] = {
        "episodes": n,
        "method": records[0]["method"], "task": records[0]["task"],
        "n_robots": records[0]["n_robots"], "seed": records[0]["seed"],
        "code_version": records[0]["code_version"],
        "interval": "95%: Wilson score for success rates, normal approximation otherwise",
    }
    for key in ("coverage_success", "strict_success"):
        k = sum(bool(r[key]) for r in records)
        out[key] = {"mean": k / n, "ci95": list(wilson(k, n)), "n": n}
    for key in ("coverage", "collisions", "robot_collisions", "obstacle_collisions",
                "collided_pairs", "time_to_goals", "time_to_95", "path_length",
                "path_to_95", "interventions", "decision_time", "decision_time_per_episode"):
        # records written before a metric existed have no mean of it
        out[key] = mean_ci(np.array([r.get(key, math.nan) for r in records],
                                     dtype=np.float64))
    out["time_to_goals"]["never_covered"] = int(
        sum(math.isnan(r["time_to_goals"]) for r in records))
    out["physics_unstable"] = int(sum(r["physics_unstable"] for r in records))
    return out


def format_summary(s: dict[str, Any]) -> str:
    rows = [f"{s['method']} on {s['task']} (N={s['n_robots']}, {s['episodes']} episodes, "
            f"seed {s['seed']}, {s['code_version']})"]
    for key in ("coverage_success", "strict_success", "coverage", "collisions",
                "collided_pairs", "time_to_goals", "decision_time"):
        v = s[key]
        lo, hi = v["ci95"]
        rows.append(f"  {key:18s} {v['mean']:10.4g}   95% [{lo:.4g}, {hi:.4g}]")
    return "\n".join(rows)


# ------------------------------------------------------------------------------------------
# CLI: gpg-mujoco evaluate
# ------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from gpg_mujoco.cli import add_layout_arguments, int_at_least

    parser.add_argument("--policy", default=None,
                        help="policy checkpoint (policy.pt, a folder holding one, or a shipped "
                             "policy's name such as single_integrator_5)")
    parser.add_argument("--task", default=None,
                        help="domain/task, e.g. disks/single_integrator_5; default: the "
                             "checkpoint's training task (with its overrides)")
    parser.add_argument("--episodes", type=int_at_least(1), default=100)
    parser.add_argument("--n-robots", type=int_at_least(1), default=None)
    parser.add_argument("--split", choices=sorted(SPLITS), default="validation",
                        help="seed split (gpg_mujoco/protocol.py): choose on 'validation', "
                             "report on 'test'")
    parser.add_argument("--seed", type=int_at_least(0), default=None,
                        help="an explicit evaluation seed instead of the split's")
    parser.add_argument("--batch-size", type=int_at_least(1), default=50,
                        help="episodes stepped together (at most --episodes)")
    parser.add_argument("--method", default="gpg", choices=METHODS)
    parser.add_argument("--controller", default=None, metavar="MODULE:FACTORY",
                        help="your own controller, judged like the built-in ones: "
                             "FACTORY(config) returns (obs, world) -> actions "
                             "(docs/controllers.md); needs --task")
    add_layout_arguments(parser, "your own goals (.npy or .csv, N x 2): N robots start in a "
                                 "block below them, drawn per episode, with a horizon scaled "
                                 "to the layout, as in the transfer study")
    parser.add_argument("--stochastic", action="store_true", help="sample policy actions")
    parser.add_argument("--threads", type=int_at_least(1), default=1,
                        help="threads for physics (parallel episodes), sensing and the policy "
                             "(torch); the records are the same for any value")
    parser.add_argument("--json", default=None, help="write summary + records here")


def run(args: argparse.Namespace) -> int:
    from gpg_mujoco.cli import OwnLayout
    from gpg_mujoco.gpg.policy import load_policy
    from gpg_mujoco.sim.observation import ObservationLayout

    torch.set_num_threads(args.threads)
    policy = None
    overrides: dict[str, Any] = {}
    task = args.task
    if args.policy is not None:
        if Path(args.policy).is_dir():  # a shipped policy folder holds policy.pt
            args.policy = str(Path(args.policy) / "policy.pt")
        _, ckpt = load_policy(args.policy)
        meta = ckpt["metadata"]
        if task is None:
            task = meta.get("task")
            overrides = dict(meta.get("task_overrides") or {})
        elif task == meta.get("task"):
            overrides = dict(meta.get("task_overrides") or {})
        else:  # another task: it must sense what the policy was trained on
            from gpg_mujoco.tasks import sensing_of

            overrides = sensing_of(meta)
    if task is None:
        raise SystemExit("evaluate: give --task (or a --policy whose checkpoint stores one)")
    if args.n_robots is not None:
        overrides["n_robots"] = args.n_robots
    config = load_task(task, **overrides)
    own: dict[str, Any] = {}   # the user's goals (and starts), if any
    layout = OwnLayout.read(args.goals, args.starts)
    if layout is not None:
        config, starts = layout.fit(config, task=task, n_robots=args.n_robots)
        own = {"goals": layout.goals, "starts": starts}
    if args.controller is not None:
        if args.policy is not None:
            raise ValueError("--controller and --policy are exclusive: a controller loads "
                             "whatever it needs itself")
        controller = load_controller(args.controller, config)
        method = args.controller
    elif args.method in ("gpg", "gpg_vo"):
        if args.policy is None:
            raise SystemExit(f"evaluate --method {args.method} needs --policy")
        layout = ObservationLayout.from_config(config).to_dict()
        policy, _ = load_policy(args.policy, expected_layout=layout)
        policy.eval()
    if args.controller is None:
        controller = make_controller(args.method, policy, deterministic=not args.stochastic)
        method = args.method
    seed = split_seed(args.split) if args.seed is None else args.seed
    records = rollout(controller, config, args.episodes, seed, args.batch_size,
                      method=method, task=task, progress=True, threads=args.threads, **own)
    summary = summarize(records)
    summary["split"] = args.split if args.seed is None else "explicit seed"
    summary["task_overrides"] = overrides
    summary["policy"] = args.policy
    print(format_summary(summary))
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"summary": summary, "records": records}, indent=1))
        print(f"wrote {path}")
    return 0
