"""Quadrotor domain: N free-flying quadrotors (Crazyflie-class or AirSim-like presets) whose
policy outputs desired accelerations, tracked by thrust + an inner attitude loop at the physics
rate; scripted take-off, crash detection, observation latency (gpg_mujoco/quadrotor).

Tasks are declared in `tasks/quadrotors.toml` (WorldConfig fields plus QuadrotorConfig fields);
`suite.load("quadrotors", "cube", task_kwargs={"n_robots": 64})` overrides any of them.
"""

from __future__ import annotations

import collections.abc  # noqa: F401  (dm_control's containers uses it without importing it)
from collections.abc import Callable
from typing import Any

import numpy as np
from dm_control.utils import containers

from gpg_mujoco import tasks
from gpg_mujoco.quadrotor.config import QuadrotorConfig
from gpg_mujoco.quadrotor.world import QuadrotorWorld
from gpg_mujoco.suite.environment import DisksEnvironment
from gpg_mujoco.tasks import domain_tasks

DOMAIN = "quadrotors"
SUITE = containers.TaggedTasks()
def task_config(task: str, **overrides: Any) -> QuadrotorConfig:
    """The QuadrotorConfig of `quadrotors/task` with `overrides` (any field of either config)."""
    return tasks.task_config(DOMAIN, task, config_type=QuadrotorConfig, **overrides)


class QuadrotorEnvironment(DisksEnvironment):
    """dm_env over one quadrotor episode; reset() includes the scripted take-off.

    `config` is the embedded 3-D WorldConfig (specs, sensing); `quad_config` the full one.
    """

    def __init__(self, config: QuadrotorConfig, seed: int | None = None,
                 goals: np.ndarray | None = None, starts: np.ndarray | None = None,
                 task_name: str = "") -> None:
        self.quad_config = config
        self.config = config.world
        self.task_name = task_name
        self.world = QuadrotorWorld(config, batch_size=1, seed=seed, goals=goals,
                                    starts=starts)
        self.last_info: dict[str, Any] = {}
        self._needs_reset = True


def _loader(task: str) -> Callable[..., QuadrotorEnvironment]:
    def load(goals: np.ndarray | None = None, starts: np.ndarray | None = None,
             environment_kwargs: dict[str, Any] | None = None,
             **overrides: Any) -> QuadrotorEnvironment:
        return QuadrotorEnvironment(task_config(task, **overrides), goals=goals,
                                    starts=starts, task_name=task,
                                    **(environment_kwargs or {}))

    load.__name__ = task
    load.__doc__ = f"Load the `{DOMAIN}/{task}` task."
    return load


for _name, _table in domain_tasks(DOMAIN).items():
    SUITE.add(*_table.get("tags", ()))(_loader(_name))
