"""The `gpg-mujoco` command line: one verb per job, each owned by the module that does it.

A verb module exposes `add_arguments(parser)` and `run(args) -> int`; this file only wires
them up, so `gpg-mujoco --help` lists exactly what is installed.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# verb -> (module, one-line help). Modules are imported lazily so `list` stays instant.
VERBS: dict[str, tuple[str, str]] = {
    "list": ("gpg_mujoco.cli", "list the registered tasks"),
    "train": ("gpg_mujoco.training", "train a policy from a curriculum spec (train/*.toml)"),
    "evaluate": ("gpg_mujoco.evaluation", "evaluate a policy or baseline on a task"),
    "render": ("gpg_mujoco.render", "render a rollout to mp4/gif"),
    "demo": ("gpg_mujoco.demo", "render the shipped policies to videos/"),
    "study": ("gpg_mujoco.studies", "regenerate the paper's comparison tables and plots"),
    "transfer": ("gpg_mujoco.transfer", "zero-shot transfer study to large swarms"),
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="gpg-mujoco", description=__doc__.splitlines()[0])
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
    return int(modules[args.verb].run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
