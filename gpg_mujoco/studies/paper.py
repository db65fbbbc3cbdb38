"""Regenerate the paper's comparisons as markdown tables, PNG plots and JSON.

    python -m gpg_mujoco.studies.paper --out results/studies [--quick] [--study table1 ...]

Studies (each writes ``<out>/<name>.md``, ``.json`` and ``.png``; the episodes of table1,
formations and km are sweep cells, kept in ``<out>/<name>_cells.jsonl`` as each finishes, so
a re-run with the same ``--out`` resumes, and ``--ray`` runs them as Ray tasks, see
`gpg_mujoco.sweep`):

* ``table1``: 30 robots, line to circle (``disks/line_to_circle``) for three circle sizes
  R1 < R2 < R3 (goal spacing 0.6 / 0.8 / 1.0 m), time to goals T and collisions C of CAPT,
  GPG and GPG+VO over 20 runs (means with 95% intervals). Run k is episode k of the seed;
  the runs differ by the circle's phase, uniform in [0, 2 pi / N); every method sees the same
  layouts.
* ``formations``: time to goals for formations F1 < F2 < F3 (the goal grid 2 / 5 / 10 m
  beyond the start block) vs number of robots, CAPT vs GPG.
* ``planning``: planning time vs N (10 ... 10,000): CAPT assignment + plan vs one GPG
  decision (observation + graph + forward) for all robots, log-log.
* ``km``: success vs K (filter taps) and vs M (sensed robots), from a set of trained
  checkpoints (``--checkpoints`` glob or folder); the output says how many training runs
  back each point.

GPG policies come from ``assets/policies/<name>/policy.pt`` (``--policy`` overrides): Table 1
uses the policy trained on its own layout (TABLE1_POLICY), the other studies DEFAULT_POLICY.
A study that needs a missing checkpoint fails with `MissingPolicyError` naming the file; no
other method is ever substituted for GPG. Collisions are contact onsets (robot-robot plus
robot-obstacle) counted by `evaluation.rollout`.
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from gpg_mujoco.baselines.capt import assign, make_plan
from gpg_mujoco.controllers import Controller, make_controller, policy_controller
from gpg_mujoco.evaluation import code_version, load_task, mean_ci, rollout, summarize, wilson
from gpg_mujoco.protocol import TEST_SEED
from gpg_mujoco.resources import policies_dir
from gpg_mujoco.sim.config import FormationSpec, WorldConfig
from gpg_mujoco.sweep import run_sweep
from gpg_mujoco.tasks import sensing_of, trained_world

__all__ = [
    "DEFAULT_POLICY",
    "TABLE1_POLICY",
    "MissingPolicyError",
    "formations_study",
    "km_study",
    "load_gpg",
    "main",
    "planning_study",
    "planning_times",
    "policy_path",
    "table1_study",
]

POLICY_DIR = policies_dir()
# The formations (N = 10 ... 100) and planning-time (N up to 10,000) studies need a policy
# that runs unchanged on any N: the free-goal transfer policy (trained on 10 robots, then
# fine-tuned in 30-robot crowds with a push penalty).
DEFAULT_POLICY = "transfer_free_goals_crowd_push"
# Table 1's own policy: trained on the 30-robot line -> circle layout (train/table1_*.toml).
TABLE1_POLICY = "table1_line_to_circle"
TABLE1_CHUNK = 50  # Table 1 episodes per sweep cell, batched in one world
STUDIES = ("table1", "formations", "planning", "km")


class MissingPolicyError(FileNotFoundError):
    """A study needs a GPG checkpoint that does not exist (no substitute is used)."""


# ------------------------------------------------------------------------------------------
# Policies
# ------------------------------------------------------------------------------------------


def policy_path(setting: str = DEFAULT_POLICY, root: str | os.PathLike[str] = POLICY_DIR
                ) -> Path:
    """``assets/policies/<setting>/policy.pt`` (setting like "single_integrator_10")."""
    return Path(root) / setting / "policy.pt"


def require_policy(path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    if not path.is_file():
        raise MissingPolicyError(
            f"GPG policy checkpoint {path} does not exist. Train it first (e.g. "
            f"`gpg-mujoco train train/{path.parent.name}.toml --out {path.parent}`) or pass "
            f"--policy PATH; the studies never substitute another method for GPG.")
    return path


def _policy_sensing(ckpt: dict[str, Any]) -> dict[str, Any]:
    meta = ckpt.get("metadata") or {}
    task = meta.get("task")
    if task:
        return sensing_of(meta) | {"dynamics": trained_world(meta).dynamics}
    layout = meta.get("observation_layout") or {}
    return {k: layout[k] for k in ("sense_robots", "sense_goals", "sense_obstacles")
            if k in layout}


def load_gpg(path: str | os.PathLike[str], config: WorldConfig
             ) -> tuple[torch.nn.Module, WorldConfig, dict[str, Any]]:
    """Load a GPG checkpoint for evaluation on `config`.

    The policy's sensing (M robots/goals, degree, range, clip) is copied from its training
    task into `config`, so a policy trained on 10 robots runs unchanged on 30 or 1000. Returns
    (policy in eval mode, the evaluation config, checkpoint).
    """
    from gpg_mujoco.gpg.policy import load_policy
    from gpg_mujoco.sim.observation import ObservationLayout

    path = require_policy(path)
    _, ckpt = load_policy(path)
    sensing = _policy_sensing(ckpt)
    dyn = sensing.pop("dynamics", config.dynamics)
    if dyn != config.dynamics:
        raise ValueError(f"{path} was trained with dynamics {dyn!r} but the study task uses "
                         f"{config.dynamics!r}")
    sensing = {k: v for k, v in sensing.items() if hasattr(config, k)}
    if "sense_robots" in sensing:
        sensing["sense_robots"] = min(sensing["sense_robots"], config.n_robots - 1)
    if "degree" in sensing:
        sensing["degree"] = min(sensing["degree"], config.n_robots - 1)
    cfg = config.replace(**sensing)
    policy, ckpt = load_policy(path, expected_layout=ObservationLayout.from_config(cfg).to_dict())
    policy.eval()
    return policy, cfg, ckpt


# ------------------------------------------------------------------------------------------
# Small helpers
# ------------------------------------------------------------------------------------------


def _fmt(s: dict[str, Any], digits: int = 2) -> str:
    if not s["n"]:
        return "n/a"
    lo, hi = s["ci95"]
    return f"{s['mean']:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _header(title: str, quick: bool) -> list[str]:
    return [f"# {title}", "",
            f"Generated by `python -m gpg_mujoco.studies.paper{' --quick' if quick else ''}` "
            f"({code_version()}, {time.strftime('%Y-%m-%d %H:%M')}, {platform.node()}).", ""]


def _write(out: Path, name: str, md: list[str], data: dict[str, Any]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.md").write_text("\n".join(md) + "\n")
    (out / f"{name}.json").write_text(json.dumps(data, indent=1, default=_json_default))


def _json_default(o: Any) -> Any:
    if isinstance(o, np.integer | np.floating | np.bool_):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


LABELS = {"capt": "CAPT", "gpg": "GPG", "gpg_vo": "GPG+VO"}


def _method_controller(method: str, policy: torch.nn.Module | None, vo: dict[str, Any]
                       ) -> Controller:
    """The studies' methods: CAPT, and the GPG policy alone or behind the VO layer."""
    if method not in LABELS:
        raise ValueError(f"unknown method {method!r}; choose from {', '.join(LABELS)}")
    return make_controller(method, policy, vo=vo if method == "gpg_vo" else None)

