"""The evaluation protocol: which seeds choose, which seeds report.

A number is only as honest as the seeds behind it. Three disjoint streams:

- **training** draws its layouts from per-iteration, per-chunk seeds (`rollouts.chunk_seed`):
  lists that start with the iteration index, never a single integer below;
- **validation** (`VALIDATION_SEED`): every choice (hyper-parameters, checkpoints, variants,
  "does this recipe work?") is made on it. `gpg-mujoco evaluate` uses it unless told otherwise;
- **test** (`TEST_SEED`): only the final evaluation of shipped policies and baselines reads
  it (`gpg-mujoco evaluate --split test`, `train/evaluate_shipped.py`), on at least
  `TEST_EPISODES` episodes, reported with 95 % intervals (Wilson for success rates).

Evaluation episode i of a split is laid out from (seed, i) (`world.DiskWorld`), so a split is
the same set of episodes for every method and every batch size.
"""

from __future__ import annotations

VALIDATION_SEED = 2026       # the seed earlier shipped numbers were reported (and tuned) on
TEST_SEED = 20_261_220       # read by the final evaluation only: choose nothing on it
TEST_EPISODES = 500
SPLITS = {"validation": VALIDATION_SEED, "test": TEST_SEED}
# The transfer study's episodes are seeds 0, 1, ... (its tables were tuned on those) on the
# validation split, and TEST_SEED, TEST_SEED + 1, ... on the test split.
TRANSFER_FIRST_SEED = {"validation": 0, "test": TEST_SEED}


def split_seed(split: str) -> int:
    """The seed of a named split ("validation" or "test")."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
    return SPLITS[split]
