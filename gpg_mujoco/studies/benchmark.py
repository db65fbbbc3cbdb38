"""The `benchmark` verb: the fixed protocol on every benchmarking task, one table for all.

    gpg-mujoco benchmark --out results/benchmark                 # every method, 500 episodes
    gpg-mujoco benchmark --controller my_planner:make --out results/benchmark   # + your row
    gpg-mujoco benchmark --goals my_goals.csv --task disks/single_integrator_5  # your goals

Tasks: the `benchmarking` tag (the paper's nine settings). Rows: the shipped GPG policy of each
task, GPG+VO (the same policy behind the velocity-obstacle safety layer), CAPT, Hungarian,
ORCA, the nearest-free-goal rule (`local_greedy`), and any `--controller MODULE:FACTORY`.
Every row runs the same episodes: the test split (`protocol.TEST_SEED`, episodes 0 ...
`--episodes` - 1), contacts counted at every physics step, the same physical limits. Metrics
with 95 % intervals (Wilson for success rates): coverage and strict success, time to 95 % and
to all goals, collisions per robot, path length per robot, decision time per call.

Each (task, method, chunk of episodes) is a sweep cell kept in `<out>/cells.jsonl`, so a
killed run resumes where it stopped and `--ray` spreads the cells; a chunk gives the same
records as one long run (episode i of the split is laid out from (seed, i)). Writes
`benchmark.md`, `benchmark.json` and `benchmark.png`. The protocol: docs/benchmark.md.

With `--goals FILE [--starts FILE] --task T` the rows run on your own layout instead, on T's
dynamics and settings as T's shipped policy senses them (`evaluation.custom_layout`: N from
the file, starts drawn per episode below the goals unless given, horizon scaled); its cells
carry the digest of the points, so an edited file is new cells, never a resumed old one.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from gpg_mujoco.cli import OwnLayout
from gpg_mujoco.controllers import load_controller, make_controller
from gpg_mujoco.evaluation import code_version, load_task, rollout, summarize
from gpg_mujoco.protocol import TEST_EPISODES, TEST_SEED
from gpg_mujoco.resources import policies_dir
from gpg_mujoco.sweep import run_sweep

METHODS = ("gpg", "gpg_vo", "capt", "hungarian", "orca", "local_greedy")
LABELS = {"gpg": "GPG", "gpg_vo": "GPG+VO", "capt": "CAPT", "hungarian": "Hungarian",
          "orca": "ORCA", "local_greedy": "nearest free goal"}
CHUNK = 50          # episodes per sweep cell


def tasks() -> list[str]:
    """The disks tasks tagged `benchmarking`: the ones with a shipped policy each (the
    quadrotor tasks tagged so are benchmarked by benchmarks/bench_quadrotor.py)."""
    from gpg_mujoco import suite

    return [f"{d}/{t}" for d, t in suite.BENCHMARKING if d == "disks"]


def _task_config(task: str) -> Any:
    """The task as its shipped policy senses it, so every row meets the same episodes."""
    meta_path = policies_dir() / task.split("/", 1)[1] / "metadata.json"
    overrides = json.loads(meta_path.read_text()).get("task_overrides") or {}
    return load_task(task, **overrides)


def own_config(task: str, own: OwnLayout) -> tuple[Any, Any]:
    """(config, starts) of your layout on `task`, sensing what the task's shipped policy was
    trained on (`tasks.sensing_of`), so its GPG row runs and every row meets its episodes."""
    from gpg_mujoco.tasks import sensing_of

    meta = json.loads((policies_dir() / task.split("/", 1)[1] / "metadata.json").read_text())
    overrides = {**(meta.get("task_overrides") or {}), **sensing_of(meta)}
    return own.fit(load_task(task, **overrides), task=task)


def benchmark_cell(cell: dict[str, Any]) -> dict[str, Any]:
    """One chunk of episodes of one (task, method) on the test split (on your own layout
    where the cell names one)."""
    layouts: dict[str, Any] = {}
    if "goals" in cell:
        own = OwnLayout.from_cell(cell)
        config, starts = own_config(cell["task"], own)
        layouts = {"goals": own.goals, "starts": starts}
    else:
        config = _task_config(cell["task"])
    method = cell["method"]
    if "controller" in cell:
        controller = load_controller(cell["controller"], config)
    elif method in ("gpg", "gpg_vo"):
        from gpg_mujoco.gpg.policy import load_policy
        from gpg_mujoco.sim.observation import ObservationLayout

        policy, _ = load_policy(cell["policy"],
                                expected_layout=ObservationLayout.from_config(config).to_dict())
        policy.eval()
        controller = make_controller(method, policy)
    else:
        controller = make_controller(method)
    records = rollout(controller, config, cell["episodes"], cell["seed"], cell["episodes"],
                      method=method, task=cell["task"], first_episode=cell["first"], **layouts)
    return {"records": records}


def _per_robot(s: dict[str, Any], key: str, n: int) -> dict[str, Any]:
    v = s[key]
    return {"mean": v["mean"] / n, "ci95": [x / n for x in v["ci95"]], "n": v["n"]}


def run_benchmark(out: str | Path, *, methods: tuple[str, ...] = METHODS,
                  controller: str | None = None, episodes: int = TEST_EPISODES,
                  task_names: list[str] | None = None, backend: str = "inprocess",
                  progress: bool = True, own: OwnLayout | None = None) -> dict[str, Any]:
    """Every (task, method) on the test split; returns (and writes) the summary rows.
    With `own`, every method on that layout instead, on the one task of `task_names`."""
    out = Path(out)
    rows_of = list(methods) + ([controller] if controller else [])
    version = code_version()
    layout_fields: dict[str, Any] = {}
    if own is not None:
        if task_names is None or len(task_names) != 1:
            raise ValueError(f"--goals runs on one --task, whose dynamics and shipped policy "
                             f"it uses; got {task_names}")
        own_config(task_names[0], own)  # refuse a bad file or task now, not in a worker
        layout_fields = {"layout": own.name, **own.cell_fields()}
    out.mkdir(parents=True, exist_ok=True)
    cells = []
    for task in task_names or tasks():
        policy = str(policies_dir() / task.split("/", 1)[1] / "policy.pt")
        for method in rows_of:
            for first in range(0, episodes, CHUNK):
                cell = {"study": "benchmark", "task": task, "method": method,
                        "seed": TEST_SEED, "first": first,
                        "episodes": min(CHUNK, episodes - first), "code": version,
                        **layout_fields}
                if method == controller:
                    cell["controller"] = controller
                elif method in ("gpg", "gpg_vo"):
                    cell["policy"] = policy
                cells.append(cell)
    results = run_sweep(cells, benchmark_cell, out / "cells.jsonl", backend=backend,
                        progress=progress, desc="benchmark")
    grouped: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for cell, rec in zip(cells, results, strict=True):
        grouped.setdefault((cell["task"], cell["method"]), []).extend(rec["records"])
    rows = []
    for (task, method), records in grouped.items():
        s = summarize(records)
        n = s["n_robots"]
        rows.append({
            "task": task, **layout_fields, "method": method, "episodes": s["episodes"],
            "n_robots": n, "split": "test", "seed": TEST_SEED,
            **{k: s[k] for k in ("coverage_success", "strict_success", "time_to_95",
                                 "time_to_goals", "decision_time")},
            "collisions_per_robot": _per_robot(s, "collisions", n),
            "path_length_per_robot": s["path_length"],
            "code_version": s["code_version"]})
    (out / "benchmark.json").write_text(json.dumps({"rows": rows, "protocol": __doc__},
                                                   indent=1))
    (out / "benchmark.md").write_text(markdown(rows, episodes))
    plot(rows, out / "benchmark.png")
    return {"rows": rows}


def _ci(v: dict[str, Any], digits: int = 2) -> str:
    if not math.isfinite(v["mean"]):
        return "-"
    lo, hi = v["ci95"]
    return f"{v['mean']:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _label(row: dict[str, Any]) -> str:
    """A row's task column: the task, or your layout and the task it runs on."""
    name = row["task"].split("/", 1)[1]
    return f"{row['layout']} on {name}" if "layout" in row else name


