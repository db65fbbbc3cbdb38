"""`gpg-mujoco benchmark`: every row on the same test episodes, chunks that give the records
of one long run, a resumable sweep, and the table, JSON and plot."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gpg_mujoco import cli
from gpg_mujoco.controllers import make_controller
from gpg_mujoco.evaluation import rollout
from gpg_mujoco.protocol import TEST_SEED
from gpg_mujoco.studies import benchmark

TASK = "disks/single_integrator_3"
TIMING = ("decision_time", "decision_time_per_episode")


def _plain(records):
    return [{k: v for k, v in r.items() if k not in TIMING + ("chunk",)} for r in records]


def test_chunks_give_the_records_of_one_run_and_a_rerun_resumes(tmp_path, monkeypatch):
    monkeypatch.setattr(benchmark, "CHUNK", 2)
    data = benchmark.run_benchmark(tmp_path, methods=("capt", "gpg"), episodes=5,
                                   task_names=[TASK], progress=False)
    cells = [json.loads(line) for line in (tmp_path / "cells.jsonl").read_text().splitlines()]
    assert len(cells) == 2 * 3                       # 2 methods x chunks of 2, 2, 1
    capt = [r for c in cells if c["cell"]["method"] == "capt" for r in c["record"]["records"]]
    whole = rollout(make_controller("capt"), benchmark._task_config(TASK), 5, TEST_SEED, 5,
                    method="capt", task=TASK)
    assert _plain(capt) == _plain(whole)
    assert [r["episode"] for r in capt] == [0, 1, 2, 3, 4]
    rows = {r["method"]: r for r in data["rows"]}
    assert rows["capt"]["episodes"] == 5 and rows["capt"]["seed"] == TEST_SEED
    assert rows["capt"]["path_length_per_robot"]["mean"] > 0
    # A second run evaluates nothing: the cells file is unchanged and so are the rows.
    before = (tmp_path / "cells.jsonl").read_text()
    again = benchmark.run_benchmark(tmp_path, methods=("capt", "gpg"), episodes=5,
                                    task_names=[TASK], progress=False)
    assert (tmp_path / "cells.jsonl").read_text() == before
    assert json.dumps(again["rows"]) == json.dumps(data["rows"])
    md = (tmp_path / "benchmark.md").read_text()
    assert "| single_integrator_3 | CAPT |" in md and "| single_integrator_3 | GPG |" in md
    assert (tmp_path / "benchmark.png").stat().st_size > 0
    np.testing.assert_equal(json.loads((tmp_path / "benchmark.json").read_text())["rows"][0][
        "task"], TASK)


def test_cli_adds_a_users_controller_as_a_row(tmp_path, monkeypatch, capsys):
    (tmp_path / "mine.py").write_text(
        "from gpg_mujoco.controllers.scripted import hungarian_controller\n"
        "def make(config):\n    return lambda obs, world: hungarian_controller(world)\n")
    monkeypatch.chdir(tmp_path)
    assert cli.main(["benchmark", "--tasks", TASK, "--methods", "hungarian", "--episodes",
                     "2", "--controller", "mine:make", "--out", "b", "--no-progress"]) == 0
    rows = json.loads((tmp_path / "b" / "benchmark.json").read_text())["rows"]
    assert [r["method"] for r in rows] == ["hungarian", "mine:make"]
    # the same controller plugged in scores what the built-in one does
    a, b = (rows[0][k]["mean"] for k in ("strict_success", "time_to_goals")), (
        rows[1][k]["mean"] for k in ("strict_success", "time_to_goals"))
    assert list(a) == list(b)
    assert cli.main(["benchmark", "--tasks", "disks/nowhere", "--out", "b"]) == 2
    assert "not benchmarking tasks" in capsys.readouterr().err


def test_every_benchmarking_task_has_its_shipped_policy():
    from gpg_mujoco.resources import policies_dir

    names = [t.split("/", 1)[1] for t in benchmark.tasks()]
    assert len(names) == 9 and all(t.startswith("disks/") for t in benchmark.tasks())
    assert all((policies_dir() / n / "policy.pt").is_file() for n in names)


# Your own goals: `benchmark --goals FILE [--starts FILE] --task T`.
OWN = np.c_[np.linspace(-2.0, 2.0, 6), [2.0, 3.0, 2.0, 3.0, 2.0, 3.0]]
OWN_TASK = "disks/single_integrator_5"


def test_cli_benchmarks_your_goals_on_a_tasks_dynamics(tmp_path, monkeypatch):
    from gpg_mujoco.cli import OwnLayout, points_digest
    from gpg_mujoco.evaluation import custom_layout, load_task
    from gpg_mujoco.resources import policies_dir
    from gpg_mujoco.tasks import SENSING_FIELDS, sensing_of

    monkeypatch.setattr(benchmark, "CHUNK", 2)
    np.savetxt(tmp_path / "my_goals.csv", OWN, delimiter=",")
    out = tmp_path / "b"
    assert cli.main(["benchmark", "--goals", str(tmp_path / "my_goals.csv"), "--task",
                     OWN_TASK, "--methods", "capt", "gpg", "--episodes", "3", "--out",
                     str(out), "--no-progress"]) == 0
    rows = json.loads((out / "benchmark.json").read_text())["rows"]
    assert [(r["layout"], r["task"], r["method"], r["n_robots"], r["episodes"])
            for r in rows] == [("my_goals", OWN_TASK, m, 6, 3) for m in ("capt", "gpg")]
    assert rows[0]["goals_sha"] == points_digest(OWN)
    md = (out / "benchmark.md").read_text()
    assert "| my_goals on single_integrator_5 | CAPT |" in md and "your layout my_goals" in md
    # The CAPT records are the API's test episodes on exactly these goals.
    cells = [json.loads(line) for line in (out / "cells.jsonl").read_text().splitlines()]
    capt = [r for c in cells if c["cell"]["method"] == "capt" for r in c["record"]["records"]]
    config, starts = benchmark.own_config(OWN_TASK, OwnLayout.read(tmp_path / "my_goals.csv"))
    whole = rollout(make_controller("capt"), config, 3, TEST_SEED, 3, method="capt",
                    task=OWN_TASK, goals=OWN, starts=starts)
    assert _plain(capt) == _plain(whole)
    # ... on the layout as the shipped policy senses it (its GPG row ran on it).
    meta = json.loads((policies_dir() / "single_integrator_5" / "metadata.json").read_text())
    assert {k: getattr(config, k) for k in SENSING_FIELDS} == sensing_of(meta)
    assert config == custom_layout(load_task(OWN_TASK, **sensing_of(meta)), OWN)[0]


@pytest.mark.parametrize("extra, message", [
    (["--goals", "my_goals.csv"], "--goals needs --task"),
    (["--goals", "my_goals.csv", "--task", "disks/block_to_word"], "not a benchmarking task"),
    (["--goals", "my_goals.csv", "--task", OWN_TASK, "--tasks", OWN_TASK], "exclusive"),
    (["--task", OWN_TASK], "--task goes with --goals"),
    (["--starts", "my_goals.csv"], "--starts needs --goals"),
    (["--goals", "g3.csv", "--task", OWN_TASK], "3-D points"),
    (["--goals", "my_goals.csv", "--starts", "five.csv", "--task", OWN_TASK], "--starts"),
    (["--goals", "missing.csv", "--task", OWN_TASK], "cannot read it"),
    (["--goals", "wide.csv", "--task", OWN_TASK], "N x 2 or N x 3"),
])
def test_a_bad_layout_is_one_line(extra, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    np.savetxt("my_goals.csv", OWN, delimiter=",")
    np.savetxt("g3.csv", np.c_[OWN, np.ones(6)], delimiter=",")
    np.savetxt("five.csv", OWN[:5] - [0.0, 5.0], delimiter=",")
    np.savetxt("wide.csv", np.ones((6, 4)), delimiter=",")
    assert cli.main(["benchmark", *extra, "--episodes", "1", "--out", "b",
                     "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert not (tmp_path / "b").exists()
