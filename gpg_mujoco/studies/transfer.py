"""Zero-shot transfer study: policies trained on a few robots, evaluated on large swarms.

For each formation and N the robots start in a compact block placed beside the goal formation
(a gap of `gap` metres below its bounding box, so every robot must travel), as in the paper's
inference experiments. The same layouts are given to every method (GPG, the greedy heuristic,
CAPT where its assignment is affordable), and every method is judged by `evaluation.rollout`.
Each episode is a sweep cell (`gpg_mujoco.sweep`): kept in ``<out>/cells.jsonl`` as it
finishes, resumed on a re-run, run as Ray tasks with ``--ray``. GPG+VO rows also give the
*VO share*: the fraction of robot-steps whose command the safety backup replaced, i.e. how
much of the driving the backup, rather than the policy, did.

    python -m gpg_mujoco.studies.transfer --policy assets/policies/transfer_free_goals_crowd_push \
        --out results/transfer

`--goals my_goals.csv [--starts FILE]` adds your own layout as a formation named after the
file, at its own N, on the physics of the block formations (`OWN_TASK`); its cells carry the
digest of the points, so an edited file is new cells, never a resumed old one.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gpg_mujoco.cli import OwnLayout
from gpg_mujoco.controllers import VO_METHODS, make_controller
from gpg_mujoco.evaluation import code_version, rollout
from gpg_mujoco.gpg.policy import load_policy
from gpg_mujoco.protocol import TRANSFER_FIRST_SEED
from gpg_mujoco.resources import policies_dir
from gpg_mujoco.sim.config import CLAIM_FIELDS, FormationSpec, WorldConfig
from gpg_mujoco.sim.formations import sample_formation
from gpg_mujoco.sim.observation import ObservationLayout
from gpg_mujoco.studies.paper import DEFAULT_POLICY as DEFAULT_POLICY_NAME
from gpg_mujoco.studies.paper import file_digest
from gpg_mujoco.sweep import run_sweep
from gpg_mujoco.tasks import sensing_of, task_config

# formation name -> (task the physics/sensing come from, goal formation)
FORMATIONS: dict[str, tuple[str, dict[str, Any]]] = {
    "random": ("random_swarm", {"name": "random"}),
    "circle": ("line_to_circle", {"name": "circle", "spacing": 0.6}),
    "grid": ("block_to_grid", {"name": "grid", "spacing": 0.6}),
    "word": ("block_to_word", {"name": "text", "text": "GPG", "spacing": 0.4}),
    "clusters": ("block_to_clusters", {"name": "clusters"}),
    # Shapes no policy was tuned on, a new one per seed (sim/formations.py: curve, polygon),
    # at the suite's spacing and at the closest goals may be (2.5 robot radii).
    "curve": ("block_to_grid", {"name": "curve", "spacing": 0.6}),
    "open_curve": ("block_to_grid", {"name": "curve", "closed": False, "spacing": 0.6}),
    "polygon": ("block_to_grid", {"name": "polygon", "spacing": 0.6}),
    "dense_curve": ("block_to_grid", {"name": "curve", "spacing": 0.25}),
    "dense_polygon": ("block_to_grid", {"name": "polygon", "spacing": 0.25}),
    # A random four-letter word per seed, and clusters whose spacings range from 2.5 robot
    # radii to the suite's 0.6 m within one layout.
    "random_text": ("block_to_word", {"name": "text", "letters": 4, "spacing": 0.4}),
    "mixed_clusters": ("block_to_clusters", {"name": "clusters", "spacing": 0.25,
                                             "max_spacing": 0.6}),
}
# What `transfer` runs by default: the suite's own formations (the shipped tables).
DEFAULT_FORMATIONS = ("random", "circle", "grid", "word", "clusters")
# Names that stand for several formations on the command line.
FAMILIES = {"random_shapes": ("curve", "open_curve", "polygon", "dense_curve", "dense_polygon",
                              "random_text", "mixed_clusters")}
SIZES = (10, 30, 100, 300, 1000)
# Your own layout's physics: the block formations' (all formation tasks share the dynamics;
# sensing comes from the policy either way).
OWN_TASK = "block_to_grid"
# The squared-distance assignment stays under a second up to here; at N = 10,000 it took
# under a minute on random goals and did not finish in 15 min from the mixed clusters' block.
CAPT_MAX_N = 1000
# The greedy heuristic re-solves an O(N^2) matching every control step: ~0.45 s a step at
# N = 1000, i.e. over an hour for one circle episode, so by default it stops at 300.
GREEDY_MAX_N = 300
# The studies' shipped transfer policy (fine-tuned in 30-robot crowds), found as package data
# so the default works from any working directory and from a wheel.
DEFAULT_POLICY = str(policies_dir() / DEFAULT_POLICY_NAME)
POLICY_METHODS = ("gpg", "gpg_vo")  # methods driven by the policy (gpg_vo: + VO safety backup)
# The observation's goal claims reach only the policy: the scripted rules find their own from
# the world and CAPT plans from it, so their episodes run without them (the same records; at
# N = 10,000 the claims are most of a step's cost).
CLAIMS_OFF = {f.name: f.default for f in dataclasses.fields(WorldConfig)
              if f.name in CLAIM_FIELDS}


def layout(formation: str, n: int, seed: int, config: WorldConfig, gap: float = 2.0
           ) -> tuple[np.ndarray, np.ndarray]:
    """Goals of `formation` for n robots and a start block below them, deterministic in seed.

    The block sits `gap` metres below the formation, shifted sideways by a seeded offset of
    up to a quarter of the formation's width, so seeds of a fixed formation are different
    episodes.
    """
    rng = np.random.default_rng([seed, n])
    spec = FormationSpec.from_dict(FORMATIONS[formation][1])
    goals = sample_formation(spec, n, rng=rng, min_separation=config.goal_separation,
                             default_scale=config.default_scale)
    if formation != "random":
        return goals, start_block(goals, rng, config, gap)
    _block(len(goals), rng, config)  # drawn as for the others, so the streams stay aligned
    block = sample_formation(FormationSpec(name="random"), n, rng=rng,  # constant density:
                             min_separation=config.start_separation,  # starts and goals
                             default_scale=config.default_scale)      # share the square
    return goals, block


def _block(n: int, rng: np.random.Generator, config: WorldConfig) -> np.ndarray:
    return sample_formation(FormationSpec(name="grid", params={"spacing": 0.4}), n, rng=rng,
                            min_separation=config.start_separation,
                            default_scale=config.default_scale)


def start_block(goals: np.ndarray, rng: np.random.Generator, config: WorldConfig,
                gap: float = 2.0) -> np.ndarray:
    """The transfer study's starts for any goals: a compact grid block (0.4 m spacing) `gap`
    metres below the lowest goal, shifted sideways by up to a quarter of the goals' width
    (drawn from rng), so no start falls inside the goal area whatever its shape."""
    if goals.shape[1] != 2:
        raise ValueError(f"start_block places planar starts; goals are {goals.shape[1]}-D")
    block = _block(len(goals), rng, config)
    shift = goals[:, 1].min() - gap - block[:, 1].max()
    side = rng.uniform(-0.25, 0.25) * float(np.ptp(goals[:, 0]))
    return block + [goals[:, 0].mean() - block[:, 0].mean() + side, shift]


CROSSINGS = 4.0  # default horizon: time to cross the whole layout this many times (+ 10 s)
TRACE_SECONDS = 5.0  # coverage-over-time samples in each record


def episode_steps(goals: np.ndarray, starts: np.ndarray, config: WorldConfig,
                  crossings: float = 2.0) -> int:
    """Long enough to cross the whole layout `crossings` times at top speed (plus 10 s).

    Decentralised nearest-free-goal rules fill the goals near the start block first; the last
    robots then cross the layout to the far goals, so they need more than the 2 crossings
    that suffice for an assignment (measured: the 1000-robot word is 66 % covered after 2
    and 100 % after 4). The transfer study uses CROSSINGS and keeps a coverage trace, from
    which the table also reads the coverage at 2 crossings.
    """
    if not crossings > 0:
        raise ValueError(f"crossings must be > 0, got {crossings!r}")
    lo = np.minimum(goals.min(0), starts.min(0))
    hi = np.maximum(goals.max(0), starts.max(0))
    span = float(np.linalg.norm(hi - lo))
    return int(math.ceil((crossings * span / config.max_speed + 10.0)
                         / config.control_timestep))


_POLICIES: dict[str, tuple[torch.nn.Module, dict[str, Any]]] = {}


def _policy(path: str) -> tuple[torch.nn.Module, dict[str, Any]]:
    """(policy in eval mode, metadata), loaded once per process: cells carry only the path."""
    if path not in _POLICIES:
        policy, ckpt = load_policy(path)
        policy.eval()
        _POLICIES[path] = (policy, ckpt["metadata"])
    return _POLICIES[path]


def _resolve(policy_path: str | None) -> str | None:
    if policy_path is None:
        return None
    path = Path(policy_path)
    if not path.exists() and path.name == str(policy_path):  # a shipped policy's name
        from gpg_mujoco.resources import shipped_policy

        return str(shipped_policy(str(policy_path)))
    return str(path / "policy.pt" if path.is_dir() else path)


def base_config(formation: str, n: int, meta: dict[str, Any] | None) -> WorldConfig:
    """The task of `formation` for n robots, sensing what the policy was trained with (every
    method gets it, so layouts match across rows)."""
    overrides = sensing_of(meta) if meta is not None else {}
    return task_config("disks", FORMATIONS[formation][0], n_robots=n, **overrides)


def episode(formation: str, n: int, seed: int, meta: dict[str, Any] | None,
            crossings: float = CROSSINGS) -> tuple[WorldConfig, np.ndarray, np.ndarray]:
    """(config with the study's horizon, goals, starts) of one episode on a named formation:
    the cell's own, which the diagnostics in train/ replay step by step."""
    base = base_config(formation, n, meta)
    goals, starts = layout(formation, n, seed, base)
    return base.replace(episode_steps=episode_steps(goals, starts, base, crossings)), goals, starts


def add_episode_arguments(p: argparse.ArgumentParser) -> None:
    """--policy, --formation, --n and --seed: the episode a diagnostic in train/ replays."""
    p.add_argument("--policy", default=DEFAULT_POLICY)
    p.add_argument("--formation", choices=sorted(FORMATIONS), default="word")
    p.add_argument("--n", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)


def own_config(own: OwnLayout, meta: dict[str, Any] | None, crossings: float
               ) -> tuple[WorldConfig, Any]:
    """(config, starts) of your layout on `OWN_TASK`'s physics, sensing what the policy was
    trained with; N, starts and horizon as `evaluation.custom_layout` sets them."""
    overrides = sensing_of(meta) if meta is not None else {}
    return own.fit(task_config("disks", OWN_TASK, **overrides), crossings=crossings)


def config_for(method: str, config: WorldConfig) -> WorldConfig:
    """`config` as `method` runs it: with the policy's goal claims only where the policy reads
    them (`CLAIMS_OFF`)."""
    return config if method in POLICY_METHODS else config.replace(**CLAIMS_OFF)


def transfer_cell(cell: dict[str, Any]) -> dict[str, Any]:
    """One episode: `cell` = formation, n_robots, method, seed (+ policy path)."""
    formation, n, method, seed = (cell["formation"], cell["n_robots"], cell["method"],
                                  cell["seed"])
    policy, meta = _policy(cell["policy"]) if cell.get("policy") else (None, None)
    crossings = float(cell.get("crossings", 2.0))
    if "goals" in cell:  # your own layout: starts given, or drawn per seed by the study's rule
        own = OwnLayout.from_cell(cell)
        cfg, starts = own_config(own, meta, crossings)
        goals = own.goals
        short = own_config(own, meta, min(2.0, crossings))[0].episode_steps
    else:
        cfg, goals, starts = episode(formation, n, seed, meta, crossings)
        # Coverage after 2 crossings: the horizon of earlier versions of this study.
        short = episode_steps(goals, starts, cfg, min(2.0, crossings))
    cfg = config_for(method, cfg)
    controller = make_controller(method, policy if method in POLICY_METHODS else None,
                                 vo=cell.get("vo"))
    every = max(1, round(TRACE_SECONDS / cfg.control_timestep))
    record = rollout(controller, cfg, episodes=1, seed=seed, batch_size=1, method=method,
                     task=f"transfer/{formation}", goals=goals, starts=starts,
                     trace_every=every, coverage_at=(short,))[0]
    record["coverage_2x"] = record.pop("coverage_at")[0][1]
    record["trace_every_s"] = every * cfg.control_timestep
    return record


def summarize_cell(formation: str, n: int, method: str, records: list[dict[str, Any]]
                   ) -> dict[str, Any]:
    """One table row from the seeds' episode records of a (formation, N, method) cell."""
    return {
        "formation": formation, "n_robots": n, "method": method, "seeds": len(records),
        "coverage": float(np.mean([r["coverage"] for r in records])),
        "coverage_min": float(np.min([r["coverage"] for r in records])),
        "coverage_2x": float(np.mean([r["coverage_2x"] for r in records])),
        "success": float(np.mean([r["strict_success"] for r in records])),
        "time_to_95": float(np.nanmean([r["time_to_95"] for r in records]))
        if any(np.isfinite(r["time_to_95"]) for r in records) else math.nan,
        "collisions_per_robot": float(np.mean([r["collisions"] for r in records]) / n),
        "robots_touched": float(np.mean([r.get("robots_touched", math.nan)
                                         for r in records])),
        # Distinct colliding pairs: collisions_per_robot without a jam's re-contacts.
        "pairs_per_robot": float(np.mean([r.get("collided_pairs", math.nan)
                                          for r in records]) / n),
        "decision_ms": 1e3 * float(np.mean([r["decision_time"] for r in records])),
        # Share of the robot-steps whose command the VO backup replaced (GPG+VO only).
        "vo_share": float(np.mean([r["interventions"] / (r["steps"] * n)
                                   for r in records])) if method == "gpg_vo" else math.nan,
    }


def run_study(policy_path: str | None, formations: list[str], sizes: list[int], seeds: int,
              methods: list[str], out: Path, progress: bool = True,
              backend: str = "inprocess", greedy_max_n: int = GREEDY_MAX_N,
              capt_max_n: int = CAPT_MAX_N,
              crossings: float = CROSSINGS, vo: dict[str, Any] | None = None,
              first_seed: int = 0, own: OwnLayout | None = None) -> list[dict[str, Any]]:
    """One sweep cell per (formation, N, method, seed) episode, seeds first_seed, ... (the
    split's: `protocol.TRANSFER_FIRST_SEED`), kept in
    ``<out>/cells.jsonl`` as each finishes (a re-run with the same `out` resumes); `backend`
    "ray" runs them as Ray tasks. Rows, transfer.json/.md and the plot come from the records.
    `vo`: VO safety layer options for the gpg_vo and local_greedy_vo cells. `own`: your own
    layout, one more formation (named after its file) at its own N; `sizes` are the built-in
    formations'.
    """
    torch.set_num_threads(1)
    out = Path(out)
    if own is not None:
        if own.name in FORMATIONS:
            raise ValueError(f"--goals {own.goals_path}: its name {own.name!r} is a built-in "
                             f"formation's; rename the file")
        own_config(own, None, crossings)  # refuse a bad file now, not inside a worker
    path = _resolve(policy_path)
    policy_fields: dict[str, Any] = {}
    if path is not None:
        _, meta = _policy(path)
        policy_fields = {"policy": path, "policy_sha": file_digest(path)}
        if set(methods) & set(POLICY_METHODS):  # fail now, not inside a worker
            configs = [base_config(f, n, meta) for f in formations for n in sizes]
            if own is not None:
                configs.append(own_config(own, meta, crossings)[0])
            for config in configs:
                expected = ObservationLayout.from_config(config).to_dict()
                saved = meta.get("observation_layout")
                if saved != expected:
                    raise ValueError(f"policy observation layout {saved} does not match "
                                     f"the transfer task's {expected}")
    at = [(f, n) for f in formations for n in sizes]
    if own is not None:
        at.append((own.name, own.n))
    limits = {"capt": ("--capt-max-n", capt_max_n), "greedy": ("--greedy-max-n", greedy_max_n)}
    groups = [(f, n, m) for f, n in at for m in methods
              if not (m in limits and n > limits[m][1])]
    skipped = sorted({(m, n) for f, n in at for m in methods if (f, n, m) not in groups})
    if not groups:
        raise ValueError("nothing to run: " + "; ".join(
            f"{m} at N = {n} is above {limits[m][0]} {limits[m][1]}" for m, n in skipped))
    for m, n in skipped:
        print(f"transfer: {m} at N = {n} left out (above {limits[m][0]} {limits[m][1]})",
              file=sys.stderr)
    if vo:
        if not set(methods) & set(VO_METHODS):
            raise ValueError(f"vo options {sorted(vo)} need a method among {VO_METHODS}")
        for m in set(methods) & set(VO_METHODS):  # fail now on an unknown option
            make_controller(m, _policy(path)[0] if m in POLICY_METHODS else None, vo=vo)
    own_fields = own.cell_fields() if own is not None else {}
    cells = [{"study": "transfer", "formation": f, "n_robots": n, "method": m, "seed": seed,
              "crossings": crossings, "code": code_version(), **policy_fields,
              **({"vo": dict(vo)} if vo and m in VO_METHODS else {}),
              **(own_fields if own is not None and f == own.name else {})}
             for f, n, m in groups for seed in range(first_seed, first_seed + seeds)]
    out.mkdir(parents=True, exist_ok=True)
    results = iter(run_sweep(cells, transfer_cell, out / "cells.jsonl", backend=backend,
                             progress=progress, desc="transfer"))
    rows: list[dict[str, Any]] = []
    for formation, n, method in groups:
        records = [next(results) for _ in range(seeds)]
        rows.append(summarize_cell(formation, n, method, records))
    (out / "transfer.json").write_text(json.dumps({"rows": rows, "policy": policy_path,
                                                   "crossings": crossings, "vo": vo or {},
                                                   "first_seed": first_seed,
                                                   "own_layout": None if own is None else {
                                                       "name": own.name, "n_robots": own.n,
                                                       **own_fields}}, indent=1))
    write_outputs(rows, out)
    return rows


def _or_dash(x: float) -> str:
    """A share or rate to 3 decimals; '-' where the method has none (NaN)."""
    return "-" if math.isnan(x) else f"{x:.3f}"


def _seconds(x: float) -> str:
    """A time to 95 % coverage; 'never' where no seed of the cell got there (NaN)."""
    return "never" if math.isnan(x) else f"{x:.1f}"


def write_outputs(rows: list[dict[str, Any]], out: Path) -> None:
    """Markdown table and the coverage-vs-N plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = ["| formation | N | method | coverage (mean / min) | coverage at 2 crossings | "
             "success | time to 95% (s) | collisions / robot | colliding pairs / robot | "
             "robots touched | VO share |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['formation']} | {r['n_robots']} | {r['method']} | "
                     f"{r['coverage']:.3f} / {r['coverage_min']:.3f} | "
                     f"{r.get('coverage_2x', math.nan):.3f} | {r['success']:.2f} | "
                     f"{_seconds(r['time_to_95'])} | {r['collisions_per_robot']:.3f} | "
                     f"{_or_dash(r.get('pairs_per_robot', math.nan))} | "
                     f"{r.get('robots_touched', math.nan):.3f} | "
                     f"{_or_dash(r.get('vo_share', math.nan))} |")
    (out / "transfer.md").write_text("\n".join(lines) + "\n")
    formations = list(dict.fromkeys(r["formation"] for r in rows))
    fig, axes = plt.subplots(1, len(formations), figsize=(3.2 * len(formations), 3.6),
                             sharey=True, squeeze=False)
    styles = {"gpg": "-o", "gpg_vo": "-D", "local_greedy": "-.x", "local_greedy_vo": "-.+",
              "local_matching": "-.*", "local_matching_vo": "-.d", "local_assignment": "-.<",
              "greedy": ":s", "capt": "--^", "hungarian": ":v"}
    for ax, formation in zip(axes[0], formations, strict=True):
        for method, style in styles.items():
            pts = [(r["n_robots"], r["coverage"]) for r in rows
                   if r["formation"] == formation and r["method"] == method]
            if pts:
                x, y = zip(*pts, strict=True)
                ax.plot(x, y, style, label=method, ms=4)
        ax.set_xscale("log")
        ax.set_xlabel("number of robots N")
        ax.set_title(formation)
        ax.axhline(0.95, color="grey", lw=0.5)
        ax.axhline(0.90, color="grey", lw=0.5, ls=":")
    axes[0][0].set_ylabel("final coverage")
    axes[0][-1].legend(fontsize=7, loc="lower left")
    fig.suptitle("Zero-shot transfer: final coverage vs N (grey: 95 % and 90 %)")
    fig.tight_layout()
    fig.savefig(out / "transfer_coverage.png", dpi=120)
    plt.close(fig)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from gpg_mujoco.cli import add_layout_arguments, int_at_least, number_above

    p.add_argument("--policy", default=DEFAULT_POLICY,
                   help="policy checkpoint or folder (default: the shipped "
                        f"{DEFAULT_POLICY_NAME}, found beside the package)")
    p.add_argument("--formations", nargs="+", default=None,
                   choices=list(FORMATIONS) + list(FAMILIES),
                   help="built-in formations (default: " + " ".join(DEFAULT_FORMATIONS) +
                        ", or none with --goals); random_shapes: " +
                        " ".join(FAMILIES["random_shapes"]) + ", a new shape per seed")
    p.add_argument("--sizes", nargs="+", type=int_at_least(1), default=list(SIZES),
                   help="N of the built-in formations (--goals runs at its own N)")
    add_layout_arguments(p, "your own goals (.npy or .csv, N x 2): one more formation, named "
                            "after the file, run at N = its rows")
    p.add_argument("--seeds", type=int_at_least(1), default=3, help="episodes per cell")
    p.add_argument("--split", choices=sorted(TRANSFER_FIRST_SEED), default="validation",
                   help="seed split (gpg_mujoco/protocol.py): 'validation' runs seeds 0, 1, "
                        "...; 'test' the test seeds, for reported tables")
    p.add_argument("--methods", nargs="+", default=["gpg", "greedy", "capt"],
                   choices=[*POLICY_METHODS, "greedy", "capt", "hungarian", "local_greedy",
                            "local_greedy_vo", "local_matching", "local_matching_vo",
                            "local_assignment"])
    p.add_argument("--out", default="results/transfer",
                   help="results folder; <out>/cells.jsonl keeps finished episodes, so a "
                        "re-run with the same --out resumes")
    p.add_argument("--ray", action="store_true",
                   help="run the episodes as Ray tasks (RAY_ADDRESS or a local Ray; needs "
                        "pip install .[ray])")
    p.add_argument("--greedy-max-n", type=int_at_least(0), default=GREEDY_MAX_N,
                   help="largest N the (O(N^2) per step) greedy heuristic is run at")
    p.add_argument("--capt-max-n", type=int_at_least(0), default=CAPT_MAX_N,
                   help="largest N CAPT is run at (one N x N assignment per episode)")
    p.add_argument("--crossings", type=number_above(0), default=CROSSINGS,
                   help="episode horizon: times the whole layout could be crossed at top "
                        "speed (+ 10 s)")
    p.add_argument("--vo", nargs="+", default=[], metavar="KEY=VALUE",
                   help="VO safety layer options for the methods behind it (gpg_vo, "
                        "local_greedy_vo, local_matching_vo), values in TOML (e.g. "
                        "lag_compensation=false horizon=0.5)")
    p.add_argument("--no-progress", action="store_true")


def parse_options(pairs: list[str]) -> dict[str, Any]:
    """KEY=VALUE strings -> dict, each value read as TOML (false, 0.5, "text")."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"expected KEY=VALUE, got {pair!r}")
        try:
            out[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"option {key.strip()}: {value!r} is not a TOML value "
                             f"(true, false, a number or a quoted string)") from e
    return out


def run(args: argparse.Namespace) -> int:
    uses_policy = bool(set(args.methods) & set(POLICY_METHODS))
    own = OwnLayout.read(args.goals, args.starts)
    formations = args.formations
    if formations is None:
        formations = [] if own is not None else list(DEFAULT_FORMATIONS)
    formations = list(dict.fromkeys(f for name in formations
                                    for f in FAMILIES.get(name, (name,))))
    run_study(args.policy if uses_policy else None, formations, args.sizes, args.seeds,
              args.methods, Path(args.out), progress=not args.no_progress,
              backend="ray" if args.ray else "inprocess", greedy_max_n=args.greedy_max_n,
              capt_max_n=args.capt_max_n, crossings=args.crossings, vo=parse_options(args.vo),
              first_seed=TRANSFER_FIRST_SEED[args.split], own=own)
    print(Path(args.out, "transfer.md").read_text())
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
