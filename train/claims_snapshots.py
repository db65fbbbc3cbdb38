"""Where a transfer episode's robots are, and which goals the movers claim, at given times.

    python train/claims_snapshots.py --policy assets/policies/transfer_free_goals_claims \
        --formation word --n 1000 --seed 0 --times 60 160 200 --out results/snapshots_word

Runs one `gpg-mujoco transfer` episode (same layout, horizon and policy) up to the last of
`--times` (seconds) and draws the swarm at each: free goals, covered goals, the movers (robots
not seated on a goal, coloured by speed) and a line from every third mover to the goal its
claims give it (`sim/claims.py`, under the policy's own claim options). A time lost to
robots sent to the wrong part of a formation shows here as movers crossing it late. Writes
DIR/snapshots.png and DIR/snapshots.json (per time: coverage, movers, free goals, the movers'
mean and longest distance to their claims, and the hops a message needs to cross the swarm on
the claims' graph of each robot's `goal_claims` nearest robots: how many control steps a relay
of claims through the swarm, `claim_reach = "swarm"`, would take to settle).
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
from scipy.sparse import csr_matrix  # noqa: E402
from scipy.sparse.csgraph import shortest_path  # noqa: E402
from tqdm import tqdm  # noqa: E402

from gpg_mujoco.controllers import make_controller  # noqa: E402
from gpg_mujoco.sim.claims import seats  # noqa: E402
from gpg_mujoco.sim.config import WorldConfig  # noqa: E402
from gpg_mujoco.sim.observation import PointIndex, config_claims  # noqa: E402
from gpg_mujoco.sim.relay import ClaimRelay  # noqa: E402
from gpg_mujoco.sim.world import DiskWorld  # noqa: E402
from gpg_mujoco.studies import transfer  # noqa: E402


def snapshot(cfg: WorldConfig, pos: np.ndarray, vel: np.ndarray, goals: np.ndarray,
             relay: ClaimRelay | None = None, step: int = 0) -> dict[str, np.ndarray]:
    """Covered goals, seated robots, speeds and the claims (-1: none, or claims off) of one
    episode's state, as the policy's sensing sees it (`relay`, `step`: the episode's relay
    of claims and its step, under `claim_reach = "relay"`)."""
    speed = np.linalg.norm(vel, axis=1)
    occupant, nearest = PointIndex(pos).query(goals, 1, bound=cfg.goal_radius)
    occupancy = (nearest[:, 0], occupant[:, 0])
    _, seated = seats(*occupancy, len(pos), cfg.goal_radius, speed, cfg.claim_seat_speed)
    mine = (config_claims(pos, goals, cfg, occupancy, speed, relay, step) if cfg.goal_claims
            else np.full(len(pos), -1))
    return {"covered": occupancy[0] <= cfg.goal_radius, "seated": seated, "speed": speed,
            "claims": mine}


def relay_hops(pos: np.ndarray, k: int, sources: int = 2000) -> int:
    """The most hops between two robots on the graph joining each robot to its k nearest
    (symmetric): exact up to `sources` robots, else a lower bound from that many evenly
    spaced sources. -1 when the graph is not connected."""
    n = len(pos)
    k = min(k, n - 1)
    idx, _ = PointIndex(pos).query(pos, k + 1)
    rows = np.repeat(np.arange(n), k)
    graph = csr_matrix((np.ones(n * k), (rows, idx[:, 1:].ravel())), shape=(n, n))
    hops = shortest_path(graph + graph.T, unweighted=True,
                         indices=np.linspace(0, n - 1, min(n, sources)).astype(int))
    return int(hops.max()) if np.isfinite(hops).all() else -1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    transfer.add_episode_arguments(p)
    p.add_argument("--times", type=float, nargs="+", required=True, help="seconds")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    if min(args.times) <= 0:
        p.error(f"--times must be > 0 s, got {min(args.times)}")
    torch.set_num_threads(1)  # one episode: threads only add overhead at this size
    policy, meta = transfer._policy(transfer._resolve(args.policy))
    control = make_controller("gpg", policy)
    cfg, goals, starts = transfer.episode(args.formation, args.n, args.seed, meta)
    steps = sorted({max(1, round(t / cfg.control_timestep)) for t in args.times})
    if steps[-1] > cfg.episode_steps:
        horizon = cfg.episode_steps * cfg.control_timestep
        p.error(f"--times must be within the episode's {horizon:.0f} s, got {max(args.times)}")
    world = DiskWorld(cfg, batch_size=1, seed=args.seed, goals=goals, starts=starts)
    obs = world.reset()
    shots = []
    for step in tqdm(range(1, steps[-1] + 1), desc=f"{args.formation} N={args.n}", unit="step"):
        res = world.step(control(obs, world))
        obs = res.observation
        if step in steps:
            pos, vel = world.positions[0].copy(), world.velocities[0].copy()
            shots.append((step * cfg.control_timestep, pos,
                          snapshot(cfg, pos, vel, goals, world.claim_relay(0), step)))
    rows = []
    fig, axes = plt.subplots(len(shots), 1, figsize=(12, 4.2 * len(shots)), squeeze=False)
    for ax, (t, pos, s) in zip(axes[:, 0], shots, strict=True):
        movers = np.flatnonzero(~s["seated"])
        aimed = movers[s["claims"][movers] >= 0]
        trip = np.linalg.norm(goals[s["claims"][aimed]] - pos[aimed], axis=1)
        rows.append({"time": t, "coverage": float(s["covered"].mean()),
                     "movers": int(len(movers)), "free_goals": int((~s["covered"]).sum()),
                     "mean_trip": float(trip.mean()) if len(trip) else 0.0,
                     "longest_trip": float(trip.max()) if len(trip) else 0.0,
                     "relay_hops": relay_hops(pos, cfg.goal_claims or cfg.degree)})
        ax.scatter(*goals[s["covered"]].T, s=2, c="lightgray", label="covered goal")
        ax.scatter(*goals[~s["covered"]].T, s=6, c="tab:orange", label="free goal")
        for r in aimed[::3]:
            ax.plot(*np.stack([pos[r], goals[s["claims"][r]]]).T, lw=0.3, c="tab:red", alpha=0.4)
        sc = ax.scatter(*pos[movers].T, s=4, c=s["speed"][movers], cmap="viridis", vmin=0,
                        vmax=cfg.max_speed, label="mover (colour: speed)")
        ax.set_aspect("equal")
        ax.set_title(f"t = {t:.0f} s: coverage {rows[-1]['coverage']:.3f}, {len(movers)} movers, "
                     f"{rows[-1]['free_goals']} free goals, claims {rows[-1]['mean_trip']:.1f} m "
                     f"away on average", fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
    fig.colorbar(sc, ax=axes[:, 0].tolist(), shrink=0.5, label="speed (m/s)")
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "snapshots.png", dpi=80, bbox_inches="tight")
    (args.out / "snapshots.json").write_text(json.dumps(
        {"policy": args.policy, "formation": args.formation, "n_robots": args.n,
         "seed": args.seed, "rows": rows}, indent=1))
    for r in rows:
        print(f"t = {r['time']:6.1f} s  coverage {r['coverage']:.3f}  movers {r['movers']:5d}  "
              f"free goals {r['free_goals']:5d}  trip to claim {r['mean_trip']:.1f} m "
              f"(longest {r['longest_trip']:.1f}), relay {r['relay_hops']} hops")
    print(f"wrote {args.out / 'snapshots.png'} and {args.out / 'snapshots.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
