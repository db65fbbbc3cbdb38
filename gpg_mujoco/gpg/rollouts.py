"""Rollout backends: who runs the training episodes, in-process or on Ray actors.

A training batch is split into *chunks*: fixed groups of episodes of one task (a stage that
mixes layouts has at least one chunk per task). Chunk c of iteration seed s is always seeded
with (s, c), so the trajectories are a function of the spec alone, whichever backend runs the
chunks and in whatever order they finish: `InProcessRollouts` steps them one after the other
in this process, `RayRollouts` gives each Ray actor a fixed share of the chunks, sends it the
weights once per iteration and gathers the chunks in order. The learner stays in the driver.

Because a chunk is a pure function of (weights, chunk seed), a Ray actor that dies (a crash,
the OOM killer, a lost node) is restarted by Ray, which re-runs the lost `collect` on it: the
run goes on with the trajectories it would have had (up to `ACTOR_RESTARTS` per actor).

Ray is imported only by `RayRollouts` (`pip install .[ray]`).
"""

from __future__ import annotations

import copy
import functools
import os
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from gpg_mujoco.controllers import expert as expert_labels
from gpg_mujoco.safety import VOSafetyLayer
from gpg_mujoco.sim import reward as rw
from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.observation import DENSE_MAX, sensed_surfaces
from gpg_mujoco.sim.world import DiskWorld
from gpg_mujoco.tasks import sensing_world

BACKENDS = ("inprocess", "ray")
ACTOR_RESTARTS = 3  # per Ray rollout actor and stage; one more death ends the run


def supports_robot_credit(config: Any) -> bool:
    """Per-robot difference rewards: disk worlds, shaped reward, 2..DENSE_MAX robots."""
    return (isinstance(config, WorldConfig) and config.reward == "shaped"
            and 2 <= config.n_robots <= DENSE_MAX)


def make_world(config: Any, batch_size: int, seed: int) -> Any:
    """The world of a task config: DiskWorld, or QuadrotorWorld for a QuadrotorConfig."""
    from gpg_mujoco.quadrotor import QuadrotorConfig, QuadrotorWorld

    if isinstance(config, QuadrotorConfig):
        return QuadrotorWorld(config, batch_size=batch_size, seed=seed)
    return DiskWorld(config, batch_size=batch_size, seed=seed)


EXTRAS = ("hold", "robot", "robot_progress", "clearance")  # optional records: `collect`
PROGRESS_CAP = 2.5  # m: free_progress counts farther goals as this far (the sense_clip)


def clearance(obs: dict[str, np.ndarray], config: WorldConfig) -> np.ndarray:
    """Each robot's gap (B, N) to the nearest sensed robot or obstacle surface (inf: none).

    Taken from the observation itself (relative vectors, nearest first), so it is what the
    robot could see; it marks the near-contact states where the expert's safety term acts.
    """
    gaps = [np.full(obs["velocity"].shape[:2], np.inf)]
    for _, _, gap, mask in sensed_surfaces(obs, config).values():
        gaps.append(np.where(mask > 0, gap, np.inf).min(axis=2))
    return np.minimum.reduce(gaps)


