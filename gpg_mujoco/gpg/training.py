"""Graph Policy Gradient training, CleanRL-style: one file, read it top to bottom.

A training *spec* (train/*.toml) is a curriculum: a `[defaults]` table of `TrainConfig` fields
and a list of `[[stages]]`, each a partial override of the defaults. Each stage starts from the
previous stage's weights. Within a stage:

1. optional imitation warm start (`[stages.imitation]`): DAgger towards a centralised expert.
   Each iteration rolls out `batch_episodes` episodes in which the *executed* action is the
   expert's with probability beta (linearly annealed from beta_start to beta_end, drawn per
   episode) and the policy's mean otherwise; the policy mean is regressed (MSE) onto the
   expert's action at every visited state, for `epochs` passes over that iteration's data.
2. `iterations` of policy gradient (the paper's GPG): B episodes batched in one DiskWorld,
   joint log-prob = SUM of per-robot log-probs, discounted reward-to-go (gamma 0.95), baseline,
   advantage normalisation, Adam, gradient-norm clipping. Baseline "time": b_t = mean over the
   batch of the reward-to-go at step t (every episode starts at the same t, so this is a
   time-dependent average return; no learned critic). Baseline "hold" first subtracts the
   discounted return of holding the current state still (`hold_value`), a state baseline
   that needs no critic. Optional PPO-style clipped epochs
   (`[stages.ppo]`) reuse each batch for several clipped-ratio updates. Optional `safety`
   (`SafetyConfig`) trains GPG+VO: the VO layer filters the executed actions and each
   robot-step it overrides costs `safety.penalty`.

A stage's task may also be a `quadrotors/...` task (policy-gradient stages only: the experts
drive DiskWorlds): the episodes are then QuadrotorWorlds, whose observations and shaped
reward are the 3-D point-mass world's, so a 3-D policy is fine-tuned on the real dynamics.

Episodes come from a rollout backend (`rollouts.py`): in-process DiskWorlds by default, Ray
actors with `--backend ray`. A stage may mix layouts (`tasks = [...]`): its batch is split
evenly over them, so one gradient step sees every layout (a stage per layout made the policy
forget the previous ones).

Reproducibility: every iteration reseeds the world RNG and the torch sampling generator from
(seed, stage, phase, iteration), so the run is a deterministic function of the spec, and a
checkpoint only has to hold weights, optimiser state and the position in the curriculum.
Checkpoints (`checkpoint.pt`, atomic temp-file + rename) are written after every
`checkpoint_every` iterations; `--resume` continues after the last checkpointed iteration and
drops the log rows logged after it, which the resumed run logs again (`Logger`).
"""

from __future__ import annotations

import argparse
import copy
import csv
import dataclasses
import functools
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from gpg_mujoco.controllers import EXPERTS, policy_controller
from gpg_mujoco.evaluation import code_version, parse_task, rollout, summarize
from gpg_mujoco.gpg.policy import PolicyConfig, atomic_torch_save, build_policy, save_policy
from gpg_mujoco.gpg.rollouts import (
    BACKENDS,
    make_backend,
    make_world,
    plan_chunks,
    supports_robot_credit,
)
from gpg_mujoco.sim.config import ConfigError, WorldConfig, is_finite_number, is_integer, load_toml
from gpg_mujoco.sim.observation import DENSE_MAX, ObservationLayout
from gpg_mujoco.tasks import any_task_config, sensing_world

CHECKPOINT_FORMAT = "gpg-mujoco-train-state"
# Training defaults of a stage's world: the dense shaped reward with a unit penalty per
# collision onset (evaluation always judges with eq. 2, `evaluation.rollout`).
TRAIN_WORLD: dict[str, Any] = {"reward": "shaped", "collision_penalty": 1.0}


@functools.cache
def world_fields() -> frozenset[str]:
    """What a stage's `world` table may set: WorldConfig's fields, and a QuadrotorConfig's."""
    from gpg_mujoco.quadrotor.config import QuadrotorConfig

    return frozenset(f.name for c in (WorldConfig, QuadrotorConfig) for f in dataclasses.fields(c))
BASELINES = ("time", "hold", "none")  # see `advantages`
CREDITS = ("team", "difference", "free_progress")  # see `pg_update`
# The per-robot record (`rollouts.collect` extras) each per-robot credit is computed from.
CREDIT_EXTRAS = {"difference": "robot", "free_progress": "robot_progress"}


def _check_int(value: Any, name: str, lo: int) -> None:
    if not (is_integer(value) and value >= lo):
        raise ConfigError(f"{name} must be an integer >= {lo}, got {value!r}")


def _check_number(value: Any, name: str, allowed: str,
                  ok: Callable[[float], bool] = lambda v: True) -> None:
    """`ok` is the range test, applied only to finite numbers."""
    if not (is_finite_number(value) and ok(value)):
        raise ConfigError(f"{name} must be a finite number {allowed}, got {value!r}")


def _table(cls: type, value: Any, where: str) -> Any:
    """A sub-table ([stages.ppo], ...) as its dataclass: a mapping of known fields only, so a
    misspelt key or a scalar is named instead of failing inside the constructor."""
    if value is None or isinstance(value, cls):
        return value
    allowed = [f.name for f in dataclasses.fields(cls)]
    if not isinstance(value, dict):
        raise ConfigError(f"{where} must be a table of {allowed}, got {value!r}")
    unknown = sorted(set(value) - set(allowed))
    if unknown:
        raise ConfigError(f"unknown {where} field(s) {unknown}; allowed {allowed}")
    return cls(**value)


# ------------------------------------------------------------------------------------------
# Configuration
# ------------------------------------------------------------------------------------------


class _NearContactWeighting:
    """Shared by the losses that weigh near-contact robot-steps: robot-steps whose gap to the
    nearest sensed robot or obstacle surface is below `near_gap` (m) weigh `near_weight`
    times the others. The dataclass declares the two fields."""

    near_weight: float
    near_gap: float

    def _check_near(self, where: str) -> None:
        if not (is_finite_number(self.near_weight) and self.near_weight >= 1.0):
            raise ConfigError(f"{where}.near_weight must be a finite number >= 1, "
                              f"got {self.near_weight!r}")
        if not (is_finite_number(self.near_gap) and self.near_gap >= 0.0):
            raise ConfigError(f"{where}.near_gap must be a finite number >= 0 (metres), "
                              f"got {self.near_gap!r}")

    @property
    def weighted(self) -> bool:
        """Whether the loss weighs near-contact robot-steps (and so needs their clearance)."""
        return self.near_weight != 1.0

    def weights(self, clearance: torch.Tensor) -> torch.Tensor:
        """Per robot-step loss weights: `near_weight` where the gap is below `near_gap`."""
        return torch.where(clearance < self.near_gap, self.near_weight, 1.0)


