"""Where the robots are while a formation fills: snapshots of one transfer-study episode per
method (the study's layout and start block), for docs/results/local_matching.md.

    python train/plot_fill_order.py --formation curve --n 100 --seed 0 \
        --methods local_greedy local_matching greedy --times 0 5 10 20 30 \
        --out docs/results/local_matching_fill.png
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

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
    base = transfer.base_config(args.formation, args.n, None)
    goals, starts = transfer.layout(args.formation, args.n, args.seed, base)
    fig, axes = plt.subplots(len(args.methods), len(args.times), squeeze=False,
                             figsize=(2.6 * len(args.times), 2.7 * len(args.methods)))
    for row, method in enumerate(args.methods):
        controller = make_controller(method)
        world = DiskWorld(base, batch_size=1, goals=goals, starts=starts)
        obs = world.reset()
        step = 0
        for col, t in enumerate(args.times):
            while step * base.control_timestep < t:
                obs = world.step(controller(obs, world)).observation
                step += 1
            ax = axes[row, col]
            ax.scatter(*goals.T, s=6, c="tab:green", label="goal")
            ax.scatter(*world.positions[0].T, s=3, c="tab:red", label="robot")
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{method}, t = {t:g} s", fontsize=8)
    fig.suptitle(f"{args.formation}, N = {args.n}, validation seed {args.seed}", fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out, dpi=80)


if __name__ == "__main__":
    main()
