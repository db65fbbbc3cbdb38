"""Cost of the goal claims (`sim/claims.py`): one claims call for a whole swarm at the start.

The claims run inside the observation at every control step, and they cost most when no
robot is seated yet: every robot solves its neighbourhood. So each row times one call on the
transfer study's first step (its start block below the goals, `studies.transfer.layout`,
validation seed 0) under each claim rule, the rules side by side in one run (the machine is
shared: compare within a row, not across runs). Best of `--repeats`. It also counts the
distinct goals claimed in that call: robots whose neighbourhoods disagree claim the same goal,
which is what the exchanges of claims (`rounds`, over two hops or the whole swarm) remove.
The relay of claims (`reach = "relay"`, `sim/relay.py`) keeps state between steps, so its
row times the call of the step after `RELAY_WARM` steps on the same positions (the claims
of the first steps passed on), and is skipped above the relay's `MAX_ROBOTS`.
`--threads 1 2`: each row once per thread count of the claims' assignments
(`sim.claims.threads`, read from OMP_NUM_THREADS at every call), side by side; the claims are
the same in every one.

    python benchmarks/bench_claims.py [--ns 100 1000 10000] [--formations random curve]
        [--threads 1] [--repeats 3] [--json results/bench_claims.json]

(N = 10,000 runs once: one call there takes seconds.)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from gpg_mujoco.evaluation import code_version  # noqa: E402
from gpg_mujoco.sim.claims import claims  # noqa: E402
from gpg_mujoco.sim.relay import MAX_ROBOTS, ClaimRelay  # noqa: E402
from gpg_mujoco.studies.transfer import FORMATIONS, base_config, layout  # noqa: E402

K = 32  # the shipped claims policy's goal_claims: its 32 nearest free goals and movers
RULES = {  # name: (cost, hand_off in m, rounds, reach)
    "greedy": ("greedy", 0.0, 1, "two_hops"),
    "squared": ("squared", 0.0, 1, "two_hops"),
    "squared_hand": ("squared", 0.5, 1, "two_hops"),
    "squared_hand_rounds2": ("squared", 0.5, 2, "two_hops"),  # transfer_free_goals_claims
    "squared_hand_rounds3": ("squared", 0.5, 3, "two_hops"),
    "squared_hand_rounds2_swarm": ("squared", 0.5, 2, "swarm"),
    "squared_hand_rounds2_relay": ("squared", 0.5, 2, "relay"),
}
RELAY_WARM = 4


def time_rules(formation: str, n: int, repeats: int, threads: int
               ) -> dict[str, dict[str, float]]:
    """Per rule: seconds per claims call on the first step of one transfer episode in
    `threads` threads, and the number of distinct goals claimed."""
    config = base_config(formation, n, None)
    goals, starts = layout(formation, n, 0, config)
    os.environ["OMP_NUM_THREADS"] = str(threads)   # what sim.claims.threads() reads
    row = {}
    for name, (cost, hand_off, rounds, reach) in RULES.items():
        if reach == "relay" and n > MAX_ROBOTS:
            continue
        kw = {"cost": cost, "hand_off": hand_off, "clearance": 2 * config.robot_radius,
              "rounds": rounds, "reach": reach}
        best = np.inf
        for _ in range(repeats):
            state = {}
            if reach == "relay":
                state["relay"] = ClaimRelay(n)
                for step in range(RELAY_WARM):
                    claims(starts, goals, config.goal_radius, K, K, step=step, **state, **kw)
                state["step"] = RELAY_WARM
            t = time.perf_counter()
            mine = claims(starts, goals, config.goal_radius, K, K, **state, **kw)
            best = min(best, time.perf_counter() - t)
        row[name] = {"seconds": best, "distinct_goals": int(len(np.unique(mine[mine >= 0])))}
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ns", type=int, nargs="+", default=[100, 1000, 10000])
    p.add_argument("--formations", nargs="+", default=["random", "curve"],
                   choices=sorted(FORMATIONS))
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, nargs="+", default=[1])
    p.add_argument("--json", default="results/bench_claims.json")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    if min(args.ns) < 2:
        p.error(f"--ns must be >= 2 robots, got {min(args.ns)}")
    if min(args.threads) < 1:
        p.error(f"--threads must be >= 1, got {min(args.threads)}")
    rows = []
    print("seconds per call / distinct goals claimed")
    print(f"{'formation':>14s} {'N':>6s} {'threads':>7s} "
          + " ".join(f"{r:>21s}" for r in RULES))
    for formation in args.formations:
        for n in args.ns:
            for threads in args.threads:
                row = time_rules(formation, n, 1 if n >= 10000 else args.repeats, threads)
                rows.append({"formation": formation, "n_robots": n, "threads": threads, **row})
                print(f"{formation:>14s} {n:6d} {threads:7d} " + " ".join(
                    f"{row[r]['seconds']:12.3e} / {row[r]['distinct_goals']:6d}" if r in row
                    else f"{'-':>21s}" for r in RULES), flush=True)
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({
        "rows": rows, "goal_claims": K, "rules": {k: list(v) for k, v in RULES.items()},
        "cpus": os.cpu_count(), "machine": platform.machine(), "python": platform.python_version(),
        "code_version": code_version()}, indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
