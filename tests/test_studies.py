"""The paper-comparison studies: outputs, failure on missing policies, K/M aggregation.

GPG code paths run here on tiny *untrained* checkpoints written to tmp_path: the tests check
the plumbing (files, tables, counts), never the numbers.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from gpg_mujoco.evaluation import load_task
from gpg_mujoco.gpg.policy import PolicyConfig, build_policy, save_policy
from gpg_mujoco.sim.observation import ObservationLayout
from gpg_mujoco.studies import paper as studies

torch.set_num_threads(1)


def make_checkpoint(path: Path, task: str = "disks/single_integrator_10", taps: int = 2,
                    sense_robots: int | None = None, seed: int = 0) -> Path:
    overrides = {} if sense_robots is None else {"sense_robots": sense_robots}
    cfg = load_task(task, **overrides)
    layout = ObservationLayout.from_config(cfg)
    pcfg = PolicyConfig(hidden=(8,), taps=taps)
    torch.manual_seed(seed)
    policy = build_policy(pcfg, layout.size, 2)
    return save_policy(path, policy, pcfg, metadata={
        "observation_layout": layout.to_dict(), "task": task, "task_overrides": overrides,
        "spec": {"seed": seed}})


def test_missing_policy_fails_with_the_file_name(tmp_path: Path) -> None:
    missing = tmp_path / "policies" / "single_integrator_10" / "policy.pt"
    for fn, kw in ((studies.table1_study, {"runs": 1}),
                   (studies.formations_study, {"ns": (10,), "runs": 1}),
                   (studies.planning_study, {"ns": (10,)})):
        with pytest.raises(studies.MissingPolicyError, match=str(missing)):
            fn(tmp_path / "out", policy=missing, progress=False, **kw)
    assert not (tmp_path / "out" / "table1.md").exists()
    assert studies.policy_path().as_posix().endswith(
        "assets/policies/transfer_free_goals_crowd_push/policy.pt")
    assert studies.policy_path(studies.TABLE1_POLICY).is_file()  # shipped
    # The CLI reports it and exits non-zero instead of substituting a method.
    rc = studies.main(["--out", str(tmp_path / "cli"), "--quick", "--study", "table1",
                       "--policy", str(missing), "--no-progress"])
    assert rc == 2


def test_table1_capt_only(tmp_path: Path) -> None:
    data = studies.table1_study(tmp_path, runs=2, n_robots=10, spacings=(0.6, 1.0),
                                methods=("capt",), episode_steps=240, progress=False)
    for key in ("R1", "R2"):
        cell = data["rows"][key]["capt"]
        assert cell["never_covered"] == 0
        assert math.isfinite(cell["time_to_goals"]["mean"])
        assert cell["collisions"]["mean"] == 0
    # A bigger circle is further away: CAPT needs longer.
    assert (data["rows"]["R2"]["capt"]["time_to_goals"]["mean"]
            > data["rows"]["R1"]["capt"]["time_to_goals"]["mean"])
    md = (tmp_path / "table1.md").read_text()
    assert "| R1 |" in md and "CAPT T (s)" in md
    assert (tmp_path / "table1.png").stat().st_size > 0
    json.loads((tmp_path / "table1.json").read_text())


def test_table1_runs_do_not_depend_on_the_chunking(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """Run k is episode k of the seed whether the cells hold 2 runs or all of them, and the
    runs differ by the circle's phase."""
    kw = {"runs": 3, "n_robots": 10, "spacings": (0.6,), "methods": ("capt",),
          "episode_steps": 120, "progress": False}
    whole = studies.table1_study(tmp_path / "a", **kw)["rows"]["R1"]["capt"]["records"]
    monkeypatch.setattr(studies, "TABLE1_CHUNK", 2)
    cut = studies.table1_study(tmp_path / "b", **kw)["rows"]["R1"]["capt"]["records"]
    assert len((tmp_path / "b" / "table1_cells.jsonl").read_text().splitlines()) == 2
    drop = {"decision_time", "decision_time_per_episode", "chunk"}
    assert ([{k: v for k, v in r.items() if k not in drop} for r in whole]
            == [{k: v for k, v in r.items() if k not in drop} for r in cut])
    assert len({r["path_length"] for r in whole}) == 3


