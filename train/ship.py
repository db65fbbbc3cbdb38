"""Train a spec (unless already trained), evaluate it on 100 fresh episodes, ship it.

    python train/ship.py train/single_integrator_5.toml [--skip-train]

Writes results/training/<name>/ (run dir: log.csv, tb/, checkpoint.pt) and
assets/policies/<name>/{policy.pt, metadata.json, eval.json}. The evaluation is exactly
`gpg-mujoco evaluate --policy assets/policies/<name>/policy.pt --episodes 100 --seed 2026`.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import torch

from gpg_mujoco.evaluation import code_version, load_task, policy_controller, rollout, summarize
from gpg_mujoco.observation import ObservationLayout
from gpg_mujoco.policy import load_policy
from gpg_mujoco.training import load_spec, train

EVAL_SEED = 2026


def describe(stage) -> str:
    parts = []
    if stage.imitation is not None:
        im = stage.imitation
        parts.append(f"DAgger {im.iterations} it to {im.expert} {im.expert_kwargs}")
    if stage.iterations:
        parts.append(f"GPG policy gradient {stage.iterations} it x {stage.batch_episodes} "
                     f"episodes, lr {stage.lr}, {stage.reward} reward, collision penalty "
                     f"{stage.collision_penalty}, {stage.baseline} baseline, {stage.credit} "
                     f"credit" + (", PPO" if stage.ppo else "")
                     + (f", behaviour-cloning anchor {stage.bc.coef} x MSE to {stage.bc.expert}"
                        if stage.bc else "")
                     + (f", VO safety layer in the loop ({stage.safety.penalty} per overridden "
                        f"robot-step)" if stage.safety else ""))
    return f"{stage.name}: " + " + ".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("spec")
    ap.add_argument("--skip-train", action="store_true")
    ap.add_argument("--name", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    spec = Path(args.spec)
    name = args.name or spec.stem
    run = Path("results/training") / name
    stages = load_spec(spec)
    t0 = time.time()
    if not args.skip_train:
        train(stages, run, resume=True, progress=False)
    print(f"{name}: trained in {time.time() - t0:.0f} s", flush=True)
    ship = Path("assets/policies") / name
    ship.mkdir(parents=True, exist_ok=True)
    shutil.copy(run / "policy.pt", ship / "policy.pt")
    shutil.copy(spec, ship / "recipe.toml")
    last = stages[-1]
    cfg = load_task(last.task, **last.task_overrides)
    policy, ckpt = load_policy(ship / "policy.pt",
                               expected_layout=ObservationLayout.from_config(cfg).to_dict())
    recs = rollout(policy_controller(policy), cfg, 100, EVAL_SEED, 50, method="gpg",
                   task=last.task)
    s = summarize(recs)
    s["task_overrides"] = dict(last.task_overrides)
    (ship / "eval.json").write_text(json.dumps({"summary": s}, indent=1))
    meta = ckpt["metadata"]
    out = {
        "name": name, "task": last.task, "task_overrides": dict(last.task_overrides),
        "policy_config": ckpt["policy_config"], "observation_layout": meta["observation_layout"],
        "recipe": "see recipe.toml: " + " -> ".join(describe(st) for st in stages),
        "training_wall_s": meta["training_wall_s"],
        "code_version": code_version(),
        "evaluation": {
            "episodes": 100, "seed": EVAL_SEED, "reward": "coverage (eq. 2, unshaped)",
            "coverage_success": s["coverage_success"], "strict_success": s["strict_success"],
            "collisions_per_episode": s["collisions"],
            "collision_convention": "contact onsets, robot-robot + robot-obstacle",
            "time_to_goals_s": s["time_to_goals"],
        },
        "reproduce_train": f"gpg-mujoco train {spec.as_posix()} --out results/training/{name}",
        "reproduce_eval": f"gpg-mujoco evaluate --policy assets/policies/{name}/policy.pt "
                          f"--episodes 100 --seed {EVAL_SEED}",
    }
    (ship / "metadata.json").write_text(json.dumps(out, indent=1))
    print(f"{name}: coverage {s['coverage_success']['mean']:.2f} strict "
          f"{s['strict_success']['mean']:.2f} collisions {s['collisions']['mean']:.2f} "
          f"wall {meta['training_wall_s']:.0f} s", flush=True)


if __name__ == "__main__":
    main()
