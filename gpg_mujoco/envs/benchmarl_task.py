"""BenchMARL task over the batched TorchRL environment (extra `benchmarl`, docs/benchmarl.md).

`disks_task("single_integrator_5")` is a BenchMARL `TaskClass` for any disks task, for
BenchMARL's continuous-action algorithms (MAPPO, IPPO, MASAC, MADDPG, ...) through
`Experiment(task=disks_task(...), ...)`, or `cpu_experiment` and `run_experiment` here. By
default the robots sense what the shipped policy of the same name senses (its
`task_overrides`), so a learned actor is compared with the shipped ones on equal terms.
The actor and critic read only ("robots", "observation"), the flat local features the
shipped policies see; the environment's "graph" and "position" stay in the tensordict but are
not model inputs (positions are absolute, which a decentralised robot does not know).

`actor_controller` turns a trained actor into a suite controller and `evaluate_actor` judges
it as every other method is judged (`evaluation.rollout` on a protocol split).
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Composite
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

from gpg_mujoco.envs.common import env_config
from gpg_mujoco.envs.torchrl_env import GROUP, DisksTorchRLEnv, check_robot_reward
from gpg_mujoco.resources import policies_dir
from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.tasks import SENSING_FIELDS, task_config


def _alias_renamed_collector() -> None:
    """BenchMARL 1.5.2 imports `torchrl.collectors.SyncDataCollector`, which torchrl 0.15
    renamed `Collector` (same constructor; direct, single-process collection by default).
    The alias lets BenchMARL import on the torchrl the `torchrl` extra installs; it must run
    before benchmarl is first imported, so import this module before benchmarl."""
    import torchrl.collectors as collectors

    if not hasattr(collectors, "SyncDataCollector") and hasattr(collectors, "Collector"):
        collectors.SyncDataCollector = collectors.Collector


_alias_renamed_collector()
try:
    from benchmarl.algorithms import IppoConfig, MappoConfig  # noqa: E402
    from benchmarl.environments import TaskClass  # noqa: E402
    from benchmarl.experiment import Experiment, ExperimentConfig  # noqa: E402
    from benchmarl.experiment.callback import Callback  # noqa: E402
    from benchmarl.models import MlpConfig  # noqa: E402
except ModuleNotFoundError as exc:  # optional: nothing else in the package imports it
    if (exc.name or "").split(".")[0] != "benchmarl":
        raise
    raise ModuleNotFoundError("gpg_mujoco.envs.benchmarl_task needs BenchMARL: pip install "
                              "--no-deps 'benchmarl==1.5.2' (see docs/benchmarl.md)",
                              name="benchmarl") from exc

ENV_NAME = "disks"


def shipped_sensing(name: str) -> dict[str, Any]:
    """The sensing overrides of the shipped policy trained on disks/`name`; {} if none ships.

    Read from its metadata.json (no checkpoint load), so building a task stays cheap."""
    path = policies_dir() / name / "metadata.json"
    if not path.is_file():
        return {}
    meta = json.loads(path.read_text())
    if meta.get("task") != f"{ENV_NAME}/{name}":
        return {}
    return {k: v for k, v in (meta.get("task_overrides") or {}).items() if k in SENSING_FIELDS}


# Keys of a DisksTask's config that are options of the TorchRL environment, not WorldConfig
# fields: MuJoCo's threads per environment, and each robot's reward (`DisksTorchRLEnv`).
ENV_OPTIONS = ("threads", "robot_reward", "progress_cap")


class DisksTask(TaskClass):
    """One disks task as BenchMARL sees it: `name` is the task, `config` its WorldConfig
    overrides plus the environment's options (ENV_OPTIONS). Build it with `disks_task`."""

    def world_config(self) -> WorldConfig:
        """The training world: the task with every override in `config`."""
        return env_config(self.name, None, self._overrides())

    def evaluation_config(self) -> WorldConfig:
        """The world a trained actor is judged on: the task as the suite defines it, with only
        the sensing overrides (which the actor's input needs), as `gpg-mujoco evaluate` runs a
        policy on a task. Other overrides (reward, horizon, N, ...) do not carry over."""
        sensing = {k: v for k, v in self._overrides().items() if k in SENSING_FIELDS}
        return task_config(ENV_NAME, self.name, **sensing)

    def _overrides(self) -> dict[str, Any]:
        return {k: v for k, v in self.config.items() if k not in ENV_OPTIONS}

    def _env_options(self) -> dict[str, Any]:
        return {k: v for k, v in self.config.items() if k in ENV_OPTIONS}

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:
        if not continuous_actions:
            raise ValueError("the disks tasks have continuous actions only")
        name, overrides, options = self.name, self._overrides(), self._env_options()

        def make() -> EnvBase:
            env = DisksTorchRLEnv(name, num_envs=num_envs, device=device, **options,
                                  **overrides)
            if seed is not None:
                env.set_seed(seed)
            return env
        return make

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return self.world_config().episode_steps

    def has_render(self, env: EnvBase) -> bool:
        return False

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return {GROUP: [f"robot_{i}" for i in range(self.world_config().n_robots)]}

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched
        return Composite({GROUP: Composite({"observation": spec[GROUP, "observation"].clone()},
                                           shape=spec[GROUP].shape)})

    def info_spec(self, env: EnvBase) -> Composite | None:
        return None

    def state_spec(self, env: EnvBase) -> Composite | None:
        return None  # MAPPO's centralised critic reads every robot's observation instead

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return ENV_NAME


