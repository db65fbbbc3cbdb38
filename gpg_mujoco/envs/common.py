"""What every adapter does the same way: the task's config and the batch size it is given."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.tasks import task_config


def env_config(task: str | None, config: WorldConfig | None, overrides: Mapping[str, Any],
               obstacles: np.ndarray | None = None) -> WorldConfig:
    """The disks task `task` (default single_integrator_5; "disks/NAME" as the CLI spells it
    is the same), or `config`, with `overrides`.

    Hand-placed obstacles set n_obstacles unless it is given: the scene is compiled with one
    body per obstacle."""
    over = dict(overrides)
    if obstacles is not None:
        over.setdefault("n_obstacles", len(obstacles))
    if config is None:
        name = task or "single_integrator_5"
        domain, _, rest = name.rpartition("/")
        if domain not in ("", "disks"):
            raise ValueError(f"task: these environments wrap the disks domain, got {name!r} "
                             f"(quadrotors: suite.load('quadrotors', ...))")
        return task_config("disks", rest, **over)
    return config.replace(**over) if over else config


def check_num_envs(num_envs: Any) -> int:
    if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    return int(num_envs)
