"""Evaluation sweeps: Ray and in-process give the same records, resume, worker death, errors.

The Ray tests share one local ``ray.init(num_cpus=2)`` (module fixture) and skip without Ray.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

from gpg_mujoco import sweep
from gpg_mujoco.studies import paper as studies
from gpg_mujoco.studies import transfer
from gpg_mujoco.sweep import WALL_TIME_FIELDS, cell_key, load_results, run_sweep

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parent.parent
TRANSFER_POLICY = (ROOT / "experiments" / "transfer_single_integrator" / "policies"
                   / "transfer_single_integrator" / "policy.pt")


def _strip_wall_time(x: Any) -> Any:
    """Drop the wall-clock fields: the only part of a record that depends on the process."""
    if isinstance(x, dict):
        return {k: _strip_wall_time(v) for k, v in x.items()
                if k not in WALL_TIME_FIELDS and k != "code_version"}
    if isinstance(x, list):
        return [_strip_wall_time(v) for v in x]
    return x


def _double(cell: dict[str, Any]) -> dict[str, Any]:
    return {"i": cell["i"], "twice": 2 * cell["i"]}


def _die_once(cell: dict[str, Any]) -> dict[str, Any]:
    """Kills its own worker process the first time the marked cell runs."""
    marker = Path(cell["marker"])
    if cell["die"] and not marker.exists():
        marker.write_text(str(os.getpid()))
        os._exit(1)
    return {"i": cell["i"], "pid": os.getpid()}


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    # The test module is not importable on Ray workers: ship its functions by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield ray
    ray.shutdown()


def test_ray_and_inprocess_give_identical_records(tmp_path: Path, ray_local) -> None:
    # A real grid: 2 methods x 2 seeds of 10-robot transfer episodes on a shipped policy.
    cells = [{"study": "transfer", "formation": "random", "n_robots": 10, "method": m,
              "seed": s, "policy": str(TRANSFER_POLICY)}
             for m in ("greedy", "gpg") for s in (0, 1)]
    local = run_sweep(cells, transfer.transfer_cell, tmp_path / "a.jsonl", progress=False)
    remote = run_sweep(cells, transfer.transfer_cell, tmp_path / "b.jsonl", backend="ray",
                       progress=False)
    assert len(local) == 4
    assert _strip_wall_time(local) == _strip_wall_time(remote)
    assert [r["seed"] for r in remote] == [0, 1, 0, 1]
    assert [r["method"] for r in remote] == ["greedy", "greedy", "gpg", "gpg"]
    # Written records read back equal to the returned ones, whatever order tasks finished in.
    assert [load_results(tmp_path / "b.jsonl")[cell_key(c)] for c in cells] == remote


def test_table1_study_on_ray_matches_inprocess(tmp_path: Path, ray_local) -> None:
    kw = {"runs": 2, "n_robots": 10, "spacings": (0.6,), "methods": ("capt", "gpg_vo"),
          "episode_steps": 40, "progress": False}
    a = studies.table1_study(tmp_path / "a", **kw)
    b = studies.table1_study(tmp_path / "b", backend="ray", **kw)
    assert _strip_wall_time(a["rows"]) == _strip_wall_time(b["rows"])
    assert (tmp_path / "b" / "table1.md").exists()
    assert len((tmp_path / "b" / "table1_cells.jsonl").read_text().splitlines()) == 2


def test_resume_skips_finished_cells_and_a_torn_line(tmp_path: Path) -> None:
    cells = [{"i": i} for i in range(5)]
    path = tmp_path / "cells.jsonl"
    run_sweep(cells[:2], _double, path, progress=False)
    with path.open("a") as f:  # a kill while cell 2's line was being written
        f.write(json.dumps({"key": cell_key(cells[2]), "cell": cells[2]})[:17])
    calls: list[int] = []

    def counted(cell: dict[str, Any]) -> dict[str, Any]:
        calls.append(cell["i"])
        return _double(cell)

    out = run_sweep(cells, counted, path, progress=False)
    assert calls == [2, 3, 4]
    assert out == [_double(c) for c in cells]
    lines = path.read_text().splitlines()
    assert len(lines) == 5 and all(json.loads(x)["record"] for x in lines)
    calls.clear()
    assert run_sweep(cells[::-1], counted, path, progress=False) == out[::-1]
    assert calls == []


def test_killed_worker_task_is_retried(tmp_path: Path, ray_local) -> None:
    marker = tmp_path / "died"
    cells = [{"i": i, "die": i == 1, "marker": str(marker)} for i in range(3)]
    out = run_sweep(cells, _die_once, tmp_path / "r.jsonl", backend="ray", progress=False)
    assert marker.exists(), "the first attempt should have killed its worker"
    assert [r["i"] for r in out] == [0, 1, 2]
    assert out[1]["pid"] != int(marker.read_text())  # rerun by a fresh worker
    assert len(load_results(tmp_path / "r.jsonl")) == 3


def test_bad_input_fails_clearly(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "x.jsonl"
    with pytest.raises(ValueError, match="unknown sweep backend 'dask'"):
        run_sweep([{"i": 0}], _double, path, backend="dask")
    with pytest.raises(ValueError, match="duplicate sweep cells"):
        run_sweep([{"i": 0}, {"i": 0}], _double, path)
    with pytest.raises(TypeError, match="not plain JSON"):
        run_sweep([{"i": object()}], _double, path)
    with pytest.raises(TypeError, match="dict of plain parameters"):
        run_sweep([(0, 1)], _double, path)
    monkeypatch.setitem(sys.modules, "ray", None)  # as if the extra were not installed
    with pytest.raises(ImportError, match=r"pip install \.\[ray\]"):
        run_sweep([{"i": 0}], _double, path, backend="ray", progress=False)
    monkeypatch.undo()
    path.write_text('{"key": "a", "record": {}}\nnot json\n{"key": "b", "record": {}}\n')
    with pytest.raises(ValueError, match="x.jsonl:2: corrupt"):
        load_results(path)
    # A complete last record whose newline was never written is kept, and the line closed.
    path.write_text('{"key": "a", "record": {"v": 1}}')
    assert load_results(path) == {"a": {"v": 1}}
    assert path.read_text().endswith("}\n")


def test_nothing_imports_ray_but_the_ray_path() -> None:
    code = ("import sys, gpg_mujoco.studies.paper, gpg_mujoco.studies.transfer, gpg_mujoco.sweep, "
            "gpg_mujoco.cli; sys.exit('ray' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0
    assert sweep.BACKENDS == ("inprocess", "ray")
