"""dm_control-style registry of gpg-mujoco tasks.

    from gpg_mujoco import suite
    env = suite.load("disks", "single_integrator_5")
    env = suite.load("disks", "block_to_word", task_kwargs={"n_robots": 300, "seed": 1})

`task_kwargs` overrides any WorldConfig field; `goals` / `starts` arrays (N, 2) fix the layout.
"""

from __future__ import annotations

from typing import Any

import dm_env

from gpg_mujoco.suite import disks, quadrotors

_DOMAINS = {"disks": disks, "quadrotors": quadrotors}

ALL_TASKS: tuple[tuple[str, str], ...] = tuple(
    (name, task) for name, module in _DOMAINS.items() for task in module.SUITE)


def _tagged(tag: str) -> tuple[tuple[str, str], ...]:
    return tuple((name, task) for name, module in _DOMAINS.items()
                 for task in module.SUITE.tagged(tag))


BENCHMARKING = _tagged("benchmarking")
PAPER = _tagged("paper")
FORMATIONS = _tagged("formation")
UNSEEN = _tagged("unseen")  # a new goal shape per episode: layouts no policy was tuned on

TASKS_BY_DOMAIN: dict[str, tuple[str, ...]] = {
    name: tuple(module.SUITE) for name, module in _DOMAINS.items()}


def load(domain_name: str, task_name: str, task_kwargs: dict[str, Any] | None = None,
         environment_kwargs: dict[str, Any] | None = None) -> dm_env.Environment:
    """Return the dm_env environment of `domain_name/task_name`.

    Raises ValueError naming the valid domains or tasks when a name is unknown.
    """
    if domain_name not in _DOMAINS:
        raise ValueError(f"unknown domain {domain_name!r}; valid domains: {sorted(_DOMAINS)}")
    module = _DOMAINS[domain_name]
    if task_name not in module.SUITE:
        raise ValueError(f"unknown task {task_name!r} in domain {domain_name!r}; valid tasks: "
                         f"{sorted(module.SUITE)}")
    return module.SUITE[task_name](**(task_kwargs or {}),
                                   environment_kwargs=environment_kwargs or {})