# ------------------------------------------------------------------------------------------
# Sweep cells: plain parameters in, one JSON record out (see gpg_mujoco.sweep)
# ------------------------------------------------------------------------------------------

_GPG_CACHE: dict[tuple[str, str], tuple[torch.nn.Module, WorldConfig]] = {}


def _cached_gpg(path: str, config: WorldConfig) -> tuple[torch.nn.Module, WorldConfig]:
    """`load_gpg` once per process and (checkpoint, config): cells carry a path, not weights."""
    key = (path, repr(config))
    if key not in _GPG_CACHE:
        _GPG_CACHE[key] = load_gpg(path, config)[:2]
    return _GPG_CACHE[key]


def file_digest(path: str | os.PathLike[str]) -> str:
    """First 16 hex digits of the file's sha256: a retrained checkpoint is a new sweep cell."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _policy_fields(path: Path) -> dict[str, str]:
    return {"policy": str(path), "policy_sha": file_digest(path)}


def table1_cell(cell: dict[str, Any]) -> dict[str, Any]:
    """Episodes first ... first + episodes - 1 of one (method, circle spacing), batched in one
    world: episodes never share physics, so the records are those of one run per episode."""
    method = cell["method"]
    cfg0 = load_task("disks/line_to_circle", n_robots=cell["n_robots"],
                     episode_steps=cell["episode_steps"])
    policy = None
    if method != "capt":
        policy, cfg0 = _cached_gpg(cell["policy"], cfg0)
    ctrl = _method_controller(method, policy, cell.get("vo") or {})
    recs = rollout(ctrl, table1_config(cfg0, cell["spacing"]), episodes=cell["episodes"],
                   seed=cell["seed"], batch_size=cell["episodes"], method=method,
                   task="disks/line_to_circle", first_episode=cell["first"])
    return {"records": recs}


def table1_config(config: WorldConfig, spacing: float) -> WorldConfig:
    """Table 1's layout: the task's circle at goal `spacing`, turned by a uniform random angle
    per episode. Goals are unlabeled, so that is a uniform phase in [0, 2 pi / N)."""
    g = config.goals
    goals = FormationSpec.from_dict({**dict(g.params), "name": g.name, "center": list(g.center),
                                     "scale": g.scale, "spacing": spacing, "rotate": True})
    return config.replace(goals=goals)


def formations_cell(cell: dict[str, Any]) -> dict[str, Any]:
    """All `runs` episodes of one (formation, N, method), batched in one world as before, so
    the layouts (drawn together from the seed) and numbers match the unswept study."""
    method = cell["method"]
    c = formation_config(cell["n_robots"], cell["gap"])
    policy = None
    if method != "capt":
        policy, c = _cached_gpg(cell["policy"], c)
    ctrl = _method_controller(method, policy, {})
    recs = rollout(ctrl, c, episodes=cell["runs"], seed=cell["seed"], batch_size=cell["runs"],
                   method=method, task=cell["formation"])
    return {"records": recs, "episode_s": c.episode_steps * c.control_timestep}


# ------------------------------------------------------------------------------------------
# Table 1: line to circle, 30 robots, R1 < R2 < R3
# ------------------------------------------------------------------------------------------


def table1_study(out: str | os.PathLike[str], *, runs: int = 20, n_robots: int = 30,
                 spacings: Sequence[float] = (0.6, 0.8, 1.0),
                 methods: Sequence[str] = ("capt", "gpg", "gpg_vo"),
                 policy: str | os.PathLike[str] | None = None, episode_steps: int = 1000,
                 seed: int = 2024, vo: dict[str, Any] | None = None, quick: bool = False,
                 progress: bool = True, backend: str = "inprocess") -> dict[str, Any]:
    """The paper's Table 1 on `disks/line_to_circle` (see the module docstring).

    Run k is episode k of `seed` (its own circle phase), the same for every method. One sweep
    cell per (circle size, method, chunk of TABLE1_CHUNK runs); finished cells are kept in
    ``<out>/table1_cells.jsonl``, so a re-run with the same `out` evaluates only the rest.
    """
    out = Path(out)
    vo = dict(vo or {"horizon": 1.0, "radius_margin": 0.1})
    ppath = Path(policy) if policy else policy_path(TABLE1_POLICY)
    base_cfg = load_task("disks/line_to_circle", n_robots=n_robots, episode_steps=episode_steps)
    uses_gpg = any(m != "capt" for m in methods)
    if uses_gpg:
        load_gpg(ppath, base_cfg)  # fail now, naming the file, not inside a worker
    common = {"study": "table1", "n_robots": n_robots, "episode_steps": episode_steps,
              "seed": seed, "code": code_version()}
    gpg_fields = _policy_fields(ppath) if uses_gpg else {}
    cells = [{**common, "method": method, "spacing": float(spacing), "first": first,
              "episodes": min(TABLE1_CHUNK, runs - first),
              **(gpg_fields if method != "capt" else {}),
              **({"vo": vo} if method == "gpg_vo" else {})}
             for spacing in spacings for method in methods
             for first in range(0, runs, TABLE1_CHUNK)]
    chunks = run_sweep(cells, table1_cell, out / "table1_cells.jsonl", backend=backend,
                       progress=progress, desc="table1")
    recs = iter([r for chunk in chunks for r in chunk["records"]])
    results: dict[str, Any] = {}
    for r_idx, spacing in enumerate(spacings):
        row: dict[str, Any] = {"goal_spacing": spacing,
                               "circle_radius": spacing / (2 * math.sin(math.pi / n_robots))}
        for method in methods:
            records = [next(recs) for _ in range(runs)]
            interventions = [r["interventions"] for r in records] if method == "gpg_vo" else []
            t = [r["time_to_goals"] for r in records]
            row[method] = {
                "time_to_goals": mean_ci(t),
                "never_covered": int(sum(not math.isfinite(x) for x in t)),
                "collisions": mean_ci([r["collisions"] for r in records]),
                "final_coverage": mean_ci([r["coverage"] for r in records]),
                "coverage_success": sum(r["coverage_success"] for r in records) / runs,
                "strict_success": sum(r["strict_success"] for r in records) / runs,
                "interventions": mean_ci(interventions) if interventions else None,
                "records": records,
            }
        results[f"R{r_idx + 1}"] = row
    data = {"study": "table1", "n_robots": n_robots, "runs": runs, "methods": list(methods),
            "policy": str(ppath) if uses_gpg else None,
            "episode_steps": episode_steps, "control_timestep": base_cfg.control_timestep,
            "vo": vo, "seed": seed, "quick": quick, "rows": results,
            "code_version": code_version()}
    md = _header("Table 1: line to circle", quick)
    split = "test split" if seed == TEST_SEED else "validation: not the test seed"
    md += [f"{n_robots} robots, `disks/line_to_circle`, {runs} runs per cell, seed {seed} "
           f"({split}; run k is episode k of the seed: the runs differ "
           f"by the goal circle's phase, uniform in [0, 2 pi/{n_robots})). T: time until every "
           f"goal is covered (s, mean [95% interval], runs that never covered all goals "
           f"excluded and counted in 'never'); C: collision onsets per run (robot-robot + "
           f"robot-obstacle); cov: mean fraction of goals covered at the end. Episodes last "
           f"{episode_steps * base_cfg.control_timestep:g} s.",
           ""]
    if uses_gpg:
        md += [f"GPG policy: `{ppath}` (deterministic mean action); GPG+VO: the same policy "
               f"under `VOSafetyLayer({', '.join(f'{k}={v}' for k, v in vo.items())})`.", ""]
    head = "| | circle radius (m) |"
    sep = "|---|---|"
    for m in methods:
        head += f" {LABELS[m]} T (s) | never | {LABELS[m]} C | cov |"
        sep += "---|---|---|---|"
    md += [head, sep]
    for key, row in results.items():
        line = f"| {key} | {row['circle_radius']:.2f} |"
        for m in methods:
            c = row[m]
            line += (f" {_fmt(c['time_to_goals'])} | {c['never_covered']}/{runs} | "
                     f"{_fmt(c['collisions'])} | {c['final_coverage']['mean']:.2f} |")
        md.append(line)
    if "gpg_vo" in methods:
        md += ["", "GPG+VO interventions per run (robot-steps overridden): " + ", ".join(
            f"{k} {_fmt(r['gpg_vo']['interventions'], 0)}" for k, r in results.items())]
    _write(out, "table1", md, data)
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    x = np.arange(len(results))
    w = 0.8 / len(methods)
    for i, m in enumerate(methods):
        for ax, key in zip(axes, ("time_to_goals", "collisions"), strict=True):
            s = [r[m][key] for r in results.values()]
            mean = np.array([v["mean"] for v in s])
            err = np.array([[v["mean"] - v["ci95"][0], v["ci95"][1] - v["mean"]] for v in s]).T
            ax.bar(x + (i - (len(methods) - 1) / 2) * w, mean, w, yerr=err, capsize=3,
                   label=LABELS[m])
    for ax, lab in zip(axes, ("time to goals (s)", "collisions per run"), strict=True):
        ax.set_xticks(x, list(results))
        ax.set_ylabel(lab)
        ax.legend()
    fig.suptitle(f"Line to circle, {n_robots} robots, {runs} runs (95% intervals)")
    fig.tight_layout()
    fig.savefig(out / "table1.png", dpi=120)
    plt.close(fig)
    return data


# ------------------------------------------------------------------------------------------
# Formations F1 < F2 < F3: time to goals vs N
# ------------------------------------------------------------------------------------------


def formation_config(n: int, gap: float, base: WorldConfig | None = None) -> WorldConfig:
    """Robots start uniformly in a square (density 0.5, CAPT-safe spacing 2.97 R); the goals
    form a grid (0.6 m spacing) whose near edge is `gap` metres beyond the start square."""
    from gpg_mujoco.sim.formations import sample_formation

    cfg = base or load_task("disks/block_to_grid", n_robots=n)
    cfg = cfg.replace(n_robots=n, min_start_separation=2 * math.sqrt(2) * cfg.robot_radius
                      * 1.05)
    side = cfg.default_scale
    grid = FormationSpec(name="grid", params={"spacing": 0.6})
    g = sample_formation(grid, n, rng=np.random.default_rng(0),
                         min_separation=cfg.goal_separation, default_scale=side)
    (x0, y0), (x1, y1) = g.min(axis=0), g.max(axis=0)
    y_goal = side / 2 + gap + (y1 - y0) / 2
    far = math.hypot(side / 2 + (x1 - x0) / 2, side / 2 + y_goal + (y1 - y0) / 2)
    steps = math.ceil((20.0 + 2.0 * far / cfg.max_speed) / cfg.control_timestep)
    return cfg.replace(starts=FormationSpec(name="random", scale=side),
                       goals=FormationSpec(name="grid", center=(-(x0 + x1) / 2, y_goal
                                                                - (y0 + y1) / 2),
                                           params={"spacing": 0.6}),
                       episode_steps=steps)


def formations_study(out: str | os.PathLike[str], *, ns: Sequence[int] = (10, 20, 50, 100),
                     gaps: Sequence[float] = (2.0, 5.0, 10.0), runs: int = 10,
                     methods: Sequence[str] = ("capt", "gpg"),
                     policy: str | os.PathLike[str] | None = None, seed: int = 7,
                     quick: bool = False, progress: bool = True,
                     backend: str = "inprocess") -> dict[str, Any]:
    """Time to goals vs N for formations F1 < F2 < F3, CAPT vs GPG.

    One sweep cell per (formation, N, method) holding all `runs` episodes (see
    `formations_cell`); finished cells are kept in ``<out>/formations_cells.jsonl``.
    """
    out = Path(out)
    ppath = Path(policy) if policy else policy_path()
    gpg_fields = _policy_fields(require_policy(ppath)) if any(
        m != "capt" for m in methods) else {}
    grid = [(f"F{f_idx + 1}", gap, n, method) for f_idx, gap in enumerate(gaps) for n in ns
            for method in methods]
    cells = [{"study": "formations", "formation": name, "gap": float(gap), "n_robots": n,
              "method": method, "runs": runs, "seed": seed, "code": code_version(),
              **(gpg_fields if method != "capt" else {})} for name, gap, n, method in grid]
    results = run_sweep(cells, formations_cell, out / "formations_cells.jsonl",
                        backend=backend, progress=progress, desc="formations")
    rows: list[dict[str, Any]] = []
    for (name, gap, n, method), res in zip(grid, results, strict=True):
        s = summarize(res["records"])
        rows.append({"formation": name, "gap": gap, "n_robots": n, "method": method,
                     "time_to_goals": s["time_to_goals"],
                     "never_covered": s["time_to_goals"]["never_covered"],
                     "collisions": s["collisions"], "final_coverage": s["coverage"],
                     "strict_success": s["strict_success"], "episode_s": res["episode_s"]})
    data = {"study": "formations", "ns": list(ns), "gaps": list(gaps), "runs": runs,
            "methods": list(methods), "seed": seed, "quick": quick, "rows": rows,
            "policy": str(ppath) if any(m != "capt" for m in methods) else None,
            "code_version": code_version()}
    md = _header("Time to goals for formations F1 < F2 < F3", quick)
    md += [f"Robots start uniformly in a square (density 0.5 robots/m^2, starts >= 2.97 R "
           f"apart); goals form a 0.6 m grid whose near edge is {', '.join(f'{g:g}' for g in gaps)}"
           f" m beyond the start square for F1, F2, F3. {runs} runs per cell (random starts), "
           f"T = time until every goal is covered, s, mean [95% interval] over runs that covered"
           f" all goals; 'never' counts the others; cov = mean fraction of goals covered at the "
           f"end; collisions = contact onsets per run.", ""]
    if data["policy"]:
        md += [f"GPG policy: `{ppath}`.", ""]
    md += ["| formation | N | method | T (s) | never | collisions | cov |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['formation']} | {r['n_robots']} | {LABELS[r['method']]} | "
                  f"{_fmt(r['time_to_goals'])} | {r['never_covered']}/{runs} | "
                  f"{_fmt(r['collisions'])} | {r['final_coverage']['mean']:.2f} |")
    _write(out, "formations", md, data)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    styles = {"capt": "-", "gpg": "--", "gpg_vo": ":"}
    for f_idx in range(len(gaps)):
        for m in methods:
            sel = [r for r in rows if r["formation"] == f"F{f_idx + 1}" and r["method"] == m]
            mean = [r["time_to_goals"]["mean"] for r in sel]
            ax.plot([r["n_robots"] for r in sel], mean, styles.get(m, "-"), marker="o",
                    color=f"C{f_idx}", label=f"{LABELS[m]} F{f_idx + 1}")
    ax.set_xlabel("number of robots")
    ax.set_ylabel("time to goals (s)")
    ax.set_xscale("log")
    ax.legend(fontsize=8, ncol=2)
    ax.set_title(f"Formations F1<F2<F3, {runs} runs each")
    fig.tight_layout()
    fig.savefig(out / "formations.png", dpi=120)
    plt.close(fig)
    return data


# ------------------------------------------------------------------------------------------
# Planning time vs N
# ------------------------------------------------------------------------------------------


def _best_time(fn: Callable[[], Any], repeats: int, budget: float) -> float:
    best = math.inf
    start = time.perf_counter()
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
        if i and time.perf_counter() - start > budget:
            break
    return best


def planning_instance(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, WorldConfig]:
    """Random starts and goals at density 0.5, each pairwise > 2 sqrt(2) R apart."""
    from gpg_mujoco.sim.formations import sample_formation

    cfg = load_task("disks/random_swarm", n_robots=n)
    rng = np.random.default_rng(seed)
    sep = 2 * math.sqrt(2) * cfg.robot_radius * 1.05
    side = cfg.default_scale
    starts = sample_formation(FormationSpec("random", scale=side), n, rng=rng,
                              min_separation=sep, default_scale=side)
    goals = sample_formation(FormationSpec("random", scale=side), n, rng=rng,
                             min_separation=sep, default_scale=side)
    return starts, goals, cfg


def time_capt(starts: np.ndarray, goals: np.ndarray, v_max: float, solver: str = "scipy",
              repeats: int = 3, budget: float = 5.0) -> float:
    """Seconds for CAPT: squared-distance assignment + shared-time plan (best of repeats)."""
    def capt() -> None:
        phi = assign(starts, goals, solver=solver)
        make_plan(starts, goals[phi], v_max=v_max, assignment=phi)

    return _best_time(capt, repeats, budget)


def time_gpg(policy: torch.nn.Module, cfg: WorldConfig, starts: np.ndarray, goals: np.ndarray,
             repeats: int = 5, budget: float = 5.0) -> dict[str, float]:
    """Seconds for one GPG decision of all robots: sensing + graph + forward, and forward."""
    from gpg_mujoco.sim.observation import DENSE_MAX, PointIndex, neighbourhoods, observe

    pos, gl = starts[None], goals[None]
    vel = np.zeros_like(pos)
    obst = np.zeros((1, 0, 2))
    big = starts.shape[0] > DENSE_MAX

    def sense() -> dict[str, np.ndarray]:
        nb = neighbourhoods(cfg, pos, gl, obst, [PointIndex(goals)] if big else None,
                            velocities=vel)
        return observe(cfg, pos, vel, gl, obst, nb)

    obs = sense()
    feats, graph = torch.from_numpy(obs["features"]), torch.from_numpy(obs["graph"])

    def forward() -> None:
        policy.act(feats, graph, deterministic=True)

    def decision() -> None:
        o = sense()
        policy.act(torch.from_numpy(o["features"]), torch.from_numpy(o["graph"]),
                   deterministic=True)

    return {"gpg_forward": _best_time(forward, repeats, budget),
            "gpg_decision": _best_time(decision, repeats, budget)}


def planning_times(ns: Sequence[int], policy: torch.nn.Module | None = None,
                   policy_cfg: Callable[[WorldConfig], WorldConfig] | None = None,
                   solvers: Sequence[str] = ("scipy",), repeats: int = 3,
                   budget: float = 5.0, capt_max_n: int | None = None,
                   progress: bool = True) -> list[dict[str, Any]]:
    """Seconds to plan for N robots (best of `repeats`, fewer when slow), one row per N.

    capt_<solver>: squared-distance cost matrix + optimal assignment + shared-time plan.
    gpg_decision: kNN sensing + graph + one policy forward for all N robots (one thread).
    gpg_forward: the policy forward alone.
    """
    rows = []
    for n in tqdm(ns, desc="planning time", disable=not progress):
        starts, goals, cfg = planning_instance(n)
        row: dict[str, Any] = {"n_robots": n}
        for solver in solvers:
            if capt_max_n is None or n <= capt_max_n:
                row[f"capt_{solver}"] = time_capt(starts, goals, cfg.max_speed, solver,
                                                  1 if n >= 3000 else repeats, budget)
        if policy is not None:
            c = policy_cfg(cfg) if policy_cfg else cfg
            row.update(time_gpg(policy, c, starts, goals, max(repeats, 5), budget))
        rows.append(row)
    return rows


def planning_study(out: str | os.PathLike[str], *,
                   ns: Sequence[int] = (10, 30, 100, 300, 1000, 3000, 10000),
                   methods: Sequence[str] = ("capt", "gpg"),
                   policy: str | os.PathLike[str] | None = None,
                   solvers: Sequence[str] = ("scipy",), repeats: int = 3,
                   capt_max_n: int | None = None, quick: bool = False,
                   progress: bool = True) -> dict[str, Any]:
    """Planning time vs N (see `planning_times`).

    Always in-process, one thread, one measurement at a time: it measures wall time, and
    timings taken on shared or different machines (a Ray sweep) would not be comparable.
    """
    out = Path(out)
    torch.set_num_threads(1)
    ppath = Path(policy) if policy else policy_path()
    pol, to_cfg = None, None
    if "gpg" in methods:
        probe = load_task("disks/random_swarm", n_robots=10)
        pol, _, _ = load_gpg(ppath, probe)

        def to_cfg(c: WorldConfig) -> WorldConfig:
            return load_gpg(ppath, c)[1]

    rows = planning_times(ns, pol, to_cfg, solvers if "capt" in methods else (), repeats,
                          capt_max_n=capt_max_n, progress=progress)
    data = {"study": "planning", "ns": list(ns), "solvers": list(solvers), "rows": rows,
            "policy": str(ppath) if pol is not None else None, "quick": quick,
            "threads": 1, "machine": platform.processor() or platform.machine(),
            "code_version": code_version()}
    cols = [k for k in ("capt_scipy", "capt_lap", "gpg_decision", "gpg_forward")
            if any(k in r for r in rows)]
    md = _header("Planning time vs number of robots", quick)
    md += ["Seconds on one CPU thread (best of a few repeats). CAPT: squared-distance cost "
           "matrix + optimal assignment + shared-time plan, centralised. GPG decision: each "
           "robot's kNN sensing + the communication graph + one policy forward for all N "
           "robots (on robots this is distributed, so per robot it is O(1)); GPG forward: "
           "the forward alone. Instances: random starts/goals at density 0.5.", ""]
    if pol is not None:
        md += [f"GPG policy: `{ppath}`.", ""]
    md += ["| N | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for r in rows:
        md.append(f"| {r['n_robots']} | " + " | ".join(
            f"{r[c]:.3g}" if c in r else "-" for c in cols) + " |")
    _write(out, "planning_time", md, data)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for c in cols:
        pts = [(r["n_robots"], r[c]) for r in rows if c in r]
        ax.loglog(*zip(*pts, strict=True), marker="o", label=c)
    ax.set_xlabel("number of robots N")
    ax.set_ylabel("planning time (s)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "planning_time.png", dpi=120)
    plt.close(fig)
    return data


# ------------------------------------------------------------------------------------------
# Success vs K and M
# ------------------------------------------------------------------------------------------


def find_checkpoints(spec: str | os.PathLike[str]) -> list[Path]:
    """A folder (every policy.pt below it) or a glob pattern."""
    p = Path(spec)
    paths = sorted(p.rglob("policy.pt")) if p.is_dir() else sorted(
        Path(x) for x in glob.glob(str(spec), recursive=True))
    if not paths:
        raise MissingPolicyError(
            f"no policy checkpoints match {spec!s}; the K/M study needs one trained policy "
            f"per K (filter taps) and per M (sensed robots); give a folder or a glob")
    return paths


def km_cell(cell: dict[str, Any]) -> dict[str, Any]:
    """Evaluate one checkpoint (`cell["path"]`) on its training task: one K/M training run."""
    from gpg_mujoco.gpg.policy import load_policy

    path, task, episodes = Path(cell["path"]), cell["task"], cell["episodes"]
    _, ckpt = load_policy(path)
    meta = ckpt.get("metadata") or {}
    t = task or meta.get("task")
    if not t:
        raise ValueError(f"{path}: checkpoint stores no task; pass --task")
    cfg = load_task(t, **dict(meta.get("task_overrides") or {}))
    policy, cfg, _ = load_gpg(path, cfg)
    s = summarize(rollout(policy_controller(policy), cfg, episodes, cell["seed"],
                          batch_size=min(50, episodes), method="gpg", task=t))
    spec = meta.get("spec") or {}
    train_seed = spec.get("seed") if isinstance(spec, dict) else None
    return {"path": str(path), "task": t, "n_robots": cfg.n_robots,
            "K": int(ckpt["policy_config"].get("taps", 1)),
            "M": int(getattr(cfg, cell["m_field"])), "sense_robots": cfg.sense_robots,
            "sense_goals": cfg.sense_goals, "train_seed": train_seed,
            "strict_success": s["strict_success"]["mean"],
            "coverage_success": s["coverage_success"]["mean"],
            "collisions": s["collisions"]["mean"], "episodes": episodes}


def km_study(out: str | os.PathLike[str], checkpoints: str | os.PathLike[str], *,
             episodes: int = 100, seed: int = 12345, task: str | None = None,
             m_field: str = "sense_robots", quick: bool = False, progress: bool = True,
             backend: str = "inprocess") -> dict[str, Any]:
    """Evaluate every checkpoint on its training task; success vs K and vs M.

    K is the policy's filter taps; M is `m_field` of its sensing ("sense_robots", or
    "sense_goals" when the sweep varied the sensed goals). One sweep cell per checkpoint
    (`km_cell`), kept in ``<out>/km_cells.jsonl``.
    """
    out = Path(out)
    paths = find_checkpoints(checkpoints)
    cells = [{"study": "km", "path": str(p), "policy_sha": file_digest(p), "task": task,
              "m_field": m_field, "episodes": episodes, "seed": seed, "code": code_version()}
             for p in paths]
    runs = run_sweep(cells, km_cell, out / "km_cells.jsonl", backend=backend,
                     progress=progress, desc="K/M checkpoints")

    def group(key: str) -> list[dict[str, Any]]:
        out_rows = []
        for v in sorted({r[key] for r in runs}):
            sel = [r for r in runs if r[key] == v]
            k = round(sum(r["strict_success"] * r["episodes"] for r in sel))
            n = sum(r["episodes"] for r in sel)
            out_rows.append({key: v, "training_runs": len(sel),
                             "success": k / n, "ci95": list(wilson(k, n)),
                             "success_per_run": [r["strict_success"] for r in sel],
                             "others": sorted({r["K" if key == "M" else "M"] for r in sel})})
        return out_rows

    by_k, by_m = group("K"), group("M")
    data = {"study": "km", "checkpoints": str(checkpoints), "training_runs": len(runs),
            "m_field": m_field,
            "runs": runs, "by_K": by_k, "by_M": by_m, "episodes": episodes, "seed": seed,
            "quick": quick, "code_version": code_version()}
    md = _header("Success vs K (filter taps) and M (sensed robots)", quick)
    md += [f"{len(runs)} training run(s) from `{checkpoints}`, each evaluated on its training "
           f"task for {episodes} episodes (seed {seed}); success = all goals covered and no "
           f"collision; 95% Wilson interval over the pooled episodes of the runs at that "
           f"value. 'runs' = number of training runs behind the point. K = filter taps, "
           f"M = `{m_field}`.", ""]
    for key, rows in (("K", by_k), ("M", by_m)):
        other = "M" if key == "K" else "K"
        md += [f"| {key} | runs | success | 95% | per run | {other} values |",
               "|---|---|---|---|---|---|"]
        for r in rows:
            md.append(f"| {r[key]} | {r['training_runs']} | {r['success']:.3f} | "
                      f"[{r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}] | "
                      f"{', '.join(f'{x:.2f}' for x in r['success_per_run'])} | "
                      f"{', '.join(map(str, r['others']))} |")
        md.append("")
    md += ["Training runs:", "", "| checkpoint | task | K | sense_robots | sense_goals | "
           "train seed | success |", "|---|---|---|---|---|---|---|"]
    for r in runs:
        md.append(f"| `{r['path']}` | {r['task']} | {r['K']} | {r['sense_robots']} | "
                  f"{r['sense_goals']} | {r['train_seed']} | {r['strict_success']:.2f} |")
    _write(out, "km", md, data)
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, key, rows in ((axes[0], "K", by_k), (axes[1], "M", by_m)):
        x = [r[key] for r in rows]
        y = np.array([r["success"] for r in rows])
        lo = y - np.array([r["ci95"][0] for r in rows])
        hi = np.array([r["ci95"][1] for r in rows]) - y
        ax.errorbar(x, y, yerr=[lo, hi], marker="o", capsize=3)
        for r in rows:
            ax.annotate(f"{r['training_runs']} run(s)", (r[key], r["success"]), fontsize=7,
                        textcoords="offset points", xytext=(4, 4))
        ax.set_xlabel(key)
        ax.set_ylabel("success rate")
        ax.set_ylim(-0.02, 1.02)
    fig.suptitle(f"Success vs K and M ({len(runs)} training runs)")
    fig.tight_layout()
    fig.savefig(out / "km.png", dpi=120)
    plt.close(fig)
    return data


# ------------------------------------------------------------------------------------------
# CLI
# ------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from gpg_mujoco.cli import int_at_least

    parser.add_argument("--out", default="results/studies", help="results folder")
    parser.add_argument("--quick", action="store_true",
                        help="few runs / small N: checks that every study works")
    parser.add_argument("--study", nargs="+", choices=(*STUDIES, "all"), default=["all"])
    parser.add_argument("--policy", default=None,
                        help=f"GPG checkpoint (default: {policy_path(TABLE1_POLICY)} for "
                             f"table1, {policy_path()} for the others)")
    parser.add_argument("--methods", nargs="+", default=None,
                        choices=("capt", "gpg", "gpg_vo"),
                        help="methods for table1/formations/planning (default: all of "
                             "the study's)")
    parser.add_argument("--runs", type=int_at_least(1), default=None,
                        help="runs per table cell")
    parser.add_argument("--split", choices=("validation", "test"), default="validation",
                        help="table1/formations: 'validation' runs the studies' own seeds "
                             "(the paper-protocol tables), 'test' the test seed "
                             "(gpg_mujoco/protocol.py), for reported numbers")
    parser.add_argument("--checkpoints", default=None,
                        help="K/M study: folder or glob of trained policy.pt files")
    parser.add_argument("--m-field", default="sense_robots",
                        choices=("sense_robots", "sense_goals"),
                        help="K/M study: which sensing count is M")
    parser.add_argument("--solvers", nargs="+", default=["scipy"],
                        help="CAPT assignment solvers to time (scipy, lap)")
    parser.add_argument("--ray", action="store_true",
                        help="run table1/formations/km cells as Ray tasks (RAY_ADDRESS or a "
                             "local Ray; needs pip install .[ray]); the planning-time study "
                             "always runs in-process")
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)
    out = Path(args.out)
    studies = STUDIES if "all" in args.study else tuple(args.study)
    prog = not args.no_progress
    backend = "ray" if getattr(args, "ray", False) else "inprocess"
    failures: dict[str, str] = {}

    def methods(default: Sequence[str]) -> list[str]:
        return [m for m in (args.methods or default) if m in default]

    seeds = {} if getattr(args, "split", "validation") == "validation" else {"seed": TEST_SEED}
    for name in studies:
        try:
            if name == "table1":
                table1_study(out, runs=args.runs or (2 if args.quick else 20),
                             methods=methods(("capt", "gpg", "gpg_vo")), policy=args.policy,
                             episode_steps=600 if args.quick else 1000, quick=args.quick,
                             progress=prog, backend=backend, **seeds)
            elif name == "formations":
                formations_study(out, ns=(10, 20) if args.quick else (10, 20, 50, 100),
                                 runs=args.runs or (2 if args.quick else 10),
                                 methods=methods(("capt", "gpg")), policy=args.policy,
                                 quick=args.quick, progress=prog, backend=backend, **seeds)
            elif name == "planning":
                ns = (10, 100, 1000) if args.quick else (10, 30, 100, 300, 1000, 3000, 10000)
                planning_study(out, ns=ns, methods=methods(("capt", "gpg")),
                               policy=args.policy, solvers=args.solvers, quick=args.quick,
                               progress=prog)
            elif name == "km":
                if args.checkpoints is None:
                    raise MissingPolicyError(
                        "the K/M study needs --checkpoints (a folder or glob of policy.pt "
                        "files trained with different K and M)")
                km_study(out, args.checkpoints, episodes=20 if args.quick else 100,
                         m_field=args.m_field, quick=args.quick, progress=prog,
                         backend=backend)
            print(f"[{name}] wrote {out}/{'planning_time' if name == 'planning' else name}.*")
        except MissingPolicyError as e:
            failures[name] = str(e)
            print(f"[{name}] FAILED: {e}", file=sys.stderr)
    return 2 if failures else 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gpg_mujoco.studies.paper",
                                     description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
