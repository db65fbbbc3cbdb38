"""Ship a transfer policy: copy a run's policy.pt, record its provenance.

    python train/ship_transfer.py RUN_DIR SPEC --name NAME [--note TEXT]
        [--init POLICY]   (the warm start RUN_DIR was trained from, for the reproduce line)
        [--reproduce-eval CMD ...]   (the commands that measure it)

RUN_DIR holds the policy.pt written by `gpg-mujoco train SPEC --out RUN_DIR`.
Writes assets/policies/NAME/{policy.pt, metadata.json}. metadata.json holds provenance (the
recipe is SPEC, whose stages policy.pt also carries) and the reproduce commands only; the
measured tables are the study's own files (`gpg-mujoco transfer --out DIR` writes transfer.md
and transfer.json).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import torch

from gpg_mujoco.evaluation import code_version
from gpg_mujoco.gpg.training import load_spec

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ship import describe  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("spec")
    ap.add_argument("--name", required=True)
    ap.add_argument("--note", default="")
    ap.add_argument("--reproduce-eval", nargs="*", default=[])
    ap.add_argument("--init", default=None, help="the --init policy the run was trained from")
    args = ap.parse_args()
    run, spec = Path(args.run), Path(args.spec)
    ship = Path("assets/policies") / args.name
    ship.mkdir(parents=True, exist_ok=True)
    shutil.copy(run / "policy.pt", ship / "policy.pt")
    ckpt = torch.load(ship / "policy.pt", map_location="cpu", weights_only=False)
    meta = ckpt["metadata"]
    out = {
        "name": args.name,
        "task": meta.get("task"), "task_overrides": meta.get("task_overrides"),
        "policy_config": ckpt.get("policy_config"),
        "observation_layout": meta.get("observation_layout"),
        "recipe": f"{spec.as_posix()}: " + " -> ".join(describe(st) for st in load_spec(spec)),
        "training_wall_s": meta.get("training_wall_s"),
        "code_version": code_version(),
        "note": args.note,
        "reproduce_train": f"gpg-mujoco train {spec.as_posix()} --out {run.as_posix()}"
                           + (f" --init {args.init}" if args.init else ""),
        "reproduce_eval": args.reproduce_eval,
    }
    (ship / "metadata.json").write_text(json.dumps(out, indent=1))
    print(f"shipped {ship}")


if __name__ == "__main__":
    main()
