"""Disk-robot domain: planar robots on actuated slide joints, goals and disk obstacles.

Tasks are declared in `tasks/disks.toml`; this module registers one loader per table, tagged
with the table's `tags`, in a dm_control `TaggedTasks` container.
"""

from __future__ import annotations

import collections.abc  # noqa: F401  (dm_control's containers uses it without importing it)
from collections.abc import Callable
from typing import Any

import numpy as np
from dm_control.utils import containers

from gpg_mujoco.suite.environment import DisksEnvironment
from gpg_mujoco.tasks import domain_tasks, task_config

DOMAIN = "disks"
SUITE = containers.TaggedTasks()


def _loader(task: str) -> Callable[..., DisksEnvironment]:
    def load(goals: np.ndarray | None = None, starts: np.ndarray | None = None,
             obstacles: np.ndarray | None = None,
             environment_kwargs: dict[str, Any] | None = None,
             **overrides: Any) -> DisksEnvironment:
        if obstacles is not None:   # the scene is compiled with one body per obstacle
            overrides.setdefault("n_obstacles", len(obstacles))
        config = task_config(DOMAIN, task, **overrides)
        return DisksEnvironment(config, goals=goals, starts=starts, obstacles=obstacles,
                                task_name=task, **(environment_kwargs or {}))

    load.__name__ = task
    load.__doc__ = f"Load the `{DOMAIN}/{task}` task."
    return load


for _name, _table in domain_tasks(DOMAIN).items():
    SUITE.add(*_table.get("tags", ()))(_loader(_name))
