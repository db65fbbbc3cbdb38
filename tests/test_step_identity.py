"""Speed work must not move a robot: a transfer cell's trajectory, hashed, pins the numbers.

One episode of the transfer study (the shipped transfer policy, `random` goals, N = 300, so the
KD-tree paths of sensing and contact counting run), stepped 40 control steps. The hash covers
every position, the features and graph the policy saw, and every contact count, so any change
to physics, sensing, contacts or the policy's arithmetic shows. The digest was computed on
this suite's machines (x86-64, the pinned torch CPU wheel and MuJoCo); a different CPU family
or library version may round differently, which is what this test is there to notice.
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch

from gpg_mujoco.gpg.policy import load_policy
from gpg_mujoco.sim import observation
from gpg_mujoco.sim.world import DiskWorld
from gpg_mujoco.studies.transfer import DEFAULT_POLICY, base_config, layout

STEPS = 40
DIGEST = "0ed163fa63443b6b1b88f20b53f35d0d5ed16fdf474fc7d317238e71c39c8df9"


def cell_digest(threads: int = 1) -> str:
    policy, ckpt = load_policy(f"{DEFAULT_POLICY}/policy.pt")
    cfg = base_config("random", 300, ckpt["metadata"])
    goals, starts = layout("random", 300, 0, cfg)
    world = DiskWorld(cfg, goals=goals, starts=starts, threads=threads)
    h = hashlib.sha256()
    obs = world.reset()
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with torch.inference_mode():
            for _ in range(STEPS):
                h.update(obs["features"].tobytes())
                h.update(obs["graph"].tobytes())
                action = policy.act(torch.from_numpy(obs["features"]),
                                    torch.from_numpy(obs["graph"]), deterministic=True)
                result = world.step(action.numpy().astype(np.float64))
                obs = result.observation
                h.update(world.positions.tobytes())
                h.update(result.info["collisions_per_robot"].tobytes())
                h.update(result.reward.tobytes())
    finally:
        torch.set_num_threads(before)
    return h.hexdigest()


def test_transfer_cell_trajectory_is_bit_identical_at_one_thread():
    assert cell_digest(1) == DIGEST


def test_two_threads_give_the_same_trajectory(monkeypatch):
    """Threads split the sensing's KD-tree queries and run contact counting beside them, and
    torch's intra-op threads split the policy's rows: none of it may change a number. (The
    split threshold is lowered so this N = 300 cell takes the split path.)"""
    monkeypatch.setattr(observation, "_MIN_SPLIT", 1)
    assert cell_digest(2) == DIGEST
