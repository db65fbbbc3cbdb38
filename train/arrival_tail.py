"""Where a planner's time to 95 % goes: the trips of the robots that arrive last.

    python train/arrival_tail.py --formations grid dense_polygon random_text circle --n 100 \
        --out results/arrival_tail_100

Runs one `gpg-mujoco transfer` episode per formation and method (same layout, horizon and
sensing; the first test seed unless `--seed`) and, per robot, takes the goal it ends on, its
arrival (the first control step after which it stays within goal_radius of that goal), the
straight line from its start to that goal and the path it drove until it arrived. For the
robots that arrive between 90 and 95 % of the swarm (those whose arrivals set the time to
95 %) it prints the mean arrival, straight line, path and wait (arrival less the path driven
at top speed), and the longest straight trip of the whole swarm: a planner whose robots end
on goals far from their starts (a long trip) is slow even when no robot waits, and one whose
robots wait is slow even when each trip is short. Writes DIR/tail.json and
DIR/arrivals.png (arrival against straight trip, per robot, per formation; the line is the
trip at top speed).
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
from tqdm import tqdm  # noqa: E402

from gpg_mujoco.controllers import make_controller  # noqa: E402
from gpg_mujoco.protocol import TRANSFER_FIRST_SEED  # noqa: E402
from gpg_mujoco.sim.world import DiskWorld  # noqa: E402
from gpg_mujoco.studies import transfer  # noqa: E402

BAND = (0.90, 0.95)  # the robots whose arrivals set the time to 95 %, by arrival rank


def arrivals(method: str, policy: torch.nn.Module, formation: str, n: int, seed: int,
             meta: dict) -> dict:
    """One episode of `method`: per robot arrival (s), straight trip and path to arrival (m)."""
    base = transfer.config_for(method, transfer.base_config(formation, n, meta))
    goals, starts = transfer.layout(formation, n, seed, base)
    cfg = base.replace(episode_steps=transfer.episode_steps(goals, starts, base,
                                                             transfer.CROSSINGS))
    control = make_controller(method, policy if method in transfer.POLICY_METHODS else None)
    world = DiskWorld(cfg, batch_size=1, seed=seed, goals=goals, starts=starts)
    obs = world.reset()
    path = [np.zeros(n)]
    positions = [world.positions[0].copy()]
    t95 = np.nan
    for _ in tqdm(range(cfg.episode_steps), desc=f"{method} {formation} N={n}", unit="step",
                  leave=False):
        res = world.step(control(obs, world))
        obs = res.observation
        positions.append(world.positions[0].copy())
        path.append(path[-1] + np.linalg.norm(positions[-1] - positions[-2], axis=1))
        if np.isnan(t95) and res.info["coverage"][0] >= 0.95:
            t95 = float(res.info["step"][0] * cfg.control_timestep)
        if res.done[0]:
            break
    p, travelled = np.array(positions), np.array(path)              # (T + 1, n, 2), (T + 1, n)
    final = np.linalg.norm(p[-1][:, None] - goals[None], axis=-1).argmin(axis=1)
    off = np.linalg.norm(p - goals[final][None], axis=-1) > cfg.goal_radius
    last_off = np.where(off.any(axis=0), len(p) - 1 - np.argmax(off[::-1], axis=0), -1)
    arrive = np.minimum(last_off + 1, len(p) - 1)               # -1: seated from the start
    return {"method": method, "formation": formation, "n_robots": n, "seed": seed,
            "time_to_95": t95, "max_speed": cfg.max_speed,
            "arrival": (arrive * cfg.control_timestep).tolist(),
            "straight": np.linalg.norm(goals[final] - p[0], axis=1).tolist(),
            "path": travelled[arrive, np.arange(n)].tolist()}


def summary(run: dict) -> dict:
    arrive, straight, path = (np.array(run[k]) for k in ("arrival", "straight", "path"))
    order = np.argsort(arrive, kind="stable")
    lo, hi = (int(round(b * len(arrive))) for b in BAND)
    late = order[lo:max(hi, lo + 1)]
    return {"time_to_95": run["time_to_95"], "band_arrival": float(arrive[late].mean()),
            "band_straight": float(straight[late].mean()),
            "band_path": float(path[late].mean()),
            "band_wait": float((arrive[late] - path[late] / run["max_speed"]).mean()),
            "longest_straight": float(straight.max())}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", default="transfer_free_goals_claims")
    p.add_argument("--formations", nargs="+", choices=sorted(transfer.FORMATIONS),
                   default=["grid", "dense_polygon", "random_text", "circle"])
    p.add_argument("--methods", nargs="+", default=["gpg", "capt"])
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--seed", type=int, default=TRANSFER_FIRST_SEED["test"])
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    if args.n < 2:
        p.error(f"--n must be >= 2 robots, got {args.n}")
    torch.set_num_threads(1)  # one episode: threads only add overhead at this size
    policy, meta = transfer._policy(transfer._resolve(args.policy))
    runs = [arrivals(m, policy, f, args.n, args.seed, meta)
            for f in args.formations for m in args.methods]
    print(f"robots arriving {BAND[0]:.0%}-{BAND[1]:.0%} of the way through the swarm: mean "
          f"arrival, straight trip, path, wait; the swarm's longest straight trip "
          f"(N = {args.n}, seed {args.seed})")
    print(f"{'formation':>14} {'method':>6} {'T95 s':>6} {'arrive s':>8} {'trip m':>7} "
          f"{'path m':>7} {'wait s':>7} {'longest m':>9}")
    for run in runs:
        s = summary(run)
        run["summary"] = s
        print(f"{run['formation']:>14} {run['method']:>6} {s['time_to_95']:6.1f} "
              f"{s['band_arrival']:8.1f} {s['band_straight']:7.1f} {s['band_path']:7.1f} "
              f"{s['band_wait']:7.1f} {s['longest_straight']:9.1f}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "tail.json").write_text(json.dumps({"policy": args.policy, "runs": runs}))
    fig, axes = plt.subplots(1, len(args.formations), figsize=(4 * len(args.formations), 3.6),
                             squeeze=False)
    for ax, formation in zip(axes[0], args.formations, strict=True):
        top = 0.0
        for run in (r for r in runs if r["formation"] == formation):
            ax.scatter(run["straight"], run["arrival"], s=6, alpha=0.6, label=run["method"])
            top = max(top, max(run["straight"]))
        ax.plot([0, top], [0, top / runs[0]["max_speed"]], "k--", lw=0.8, label="at top speed")
        ax.set_title(f"{formation}, N = {args.n}")
        ax.set_xlabel("straight trip to the goal it ends on (m)")
        ax.set_ylabel("arrival (s)")
        ax.legend(fontsize=7)
    fig.savefig(args.out / "arrivals.png", dpi=90, bbox_inches="tight")
    print(f"wrote {args.out / 'tail.json'} and {args.out / 'arrivals.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
