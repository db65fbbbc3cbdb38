"""The `gpg-mujoco` command line: one verb per job, each owned by the module that does it.

A verb module exposes `add_arguments(parser)` and `run(args) -> int`; this file only wires
them up, so `gpg-mujoco --help` lists exactly what is installed.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

if TYPE_CHECKING:
    import numpy as np

    from gpg_mujoco.sim.config import WorldConfig

# verb -> (module, one-line help). Modules are imported lazily so `list` stays instant.
VERBS: dict[str, tuple[str, str]] = {
    "list": ("gpg_mujoco.cli", "list the registered tasks"),
    "train": ("gpg_mujoco.gpg.training", "train a policy from a curriculum spec (train/*.toml)"),
    "evaluate": ("gpg_mujoco.evaluation", "evaluate a policy or baseline on a task"),
    "render": ("gpg_mujoco.render", "render a rollout to mp4/gif"),
    "demo": ("gpg_mujoco.demo", "render the shipped policies to videos/"),
    "study": ("gpg_mujoco.studies.paper", "regenerate the paper's comparison tables and plots"),
    "transfer": ("gpg_mujoco.studies.transfer", "zero-shot transfer study to large swarms"),
    "benchmark": ("gpg_mujoco.studies.benchmark", "the fixed protocol: every method on every "
                  "benchmarking task, test split"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--tag", default=None, help="only tasks with this tag")


def run(args: argparse.Namespace) -> int:
    from gpg_mujoco import suite
    from gpg_mujoco.tasks import domain_tasks

    for domain in suite.TASKS_BY_DOMAIN:
        tables = domain_tasks(domain)
        for task in suite.TASKS_BY_DOMAIN[domain]:
            tags = tables[task].get("tags", [])
            if args.tag and args.tag not in tags:
                continue
            n = tables[task].get("n_robots", "?")
            dyn = tables[task].get("preset", tables[task].get("dynamics", ""))
            print(f"{domain:10s} {task:24s} N={n!s:6s} {dyn:18s} [{', '.join(tags)}]")
    return 0


class _Parser(argparse.ArgumentParser):
    """An argparse parser whose usage errors are one line, like the run-time ones."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def int_at_least(lo: int) -> Callable[[str], int]:
    """An argparse type: an integer >= lo, refused at parse time (never clamped)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {text!r}") \
                from None
        if value < lo:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {value}")
        return value

    parse.__name__ = f"integer >= {lo}"
    return parse


def number_above(lo: float) -> Callable[[str], float]:
    """An argparse type: a finite number > lo."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number > {lo:g}, got {text!r}") \
                from None
        if not (math.isfinite(value) and value > lo):
            raise argparse.ArgumentTypeError(f"must be a finite number > {lo:g}, got {text}")
        return value

    parse.__name__ = f"number > {lo:g}"
    return parse


# Your own goals: --goals FILE [--starts FILE], shared by evaluate's siblings (render,
# transfer, benchmark) so every verb reads, checks and names them alike.


def add_layout_arguments(parser: argparse.ArgumentParser, goals_help: str) -> None:
    """The --goals FILE [--starts FILE] options (.npy or .csv, N x 2 or N x 3)."""
    parser.add_argument("--goals", default=None, metavar="FILE", help=goals_help)
    parser.add_argument("--starts", default=None, metavar="FILE",
                        help="fixed starts for --goals (same format and N); default: a block "
                             "below the goals, drawn per episode, as in the transfer study")


def points_digest(points: np.ndarray) -> str:
    """First 16 hex digits of the sha256 of the points (float64, with their shape): a sweep
    cell on an edited file is a new cell, never a stale hit."""
    import numpy as np

    arr = np.ascontiguousarray(points, dtype=np.float64)
    return hashlib.sha256(repr(arr.shape).encode() + arr.tobytes()).hexdigest()[:16]


