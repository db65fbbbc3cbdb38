"""Sweep throughput in-process vs Ray on this machine, and a measured 100-node estimate.

    .venv/bin/python benchmarks/bench_sweep.py [--runs 8] [--cpus 2] [--nodes 100 --cores 16]

1. Throughput: the same Table 1 grid (30 robots, line to circle, 1000 control steps; CAPT,
   GPG, GPG+VO x `--runs` runs) through `run_sweep` in-process and on a local Ray with
   `--cpus` CPUs; checks the records agree (wall-time fields aside).
2. Ray overhead: no-op cells through the same path (submit, schedule, return, fsync).
3. The full default study grid (table1 + formations + transfer, as `gpg-mujoco study` and
   `gpg-mujoco transfer` run them): every cell's time is measured (table1: one full cell per
   spacing and method) or modelled as setup + steps x per-step cost, both measured here on
   short truncated rollouts of the same (N, method) (formations, transfer); the steps of each
   cell are exact. From these: one machine, `--cpus` cores, a 16-core node and the cluster.

Writes results/bench_sweep.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gpg_mujoco.controllers import make_controller
from gpg_mujoco.evaluation import load_task, rollout
from gpg_mujoco.studies import paper as studies
from gpg_mujoco.studies import transfer
from gpg_mujoco.sweep import WALL_TIME_FIELDS, run_sweep

ROOT = Path(__file__).resolve().parent.parent
TRANSFER_POLICY = (ROOT / "experiments" / "transfer_single_integrator" / "policies"
                   / "transfer_single_integrator" / "policy.pt")


def noop(cell: dict[str, Any]) -> dict[str, Any]:
    return {"i": cell["i"]}


def table1_cells(runs: int, spacings=(0.6,), methods=("capt", "gpg", "gpg_vo"),
                 steps: int = 1000) -> list[dict[str, Any]]:
    ppath = studies.policy_path()
    phases = np.random.default_rng(2024).uniform(0, 2 * math.pi / 30, runs)
    return [{"study": "table1", "n_robots": 30, "episode_steps": steps, "seed": 2024,
             "method": m, "spacing": float(sp), "run": r, "phase": float(p),
             **({"policy": str(ppath)} if m != "capt" else {}),
             **({"vo": {"horizon": 1.0, "radius_margin": 0.1}} if m == "gpg_vo" else {})}
            for sp in spacings for m in methods for r, p in enumerate(phases)]


def strip(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in WALL_TIME_FIELDS} for r in records]


def timed(fn, *a, **kw) -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = fn(*a, **kw)
    return time.perf_counter() - t0, out


def linear_cost(run_steps) -> tuple[float, float]:
    """(setup s, s per step) from rollouts of 20 and 60 steps (after one warm-up)."""
    run_steps(5)  # compile caches, imports
    t20, _ = timed(run_steps, 20)
    t60, _ = timed(run_steps, 60)
    per = max((t60 - t20) / 40, 1e-6)
    return max(t20 - 20 * per, 0.0), per


def schedule(times: list[float], cores: int, lpt: bool = False) -> float:
    """Makespan of list scheduling on `cores` (cell order = submission order, or LPT)."""
    import heapq

    free = [0.0] * min(cores, max(len(times), 1))
    for t in sorted(times, reverse=True) if lpt else times:
        heapq.heapreplace(free, free[0] + t)
    return max(free)


def full_grid_cell_times(progress: bool) -> dict[str, Any]:
    torch.set_num_threads(1)
    out: dict[str, Any] = {}
    # table1: 3 spacings x 3 methods x 20 runs, every run the same length; measure one each.
    t1 = {}
    for cell in table1_cells(1, steps=5):  # warm-up: policy load, compile caches
        studies.table1_cell(cell)
    for cell in table1_cells(1, spacings=(0.6, 0.8, 1.0)):
        t1[(cell["spacing"], cell["method"])] = timed(studies.table1_cell, cell)[0]
    out["table1"] = [t for t in t1.values() for _ in range(20)]
    # Check the setup + steps x per-step model on table1 (full cells measured above).
    base = load_task("disks/line_to_circle", n_robots=30)
    pol, gcfg = studies._cached_gpg(str(studies.policy_path()), base)
    model = {}
    for m in ("capt", "gpg"):
        c = base if m == "capt" else gcfg
        setup, per = linear_cost(lambda s, c=c, m=m: rollout(
            studies._method_controller(m, pol, {}), c.replace(episode_steps=s), episodes=1,
            seed=0, batch_size=1))
        model[m] = {"predicted_s": setup + 1000 * per, "measured_s": t1[(0.6, m)]}
    out["model_check_table1"] = model
    if progress:
        print("  table1 measured; model check", model, flush=True)
    # formations: 3 gaps x (10, 20, 50, 100) x (capt, gpg), 10 batched episodes per cell.
    ppath = str(studies.policy_path())
    ftimes = []
    for n in (10, 20, 50, 100):
        cfg = studies.formation_config(n, 2.0)
        for m in ("capt", "gpg"):
            c = cfg if m == "capt" else studies._cached_gpg(ppath, cfg)[1]
            policy = None if m == "capt" else studies._cached_gpg(ppath, cfg)[0]
            setup, per = linear_cost(lambda s, c=c, m=m, policy=policy: rollout(
                studies._method_controller(m, policy, {}), c.replace(episode_steps=s),
                episodes=10, seed=7, batch_size=10))
            for gap in (2.0, 5.0, 10.0):
                steps = studies.formation_config(n, gap).episode_steps
                ftimes.append(setup + steps * per)
    out["formations"] = ftimes
    if progress:
        print(f"  formations modelled: longest {max(ftimes):.1f} s", flush=True)
    # transfer: 5 formations x (10 ... 1000) x (gpg, greedy, capt <= 1000) x 3 seeds.
    policy, meta = transfer._policy(str(TRANSFER_POLICY))
    costs = {}
    for n in transfer.SIZES:
        base_n = transfer.base_config("grid", n, meta)
        goals, starts = transfer.layout("grid", n, 0, base_n)
        for m in ("gpg", "greedy", "capt"):
            costs[(n, m)] = linear_cost(lambda s, m=m, base_n=base_n, goals=goals,
                                        starts=starts: rollout(
                make_controller(m, policy if m == "gpg" else None),
                base_n.replace(episode_steps=s), episodes=1, seed=0, batch_size=1,
                goals=goals, starts=starts))
            if progress:
                print(f"  transfer N={n} {m}: setup {costs[(n, m)][0]:.2f} s, "
                      f"{1e3 * costs[(n, m)][1]:.2f} ms/step", flush=True)
    ttimes, tmeta = [], []
    for f in transfer.FORMATIONS:
        for n in transfer.SIZES:
            base_n = transfer.base_config(f, n, meta)
            for m in ("gpg", "greedy", "capt"):
                if m == "capt" and n > transfer.CAPT_MAX_N:
                    continue
                for seed in range(3):
                    steps = transfer.episode_steps(*transfer.layout(f, n, seed, base_n), base_n)
                    setup, per = costs[(n, m)]
                    ttimes.append(setup + steps * per)
                    tmeta.append((f, n, m, seed, steps))
    out["transfer"] = ttimes
    longest = int(np.argmax(ttimes))
    out["transfer_longest_cell"] = dict(zip(("formation", "n_robots", "method", "seed",
                                             "steps"), tmeta[longest], strict=True))
    out["transfer_costs"] = {f"{n}/{m}": {"setup_s": c[0], "per_step_ms": 1e3 * c[1]}
                             for (n, m), c in costs.items()}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=8, help="table1 runs per method (grid = 3x)")
    p.add_argument("--cpus", type=int, default=2)
    p.add_argument("--nodes", type=int, default=100)
    p.add_argument("--cores", type=int, default=16)
    p.add_argument("--noop", type=int, default=200, help="no-op cells for Ray overhead")
    p.add_argument("--out", default=str(ROOT / "results" / "bench_sweep.json"))
    args = p.parse_args()
    torch.set_num_threads(1)
    import ray

    load0 = os.getloadavg()
    cells = table1_cells(args.runs)
    with tempfile.TemporaryDirectory() as tmp:
        t_in, rec_in = timed(run_sweep, cells, studies.table1_cell, Path(tmp, "in.jsonl"),
                             desc="in-process")
        t_init, _ = timed(ray.init, num_cpus=args.cpus, include_dashboard=False,
                          log_to_driver=False)
        t_ray, rec_ray = timed(run_sweep, cells, studies.table1_cell, Path(tmp, "ray.jsonl"),
                               backend="ray", desc="ray")
        t_ray2, _ = timed(run_sweep, cells, studies.table1_cell, Path(tmp, "ray2.jsonl"),
                          backend="ray", desc="ray (warm workers)")
        noop_cells = [{"i": i} for i in range(args.noop)]
        t_noop_in, _ = timed(run_sweep, noop_cells, noop, Path(tmp, "n0.jsonl"),
                             progress=False)
        t_noop_ray, _ = timed(run_sweep, noop_cells, noop, Path(tmp, "n1.jsonl"),
                              backend="ray", progress=False)
        ray.shutdown()
    identical = strip(rec_in) == strip(rec_ray)
    load1 = os.getloadavg()
    n = len(cells)
    rows = [("in-process", t_in, 1.0), ("ray, incl. ray.init + cold workers",
                                        t_init + t_ray, t_in / (t_init + t_ray)),
            ("ray, cold workers (ray.init excluded)", t_ray, t_in / t_ray),
            ("ray, warm workers", t_ray2, t_in / t_ray2)]
    print(f"\nSweep throughput: {n} cells (table1: 30 robots, 1000 steps; CAPT/GPG/GPG+VO x "
          f"{args.runs}), {os.cpu_count()} cores, Ray num_cpus={args.cpus}, load average "
          f"{load0[0]:.2f} before / {load1[0]:.2f} after")
    print("| backend | cells | wall s | cells/s | speed-up |\n|---|---|---|---|---|")
    for name, t, sp in rows:
        print(f"| {name} | {n} | {t:.1f} | {n / t:.2f} | {sp:.2f}x |")
    print(f"records identical (wall-time fields aside): {identical}; ray.init {t_init:.1f} s")
    over_ray = t_noop_ray / args.noop
    print(f"no-op cell: in-process {1e3 * t_noop_in / args.noop:.2f} ms (fsync), Ray "
          f"{1e3 * over_ray:.2f} ms per task at {args.cpus} CPUs ({args.noop} tasks)")

    print("\nMeasuring per-cell times of the full default study grid ...", flush=True)
    g = full_grid_cell_times(progress=True)
    comps = {k: g[k] for k in ("table1", "formations", "transfer")}
    times = [t for v in comps.values() for t in v]
    total = sum(times)
    longest = max(times)
    cores = args.nodes * args.cores
    est = {
        "cells": len(times), "cell_seconds": total, "longest_cell_s": longest,
        "per_component": {k: {"cells": len(v), "cell_seconds": sum(v), "longest_s": max(v)}
                          for k, v in comps.items()},
        "this_machine_1_core_s": total,
        f"this_machine_{args.cpus}_cores_s": schedule(times, args.cpus),
        "one_16_core_node_s": schedule(times, 16),
        "one_16_core_node_lpt_s": schedule(times, 16, lpt=True),
    }
    waves = math.ceil(len(times) / cores)
    cluster = max(longest, total / cores) + waves * over_ray + t_init
    est["cluster"] = {"nodes": args.nodes, "cores": cores, "estimate_s": cluster,
                      "list_schedule_s": schedule(times, cores),
                      "ray_overhead_per_task_s": over_ray, "waves": waves,
                      "startup_s (ray.init + worker import, measured here)": t_init}
    print(f"\nFull default grid: {len(times)} cells, {total:.0f} cell-seconds "
          f"({total / 3600:.2f} core-hours), longest cell {longest:.0f} s "
          f"({g['transfer_longest_cell']})")
    for k, v in est["per_component"].items():
        print(f"  {k:10s} {v['cells']:4d} cells  {v['cell_seconds']:8.0f} cell-s  "
              f"longest {v['longest_s']:6.0f} s")
    print("  model check (table1 cell, predicted vs measured s): "
          + ", ".join(f"{m} {v['predicted_s']:.2f} vs {v['measured_s']:.2f}"
                      for m, v in g["model_check_table1"].items()))
    ratio = max(v["measured_s"] / v["predicted_s"] for v in g["model_check_table1"].values())
    est["model_ratio_max"] = ratio
    print(f"  the short-rollout model underestimates full cells by up to {ratio:.2f}x here; "
          f"scaled by that: cell-seconds {ratio * total:.0f}, longest {ratio * longest:.0f} s")
    print(f"Estimated wall time: 1 core {total / 60:.1f} min; this machine, {args.cpus} cores "
          f"{est[f'this_machine_{args.cpus}_cores_s'] / 60:.1f} min; one 16-core node "
          f"{est['one_16_core_node_s'] / 60:.1f} min (longest-first order "
          f"{est['one_16_core_node_lpt_s'] / 60:.1f} min); {args.nodes} nodes x {args.cores} "
          f"cores = {cores} cores: {cluster / 60:.1f} min")
    print(f"  = max(longest cell {longest:.0f} s, cell-seconds / cores "
          f"{total / cores:.1f} s) + {waves} wave(s) x Ray overhead {1e3 * over_ray:.1f} ms"
          f" + start-up {t_init:.1f} s (x{ratio:.2f} if the model's error holds: "
          f"{(ratio * max(longest, total / cores) + t_init) / 60:.1f} min)")
    print("Assumptions: cluster cores as fast as this machine's, one cell per core, no "
          "contention between cells on a node; Ray's per-task overhead as measured here "
          "(remote nodes add ~ms of network latency per task, negligible against cells of "
          "seconds); every node has the checkout and the policy files at the same paths; "
          "the driver writes every record (fsync, ms). Formations and transfer cell times "
          "are modelled as setup + steps x per-step cost measured on 20/60-step rollouts of "
          "the same N and method (transfer on the 'grid' formation for all formations). "
          "An episode is sequential, so no number of nodes beats the longest cell: with "
          f"{len(times)} cells and {cores} cores the cluster is idle but for the critical path."
          " The K/M study (needs trained checkpoints) and the planning-time study (a timing "
          "study, in-process only) are not included.")
    data = {"machine": platform.node(), "cpu_count": os.cpu_count(),
            "load_average_before_after": [load0, load1], "ray_num_cpus": args.cpus,
            "throughput": {"cells": n, "grid": "table1 30 robots 1000 steps, capt/gpg/gpg_vo",
                           "inprocess_s": t_in, "ray_init_s": t_init, "ray_cold_s": t_ray,
                           "ray_warm_s": t_ray2, "records_identical": identical},
            "noop_per_task_s": {"inprocess": t_noop_in / args.noop, "ray": over_ray},
            "full_grid": {k: v for k, v in g.items() if k not in comps}, "estimate": est}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(data, indent=1, default=str))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
