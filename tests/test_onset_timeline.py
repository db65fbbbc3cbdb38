"""train/onset_timeline.py replays the transfer study's episode: its onsets add up to the
study's collision count for the same cell, and every robot-onset is split on/off a goal."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from gpg_mujoco.studies.transfer import transfer_cell

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("onset_timeline",
                                               ROOT / "train" / "onset_timeline.py")
onset_timeline = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(onset_timeline)
POLICY = "assets/policies/transfer_free_goals_crowd_push"


def test_timeline_matches_the_transfer_cell(tmp_path):
    assert onset_timeline.main(["--policy", str(ROOT / POLICY), "--formation", "clusters",
                                "--n", "30", "--seed", "0", "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "timeline.json").read_text())["rows"]
    cell = transfer_cell({"formation": "clusters", "n_robots": 30, "method": "gpg", "seed": 0,
                          "policy": str(ROOT / POLICY / "policy.pt"), "crossings": 4.0})
    assert len(rows) == cell["steps"]
    assert sum(r["onsets"] for r in rows) == cell["robot_collisions"] > 0
    assert all(r["on_goal"] + r["off_goal"] == 2 * r["onsets"] for r in rows)
    assert (tmp_path / "peak.png").stat().st_size > 0


def test_vo_timeline_matches_the_transfer_cell(tmp_path):
    """Behind the VO layer with no radius margin (so that robots do touch), the timeline's
    onsets are the transfer cell's with the same layer options, and every robot-onset it puts
    under the layer, or down to an infeasible ORCA program, is one it counted."""
    policy = ROOT / "assets/policies/transfer_free_goals"
    assert onset_timeline.main(["--policy", str(policy), "--method", "gpg_vo", "--vo",
                                "radius_margin=0.0", "--formation", "clusters", "--n", "30",
                                "--seed", "0", "--out", str(tmp_path)]) == 0
    saved = json.loads((tmp_path / "timeline.json").read_text())
    rows = saved["rows"]
    assert saved["method"] == "gpg_vo" and saved["vo"] == {"radius_margin": 0.0}
    cell = transfer_cell({"formation": "clusters", "n_robots": 30, "method": "gpg_vo",
                          "seed": 0, "policy": str(policy / "policy.pt"), "crossings": 4.0,
                          "vo": {"radius_margin": 0.0}})
    assert len(rows) == cell["steps"]
    assert sum(r["onsets"] for r in rows) == cell["robot_collisions"] > 0
    assert all(r["infeasible"] <= r["under_layer"] <= 2 * r["onsets"] for r in rows)
    assert sum(r["under_layer"] for r in rows) > 0


def test_timeline_refuses_vo_options_without_the_layer(tmp_path, capsys):
    with pytest.raises(SystemExit):
        onset_timeline.main(["--policy", str(ROOT / POLICY), "--vo", "horizon=0.5",
                             "--formation", "clusters", "--n", "30", "--out", str(tmp_path)])
    assert "gpg_vo" in capsys.readouterr().err


def test_claims_snapshots_draw_the_claims_the_policy_senses(tmp_path):
    """train/claims_snapshots.py: at each time the movers and free goals it counts are the
    episode's (every goal free or covered, every robot a mover or seated on a goal)."""
    spec = importlib.util.spec_from_file_location("claims_snapshots",
                                                  ROOT / "train" / "claims_snapshots.py")
    snaps = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(snaps)
    policy = ROOT / "assets/policies/transfer_free_goals_claims"
    assert snaps.main(["--policy", str(policy), "--formation", "word", "--n", "30",
                       "--seed", "0", "--times", "1", "2", "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "snapshots.json").read_text())["rows"]
    assert [r["time"] for r in rows] == pytest.approx([1.0, 2.0])
    for r in rows:
        covered = round(r["coverage"] * 30)
        assert r["free_goals"] == 30 - covered and r["movers"] >= 30 - covered
        assert 0 < r["mean_trip"] <= r["longest_trip"]
        assert 1 <= r["relay_hops"] < 30          # 30 robots, connected on 32 nearest
    assert rows[1]["mean_trip"] < rows[0]["mean_trip"]      # the movers close in
    assert (tmp_path / "snapshots.png").stat().st_size > 10_000
    line = np.array([[1.1 ** i, 0.0] for i in range(10)])   # gaps widening outwards
    assert snaps.relay_hops(line, 1) == 9                   # a chain: one hop per robot
    assert snaps.relay_hops(line, 9) == 1
    assert snaps.relay_hops(np.array([[0.0, 0], [1, 0], [50, 0], [51, 0]]), 1) == -1
    with pytest.raises(SystemExit):
        snaps.main(["--policy", str(policy), "--times", "0", "--out", str(tmp_path)])
