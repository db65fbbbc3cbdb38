"""Tests of the shared evaluation metrics (coverage vs strict success, records, summaries)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from gpg_mujoco import cli
from gpg_mujoco.controllers import make_controller, policy_controller
from gpg_mujoco.evaluation import load_task, rollout, summarize, wilson
from gpg_mujoco.gpg.policy import PolicyConfig, build_policy, save_policy
from gpg_mujoco.sim.observation import ObservationLayout

torch.set_num_threads(1)

KEYS = {"method", "task", "n_robots", "seed", "coverage_success", "strict_success",
        "coverage", "collisions", "collided_pairs", "robots_touched", "time_to_goals",
        "decision_time", "code_version"}


def small(**over):
    return load_task("disks/single_integrator_3", episode_steps=60, **over)


def fixed_assignment(obs, world):
    """Drive robot i straight to goal i (a fixed, not optimal, assignment)."""
    delta = world.goals - world.positions
    dist = np.linalg.norm(delta, axis=-1, keepdims=True)
    return delta / np.maximum(dist, 0.3)


def test_fixed_assignment_covers():
    recs = rollout(fixed_assignment, small(goals={"name": "line", "spacing": 1.0},
                                           starts={"name": "line", "spacing": 1.0}),
                   episodes=3, seed=0, batch_size=3)
    assert all(r["coverage_success"] for r in recs)
    assert all(r["coverage"] == 1.0 for r in recs)
    assert all(0 < r["time_to_goals"] <= 3.0 for r in recs)


def test_collision_breaks_strict_but_not_coverage():
    # Two robots swap places along a line: the straight paths collide head-on, yet both
    # goals end up covered (the contact onset is counted, robots then slide past).
    cfg = load_task("disks/single_integrator_3", n_robots=2, sense_robots=1, degree=1,
                    episode_steps=100)

    def swap(obs, world):
        delta = world.goals - world.positions
        dist = np.linalg.norm(delta, axis=-1, keepdims=True)
        a = delta / np.maximum(dist, 0.3)
        a[..., 1] += 0.05 * np.array([1.0, -1.0])[None, :]  # break the symmetry
        return a

    from gpg_mujoco.sim.world import DiskWorld

    class Fixed(DiskWorld):
        pass

    starts = np.array([[-1.0, 0.0], [1.0, 0.0]])
    goals = starts[::-1].copy()
    world = Fixed(cfg.replace(reward="coverage"), batch_size=1, goals=goals, starts=starts)
    obs = world.reset()
    collisions = 0
    for _ in range(cfg.episode_steps):
        res = world.step(swap(obs, world))
        obs = res.observation
        collisions += int(res.info["collisions"][0])
    assert collisions >= 1
    assert bool(res.info["all_covered"][0])
    assert not bool(res.info["success"][0])  # the world's strict flag agrees
    # And the evaluation records say the same on the same fixed layout.
    import gpg_mujoco.evaluation as ev

    orig = ev.DiskWorld
    ev.DiskWorld = lambda c, batch_size, seed, threads: Fixed(c, batch_size, goals=goals,
                                                              starts=starts, threads=threads)
    try:
        rec = rollout(swap, cfg, episodes=1, seed=0, batch_size=1)[0]
    finally:
        ev.DiskWorld = orig
    assert rec["coverage_success"] and not rec["strict_success"]
    assert rec["collisions"] >= 1 and rec["robot_collisions"] >= 1
    assert rec["robots_touched"] == 1.0  # both robots of the swap took part in an onset
    assert 1 <= rec["collided_pairs"] <= rec["collisions"]


def test_records_are_well_formed_and_summary():
    cfg = small()
    policy = build_policy(PolicyConfig(hidden=(8,), taps=2),
                          ObservationLayout.from_config(cfg).size, 2)
    recs = rollout(policy_controller(policy), cfg, episodes=5, seed=1, batch_size=2,
                   method="gpg", task="disks/single_integrator_3")
    assert len(recs) == 5 and all(KEYS <= set(r) for r in recs)
    for r in recs:
        assert isinstance(r["coverage_success"], bool)
        assert r["strict_success"] <= r["coverage_success"]
        assert math.isnan(r["time_to_goals"]) or r["time_to_goals"] > 0
    s = summarize(recs)
    assert s["episodes"] == 5
    lo, hi = s["coverage_success"]["ci95"]
    assert 0 <= lo <= s["coverage_success"]["mean"] <= hi <= 1
    # same seed, same episodes
    again = rollout(policy_controller(policy), cfg, episodes=5, seed=1, batch_size=2)
    assert [r["coverage"] for r in again] == [r["coverage"] for r in recs]


def test_expert_baselines_succeed():
    for method in ("capt_replan", "capt", "hungarian"):
        s = summarize(rollout(make_controller(method), small(), episodes=4, seed=0))
        assert s["coverage_success"]["mean"] == 1.0, method


def test_robot_separation_push_restores_a_gap_and_removal_alone_does_not():
    """Removal only stops closing; `push` drives robots inside the margin apart (linear in the
    gap, zero at the margin) and leaves robots beyond it alone."""
    from types import SimpleNamespace

    from gpg_mujoco.controllers.scripted import separate_robots

    cfg = load_task("disks/single_integrator_3")
    r = cfg.robot_radius
    # robots 0 and 1 with a 5 cm gap on the x axis, robot 2 far away (the rule reads only
    # the config and the positions)
    world = SimpleNamespace(config=cfg, positions=np.array([[[0.0, 0.0], [2 * r + 0.05, 0.0],
                                                             [3.0, 3.0]]]))
    v = np.zeros((1, 3, 2))
    v[0, 0] = [0.4, 0.0]   # robot 0 heads into robot 1
    stopped = separate_robots(world, v, margin=0.2)
    assert stopped[0, 0, 0] == pytest.approx(0.4 * (1 - 0.75))   # 75 % of closing removed
    np.testing.assert_array_equal(stopped[0, 1:], 0.0)
    pushed = separate_robots(world, v, margin=0.2, push=0.5)
    assert pushed[0, 0, 0] == pytest.approx(0.1 - 0.75 * 0.5)     # now moves away
    assert pushed[0, 1, 0] == pytest.approx(0.75 * 0.5)
    np.testing.assert_array_equal(pushed[0, 2], 0.0)
    np.testing.assert_array_equal(pushed[..., 1], 0.0)


def test_obstacle_push_moves_a_resting_robot_out_of_the_margin():
    from types import SimpleNamespace

    from gpg_mujoco.controllers.scripted import avoid_obstacles

    cfg = load_task("disks/obstacles_5")
    gap = 0.1  # robot 0 rests 10 cm from the first obstacle's surface; robot 1 is far away
    reach = cfg.robot_radius + cfg.obstacle_radius
    obstacles = np.zeros((1, cfg.n_obstacles, 2)) + 50.0
    obstacles[0, 0] = [0.0, 0.0]
    world = SimpleNamespace(config=cfg, obstacles=obstacles,
                            positions=np.array([[[reach + gap, 0.0], [-9.0, -9.0]]]))
    rest = np.zeros((1, 2, 2))
    np.testing.assert_array_equal(avoid_obstacles(world, rest, margin=0.3), 0.0)
    pushed = avoid_obstacles(world, rest, margin=0.3, push=0.5)
    np.testing.assert_allclose(pushed[0, 0], [0.5 * (1 - gap / 0.3), 0.0])  # straight out
    np.testing.assert_array_equal(pushed[0, 1], 0.0)


def test_wilson_interval():
    lo, hi = wilson(50, 100)
    assert lo == pytest.approx(0.404, abs=1e-3) and hi == pytest.approx(0.596, abs=1e-3)


def test_cli_evaluate_uses_checkpoint_task(tmp_path, capsys):
    cfg = load_task("disks/single_integrator_3")
    layout = ObservationLayout.from_config(cfg)
    pc = PolicyConfig(hidden=(8,), taps=2)
    (tmp_path / "shipped").mkdir()
    path = save_policy(tmp_path / "shipped" / "policy.pt", build_policy(pc, layout.size, 2), pc,
                       metadata={"observation_layout": layout.to_dict(),
                                 "task": "disks/single_integrator_3", "task_overrides": {}})
    out = tmp_path / "e.json"
    assert cli.main(["evaluate", "--policy", str(path), "--episodes", "2",
                     "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["summary"]["task"] == "disks/single_integrator_3"
    assert len(data["records"]) == 2
    # A shipped policy folder works like the file inside it.
    assert cli.main(["evaluate", "--policy", str(tmp_path / "shipped"), "--episodes", "2",
                     "--json", str(out)]) == 0
    assert json.loads(out.read_text())["summary"]["policy"] == str(path)
    # Another task senses what the policy was trained on (3-robot sensing on 5 robots) ...
    assert cli.main(["evaluate", "--policy", str(path), "--task", "disks/single_integrator_5",
                     "--episodes", "1", "--json", str(out)]) == 0
    summary = json.loads(out.read_text())["summary"]
    assert summary["n_robots"] == 5 and summary["task_overrides"]["sense_robots"] == 1
    # ... and a checkpoint whose stored layout disagrees with its task is refused.
    bad = dict(layout.to_dict(), sense_goals=1)
    path = save_policy(tmp_path / "bad.pt", build_policy(pc, layout.size - 3, 2), pc,
                       metadata={"observation_layout": bad,
                                 "task": "disks/single_integrator_3", "task_overrides": {}})
    capsys.readouterr()
    assert cli.main(["evaluate", "--policy", str(path), "--episodes", "1"]) == 2
    assert "layout mismatch" in capsys.readouterr().err


def test_coverage_trace_samples_coverage_over_time():
    cfg = small(goals={"name": "line", "spacing": 1.0}, starts={"name": "line", "spacing": 1.0})
    plain = rollout(fixed_assignment, cfg, episodes=2, seed=0, batch_size=2)
    traced = rollout(fixed_assignment, cfg, episodes=2, seed=0, batch_size=2, trace_every=1)
    traces = [t["coverage_trace"] for t in traced]
    for p, t in zip(plain, traced, strict=True):
        assert "coverage_trace" not in p
        trace = t.pop("coverage_trace")
        assert len(trace) == cfg.episode_steps
        assert trace[-1] == t["coverage"] == 1.0        # last sample is the final step
        first = trace.index(1.0)                         # first step with every goal covered
        assert (first + 1) * cfg.control_timestep == pytest.approx(t["time_to_goals"])
        t.pop("decision_time"), p.pop("decision_time")
        t.pop("decision_time_per_episode"), p.pop("decision_time_per_episode")
        assert t == p                                    # tracing changes nothing else
    at = rollout(fixed_assignment, cfg, episodes=2, seed=0, batch_size=2, trace_every=1,
                 coverage_at=(3, 17, 10_000))
    for trace, a in zip(traces, at, strict=True):
        assert a["coverage_at"] == [[3, trace[2]], [17, trace[16]]]  # past the end: left out
    with pytest.raises(ValueError, match="trace_every"):
        rollout(fixed_assignment, cfg, episodes=1, trace_every=-1)


def test_path_to_95_is_the_drive_to_the_goals_without_the_jitter_on_them():
    cfg = small().replace(episode_steps=150)

    def jitter_on_goal(obs, world):  # straight to goal i, then side to side on it
        action = fixed_assignment(obs, world)
        near = np.linalg.norm(world.goals - world.positions, axis=-1) < 0.5 * cfg.goal_radius
        action[..., 0] += np.where(near, (-1.0) ** world.steps[:, None], 0.0)
        return action

    straight = rollout(fixed_assignment, cfg, episodes=2, seed=0, batch_size=2)
    jitter = rollout(jitter_on_goal, cfg, episodes=2, seed=0, batch_size=2)
    still = rollout(lambda obs, world: np.zeros_like(world.positions), cfg, episodes=1, seed=0)
    for s, j in zip(straight, jitter, strict=True):
        assert s["coverage"] == 1.0
        assert 0 < s["path_to_95"] <= s["path_length"] < 1.1 * s["path_to_95"]  # it stops
        assert j["path_to_95"] == pytest.approx(s["path_to_95"], rel=0.05)
        assert j["path_length"] > 1.5 * j["path_to_95"]        # the jitter is all after 95 %
    assert math.isnan(still[0]["path_to_95"]) and still[0]["coverage"] < 0.95


def test_transfer_horizon_scales_with_crossings():
    from gpg_mujoco.studies import transfer

    base = transfer.base_config("word", 30, None)
    goals, starts = transfer.layout("word", 30, 0, base)
    two = transfer.episode_steps(goals, starts, base)
    four = transfer.episode_steps(goals, starts, base, crossings=4.0)
    extra = 10.0 / base.control_timestep
    assert four - extra == pytest.approx(2 * (two - extra), abs=2)
    with pytest.raises(ValueError, match="crossings"):
        transfer.episode_steps(goals, starts, base, crossings=0.0)
    rec = transfer.transfer_cell({"formation": "word", "n_robots": 30, "method": "local_greedy",
                                  "seed": 0, "crossings": 4.0})
    assert rec["steps"] == four
    assert len(rec["coverage_trace"]) == four // round(5.0 / base.control_timestep)
    # coverage at 2 crossings is read at exactly that step: the 2-crossing episode's end
    short = transfer.transfer_cell({"formation": "word", "n_robots": 30,
                                    "method": "local_greedy", "seed": 0, "crossings": 2.0})
    assert short["steps"] == two
    assert rec["coverage_2x"] == short["coverage"] == short["coverage_2x"]
    # Robots touched: whole robots, none without an onset, at most two per onset.
    touched = rec["robots_touched"] * 30
    assert touched == pytest.approx(round(touched))
    assert (rec["collisions"] == 0) == (round(touched) == 0)
    assert round(touched) <= 2 * rec["collisions"]
    # Colliding pairs: each a first onset, so never more than the onsets; every touched
    # robot is in one, and one pair touches at most two robots.
    assert (rec["collided_pairs"] == 0) == (rec["collisions"] == 0)
    assert rec["collided_pairs"] <= rec["collisions"]
    assert round(touched) <= 2 * rec["collided_pairs"]


def test_transfer_rows_give_the_vo_share_of_gpg_vo_only(tmp_path):
    """The study's GPG+VO rows report the share of robot-steps the backup drove, in [0, 1];
    rows of methods without the layer say so ("-") rather than 0."""
    import math

    from gpg_mujoco.studies import transfer

    rows = transfer.run_study(f"{transfer.DEFAULT_POLICY}/policy.pt", ["word"], [10], 1,
                              ["gpg", "gpg_vo"], tmp_path, progress=False, crossings=1.0)
    by = {r["method"]: r for r in rows}
    assert math.isnan(by["gpg"]["vo_share"])
    assert 0.0 < by["gpg_vo"]["vo_share"] <= 1.0
    cells = [line for line in (tmp_path / "cells.jsonl").read_text().splitlines()
             if '"gpg_vo"' in line]
    import json

    rec = json.loads(cells[0])["record"]
    assert by["gpg_vo"]["vo_share"] == rec["interventions"] / (rec["steps"] * 10)
    assert by["gpg_vo"]["pairs_per_robot"] == rec["collided_pairs"] / 10
    table = (tmp_path / "transfer.md").read_text().splitlines()
    assert table[0].endswith("| VO share |")
    assert table[2].endswith("| - |") and not table[3].endswith("| - |")


def test_vo_options_reach_the_layer_and_bad_ones_are_refused(tmp_path):
    """`gpg-mujoco transfer --vo KEY=VALUE`: TOML values, passed to the safety layer of the
    gpg_vo cells only; unknown options and options for methods without a layer fail early."""
    import json

    from gpg_mujoco.controllers import make_controller
    from gpg_mujoco.safety import VOSafetyLayer
    from gpg_mujoco.studies import transfer

    assert transfer.parse_options(["lag_compensation=false", "horizon=0.5"]) == {
        "lag_compensation": False, "horizon": 0.5}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        transfer.parse_options(["horizon"])
    with pytest.raises(ValueError, match="not a TOML value"):
        transfer.parse_options(["horizon=fast"])
    layer = make_controller("local_greedy_vo", vo={"lag_compensation": False, "horizon": 0.5})
    assert isinstance(layer, VOSafetyLayer)
    assert layer.lag_compensation is False and layer.horizon == 0.5
    with pytest.raises(ValueError, match=r"unknown vo option\(s\) \['horizn'\]"):
        make_controller("local_greedy_vo", vo={"horizn": 0.5})
    with pytest.raises(ValueError, match="apply to methods gpg_vo and local_greedy_vo"):
        make_controller("greedy", vo={"horizon": 0.5})
    policy = f"{transfer.DEFAULT_POLICY}/policy.pt"
    with pytest.raises(ValueError, match="unknown vo option"):
        transfer.run_study(policy, ["word"], [10], 1, ["gpg_vo"], tmp_path / "bad",
                           progress=False, vo={"horizn": 0.5})
    with pytest.raises(ValueError, match="need a method among"):
        transfer.run_study(policy, ["word"], [10], 1, ["gpg"], tmp_path / "bad",
                           progress=False, vo={"horizon": 0.5})
    transfer.run_study(policy, ["word"], [10], 1, ["gpg", "gpg_vo"], tmp_path, progress=False,
                       crossings=1.0, vo={"lag_compensation": False})
    cells = [json.loads(line)["cell"] for line in
             (tmp_path / "cells.jsonl").read_text().splitlines()]
    assert {c["method"]: c.get("vo") for c in cells} == {
        "gpg": None, "gpg_vo": {"lag_compensation": False}}


_TIMING = ("decision_time", "decision_time_per_episode", "chunk")


def _outcomes(records: list[dict]) -> list[str]:
    """Records less their timings, as JSON (so NaN equals NaN)."""
    return [json.dumps({k: v for k, v in r.items() if k not in _TIMING}, sort_keys=True)
            for r in records]


@pytest.mark.parametrize("method, stochastic", [("gpg", False), ("gpg", True), ("capt", False),
                                                ("orca", False), ("gpg_vo", False)])
def test_an_evaluation_episode_is_the_same_in_any_batch(method, stochastic):
    # Episode i depends on (seed, i) alone: its layout, its physics (through contacts: the
    # obstacles task, 5 robots) and, sampled, its policy noise.
    from gpg_mujoco.gpg.policy import load_policy

    policy, ckpt = load_policy("assets/policies/obstacles_5/policy.pt")
    config = load_task("disks/obstacles_5", **ckpt["metadata"].get("task_overrides", {}))
    config = config.replace(episode_steps=80)
    runs = {}
    for batch in (1, 2, 5):
        controller = make_controller(method, policy, deterministic=not stochastic)
        records = rollout(controller, config, episodes=5, seed=31, batch_size=batch,
                          method=method)
        runs[batch] = records
    assert _outcomes(runs[1]) == _outcomes(runs[2]) == _outcomes(runs[5])
    outcomes = {(r["coverage"], r["time_to_95"], r["time_to_goals"]) for r in runs[1]}
    assert len(outcomes) > 1  # five different layouts


def test_stochastic_evaluation_is_reproducible_and_differs_from_the_mean():
    from gpg_mujoco.gpg.policy import load_policy

    policy, ckpt = load_policy("assets/policies/single_integrator_5/policy.pt")
    config = load_task("disks/single_integrator_5", episode_steps=60,
                       **ckpt["metadata"]["task_overrides"])
    a, b, mean = (rollout(make_controller("gpg", policy, deterministic=d), config, episodes=3,
                          seed=5, batch_size=3) for d in (False, False, True))
    assert _outcomes(a) == _outcomes(b)
    assert _outcomes(a) != _outcomes(mean)


def test_suite_gymnasium_and_evaluate_start_the_same_episode_from_a_seed():
    import gymnasium as gym

    from gpg_mujoco import suite
    from gpg_mujoco.envs.gymnasium_env import register_all
    from gpg_mujoco.sim.world import DiskWorld

    config = load_task("disks/obstacles_5")
    evaluated = DiskWorld(config, batch_size=4, seed=77)  # what `evaluate --seed 77` resets
    evaluated.reset()
    env = suite.load("disks", "obstacles_5", task_kwargs={"seed": 77})
    env.reset()
    register_all()
    gym_env = gym.make("gpg_mujoco/disks-obstacles_5-v0")
    gym_env.reset(seed=77)
    for world in (env.physics, gym_env.unwrapped.world):
        np.testing.assert_array_equal(world.goals[0], evaluated.goals[0])
        np.testing.assert_array_equal(world.positions[0], evaluated.positions[0])
        np.testing.assert_array_equal(world.obstacles[0], evaluated.obstacles[0])
    assert not np.array_equal(evaluated.goals[0], evaluated.goals[1])
