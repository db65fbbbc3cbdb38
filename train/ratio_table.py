"""Transfer records as the #30 table: per formation, N and method, coverage, time to 95 %
coverage as a multiple of CAPT's on the same episode (mean and range over seeds), the mean
path per robot until 95 % coverage as a multiple of CAPT's (a planner slower than CAPT drives
farther or waits: the two ratios tell which; '-' for records written before the evaluation
kept `path_to_95`), and contact onsets per robot. Reads one or more
`gpg-mujoco transfer` output folders (their cells.jsonl).

    python train/ratio_table.py results/transfer_matching_test [more folders] [--label m=name]
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from gpg_mujoco.studies.transfer import POLICY_METHODS

DENSE = {"dense_curve", "dense_polygon"}


def load(folders: list[str], labels: dict[str, str]) -> list[dict]:
    out = []
    for folder in folders:
        for line in (Path(folder) / "cells.jsonl").read_text().splitlines():
            row = json.loads(line)
            rec, cell = row["record"], row["cell"]
            method = cell["method"]
            if cell.get("policy") and method in POLICY_METHODS:
                name = Path(cell["policy"]).parent.name
                method = labels.get(f"{method}:{name}", f"{method} ({name})")
            out.append({**rec, "formation": cell["formation"], "n": cell["n_robots"],
                        "seed": cell["seed"], "method": method})
    return out


def table(rows: list[dict]) -> str:
    capt = {(r["formation"], r["n"], r["seed"]): r for r in rows if r["method"] == "capt"}
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["formation"], r["n"], r["method"])].append(r)
    lines = ["| formation | spacing | N | method | seeds | coverage mean (min) | "
             "time to 95 % / CAPT, mean (range) | path to 95 % / CAPT | "
             "onsets / robot, mean (max) | episodes with no onset |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for (f, n, m), rs in sorted(groups.items(), key=lambda kv: (kv[0][1], kv[0][0], kv[0][2])):
        if m == "capt":
            continue
        cov = [r["coverage"] for r in rs]
        ratios = [r["time_to_95"] / capt[(f, n, r["seed"])]["time_to_95"] for r in rs
                  if (f, n, r["seed"]) in capt and not math.isnan(r["time_to_95"])]
        missed = len(rs) - len(ratios)
        paths = [r["path_to_95"] / capt[(f, n, r["seed"])]["path_to_95"] for r in rs
                 if capt.get((f, n, r["seed"]), {}).get("path_to_95", 0) > 0
                 and r.get("path_to_95", 0) > 0]
        onsets = [r["collisions"] / n for r in rs]
        ratio = "never" if not ratios else (
            f"{np.mean(ratios):.2f} ({min(ratios):.2f}-{max(ratios):.2f})"
            + (f", {missed} never" if missed else ""))
        clean = sum(r["collisions"] == 0 for r in rs)
        lines.append(f"| {f} | {'dense' if f in DENSE else 'default'} | {n} | {m} | {len(rs)} | "
                     f"{np.mean(cov):.3f} ({min(cov):.3f}) | {ratio} | "
                     f"{f'{np.mean(paths):.2f}' if paths else '-'} | "
                     f"{np.mean(onsets):.3f} ({max(onsets):.3f}) | {clean}/{len(rs)} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--label", nargs="*", default=[], metavar="METHOD:POLICY=NAME")
    args = ap.parse_args()
    labels = dict(item.split("=", 1) for item in args.label)
    print(table(load(args.folders, labels)))


if __name__ == "__main__":
    main()
