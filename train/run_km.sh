#!/usr/bin/env bash
# K/M study: train the 7 specs of train/km/ (K = 1..4 at M = 4; M = 1..3 at K = 3), then
# evaluate them all. Each run resumes if killed; a finished run is skipped.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
for spec in train/km/*.toml; do
  out="results/km/$(basename "$spec" .toml)"
  if [ -f "$out/train_summary.json" ] && grep -q '"finished": true' "$out/train_summary.json"; then
    continue
  fi
  "$BIN/gpg-mujoco" train "$spec" --out "$out" --resume --no-progress
done
"$BIN/gpg-mujoco" study --study km --checkpoints results/km --out results/studies "$@"