@dataclass
class ImitationConfig(_NearContactWeighting):
    """DAgger warm start towards `expert` (one of `controllers.EXPERTS`)."""

    expert: str = "capt_replan"
    expert_kwargs: dict[str, Any] = field(default_factory=dict)  # e.g. {tau = 0.2}
    iterations: int = 20
    beta_start: float = 1.0      # probability an episode executes the expert's actions
    beta_end: float = 0.0
    epochs: int = 4              # passes over each iteration's data
    minibatch: int = 4096        # robot-steps per gradient step
    lr: float = 1e-3
    buffer: int = 1              # DAgger aggregation: train on the last `buffer` iterations
    # Near-contact weighting: robot-steps whose gap to the nearest sensed robot or obstacle
    # surface is below `near_gap` (m) weigh `near_weight` times the others in the loss. Those
    # states, where the expert's safety term acts, are rare in the data but are where a
    # student collides. 1.0 is the plain mean squared error.
    near_weight: float = 1.0
    near_gap: float = 0.2

    def __post_init__(self) -> None:
        _check_int(self.iterations, "imitation.iterations", 0)
        for name in ("epochs", "minibatch", "buffer"):
            _check_int(getattr(self, name), f"imitation.{name}", 1)
        _check_number(self.lr, "imitation.lr", "> 0", lambda v: v > 0)
        for name in ("beta_start", "beta_end"):
            _check_number(getattr(self, name), f"imitation.{name}", "in [0, 1] (a probability)",
                          lambda v: 0 <= v <= 1)
        if not isinstance(self.expert_kwargs, dict):
            raise ConfigError(f"imitation.expert_kwargs must be a table, "
                              f"got {self.expert_kwargs!r}")
        self._check_near("imitation")


@dataclass
class BCConfig(_NearContactWeighting):
    """Behaviour-cloning anchor kept in a GPG stage's loss (as in DAPG, Rajeswaran et al.).

    The stage stays on-policy policy-gradient training: its batches are the policy's own
    sampled episodes, and the expert only labels the states visited. The loss adds
    `coef` x the (near-contact weighted) squared error of the policy mean to those labels,
    so the fine-tune cannot drift far from the imitation's safe behaviour while the policy
    gradient reshapes it. A pure GPG fine-tune of the 10-robot students took back the strict
    success their DAgger stage had reached.
    """

    expert: str = "safe_hungarian"
    expert_kwargs: dict[str, Any] = field(default_factory=dict)
    coef: float = 1.0
    near_weight: float = 1.0
    near_gap: float = 0.2

    def __post_init__(self) -> None:
        if not (is_finite_number(self.coef) and self.coef > 0.0):
            raise ConfigError(f"bc.coef must be a finite number > 0, got {self.coef!r}")
        if self.expert not in EXPERTS:
            raise ConfigError(f"unknown bc.expert {self.expert!r}; choose from {sorted(EXPERTS)}")
        self._check_near("bc")


