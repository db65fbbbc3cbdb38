"""train/onset_timeline.py replays the transfer study's episode: its onsets add up to the
study's collision count for the same cell, and every robot-onset is split on/off a goal."""

import importlib.util
import json
from pathlib import Path

import torch

from gpg_mujoco.transfer import transfer_cell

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
