"""`gpg-mujoco transfer --goals FILE [--starts FILE]`: your layout is one more formation of
the study, at its own N, judged like the built-in ones, and keyed by its points so a resumed
run never mixes layouts; a bad file is one line naming the option."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gpg_mujoco import cli
from gpg_mujoco.cli import OwnLayout, points_digest
from gpg_mujoco.controllers import make_controller
from gpg_mujoco.evaluation import custom_layout, load_task, rollout
from gpg_mujoco.studies import transfer

OWN = np.c_[np.linspace(-2.0, 2.0, 6), [2.0, 3.0, 2.0, 3.0, 2.0, 3.0]]
ARGS = ["--methods", "capt", "--seeds", "1", "--crossings", "1", "--no-progress"]


def _cells(out):
    return [json.loads(line) for line in (out / "cells.jsonl").read_text().splitlines()]


def test_your_goals_run_as_a_formation_at_their_own_n(tmp_path):
    np.savetxt(tmp_path / "my_goals.csv", OWN, delimiter=",")
    out = tmp_path / "t"
    assert cli.main(["transfer", "--goals", str(tmp_path / "my_goals.csv"), "--formations",
                     "grid", "--sizes", "4", "--out", str(out), *ARGS]) == 0
    rows = json.loads((out / "transfer.json").read_text())["rows"]
    assert [(r["formation"], r["n_robots"]) for r in rows] == [("grid", 4), ("my_goals", 6)]
    assert "| my_goals | 6 | capt |" in (out / "transfer.md").read_text()
    cell = next(c for c in _cells(out) if c["cell"]["formation"] == "my_goals")
    assert cell["cell"]["goals_sha"] == points_digest(OWN)
    # The record is the API's episode on exactly these goals (starts: the study's rule).
    config, starts = custom_layout(load_task(f"disks/{transfer.OWN_TASK}"), OWN, crossings=1.0)
    api = rollout(make_controller("capt"), config, 1, 0, 1, goals=OWN, starts=starts)[0]
    for key in ("coverage", "time_to_goals", "path_length", "steps", "collisions"):
        assert cell["record"][key] == api[key]


def test_random_shapes_are_seven_unseen_formations_new_every_seed(tmp_path):
    out = tmp_path / "shapes"
    assert cli.main(["transfer", "--formations", "random_shapes", "--sizes", "12", "--out",
                     str(out), "--methods", "capt", "--seeds", "2", "--crossings", "1",
                     "--no-progress"]) == 0
    rows = json.loads((out / "transfer.json").read_text())["rows"]
    assert [r["formation"] for r in rows] == list(transfer.FAMILIES["random_shapes"])
    assert len(rows) == 7
    assert all(r["n_robots"] == 12 and r["coverage"] == 1.0 for r in rows)  # CAPT covers all
    base = transfer.base_config("dense_curve", 12, None)
    (a, _), (b, _) = (transfer.layout("dense_curve", 12, seed, base) for seed in (0, 1))
    assert not np.allclose(a, b)       # another shape per seed
    d = np.linalg.norm(a[:, None] - a[None], axis=-1) + np.eye(12) * 9
    assert d.min() == pytest.approx(0.25, rel=1e-6)   # 2.5 robot radii apart


def test_without_formations_only_your_layout_runs_and_starts_are_used(tmp_path):
    np.save(tmp_path / "mine.npy", OWN)
    np.save(tmp_path / "starts.npy", OWN - [0.0, 5.0])
    out = tmp_path / "t"
    assert cli.main(["transfer", "--goals", str(tmp_path / "mine.npy"), "--starts",
                     str(tmp_path / "starts.npy"), "--out", str(out), *ARGS]) == 0
    rows = json.loads((out / "transfer.json").read_text())["rows"]
    assert [(r["formation"], r["n_robots"]) for r in rows] == [("mine", 6)]
    (cell,) = _cells(out)
    assert cell["cell"]["starts_sha"] == points_digest(OWN - [0.0, 5.0])
    config, starts = custom_layout(load_task(f"disks/{transfer.OWN_TASK}"), OWN,
                                   OWN - [0.0, 5.0], crossings=1.0)
    api = rollout(make_controller("capt"), config, 1, 0, 1, goals=OWN, starts=starts)[0]
    assert cell["record"]["path_length"] == api["path_length"]


def test_an_edited_file_is_new_cells_never_a_resumed_one(tmp_path):
    path = tmp_path / "my_goals.csv"
    out = tmp_path / "t"
    argv = ["transfer", "--goals", str(path), "--out", str(out), *ARGS]
    np.savetxt(path, OWN, delimiter=",")
    assert cli.main(argv) == 0
    old = _cells(out)[0]["cell"]
    np.savetxt(path, OWN * 1.5, delimiter=",")
    assert cli.main(argv) == 0
    cells = _cells(out)
    assert [c["cell"]["goals_sha"] for c in cells] == [points_digest(OWN),
                                                       points_digest(OWN * 1.5)]
    assert cells[0]["record"]["path_length"] != cells[1]["record"]["path_length"]
    # A worker meeting a cell whose file changed under it refuses rather than mislabel.
    with pytest.raises(ValueError, match="changed during the run"):
        transfer.transfer_cell(old)
    assert OwnLayout.from_cell(cells[1]["cell"]).goals.shape == (6, 2)


@pytest.mark.parametrize("goals, starts, message", [
    (None, "starts.npy", "--starts needs --goals"),
    ("g3.csv", None, "3-D points"),
    ("my_goals.csv", "five.csv", "--starts"),
    ("missing.csv", None, "cannot read it"),
    ("wide.csv", None, "N x 2 or N x 3"),
    ("circle.csv", None, "built-in formation"),
    ("close.csv", None, "apart"),
    ("two.csv", None, "sense_robots"),   # too few robots for the task's sensing
])
def test_a_bad_layout_is_one_line(goals, starts, message, tmp_path, capsys):
    np.savetxt(tmp_path / "my_goals.csv", OWN, delimiter=",")
    np.savetxt(tmp_path / "circle.csv", OWN, delimiter=",")
    np.save(tmp_path / "starts.npy", OWN - [0.0, 5.0])
    np.savetxt(tmp_path / "g3.csv", np.c_[OWN, np.ones(6)], delimiter=",")
    np.savetxt(tmp_path / "five.csv", OWN[:5] - [0.0, 5.0], delimiter=",")
    np.savetxt(tmp_path / "wide.csv", np.ones((6, 4)), delimiter=",")
    np.savetxt(tmp_path / "close.csv", np.r_[OWN[:5], [[-1.95, 2.0]]], delimiter=",")
    np.savetxt(tmp_path / "two.csv", OWN[:2], delimiter=",")
    argv = ["transfer", "--out", str(tmp_path / "t"), *ARGS]
    if message == "built-in formation":
        argv += ["--formations", "circle", "--sizes", "4"]
    for option, name in (("--goals", goals), ("--starts", starts)):
        if name is not None:
            argv += [option, str(tmp_path / name)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert ("--goals" in err or "--starts" in err) and not (tmp_path / "t").exists()


@pytest.mark.parametrize("method", ["capt", "local_assignment"])
def test_a_scripted_method_runs_without_the_claims_only_the_policy_reads(method):
    # The claims policy's sensing, whose claims are most of a step's cost at large N: a method
    # that does not read the observation gives the record it gives with them computed.
    policy = transfer._resolve("transfer_free_goals_claims")
    cell = {"formation": "curve", "n_robots": 12, "method": method, "seed": 3,
            "policy": policy, "crossings": 1.0}
    record = transfer.transfer_cell(cell)
    base = transfer.base_config("curve", 12, transfer._policy(policy)[1])
    assert base.goal_claims and base.claim_rounds == 2
    goals, starts = transfer.layout("curve", 12, 3, base)
    config = base.replace(episode_steps=transfer.episode_steps(goals, starts, base, 1.0))
    full = rollout(make_controller(method), config, 1, 3, 1, goals=goals, starts=starts)[0]
    for key in ("coverage", "time_to_goals", "time_to_95", "path_length", "steps",
                "collisions"):
        assert record[key] == full[key]


def test_capt_above_its_largest_n_is_left_out_aloud_and_alone_is_one_line(tmp_path, capsys):
    out = tmp_path / "t"
    assert cli.main(["transfer", "--formations", "grid", "--sizes", "6", "12", "--capt-max-n",
                     "10", "--out", str(out), *ARGS]) == 0
    rows = json.loads((out / "transfer.json").read_text())["rows"]
    assert [(r["n_robots"], r["method"]) for r in rows] == [(6, "capt")]
    assert "capt at N = 12 left out (above --capt-max-n 10)" in capsys.readouterr().err
    assert cli.main(["transfer", "--formations", "grid", "--sizes", "12", "--capt-max-n", "10",
                     "--out", str(tmp_path / "u"), *ARGS]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("nothing to run: capt at N = 12 is above --capt-max-n 10")
