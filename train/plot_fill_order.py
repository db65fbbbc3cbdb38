"""Where the robots are while a formation fills: snapshots of one transfer-study episode per
method (the study's layout and start block), for docs/results/local_matching.md.

    python train/plot_fill_order.py --formation curve --n 100 --seed 0 \
        --methods local_greedy local_matching greedy --times 0 5 10 20 30 \
        --out docs/results/local_matching_fill.png

A method may name a policy, `gpg:PATH` (a policy folder or a shipped policy's name): the
episode then senses as that policy was trained or shipped, and the row is titled PATH's name,
or LABEL with `gpg:PATH=LABEL`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gpg_mujoco.controllers import make_controller  # noqa: E402
from gpg_mujoco.sim.world import DiskWorld  # noqa: E402
from gpg_mujoco.studies import transfer  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--formation", default="curve")
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", nargs="+", default=["local_greedy", "local_matching", "greedy"])
    ap.add_argument("--times", nargs="+", type=float, default=[0, 5, 10, 20, 30])
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    fig, axes = plt.subplots(len(args.methods), len(args.times), squeeze=False,
                             figsize=(2.6 * len(args.times), 2.7 * len(args.methods)))
    for row, entry in enumerate(args.methods):
        entry, _, label = entry.partition("=")
        method, _, policy_path = entry.partition(":")
        policy, meta = None, None
        if policy_path:
            path = transfer._resolve(policy_path)
            policy, meta = transfer._policy(path)
            label = label or Path(path).parent.name
        label = label or method
        base = transfer.base_config(args.formation, args.n, meta)
        goals, starts = transfer.layout(args.formation, args.n, args.seed, base)
        controller = make_controller(method, policy)
        world = DiskWorld(base, batch_size=1, goals=goals, starts=starts)
        obs = world.reset()
        step = 0
        for col, t in enumerate(args.times):
            while step * base.control_timestep < t:
                obs = world.step(controller(obs, world)).observation
                step += 1
            ax = axes[row, col]
            pos = world.positions[0]
            covered = np.linalg.norm(goals[:, None] - pos[None], axis=2).min(1) \
                <= base.goal_radius
            ax.scatter(*goals.T, s=6, c="tab:green", label="goal")
            ax.scatter(*goals[~covered].T, s=14, c="tab:orange", marker="x", lw=0.8,
                       label="free goal")
            ax.scatter(*pos.T, s=3, c="tab:red", label="robot")
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{label}, t = {t:g} s, {covered.mean():.0%}", fontsize=8)
    fig.suptitle(f"{args.formation}, N = {args.n}, validation seed {args.seed}", fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out, dpi=80)


if __name__ == "__main__":
    main()
