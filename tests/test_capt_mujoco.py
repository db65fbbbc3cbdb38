"""CAPT executed in the MuJoCo world through its tracking controller.

On instances whose starts and goals are pairwise more than 2*sqrt(2)*R apart, CAPT's
trajectories are collision-free (Turpin et al. 2014); here they are *tracked* by the world's
actuators (single integrator: velocity servo; point mass: force with joint damping) and must
stay collision-free in simulation and cover every goal at the end.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from gpg_mujoco.baselines.capt import (
    CAPTController,
    CAPTSeparationWarning,
    plan_capt,
    separation_ok,
)
from gpg_mujoco.controllers import make_controller
from gpg_mujoco.evaluation import rollout, summarize
from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.world import DiskWorld

R = 0.1
SEP = 2 * math.sqrt(2) * R * 1.05   # 5% above the CAPT condition


def _config(dynamics: str, n: int, steps: int) -> WorldConfig:
    return WorldConfig(n_robots=n, dynamics=dynamics, robot_radius=R, sense_robots=2,
                       degree=2, episode_steps=steps, min_start_separation=SEP,
                       min_goal_separation=SEP)


def _plan(cfg: WorldConfig, starts: np.ndarray, goals: np.ndarray):
    if cfg.dynamics == "single_integrator":
        return plan_capt(starts, goals, v_max=0.9 * cfg.max_speed, robot_radius=R)
    # Cubic profile: leave headroom for the drag feed-forward and the feedback terms.
    return plan_capt(starts, goals, v_max=0.8 * cfg.max_speed, a_max=0.5 * cfg.max_accel,
                     profile="cubic", robot_radius=R)


def run_capt(cfg: WorldConfig, seed: int, batch: int) -> dict[str, np.ndarray]:
    """Plan CAPT per episode, track it in the world until every plan ended + 1.5 s."""
    world = DiskWorld(cfg, batch_size=batch, seed=seed)
    world.reset()
    pos0 = world.positions
    ctrls = []
    with warnings.catch_warnings():
        warnings.simplefilter("error", CAPTSeparationWarning)   # the instances must qualify
        for b in range(batch):
            assert separation_ok(pos0[b], world.goals[b], R)
            plan = _plan(cfg, pos0[b], world.goals[b])
            drag = cfg.drag / cfg.robot_mass if cfg.dynamics == "point_mass" else 0.0
            ctrls.append(CAPTController.from_config(plan, cfg, drag=drag))
    t_end = max(c.plan.t_f for c in ctrls) + 1.5
    steps = math.ceil(t_end / cfg.control_timestep)
    assert steps <= cfg.episode_steps, "episode too short for the plans"
    collisions = np.zeros(batch, dtype=np.int64)
    min_gap = np.inf
    for k in range(steps):
        t = k * cfg.control_timestep
        pos, vel = world.positions, world.velocities
        act = np.stack([c(t, pos[b], vel[b]) for b, c in enumerate(ctrls)])
        res = world.step(act)
        collisions += res.info["collisions"]
        p = world.positions
        d = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1) + np.eye(cfg.n_robots) * 1e9
        min_gap = min(min_gap, float(d.min()))
    return {"collisions": collisions, "all_covered": res.info["all_covered"],
            "min_distance": min_gap, "t_f": np.array([c.plan.t_f for c in ctrls])}


@pytest.mark.parametrize("dynamics,n", [("single_integrator", 20), ("point_mass", 10)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_capt_zero_collisions_in_mujoco(dynamics: str, n: int, seed: int) -> None:
    cfg = _config(dynamics, n, steps=320)
    out = run_capt(cfg, seed=seed, batch=6)
    assert out["collisions"].sum() == 0, out
    assert out["min_distance"] > 2 * R, out["min_distance"]
    assert out["all_covered"].all(), out


def test_capt_baseline_through_shared_rollout() -> None:
    """evaluation's CAPT controller (what the studies run) on qualifying instances."""
    cfg = _config("single_integrator", 20, steps=320)
    s = summarize(rollout(make_controller("capt"), cfg, episodes=8, seed=3, batch_size=8))
    assert s["collisions"]["mean"] == 0
    assert s["coverage_success"]["mean"] == 1.0


def test_separation_warning_on_violating_instance() -> None:
    starts = np.stack([np.arange(6) * 0.25, np.zeros(6)], axis=1)      # 0.25 < 2.83 R
    goals = np.stack([np.arange(6) * 0.5, np.full(6, 3.0)], axis=1)
    assert not separation_ok(starts, goals, R)
    with pytest.warns(CAPTSeparationWarning, match="starts min pairwise distance"):
        _plan(_config("single_integrator", 6, 200), starts, goals)
    # The same check fires for a world sampled with the default (too small) separation.
    cfg = WorldConfig(n_robots=6, starts={"name": "line", "spacing": 0.25},
                      goals={"name": "line", "spacing": 0.5, "center": [0.0, 3.0]})
    world = DiskWorld(cfg)
    world.reset()
    with pytest.warns(CAPTSeparationWarning):
        _plan(cfg, world.positions[0], world.goals[0])
