"""What GPG+VO's safety layer costs: per control step at large N, and per training batch.

Per N, the transfer study's GPG+VO episode (`gpg-mujoco transfer --methods gpg_vo`, word
formation, robots starting in a block): the 10-robot policy `transfer_free_goals` proposes,
`VOSafetyLayer.filter` checks and overrides, `DiskWorld.step` advances. After `--warmup`
steps (the block has started to move and most robots are at risk), the median over `--steps`
steps of:

- policy: the forward pass for all N robots;
- vo: the layer's filter (risk test, ORCA lines, linear programs, its extra passes);
- world: `DiskWorld.step` (physics and sensing);

with the share of robots the layer overrode. `--compare KEY=VALUE ...` also times, on the
same world state each step, a second layer with those options (e.g. `max_neighbors=20`), so
the ratio of the two is measured side by side; the default layer still drives. Then one
training batch of the VO-in-the-loop stage
(`experiments/crowd_variants/transfer_free_goals_crowd_vo.toml`: 24 episodes of 30 robots,
block to word, shaped reward) with and without the layer. Best of `--rounds` rounds (shared
machines only ever add time); one thread throughout.

    python benchmarks/bench_vo.py [--ns 100 300 1000] [--steps 40] [--warmup 300]
        [--rounds 2] [--compare max_neighbors=20] [--json results/bench_vo.json]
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
import torch  # noqa: E402

from gpg_mujoco.evaluation import code_version, load_task  # noqa: E402
from gpg_mujoco.gpg.policy import load_policy  # noqa: E402
from gpg_mujoco.gpg.rollouts import collect  # noqa: E402
from gpg_mujoco.safety import VOSafetyLayer, check_layer_options  # noqa: E402
from gpg_mujoco.sim.world import DiskWorld  # noqa: E402
from gpg_mujoco.studies.transfer import DEFAULT_POLICY, base_config, layout, parse_options  # noqa: E402

VO_POLICY = "assets/policies/transfer_free_goals/policy.pt"  # the best policy behind the layer


def step_round(n: int, steps: int, warmup: int, compare: dict | None = None) -> dict:
    policy, ckpt = load_policy(VO_POLICY)
    policy.eval()
    base = base_config("word", n, ckpt["metadata"])
    goals, starts = layout("word", n, 0, base)
    world = DiskWorld(base.replace(episode_steps=10 ** 6), 1, seed=0, goals=goals,
                      starts=starts)
    obs = world.reset()
    layer = VOSafetyLayer(None)
    other = VOSafetyLayer(None, **compare) if compare else None
    t_pol, t_vo, t_world, share, t_other, share_other = [], [], [], [], [], []
    with torch.inference_mode():
        for i in range(warmup + steps):
            t0 = time.perf_counter()
            proposal = policy.act(torch.from_numpy(obs["features"]),
                                  torch.from_numpy(obs["graph"]), deterministic=True)
            t1 = time.perf_counter()
            proposed = proposal.numpy().astype(np.float64)
            actions = layer.filter(proposed, world)
            t2 = time.perf_counter()
            if other is not None and i >= warmup:  # the same state the default layer saw
                other.filter(proposed, world)
                t_other.append(time.perf_counter() - t2)
                share_other.append(float(other.step_interventions[0]) / n)
            t3 = time.perf_counter()
            obs = world.step(actions).observation
            t4 = time.perf_counter()
            if i >= warmup:
                t_pol.append(t1 - t0)
                t_vo.append(t2 - t1)
                t_world.append(t4 - t3)
                share.append(float(layer.step_interventions[0]) / n)
    row = {"n_robots": n, "policy_ms": 1e3 * float(np.median(t_pol)),
           "vo_ms": 1e3 * float(np.median(t_vo)), "world_ms": 1e3 * float(np.median(t_world)),
           "overridden": float(np.mean(share)), "steps": steps, "warmup": warmup}
    if other is not None:
        row |= {"compare_vo_ms": 1e3 * float(np.median(t_other)),
                "compare_overridden": float(np.mean(share_other))}
    return row


def batch_seconds(safety: dict | None, rounds: int) -> float:
    policy, _ = load_policy(f"{DEFAULT_POLICY}/policy.pt")
    cfg = load_task("disks/train_free_block_word_30", reward="shaped", collision_penalty=5.0)
    world = DiskWorld(cfg, batch_size=24, seed=0)
    best = float("inf")
    for r in range(rounds):
        t = time.perf_counter()
        collect(policy, world, [0, r], extras=("hold", "robot"), safety=safety)
        best = min(best, time.perf_counter() - t)
    return best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ns", type=int, nargs="+", default=[100, 300, 1000])
    p.add_argument("--steps", type=int, default=40, help="timed steps per N")
    p.add_argument("--warmup", type=int, default=300, help="steps before timing")
    p.add_argument("--rounds", type=int, default=2, help="rounds; the fastest is kept")
    p.add_argument("--compare", nargs="+", default=[], metavar="KEY=VALUE",
                   help="also time a layer with these options (TOML values), side by side")
    p.add_argument("--no-batch", action="store_true", help="skip the training-batch timing")
    p.add_argument("--json", default="results/bench_vo.json")
    args = p.parse_args(argv)
    if min(args.ns) < 2 or args.steps < 1 or args.warmup < 0 or args.rounds < 1:
        p.error("--ns must be >= 2, --steps >= 1, --warmup >= 0, --rounds >= 1")
    torch.set_num_threads(1)
    try:
        compare = parse_options(args.compare)
        check_layer_options(compare)
    except ValueError as e:
        p.error(f"--compare: {e}")
    rows = []
    extra = f" {'compare VO ms':>13} {'ratio':>6} {'overridden':>10}" if compare else ""
    print(f"{'N':>6} {'policy ms':>9} {'VO ms':>8} {'world ms':>8} {'overridden':>10}{extra}")
    for n in args.ns:
        r = min((step_round(n, args.steps, args.warmup, compare) for _ in range(args.rounds)),
                key=lambda x: x["vo_ms"])
        rows.append(r)
        extra = (f" {r['compare_vo_ms']:>13.2f} {r['compare_vo_ms'] / r['vo_ms']:>6.2f} "
                 f"{r['compare_overridden']:>10.2f}") if compare else ""
        print(f"{n:>6} {r['policy_ms']:>9.2f} {r['vo_ms']:>8.2f} {r['world_ms']:>8.2f} "
              f"{r['overridden']:>10.2f}{extra}", flush=True)
    batch = None
    if not args.no_batch:
        bare = batch_seconds(None, args.rounds)
        with_vo = batch_seconds({"penalty": 0.05}, args.rounds)
        batch = {"bare": bare, "vo": with_vo}
        print(f"training batch (24 x 30 robots): {bare:.2f} s bare, {with_vo:.2f} s with the "
              f"layer ({with_vo / bare:.1f}x)")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        "rows": rows, "batch_s": batch, "compare": compare, "policy": VO_POLICY,
        "threads": 1, "machine": platform.processor() or platform.machine(),
        "cores": os.cpu_count(), "code_version": code_version()}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
