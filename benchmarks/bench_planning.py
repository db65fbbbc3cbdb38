"""Planning time vs number of robots: CAPT (centralised) vs one GPG decision for all robots.

For each N (random starts and goals at density 0.5, pairwise > 2 sqrt(2) R apart):
- capt_<solver>: squared-distance cost matrix + optimal assignment + shared-time plan;
- gpg_decision: kNN sensing + communication graph + one policy forward for all N robots;
- gpg_forward: the policy forward alone.
One thread throughout; best of a few repeats (one at N >= 3000). Prints a table, writes JSON.
The same loop backs `python -m gpg_mujoco.studies.paper --study planning` (plus its plot).

    python benchmarks/bench_planning.py [--quick] [--policy PATH] [--capt-only]
        [--solvers scipy lap] [--ns 10 100 1000] [--json results/bench_planning.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

from gpg_mujoco.evaluation import code_version, load_task  # noqa: E402
from gpg_mujoco.studies.paper import MissingPolicyError, load_gpg, planning_times, policy_path  # noqa: E402

FULL = [10, 30, 100, 300, 1000, 3000, 10000]
QUICK = [10, 100, 1000]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help=f"N in {QUICK}")
    p.add_argument("--ns", type=int, nargs="+", default=None)
    p.add_argument("--policy", default=str(policy_path()))
    p.add_argument("--capt-only", action="store_true", help="time CAPT only (no policy)")
    p.add_argument("--solvers", nargs="+", default=["scipy"])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", default="results/bench_planning.json")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    ns = args.ns or (QUICK if args.quick else FULL)
    policy = to_cfg = None
    if not args.capt_only:
        try:
            policy, _, _ = load_gpg(args.policy, load_task("disks/random_swarm", n_robots=10))
        except MissingPolicyError as e:
            print(f"bench_planning: {e} (use --capt-only to time CAPT alone)", file=sys.stderr)
            return 2

        def to_cfg(c):
            return load_gpg(args.policy, c)[1]

    rows = planning_times(ns, policy, to_cfg, args.solvers, args.repeats)
    cols = [k for k in rows[0] if k != "n_robots"]
    print(f"{'N':>7s} " + " ".join(f"{c:>14s}" for c in cols))
    for r in rows:
        print(f"{r['n_robots']:7d} " + " ".join(
            f"{r[c]:14.3e}" if c in r else f"{'-':>14s}" for c in cols))
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({
        "rows": rows, "policy": None if args.capt_only else args.policy,
        "solvers": args.solvers, "threads": 1, "machine": platform.machine(),
        "python": platform.python_version(), "code_version": code_version()}, indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
