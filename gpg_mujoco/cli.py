"""The `gpg-mujoco` command line: one verb per job, each owned by the module that does it.

A verb module exposes `add_arguments(parser)` and `run(args) -> int`; this file only wires
them up, so `gpg-mujoco --help` lists exactly what is installed.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
from collections.abc import Callable
from typing import NoReturn

# verb -> (module, one-line help). Modules are imported lazily so `list` stays instant.
VERBS: dict[str, tuple[str, str]] = {
    "list": ("gpg_mujoco.cli", "list the registered tasks"),
    "train": ("gpg_mujoco.training", "train a policy from a curriculum spec (train/*.toml)"),
    "evaluate": ("gpg_mujoco.evaluation", "evaluate a policy or baseline on a task"),
    "render": ("gpg_mujoco.render", "render a rollout to mp4/gif"),
    "demo": ("gpg_mujoco.demo", "render the shipped policies to videos/"),
    "study": ("gpg_mujoco.studies", "regenerate the paper's comparison tables and plots"),
    "transfer": ("gpg_mujoco.transfer", "zero-shot transfer study to large swarms"),
    "benchmark": ("gpg_mujoco.benchmark", "the fixed protocol: every method on every "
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