def collect(policy: torch.nn.Module, world: DiskWorld, seed: list[int],
            expert: str | None = None, beta: float = 0.0,
            expert_kwargs: dict[str, Any] | None = None,
            extras: tuple[str, ...] = (), sample: bool = False,
            safety: dict[str, Any] | None = None) -> dict[str, Any]:
    """Roll out one batch of episodes (all reset together) and return stacked tensors.

    Policy-gradient collection (expert=None): actions sampled from the policy.
    DAgger collection: per episode, execute the expert (prob. beta) or the policy mean; the
    expert's action is recorded as the label at every step.
    With an expert and `sample`, the policy's sampled actions are executed and the expert only
    labels the states: a policy-gradient batch that also carries labels (a GPG stage's
    behaviour-cloning anchor, `TrainConfig.bc`); `beta` is then ignored.
    `extras` adds records only some estimators need (they cost a proximity pass per step):
    "hold" the reward each observed state earns at rest (`hold_rewards`, T x B), "robot" the
    per-robot difference rewards and their rest values (`robot_rewards`,
    `robot_hold_rewards`, T x B x N; disk worlds with the shaped reward, 2-128 robots),
    "clearance" each robot's gap to the nearest sensed surface (`clearance`, T x B x N; with an
    expert only, for the near-contact weighted loss).
    `safety` (VOSafetyLayer keyword arguments) puts the GPG+VO safety layer in the loop: the
    recorded action stays the policy's own (its log-probability is what the update weighs),
    the executed one is the layer's, and every robot-step the layer overrides costs
    `penalty` in the team reward and in that robot's share (the paper trains GPG+VO so,
    that the policy learns not to need the backup). The batch's "interventions" is the mean
    number of overridden robot-steps per episode, its "push" the mean per robot-step of what
    a `push_penalty` world charges (`reward.push_into_neighbours`; 0 without one).
    """
    unknown = sorted(set(extras) - set(EXTRAS))
    if unknown:
        raise ValueError(f"unknown extras {unknown}; choose from {list(EXTRAS)}")
    world.seed_episodes(seed)
    gen = torch.Generator().manual_seed(int(np.random.SeedSequence(seed).generate_state(1)[0]))
    obs = world.reset()
    steps = world.config.episode_steps
    b = world.batch_size
    use_expert = torch.rand(b, generator=gen).numpy() < (0.0 if sample else beta)
    feats, graphs, acts, labels, gaps, rewards, holds = [], [], [], [], [], [], []
    cov, coll, success = [], [], None
    wc = sensing_world(world.config)  # quadrotors: the embedded 3-D world
    # Per-robot credit (difference rewards, dense: training-sized teams) for disk worlds
    # with the shaped reward.
    per_robot = bool({"robot", "robot_progress"} & set(extras)) and supports_robot_credit(
        world.config)
    if "robot_progress" in extras:  # each robot answers for its nearest free goal
        share = functools.partial(rw.free_goal_progress, goal_radius=world.config.goal_radius,
                                  cap=PROGRESS_CAP)
    else:
        share = rw.difference_reward
    shares = [share(world.goals, world.positions)] if per_robot else []
    robot_rewards = []
    layer = None if safety is None else VOSafetyLayer(None, **safety)
    interventions = np.zeros(b)
    pushes = []  # per robot-step push into neighbours, where the world charges it
    with torch.no_grad():
        for _ in range(steps):
            f = torch.from_numpy(obs["features"])
            g = torch.from_numpy(obs["graph"])
            if expert is None or sample:
                a = policy.act(f, g, deterministic=False, generator=gen).numpy()
            if expert is not None:
                label = expert_labels(expert)(world, **(expert_kwargs or {}))
                if not sample:
                    mean = policy.act(f, g, deterministic=True).numpy()
                    a = np.where(use_expert[:, None, None], label, mean)
                labels.append(torch.from_numpy(label.astype(np.float32)))
                if "clearance" in extras:
                    gaps.append(torch.from_numpy(clearance(obs, world.config)
                                                 .astype(np.float32)))
            a = a.astype(np.float64)
            feats.append(f)
            graphs.append(g)
            if "hold" in extras:
                holds.append(rw.hold_reward(world.goals, world.positions, wc.reward,
                                            wc.goal_radius))
            acts.append(torch.from_numpy(a.astype(np.float32)))
            if layer is None:
                res = world.step(a)
                rewards.append(res.reward)
            else:  # GPG+VO: the layer's actions act, its overrides are charged
                res = world.step(layer.filter(a, world))
                rewards.append(res.reward + layer.penalty_reward())
                interventions += layer.step_interventions
            obs = res.observation
            cov.append(res.info["coverage"])
            if "crashes" in res.info:  # quadrotors: robots crashed this step (any cause)
                coll.append(res.info["crashes"])
            else:
                coll.append(res.info["collisions"] + res.info["obstacle_collisions"])
            push = res.info.get("push_per_robot")
            if push is not None:
                pushes.append(push.mean())
            if per_robot:  # D_i of the new state, minus each robot's own collision onsets
                shares.append(share(world.goals, world.positions))
                robot_rewards.append(shares[-1] - wc.collision_penalty
                                     * res.info["collisions_per_robot"])
                if push is not None:  # and its own pushing into neighbours
                    robot_rewards[-1] -= wc.push_penalty * push
                if layer is not None:
                    robot_rewards[-1] += layer.penalty_per_robot()
            success = res.info["success"]
    final = np.asarray(cov[-1])
    return {
        "features": torch.stack(feats), "graph": torch.stack(graphs),
        "actions": torch.stack(acts),
        "labels": torch.stack(labels) if labels else None,
        "clearance": torch.stack(gaps) if gaps else None,  # (T, B, N)
        "rewards": np.stack(rewards),
        "hold_rewards": np.stack(holds) if holds else None,  # (T, B) rest reward per state
        # (T, B, N) per-robot difference rewards and the hold reward of each robot's share
        "robot_rewards": np.stack(robot_rewards) if per_robot else None,
        "robot_hold_rewards": np.stack(shares[:-1]) if per_robot else None,
        "final_coverage": float(np.mean(final)),
        "coverage_success": float(np.mean(final >= 1.0)),
        "strict_success": float(np.mean(success)),
        "collisions": float(np.sum(coll) / b),
        "interventions": float(interventions.mean()),
        "push": float(np.mean(pushes)) if pushes else 0.0,
        "episodes": b,
    }