@dataclass(frozen=True)
class OwnLayout:
    """A user's goals (and starts) as read from --goals / --starts."""

    goals_path: str
    goals: np.ndarray
    starts_path: str | None = None
    starts: np.ndarray | None = None

    @classmethod
    def read(cls, goals: str | os.PathLike[str] | None,
             starts: str | os.PathLike[str] | None = None) -> OwnLayout | None:
        """The files' points; None without --goals (--starts alone is refused)."""
        if goals is None:
            if starts is not None:
                raise ValueError("--starts needs --goals")
            return None
        from gpg_mujoco.evaluation import load_points

        return cls(str(goals), load_points(goals, "--goals"),
                   None if starts is None else str(starts),
                   None if starts is None else load_points(starts, "--starts"))

    @property
    def name(self) -> str:
        """The goals file's stem (my_goals.csv -> my_goals): the layout's name in tables."""
        return Path(self.goals_path).stem

    @property
    def n(self) -> int:
        return len(self.goals)

    def cell_fields(self) -> dict[str, str]:
        """Sweep-cell fields naming the files and the digests of their points."""
        out = {"goals": self.goals_path, "goals_sha": points_digest(self.goals)}
        if self.starts is not None:
            out |= {"starts": str(self.starts_path), "starts_sha": points_digest(self.starts)}
        return out

    @classmethod
    def from_cell(cls, cell: dict[str, Any]) -> OwnLayout:
        """Re-read a cell's files, refusing any whose points changed since the cell was made
        (its records would be filed under the old layout)."""
        own = cls.read(cell["goals"], cell.get("starts"))
        assert own is not None
        for key, now in own.cell_fields().items():
            if cell.get(key) != now:
                option = "--starts" if key.startswith("starts") else "--goals"
                raise ValueError(f"{option} {cell.get(key.removesuffix('_sha'))}: its points "
                                 f"changed during the run (sha {cell.get(key)}, now {now}); "
                                 f"restore the file or use another --out")
        return own

    def fit(self, config: WorldConfig, *, task: str | None = None, n_robots: int | None = None,
            crossings: float | None = None
            ) -> tuple[WorldConfig, np.ndarray | Callable[..., np.ndarray]]:
        """`evaluation.custom_layout` on these points, every refusal one line naming the
        option: returns (config for N robots, starts array or per-episode rule)."""
        from gpg_mujoco.evaluation import custom_layout
        from gpg_mujoco.sim.formations import validate_positions

        what = task or "this task"
        if n_robots is not None and n_robots != self.n:
            raise ValueError(f"--n-robots {n_robots} but --goals holds {self.n} goals; leave "
                             f"--n-robots out")
        if self.goals.shape[1] != config.dim:
            raise ValueError(f"--goals {self.goals_path}: holds {self.goals.shape[1]}-D points "
                             f"but {what} is {config.dim}-D; give N x {config.dim}")
        if self.starts is not None and self.starts.shape != self.goals.shape:
            raise ValueError(f"--starts {self.starts_path}: holds {self.starts.shape[0]} x "
                             f"{self.starts.shape[1]} points; --goals holds {self.n} x "
                             f"{self.goals.shape[1]}: give one start per goal")
        try:
            config, starts = custom_layout(config, self.goals, self.starts, crossings)
        except ValueError as exc:
            raise ValueError(f"--goals {self.goals_path}: {exc}") from exc
        validate_positions(self.goals, self.n, config.goal_separation,
                           name=f"--goals {self.goals_path}", dim=config.dim)
        if self.starts is not None:
            validate_positions(self.starts, self.n, config.start_separation,
                               name=f"--starts {self.starts_path}", dim=config.dim)
        return config, starts


# What a user can get wrong: a value, a file, a path. Anything else is a bug and keeps its
# traceback.
USER_ERRORS = (ValueError, OSError)


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        text = f"{exc.filename}: {exc.strerror}"
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


def main(argv: list[str] | None = None) -> int:
    """Run one verb. A user error (a bad value or file) is one line on stderr and exit code 2;
    `--debug` or GPG_MUJOCO_DEBUG=1 lets it raise with its traceback instead."""
    parser = _Parser(prog="gpg-mujoco", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of an error (also GPG_MUJOCO_DEBUG=1)")
    sub = parser.add_subparsers(dest="verb", required=True)
    modules = {}
    for verb, (module_name, help_text) in VERBS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            if e.name != module_name:
                raise
            continue  # a verb whose module is not part of this installation
        modules[verb] = module
        module.add_arguments(sub.add_parser(verb, help=help_text, description=help_text))
    args = parser.parse_args(argv)
    if args.debug or os.environ.get("GPG_MUJOCO_DEBUG", "") not in ("", "0"):
        return int(modules[args.verb].run(args) or 0)
    try:
        return int(modules[args.verb].run(args) or 0)
    except USER_ERRORS as exc:
        message = _one_line(exc)
    except SystemExit as exc:
        if not isinstance(exc.code, str):
            raise
        message = _one_line(exc)
    print(f"gpg-mujoco: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