def disks_task(name: str = "single_integrator_5", shipped: bool = True, threads: int = 1,
               robot_reward: str = "team", progress_cap: float = 2.5,
               **overrides: Any) -> DisksTask:
    """The BenchMARL task of disks/`name`, sensing as its shipped policy does (`shipped`)
    unless `overrides` (any WorldConfig field, e.g. reward="shaped") say otherwise.

    `robot_reward` is each robot's training reward (`torchrl_env.ROBOT_REWARDS`): "team" (the
    default: every robot gets the team's), or a per-robot share of the shaped reward,
    "difference", "free_progress" (its distance to its nearest free goal, capped at
    `progress_cap` m) or "free_approach" (how much closer it came this step to that goal),
    each minus the collision penalty of the robot's own onsets.
    Evaluation is the same either way (`evaluation_config`).

    The config is checked here (by building one environment), so a bad task name, field or
    option fails before an Experiment is built."""
    config = {**(shipped_sensing(name) if shipped else {}), **overrides}
    options = {"threads": threads}
    if robot_reward != "team":
        options |= {"robot_reward": robot_reward, "progress_cap": progress_cap}
    task = DisksTask(name=name, config={**config, **options})
    check_robot_reward(task.world_config(), robot_reward, progress_cap)
    return task


def actor_controller(actor: TensorDictModuleBase, deterministic: bool = True
                     ) -> Callable[[dict[str, np.ndarray], Any], np.ndarray]:
    """A suite controller (obs, world) -> actions (B, N, d) that runs a BenchMARL actor (a
    module reading (GROUP, "observation") and writing (GROUP, "action")) on the features.

    Deterministic by default (BenchMARL's evaluation mode: for its TanhNormal, the squashed
    mean)."""
    kind = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM

    def act(obs: dict[str, np.ndarray], world: Any) -> np.ndarray:
        feats = torch.as_tensor(np.asarray(obs["features"], dtype=np.float32))
        b, n = feats.shape[:2]
        td = TensorDict({GROUP: TensorDict({"observation": feats}, batch_size=(b, n))},
                        batch_size=(b,))
        with torch.no_grad(), set_exploration_type(kind):
            out = actor(td)
        return out.get((GROUP, "action")).numpy().astype(np.float64)
    return act


