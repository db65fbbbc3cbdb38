"""What the measurement fixes change, on shipped policies: obstacle penetration and contacts
that begin and end between control steps.

    python benchmarks/measure_contacts.py [--episodes 200] [--json PATH]

For each task it runs the shipped policy (deterministic) on `--episodes` validation episodes
and reports, from the same trajectories: the deepest robot-obstacle overlap at any physics
step (MuJoCo's soft contact; mm), robot-robot and robot-obstacle onsets per episode counted at
every physics step (the suite's rule) and counted only at control steps (what a coarser count
sees), and the share of episodes with at least one onset of each kind.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from gpg_mujoco.controllers import policy_controller
from gpg_mujoco.evaluation import load_task
from gpg_mujoco.gpg.policy import load_policy
from gpg_mujoco.protocol import VALIDATION_SEED
from gpg_mujoco.sim import contacts as ct
from gpg_mujoco.sim.world import DiskWorld

TASKS = ("obstacles_10", "obstacles_5", "single_integrator_10", "point_mass_10")


def measure(name: str, episodes: int, batch: int = 50) -> dict:
    policy, ckpt = load_policy(f"assets/policies/{name}/policy.pt")
    meta = ckpt["metadata"]
    cfg = load_task(meta["task"], **meta["task_overrides"]).replace(reward="coverage")
    control = policy_controller(policy)
    world = DiskWorld(cfg, batch_size=batch, seed=VALIDATION_SEED)
    fine = np.zeros((2, episodes), dtype=np.int64)     # robot, obstacle onsets
    coarse = np.zeros((2, episodes), dtype=np.int64)
    deepest = np.zeros(episodes)
    reach = cfg.robot_radius + cfg.obstacle_radius
    for start in range(0, episodes, batch):
        obs = world.reset()
        rows = slice(start, min(start + batch, episodes))
        k = rows.stop - rows.start
        for _ in range(cfg.episode_steps):
            before = world.positions
            res = world.step(control(obs, world))
            obs = res.observation
            fine[0, rows] += res.info["collisions"][:k]
            fine[1, rows] += res.info["obstacle_collisions"][:k]
            ends = np.stack([before, world.positions], axis=1)
            c = ct.count_step(cfg, ends, world.obstacles)
            coarse[0, rows] += c.robot_onsets[:k]
            coarse[1, rows] += c.obstacle_onsets[:k]
            if cfg.n_obstacles:
                sub = world.substep_positions[:, :, :, None]              # (B, S, N, 1, 2)
                gap = np.linalg.norm(sub - world.obstacles[:, None, None], axis=-1) - reach
                deepest[rows] = np.maximum(deepest[rows], -gap.min(axis=(1, 2, 3))[:k])
    out = {"task": meta["task"], "policy": name, "episodes": episodes, "seed": VALIDATION_SEED,
           "robot_onsets_per_episode": {"physics_steps": fine[0].mean(),
                                        "control_steps": coarse[0].mean()},
           "obstacle_onsets_per_episode": {"physics_steps": fine[1].mean(),
                                           "control_steps": coarse[1].mean()},
           "episodes_with_robot_onset": {"physics_steps": float((fine[0] > 0).mean()),
                                         "control_steps": float((coarse[0] > 0).mean())}}
    if cfg.n_obstacles:
        out["deepest_obstacle_overlap_mm"] = {"max": 1e3 * deepest.max(),
                                              "median": 1e3 * float(np.median(deepest))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--tasks", nargs="+", default=list(TASKS))
    ap.add_argument("--json", default="results/measure_contacts.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = [measure(t, args.episodes) for t in args.tasks]
    print("| policy | robot onsets / ep (physics steps) | (control steps) | "
          "obstacle onsets / ep (physics) | (control) | deepest obstacle overlap (mm) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        ro, oo = r["robot_onsets_per_episode"], r["obstacle_onsets_per_episode"]
        deep = r.get("deepest_obstacle_overlap_mm", {}).get("max")
        print(f"| {r['policy']} | {ro['physics_steps']:.3f} | {ro['control_steps']:.3f} | "
              f"{oo['physics_steps']:.3f} | {oo['control_steps']:.3f} | "
              f"{'-' if deep is None else f'{deep:.1f}'} |")
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
