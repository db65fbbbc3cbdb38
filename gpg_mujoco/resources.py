"""The shipped task files and policies: package data, found through `importlib.resources`.

`tasks/` and `assets/policies/` at the repository top level are the one copy in git.
`gpg_mujoco/_tasks` and `gpg_mujoco/_policies` are symlinks onto them, so one lookup serves a
checkout, an editable install and a wheel (which holds real copies of the shipped files).
Symlinks rather than `package-dir` sub-packages: setuptools' editable finder cannot import a
mapped folder that has no `__init__.py` (pypa/setuptools#4943), and these folders hold data only.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def _package_data(name: str) -> Path:
    root = files("gpg_mujoco")
    if not isinstance(root, Path):  # a zipped install: MuJoCo and torch need real files
        raise RuntimeError(f"gpg_mujoco is installed as {root!r}, not as files on disk; "
                           f"install the wheel with pip")
    return (root / name).resolve()


def packaged_tasks_dir() -> Path:
    """The task files shipped with the package (`tasks/` in a checkout)."""
    return _package_data("_tasks")


def policies_dir() -> Path:
    """The folder of shipped policies, one sub-folder each (`assets/policies/` in a checkout)."""
    return _package_data("_policies")


def shipped_policies() -> list[str]:
    """Names of the shipped policies: the sub-folders of `policies_dir()` holding a policy.pt."""
    return sorted(p.parent.name for p in policies_dir().glob("*/policy.pt"))


def shipped_policy(name: str) -> Path:
    """The policy.pt of the shipped policy `name` (like "single_integrator_5").

    An unknown name fails with FileNotFoundError listing the shipped names, so a typo on the
    command line is one line, not a search through the install."""
    path = policies_dir() / name / "policy.pt"
    if Path(name).name != name or name in ("", ".", "..") or not path.is_file():
        raise FileNotFoundError(f"no checkpoint file {name!r} and no shipped policy of that "
                                f"name; shipped policies: {', '.join(shipped_policies())}")
    return path
