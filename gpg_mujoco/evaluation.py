"""Shared evaluation metrics: every method (GPG, VPG, CAPT, experts) is judged by one rollout.

A *controller* is any callable ``(obs: dict, world: DiskWorld) -> actions (B, N, 2)``; learned
policies plug in through `policy_controller`, baselines through `make_controller`. `rollout`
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

from gpg_mujoco.baselines.capt import CAPTController, assign, plan_capt
from gpg_mujoco.baselines.experts import goal_seeking_action, greedy_assignment
from gpg_mujoco.config import WorldConfig
from gpg_mujoco.observation import PointIndex, free_goal_knn, kdtree
from gpg_mujoco.protocol import SPLITS, split_seed
from gpg_mujoco.world import DiskWorld, saturate

Controller = Callable[[dict[str, np.ndarray], DiskWorld], np.ndarray]
VO_METHODS = ("gpg_vo", "local_greedy_vo")  # methods behind the VO safety layer (`vo` options)
METHODS = ("gpg", "gpg_vo", "capt", "orca", "hungarian", "greedy", "capt_replan",
           "safe_hungarian", "safe_greedy", "local_greedy", "local_greedy_vo")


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
# Controllers
# ------------------------------------------------------------------------------------------


def policy_controller(policy: torch.nn.Module, deterministic: bool = True,
                      generator: torch.Generator | None = None) -> Controller:
    """Wrap a GraphPolicy/MLPPolicy as a controller (mean action when deterministic).

    Sampled actions draw each episode's noise from a generator seeded by the world's
    `episode_seed` when the episode starts, so a stochastic evaluation is reproducible and
    episode i's actions do not depend on the batch; `generator` instead draws all noise from
    one stream (training batches, whose seeds are per chunk)."""
    streams: dict[int, tuple[int, torch.Generator]] = {}

    def episode_noise(world: DiskWorld, shape: torch.Size) -> torch.Tensor:
        noise = torch.empty(shape, dtype=torch.float32)
        for e in range(shape[0]):
            seed = int(world.episode_seed[e])
            if world.steps[e] == 0 or streams.get(e, (None,))[0] != seed:
                streams[e] = (seed, torch.Generator().manual_seed(seed))
            noise[e] = torch.randn(shape[1:], generator=streams[e][1])
        return noise

    def control(obs: dict[str, np.ndarray], world: DiskWorld) -> np.ndarray:
        feats = torch.from_numpy(obs["features"])
        graph = torch.from_numpy(obs["graph"])
        if deterministic or generator is not None:
            a = policy.act(feats, graph, deterministic=deterministic, generator=generator)
        else:
            mean = policy.act(feats, graph, deterministic=True)
            with torch.no_grad():
                a = mean + episode_noise(world, mean.shape).to(mean.dtype) * policy.log_std.exp()
        return a.numpy().astype(np.float64)

    return control


def velocity_command(world: DiskWorld, v_des: np.ndarray, k_v: float = 4.0) -> np.ndarray:
    """Normalised action that makes the robots track the desired velocity v_des (B, N, 2) m/s.

    Single integrator: the action *is* a velocity, u = v_des / max_speed. Point mass: a
    first-order velocity loop with drag feed-forward, u = (drag v_des + k_v (v_des - v)) / a_max.
    """
    cfg = world.config
    if cfg.dynamics == "single_integrator":
        return v_des / cfg.max_speed
    drag = cfg.drag / cfg.robot_mass
    acc = drag * v_des + k_v * (v_des - world.velocities)
    return acc / cfg.max_accel


def _assign_batch(pos: np.ndarray, goals: np.ndarray, greedy: bool = False) -> np.ndarray:
    """Goal of each robot (B, N, d) under the squared-distance (or greedy) assignment."""
    pick = greedy_assignment if greedy else assign
    return np.stack([goals[b][pick(pos[b], goals[b])] for b in range(pos.shape[0])])


def _goal_seeking(delta: np.ndarray, speed: float, tau: float) -> np.ndarray:
    """Velocity (m/s) towards targets at `speed`, slowing to stop on them within tau."""
    return speed * goal_seeking_action(np.zeros_like(delta), delta, speed, tau)


def avoid_obstacles(world: DiskWorld, v: np.ndarray, margin: float = 0.3,
                    push: float = 0.0) -> np.ndarray:
    """Remove the velocity component into nearby obstacles and slide along them instead.

    With `push` > 0 (m/s) a robot inside the margin is also pushed away from the obstacle, at
    up to `push` at contact (the restoring force `separate_robots` explains)."""
    cfg = world.config
    if cfg.n_obstacles == 0:
        return v
    pos = world.positions
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    away = np.zeros_like(v)
    for k in range(cfg.n_obstacles):
        rel = pos - world.obstacles[:, None, k, :]
        dist = np.linalg.norm(rel, axis=-1, keepdims=True)
        n = rel / np.maximum(dist, 1e-9)
        clearance = dist - (cfg.obstacle_radius + cfg.robot_radius)
        w = np.clip(1.0 - clearance / margin, 0.0, 1.0)
        inward = np.maximum(0.0, -(v * n).sum(-1, keepdims=True))
        t = np.concatenate([-n[..., 1:], n[..., :1]], axis=-1)
        side = np.where((v * t).sum(-1, keepdims=True) >= 0, 1.0, -1.0)
        v = v + w * inward * (n + side * t)
        if push:
            away += w * push * n
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.minimum(1.0, speed / np.maximum(norm, 1e-9)) + away


def separate_robots(world: DiskWorld, v: np.ndarray, margin: float = 0.12,
                    push: float = 0.0) -> np.ndarray:
    """Remove the approaching component of velocity between robots closer than 2r + margin.

    With `push` > 0 (m/s) such robots are also pushed apart, at up to `push` at contact
    (linear in the gap, as the removal is). Removal alone leaves contact marginally stable:
    a robot that imitates it with a small bias towards a neighbour drifts into it, while the
    push gives the imitated behaviour a restoring force. Sparse over the pairs within reach
    (KD-tree per episode), so it runs at any N.
    """
    cfg = world.config
    pos = world.positions
    reach = 2 * cfg.robot_radius + margin
    out = v.copy()
    for b in range(pos.shape[0]):
        pairs = kdtree(pos[b]).query_pairs(reach, output_type="ndarray")
        if not len(pairs):
            continue
        i, j = pairs[:, 0], pairs[:, 1]
        rel = pos[b, i] - pos[b, j]                                     # i - j
        dist = np.linalg.norm(rel, axis=-1, keepdims=True)
        n = rel / np.maximum(dist, 1e-9)
        w = np.clip(1.0 - (dist - 2 * cfg.robot_radius) / margin, 0.0, 1.0)
        # i is pushed along +n when closing on j, j along -n when closing on i
        close_i = np.maximum(0.0, -(v[b, i] * n).sum(-1, keepdims=True))
        close_j = np.maximum(0.0, (v[b, j] * n).sum(-1, keepdims=True))
        np.add.at(out[b], i, w * (close_i + push) * n)
        np.add.at(out[b], j, -w * (close_j + push) * n)
    return out


def nearest_free_goals(world: DiskWorld) -> tuple[np.ndarray, np.ndarray]:
    """Each robot's nearest goal that no other robot occupies (B,N,d), and whether it has one.

    A robot on a goal keeps it. This is what `sense_free_goals` lets a robot see: its first
    goal slot.
    """
    cfg = world.config
    pos = world.positions
    target = pos.copy()
    found = np.zeros(pos.shape[:2], dtype=bool)
    for b in range(pos.shape[0]):
        occupant, nearest = PointIndex(pos[b]).query(world.goals[b], 1, bound=cfg.goal_radius)
        idx, dist = free_goal_knn(world.goals[b], nearest[:, 0], occupant[:, 0], pos[b], 1,
                                  cfg.goal_radius)
        found[b] = np.isfinite(dist[:, 0])
        target[b, found[b]] = world.goals[b, idx[found[b], 0]]
    return target, found


def local_greedy_controller(world: DiskWorld, tau: float = 0.15, robot_margin: float = 0.12,
                            obstacle_margin: float = 0.3, safety: bool = True,
                            robot_push: float = 0.0, obstacle_push: float = 0.0) -> np.ndarray:
    """Decentralised reference and imitation expert: full speed to the nearest free goal.

    Every input is local (the nearest unoccupied goal, the robots about to touch, nearby
    obstacles), so a policy with `sense_free_goals` can represent it exactly, at any N:
    unlike the assignment experts, it does not ask a robot to know where the whole swarm is.
    """
    cfg = world.config
    target, _ = nearest_free_goals(world)
    v = _goal_seeking(target - world.positions, cfg.max_speed, tau)
    if safety:
        v = avoid_obstacles(world, v, margin=obstacle_margin, push=obstacle_push)
        v = separate_robots(world, v, margin=robot_margin, push=robot_push)
    return velocity_command(world, v)


def local_greedy_vo_expert(world: DiskWorld, horizon: float = 1.0, radius_margin: float = 0.1,
                           lag_compensation: bool = True, **greedy_kwargs: Any) -> np.ndarray:
    """`local_greedy_controller` behind the VO safety layer (GPG+VO's backup, `safety.py`).

    The nearest-free-goal rule alone jams in crowds (at N = 100 on the transfer study's
    block-start layouts 0.89-1 of the robots touch another); behind velocity obstacles it
    covers the same goals with next to no contact. Still decentralised: ORCA uses each
    robot's nearby robots and their velocities (`sense_robot_velocities` shows a policy
    those of the robots it senses), so it is a DAgger expert a student can see enough to
    follow (how far that carries to large N:
    experiments/crowd_variants/transfer_free_goals_vo*.toml).
    `lag_compensation=False` is the layer before it allowed for the servo's lag, which the
    shipped students were taught by.
    """
    from gpg_mujoco.safety import VOSafetyLayer

    layer = VOSafetyLayer(lambda obs, w: local_greedy_controller(w, **greedy_kwargs),
                          horizon=horizon, radius_margin=radius_margin,
                          lag_compensation=lag_compensation)
    labels = layer({}, world)
    # Labels as the world applies them: a lag-compensated command may exceed the unit disc
    # (the uncompensated layer's never do, and stay bit-for-bit as they were).
    return saturate(labels) if lag_compensation else labels


def capt_replan_expert(world: DiskWorld, tau: float = 0.5, speed_fraction: float = 1.0,
                       safety: bool = True, shared: bool = True,
                       greedy: bool = False, robot_margin: float = 0.12,
                       obstacle_margin: float = 0.3, robot_push: float = 0.0,
                       obstacle_push: float = 0.0) -> np.ndarray:
    """Collision-aware imitation expert, re-planned from the current state every call.

    CAPT from the current positions: squared-distance assignment and one shared time scaling
    (every robot moves at dist_i / t_f with t_f = max_j dist_j / v), so robots arrive together;
    near the goals the speed decays as dist / tau. With shared=False every robot moves at its
    own top speed (easier to imitate from local views); greedy=True uses the greedy
    nearest-pair assignment instead of the optimal one. Adds a sliding rule around obstacles
    and removes closing velocity between robots about to touch. Memoryless: DAgger-friendly.
    """
    cfg = world.config
    pos = world.positions
    target = _assign_batch(pos, world.goals, greedy=greedy)
    delta = target - pos
    dist = np.linalg.norm(delta, axis=-1, keepdims=True)
    v_max = cfg.max_speed * speed_fraction
    longest = dist.max(axis=1, keepdims=True) if shared else dist
    t_f = np.maximum(longest / v_max, tau)
    v = delta / t_f
    if safety:
        v = avoid_obstacles(world, v, margin=obstacle_margin, push=obstacle_push)
        v = separate_robots(world, v, margin=robot_margin, push=robot_push)
    return velocity_command(world, v)


def hungarian_controller(world: DiskWorld, tau: float | None = None) -> np.ndarray:
    """Full-speed straight to the squared-distance assignment (re-solved each call)."""
    cfg = world.config
    pos = world.positions
    delta = _assign_batch(pos, world.goals) - pos
    return velocity_command(world, _goal_seeking(delta, cfg.max_speed,
                                                 tau or cfg.control_timestep))


def greedy_controller(world: DiskWorld, tau: float | None = None) -> np.ndarray:
    cfg = world.config
    pos = world.positions
    delta = _assign_batch(pos, world.goals, greedy=True) - pos
    return velocity_command(world, _goal_seeking(delta, cfg.max_speed,
                                                 tau or cfg.control_timestep))


class CAPTBaseline:
    """The CAPT oracle: one plan per episode from its start, tracked open-loop in time.

    Planned at the robots' own limits, as the learned policies run: single integrators at
    max_speed; point masses to the actuator's max_accel, drag included (`final_time`). The
    tracking loop has no headroom left, so a robot that lags its plan saturates: CAPT's time
    is what the simulated robots achieve (`time_to_goals`), not the plan's t_f.
    """

    def __init__(self) -> None:
        self.plans: dict[int, CAPTController] = {}

    def __call__(self, obs: dict[str, np.ndarray], world: DiskWorld) -> np.ndarray:
        cfg = world.config
        pos, vel = world.positions, world.velocities
        out = np.zeros_like(pos)
        point_mass = cfg.dynamics == "point_mass"
        for b in range(world.batch_size):
            if world.steps[b] == 0 or b not in self.plans:
                plan = plan_capt(pos[b], world.goals[b], v_max=cfg.max_speed,
                                 a_max=cfg.max_accel if point_mass else None,
                                 profile="cubic" if point_mass else "linear",
                                 drag=cfg.drag / cfg.robot_mass if point_mass else 0.0)
                self.plans[b] = CAPTController.from_config(plan, cfg.replace(
                    damping=cfg.drag) if point_mass else cfg)
            t = world.steps[b] * cfg.control_timestep
            out[b] = self.plans[b](t, pos[b], vel[b])
        return out


def make_controller(method: str, policy: torch.nn.Module | None = None,
                    deterministic: bool = True, vo: dict[str, Any] | None = None
                    ) -> Controller:
    """Controller for a method name (see METHODS); "gpg" needs a policy. `vo`: keyword
    arguments of the VO safety layer for "gpg_vo" and "local_greedy_vo" (e.g.
    {"lag_compensation": False}); the other methods refuse them."""
    vo = dict(vo or {})
    if vo:
        from gpg_mujoco.safety import check_layer_options

        if method not in VO_METHODS:
            raise ValueError(f"vo options {sorted(vo)} apply to methods gpg_vo and "
                             f"local_greedy_vo, not {method!r}")
        check_layer_options(vo)
    if method == "gpg":
        if policy is None:
            raise ValueError("method 'gpg' needs --policy")
        return policy_controller(policy, deterministic=deterministic)
    if method == "gpg_vo":  # GPG with the velocity-obstacle safety backup
        from gpg_mujoco.safety import VOSafetyLayer

        if policy is None:
            raise ValueError("method 'gpg_vo' needs --policy")
        return VOSafetyLayer(policy_controller(policy, deterministic=deterministic), **vo)
    if method == "orca":
        from gpg_mujoco.baselines.orca import ORCABaseline

        return ORCABaseline()
    if method == "capt":
        return CAPTBaseline()
    if method == "hungarian":
        return lambda obs, world: hungarian_controller(world)
    if method == "greedy":
        return lambda obs, world: greedy_controller(world)
    if method == "capt_replan":
        return lambda obs, world: capt_replan_expert(world)
    if method == "safe_hungarian":
        return lambda obs, world: capt_replan_expert(world, shared=False)
    if method == "safe_greedy":
        return lambda obs, world: capt_replan_expert(world, shared=False, greedy=True)
    if method == "local_greedy":
        return lambda obs, world: local_greedy_controller(world)
    if method == "local_greedy_vo":
        if vo:
            from gpg_mujoco.safety import VOSafetyLayer

            return VOSafetyLayer(lambda obs, w: local_greedy_controller(w), **vo)
        return lambda obs, world: local_greedy_vo_expert(world)
    raise ValueError(f"unknown method {method!r}; choose from {METHODS}")


# ------------------------------------------------------------------------------------------
# Rollout and summary
# ------------------------------------------------------------------------------------------


def load_controller(spec: str, config: WorldConfig) -> Controller:
    """A user's controller from "package.module:factory": `factory(config)` returns the
    `(obs, world) -> actions` callable (docs/controllers.md). The current directory is
    searched first, as `python -m` does, so a module beside the user's work needs no install."""
    import importlib
    import os
    import sys

    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr.isidentifier():
        raise ValueError(f"--controller must be package.module:factory, got {spec!r}")
    if os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"--controller {spec}: cannot import {module_name!r} ({exc})") from exc
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise ValueError(f"--controller {spec}: {module_name} has no callable {attr!r}")
    controller = factory(config)
    if not callable(controller):
        raise ValueError(f"--controller {spec}: {attr}(config) returned "
                         f"{type(controller).__name__}, not a callable (obs, world) -> actions")
    return controller


