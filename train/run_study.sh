#!/bin/sh
# Train, evaluate and ship every setting in turn (one training process at a time).
set -e
cd "$(dirname "$0")/.."
for n in 5 3 10; do
  for s in single_integrator point_mass obstacles; do
    .venv/bin/python train/ship.py "train/${s}_${n}.toml"
  done
done
# The paper's pure recipe (GPG and VPG from scratch, paper sensing) on single_integrator_5.
.venv/bin/python train/ship.py experiments/pure_policy_gradient/pure_gpg_single_integrator_5.toml
.venv/bin/python train/ship.py experiments/pure_policy_gradient/pure_vpg_single_integrator_5.toml
.venv/bin/python experiments/pure_policy_gradient/plot_curves.py
.venv/bin/python train/evaluate_shipped.py
