"""Tests of the GPG training loop: returns, determinism, checkpoints and resume."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
import torch

from gpg_mujoco.gpg.policy import load_policy
from gpg_mujoco.gpg.rollouts import clearance, collect
from gpg_mujoco.gpg.training import (
    BCConfig,
    ImitationConfig,
    TrainConfig,
    advantages,
    hold_value,
    imitation_update,
    load_spec,
    load_state,
    pg_update,
    reward_to_go,
    train,
)
from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.reward import difference_reward, hold_reward

torch.set_num_threads(1)


WORLD_KEYS = ({f.name for f in dataclasses.fields(WorldConfig)}
              - {f.name for f in dataclasses.fields(TrainConfig)})


def tiny_spec(**over) -> dict:
    """A few-second spec; WorldConfig-only fields among `over` go to its world table."""
    world = {"episode_steps": 8, **{k: over.pop(k) for k in list(over) if k in WORLD_KEYS}}
    defaults = {
        "task": "disks/single_integrator_3",
        "batch_episodes": 4,
        "world": world,
        "seed": 3,
        "policy": {"kind": "gnn", "hidden": [8], "taps": 2},
        "iterations": 2,
        "lr": 1e-2,
    }
    defaults.update(over)
    return {"defaults": defaults}


def synthetic_batch(t: int, b: int, n: int, d: int) -> tuple[dict, torch.Generator]:
    """Random features on a fully connected graph of n robots (T x B team-steps), and the
    generator to draw the rest of the batch from."""
    gen = torch.Generator().manual_seed(0)
    return {"features": torch.randn(t, b, n, d, generator=gen),
            "graph": torch.arange(n).repeat(t, b, 1)[..., None].expand(t, b, n, 2).clone(),
            }, gen


def weights(path) -> dict[str, torch.Tensor]:
    policy, _ = load_policy(path)
    return policy.state_dict()


def test_reward_to_go_hand_example():
    r = np.array([[1.0], [0.0], [2.0]])
    g = reward_to_go(r, 0.5)[:, 0].tolist()
    assert g == pytest.approx([1 + 0.5 * 0 + 0.25 * 2, 0 + 0.5 * 2, 2.0])


def test_advantage_time_baseline_is_normalised():
    ret = torch.tensor([[1.0, 3.0], [10.0, 14.0]], dtype=torch.float64)
    adv = advantages(ret, "time")
    # per-step mean removed: [[-1, 1], [-2, 2]], then normalised over everything
    expected = torch.tensor([[-1.0, 1.0], [-2.0, 2.0]], dtype=torch.float64)
    expected = (expected - expected.mean()) / expected.std()
    assert torch.allclose(adv, expected, atol=1e-6)


def test_hold_reward_is_the_rest_state_reward():
    goals = np.array([[[0.0, 0.0], [2.0, 0.0]]])
    robots = np.array([[[0.0, 0.1], [2.0, 1.0]]])  # one on its goal, one 1 m off
    assert hold_reward(goals, robots, "shaped", 0.15).tolist() == pytest.approx([-0.55])
    assert hold_reward(goals, robots, "coverage", 0.15).tolist() == [1.0]


def test_hold_value_hand_example():
    h = np.array([[-1.0], [-1.0], [-2.0]])  # T = 3 steps, one episode
    v = hold_value(h, 0.5)[:, 0].tolist()
    assert v == pytest.approx([-1.75, -1.5, -2.0])  # sums of 1, 0.5, 0.25 / 1, 0.5 / 1


def test_hold_baseline_removes_what_standing_still_earns():
    # Two episodes whose returns differ only by what their start states earn at rest: the
    # time baseline sees a spread, the hold baseline sees none.
    hold = torch.tensor([[-4.0, -1.0], [-3.0, -0.5]], dtype=torch.float64)
    gain = torch.tensor([[0.5, 0.5], [0.2, 0.2]], dtype=torch.float64)
    returns = hold + gain
    assert advantages(returns, "time").abs().max() > 0.5
    assert torch.allclose(advantages(returns, "hold", hold), torch.zeros(2, 2, dtype=hold.dtype))
    with pytest.raises(ValueError, match="hold"):
        advantages(returns, "hold")
    with pytest.raises(ValueError, match="baseline must be one of"):
        TrainConfig(baseline="critic")


def test_collect_records_the_hold_reward_of_each_observed_state():
    from gpg_mujoco.gpg.policy import PolicyConfig, build_policy
    from gpg_mujoco.sim.world import DiskWorld

    cfg = TrainConfig(**tiny_spec()["defaults"])
    world = DiskWorld(cfg.world_config(), batch_size=2, seed=0)
    world.seed_episodes([5])
    obs = world.reset()  # the state collect starts from with the same seed
    start = hold_reward(world.goals, world.positions, "shaped", world.config.goal_radius)
    policy = build_policy(PolicyConfig(kind="gnn", hidden=(8,), taps=2),
                          obs_dim=obs["features"].shape[-1], action_dim=2)
    start_shares = difference_reward(world.goals, world.positions)
    batch = collect(policy, world, [5], extras=("hold", "robot"))
    # the state after step t is the one observed at t + 1: its rest reward is that step's
    # shaped reward without the collision penalty, for the team and for each robot
    for hold, rewards, first in ((batch["hold_rewards"], batch["rewards"], start),
                                 (batch["robot_hold_rewards"], batch["robot_rewards"],
                                  start_shares)):
        assert hold.shape == rewards.shape and hold.shape[:2] == (8, 2)
        np.testing.assert_allclose(hold[0], first)
        assert (hold[1:] >= rewards[:-1] - 1e-12).all()
        assert np.isclose(hold[1:], rewards[:-1]).mean() > 0.5
    assert batch["robot_rewards"].shape == (8, 2, 3)
    plain = collect(policy, world, [5])  # nothing extra unless asked for
    assert plain["hold_rewards"] is None and plain["robot_rewards"] is None
    np.testing.assert_array_equal(plain["rewards"], batch["rewards"])
    with pytest.raises(ValueError, match="unknown extras"):
        collect(policy, world, [5], extras=("critic",))


def test_clearance_is_the_gap_to_the_nearest_robot_or_obstacle_surface():
    from gpg_mujoco.evaluation import load_task
    from gpg_mujoco.sim.world import DiskWorld

    cfg = load_task("disks/obstacles_5", sense_robots=4)
    world = DiskWorld(cfg, batch_size=3, seed=1)
    gap = clearance(world.reset(), cfg)
    p, o = world.positions, world.obstacles
    rr = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1) + np.diag(np.full(5, np.inf))
    ro = np.linalg.norm(p[:, :, None] - o[:, None], axis=-1)
    want = np.minimum(rr.min(2) - 2 * cfg.robot_radius,
                      ro.min(2) - cfg.robot_radius - cfg.obstacle_radius)
    np.testing.assert_allclose(gap, want, atol=1e-12)
    # DAgger batches carry it per robot-step when asked for, and only then
    from gpg_mujoco.gpg.policy import PolicyConfig, build_policy
    from gpg_mujoco.sim.observation import ObservationLayout
    policy = build_policy(PolicyConfig(hidden=(8,), taps=2),
                          obs_dim=ObservationLayout.from_config(cfg).size, action_dim=2)
    small = DiskWorld(cfg.replace(episode_steps=3), batch_size=2, seed=1)
    batch = collect(policy, small, [4], expert="safe_hungarian", extras=("clearance",))
    assert batch["clearance"].shape == (3, 2, 5)
    small.seed_episodes([4])  # the state collect starts from with that seed
    np.testing.assert_allclose(batch["clearance"][0].numpy(),
                               clearance(small.reset(), cfg).astype(np.float32))
    assert collect(policy, small, [4], expert="safe_hungarian")["clearance"] is None
    # a robot that senses nothing has no gap to anything
    blind = load_task("disks/single_integrator_3", sense_robots=0)
    assert np.isinf(clearance(DiskWorld(blind, seed=0).reset(), blind)).all()


def test_near_contact_weighting_changes_only_the_near_samples_weight():
    from gpg_mujoco.gpg.policy import PolicyConfig, build_policy

    t, b, n, d = 4, 2, 3, 5
    batch, gen = synthetic_batch(t, b, n, d)
    batch.update(labels=torch.randn(t, b, n, 2, generator=gen),
                 clearance=torch.rand(t, b, n, generator=gen))

    def step(im, clearance=None):
        torch.manual_seed(0)
        policy = build_policy(PolicyConfig(hidden=(8,), taps=2), obs_dim=d, action_dim=2)
        data = dict(batch) if clearance is None else {**batch, "clearance": clearance}
        imitation_update(policy, torch.optim.SGD(policy.parameters(), lr=0.1), data, im, [1])
        return torch.cat([q.detach().flatten() for q in policy.parameters()])

    im = dict(epochs=1, minibatch=10**6)
    plain = step(ImitationConfig(**im))
    assert torch.equal(step(ImitationConfig(**im, near_weight=1.0)), plain)
    # nobody near contact: the weighted mean is the plain mean
    far = torch.full((t, b, n), 5.0)
    torch.testing.assert_close(step(ImitationConfig(**im, near_weight=10.0), far), plain)
    assert not torch.allclose(step(ImitationConfig(**im, near_weight=10.0)), plain)
    for bad in ({"near_weight": 0.5}, {"near_weight": math.nan}, {"near_gap": -0.1}):
        with pytest.raises(ValueError, match="imitation.near_"):
            ImitationConfig(**bad)


def test_spec_stages_override_defaults():
    spec = tiny_spec()
    spec["stages"] = [{"name": "a", "imitation": {"iterations": 1}}, {"name": "b", "lr": 0.1}]
    stages = load_spec(spec)
    assert [s.name for s in stages] == ["a", "b"]
    assert stages[0].imitation.iterations == 1 and stages[1].imitation is None
    spec["defaults"]["ppo"] = {"epochs": 2}  # would silently apply to no stage
    with pytest.raises(ValueError, match=r"\['ppo'\] in \[defaults\]"):
        load_spec(spec)
    assert stages[1].lr == 0.1 and stages[0].lr == 1e-2
    with pytest.raises(ValueError, match="unknown field"):
        load_spec({"defaults": {"learning_rate": 1}})


def test_determinism_two_iterations(tmp_path):
    stages = load_spec(tiny_spec())
    a = train(stages, tmp_path / "a", progress=False)
    b = train(stages, tmp_path / "b", progress=False)
    wa, wb = weights(a), weights(b)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    other = train(load_spec(tiny_spec(seed=4)), tmp_path / "c", progress=False)
    assert not all(torch.equal(wa[k], weights(other)[k]) for k in wa)


def test_near_contact_weighted_dagger_trains_end_to_end(tmp_path):
    def run(name, **near):
        im = {"expert": "safe_hungarian", "iterations": 2, "epochs": 1, **near}
        spec = tiny_spec(task="disks/single_integrator_5", iterations=0, imitation=im)
        return weights(train(load_spec(spec), tmp_path / name, progress=False))

    plain, near = run("plain"), run("near", near_weight=10.0, near_gap=0.3)
    assert not all(torch.equal(plain[k], near[k]) for k in plain)


def test_bc_anchor_batch_is_the_policys_own_episode_labelled_by_the_expert():
    from gpg_mujoco.controllers import expert
    from gpg_mujoco.evaluation import load_task
    from gpg_mujoco.gpg.policy import PolicyConfig, build_policy
    from gpg_mujoco.sim.observation import ObservationLayout
    from gpg_mujoco.sim.world import DiskWorld

    cfg = load_task("disks/single_integrator_3", episode_steps=5)
    torch.manual_seed(0)
    policy = build_policy(PolicyConfig(hidden=(8,), taps=2),
                          obs_dim=ObservationLayout.from_config(cfg).size, action_dim=2)
    world = DiskWorld(cfg, batch_size=2, seed=0)
    pg = collect(policy, world, [7])
    anchored = collect(policy, world, [7], expert="safe_hungarian", sample=True)
    # the same sampled actions and rewards as the plain policy-gradient batch ...
    torch.testing.assert_close(anchored["actions"], pg["actions"], rtol=0, atol=0)
    np.testing.assert_array_equal(anchored["rewards"], pg["rewards"])
    # ... plus the expert's action in each visited state (not executed)
    world.seed_episodes([7])
    world.reset()
    first = expert("safe_hungarian")(world)
    np.testing.assert_allclose(anchored["labels"][0].numpy(), first.astype(np.float32))
    assert not torch.allclose(anchored["labels"], anchored["actions"])


def test_bc_anchor_pulls_the_policy_mean_towards_the_labels():
    from gpg_mujoco.gpg.policy import PolicyConfig, build_policy

    t, b, n, d = 6, 4, 3, 5
    batch, gen = synthetic_batch(t, b, n, d)
    batch.update(actions=torch.randn(t, b, n, 2, generator=gen),
                 labels=torch.randn(t, b, n, 2, generator=gen).clamp(-1, 1),
                 rewards=torch.randn(t, b, generator=gen).numpy())

    def run(bc, steps=30, ppo=None):
        torch.manual_seed(0)
        policy = build_policy(PolicyConfig(hidden=(16,), taps=2), obs_dim=d, action_dim=2)
        cfg = TrainConfig(bc=bc, ppo=ppo)
        opt = torch.optim.Adam(policy.parameters(), lr=1e-2)
        stats = [pg_update(policy, opt, batch, cfg, n) for _ in range(steps)]
        with torch.no_grad():
            mean = policy(batch["features"].flatten(0, 1), batch["graph"].flatten(0, 1))
        err = float((mean - batch["labels"].flatten(0, 1)).pow(2).sum(-1).mean())
        return err, stats

    plain, _ = run(None)
    anchored, stats = run({"coef": 100.0})
    assert anchored < 0.5 * plain  # the anchor, not the policy gradient, decides the mean
    assert stats[-1]["bc_loss"] < stats[0]["bc_loss"]
    assert run({"coef": 100.0}, ppo={"epochs": 1, "minibatches": 2})[0] < 0.5 * plain
    with pytest.raises(ValueError, match="bc anchor needs the batch"):
        pg_update(
            build_policy(PolicyConfig(hidden=(8,), taps=2), obs_dim=d, action_dim=2),
            None, {**batch, "labels": None}, TrainConfig(bc={}), n)
    with pytest.raises(ValueError, match="clearance"):
        pg_update(build_policy(PolicyConfig(hidden=(8,), taps=2), obs_dim=d, action_dim=2),
                  None, batch, TrainConfig(bc={"near_weight": 10.0}), n)
    for bad, msg in (({"coef": 0.0}, "bc.coef"), ({"coef": math.nan}, "bc.coef"),
                     ({"expert": "oracle"}, "bc.expert"), ({"near_weight": 0.5}, "bc.near_")):
        with pytest.raises(ValueError, match=msg):
            BCConfig(**bad)


def test_bc_anchored_gpg_stage_trains_end_to_end_and_resumes(tmp_path):
    bc = {"expert": "safe_hungarian", "coef": 10.0, "near_weight": 10.0, "near_gap": 0.3}
    spec = tiny_spec(task="disks/single_integrator_5", iterations=3, checkpoint_every=1)
    plain = weights(train(load_spec(spec), tmp_path / "plain", progress=False))
    spec["defaults"]["bc"] = bc
    whole = weights(train(load_spec(spec), tmp_path / "whole", progress=False))
    assert not all(torch.equal(plain[k], whole[k]) for k in plain)
    train(load_spec(spec), tmp_path / "killed", progress=False, max_iterations=2)
    resumed = weights(train(load_spec(spec), tmp_path / "killed", resume=True, progress=False))
    assert all(torch.equal(whole[k], resumed[k]) for k in whole)
    import csv
    rows = list(csv.DictReader(open(tmp_path / "whole" / "log.csv")))
    assert len(rows) == 3 and all(float(r["bc_loss"]) > 0 for r in rows)


@pytest.mark.parametrize("ppo", [None, {"epochs": 1, "minibatches": 2}])
def test_difference_credit_trains_and_differs_from_team_credit(tmp_path, ppo):
    team = weights(train(load_spec(tiny_spec(baseline="hold", ppo=ppo)), tmp_path / "t",
                         progress=False))
    path = train(load_spec(tiny_spec(baseline="hold", credit="difference", ppo=ppo)),
                 tmp_path / "d", progress=False)
    diff = weights(path)
    assert all(torch.isfinite(v).all() for v in diff.values())
    assert not all(torch.equal(team[k], diff[k]) for k in team)  # same episodes, other credit
    if ppo is None:  # free-goal progress shares: the same batch, credited per robot otherwise
        prog = weights(train(load_spec(tiny_spec(baseline="hold", credit="free_progress")),
                             tmp_path / "p", progress=False))
        assert all(torch.isfinite(v).all() for v in prog.values())
        assert not all(torch.equal(prog[k], diff[k]) for k in diff)
    with pytest.raises(ValueError, match="difference"):
        TrainConfig(credit="difference", world={"reward": "coverage"})
    with pytest.raises(ValueError, match="free_progress"):
        TrainConfig(credit="free_progress", world={"reward": "coverage"})
    with pytest.raises(ValueError, match="credit must be one of"):
        TrainConfig(credit="shared")
    # an unsupported stage fails before any rollout, naming the limits
    bad = tiny_spec(credit="difference", task_overrides={"n_robots": 1, "sense_robots": 0,
                                                         "sense_goals": 1,
                                                         "degree": 0})
    with pytest.raises(ValueError, match="2..128 robots"):
        train(load_spec(bad), tmp_path / "bad", progress=False)


def test_vo_in_the_loop_stage_trains_logs_interventions_and_resumes(tmp_path):
    """A GPG+VO training stage (safety in the loop): finite weights other than the bare
    stage's, its interventions in the log, and kill/resume gives the same weights."""
    import csv

    over = {"task": "disks/single_integrator_5", "baseline": "hold", "credit": "difference",
            "iterations": 3}
    bare = weights(train(load_spec(tiny_spec(**over)), tmp_path / "bare", progress=False))
    spec = tiny_spec(**over, safety={"penalty": 0.2, "horizon": 2.0})
    whole = weights(train(load_spec(spec), tmp_path / "vo", progress=False))
    assert all(torch.isfinite(v).all() for v in whole.values())
    assert not all(torch.equal(bare[k], whole[k]) for k in bare)
    rows = list(csv.DictReader(open(tmp_path / "vo" / "log.csv")))
    assert len(rows) == 3 and sum(float(r["interventions"]) for r in rows) > 0
    train(load_spec(spec), tmp_path / "killed", progress=False, max_iterations=1)
    resumed = weights(train(load_spec(spec), tmp_path / "killed", resume=True,
                            progress=False))
    assert all(torch.equal(whole[k], resumed[k]) for k in whole)


