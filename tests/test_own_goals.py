"""Your own goals: `evaluate --goals FILE` and `custom_layout` set a task up on them as the
transfer study sets up its formations (starts in a block clear of the goals, drawn per
episode; the horizon scaled to the layout), and a bad file is one line naming --goals."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gpg_mujoco import cli
from gpg_mujoco.controllers import make_controller
from gpg_mujoco.evaluation import custom_layout, load_points, load_task, rollout
from gpg_mujoco.sim.world import DiskWorld
from gpg_mujoco.studies import transfer

RING = np.c_[2.5 * np.cos(np.linspace(0, 2 * np.pi, 12, endpoint=False)),
             2.5 * np.sin(np.linspace(0, 2 * np.pi, 12, endpoint=False)) + 4.0]


def test_points_load_from_npy_and_csv(tmp_path):
    np.save(tmp_path / "g.npy", RING)
    np.savetxt(tmp_path / "g.csv", RING, delimiter=",", header="x,y")
    np.testing.assert_array_equal(load_points(tmp_path / "g.npy"), RING)
    np.testing.assert_allclose(load_points(tmp_path / "g.csv"), RING)


def test_starts_are_drawn_per_episode_clear_of_the_goals():
    config, starts = custom_layout(load_task("disks/single_integrator_5"), RING)
    assert config.n_robots == len(RING) and callable(starts)
    w = DiskWorld(config, batch_size=3, seed=0, goals=RING, starts=starts)
    w.reset()
    firsts = w.positions
    assert not np.array_equal(firsts[0], firsts[1])            # one block per episode
    assert (firsts[..., 1].max() < RING[:, 1].min() - 1.9).all()  # 2 m below the goals
    probe = transfer.start_block(RING, np.random.default_rng(0), config)
    assert config.episode_steps == transfer.episode_steps(RING, probe, config,
                                                          transfer.CROSSINGS)


def test_evaluate_goals_is_the_api_call(tmp_path, capsys):
    np.save(tmp_path / "ring.npy", RING)
    assert cli.main(["evaluate", "--task", "disks/single_integrator_5", "--method", "capt",
                     "--goals", str(tmp_path / "ring.npy"), "--episodes", "2",
                     "--json", str(tmp_path / "out.json")]) == 0
    records = json.loads((tmp_path / "out.json").read_text())["records"]
    config, starts = custom_layout(load_task("disks/single_integrator_5"), RING)
    api = rollout(make_controller("capt"), config, 2, records[0]["seed"], goals=RING,
                  starts=starts, method="capt", task="disks/single_integrator_5")
    timing = ("decision_time", "decision_time_per_episode")
    assert [{k: v for k, v in r.items() if k not in timing} for r in records] == [
        {k: v for k, v in r.items() if k not in timing} for r in api]
    assert all(r["coverage_success"] and r["n_robots"] == 12 for r in records)


@pytest.mark.parametrize("content, name, message", [
    ("1,2,3,4\n5,6,7,8\n", "g.csv", "N x 2 or N x 3"),
    ("", "g.txt", "give a .npy or .csv file"),
    (None, "missing.npy", "cannot read it"),
    ("x,y\n0,0\n1,0\n", "header.csv", "# for comments and headers"),
])
def test_a_bad_goals_file_is_one_line(content, name, message, tmp_path, capsys):
    if content is not None:
        (tmp_path / name).write_text(content)
    rc = cli.main(["evaluate", "--task", "disks/single_integrator_5", "--method", "capt",
                   "--goals", str(tmp_path / name), "--episodes", "1"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "--goals" in err and message in err
