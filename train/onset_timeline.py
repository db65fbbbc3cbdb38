"""When and among whom a transfer episode's contact onsets happen, step by step.

    python train/onset_timeline.py --policy assets/policies/transfer_free_goals_crowd_push \
        --formation word --n 1000 --seed 0 --out results/onsets_word_1000

Runs one `gpg-mujoco transfer` episode (same layout, horizon and policy; 4 crossings) and
records per control step the onsets, the robot-onsets of robots on a goal (within goal_radius)
and off one, and the mean speed of the robots in an onset. Prints the episode by tenths and
writes DIR/timeline.json and DIR/peak.png: the swarm at the step with the most onsets, robots
in an onset in red. This is how the jam of the 1000-robot word was found: most of its onsets
come in one burst, from robots without a goal piling into the front of a stroke.

`--method gpg_vo` (with `--vo KEY=VALUE` layer options, as for `gpg-mujoco transfer`) puts the
policy behind the VO safety layer and also counts, per step, the robot-onsets of robots the
layer had taken over for that step, and of those, the ones whose ORCA program was infeasible
(`VOSafetyLayer.last_infeasible`: the least-violation fallback chose their velocity).

    python train/onset_timeline.py --policy assets/policies/transfer_free_goals --method gpg_vo \
        --formation clusters --n 1000 --seed 1 --out results/onsets_vo_clusters_1000
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402
from tqdm import tqdm  # noqa: E402

from gpg_mujoco.controllers import make_controller  # noqa: E402
from gpg_mujoco.sim.world import DiskWorld  # noqa: E402
from gpg_mujoco.studies import transfer  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    transfer.add_episode_arguments(p)
    p.add_argument("--crossings", type=float, default=transfer.CROSSINGS)
    p.add_argument("--method", choices=transfer.POLICY_METHODS, default="gpg")
    p.add_argument("--vo", nargs="+", default=[], metavar="KEY=VALUE",
                   help="VO safety layer options for --method gpg_vo (TOML values)")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    torch.set_num_threads(1)  # one episode: threads only add overhead at this size
    policy, meta = transfer._policy(transfer._resolve(args.policy))
    try:
        vo = transfer.parse_options(args.vo)
        control = make_controller(args.method, policy, vo=vo or None)
    except ValueError as e:
        p.error(str(e))
    layer = control if args.method == "gpg_vo" else None
    cfg, goals, starts = transfer.episode(args.formation, args.n, args.seed, meta, args.crossings)
    world = DiskWorld(cfg, batch_size=1, seed=args.seed, goals=goals, starts=starts)
    tree = cKDTree(goals)
    obs = world.reset()
    rows, peak = [], (-1, None)
    for _ in tqdm(range(cfg.episode_steps), desc=f"{args.formation} N={args.n}", unit="step"):
        res = world.step(control(obs, world))
        obs, info = res.observation, res.info
        pos, vel = world.positions[0], world.velocities[0]
        on_goal = tree.query(pos)[0] <= cfg.goal_radius
        part = info["collisions_per_robot"][0]
        onsets = int(info["collisions"][0])
        rows.append({"step": int(info["step"][0]), "coverage": float(info["coverage"][0]),
                     "onsets": onsets, "on_goal": int(part[on_goal].sum()),
                     "off_goal": int(part[~on_goal].sum()),
                     "speed": float(np.linalg.norm(vel[part > 0], axis=1).mean())
                     if (part > 0).any() else 0.0})
        if layer is not None:  # robot-onsets of robots the layer drove into this step
            rows[-1]["under_layer"] = int(part[layer.last_mask[0]].sum())
            rows[-1]["infeasible"] = int(part[layer.last_infeasible[0]].sum())
        if onsets > peak[0]:
            peak = (onsets, (rows[-1]["step"], pos.copy(), part > 0))
        if res.done[0]:
            break
    total = sum(r["onsets"] for r in rows)
    print(f"{total} onsets ({total / args.n:.2f} per robot); robot-onsets on a goal "
          f"{sum(r['on_goal'] for r in rows)}, off one {sum(r['off_goal'] for r in rows)}")
    if layer is not None:
        print(f"robot-onsets of robots under the VO layer {sum(r['under_layer'] for r in rows)}"
              f", with an infeasible ORCA program {sum(r['infeasible'] for r in rows)}")
    print(f"{'tenth':>5} {'coverage':>8} {'onsets':>7} {'share':>6} {'speed m/s':>9}")
    for k, part in enumerate(np.array_split(np.arange(len(rows)), 10)):
        chunk = [rows[i] for i in part]
        n_on = sum(r["onsets"] for r in chunk)
        speeds = [r["speed"] for r in chunk if r["onsets"]]
        print(f"{k:>5} {chunk[-1]['coverage']:>8.3f} {n_on:>7} {n_on / max(total, 1):>6.1%} "
              f"{np.mean(speeds) if speeds else 0.0:>9.2f}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "timeline.json").write_text(json.dumps(
        {"policy": args.policy, "method": args.method, "vo": vo, "formation": args.formation,
         "n_robots": args.n, "seed": args.seed, "control_timestep": cfg.control_timestep,
         "rows": rows}))
    step, pos, hit = peak[1]
    fig, ax = plt.subplots(figsize=(12, 7))
    ax.scatter(goals[:, 0], goals[:, 1], s=3, c="lightgray", label="goals")
    ax.scatter(pos[~hit, 0], pos[~hit, 1], s=3, c="tab:blue", label="robots")
    ax.scatter(pos[hit, 0], pos[hit, 1], s=8, c="red", label="in an onset")
    ax.set_aspect("equal")
    ax.legend(loc="upper right")
    ax.set_title(f"{args.method}, {args.formation}, N = {args.n}, seed {args.seed}: step {step}, "
                 f"{peak[0]} onsets (the episode's most)")
    fig.savefig(args.out / "peak.png", dpi=90, bbox_inches="tight")
    print(f"wrote {args.out / 'timeline.json'} and {args.out / 'peak.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