def evaluate_actor(actor: TensorDictModuleBase, task: DisksTask, episodes: int = 100,
                   seed: int | None = None, split: str = "validation", batch_size: int = 50,
                   method: str = "benchmarl", progress: bool = False
                   ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(summary, records) of `actor` on `task.evaluation_config()`, by `evaluation.rollout`:
    episodes 0.. of the split's seed (or `seed`), coverage success as the suite defines it,
    Wilson 95 % intervals (`evaluation.summarize`)."""
    from gpg_mujoco.evaluation import rollout, summarize
    from gpg_mujoco.protocol import split_seed

    seed = split_seed(split) if seed is None else seed
    records = rollout(actor_controller(actor), task.evaluation_config(), episodes, seed,
                      batch_size=batch_size, method=method, task=f"{ENV_NAME}/{task.name}",
                      progress=progress)
    return summarize(records), records


# ------------------------------------------------------------------------------------------
# Training on CPU with a wall-clock budget
# ------------------------------------------------------------------------------------------

ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig}


def cpu_experiment(task: DisksTask, algorithm: str = "mappo", seed: int = 0, envs: int = 64,
                   frames_per_batch: int | None = None, epochs: int = 10,
                   minibatch: int = 1600, lr: float = 3e-4, gamma: float = 0.99,
                   hidden: tuple[int, ...] = (128, 128),
                   critic_hidden: tuple[int, ...] = (256, 256), max_frames: int = 10**9,
                   normalize_advantage: bool = True, init_std: float | None = None,
                   entropy_coef: float | None = None, lmbda: float | None = None,
                   clip_epsilon: float | None = None, folder: str | None = None,
                   callbacks: list[Callback] | None = None) -> Experiment:
    """A BenchMARL Experiment on `task` for CPU: no loggers, no checkpoints and no BenchMARL
    evaluation (the suite's protocol judges the actor: `evaluate_actor`), one shared MLP
    actor, and by default whole episodes per batch (`envs` x the task's horizon frames).

    BenchMARL's PPO does not normalise advantages; `normalize_advantage` turns it on. The
    shaped reward is negative at every step (minus the goal distances), so while the critic
    still under-predicts, every advantage is negative and the unnormalised loss pushes down
    the likelihood of whatever was sampled: on single_integrator_5 (seed 0) the training
    return fell from -80 to -164 in 21 iterations without it, and rose to -68 in 25 with it.

    `init_std` sets the actor's initial standard deviation (before the tanh; BenchMARL's
    `biased_softplus_1.0` scale mapping starts at 1.0), and `entropy_coef`, `lmbda` (GAE's
    lambda) and `clip_epsilon` replace BenchMARL's PPO defaults (0, 0.9, 0.2); None keeps them.

    `folder` receives BenchMARL's config.pkl (default: a new temporary folder)."""
    algo = ALGORITHMS[algorithm].get_from_yaml()
    if init_std is not None:
        if not init_std > 0:
            raise ValueError(f"init_std must be > 0, got {init_std!r}")
        algo.scale_mapping = f"biased_softplus_{float(init_std)}"
    for key, value in (("entropy_coef", entropy_coef), ("lmbda", lmbda),
                       ("clip_epsilon", clip_epsilon)):
        if value is not None:
            setattr(algo, key, float(value))
    cfg = ExperimentConfig.get_from_yaml()
    frames = frames_per_batch or envs * task.world_config().episode_steps
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.loggers, cfg.create_json, cfg.render = [], False, False
    cfg.evaluation, cfg.evaluation_episodes = False, 1   # its test env is built all the same
    cfg.checkpoint_interval, cfg.checkpoint_at_end = 0, False
    cfg.save_folder = folder or tempfile.mkdtemp(prefix="benchmarl_")
    cfg.on_policy_n_envs_per_worker = envs
    cfg.on_policy_collected_frames_per_batch = frames
    cfg.on_policy_n_minibatch_iters = epochs
    cfg.on_policy_minibatch_size = min(minibatch, frames)
    cfg.lr, cfg.gamma = lr, gamma
    cfg.max_n_frames, cfg.max_n_iters = max_frames, None
    actor = MlpConfig.get_from_yaml()
    actor.num_cells = list(hidden)
    critic = MlpConfig.get_from_yaml()
    critic.num_cells = list(critic_hidden)
    experiment = Experiment(task=task, algorithm_config=algo, model_config=actor,
                            critic_model_config=critic, seed=seed, config=cfg,
                            callbacks=callbacks or [])
    for loss in experiment.losses.values():
        if hasattr(loss, "normalize_advantage"):
            loss.normalize_advantage = normalize_advantage
            # Over the batch, per robot (the advantage is (batch, robots, 1)), as torchrl
            # advises for several agents.
            loss.normalize_advantage_exclude_dims = (-2,)
    return experiment


class BudgetSpent(BaseException):
    """Ends BenchMARL's training loop early. A BaseException, so `Experiment.run`'s
    `except Exception` does not report it as a failure (`run_experiment` closes instead)."""


class TrainingCurve(Callback):
    """One point per iteration (frames, wall s, mean training return, PPO losses); every
    `eval_every_s` also the deterministic actor's coverage on the first `eval_episodes`
    episodes of `split` (`evaluate_actor`). Ends the run once `budget_s` wall seconds or
    `max_frames` frames are reached, which BenchMARL's own limits (frames, iterations) cannot
    say. A module-level class: BenchMARL pickles its callbacks."""

    def __init__(self, task: DisksTask, budget_s: float = math.inf,
                 max_frames: int | None = None, eval_every_s: float = math.inf,
                 eval_episodes: int = 0, split: str = "validation", verbose: bool = True
                 ) -> None:
        super().__init__()
        self.task, self.budget_s, self.max_frames = task, budget_s, max_frames
        self.eval_every_s, self.eval_episodes, self.split = eval_every_s, eval_episodes, split
        self.verbose = verbose
        self.points: list[dict[str, Any]] = []
        self.start()

    def start(self) -> None:
        """Start the clock (and the curve) now."""
        self.t0 = time.perf_counter()
        self.next_eval = 0.0
        self.points = []

    def on_train_end(self, training_td: Any, group: str) -> None:
        exp = self.experiment
        wall = time.perf_counter() - self.t0
        point = {"iteration": exp.n_iters_performed + 1, "frames": exp.total_frames,
                 "wall_s": wall, "train_return": float(exp.mean_return),
                 **{k: float(training_td[k].mean()) for k in ("loss_objective", "loss_critic")
                    if k in training_td.keys()}}
        done = wall >= self.budget_s or (self.max_frames is not None
                                         and exp.total_frames >= self.max_frames)
        if self.eval_episodes and (wall >= self.next_eval or done):
            s, _ = evaluate_actor(exp.policy, self.task, self.eval_episodes, split=self.split,
                                  batch_size=self.eval_episodes)
            point |= {k: s[k]["mean"] for k in ("coverage_success", "coverage", "collisions")}
            self.next_eval = wall + self.eval_every_s
            if self.verbose:
                tqdm.write(f"{exp.total_frames:>9d} frames {wall:6.0f} s  train return "
                           f"{point['train_return']:8.2f}  {self.split}[:{self.eval_episodes}]"
                           f" coverage success {point['coverage_success']:.2f}, goals "
                           f"covered {point['coverage']:.2f}")
        self.points.append(point)
        if done:
            raise BudgetSpent


def run_experiment(experiment: Experiment, curve: TrainingCurve | None = None
                   ) -> list[dict[str, Any]]:
    """Run `experiment` to its end or to `curve`'s budget (whose clock starts now) and return
    the curve's points; the experiment is closed either way."""
    if curve is not None:
        curve.start()
    try:
        experiment.run()
    except BudgetSpent:
        experiment.close()
    return curve.points if curve is not None else []