def markdown(rows: list[dict[str, Any]], episodes: int) -> str:
    own = next((r for r in rows if "layout" in r), None)
    what = "the benchmarking tasks on the test split" if own is None else (
        f"your layout {own['layout']} ({own['goals']}, N = {own['n_robots']}) with "
        f"{own['task']}'s dynamics, test split")
    lines = [f"# Benchmark: {what} ({episodes} episodes per row)", "",
             "Same episodes, limits and contact rule for every row (docs/benchmark.md); 95 % "
             "intervals, Wilson for success rates. T: simulated seconds (episodes that got "
             "there); collisions and path length per robot per episode; decision time per "
             "controller call (one call acts for a batch of up to 50 episodes).", "",
             "| task | method | coverage success | strict success | T 95 % (s) | T all (s) | "
             "collisions / robot | path / robot (m) | decision (ms) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        dt = r["decision_time"]
        ms = {"mean": 1e3 * dt["mean"], "ci95": [1e3 * x for x in dt["ci95"]]}
        lines.append(
            f"| {_label(r)} | {LABELS.get(r['method'], r['method'])} | "
            f"{_ci(r['coverage_success'])} | {_ci(r['strict_success'])} | "
            f"{_ci(r['time_to_95'], 1)} | {_ci(r['time_to_goals'], 1)} | "
            f"{_ci(r['collisions_per_robot'], 3)} | {_ci(r['path_length_per_robot'], 2)} | "
            f"{_ci(ms, 2)} |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Strict success per task, one bar per method, with the 95 % intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    task_names = list(dict.fromkeys(_label(r) for r in rows))
    method_names = list(dict.fromkeys(r["method"] for r in rows))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(task_names)), 3.8))
    w = 0.8 / len(method_names)
    for j, m in enumerate(method_names):
        xs, ys, errs = [], [], [[], []]
        for i, t in enumerate(task_names):
            r = next((r for r in rows if _label(r) == t and r["method"] == m), None)
            if r is None:
                continue
            v = r["strict_success"]
            xs.append(i + (j - (len(method_names) - 1) / 2) * w)
            ys.append(v["mean"])
            errs[0].append(max(0.0, v["mean"] - v["ci95"][0]))  # rounding at 0 and 1
            errs[1].append(max(0.0, v["ci95"][1] - v["mean"]))
        ax.bar(xs, ys, w, yerr=np.array(errs), capsize=2, label=LABELS.get(m, m))
    ax.set_xticks(range(len(task_names)), task_names, rotation=30, ha="right")
    ax.set_ylabel("strict success (95 % CI)")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=7, ncol=min(4, len(method_names)))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from gpg_mujoco.cli import add_layout_arguments, int_at_least

    parser.add_argument("--out", default="results/benchmark", help="results folder")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    parser.add_argument("--controller", default=None, metavar="MODULE:FACTORY",
                        help="add your own controller as a row (docs/controllers.md)")
    parser.add_argument("--episodes", type=int_at_least(1), default=TEST_EPISODES,
                        help=f"test episodes per row (the protocol: {TEST_EPISODES})")
    parser.add_argument("--tasks", nargs="+", default=None,
                        help="a subset of the benchmarking tasks (domain/task)")
    add_layout_arguments(parser, "run the methods on your own goals (.npy or .csv, N x 2) "
                                 "instead of every task, on --task's dynamics")
    parser.add_argument("--task", default=None,
                        help="with --goals: the benchmarking task (domain/task) whose "
                             "dynamics, settings and shipped GPG policy the layout runs with")
    parser.add_argument("--ray", action="store_true", help="run the cells as Ray tasks")
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(1)
    known = tasks()
    bad = [t for t in args.tasks or [] if t not in known]
    if bad:
        raise ValueError(f"--tasks {bad} are not benchmarking tasks; choose from {known}")
    own = OwnLayout.read(args.goals, args.starts)
    task_names = args.tasks
    if own is not None:
        if args.tasks is not None:
            raise ValueError("--tasks and --goals are exclusive: --goals runs your layout on "
                             "one --task")
        if args.task is None:
            raise ValueError(f"--goals needs --task, the benchmarking task whose dynamics and "
                             f"shipped policy it runs with; choose from {known}")
        task_names = [args.task]
    elif args.task is not None:
        raise ValueError("--task goes with --goals; for a subset of the benchmarking tasks "
                         "use --tasks")
    if args.task is not None and args.task not in known:
        raise ValueError(f"--task {args.task} is not a benchmarking task; choose from {known}")
    if args.controller is not None:   # fail now, in one line
        load_controller(args.controller, own_config(args.task, own)[0] if own is not None
                        else _task_config(known[0]))
    data = run_benchmark(args.out, methods=tuple(args.methods), controller=args.controller,
                         episodes=args.episodes, task_names=task_names,
                         backend="ray" if args.ray else "inprocess",
                         progress=not args.no_progress, own=own)
    print(markdown(data["rows"], args.episodes))
    print(f"wrote {args.out}/benchmark.md, benchmark.json, benchmark.png")
    return 0
