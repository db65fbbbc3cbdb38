"""Collect assets/policies/*/metadata.json into assets/policies/summary.json and a table.

    python train/summarize_study.py
"""

from __future__ import annotations

import json
from pathlib import Path

from gpg_mujoco.evaluation import load_task

ROOT = Path("assets/policies")
TARGETS = {3: (0.95, 0.85), 5: (0.95, 0.85), 10: (0.90, 0.75)}
PAPER_SETTINGS = ("single_integrator", "point_mass", "obstacles")  # the targets apply to these
PURE_TARGET = 0.90  # pure recipes (from scratch, no expert): coverage success, 5 robots


def main() -> None:
    rows = []
    for meta_path in sorted(ROOT.glob("*/metadata.json")):
        m = json.loads(meta_path.read_text())
        if "evaluation" not in m:  # transfer policies: judged by their transfer tables
            continue
        ev = m["evaluation"]
        n = load_task(m["task"], **m["task_overrides"]).n_robots
        cov, strict = ev["coverage_success"]["mean"], ev["strict_success"]["mean"]
        paper = m["name"].rsplit("_", 1)[0] in PAPER_SETTINGS
        tc, ts = TARGETS.get(n, (0.0, 0.0))
        meets = bool(cov >= tc and strict >= ts) if paper else None
        if m["name"].startswith("pure_") and n == 5:
            meets = bool(cov >= PURE_TARGET)
        rows.append({
            "name": m["name"], "n_robots": n, "coverage_success": cov,
            "strict_success": strict, "collisions": ev["collisions_per_episode"]["mean"],
            "training_wall_s": round(m["training_wall_s"], 1),
            "meets_target": meets,
            "reproduce_train": m["reproduce_train"], "reproduce_eval": m["reproduce_eval"],
        })
    (ROOT / "summary.json").write_text(json.dumps(rows, indent=1))
    print("| policy | cov. success | strict success | collisions/ep | train wall s | target |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['name']} | {r['coverage_success']:.2f} | {r['strict_success']:.2f} | "
              f"{r['collisions']:.2f} | {r['training_wall_s']:.0f} | {r['meets_target']} |")


if __name__ == "__main__":
    main()
