"""Task definitions: the declarative TOML files in `tasks/` turned into `WorldConfig`s.

A task is `[defaults]` of its domain file, then its own table, then the caller's overrides.
Keeping every task in data (not code) means one place per task and nothing hidden in Python.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from gpg_mujoco.resources import packaged_tasks_dir
from gpg_mujoco.sim.config import CLAIM_FIELDS, ConfigError, WorldConfig, load_toml

_NON_WORLD_KEYS = ("tags", "description")


def tasks_dir() -> Path:
    """The folder of `<domain>.toml` files: $GPG_MUJOCO_TASKS if set (to try edited tasks
    without reinstalling), else the task files shipped with the package."""
    env = os.environ.get("GPG_MUJOCO_TASKS")
    return Path(env) if env else packaged_tasks_dir()


def domain_tasks(domain: str) -> dict[str, dict[str, Any]]:
    """Raw task tables of a domain, each merged over the domain's defaults."""
    path = tasks_dir() / f"{domain}.toml"
    if not path.exists():
        raise ValueError(f"no task file for domain {domain!r} at {path}")
    data = load_toml(path)
    defaults, tasks = data.get("defaults", {}), data.get("tasks", {})
    bad = [k for k, v in (("defaults", defaults), ("tasks", tasks)) if not isinstance(v, dict)]
    bad += [f"tasks.{name}" for name, table in (tasks.items() if not bad else ())
            if not isinstance(table, dict)]
    if bad:
        raise ConfigError(f"{path}: {', '.join(bad)} must be table(s) ([defaults], "
                          f"[tasks.<name>])")
    return {name: {**defaults, **table} for name, table in tasks.items()}


def task_config(domain: str, task: str, *, config_type: Any = WorldConfig,
                **overrides: Any) -> Any:
    """The config of `domain/task` with `overrides` applied (any field of `config_type`).

    Disks use WorldConfig; a domain with its own config class (quadrotors) passes it, and
    anything with a `from_dict` classmethod works.
    """
    tasks = domain_tasks(domain)
    if task not in tasks:
        raise ValueError(f"unknown task {task!r} in domain {domain!r}; valid tasks: "
                         f"{sorted(tasks)}")
    table = {k: v for k, v in tasks[task].items() if k not in _NON_WORLD_KEYS}
    return config_type.from_dict({**table, **overrides})


SENSING_FIELDS = ("sense_robots", "sense_goals", "sense_obstacles", "degree", "sense_range",
                  "sense_clip", "sense_free_goals", "sense_robot_velocities", *CLAIM_FIELDS)


def any_task_config(task: str, **overrides: Any) -> Any:
    """The config of "domain/name": a WorldConfig (disks) or a QuadrotorConfig (quadrotors)."""
    domain, _, name = task.rpartition("/")
    if domain == "quadrotors":
        from gpg_mujoco.quadrotor.config import QuadrotorConfig

        return task_config(domain, name, config_type=QuadrotorConfig, **overrides)
    return task_config(domain or "disks", name, **overrides)


def sensing_world(config: Any) -> WorldConfig:
    """The WorldConfig that fixes what a robot observes (a QuadrotorConfig embeds one)."""
    return config if isinstance(config, WorldConfig) else config.world


def trained_world(metadata: dict[str, Any]) -> WorldConfig:
    """The (sensing) WorldConfig of a checkpoint's training task, overrides applied."""
    task = metadata.get("task")
    if not task:
        raise ValueError("checkpoint metadata names no training task")
    return sensing_world(any_task_config(task, **dict(metadata.get("task_overrides") or {})))


def sensing_of(metadata: dict[str, Any]) -> dict[str, Any]:
    """The sensing a policy was trained with, from its checkpoint metadata.

    A policy only runs on observations laid out as in training, so any task it is transferred
    to must sense the same M robots / goals / obstacles with the same graph degree: these are
    the WorldConfig overrides that make it so (the training task's own values included).
    """
    config = trained_world(metadata)
    return {k: getattr(config, k) for k in SENSING_FIELDS}