def test_safety_config_is_validated(tmp_path):
    from gpg_mujoco.gpg.training import SafetyConfig

    assert TrainConfig(safety={"penalty": 0.1}).safety == SafetyConfig(penalty=0.1)
    with pytest.raises(ValueError, match="safety.penalty must be a finite number >= 0"):
        TrainConfig(safety={"penalty": -1.0})
    with pytest.raises(ValueError, match="safety.horizon must be a finite number > 0"):
        TrainConfig(safety={"horizon": float("nan")})
    with pytest.raises(ValueError, match=r"unknown safety field\(s\) \['gain_x'\]"):
        TrainConfig(safety={"gain_x": 1.0})
    quad = tiny_spec(task="quadrotors/random_10", safety={"penalty": 0.1},
                     task_overrides={"n_robots": 3, "sense_robots": 2, "sense_goals": 2,
                                     "degree": 2})
    with pytest.raises(ValueError, match="safety .* needs disk tasks"):
        train(load_spec(quad), tmp_path / "quad", progress=False)


def test_push_penalty_stage_trains_logs_push_and_is_validated(tmp_path):
    import csv

    over = {"task": "disks/single_integrator_5", "baseline": "hold", "credit": "difference",
            "iterations": 2}
    bare = weights(train(load_spec(tiny_spec(**over)), tmp_path / "bare", progress=False))
    pushed = weights(train(load_spec(tiny_spec(**over, push_penalty=50.0, push_margin=0.5)),
                           tmp_path / "push", progress=False))
    assert all(torch.isfinite(v).all() for v in pushed.values())
    assert not all(torch.equal(bare[k], pushed[k]) for k in bare)
    rows = list(csv.DictReader(open(tmp_path / "push" / "log.csv")))
    assert len(rows) == 2 and all(float(r["push"]) >= 0 for r in rows)
    assert TrainConfig(world={"push_penalty": 1.0}).world_config().push_penalty == 1.0
    assert TrainConfig().world_config().push_penalty == 0.0
    assert TrainConfig(world={"push_penalty": 1.0, "push_headway": 0.2}, task_overrides={
        "sense_robot_velocities": True}).world_config().push_headway == 0.2
    with pytest.raises(ValueError, match="push_penalty must be a finite number >= 0"):
        TrainConfig(world={"push_penalty": float("nan")}).world_config()
    with pytest.raises(ValueError, match="push_penalty is part of the shaped reward"):
        TrainConfig(world={"push_penalty": 1.0, "reward": "coverage"})
    with pytest.raises(ValueError, match="push_margin"):
        TrainConfig(world={"push_penalty": 1.0, "push_margin": -0.1}).world_config()
    with pytest.raises(ValueError, match=r"world: unknown field\(s\) \['push'\]"):
        TrainConfig(world={"push": 1.0})
    quad = tiny_spec(task="quadrotors/random_10", push_penalty=1.0,
                     task_overrides={"n_robots": 3, "sense_robots": 2, "sense_goals": 2,
                                     "degree": 2})
    with pytest.raises(ValueError, match="push_penalty is charged by disk worlds"):
        train(load_spec(quad), tmp_path / "quad", progress=False)


