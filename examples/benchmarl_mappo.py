"""MAPPO from BenchMARL on disks/single_integrator_5, judged by the suite's own protocol.

    python examples/benchmarl_mappo.py                    # 30 min of training (one CPU thread)
    python examples/benchmarl_mappo.py --quick            # under 2 min, a smoke run
    python examples/benchmarl_mappo.py --algorithm ippo --budget-min 10

The robots sense what the shipped single_integrator_5 policy senses (its task_overrides) and
train on its recipe's world (shaped reward, collision penalty 5, 100-step episodes,
train/single_integrator_5.toml). One MLP actor shared by every robot reads only the robot's
own local features; MAPPO's critic sees every robot's. Training stops at the wall-clock
budget (or --max-frames); the deterministic actor is then run by `evaluation.rollout` on the
validation split (episodes 0..99 of seed protocol.VALIDATION_SEED, 200-step episodes, the
unshaped reward), and coverage success is printed with its Wilson 95 % interval. Written to
--out: curve.png (training return and validation coverage vs frames), result.json (config,
curve, the evaluation summary and records) and actor.pt (the actor's state dict).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import warnings
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from gpg_mujoco.envs.benchmarl_task import (
    TrainingCurve,
    cpu_experiment,
    disks_task,
    evaluate_actor,
    run_experiment,
)
from gpg_mujoco.evaluation import code_version, format_summary
from gpg_mujoco.protocol import SPLITS, split_seed

# The shipped policy's training world (train/single_integrator_5.toml), not its sensing,
# which disks_task takes from the shipped metadata.
TRAIN_WORLD = {"reward": "shaped", "collision_penalty": 5.0, "episode_steps": 100}


def plot_curve(points: list[dict[str, Any]], path: Path, title: str, curve_label: str) -> None:
    """Training return and validation coverage against frames (wall time on the top axis)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_r, ax_c) = plt.subplots(1, 2, figsize=(10, 4))
    mega = [p["frames"] / 1e6 for p in points]
    ax_r.plot(mega, [p["train_return"] for p in points])
    ax_r.set(xlabel="frames (millions of env steps)", ylabel="mean training episode return",
             title="training (shaped reward)")
    evals = [p for p in points if "coverage_success" in p]
    if evals:
        x = [p["frames"] / 1e6 for p in evals]
        ax_c.plot(x, [p["coverage_success"] for p in evals], "o-", label="coverage success")
        ax_c.plot(x, [p["coverage"] for p in evals], "s--", label="goals covered")
        ax_c.legend(loc="upper left")
    ax_c.set_ylim(-0.02, 1.02)
    ax_c.set_xlabel("frames (millions of env steps)")
    ax_c.set_title(curve_label, fontsize=10, pad=28)
    if points and points[-1]["frames"] > 0:
        rate = points[-1]["wall_s"] / points[-1]["frames"] * 1e6
        top = ax_c.secondary_xaxis("top", functions=(lambda f: f * rate, lambda s: s / rate))
        top.set_xlabel("training wall s", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="single_integrator_5", help="a disks task name")
    p.add_argument("--algorithm", choices=("mappo", "ippo"), default="mappo")
    p.add_argument("--budget-min", type=float, default=30.0,
                   help="training wall-clock minutes (the curve's evaluations included)")
    p.add_argument("--max-frames", type=int, default=None, help="also stop after these frames")
    p.add_argument("--quick", action="store_true",
                   help="a smoke run: 1.5 min of training, 5 curve points")
    p.add_argument("--seed", type=int, default=0, help="training seed (layouts and weights)")
    p.add_argument("--envs", type=int, default=64, help="episodes collected per iteration")
    p.add_argument("--epochs", type=int, default=10, help="PPO passes over each batch")
    p.add_argument("--minibatch", type=int, default=1600, help="frames per PPO minibatch")
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--hidden", type=int, nargs="+", default=[128, 128], help="actor MLP")
    p.add_argument("--split", choices=sorted(SPLITS), default="validation")
    p.add_argument("--episodes", type=int, default=100, help="final evaluation episodes")
    p.add_argument("--curve-episodes", type=int, default=20,
                   help="validation episodes per learning-curve point (0: none)")
    p.add_argument("--curve-points", type=int, default=15, help="about this many curve points")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--out", default=None, help="default results/benchmarl/<task>_<algorithm>")
    args = p.parse_args(argv)
    if args.quick:
        args.budget_min, args.curve_points = min(args.budget_min, 1.5), 5
    if args.seed in SPLITS.values():
        raise SystemExit(f"--seed {args.seed} is an evaluation split's seed; train on another")
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore", message=".*missing transforms required by the policy")
    out = Path(args.out or f"results/benchmarl/{args.task}_{args.algorithm}")
    out.mkdir(parents=True, exist_ok=True)

    task = disks_task(args.task, **TRAIN_WORLD)
    seconds = 60.0 * args.budget_min
    curve = TrainingCurve(task, seconds, args.max_frames, seconds / args.curve_points,
                          args.curve_episodes, args.split)
    with tempfile.TemporaryDirectory(prefix="benchmarl_") as folder:
        exp = cpu_experiment(task, args.algorithm, args.seed, envs=args.envs,
                             epochs=args.epochs, minibatch=args.minibatch, lr=args.lr,
                             gamma=args.gamma,
                             hidden=tuple(args.hidden), folder=folder, callbacks=[curve])
        tqdm.write(f"{args.algorithm} on disks/{args.task} {task.config}: "
                   f"{exp.config.on_policy_collected_frames_per_batch} frames per iteration, "
                   f"budget {args.budget_min:g} min")
        points = run_experiment(exp, curve)
    print()
    wall = points[-1]["wall_s"] if points else 0.0

    summary, records = evaluate_actor(exp.policy, task, args.episodes, split=args.split,
                                      method=f"benchmarl_{args.algorithm}", progress=True)
    cs = summary["coverage_success"]
    lo, hi = cs["ci95"]
    print(format_summary(summary))
    print(f"\n{args.algorithm.upper()} (BenchMARL) on disks/{args.task} after "
          f"{exp.total_frames} frames, {len(points)} iterations, {wall:.0f} s: "
          f"coverage success {cs['mean']:.3f} (95% Wilson [{lo:.3f}, {hi:.3f}]) on "
          f"{summary['episodes']} {args.split} episodes (seed {split_seed(args.split)})")

    torch.save(exp.policy.state_dict(), out / "actor.pt")
    plot_curve(points, out / "curve.png",
               f"BenchMARL {args.algorithm.upper()} on disks/{args.task}: final coverage "
               f"success {cs['mean']:.2f} [{lo:.2f}, {hi:.2f}] ({summary['episodes']} "
               f"{args.split} episodes)",
               f"deterministic actor, {args.split} episodes 0..{args.curve_episodes - 1}")
    result = {
        "task": f"disks/{args.task}", "task_config": task.config,
        "evaluation_config": task.evaluation_config().to_dict(),
        "args": vars(args), "algorithm": args.algorithm,
        "frames": exp.total_frames, "iterations": len(points), "train_wall_s": wall,
        "versions": _versions(), "code_version": code_version(),
        "curve": points, "summary": summary, "records": records,
    }
    (out / "result.json").write_text(json.dumps(result, indent=1, default=str))
    print(f"wrote {out / 'curve.png'}, {out / 'result.json'}, {out / 'actor.pt'}")
    return result


def _versions() -> dict[str, str]:
    from importlib.metadata import version

    return {name: version(name) for name in ("benchmarl", "torchrl", "tensordict", "torch")}


if __name__ == "__main__":
    main()
