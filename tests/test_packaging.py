"""Tasks and shipped policies are package data (issue #27): found through importlib.resources
from any working directory, with `tasks/` and `assets/policies/` the one copy in git.

Fast lookups only; .ci/wheel_check.sh builds the wheel and runs it outside the checkout.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from gpg_mujoco import cli, demo, resources
from gpg_mujoco.gpg.policy import load_policy
from gpg_mujoco.studies import transfer
from gpg_mujoco.tasks import domain_tasks, tasks_dir

ROOT = Path(__file__).resolve().parent.parent


def test_tasks_are_package_data(monkeypatch, tmp_path):
    monkeypatch.delenv("GPG_MUJOCO_TASKS", raising=False)
    monkeypatch.chdir(tmp_path)
    assert tasks_dir() == resources.packaged_tasks_dir()
    assert {p.name for p in tasks_dir().glob("*.toml")} >= {"disks.toml", "quadrotors.toml"}
    assert "single_integrator_5" in domain_tasks("disks")


def test_tasks_override(monkeypatch, tmp_path):
    shutil.copy(ROOT / "tasks" / "disks.toml", tmp_path / "disks.toml")
    monkeypatch.setenv("GPG_MUJOCO_TASKS", str(tmp_path))
    assert tasks_dir() == tmp_path
    assert "single_integrator_5" in domain_tasks("disks")
    with pytest.raises(ValueError, match="no task file for domain 'quadrotors'"):
        domain_tasks("quadrotors")


def test_one_source_of_truth():
    """The package's data folders are links onto the top-level folders, never copies."""
    for link, target, found in (("_tasks", "tasks", resources.packaged_tasks_dir()),
                                ("_policies", "assets/policies", resources.policies_dir())):
        assert (ROOT / "gpg_mujoco" / link).is_symlink()
        assert found == (ROOT / target).resolve()


def test_every_package_is_a_regular_package():
    """pyproject finds packages without namespaces: a folder of modules needs an __init__.py
    or the wheel silently leaves it out."""
    for folder in (ROOT / "gpg_mujoco").rglob("*.py"):
        assert (folder.parent / "__init__.py").is_file(), folder.parent


def test_shipped_policies():
    names = resources.shipped_policies()
    assert {"single_integrator_5", demo.QUAD_POLICY, *demo.PREFERRED_POLICIES} <= set(names)
    for name in names:
        assert (resources.policies_dir() / name / "metadata.json").is_file(), name
    assert demo.POLICIES_DIR == resources.policies_dir()
    assert demo.find_policy().parent == resources.policies_dir()
    assert transfer.DEFAULT_POLICY.startswith(str(resources.policies_dir()))


def test_load_policy_by_name(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    _, ckpt = load_policy("single_integrator_5")
    assert ckpt["metadata"]["task"] == "disks/single_integrator_5"
    with pytest.raises(FileNotFoundError, match=r"no shipped policy of that name; shipped "
                                                r"policies: .*single_integrator_5"):
        load_policy("single_integrator_7")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_policy("missing/single_integrator_5")
    (tmp_path / "single_integrator_5").write_bytes(b"not a checkpoint")  # a real path wins
    with pytest.raises(ValueError, match="corrupt"):
        load_policy("single_integrator_5")


def test_evaluate_unknown_policy_name(monkeypatch, tmp_path, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["evaluate", "--policy", "single_integrator_7", "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "shipped policies: " in err


def test_render_and_studies_find_shipped_policies_from_anywhere(monkeypatch, tmp_path):
    from gpg_mujoco import render
    from gpg_mujoco.studies import paper as studies

    monkeypatch.chdir(tmp_path)
    assert render.resolve_policy_path("single_integrator_5") == (
        resources.policies_dir() / "single_integrator_5" / "policy.pt")
    with pytest.raises(FileNotFoundError, match="shipped policies: "):
        render.resolve_policy_path("single_integrator_7")
    with pytest.raises(FileNotFoundError, match="no policy checkpoint at"):
        render.resolve_policy_path("missing/policy.pt")
    assert studies.policy_path().is_file() and studies.POLICY_DIR == resources.policies_dir()


def test_transfer_takes_a_shipped_policys_name(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    assert transfer._resolve("transfer_free_goals") == str(
        resources.policies_dir() / "transfer_free_goals" / "policy.pt")
    with pytest.raises(FileNotFoundError, match="shipped policies: "):
        transfer._resolve("transfer_free_goals_7")


def _module_imports() -> dict[str, set[str]]:
    """Module-level imports between gpg_mujoco modules (imports inside functions are lazy on
    purpose and left out)."""
    import ast

    pkg = Path(__file__).resolve().parents[1] / "gpg_mujoco"
    names = {".".join(("gpg_mujoco", *p.relative_to(pkg).with_suffix("").parts))
             .removesuffix(".__init__"): p for p in pkg.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in names.items():
        deps: set[str] = set()
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.If):  # `if TYPE_CHECKING:` imports are not run
                continue
            targets = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                       [node.module] + [f"{node.module}.{a.name}" for a in node.names]
                       if isinstance(node, ast.ImportFrom) and node.module else [])
            deps |= {t for t in targets if t in names and t != name}
        graph[name] = deps
    return graph


def test_sim_imports_nothing_above_it_and_there_is_no_import_cycle():
    graph = _module_imports()
    for name, deps in graph.items():
        if name.startswith("gpg_mujoco.sim"):
            assert all(d.startswith("gpg_mujoco.sim") for d in deps), (name, deps)
    state: dict[str, int] = {}  # 1: on the current path, 2: finished

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for dep in sorted(graph[node]):
            assert state.get(dep) != 1, " -> ".join([*path, node, dep])
            if dep not in state:
                visit(dep, [*path, node])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