def load_points(path: str | Path, name: str = "--goals") -> np.ndarray:
    """An (N, 2) or (N, 3) array of positions from a .npy file or a .csv (comma-separated,
    one point per row, `#` comments)."""
    path = Path(path)
    try:
        if path.suffix == ".npy":
            pts = np.load(path, allow_pickle=False)
        elif path.suffix == ".csv":
            pts = np.loadtxt(path, delimiter=",", ndmin=2, comments="#")
        else:
            raise ValueError(f"{name} {path}: give a .npy or .csv file")
    except OSError as exc:
        raise ValueError(f"{name} {path}: cannot read it ({exc.strerror or exc})") from exc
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
    from gpg_mujoco import transfer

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
            coverage_at: tuple[int, ...] = (), first_episode: int = 0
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
    """
    if not isinstance(trace_every, int) or trace_every < 0:
        raise ValueError(f"trace_every must be an integer >= 0 (steps), got {trace_every!r}")
    cfg = config.replace(reward="coverage")
    batch_size = max(1, min(batch_size, episodes))
    layouts = {k: v for k, v in (("goals", goals), ("starts", starts)) if v is not None}
    world = DiskWorld(cfg, batch_size=batch_size, seed=seed, **layouts)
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
            path += np.where(live, np.linalg.norm(pos - prev, axis=2).mean(axis=1), 0.0)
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
                "interventions", "decision_time", "decision_time_per_episode"):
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
    from gpg_mujoco.cli import int_at_least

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
    parser.add_argument("--goals", default=None, metavar="FILE",
                        help="your own goals (.npy or .csv, N x 2): N robots start in a block "
                             "below them, drawn per episode, with a horizon scaled to the "
                             "layout, as in the transfer study")
    parser.add_argument("--starts", default=None, metavar="FILE",
                        help="fixed starts for --goals (same format and N)")
    parser.add_argument("--stochastic", action="store_true", help="sample policy actions")
    parser.add_argument("--json", default=None, help="write summary + records here")


def run(args: argparse.Namespace) -> int:
    from gpg_mujoco.observation import ObservationLayout
    from gpg_mujoco.policy import load_policy

    torch.set_num_threads(1)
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
    if args.starts is not None and args.goals is None:
        raise ValueError("--starts needs --goals")
    if args.goals is not None:
        goals = load_points(args.goals, "--goals")
        if args.n_robots is not None and args.n_robots != len(goals):
            raise ValueError(f"--n-robots {args.n_robots} but --goals holds {len(goals)} "
                             f"goals; leave --n-robots out")
        starts = None if args.starts is None else load_points(args.starts, "--starts")
        config, starts = custom_layout(config, goals, starts)
        own = {"goals": goals, "starts": starts}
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
                      method=method, task=task, progress=True, **own)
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
