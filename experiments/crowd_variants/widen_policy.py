"""Give a trained policy the sensed robots' relative velocities as extra, unused inputs.

    python experiments/crowd_variants/widen_policy.py SRC --out DIR

SRC is a policy folder or .pt sensing no robot velocities. DIR/policy.pt is the same policy
on the layout with `sense_robot_velocities = true` (the velocity block is the layout's last):
zero weights on the new inputs, so it acts exactly as SRC until training gives them weight.
It is the `--init` of a fine-tuning stage whose tasks sense the velocities, so the stage
starts from the trained behaviour rather than from scratch.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from gpg_mujoco.gpg.policy import PolicyConfig, load_policy, save_policy, widen_inputs
from gpg_mujoco.sim.observation import ObservationLayout
from gpg_mujoco.tasks import trained_world


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("src", type=Path)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    src = args.src / "policy.pt" if args.src.is_dir() else args.src
    policy, ckpt = load_policy(src)
    meta = dict(ckpt["metadata"])
    old = ObservationLayout.from_config(trained_world(meta))  # the sensing it was trained on
    if old.robot_velocities:
        raise SystemExit(f"{src}: needs a policy trained without robot velocities, "
                         f"got layout {old.to_dict()}")
    if old.size != policy.obs_dim:
        raise SystemExit(f"{src}: layout {old.to_dict()} has {old.size} features, the policy "
                         f"takes {policy.obs_dim}")
    new = dataclasses.replace(old, robot_velocities=True)
    config = PolicyConfig.from_dict(ckpt["policy_config"])
    wide = widen_inputs(policy, config, new.size - old.size)
    meta["observation_layout"] = new.to_dict()
    meta["task_overrides"] = {**dict(meta.get("task_overrides") or {}),
                              "sense_robot_velocities": True}
    meta["widened_from"] = str(src)
    meta.pop("transfer", None)  # measured on the old layout's policy, not this file
    path = save_policy(args.out / "policy.pt", wide, config, meta)
    print(f"wrote {path}: {policy.obs_dim} -> {wide.obs_dim} inputs "
          f"(+ {new.size - old.size} robot velocities, zero weights)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