def test_resumed_log_keeps_the_columns_it_started_with(tmp_path):
    """A run resumed by newer code appends rows in the old header's columns."""
    import csv

    from gpg_mujoco.gpg.training import Logger

    (tmp_path / "log.csv").write_text("global_iter,stage,phase,iteration,wall_s,return\n")
    log = Logger(tmp_path, resume=True)
    log.write({"global_iter": 1, "stage": "s", "phase": "pg", "iteration": 0, "wall_s": 1.0,
               "return": 2.0, "interventions": 7.0})
    log.close()
    rows = list(csv.reader(open(tmp_path / "log.csv")))
    assert rows == [["global_iter", "stage", "phase", "iteration", "wall_s", "return"],
                    ["1", "s", "pg", "0", "1.0", "2.0"]]


def test_init_policy_must_match_the_specs_squash(tmp_path):
    path = train(load_spec(tiny_spec(iterations=1)), tmp_path / "a", progress=False)
    spec = tiny_spec(iterations=1)
    spec["defaults"]["policy"] = {**spec["defaults"]["policy"], "squash": True}
    with pytest.raises(ValueError, match="squash"):
        train(load_spec(spec), tmp_path / "b", progress=False, init_policy=str(path))


def test_kill_resume_equivalence(tmp_path):
    spec = tiny_spec(iterations=1)
    spec["stages"] = [{"name": "im", "imitation": {"iterations": 1, "epochs": 1}},
                      {"name": "pg", "iterations": 2}]
    stages = load_spec(spec)
    full = train(stages, tmp_path / "full", progress=False)
    for _ in range(10):  # one finished iteration per "process", killed after it
        part = train(stages, tmp_path / "part", resume=True, progress=False, max_iterations=1)
        state = load_state(tmp_path / "part" / "checkpoint.pt")
        if state["position"]["global_iter"] == 4:
            break
    part = train(stages, tmp_path / "part", resume=True, progress=False)
    wf, wp = weights(full), weights(part)
    assert all(torch.equal(wf[k], wp[k]) for k in wf)
    rows = (tmp_path / "part" / "log.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 4  # header + every iteration exactly once


def logged(run) -> tuple[list[dict], dict]:
    """log.csv's rows without the wall-clock columns, and every TensorBoard scalar series as
    (step, value) pairs as TensorBoard reads them (later files purge what they restart)."""
    import csv

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    with open(run / "log.csv", newline="") as fh:
        rows = [{k: v for k, v in r.items() if k not in ("wall_s", "steps_per_s")}
                for r in csv.DictReader(fh)]
    tb = EventAccumulator(str(run / "tb"))
    tb.Reload()
    series = {tag: [(e.step, e.value) for e in tb.Scalars(tag)]
              for tag in tb.Tags()["scalars"] if not tag.endswith(("/wall_s", "/steps_per_s"))}
    return rows, series


def test_resumed_logs_equal_an_uninterrupted_runs(tmp_path):
    """Kills between checkpoints (checkpoint_every = 2): before the first checkpoint, and one
    iteration after one; the resumed run's log.csv and TensorBoard scalars hold each
    iteration once, in order, as the uninterrupted run's do."""
    spec = tiny_spec(iterations=3, checkpoint_every=2,
                     imitation={"iterations": 2, "epochs": 1})
    stages = load_spec(spec)
    train(stages, tmp_path / "whole", progress=False)
    for stop in (1, 3, None):  # global iterations 1 | 1, 2 (checkpoint), 3 | 3, 4, 5
        # TensorBoard reads event files in name order, whose first key is the second the
        # writer started: a real restart is seconds later, these are not.
        time.sleep(1.0 - time.time() % 1.0)
        train(stages, tmp_path / "part", resume=True, progress=False, max_iterations=stop)
    whole, part = logged(tmp_path / "whole"), logged(tmp_path / "part")
    assert [r["global_iter"] for r in part[0]] == ["1", "2", "3", "4", "5"]
    assert part[0] == whole[0]
    assert part[1] == whole[1] and [s for s, _ in part[1]["pg/loss"]] == [3, 4, 5]


def test_corrupt_checkpoint_is_clear_error(tmp_path):
    stages = load_spec(tiny_spec(iterations=1))
    train(stages, tmp_path, progress=False)
    ckpt = tmp_path / "checkpoint.pt"
    ckpt.write_bytes(ckpt.read_bytes()[:100])
    with pytest.raises(ValueError, match="corrupt"):
        train(stages, tmp_path, resume=True, progress=False)
    # the atomic writer leaves no temp files behind
    assert not list(tmp_path.glob(".checkpoint.pt.*"))


def test_layout_mismatch_is_clear_error(tmp_path):
    train(load_spec(tiny_spec(iterations=1)), tmp_path, progress=False)
    other = load_spec(tiny_spec(task="disks/single_integrator_5", iterations=1))
    with pytest.raises(ValueError, match="layout mismatch"):
        train(other, tmp_path, resume=True, progress=False)
    with pytest.raises(ValueError, match="layout mismatch"):
        train(other, tmp_path / "init", init_policy=str(tmp_path / "policy.pt"),
              progress=False)


def test_policy_metadata(tmp_path):
    path = train(load_spec(tiny_spec(iterations=1)), tmp_path, progress=False)
    _, ckpt = load_policy(path)
    meta = ckpt["metadata"]
    assert meta["task"] == "disks/single_integrator_3"
    assert meta["observation_layout"]["sense_robots"] == 1
    assert math.isfinite(meta["training_wall_s"]) and meta["finished"]
    assert (tmp_path / "log.csv").exists()


def test_trains_three_d_point_masses(tmp_path):
    """The quadrotor transfer path: a policy trained in the 3-D point-mass world acts in 3-D."""
    spec = tiny_spec(task="disks/point_mass_3d_5", iterations=1,
                     imitation={"expert": "safe_hungarian", "iterations": 1, "epochs": 1})
    path = train(load_spec(spec), tmp_path, progress=False)
    policy, ckpt = load_policy(path)
    assert ckpt["action_dim"] == 3 and ckpt["metadata"]["observation_layout"]["dim"] == 3
    feats = torch.zeros(1, 5, ckpt["obs_dim"])
    graph = torch.arange(5).repeat(3, 1).T[None]
    assert policy.act(feats, graph, deterministic=True).shape == (1, 5, 3)


def test_fine_tunes_on_quadrotors(tmp_path):
    """Option (b) of the quadrotor issue: GPG stages run on QuadrotorWorlds (and are evaluated
    on them), the layout is the embedded 3-D world's, and the policy acts in 3-D."""
    over = {"n_robots": 3, "sense_robots": 2, "sense_goals": 2, "degree": 2,
            "episode_steps": 4}
    spec = tiny_spec(task="quadrotors/random_10", tasks=["quadrotors/random_10",
                                                         "quadrotors/cube"],
                     task_overrides=over, batch_episodes=2, episode_steps=4, iterations=1,
                     eval_episodes=1)
    path = train(load_spec(spec), tmp_path, progress=False)
    policy, ckpt = load_policy(path)
    assert ckpt["action_dim"] == 3 and ckpt["metadata"]["task"] == "quadrotors/random_10"
    rows = (tmp_path / "log.csv").read_text().splitlines()
    assert len(rows) == 2 and math.isfinite(float(rows[1].split(",")[5]))   # return
    from gpg_mujoco.tasks import sensing_of

    assert sensing_of(ckpt["metadata"])["sense_goals"] == 2
    bad = tiny_spec(task="quadrotors/random_10", task_overrides=over,
                    imitation={"expert": "safe_hungarian", "iterations": 1})
    with pytest.raises(ValueError, match="imitation and bc need a disks task"):
        train(load_spec(bad), tmp_path / "bad", progress=False)


def test_quadrotor_crashes_are_logged_as_collisions():
    """Training statistics count crashed quadrotors where disk worlds count contact onsets."""
    from gpg_mujoco.gpg.policy import PolicyConfig, build_policy
    from gpg_mujoco.gpg.rollouts import collect, make_world
    from gpg_mujoco.gpg.training import load_any_task

    cfg = load_any_task("quadrotors/random_10", n_robots=3, sense_robots=2, sense_goals=2,
                        degree=2, episode_steps=3)
    world = make_world(cfg, batch_size=1, seed=0)
    obs_dim = world.reset()["features"].shape[-1]
    policy = build_policy(PolicyConfig.from_dict({"kind": "gnn", "hidden": [8], "taps": 2}),
                          obs_dim, 3)
    real_step = world.step

    def step_keeping_the_crash(actions):
        res = real_step(actions)
        res.info["crashes"] = res.info["crashes"] + 1   # report one new crash every step
        return res

    world.step = step_keeping_the_crash
    batch = collect(policy, world, [0])
    assert batch["collisions"] == 3.0            # 3 steps x 1 crash, one episode
