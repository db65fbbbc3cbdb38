"""One large-N control step, broken down: physics / neighbour search + observation / policy.

A control step is what `gpg-mujoco evaluate` does per step: the policy's forward pass on the
current observation, then `DiskWorld.step` (MuJoCo substeps, then the proximity queries that
give contacts, coverage, reward and the next observation and graph). For each N, on
`disks/random_swarm` (density 0.5 robots/m^2) with the shipped transfer policy's sensing:

- physics: `mj_step(nstep=control_substeps)` alone;
- sensing: the rest of `DiskWorld.step` (kNN, contacts, coverage, reward, features, graph);
- policy: one deterministic forward pass for all N robots;
- total: one full control step, timed as a whole (not the sum of the parts).

Each figure is the median over the steps of a rolled-out episode (the policy drives, so robots
move as in a real episode), taken in `--rounds` rounds; the row is the round with the smallest
total, since on a shared machine other tenants only ever add time. `total / physics` is how
far a control step is from MuJoCo's own cost.

Each N runs at every `--threads` K (default 1, 2 and all cores), side by side in one run: K
threads go to the world (`DiskWorld(threads=K)`: its KD-tree queries split over them, contact
counting beside the neighbour search) and to torch's intra-op pool; one episode's physics
stays on one thread (MuJoCo steps one MjData serially). pykdtree's own OpenMP is held at one
thread throughout, so K is the whole budget. `speed-up` is the K = 1 total over the row's. The
trajectory is the same at every K (tests/test_step_identity.py). Also prints the per-robot cost
at N = 10,000 over N = 100 (one thread), the scene compile time (cached on disk for
N >= 2,000) and the peak resident memory.

    python benchmarks/bench_step.py [--ns 100 1000 10000] [--threads 1 2 ...] [--steps 60]
        [--rounds 3] [--json results/bench_step.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from gpg_mujoco.evaluation import code_version, load_task  # noqa: E402
from gpg_mujoco.gpg.policy import load_policy  # noqa: E402
from gpg_mujoco.sim.world import DiskWorld  # noqa: E402
from gpg_mujoco.studies.transfer import DEFAULT_POLICY as TRANSFER_POLICY  # noqa: E402
from gpg_mujoco.tasks import sensing_of  # noqa: E402

DEFAULT_POLICY = f"{TRANSFER_POLICY}/policy.pt"
TARGETS_MS = {1000: 5.0, 10000: 60.0}


def bench(n: int, policy_path: str, steps: int, warmup: int, rounds: int, threads: int
          ) -> dict:
    best = None
    for _ in range(rounds):
        r = bench_round(n, policy_path, steps, warmup, threads)
        if best is None or r["total_ms"] < best["total_ms"]:
            best = r
    return {**best, "rounds": rounds}


def bench_round(n: int, policy_path: str, steps: int, warmup: int, threads: int) -> dict:
    policy, ckpt = load_policy(policy_path)
    policy.eval()
    torch.set_num_threads(threads)
    cfg = load_task("disks/random_swarm", n_robots=n, **sensing_of(ckpt["metadata"]))
    t0 = time.perf_counter()
    world = DiskWorld(cfg, batch_size=1, seed=0, threads=threads)
    compile_s = time.perf_counter() - t0
    obs = world.reset()
    t_phys, t_sense, t_pol, t_total = [], [], [], []
    with torch.inference_mode():
        for i in range(warmup + steps):
            start = time.perf_counter()
            feats, graph = torch.from_numpy(obs["features"]), torch.from_numpy(obs["graph"])
            action = policy.act(feats, graph, deterministic=True).numpy().astype(np.float64)
            mid = time.perf_counter()
            obs = world.step(action).observation
            end = time.perf_counter()
            # Physics alone: the same step again from the new state, not committed.
            p0 = time.perf_counter()
            world.simulate()
            p1 = time.perf_counter()
            if i >= warmup:
                t_pol.append(mid - start)
                t_total.append(end - start)
                t_phys.append(p1 - p0)
                t_sense.append(end - mid - (p1 - p0))
    med = {k: 1e3 * float(np.median(v)) for k, v in
           (("physics_ms", t_phys), ("sensing_ms", t_sense), ("policy_ms", t_pol),
            ("total_ms", t_total))}
    return {"n_robots": n, "threads": threads, **med,
            "total_over_physics": med["total_ms"] / med["physics_ms"],
            "us_per_robot": 1e3 * med["total_ms"] / n,
            "compile_s": compile_s, "substeps": cfg.control_substeps,
            "sense_free_goals": cfg.sense_free_goals, "steps": steps,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ns", type=int, nargs="+", default=[100, 1000, 10000])
    p.add_argument("--policy", default=DEFAULT_POLICY)
    p.add_argument("--steps", type=int, default=60, help="timed steps per N")
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--rounds", type=int, default=3, help="rounds per N; the fastest is kept")
    p.add_argument("--threads", type=int, nargs="+", default=None,
                   help="thread counts to run each N at (default: 1, 2 and all cores)")
    p.add_argument("--json", default="results/bench_step.json")
    args = p.parse_args(argv)
    cores = os.cpu_count() or 1
    threads = args.threads or sorted({1, min(2, cores), cores})
    if min(args.ns) < 2 or args.steps < 1 or args.warmup < 0 or args.rounds < 1:
        p.error("--ns must be >= 2, --steps >= 1, --warmup >= 0, --rounds >= 1")
    if min(threads) < 1:
        p.error(f"--threads must be >= 1, got {min(threads)}")
    if 1 not in threads:
        threads = [1, *threads]  # the speed-ups are over one thread
    rows = []
    print(f"{'N':>6} {'K':>3} {'physics ms':>10} {'sensing ms':>10} {'policy ms':>9} "
          f"{'total ms':>9} {'total/phys':>10} {'speed-up':>8} {'target':>7} {'us/robot':>8} "
          f"{'compile s':>9} {'peak MB':>8}")
    for n in args.ns:
        one = None
        for k in threads:
            r = bench(n, args.policy, args.steps, args.warmup, args.rounds, k)
            one = r if k == 1 else one
            r["speed_up"] = one["total_ms"] / r["total_ms"]
            rows.append(r)
            target = TARGETS_MS.get(n)
            mark = "" if target is None else (
                f"{target:>5.0f}{'ok' if r['total_ms'] <= target else '!!'}")
            print(f"{n:>6} {k:>3} {r['physics_ms']:>10.2f} {r['sensing_ms']:>10.2f} "
                  f"{r['policy_ms']:>9.2f} {r['total_ms']:>9.2f} "
                  f"{r['total_over_physics']:>10.2f} {r['speed_up']:>7.2f}x {mark:>7} "
                  f"{r['us_per_robot']:>8.2f} {r['compile_s']:>9.2f} {r['peak_rss_mb']:>8.0f}",
                  flush=True)
    by_n = {r["n_robots"]: r for r in rows if r["threads"] == 1}
    summary = {}
    if 100 in by_n and 10000 in by_n:
        summary["per_robot_cost_10000_over_100"] = (by_n[10000]["us_per_robot"]
                                                    / by_n[100]["us_per_robot"])
        print(f"per-robot cost N=10000 / N=100: {summary['per_robot_cost_10000_over_100']:.2f}")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        "rows": rows, "summary": summary, "policy": args.policy, "threads": threads,
        "mujoco": mujoco.__version__, "machine": platform.processor() or platform.machine(),
        "cores": os.cpu_count(), "code_version": code_version()}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
