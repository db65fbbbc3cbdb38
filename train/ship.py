"""Train a spec (unless already trained), check it on the validation split, ship it.

    python train/ship.py train/single_integrator_5.toml [--skip-train]

Writes results/training/<name>/ (run dir: log.csv, tb/, checkpoint.pt) and
assets/policies/<name>/{policy.pt, metadata.json}: the recipe is the spec itself, whose
stages policy.pt carries (tests/test_shipped_policies.py checks they agree). The check printed is
`gpg-mujoco evaluate --policy assets/policies/<name> --episodes 100` (validation seeds);
the numbers a policy is reported with come from `train/evaluate_shipped.py` (test seeds).
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import torch

from gpg_mujoco.controllers import policy_controller
from gpg_mujoco.evaluation import load_task, rollout, summarize
from gpg_mujoco.gpg.policy import load_policy
from gpg_mujoco.gpg.training import load_spec, train
from gpg_mujoco.protocol import VALIDATION_SEED
from gpg_mujoco.sim.observation import ObservationLayout


def describe(stage) -> str:
    parts = []
    if stage.imitation is not None:
        im = stage.imitation
        parts.append(f"DAgger {im.iterations} it to {im.expert} {im.expert_kwargs}")
    if stage.iterations:
        parts.append(f"GPG policy gradient {stage.iterations} it x {stage.batch_episodes} "
                     f"episodes, lr {stage.lr}, {stage.world['reward']} reward, collision "
                     f"penalty {stage.world['collision_penalty']}, {stage.baseline} baseline, "
                     f"{stage.credit} "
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
    last = stages[-1]
    cfg = load_task(last.task, **last.task_overrides)
    policy, ckpt = load_policy(ship / "policy.pt",
                               expected_layout=ObservationLayout.from_config(cfg).to_dict())
    recs = rollout(policy_controller(policy), cfg, 100, VALIDATION_SEED, 50, method="gpg",
                   task=last.task)
    s = summarize(recs)
    meta = ckpt["metadata"]
    out = {
        "name": name, "task": last.task, "task_overrides": dict(last.task_overrides),
        "policy_config": ckpt["policy_config"], "observation_layout": meta["observation_layout"],
        "recipe": f"{spec.as_posix()}: " + " -> ".join(describe(st) for st in stages),
        "training_wall_s": meta["training_wall_s"],
        "code_version": meta["code_version"],  # the code it was trained at
        "reproduce_train": f"gpg-mujoco train {spec.as_posix()} --out results/training/{name}",
        "evaluation": "eval.json (test split, train/evaluate_shipped.py)",
    }
    (ship / "metadata.json").write_text(json.dumps(out, indent=1))
    print(f"{name} (validation): coverage {s['coverage_success']['mean']:.2f} strict "
          f"{s['strict_success']['mean']:.2f} collisions {s['collisions']['mean']:.2f} "
          f"wall {meta['training_wall_s']:.0f} s", flush=True)


if __name__ == "__main__":
    main()
