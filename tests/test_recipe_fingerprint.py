"""A shipped recipe trains what it says at today's code: the first iterations of the cheapest
recipe (train/single_integrator_3.toml) match a committed fingerprint.

The fingerprint (tests/data/single_integrator_3_fingerprint.json) holds, after 5 DAgger
iterations, the sum and the norm of every weight tensor and the training log's losses. Any
change to the physics, the layouts, the expert, the observation or the update moves them far
beyond the tolerance (floating-point differences between CPUs stay below it). After such a
change, retrain and ship every policy from its recipe, then rewrite the fingerprint:

    python tests/test_recipe_fingerprint.py --write
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import torch

from gpg_mujoco.gpg.training import load_spec, train

ROOT = Path(__file__).resolve().parent.parent
RECIPE = ROOT / "train" / "single_integrator_3.toml"
FINGERPRINT = ROOT / "tests" / "data" / "single_integrator_3_fingerprint.json"
ITERATIONS = 5  # the recipe checkpoints every 5 iterations


def fingerprint(out: Path) -> dict:
    train(load_spec(RECIPE), out, progress=False, max_iterations=ITERATIONS)
    state = torch.load(out / "checkpoint.pt", weights_only=False)["policy"]
    with open(out / "log.csv") as f:
        rows = list(csv.DictReader(f))
    losses = [float(r["loss"]) for r in rows if r.get("loss") not in (None, "")]
    return {"iterations": ITERATIONS, "losses": losses,
            "weights": {k: [float(v.double().sum()), float(v.double().norm())]
                        for k, v in state.items()}}


def test_cheapest_recipe_matches_its_committed_fingerprint(tmp_path):
    want = json.loads(FINGERPRINT.read_text())
    got = fingerprint(tmp_path / "run")
    assert got["iterations"] == want["iterations"]
    assert len(got["losses"]) == len(want["losses"]) == ITERATIONS
    for a, b in zip(got["losses"], want["losses"], strict=True):
        assert abs(a - b) <= 1e-4 * max(1.0, abs(b)), (got["losses"], want["losses"])
    assert got["weights"].keys() == want["weights"].keys()
    for name, (s, n) in want["weights"].items():
        gs, gn = got["weights"][name]
        assert abs(gs - s) <= 1e-4 * max(1.0, abs(s)), name
        assert abs(gn - n) <= 1e-4 * max(1.0, abs(n)), name


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit("usage: python tests/test_recipe_fingerprint.py --write")
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        FINGERPRINT.parent.mkdir(parents=True, exist_ok=True)
        FINGERPRINT.write_text(json.dumps(fingerprint(Path(tmp) / "run"), indent=1) + "\n")
    print(f"wrote {FINGERPRINT}")
