"""MAPPO from BenchMARL on disks/single_integrator_5, judged by the suite's own protocol.

    python examples/benchmarl_mappo.py --also-test        # 30 min of training (one CPU thread)
    python examples/benchmarl_mappo.py --quick            # under 2 min, a smoke run
    python examples/benchmarl_mappo.py --algorithm ippo --budget-min 10

The robots sense what the shipped single_integrator_5 policy senses (its task_overrides: 3
nearest free goals, 3 nearest robots) and train on its recipe's world (shaped reward,
100-step episodes, train/single_integrator_5.toml), except for the reward each robot gets:
by default "free_approach", how much closer it came this step to its nearest free goal, minus
0.5 per collision onset it took part in (envs/torchrl_env.py; --robot-reward team gives
every robot the team's shaped reward, as before, with which MAPPO learnt nothing in 30 min:
docs/results/benchmarl_mappo.md). One MLP actor shared by every robot reads only the robot's
own local features; MAPPO's critic sees every robot's. BenchMARL's PPO defaults otherwise
(lr 3e-4, gamma 0.99, initial std 1.0), with advantage normalisation on. Training stops at
the wall-clock budget (or --max-frames); the deterministic actor is then run by
`evaluation.rollout` on the validation split (episodes 0..99 of seed
protocol.VALIDATION_SEED, 200-step episodes, the unshaped reward), and coverage success is
printed with its Wilson 95 % interval (--also-test: then once on the test split too).
Written to --out: curve.png (training return and validation coverage vs frames),
result.json (config, curve, the evaluation summaries and records) and actor.pt (the actor's
state dict).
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

from gpg_mujoco.envs.benchmarl_task import (  # first: it lets benchmarl import
    TrainingCurve,
    cpu_experiment,
    disks_task,
    evaluate_actor,
    run_experiment,
)
from gpg_mujoco.envs.torchrl_env import ROBOT_REWARDS
from gpg_mujoco.evaluation import code_version, format_summary
from gpg_mujoco.protocol import SPLITS, split_seed

# The shipped policy's training world (train/single_integrator_5.toml: shaped reward,
# 100-step episodes), not its sensing, which disks_task takes from the shipped metadata; but
# each robot is rewarded for its own approach to its nearest free goal ("free_approach",
# envs/torchrl_env.py), metres per step, so the collision penalty per onset is 0.5 (the
# shipped recipe's 5 is set against the team's summed distances, about 10x larger).
TRAIN_WORLD = {"reward": "shaped", "collision_penalty": 0.5, "episode_steps": 100}
ROBOT_REWARD = "free_approach"


def plot_curve(points: list[dict[str, Any]], path: Path, title: str, curve_label: str,
               reward_label: str = "shaped reward") -> None:
    """Training return and validation coverage against frames (wall time on the top axis)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_r, ax_c) = plt.subplots(1, 2, figsize=(10, 4))
    mega = [p["frames"] / 1e6 for p in points]
    ax_r.plot(mega, [p["train_return"] for p in points])
    ax_r.set(xlabel="frames (millions of env steps)", ylabel="mean training episode return",
             title=f"training: {reward_label}")
    ax_r.title.set_fontsize(9)
    evals = [p for p in points if "coverage_success" in p]
    if evals:
        x = [p["frames"] / 1e6 for p in evals]
        ax_c.plot(x, [p["coverage_success"] for p in evals], "o-", label="coverage success")
        ax_c.plot(x, [p["coverage"] for p in evals], "s--", label="goals covered")
        ax_c.legend(loc="lower right")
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
    p.add_argument("--robot-reward", choices=ROBOT_REWARDS, default=ROBOT_REWARD,
                   help="each robot's training reward (envs/torchrl_env.py)")
    p.add_argument("--collision-penalty", type=float, default=TRAIN_WORLD["collision_penalty"])
    p.add_argument("--episode-steps", type=int, default=TRAIN_WORLD["episode_steps"],
                   help="training horizon (evaluation keeps the task's)")
    p.add_argument("--init-std", type=float, default=None,
                   help="actor's initial std before the tanh (BenchMARL's: 1.0)")
    p.add_argument("--entropy-coef", type=float, default=None)
    p.add_argument("--lmbda", type=float, default=None, help="GAE lambda (BenchMARL's: 0.9)")
    p.add_argument("--clip-epsilon", type=float, default=None)
    p.add_argument("--split", choices=sorted(SPLITS), default="validation")
    p.add_argument("--episodes", type=int, default=100, help="final evaluation episodes")
    p.add_argument("--curve-episodes", type=int, default=50,
                   help="validation episodes per learning-curve point (0: none)")
    p.add_argument("--curve-points", type=int, default=30, help="about this many curve points")
    p.add_argument("--also-test", action="store_true",
                   help="also evaluate the final actor on the test split (once, at the end)")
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

    world = TRAIN_WORLD | {"collision_penalty": args.collision_penalty,
                           "episode_steps": args.episode_steps}
    task = disks_task(args.task, robot_reward=args.robot_reward, **world)
    seconds = 60.0 * args.budget_min
    curve = TrainingCurve(task, seconds, args.max_frames, seconds / args.curve_points,
                          args.curve_episodes, args.split)
    with tempfile.TemporaryDirectory(prefix="benchmarl_") as folder:
        exp = cpu_experiment(task, args.algorithm, args.seed, envs=args.envs,
                             epochs=args.epochs, minibatch=args.minibatch, lr=args.lr,
                             gamma=args.gamma, hidden=tuple(args.hidden),
                             init_std=args.init_std, entropy_coef=args.entropy_coef,
                             lmbda=args.lmbda, clip_epsilon=args.clip_epsilon,
                             folder=folder, callbacks=[curve])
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

    test = None
    if args.also_test and args.split != "test":
        t_summary, t_records = evaluate_actor(exp.policy, task, args.episodes, split="test",
                                              method=f"benchmarl_{args.algorithm}")
        tcs = t_summary["coverage_success"]
        print(f"test split: coverage success {tcs['mean']:.3f} (95% Wilson "
              f"[{tcs['ci95'][0]:.3f}, {tcs['ci95'][1]:.3f}]) on {t_summary['episodes']} "
              f"episodes (seed {split_seed('test')})")
        test = {"summary": t_summary, "records": t_records}

    torch.save(exp.policy.state_dict(), out / "actor.pt")
    plot_curve(points, out / "curve.png",
               f"BenchMARL {args.algorithm.upper()} on disks/{args.task}: final coverage "
               f"success {cs['mean']:.2f} [{lo:.2f}, {hi:.2f}] ({summary['episodes']} "
               f"{args.split} episodes)",
               f"deterministic actor, {args.split} episodes 0..{args.curve_episodes - 1}",
               f"{args.robot_reward} reward per robot, collision penalty "
               f"{args.collision_penalty:g}")
    result = {
        "task": f"disks/{args.task}", "task_config": task.config,
        "evaluation_config": task.evaluation_config().to_dict(),
        "args": vars(args), "algorithm": args.algorithm,
        "frames": exp.total_frames, "iterations": len(points), "train_wall_s": wall,
        "versions": _versions(), "code_version": code_version(),
        "curve": points, "summary": summary, "records": records, "test": test,
    }
    (out / "result.json").write_text(json.dumps(result, indent=1, default=str))
    print(f"wrote {out / 'curve.png'}, {out / 'result.json'}, {out / 'actor.pt'}")
    return result


def _versions() -> dict[str, str]:
    from importlib.metadata import version

    return {name: version(name) for name in ("benchmarl", "torchrl", "tensordict", "torch")}


if __name__ == "__main__":
    main()