@dataclass
class SafetyConfig:
    """The GPG+VO safety layer in the training loop (`rollouts.collect`'s `safety`).

    Robots act through `safety.VOSafetyLayer`, and each robot-step it overrides costs
    `penalty` (reward units: the shaped reward's, or the per-robot share's under a per-robot
    credit), as the paper trains GPG+VO: the backup keeps training episodes free of the
    pushing that a collision penalty alone trades against progress, and the penalty teaches
    the policy to propose what the backup would not have to change. The other fields are the
    layer's own.
    """

    penalty: float = 0.05
    horizon: float = 1.0
    radius_margin: float = 0.1
    symmetry_bias: float = 0.2
    max_passes: int = 4
    max_neighbors: int = 10
    lag_compensation: bool = True

    def __post_init__(self) -> None:
        if not (is_finite_number(self.penalty) and self.penalty >= 0.0):
            raise ConfigError(f"safety.penalty must be a finite number >= 0, got {self.penalty!r}")
        if not (is_finite_number(self.horizon) and self.horizon > 0.0):
            raise ConfigError(f"safety.horizon must be a finite number > 0 (s), "
                              f"got {self.horizon!r}")
        if not (is_finite_number(self.radius_margin) and self.radius_margin >= 0.0):
            raise ConfigError(f"safety.radius_margin must be a finite number >= 0, "
                              f"got {self.radius_margin!r}")
        if not (is_integer(self.max_passes) and is_integer(self.max_neighbors)
                and self.max_passes >= 1 and self.max_neighbors >= 1):
            raise ConfigError(f"safety.max_passes and safety.max_neighbors must be >= 1, got "
                              f"{self.max_passes!r} and {self.max_neighbors!r}")

    def layer_kwargs(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class PPOConfig:
    """Optional clipped-surrogate reuse of each batch (epochs x minibatches of episodes)."""

    epochs: int = 4
    minibatches: int = 4
    clip: float = 0.2

    def __post_init__(self) -> None:
        _check_int(self.epochs, "ppo.epochs", 1)
        _check_int(self.minibatches, "ppo.minibatches", 1)
        _check_number(self.clip, "ppo.clip", "> 0", lambda v: v > 0)


@dataclass
class TrainConfig:
    """One curriculum stage. Every field can be set in [defaults] or overridden per stage."""

    name: str = "stage"
    task: str = "disks/single_integrator_5"
    task_overrides: dict[str, Any] = field(default_factory=dict)
    # Mixed-layout stage: the batch is split evenly over these tasks (same N and horizon);
    # empty means [task]. `task` stays the one evaluated and recorded.
    tasks: list[str] = field(default_factory=list)
    rollout_chunks: int = 1            # chunks per task (units a rollout backend distributes)
    policy: dict[str, Any] = field(default_factory=dict)  # PolicyConfig fields
    batch_episodes: int = 64
    iterations: int = 100
    lr: float = 3e-4
    gamma: float = 0.95
    max_grad_norm: float = 1.0
    seed: int = 0
    entropy_coef: float = 0.0
    # WorldConfig fields this stage trains with, over the task and `task_overrides`: the
    # training horizon (episode_steps), the reward and its penalties (reward, collision_penalty,
    # push_*). Evaluation runs the task without them. Unset fields default to TRAIN_WORLD.
    world: dict[str, Any] = field(default_factory=dict)
    baseline: str = "time"             # "time" (batch mean per step), "hold" or "none"
    credit: str = "team"               # "team" (the paper's), "difference", "free_progress"
    log_std: float | None = None       # reset log_std to this at the start of the stage
    imitation: ImitationConfig | None = None
    bc: BCConfig | None = None         # behaviour-cloning anchor in the GPG loss
    ppo: PPOConfig | None = None
    safety: SafetyConfig | None = None  # GPG+VO in the loop (policy-gradient batches)
    checkpoint_every: int = 1
    eval_episodes: int = 0             # evaluate (unshaped) at the end of the stage

    def __post_init__(self) -> None:
        self.imitation = _table(ImitationConfig, self.imitation, "imitation")
        self.ppo = _table(PPOConfig, self.ppo, "ppo")
        self.bc = _table(BCConfig, self.bc, "bc")
        self.safety = _table(SafetyConfig, self.safety, "safety")
        self._check_fields()
        self.world = {**TRAIN_WORLD, **self.world}
        unknown = sorted(set(self.world) - world_fields())
        if unknown:
            raise ConfigError(f"world: unknown field(s) {unknown}; a stage's world table sets "
                              f"WorldConfig fields (gpg_mujoco/sim/config.py), e.g. episode_steps, "
                              f"reward, collision_penalty, push_penalty")
        shaped = self.world["reward"] == "shaped"
        if self.baseline not in BASELINES:
            raise ConfigError(f"baseline must be one of {BASELINES}, got {self.baseline!r}")
        if self.credit not in CREDITS:
            raise ConfigError(f"credit must be one of {CREDITS}, got {self.credit!r}")
        if self.credit != "team" and not shaped:
            raise ConfigError(f"credit {self.credit!r} splits the shaped reward; set world.reward "
                              "= 'shaped'")
        if self.world.get("push_penalty") and not shaped:
            raise ConfigError("world.push_penalty is part of the shaped reward; set world.reward "
                              "= 'shaped'")
        if self.imitation is not None and self.imitation.expert not in EXPERTS:
            raise ConfigError(f"unknown expert {self.imitation.expert!r}; "
                              f"choose from {sorted(EXPERTS)}")

    def _check_fields(self) -> None:
        """Kinds and ranges of the plain fields: a spec typo fails here, before any episode."""
        for name in ("name", "task", "baseline", "credit"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ConfigError(f"{name} must be a non-empty string, "
                                  f"got {getattr(self, name)!r}")
        for name in ("task_overrides", "policy", "world"):
            if not isinstance(getattr(self, name), dict):
                raise ConfigError(f"{name} must be a table, got {getattr(self, name)!r}")
        if not (isinstance(self.tasks, list) and all(isinstance(t, str) for t in self.tasks)):
            raise ConfigError(f"tasks must be a list of task names, got {self.tasks!r}")
        _check_int(self.iterations, "iterations", 0)
        for name in ("batch_episodes", "rollout_chunks", "checkpoint_every"):
            _check_int(getattr(self, name), name, 1)
        _check_int(self.seed, "seed", 0)
        _check_int(self.eval_episodes, "eval_episodes", 0)
        _check_number(self.lr, "lr", "> 0", lambda v: v > 0)
        _check_number(self.gamma, "gamma", "in (0, 1] (the discount)", lambda v: 0 < v <= 1)
        _check_number(self.max_grad_norm, "max_grad_norm", "> 0", lambda v: v > 0)
        _check_number(self.entropy_coef, "entropy_coef", ">= 0", lambda v: v >= 0)
        if self.log_std is not None:
            _check_number(self.log_std, "log_std", "(or unset)")
        if self.iterations == 0 and (self.imitation is None or self.imitation.iterations == 0):
            raise ConfigError("this stage trains nothing: set iterations > 0 (policy gradient) "
                              "or give it an imitation table with iterations > 0")

    def world_config(self, task: str | None = None) -> Any:
        """The world a training episode runs in: the task, its overrides, then `world`."""
        return load_any_task(task or self.task, **{**self.task_overrides, **self.world})

    def world_configs(self) -> list[Any]:
        """The training tasks of this stage (one, or several for a mixed-layout batch)."""
        return [self.world_config(t) for t in (self.tasks or [self.task])]

    def eval_config(self) -> Any:
        """The task as evaluated: overrides of the sensing kept, training horizon not."""
        return load_any_task(self.task, **self.task_overrides)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def load_any_task(task: str, **overrides: Any) -> Any:
    """A disks task's WorldConfig, or a quadrotors task's QuadrotorConfig (trained the same
    way: its observations and shaped reward are the 3-D point-mass world's)."""
    parse_task(task)  # the clear error for a name without a domain
    return any_task_config(task, **overrides)


def evaluate_stage(policy: torch.nn.Module, cfg: TrainConfig, seed: int) -> dict[str, float]:
    """End-of-stage evaluation (unshaped): coverage success, strict success, collisions."""
    config = cfg.eval_config()
    if isinstance(config, WorldConfig):
        s = summarize(rollout(policy_controller(policy), config, cfg.eval_episodes,
                              seed=seed, method="gpg", task=cfg.task))
        return {k: s[k]["mean"] for k in ("coverage_success", "strict_success", "collisions")}
    from gpg_mujoco.quadrotor.analysis import evaluate

    runs = evaluate(policy_controller(policy), config,
                    [seed + i for i in range(cfg.eval_episodes)])
    return {"coverage_success": float(np.mean([r["coverage"] >= 1.0 for r in runs])),
            "strict_success": float(np.mean([r["success"] for r in runs])),
            "collisions": float(np.mean([r["crashed_robots"] for r in runs]))}


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and k != "task_overrides":
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def load_spec(path_or_dict: str | os.PathLike[str] | dict[str, Any]) -> list[TrainConfig]:
    """Curriculum (CurriculumSpec) = list of TrainConfig, each [[stages]] over [defaults].

    `imitation` and `ppo` belong to the stages that use them (an imitation stage is rarely
    followed by another), so with [[stages]] they are an error in [defaults] rather than
    silently dropped. A spec without [[stages]] is one stage: [defaults] itself.
    """
    where = "spec" if isinstance(path_or_dict, dict) else f"spec {path_or_dict}"
    raw = load_toml(path_or_dict) if not isinstance(path_or_dict, dict) else path_or_dict
    extra = sorted(set(raw) - {"defaults", "stages"})
    if extra:
        raise ConfigError(f"{where}: unknown top-level key(s) {extra}; a spec has [defaults] "
                          f"and [[stages]]")
    if not raw:
        raise ConfigError(f"{where} is empty: it needs a [defaults] table (with task = ...) "
                          f"and/or [[stages]] tables")
    defaults = raw.get("defaults", {})
    if not isinstance(defaults, dict):
        raise ConfigError(f"{where}: defaults must be a table ([defaults]), got {defaults!r}")
    stages = raw.get("stages", [{}])
    if not (isinstance(stages, list) and stages and all(isinstance(x, dict) for x in stages)):
        raise ConfigError(f"{where}: stages must be a non-empty list of tables ([[stages]]), "
                          f"got {stages!r}")
    per_stage = ("imitation", "ppo") if "stages" in raw else ()
    misplaced = [k for k in per_stage if k in defaults]
    if misplaced:
        raise ConfigError(f"{misplaced} in [defaults] of a spec with [[stages]]: put them in "
                          f"the stages that use them ([stages.imitation] / [stages.ppo])")
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    out = []
    for i, stage in enumerate(stages):
        merged = _merge(defaults, stage)
        unknown = sorted(set(merged) - known)
        if unknown:
            raise ConfigError(f"stage {i}: unknown field(s) {unknown}; allowed {sorted(known)}")
        if "task" not in merged:  # TrainConfig's default task is for tests, not for a spec
            raise ConfigError(f"{where}: stage {i} names no task: set task = \"domain/name\" "
                              f"in [defaults] or in the stage")
        merged.setdefault("name", f"stage{i}")
        try:
            out.append(TrainConfig(**merged))
        except ConfigError as e:
            raise ConfigError(f"{where}: stage {i} ({merged['name']}): {e}") from None
    return out


# ------------------------------------------------------------------------------------------
# Policy-gradient pieces
# ------------------------------------------------------------------------------------------


def reward_to_go(rewards: np.ndarray | torch.Tensor, gamma: float) -> torch.Tensor:
    """G_t = sum_{k>=t} gamma^(k-t) r_k along dim 0 of rewards (T, ...)."""
    r = torch.as_tensor(rewards, dtype=torch.float64)
    out = torch.zeros_like(r)
    running = torch.zeros_like(r[0])
    for t in range(r.shape[0] - 1, -1, -1):
        running = r[t] + gamma * running
        out[t] = running
    return out


def hold_value(hold_rewards: np.ndarray | torch.Tensor, gamma: float) -> torch.Tensor:
    """V_hold(s_t) (T, B, ...): the discounted return to the horizon of holding s_t still.

    hold_rewards[t] is the reward s_t earns per step with every robot at rest, so
    V_hold = hold_rewards[t] * sum_{k < T-t} gamma^k. It depends on the state and the time
    only, never on the action taken there, so subtracting it leaves the gradient unbiased.
    """
    h = torch.as_tensor(hold_rewards, dtype=torch.float64)
    left = torch.arange(h.shape[0], 0, -1, dtype=torch.float64)  # steps to the horizon
    horizon = (1 - gamma ** left) / (1 - gamma) if gamma < 1 else left
    return h * horizon.view(-1, *([1] * (h.dim() - 1)))


def advantages(returns: torch.Tensor, baseline: str,
               hold: torch.Tensor | None = None) -> torch.Tensor:
    """Advantages (T, B) (or (T, B, N) per robot), normalised over the batch.

    "time": returns minus their batch mean at each step (the paper's). "hold": returns minus
    `hold` (`hold_value`, the value of staying put), then the batch mean per step. Episodes
    with near goals earn far more than episodes with far ones whatever the robots do; the
    time baseline leaves that spread in every advantage, the hold baseline takes it out, so
    what is left is what the actions gained over standing still.
    """
    if baseline == "hold":
        if hold is None:
            raise ValueError("baseline 'hold' needs the batch's hold values")
        returns = returns - hold
    adv = returns - returns.mean(dim=1, keepdim=True) if baseline != "none" else returns
    return (adv - adv.mean()) / (adv.std() + 1e-8)


def seeds_for(cfg: TrainConfig, stage: int, phase: int, iteration: int) -> list[int]:
    return [int(cfg.seed), stage, phase, iteration]


def log_prob_tb(policy: torch.nn.Module, batch: dict[str, Any],
                index: torch.Tensor | None = None, per_robot: bool = False) -> torch.Tensor:
    """Joint (summed over robots) log-prob, shape (T, B') for episodes `index`; with
    `per_robot`, each robot's, (T, B', N)."""
    return log_prob_and_mean_tb(policy, batch, index, per_robot)[0]


def log_prob_and_mean_tb(policy: torch.nn.Module, batch: dict[str, Any],
                         index: torch.Tensor | None = None, per_robot: bool = False
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """`log_prob_tb` and the policy mean it came from, (T*B', N, a), from one forward pass."""
    f, g, a = batch["features"], batch["graph"], batch["actions"]
    if index is not None:
        f, g, a = f[:, index], g[:, index], a[:, index]
    t, b = f.shape[:2]
    mean = policy(f.reshape(t * b, *f.shape[2:]), g.reshape(t * b, *g.shape[2:]))
    lp = policy.log_prob_of_mean(mean, a.reshape(t * b, *a.shape[2:]), per_robot=per_robot)
    return (lp.view(t, b, -1) if per_robot else lp.view(t, b)), mean


def pg_update(policy: torch.nn.Module, optimizer: torch.optim.Optimizer, batch: dict[str, Any],
              cfg: TrainConfig, n_robots: int) -> dict[str, float]:
    """One REINFORCE (or PPO-clipped) update from a batch; returns loss statistics.

    credit "team" (the paper's): every robot's log-probability is weighted by the team's
    advantage. "difference": robot i's by the advantage of its own difference reward
    (`reward.difference_reward` minus its own collision onsets), so a robot is no longer
    credited with what the other robots did; the loss sums over robots as the team's does.
    "free_progress": robot i's own share is `reward.free_goal_progress` (minus its distance
    to its nearest free goal) instead, so a robot queued behind seated ones is credited for
    closing in.
    """
    per_robot = cfg.credit != "team"
    key = "robot_rewards" if per_robot else "rewards"
    if batch.get(key) is None:
        raise ValueError(f"credit {cfg.credit!r} needs per-robot rewards: one team size per "
                         "stage, and the batch collected with extras=('robot',) (or "
                         "('robot_progress',) for free_progress)")
    if cfg.baseline == "hold" and batch.get(
            "robot_hold_rewards" if per_robot else "hold_rewards") is None:
        raise ValueError("baseline 'hold' needs the batch collected with extras=('hold',) "
                         "(or ('robot',) with difference credit)")
    returns = reward_to_go(batch[key], cfg.gamma)
    hold = (hold_value(batch["robot_hold_rewards" if per_robot else "hold_rewards"], cfg.gamma)
            if cfg.baseline == "hold" else None)
    adv = advantages(returns, cfg.baseline, hold).float()
    b = adv.shape[1]
    stats: dict[str, float] = {}

    def weighted(x: torch.Tensor) -> torch.Tensor:  # robots summed, steps/episodes averaged
        return x.sum(dim=-1).mean() if per_robot else x.mean()

    if cfg.bc is not None and batch.get("labels") is None:
        raise ValueError("a stage with a bc anchor needs the batch collected with its expert "
                         "(collect(..., expert=bc.expert, sample=True))")
    if cfg.bc is not None and cfg.bc.weighted and batch.get("clearance") is None:
        raise ValueError("a near-contact weighted bc anchor needs the batch collected with "
                         "extras=('clearance',)")

    def with_anchor(loss: torch.Tensor, mean: torch.Tensor, index: torch.Tensor | None = None
                    ) -> tuple[torch.Tensor, float]:
        """The loss plus the bc anchor's term (on the same forward pass's mean), and the
        anchor's own value (0 without one)."""
        if cfg.bc is None:
            return loss, 0.0
        y, gap = batch["labels"], batch.get("clearance")
        if index is not None:
            y, gap = y[:, index], None if gap is None else gap[:, index]
        w = cfg.bc.weights(gap.flatten(0, 1)) if cfg.bc.weighted else None
        bc = clone_loss(mean, y.flatten(0, 1), w)
        return loss + cfg.bc.coef * bc, float(bc.detach())

    if cfg.ppo is None:
        lp, mean = log_prob_and_mean_tb(policy, batch, per_robot=per_robot)
        entropy = policy.entropy(n_robots)
        loss, bc = with_anchor(-weighted(lp * adv) - cfg.entropy_coef * entropy, mean)
        optimizer.zero_grad()
        loss.backward()
        grad = torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
        optimizer.step()
        return {"loss": float(loss.detach()), "bc_loss": bc, "grad_norm": float(grad)}
    with torch.no_grad():
        old_lp = log_prob_tb(policy, batch, per_robot=per_robot)
    gen = torch.Generator().manual_seed(int(cfg.seed))
    for _ in range(cfg.ppo.epochs):
        perm = torch.randperm(b, generator=gen)
        for idx in perm.chunk(cfg.ppo.minibatches):
            lp, mean = log_prob_and_mean_tb(policy, batch, idx, per_robot=per_robot)
            ratio = torch.exp(lp - old_lp[:, idx])
            a = adv[:, idx]
            surr = torch.min(ratio * a, ratio.clamp(1 - cfg.ppo.clip, 1 + cfg.ppo.clip) * a)
            loss, bc = with_anchor(
                -weighted(surr) - cfg.entropy_coef * policy.entropy(n_robots), mean, idx)
            optimizer.zero_grad()
            loss.backward()
            grad = torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
            optimizer.step()
            stats = {"loss": float(loss.detach()), "bc_loss": bc, "grad_norm": float(grad)}
    return stats


def clone_loss(mean: torch.Tensor, labels: torch.Tensor, w: torch.Tensor | None
               ) -> torch.Tensor:
    """Squared error of the policy mean to the expert labels, summed over the action's axes
    and averaged over robot-steps (weighted by `w`, so the scale stays the plain MSE's)."""
    err = (mean - labels).pow(2).sum(-1)
    return err.mean() if w is None else (err * w).sum() / w.sum()


def imitation_update(policy: torch.nn.Module, optimizer: torch.optim.Optimizer,
                     batch: dict[str, Any], im: ImitationConfig, seed: list[int]) -> float:
    """Regress the policy mean on the expert labels (MSE), `epochs` passes of minibatches.

    With `im.near_weight` > 1 the squared errors of near-contact robot-steps weigh more
    (a weighted mean, so the loss stays on the plain MSE's scale)."""
    f, g, y = batch["features"], batch["graph"], batch["labels"]
    t, b = f.shape[:2]
    f = f.reshape(t * b, *f.shape[2:])
    g = g.reshape(t * b, *g.shape[2:])
    y = y.reshape(t * b, *y.shape[2:])
    w = None
    if im.weighted:
        w = im.weights(batch["clearance"].reshape(t * b, -1))
    n_robots = f.shape[1]
    per = max(1, im.minibatch // n_robots)  # samples (team-steps) per minibatch
    gen = torch.Generator().manual_seed(int(np.random.SeedSequence(seed).generate_state(1)[0]))
    loss = torch.zeros(())
    for _ in range(im.epochs):
        for idx in torch.randperm(t * b, generator=gen).split(per):
            loss = clone_loss(policy(f[idx], g[idx]), y[idx], None if w is None else w[idx])
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            optimizer.step()
    return float(loss.detach())


# ------------------------------------------------------------------------------------------
# Checkpoints
# ------------------------------------------------------------------------------------------


def save_state(path: Path, state: dict[str, Any]) -> None:
    atomic_torch_save({"format": CHECKPOINT_FORMAT, **state}, path)


def load_state(path: Path, expected_layout: dict[str, int] | None = None) -> dict[str, Any]:
    """Load a training checkpoint; corrupt files and layout mismatches are ValueErrors."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ValueError(f"training checkpoint {path} is corrupt or unreadable "
                         f"({type(exc).__name__}: {exc}); delete it or restart without "
                         f"--resume") from exc
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a gpg-mujoco training checkpoint")
    if expected_layout is not None and dict(state["observation_layout"]) != expected_layout:
        raise ValueError(f"{path}: observation layout mismatch: checkpoint "
                         f"{dict(state['observation_layout'])} vs task {expected_layout}")
    return state


def stage_with_world(stage: dict[str, Any]) -> dict[str, Any]:
    """A saved stage in today's form. Stages saved before the `world` table kept its fields
    beside the others, and applied the push_* ones only with a push_penalty (and headway);
    the shipped policies carry such stages, so `spec_diff` compares them in this form."""
    if "world" in stage:
        return stage
    out = {k: v for k, v in stage.items() if k not in _FLAT_WORLD}
    world = {k: stage[k] for k in ("reward", "collision_penalty") if k in stage}
    if stage.get("push_penalty"):
        world.update(push_penalty=stage["push_penalty"], push_margin=stage.get("push_margin", 0.1))
        if stage.get("push_headway"):
            world.update(push_headway=stage["push_headway"],
                         push_moving_speed=stage.get("push_moving_speed", 0.0))
    if stage.get("episode_steps") is not None:
        world["episode_steps"] = stage["episode_steps"]
    out["world"] = {**TRAIN_WORLD, **world}
    return out


_FLAT_WORLD = ("episode_steps", "reward", "collision_penalty", "push_penalty", "push_margin",
               "push_headway", "push_moving_speed")


def spec_diff(saved: list[dict[str, Any]], current: list[dict[str, Any]]) -> list[str]:
    """The fields (stage.field: checkpoint vs spec) in which two curricula differ.

    A run is a deterministic function of its spec, so resuming under another spec would give
    weights that neither spec produces. Fields the checkpoint lacks (saved by an older version)
    count as equal when the spec leaves them at their default.
    """
    def plain(v: Any) -> Any:  # tuples come back from torch.load as lists, or the reverse
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return [plain(x) for x in v] if isinstance(v, list | tuple) else v

    if len(saved) != len(current):
        return [f"{len(saved)} stage(s) in the checkpoint vs {len(current)} in the spec"]
    saved = [stage_with_world(a) for a in saved]
    defaults = TrainConfig().to_dict()
    out = []
    for i, (a, b) in enumerate(zip(saved, current, strict=True)):
        for key in sorted(set(a) | set(b)):
            old = plain(a.get(key, defaults.get(key)))
            new = plain(b.get(key, defaults.get(key)))
            if old != new:
                out.append(f"stage {i} {key}: checkpoint {old!r} vs spec {new!r}")
    return out


def _rng_state() -> dict[str, Any]:
    # The world and sampling RNGs are reseeded every iteration (seeds_for); only torch's
    # global state (used nowhere in the loop) is kept for completeness.
    return {"torch": torch.get_rng_state()}


# ------------------------------------------------------------------------------------------
# The training loop
# ------------------------------------------------------------------------------------------


class Logger:
    """CSV + TensorBoard scalars, one row per iteration (TensorBoard step = global_iter).

    A run resumes after its checkpoint's `global_iter`, and a kill between checkpoints leaves
    rows past it that the resumed run logs again: on resume, log.csv is cut back to the rows
    up to `global_iter` (atomically) and TensorBoard purges the steps after it, so a resumed
    run's logs equal an uninterrupted run's.
    """

    FIELDS = ("global_iter", "stage", "phase", "iteration", "wall_s", "return",
              "final_coverage", "coverage_success", "strict_success", "collisions",
              "entropy", "log_std", "loss", "steps_per_s", "bc_loss", "interventions", "push")

    def __init__(self, out: Path, resume: bool, global_iter: int = 0) -> None:
        self.path = out / "log.csv"
        self.fields: tuple[str, ...] = self.FIELDS
        rows: list[list[str]] = []
        if resume and self.path.exists():  # keep the columns the run started with
            with open(self.path, newline="") as fh:
                rows = list(csv.reader(fh))
            if rows and rows[0]:
                self.fields = tuple(rows[0])
        if "global_iter" in self.fields:
            col = self.fields.index("global_iter")
            kept = [r for r in rows[1:] if len(r) > col and r[col].isdigit()
                    and int(r[col]) <= global_iter]
        else:  # one row per finished iteration, in order
            kept = rows[1:1 + global_iter]
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}")
        with open(tmp, "w", newline="") as fh:
            csv.writer(fh).writerows([list(self.fields), *kept])
        os.replace(tmp, self.path)
        try:
            from torch.utils.tensorboard import SummaryWriter
            # Readers drop the events of earlier files at steps >= purge_step.
            self.tb = SummaryWriter(str(out / "tb"), purge_step=global_iter + 1)
        except Exception:  # tensorboard missing: CSV only
            self.tb = None

    def write(self, row: dict[str, Any]) -> None:
        with open(self.path, "a", newline="") as fh:
            csv.writer(fh).writerow([row.get(k, "") for k in self.fields])
        if self.tb is not None:
            for k in self.fields[4:]:
                if isinstance(row.get(k), int | float):
                    self.tb.add_scalar(f"{row['phase']}/{k}", row[k], row["global_iter"])
            self.tb.flush()

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def log_row(cfg: TrainConfig, policy: torch.nn.Module, batch: dict[str, Any],
            pos: dict[str, int], phase: str, it: int, n: int, loss: float,
            bc_loss: float | None, wall_s: float, steps_per_s: float) -> dict[str, Any]:
    """One log.csv / TensorBoard row: the batch's statistics after an iteration."""
    return {
        "global_iter": pos["global_iter"], "stage": cfg.name, "phase": phase,
        "iteration": it,
        "wall_s": round(wall_s, 3),
        "return": float(batch["rewards"].sum(0).mean()),
        "final_coverage": batch["final_coverage"],
        "coverage_success": batch["coverage_success"],
        "strict_success": batch["strict_success"],
        "collisions": batch["collisions"],
        "entropy": float(policy.entropy(n).detach()),
        "log_std": float(policy.log_std.detach().mean()),
        "loss": loss,
        "bc_loss": bc_loss,
        "interventions": batch["interventions"] if cfg.safety else None,
        "push": batch["push"] if cfg.world.get("push_penalty") else None,
        "steps_per_s": steps_per_s,
    }


def progress_fields(cfg: TrainConfig, row: dict[str, Any]) -> dict[str, str]:
    """What the progress bar shows of a row."""
    fields = {"cov": f"{row['coverage_success']:.2f}", "strict": f"{row['strict_success']:.2f}",
              "coll": f"{row['collisions']:.2f}"}
    if cfg.safety:
        fields["vo"] = f"{row['interventions']:.0f}"
    if cfg.world.get("push_penalty"):
        fields["push"] = f"{row['push']:.3f}"
    return fields


def check_stages(stages: list[TrainConfig]) -> dict[str, int]:
    """Refuse a curriculum whose stages cannot run together, before any episode; returns the
    observation layout they share."""
    layout = ObservationLayout.from_config(sensing_world(stages[0].world_config())).to_dict()
    for i, st in enumerate(stages):
        for wc in st.world_configs():
            if (st.imitation is not None or st.bc is not None) and not isinstance(
                    wc, WorldConfig):
                raise ValueError(f"stage {i} ({st.name}): imitation and bc need a disks task "
                                 f"(the experts drive DiskWorlds); quadrotor stages are GPG "
                                 f"only")
            if st.world.get("push_penalty") and not isinstance(wc, WorldConfig):
                raise ValueError(f"stage {i} ({st.name}): push_penalty is charged by disk "
                                 f"worlds; quadrotor stages train without it")
            if st.safety is not None and not isinstance(wc, WorldConfig):
                raise ValueError(f"stage {st.name!r}: safety (the VO layer in the loop) needs "
                                 "disk tasks; quadrotor stages fly without it")
            if st.credit != "team" and not supports_robot_credit(wc):
                raise ValueError(f"stage {i} ({st.name}): credit {st.credit!r} needs a disks "
                                 f"task with the shaped reward and 2..{DENSE_MAX} robots")
            lay = ObservationLayout.from_config(sensing_world(wc)).to_dict()
            if lay != layout:
                raise ValueError(f"stage {i} ({st.name}) has observation layout {lay}, "
                                 f"stage 0 has {layout}: all stages must share one layout")
    return layout


def warm_start(policy: torch.nn.Module, pcfg: PolicyConfig, init_policy: str,
               layout: dict[str, int]) -> None:
    """Load another run's weights (`--init`); a policy of another output map is refused."""
    from gpg_mujoco.gpg.policy import load_policy

    loaded, init_ckpt = load_policy(init_policy, expected_layout=layout)
    init_squash = bool(init_ckpt["policy_config"].get("squash", False))
    if init_squash != pcfg.squash:  # same weights, another function: refuse
        raise ValueError(f"--init {init_policy} has policy.squash = {init_squash} but the "
                         f"spec says {pcfg.squash}; set policy.squash to match")
    policy.load_state_dict(loaded.state_dict())


def stage_extras(cfg: TrainConfig) -> tuple[str, ...]:
    """The per-step records a stage's estimator needs beyond the batch's usual ones."""
    extras = ((CREDIT_EXTRAS[cfg.credit],) if cfg.credit in CREDIT_EXTRAS
              else ("hold",) if cfg.baseline == "hold" else ())
    if any(c is not None and c.weighted for c in (cfg.imitation, cfg.bc)):
        extras += ("clearance",)  # for a near-contact weighted imitation or bc loss
    return extras


def imitation_iteration(policy: torch.nn.Module, optimizer: torch.optim.Optimizer,
                        rollouts: Any, im: ImitationConfig, buffer: list[dict[str, Any]],
                        it: int, n_iter: int, seed: int) -> tuple[dict[str, Any], float]:
    """One DAgger iteration: roll out the beta-mixture of expert and policy, add the expert's
    labels to the buffer (the last `im.buffer` iterations), fit the policy to them."""
    beta = im.beta_start + (im.beta_end - im.beta_start) * it / max(1, n_iter - 1)
    batch = rollouts.collect(policy, seed, expert=im.expert, beta=beta,
                             expert_kwargs=im.expert_kwargs)
    buffer.append({k: batch[k] for k in ("features", "graph", "labels", "clearance")
                   if batch[k] is not None})
    del buffer[:-im.buffer]
    data = {k: torch.cat([d[k] for d in buffer], dim=1) for k in buffer[0]}
    return batch, imitation_update(policy, optimizer, data, im, seed)


def pg_iteration(policy: torch.nn.Module, optimizer: torch.optim.Optimizer, rollouts: Any,
                 cfg: TrainConfig, seed: int, n: int
                 ) -> tuple[dict[str, Any], float, float | None]:
    """One policy-gradient iteration on the policy's own episodes (labelled by the anchor's
    expert when the stage has a behaviour-cloning anchor)."""
    if cfg.bc is None:
        batch = rollouts.collect(policy, seed)
    else:
        batch = rollouts.collect(policy, seed, expert=cfg.bc.expert,
                                 expert_kwargs=cfg.bc.expert_kwargs, sample=True)
    upd = pg_update(policy, optimizer, batch, cfg, n)
    return batch, upd["loss"], upd["bc_loss"] if cfg.bc is not None else None


def train(stages: list[TrainConfig], out: str | os.PathLike[str], resume: bool = False,
          progress: bool = True, init_policy: str | None = None,
          max_iterations: int | None = None, backend: str = "inprocess",
          actors: int = 2) -> Path:
    """Run a curriculum; returns the path of the final policy.pt.

    `backend` picks who runs the episodes (rollouts.BACKENDS; "ray" spreads each stage's
    chunks over `actors` Ray actors); the trajectories do not depend on it.

    `max_iterations` stops after that many finished iterations in this call (used to test
    kill/resume); the checkpoint then lets `resume=True` carry on.
    """
    torch.set_num_threads(1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    layout = check_stages(stages)
    first = stages[0]
    pcfg = PolicyConfig.from_dict(first.policy)
    torch.manual_seed(first.seed)
    world0 = make_world(first.world_config(), batch_size=1, seed=first.seed)
    obs_dim = world0.reset()["features"].shape[-1]
    policy = build_policy(pcfg, obs_dim, first.world_config().dim)
    # Where the run stands: a finished curriculum has stage == len(stages).
    pos = {"stage": 0, "phase": 0, "iteration": 0, "global_iter": 0}
    wall_before = 0.0
    optim_state = None
    buffer: list[dict[str, torch.Tensor]] = []  # DAgger aggregation (saved with checkpoints)
    spec = [s.to_dict() for s in stages]
    if resume and ckpt_path.exists():
        state = load_state(ckpt_path, expected_layout=layout)
        changed = spec_diff(state.get("spec") or [], spec)
        if changed:
            raise ConfigError(f"--resume: the spec differs from the one {ckpt_path} was trained "
                              f"with ({'; '.join(changed)}); restore it, or train into another "
                              f"--out without --resume")
        policy.load_state_dict(state["policy"])
        pos = dict(state["position"])
        optim_state = state["optimizer"]
        wall_before = float(state["wall_s"])
        torch.set_rng_state(state["rng"]["torch"])
        buffer = list(state.get("dagger_buffer") or [])
    elif init_policy is not None:
        warm_start(policy, pcfg, init_policy, layout)
    logger = Logger(out, resume=resume, global_iter=pos["global_iter"])
    t_start = time.perf_counter()
    done_this_call = 0

    def checkpoint(optimizer: torch.optim.Optimizer | None) -> None:
        save_state(ckpt_path, {
            "policy": policy.state_dict(),
            "optimizer": None if optimizer is None else optimizer.state_dict(),
            "position": dict(pos), "spec": spec, "policy_config": pcfg.to_dict(),
            "observation_layout": layout, "code_version": code_version(),
            "rng": _rng_state(), "wall_s": wall_before + time.perf_counter() - t_start,
            "dagger_buffer": buffer if optimizer is not None else [],
        })

    stopped = False
    for s_idx in range(pos["stage"], len(stages)):
        cfg = stages[s_idx]
        chunks = plan_chunks(cfg.world_configs(), cfg.batch_episodes, cfg.rollout_chunks)
        rollouts = make_backend(backend, chunks, policy, seed=cfg.seed, actors=actors,
                                extras=stage_extras(cfg),
                                safety=None if cfg.safety is None else cfg.safety.layer_kwargs())
        n, steps = chunks[0].config.n_robots, chunks[0].config.episode_steps
        phases = [("imitation", cfg.imitation.iterations, cfg.imitation.lr)] if cfg.imitation \
            else []
        phases.append(("pg", cfg.iterations, cfg.lr))
        for ph_idx in range(pos["phase"] if s_idx == pos["stage"] else 0, len(phases)):
            phase, n_iter, lr = phases[ph_idx]
            fresh = not (s_idx == pos["stage"] and ph_idx == pos["phase"]
                         and pos["iteration"] > 0 and optim_state is not None)
            if fresh and ph_idx == len(phases) - 1 and phase == "pg" and cfg.log_std is not None:
                with torch.no_grad():
                    policy.log_std.fill_(cfg.log_std)
            optimizer = torch.optim.Adam(policy.parameters(), lr=lr)
            if not fresh:
                optimizer.load_state_dict(optim_state)
            else:
                pos.update(stage=s_idx, phase=ph_idx, iteration=0)
                buffer.clear()
            optim_state = None
            bar = tqdm(total=n_iter, initial=pos["iteration"], disable=not progress,
                       desc=f"{cfg.name}:{phase}")
            while pos["iteration"] < n_iter:
                if max_iterations is not None and done_this_call >= max_iterations:
                    stopped = True
                    break
                it = pos["iteration"]
                seed = seeds_for(cfg, s_idx, ph_idx, it)
                t0 = time.perf_counter()
                if phase == "imitation":
                    batch, loss = imitation_iteration(policy, optimizer, rollouts,
                                                      cfg.imitation, buffer, it, n_iter, seed)
                    bc_loss = None
                else:
                    batch, loss, bc_loss = pg_iteration(policy, optimizer, rollouts, cfg, seed,
                                                        n)
                dt = time.perf_counter() - t0
                pos["iteration"] += 1
                pos["global_iter"] += 1
                done_this_call += 1
                row = log_row(cfg, policy, batch, pos, phase, it, n, loss, bc_loss,
                              wall_before + time.perf_counter() - t_start,
                              cfg.batch_episodes * steps / dt)
                logger.write(row)
                bar.set_postfix(progress_fields(cfg, row))
                bar.update(1)
                if pos["iteration"] % cfg.checkpoint_every == 0 or pos["iteration"] == n_iter:
                    checkpoint(optimizer)
            bar.close()
            if stopped:
                break
            if ph_idx + 1 < len(phases):
                pos.update(phase=ph_idx + 1, iteration=0)
            else:
                pos.update(stage=s_idx + 1, phase=0, iteration=0)
            checkpoint(None)  # at a phase boundary the next phase starts a fresh optimiser
        rollouts.close()
        if stopped:
            break
        if cfg.eval_episodes:
            s = evaluate_stage(policy, cfg, seed=10_000 + s_idx)
            print(f"[{cfg.name}] eval: coverage {s['coverage_success']:.3f} strict "
                  f"{s['strict_success']:.3f} collisions {s['collisions']:.3f}")
    logger.close()
    wall = wall_before + time.perf_counter() - t_start
    last = stages[-1]
    final = out / "policy.pt"
    save_policy(final, policy, pcfg, metadata={
        "observation_layout": layout, "task": last.task,
        "task_overrides": dict(last.task_overrides), "spec": spec,
        "code_version": code_version(), "training_wall_s": wall,
        "finished": not stopped, "global_iter": pos["global_iter"],
    })
    (out / "train_summary.json").write_text(json.dumps(
        {"training_wall_s": wall, "finished": not stopped, "position": pos}, indent=1))
    return final


# ------------------------------------------------------------------------------------------
# CLI: gpg-mujoco train train/<spec>.toml [--resume] [--out DIR]
# ------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", help="curriculum spec, e.g. train/single_integrator_5.toml")
    parser.add_argument("--out", default=None, help="run directory (default runs/<spec name>)")
    parser.add_argument("--resume", action="store_true",
                        help="continue from OUT/checkpoint.pt after the last finished iteration")
    parser.add_argument("--init", default=None, help="warm-start weights from a policy.pt")
    parser.add_argument("--backend", choices=BACKENDS, default="inprocess",
                        help="rollout backend (ray: connect to RAY_ADDRESS or start locally)")
    parser.add_argument("--ray-actors", type=int, default=2,
                        help="Ray rollout actors (each owns some of a stage's chunks)")
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    stages = load_spec(args.spec)
    out = Path(args.out) if args.out else Path("runs") / Path(args.spec).stem
    final = train(stages, out, resume=args.resume, progress=not args.no_progress,
                  init_policy=args.init, backend=args.backend, actors=args.ray_actors)
    print(f"wrote {final}")
    return 0