def merge(batches: list[dict[str, Any]]) -> dict[str, Any]:
    """Concatenate chunk batches along the episode axis; statistics weighted by episodes."""
    if len(batches) == 1:
        return batches[0]
    w = np.array([bt["episodes"] for bt in batches], dtype=np.float64)
    out: dict[str, Any] = {
        k: torch.cat([bt[k] for bt in batches], dim=1)
        for k in ("features", "graph", "actions")
    }
    for k in ("labels", "clearance"):
        out[k] = (None if batches[0][k] is None
                  else torch.cat([bt[k] for bt in batches], dim=1))
    for k in ("rewards", "hold_rewards", "robot_rewards", "robot_hold_rewards"):
        parts = [bt[k] for bt in batches]
        same = all(p is not None and p.shape[2:] == parts[0].shape[2:] for p in parts)
        out[k] = np.concatenate(parts, axis=1) if same else None  # per robot: one N only
    for k in ("final_coverage", "coverage_success", "strict_success", "collisions",
              "interventions", "push"):
        out[k] = float(np.dot(w, [bt[k] for bt in batches]) / w.sum())
    out["episodes"] = int(w.sum())
    return out


@dataclass(frozen=True)
class Chunk:
    """`episodes` episodes of `config`, seeded by the iteration seed plus [index]."""

    index: int
    config: WorldConfig
    episodes: int


