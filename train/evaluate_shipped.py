"""The final evaluation: every shipped paper-setting policy on the test split.

    python train/evaluate_shipped.py [--episodes 500] [--names single_integrator_5 ...]
    python train/evaluate_shipped.py --summary-only   # the table from the eval.json files
    python train/evaluate_shipped.py --root experiments/pure_policy_gradient/policies

Each policy runs `--episodes` episodes of its training task on the test seeds
(`gpg_mujoco.protocol.TEST_SEED`, read by nothing else), deterministic mean actions, beside
CAPT on the same episodes (the oracle, planned at the same physical limits). Writes
`<root>/<name>/eval.json` (the summaries with 95 % intervals) and `<root>/summary.json`
(one row per policy, with its target and whether it meets it; root: assets/policies),
and prints the markdown table the README quotes. Exactly what it runs per policy:

    gpg-mujoco evaluate --policy <root>/<name> --split test --episodes 500
    gpg-mujoco evaluate --policy <root>/<name> --split test --episodes 500 --method capt
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch
from tqdm import tqdm

from gpg_mujoco.controllers import make_controller
from gpg_mujoco.evaluation import load_task, rollout, summarize
from gpg_mujoco.gpg.policy import load_policy
from gpg_mujoco.protocol import TEST_EPISODES, TEST_SEED
from gpg_mujoco.sim.observation import ObservationLayout

ROOT = Path("assets/policies")   # --root changes it
# Targets of the paper's settings by team size (coverage success, strict success), and of the
# pure policy-gradient recipes (coverage success, 5 robots).
TARGETS = {3: (0.95, 0.85), 5: (0.95, 0.85), 10: (0.90, 0.75)}
PAPER_SETTINGS = ("single_integrator", "point_mass", "obstacles")
PURE_TARGET = 0.90


def shipped() -> list[str]:
    """Policies judged on their own training task (transfer policies have transfer tables)."""
    names = []
    for meta in sorted(ROOT.glob("*/metadata.json")):
        name = meta.parent.name
        if name.rsplit("_", 1)[0] in PAPER_SETTINGS or name.startswith("pure_"):
            names.append(name)
    return names


def target(name: str, n: int) -> dict[str, float] | None:
    if name.startswith("pure_"):
        return {"coverage_success": PURE_TARGET} if n == 5 else None
    if name.rsplit("_", 1)[0] in PAPER_SETTINGS and n in TARGETS:
        cov, strict = TARGETS[n]
        return {"coverage_success": cov, "strict_success": strict}
    return None


def evaluate(name: str, episodes: int) -> dict:
    meta = json.loads((ROOT / name / "metadata.json").read_text())
    config = load_task(meta["task"], **meta["task_overrides"])
    policy, _ = load_policy(ROOT / name / "policy.pt",
                            expected_layout=ObservationLayout.from_config(config).to_dict())
    policy.eval()
    out = {"split": "test", "seed": TEST_SEED, "episodes": episodes, "task": meta["task"],
           "task_overrides": meta["task_overrides"],
           "reproduce": f"gpg-mujoco evaluate --policy {(ROOT / name).as_posix()} --split test "
                        f"--episodes {episodes} [--method capt]"}
    for method in ("gpg", "capt"):
        records = rollout(make_controller(method, policy), config, episodes, TEST_SEED, 50,
                          method=method, task=meta["task"])
        out[method] = summarize(records)
    return out


def row(name: str, ev: dict) -> dict:
    g, c = ev["gpg"], ev["capt"]
    n = g["n_robots"]
    goal = target(name, n)
    meets = None if goal is None else all(g[k]["mean"] >= v for k, v in goal.items())
    return {"name": name, "task": ev["task"], "n_robots": n, "episodes": ev["episodes"],
            "split": "test",
            **{k: {"mean": g[k]["mean"], "ci95": g[k]["ci95"]}
               for k in ("coverage_success", "strict_success", "collisions", "time_to_goals")},
            "capt_time_to_goals": {"mean": c["time_to_goals"]["mean"],
                                   "ci95": c["time_to_goals"]["ci95"]},
            "capt_collisions": c["collisions"]["mean"],
            "target": goal, "meets_target": meets, "code_version": g["code_version"],
            "reproduce": ev["reproduce"]}


def _ci(v: dict, digits: int = 2) -> str:
    if not math.isfinite(v["mean"]):  # no episode got there (time to goals)
        return "-"
    lo, hi = v["ci95"]
    return f"{v['mean']:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def table(rows: list[dict]) -> str:
    lines = ["| policy | N | coverage success | strict success | collisions / ep | "
             "T GPG (s) | T CAPT (s) | target (cov / strict) | met |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        goal = r["target"] or {}
        tgt = " / ".join(f"{goal[k]:.2f}" for k in ("coverage_success", "strict_success")
                         if k in goal) or "-"
        met = {True: "yes", False: "**no**", None: "-"}[r["meets_target"]]
        lines.append(f"| {r['name']} | {r['n_robots']} | {_ci(r['coverage_success'])} | "
                     f"{_ci(r['strict_success'])} | {_ci(r['collisions'])} | "
                     f"{_ci(r['time_to_goals'], 1)} | {_ci(r['capt_time_to_goals'], 1)} | "
                     f"{tgt} | {met} |")
    return "\n".join(lines)


def main() -> None:
    global ROOT
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=TEST_EPISODES)
    ap.add_argument("--names", nargs="+", default=None, help="only these policies")
    ap.add_argument("--root", default=str(ROOT), help="folder of policy folders")
    ap.add_argument("--summary-only", action="store_true",
                    help="evaluate nothing: rebuild summary.json from the eval.json files")
    args = ap.parse_args()
    ROOT = Path(args.root)
    if args.episodes < TEST_EPISODES:
        raise SystemExit(f"evaluate_shipped: --episodes must be >= {TEST_EPISODES} "
                         f"(the protocol's test size), got {args.episodes}")
    torch.set_num_threads(1)
    names = [] if args.summary_only else (args.names or shipped())
    for name in tqdm(names, desc="test split"):
        ev = evaluate(name, args.episodes)
        (ROOT / name / "eval.json").write_text(json.dumps(ev, indent=1))
        meta_path = ROOT / name / "metadata.json"  # results live in eval.json, not here
        meta = json.loads(meta_path.read_text())
        meta.pop("reproduce_eval", None)
        meta["evaluation"] = "eval.json (test split, train/evaluate_shipped.py)"
        meta_path.write_text(json.dumps(meta, indent=1))
    evals = {name: json.loads((ROOT / name / "eval.json").read_text()) for name in shipped()}
    stale = sorted(name for name, ev in evals.items() if ev.get("split") != "test")
    if stale:
        raise SystemExit(f"evaluate_shipped: no test-split eval.json for {stale}; run "
                         f"`python train/evaluate_shipped.py --names {' '.join(stale)}`")
    rows = [row(name, ev) for name, ev in evals.items()]
    (ROOT / "summary.json").write_text(json.dumps(rows, indent=1))
    print(table(rows))


if __name__ == "__main__":
    main()
