"""`evaluate --controller MODULE:FACTORY`: a user's controller is judged by the same rollout
as the built-in methods, and a bad spec is one line naming --controller."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from gpg_mujoco import cli
from gpg_mujoco.controllers.scripted import hungarian_controller
from gpg_mujoco.evaluation import load_task, rollout

ROOT = Path(__file__).resolve().parents[1]
TIMING = ("decision_time", "decision_time_per_episode")


def _plain(records):
    return [{k: v for k, v in r.items() if k not in TIMING and k != "method"} for r in records]


def test_a_plugged_in_controller_gets_the_built_in_methods_numbers(tmp_path, monkeypatch):
    # The Hungarian controller plugged in from a user's module scores exactly what the
    # built-in --method hungarian scores on the same episodes: one judge for every method.
    (tmp_path / "my_planner.py").write_text(
        "from gpg_mujoco.controllers.scripted import hungarian_controller\n"
        "def make(config):\n"
        "    return lambda obs, world: hungarian_controller(world)\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", list(sys.path))
    args = ["evaluate", "--task", "disks/point_mass_3", "--episodes", "6", "--batch-size", "4"]
    assert cli.main([*args, "--controller", "my_planner:make", "--json", "mine.json"]) == 0
    assert cli.main([*args, "--method", "hungarian", "--json", "builtin.json"]) == 0
    mine = json.loads((tmp_path / "mine.json").read_text())
    builtin = json.loads((tmp_path / "builtin.json").read_text())
    assert mine["summary"]["method"] == "my_planner:make"
    assert _plain(mine["records"]) == _plain(builtin["records"])
    # ... and both equal the Python API on the validation seed.
    api = rollout(lambda obs, world: hungarian_controller(world), load_task("disks/point_mass_3"),
                  6, mine["records"][0]["seed"], 4, task="disks/point_mass_3")
    assert _plain(api) == _plain(builtin["records"])


def test_the_shipped_example_controller_covers_goals(monkeypatch):
    monkeypatch.chdir(ROOT)
    monkeypatch.setattr(sys, "path", list(sys.path))
    from gpg_mujoco.controllers import load_controller

    cfg = load_task("disks/single_integrator_3")
    records = rollout(load_controller("examples.nearest_goal:make_controller", cfg), cfg, 4, 0)
    assert np.mean([r["coverage"] for r in records]) > 0.3


@pytest.mark.parametrize("spec, message", [
    ("my_planner", "must be package.module:factory"),
    ("my_planner:", "must be package.module:factory"),
    ("no_such_module_xyz:make", "cannot import"),
    ("my_planner:missing", "has no callable 'missing'"),
    ("my_planner:not_a_controller", "not a callable"),
])
def test_a_bad_controller_spec_is_one_line(spec, message, tmp_path, monkeypatch, capsys):
    (tmp_path / "my_planner.py").write_text("def not_a_controller(config):\n    return 3\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", list(sys.path))
    sys.modules.pop("my_planner", None)
    rc = cli.main(["evaluate", "--task", "disks/single_integrator_3", "--episodes", "1",
                   "--controller", spec])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert "--controller" in err and message in err


def test_controller_and_policy_are_exclusive(capsys):
    rc = cli.main(["evaluate", "--task", "disks/single_integrator_3", "--episodes", "1",
                   "--controller", "examples.nearest_goal:make_controller",
                   "--policy", "single_integrator_3"])
    assert rc == 2 and "exclusive" in capsys.readouterr().err