def plan_chunks(configs: list[WorldConfig], batch_episodes: int, chunks: int = 1
                ) -> list[Chunk]:
    """Split `batch_episodes` evenly over the tasks, and each task's share into `chunks`.

    Every chunk must hold at least one episode, and all tasks must share the number of robots
    and the episode length (the batch is one (T, B, N, ...) tensor).
    """
    if not configs:
        raise ValueError("plan_chunks needs at least one task config")
    if chunks < 1:
        raise ValueError(f"rollout_chunks must be >= 1, got {chunks}")
    shapes = {(c.n_robots, c.episode_steps) for c in configs}
    if len(shapes) != 1:
        raise ValueError(f"mixed-layout tasks must share n_robots and episode_steps, got "
                         f"(n_robots, episode_steps) = {sorted(shapes)}")
    parts = len(configs) * chunks
    if batch_episodes < parts:
        raise ValueError(f"batch_episodes = {batch_episodes} must be >= tasks x rollout_chunks "
                         f"= {len(configs)} x {chunks} = {parts}")
    sizes = [batch_episodes // parts + (1 if i < batch_episodes % parts else 0)
             for i in range(parts)]
    return [Chunk(i, configs[i // chunks], sizes[i]) for i in range(parts)]


def chunk_seed(seed: list[int], chunk: Chunk, n_chunks: int) -> list[int]:
    # A single chunk keeps the plain iteration seed (the run before chunking existed).
    return list(seed) if n_chunks == 1 else [*seed, chunk.index]


class RolloutBackend(Protocol):
    """What the training loop needs: one merged batch per call, then close()."""

    chunks: list[Chunk]

    def collect(self, policy: torch.nn.Module, seed: list[int], expert: str | None = None,
                beta: float = 0.0, expert_kwargs: dict[str, Any] | None = None,
                sample: bool = False) -> dict[str, Any]: ...

    def close(self) -> None: ...


class InProcessRollouts:
    """Every chunk is a DiskWorld in this process (the default backend)."""

    def __init__(self, chunks: list[Chunk], seed: int = 0, extras: tuple[str, ...] = (),
                 safety: dict[str, Any] | None = None) -> None:
        self.chunks = chunks
        self.extras = tuple(extras)
        self.safety = safety
        self.worlds = [make_world(c.config, c.episodes, seed) for c in chunks]

    def collect(self, policy: torch.nn.Module, seed: list[int], expert: str | None = None,
                beta: float = 0.0, expert_kwargs: dict[str, Any] | None = None,
                sample: bool = False) -> dict[str, Any]:
        n = len(self.chunks)
        return merge([collect(policy, w, chunk_seed(seed, c, n), expert, beta, expert_kwargs,
                              self.extras, sample, self.safety)
                      for c, w in zip(self.chunks, self.worlds, strict=True)])

    def close(self) -> None:
        self.worlds = []


class _RolloutWorker:
    """A Ray actor: owns the worlds of its chunks and a private copy of the policy.

    It keeps no state between calls that the trajectories depend on (each `collect` loads the
    weights and reseeds the worlds), so a restarted one, built afresh from the same arguments,
    returns the same chunks.
    """

    def __init__(self, chunks: list[Chunk], policy: torch.nn.Module, n_chunks: int,
                 seed: int, extras: tuple[str, ...] = (),
                 safety: dict[str, Any] | None = None) -> None:
        torch.set_num_threads(1)
        self.chunks = chunks
        self.n_chunks = n_chunks
        self.extras = tuple(extras)
        self.safety = safety
        self.policy = policy
        self.worlds = [make_world(c.config, c.episodes, seed) for c in chunks]

    def collect(self, weights: dict[str, torch.Tensor], seed: list[int], expert: str | None,
                beta: float, expert_kwargs: dict[str, Any] | None, sample: bool = False
                ) -> list[dict[str, Any]]:
        self.policy.load_state_dict(weights)
        return [collect(self.policy, w, chunk_seed(seed, c, self.n_chunks), expert, beta,
                        expert_kwargs, self.extras, sample, self.safety)
                for c, w in zip(self.chunks, self.worlds, strict=True)]


class RayRollouts:
    """Chunks spread round-robin over `actors` Ray actors; weights sent once per iteration.

    Connects to RAY_ADDRESS when set, else starts (or reuses) a local Ray. Each actor may be
    restarted `restarts` times, and a `collect` it was running when it died is re-run on it.
    """

    worker_class: type = _RolloutWorker

    def __init__(self, chunks: list[Chunk], policy: torch.nn.Module, actors: int = 2,
                 seed: int = 0, extras: tuple[str, ...] = (),
                 safety: dict[str, Any] | None = None, restarts: int = ACTOR_RESTARTS
                 ) -> None:
        try:
            import ray
        except ImportError as exc:  # pragma: no cover - depends on the extra
            raise ImportError("the Ray rollout backend needs Ray: pip install .[ray]") from exc
        if actors < 1:
            raise ValueError(f"ray actors must be >= 1, got {actors}")
        self._ray = ray
        if not ray.is_initialized():
            ray.init(address=os.environ.get("RAY_ADDRESS"), ignore_reinit_error=True,
                     log_to_driver=False)
        self.chunks = chunks
        actors = min(actors, len(chunks))
        worker = ray.remote(num_cpus=1, max_restarts=restarts,
                            max_task_retries=restarts)(self.worker_class)
        self.shares = [chunks[a::actors] for a in range(actors)]
        self.actors = [worker.remote(share, copy.deepcopy(policy), len(chunks), seed,
                                     tuple(extras), safety)
                       for share in self.shares]

    def collect(self, policy: torch.nn.Module, seed: list[int], expert: str | None = None,
                beta: float = 0.0, expert_kwargs: dict[str, Any] | None = None,
                sample: bool = False) -> dict[str, Any]:
        ray = self._ray
        weights = ray.put({k: v.detach().clone() for k, v in policy.state_dict().items()})
        parts = ray.get([a.collect.remote(weights, list(seed), expert, beta, expert_kwargs,
                                          sample)
                         for a in self.actors])
        by_index = {c.index: bt for share, got in zip(self.shares, parts, strict=True)
                    for c, bt in zip(share, got, strict=True)}
        return merge([by_index[c.index] for c in self.chunks])

    def close(self) -> None:
        for a in self.actors:
            self._ray.kill(a)
        self.actors = []


def make_backend(name: str, chunks: list[Chunk], policy: torch.nn.Module, seed: int = 0,
                 actors: int = 2, extras: tuple[str, ...] = (),
                 safety: dict[str, Any] | None = None) -> RolloutBackend:
    """The backend `name`; `extras` are the optional records each batch carries and `safety`
    the VO layer's arguments when it is in the loop (`collect`)."""
    if name == "inprocess":
        return InProcessRollouts(chunks, seed=seed, extras=extras, safety=safety)
    if name == "ray":
        return RayRollouts(chunks, policy, actors=actors, seed=seed, extras=extras,
                           safety=safety)
    raise ValueError(f"unknown rollout backend {name!r}; choose from {list(BACKENDS)}")