def test_table1_with_gpg_and_vo(tmp_path: Path) -> None:
    ckpt = make_checkpoint(tmp_path / "pol" / "policy.pt")
    data = studies.table1_study(tmp_path / "out", runs=1, n_robots=10, spacings=(0.6,),
                                policy=ckpt, episode_steps=40, progress=False)
    row = data["rows"]["R1"]
    assert set(row) >= {"capt", "gpg", "gpg_vo"}
    assert row["gpg_vo"]["records"][0]["interventions"] >= 0
    assert row["gpg_vo"]["interventions"]["n"] == 1
    assert "GPG+VO T (s)" in (tmp_path / "out" / "table1.md").read_text()


def test_load_gpg_copies_the_training_sensing(tmp_path: Path) -> None:
    ckpt = make_checkpoint(tmp_path / "p.pt", task="disks/single_integrator_3")
    cfg = load_task("disks/line_to_circle", n_robots=12)
    _, c, _ = studies.load_gpg(ckpt, cfg)
    assert (c.sense_robots, c.degree, c.n_robots) == (1, 1, 12)
    with pytest.raises(ValueError, match="dynamics"):
        studies.load_gpg(ckpt, load_task("disks/point_mass_3"))


def test_formations_capt(tmp_path: Path) -> None:
    data = studies.formations_study(tmp_path, ns=(10,), gaps=(1.0, 4.0), runs=2,
                                    methods=("capt",), progress=False)
    t = [r["time_to_goals"]["mean"] for r in data["rows"]]
    assert all(math.isfinite(x) for x in t) and t[1] > t[0]
    assert all(r["collisions"]["mean"] == 0 for r in data["rows"])
    assert (tmp_path / "formations.png").exists()


def test_planning_times(tmp_path: Path) -> None:
    ckpt = make_checkpoint(tmp_path / "pol" / "policy.pt")
    data = studies.planning_study(tmp_path / "out", ns=(10, 200), policy=ckpt, repeats=1,
                                  progress=False)
    for row in data["rows"]:
        # Positive, finite timings only: which is faster is a benchmark's claim, not a test's.
        for key in ("capt_scipy", "gpg_decision", "gpg_forward"):
            assert math.isfinite(row[key]) and row[key] > 0, key
    assert "| 200 |" in (tmp_path / "out" / "planning_time.md").read_text()
    assert (tmp_path / "out" / "planning_time.png").exists()


def test_km_study_groups_training_runs(tmp_path: Path) -> None:
    root = tmp_path / "km"
    for i, (k, m, seed) in enumerate([(1, 1, 0), (2, 1, 1), (2, 2, 2)]):
        make_checkpoint(root / f"run{i}" / "policy.pt", task="disks/single_integrator_3",
                        taps=k, sense_robots=m, seed=seed)
    data = studies.km_study(tmp_path / "out", root, episodes=4, progress=False)
    assert data["training_runs"] == 3
    assert [(r["K"], r["training_runs"]) for r in data["by_K"]] == [(1, 1), (2, 2)]
    assert [(r["M"], r["training_runs"]) for r in data["by_M"]] == [(1, 2), (2, 1)]
    for r in data["by_K"] + data["by_M"]:
        assert 0.0 <= r["ci95"][0] <= r["success"] <= r["ci95"][1] <= 1.0
    md = (tmp_path / "out" / "km.md").read_text()
    assert "3 training run(s)" in md
    # A glob works too, and an empty one fails clearly.
    assert studies.find_checkpoints(str(root / "run*" / "policy.pt"))[0].name == "policy.pt"
    with pytest.raises(studies.MissingPolicyError, match="no policy checkpoints"):
        studies.find_checkpoints(str(tmp_path / "nothing" / "*.pt"))


def test_json_default_handles_numpy() -> None:
    assert studies._json_default(np.int64(3)) == 3
    assert studies._json_default(np.array([1.0])) == [1.0]
