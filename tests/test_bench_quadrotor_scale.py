"""benchmarks/bench_quadrotor.py --transfer at scale (issue #29): the horizon scaled to the
layout, words as dense as the W, option validation in one line, resumable episode records.
No 300-vehicle episode here: layouts are drawn without flying, the one episode is 3 robots."""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from gpg_mujoco.suite.quadrotors import task_config

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_quadrotor",
                                               ROOT / "benchmarks" / "bench_quadrotor.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def config(task: str, n: int):
    base, overrides = bench.task_overrides(task, n)
    return task_config(base, n_robots=n, **overrides)


def test_horizon_is_the_disks_rule_and_covers_the_farthest_pair() -> None:
    goals = np.array([[0.0, 0.0, 5.0], [3.0, 0.0, 5.0]])
    starts = np.array([[0.0, 4.0, 1.0], [1.0, 4.0, 1.0]])
    cfg = config("cube", 10)
    span = math.dist([0.0, 0.0, 1.0], [3.0, 4.0, 5.0])
    want = math.ceil((4 * span / cfg.world.max_speed + 10.0) / cfg.world.control_timestep)
    assert bench.horizon_steps(goals, starts, cfg) == want
    assert bench.horizon_steps(goals, starts, cfg, crossings=2.0) < want
    for task in ("cube", "word_w", "word:GPG"):
        cfg = config(task, 100)
        goals, starts = bench._layout(cfg, 3)
        far = np.linalg.norm(goals[:, None] - starts[None], axis=2).max()
        steps = bench.horizon_steps(goals, starts, cfg)
        assert steps * cfg.world.control_timestep >= 4 * far / cfg.world.max_speed + 10.0


def test_layout_is_the_episode_layout() -> None:
    from gpg_mujoco.quadrotor import QuadrotorWorld

    cfg = config("cube", 4)
    goals, starts = bench._layout(cfg, 5)
    world = QuadrotorWorld(cfg, seed=5)
    world.reset()
    assert np.allclose(world.goals[0], goals)
    assert np.allclose(world.pads[0], starts[:, :2])


@pytest.mark.parametrize("n", [50, 300])
def test_word_is_no_denser_than_the_w(n: int) -> None:
    w = pdist(bench._layout(config("word_w", n), 0)[0]).min()
    word = pdist(bench._layout(config("word:GPG", n), 0)[0]).min()
    assert word >= w * (1 - 1e-9) and w >= 0.25


def test_word_is_drawn_at_the_w_scale() -> None:
    assert bench.task_overrides("word:GPG", 300) == (
        "word_w", {"goals": {"name": "text", "text": "GPG", "scale": bench.w_scale(300)}})
    cfg = config("word:GPG", 300)
    rec = {"task": "word:GPG", "goal_spec": bench.goal_spec(cfg)}
    assert bench.task_label(rec) == "word:GPG (scale 45 m)"


@pytest.mark.parametrize("argv, name", [
    (["--seeds", "0"], "--seeds"), (["--swarm", "1"], "--swarm"), (["--steps", "x"], "--steps"),
    (["--crossings", "0"], "--crossings"), (["--crossings", "nan"], "--crossings"),
    (["--first-seed", "-1"], "--first-seed"), (["--words", "W@"], "--words"),
    (["--tasks", "nope"], "--tasks")])
def test_bad_values_fail_in_one_line(argv, name, capsys) -> None:
    with pytest.raises(SystemExit) as e:
        bench.parse_args(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and name in err


def test_words_join_the_tasks() -> None:
    args = bench.parse_args(["--tasks", "cube", "--words", "gpg", "Hi"])
    assert args.tasks == ["cube", "word:GPG", "word:HI"]
    assert args.steps is None and args.crossings == bench.HORIZON_CROSSINGS


def test_records_resume(tmp_path: Path, capsys) -> None:
    path = tmp_path / "episodes.json"
    first = bench.transfer(None, 3, 1, steps=5, tasks=("cube",), records_path=path)
    records = json.loads(path.read_text())["records"]
    assert len(records) == 1 and records[0]["episode_steps"] == 5
    assert records[0]["control_steps"] <= 5 and "cpu_s" in records[0]
    again = bench.transfer(None, 3, 1, steps=5, tasks=("cube",), records_path=path)
    assert "skipped" in capsys.readouterr().out
    assert again["cube"]["runs"] == first["cube"]["runs"]
    assert len(json.loads(path.read_text())["records"]) == 1


def test_wilson_and_report() -> None:
    lo, hi = bench.wilson(20, 20)
    assert hi == 1.0 and lo == pytest.approx(0.8389, abs=1e-4)
    lo, hi = bench.wilson(0, 5)
    assert lo == 0.0 and hi == pytest.approx(0.4345, abs=1e-4)
    rec = {"task": "cube", "n_robots": 300, "safety": "orca", "horizon_rule": "crossings=4",
           "coverage": 1.0, "crashed_robots": 0, "time_to_full_coverage_s": 80.0,
           "episode_steps": 1144, "control_steps": 820, "wall_s": 100.0, "cpu_s": 90.0}
    table = bench.report([dict(rec, seed=0), dict(rec, seed=1, coverage=0.99,
                                                   crashed_robots=2,
                                                   time_to_full_coverage_s=None)])
    row = table.splitlines()[2]
    assert "2/20 (seeds 0-1)" in row and "1/2" in row and "| 2 |" in row
    assert "80.0 (80.0-80.0) (1 reached)" in row
