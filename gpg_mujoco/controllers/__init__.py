"""One registry of named methods, which the CLI, the studies, the benchmark and DAgger use.

A *controller* is any callable ``(obs: dict, world) -> actions (B, N, d)``, normalised as the
world applies them. A method name gives one through `make_controller`; a scripted method
that is memoryless is also a DAgger expert (`expert`: its labels for any world state). Your
own controller plugs in by "module:factory" (`load_controller`, docs/controllers.md).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from gpg_mujoco.controllers.learned import policy_controller
from gpg_mujoco.controllers.scripted import (
    CAPTBaseline,
    capt_replan_expert,
    greedy_controller,
    hungarian_controller,
    local_assignment_controller,
    local_greedy_controller,
    local_greedy_vo_expert,
    local_matching_controller,
)
from gpg_mujoco.sim.config import WorldConfig

__all__ = ["EXPERTS", "METHODS", "VO_METHODS", "Controller", "Method", "expert",
           "load_controller", "make_controller", "policy_controller"]

Controller = Callable[[dict[str, np.ndarray], Any], np.ndarray]
Labels = Callable[..., np.ndarray]  # labels(world, **kwargs) -> normalised actions (B, N, d)


@dataclass(frozen=True)
class Method:
    """How a named method acts: `build(policy, deterministic, vo)` gives its controller;
    `labels`, for a memoryless scripted method, is the DAgger expert behind it."""

    build: Callable[[torch.nn.Module | None, bool, dict[str, Any]], Controller]
    labels: Labels | None = None
    policy: bool = False   # needs a learned policy
    vo: bool = False       # runs behind the VO safety layer and takes its options


def _vo_layer(inner: Controller, vo: dict[str, Any]) -> Controller:
    from gpg_mujoco.safety import VOSafetyLayer

    return VOSafetyLayer(inner, **vo)


def _learned(policy: torch.nn.Module | None, deterministic: bool) -> Controller:
    return policy_controller(policy, deterministic=deterministic)


def _orca() -> Controller:
    from gpg_mujoco.baselines.orca import ORCABaseline

    return ORCABaseline()


def _scripted(labels: Labels) -> Method:
    return Method(build=lambda policy, det, vo: lambda obs, world: labels(world), labels=labels)


def _local_greedy_vo(policy: torch.nn.Module | None, det: bool, vo: dict[str, Any]
                     ) -> Controller:
    if vo:  # the layer with the caller's options around the plain nearest-free-goal rule
        return _vo_layer(lambda obs, w: local_greedy_controller(w), vo)
    return lambda obs, world: local_greedy_vo_expert(world)


REGISTRY: dict[str, Method] = {
    "gpg": Method(build=lambda policy, det, vo: _learned(policy, det), policy=True),
    "gpg_vo": Method(build=lambda policy, det, vo: _vo_layer(_learned(policy, det), vo),
                     policy=True, vo=True),
    "capt": Method(build=lambda policy, det, vo: CAPTBaseline()),
    "orca": Method(build=lambda policy, det, vo: _orca()),
    "hungarian": _scripted(hungarian_controller),
    "greedy": _scripted(greedy_controller),
    "capt_replan": _scripted(capt_replan_expert),
    "safe_hungarian": _scripted(functools.partial(capt_replan_expert, shared=False)),
    "safe_greedy": _scripted(functools.partial(capt_replan_expert, shared=False, greedy=True)),
    "local_greedy": _scripted(local_greedy_controller),
    "local_greedy_vo": Method(build=_local_greedy_vo, labels=local_greedy_vo_expert, vo=True),
    "local_matching": _scripted(local_matching_controller),
    "local_matching_vo": Method(
        build=lambda policy, det, vo: _vo_layer(
            lambda obs, w: local_matching_controller(w), vo), vo=True),
    "local_assignment": _scripted(local_assignment_controller),
}
METHODS: tuple[str, ...] = tuple(REGISTRY)
VO_METHODS: tuple[str, ...] = tuple(m for m, spec in REGISTRY.items() if spec.vo)
EXPERTS: tuple[str, ...] = tuple(m for m, spec in REGISTRY.items() if spec.labels is not None)


def make_controller(method: str, policy: torch.nn.Module | None = None,
                    deterministic: bool = True, vo: dict[str, Any] | None = None
                    ) -> Controller:
    """Controller for a method name (see METHODS); "gpg" and "gpg_vo" need a policy. `vo`:
    keyword arguments of the VO safety layer for the VO_METHODS (e.g.
    {"lag_compensation": False}); the other methods refuse them."""
    spec = REGISTRY.get(method)
    if spec is None:
        raise ValueError(f"unknown method {method!r}; choose from {METHODS}")
    vo = dict(vo or {})
    if vo:
        from gpg_mujoco.safety import check_layer_options

        if not spec.vo:
            raise ValueError(f"vo options {sorted(vo)} apply to methods "
                             f"{' and '.join(VO_METHODS)}, not {method!r}")
        check_layer_options(vo)
    if spec.policy and policy is None:
        raise ValueError(f"method {method!r} needs --policy")
    return spec.build(policy, deterministic, vo)


def expert(name: str) -> Labels:
    """The labels of a DAgger expert: `expert(name)(world, **expert_kwargs)`."""
    spec = REGISTRY.get(name)
    if spec is None or spec.labels is None:
        raise ValueError(f"unknown expert {name!r}; choose from {sorted(EXPERTS)}")
    return spec.labels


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
