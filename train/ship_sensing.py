"""Ship a policy's weights unchanged under other sensing: no training, new task overrides.

    python train/ship_sensing.py transfer_free_goals_crowd_push --name NAME \
        --set goal_claims=32 [--note TEXT] [--reproduce-eval CMD ...] [--out DIR]

A sensing option that keeps the observation layout (e.g. `goal_claims`, which only chooses
which free goal fills the first slot) can be tried on a trained policy as it is. Writes
assets/policies/NAME/{policy.pt, metadata.json} (or DIR/NAME: an ablation, not shipped): the
source's checkpoint with the overrides added to its metadata, so every command that loads NAME
senses as it was measured.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import tomllib
from pathlib import Path

import torch

from gpg_mujoco.evaluation import code_version
from gpg_mujoco.resources import shipped_policy
from gpg_mujoco.sim.observation import ObservationLayout
from gpg_mujoco.tasks import trained_world


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source", help="a shipped policy's name")
    ap.add_argument("--name", required=True)
    ap.add_argument("--set", nargs="+", required=True, metavar="KEY=VALUE",
                    help="sensing overrides, values in TOML")
    ap.add_argument("--note", default="")
    ap.add_argument("--reproduce-eval", nargs="*", default=[])
    ap.add_argument("--out", default="assets/policies",
                    help="folder for NAME/ (default: the shipped policies)")
    args = ap.parse_args()
    src = shipped_policy(args.source)
    ckpt = torch.load(src, map_location="cpu", weights_only=False)
    meta = dict(ckpt["metadata"])
    overrides = dict(meta.get("task_overrides") or {})
    for pair in args.set:
        key, sep, value = pair.partition("=")
        if not sep:
            sys.exit(f"--set takes KEY=VALUE, got {pair!r}")
        overrides[key] = tomllib.loads(f"v = {value}")["v"]
    meta["task_overrides"] = overrides
    world = trained_world(meta)     # refuses an override the task does not take
    if ObservationLayout.from_config(world).to_dict() != meta.get("observation_layout"):
        sys.exit(f"--set {args.set} changes the observation layout: the weights would not fit")
    meta["name"] = args.name
    ckpt["metadata"] = meta
    ship = Path(args.out) / args.name
    ship.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, ship / "policy.pt")
    src_meta = json.loads((src.parent / "metadata.json").read_text())
    out = {
        "name": args.name,
        "weights_of": args.source,
        "task": meta.get("task"), "task_overrides": overrides,
        "policy_config": ckpt.get("policy_config"),
        "observation_layout": meta.get("observation_layout"),
        "recipe": f"the weights of {args.source}, unchanged, sensing with "
                  + ", ".join(args.set) + f" ({src_meta.get('recipe')})",
        "training_wall_s": src_meta.get("training_wall_s"),
        "code_version": code_version(),
        "note": args.note,
        "reproduce_train": f"python train/ship_sensing.py {args.source} --name {args.name} "
                           f"--set {' '.join(shlex.quote(pair) for pair in args.set)}"
                           + ("" if args.out == "assets/policies" else f" --out {args.out}"),
        "reproduce_eval": args.reproduce_eval,
    }
    (ship / "metadata.json").write_text(json.dumps(out, indent=1))
    print(f"wrote {ship}")


if __name__ == "__main__":
    main()
