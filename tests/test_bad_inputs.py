"""Every bad input gets one clear error (issue #26): the error type, a message naming the
parameter, and on the command line exit status 2 with one line on stderr and no traceback.

Each table row is (case id, input, the text the message must contain). Nothing here trains
more than one tiny iteration or renders a frame.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from gpg_mujoco import cli, demo
from gpg_mujoco.envs.pettingzoo_env import DisksParallelEnv
from gpg_mujoco.gpg.policy import PolicyConfig, build_policy, load_policy, save_policy
from gpg_mujoco.gpg.training import load_spec, train
from gpg_mujoco.sim.config import ConfigError, FormationSpec, WorldConfig, load_toml
from gpg_mujoco.sim.formations import sample_formation
from gpg_mujoco.studies import transfer

ROOT = Path(__file__).resolve().parent.parent
TASK = "disks/single_integrator_3"

# --------------------------------------------------------------------------------------------
# WorldConfig
# --------------------------------------------------------------------------------------------

WORLD_CASES = [
    ("collision_penalty_negative", {"collision_penalty": -1.0}, "collision_penalty"),
    ("collision_penalty_nan", {"collision_penalty": math.nan}, "collision_penalty"),
    ("collision_penalty_inf", {"collision_penalty": math.inf}, "collision_penalty"),
    ("seed_negative", {"seed": -1}, "seed must be an integer >= 0"),
    ("seed_float", {"seed": 1.5}, "seed must be an integer >= 0"),
    ("seed_bool", {"seed": True}, "seed must be an integer >= 0"),
    ("seed_string", {"seed": "0"}, "seed must be an integer >= 0"),
    ("sense_robots_float", {"sense_robots": 1.5}, "sense_robots must be in [0, n_robots - 1]"),
    ("sense_robots_string", {"sense_robots": "two"}, "sense_robots"),
    ("sense_goals_bool", {"sense_goals": True}, "sense_goals"),
    ("sense_obstacles_float", {"sense_obstacles": 0.5}, "sense_obstacles"),
    ("degree_float", {"degree": 1.0}, "degree"),
    ("n_robots_float", {"n_robots": 4.0}, "n_robots must be an integer >= 1"),
    ("n_robots_bool", {"n_robots": True}, "n_robots"),
    ("dim_float", {"dim": 2.0}, "dim must be 2 or 3"),
    ("control_substeps_string", {"control_substeps": "5"}, "control_substeps"),
    ("n_obstacles_float", {"n_obstacles": 1.5}, "n_obstacles"),
    ("episode_steps_1e9", {"episode_steps": 1_000_000_000}, "episode_steps must be an integer "
                                                             "in [1, 1_000_000]"),
    ("episode_steps_float", {"episode_steps": 1e9}, "episode_steps"),
    ("sense_range_string", {"sense_range": "far"}, "sense_range must be None or a finite"),
    ("sense_clip_negative", {"sense_clip": -1.0}, "sense_clip"),
    ("max_speed_string", {"max_speed": "fast"}, "max_speed must be a finite number > 0"),
    ("robot_radius_bool", {"robot_radius": True}, "robot_radius"),
    ("damping_string", {"damping": "low"}, "damping must be None or a finite number >= 0"),
    ("arena_size_string", {"arena_size": "big"}, "arena_size"),
    ("push_penalty_string", {"push_penalty": "x"}, "push_penalty"),
    ("collision_tolerance_string", {"collision_tolerance": "x"}, "collision_tolerance"),
    ("min_goal_separation_negative", {"min_goal_separation": -0.1}, "min_goal_separation"),
    ("walls_string", {"walls": "yes"}, "walls must be true or false"),
    ("sense_free_goals_int", {"sense_free_goals": 1}, "sense_free_goals must be true or false"),
    ("dynamics_not_string", {"dynamics": 3}, "dynamics"),
    ("goals_center_3_values_in_2d", {"goals": {"name": "random", "center": [0.0, 0.0, 1.0]}},
     "goals.center must have 2 values"),
    ("starts_center_3_values_in_2d", {"starts": {"name": "line", "center": [0.0, 1.0, 2.0]}},
     "starts.center must have 2 values"),
    ("goals_center_not_numbers", {"goals": {"name": "random", "center": ["x", 0.0]}},
     "goals: formation center"),
    ("goals_center_scalar", {"goals": {"name": "random", "center": 5}},
     "goals: formation center"),
    ("goals_not_a_table", {"goals": 5}, "goals: a formation must be a name or a table"),
    ("max_speed_huge", {"max_speed": 1e12}, "must be below 1e\\+09 N"),
    ("max_accel_huge_point_mass", {"dynamics": "point_mass", "max_accel": 1e12},
     "must be below 1e\\+09 N"),
]


@pytest.mark.parametrize(("overrides", "message"), [c[1:] for c in WORLD_CASES],
                         ids=[c[0] for c in WORLD_CASES])
def test_world_config_refuses(overrides, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("(", r"\(")):
        WorldConfig(**overrides)


def test_world_config_takes_numpy_integers_as_integers():
    cfg = WorldConfig(n_robots=np.int64(4), sense_robots=np.int32(2), degree=np.int64(2),
                      episode_steps=np.int64(50), dim=np.int64(2), seed=np.uint8(3))
    assert cfg.n_robots == 4 and type(cfg.n_robots) is int and type(cfg.seed) is int
    assert WorldConfig(dim=3, goals={"name": "random", "center": [0.0, 0.0, 2.0]}).dim == 3


def test_a_scene_too_big_for_the_machine_is_refused_at_once():
    import time

    from gpg_mujoco.sim.world import DiskWorld

    start = time.perf_counter()
    with pytest.raises(ConfigError, match=r"n_robots=10000000: the scene needs an estimated"):
        DiskWorld(WorldConfig(n_robots=10_000_000))
    assert time.perf_counter() - start < 1.0


@pytest.mark.parametrize("bad, message", [
    (np.full((1, 3, 2), 1 + 1j), "actions must be real numbers"),
    ([[["a", "b"]] * 3], "actions must be an array of real numbers"),
    (np.full((1, 3, 2), np.nan), "actions must be finite"),
    (np.zeros((2, 3, 2)), "actions must have shape"),
])
def test_world_refuses_bad_actions(bad, message):
    from gpg_mujoco.sim.world import DiskWorld

    world = DiskWorld(WorldConfig(n_robots=3))
    world.reset()
    with pytest.raises(ValueError, match=message):
        world.step(bad)


def test_huge_actions_saturate_at_norm_one_not_zero():
    from gpg_mujoco.sim.world import saturate

    out = saturate(np.array([[1e200, 0.0], [1e300, 1e300], [-1e308, 0.0], [3.0, 4.0]]))
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0)
    np.testing.assert_allclose(out[1], [2 ** -0.5, 2 ** -0.5])
    assert out[2, 0] == -1.0


def test_sample_formation_refuses_a_3d_center_in_2d():
    spec = FormationSpec(name="circle", center=(0.0, 0.0, 1.0))
    with pytest.raises(ConfigError, match="center must have 2 values"):
        sample_formation(spec, 5, rng=np.random.default_rng(0), min_separation=0.1,
                         default_scale=2.0, dim=2)


# --------------------------------------------------------------------------------------------
# TOML files
# --------------------------------------------------------------------------------------------

TOML_CASES = [
    ("binary", b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe", "not a TOML text file"),
    ("malformed", b"[defaults]\ntask = \"disks/x\"\niterations = = 3\n", "line 3"),
    ("truncated_table", b"[defaults\ntask = 1\n", "line 1"),
    ("unterminated_string", b"[defaults]\ntask = \"disks/single", "line 2"),
]


@pytest.mark.parametrize(("data", "message"), [c[1:] for c in TOML_CASES],
                         ids=[c[0] for c in TOML_CASES])
def test_bad_toml_names_the_file_and_line(tmp_path, data, message):
    path = tmp_path / "spec.toml"
    path.write_bytes(data)
    for read in (load_toml, load_spec):
        with pytest.raises(ConfigError, match=message) as err:
            read(path)
        assert str(path) in str(err.value)


def test_missing_or_unreadable_toml_names_the_file(tmp_path):
    with pytest.raises(ConfigError, match="no such file") as err:
        load_spec(tmp_path / "nowhere.toml")
    assert "nowhere.toml" in str(err.value)
    with pytest.raises(ConfigError, match="cannot read"):
        load_toml(tmp_path)


def test_task_file_with_a_scalar_task_table_is_refused(tmp_path, monkeypatch):
    from gpg_mujoco.tasks import domain_tasks

    (tmp_path / "disks.toml").write_text("[defaults]\nn_robots = 3\n[tasks]\nbroken = 3\n")
    monkeypatch.setenv("GPG_MUJOCO_TASKS", str(tmp_path))
    with pytest.raises(ConfigError, match=r"tasks\.broken must be table"):
        domain_tasks("disks")


# --------------------------------------------------------------------------------------------
# Training specs
# --------------------------------------------------------------------------------------------


def _spec(stages=None, **defaults):
    spec = {"defaults": {"task": TASK, "batch_episodes": 2, "world": {"episode_steps": 4},
                         "iterations": 1,
                         "policy": {"kind": "gnn", "hidden": [4], "taps": 1}, **defaults}}
    if stages is not None:
        spec["stages"] = stages
    return spec


SPEC_CASES = [
    ("empty", {}, "is empty"),
    ("no_task", {"defaults": {"iterations": 2}}, "names no task"),
    ("unknown_top_level", {"default": {"task": TASK}}, "unknown top-level key"),
    ("defaults_not_table", {"defaults": 3}, "defaults must be a table"),
    ("stages_int", _spec(stages=3), "stages must be a non-empty list of tables"),
    ("stages_list_of_ints", _spec(stages=[3]), "stages must be a non-empty list of tables"),
    ("stages_empty_list", _spec(stages=[]), "stages must be a non-empty list of tables"),
    ("iterations_string", _spec(iterations="three"), "iterations must be an integer >= 0"),
    ("iterations_negative", _spec(iterations=-1), "iterations must be an integer >= 0"),
    ("iterations_float", _spec(iterations=2.5), "iterations must be an integer >= 0"),
    ("trains_nothing", _spec(iterations=0), "trains nothing"),
    ("imitation_of_zero_iterations", _spec(stages=[{"iterations": 0, "imitation": {
        "iterations": 0}}]), "trains nothing"),
    ("lr_nan", _spec(lr=math.nan), "lr must be a finite number > 0"),
    ("lr_zero", _spec(lr=0.0), "lr must be a finite number > 0"),
    ("gamma_above_1", _spec(gamma=1.5), r"gamma must be a finite number in \(0, 1\]"),
    ("gamma_zero", _spec(gamma=0.0), "gamma must be"),
    ("checkpoint_every_zero", _spec(checkpoint_every=0), "checkpoint_every must be an integer"),
    ("batch_episodes_zero", _spec(batch_episodes=0), "batch_episodes must be an integer >= 1"),
    ("seed_negative", _spec(seed=-2), "seed must be an integer >= 0"),
    ("max_grad_norm_negative", _spec(max_grad_norm=-1.0), "max_grad_norm"),
    ("task_not_string", _spec(task=5), "task must be a non-empty string"),
    ("ppo_epochs_zero", _spec(stages=[{"ppo": {"epochs": 0}}]), "ppo.epochs must be an integer"),
    ("ppo_misspelt", _spec(stages=[{"ppo": {"epoch": 2}}]), r"unknown ppo field\(s\) \['epoch'"),
    ("ppo_scalar", _spec(stages=[{"ppo": 4}]), "ppo must be a table"),
    ("imitation_misspelt", _spec(stages=[{"imitation": {"iters": 2}}]),
     r"unknown imitation field\(s\)"),
    ("imitation_beta_above_1", _spec(stages=[{"imitation": {"beta_start": 2.0}}]),
     r"imitation.beta_start must be a finite number in \[0, 1\]"),
    ("bc_coef_string", _spec(bc={"coef": "big"}), "bc.coef"),
    ("safety_horizon_string", _spec(safety={"horizon": "long"}), "safety.horizon"),
    ("world_misspelt", _spec(world={"colision_penalty": 5.0}), r"world: unknown field\(s\)"),
    ("world_not_table", _spec(world=5), "world must be a table"),
    ("world_field_flat", _spec(collision_penalty=5.0), r"unknown field\(s\) \['collision"),
]


@pytest.mark.parametrize(("spec", "message"), [c[1:] for c in SPEC_CASES],
                         ids=[c[0] for c in SPEC_CASES])
def test_bad_spec_is_refused(spec, message):
    with pytest.raises(ConfigError, match=message):
        load_spec(spec)


def test_every_shipped_spec_still_loads():
    specs = sorted((ROOT / "train").glob("**/*.toml")) + sorted(
        (ROOT / "experiments").glob("*/*.toml"))
    assert specs
    for path in specs:
        assert load_spec(path)


def test_resume_with_another_spec_names_the_fields(tmp_path):
    train(load_spec(_spec(iterations=2)), tmp_path, progress=False, max_iterations=1)
    with pytest.raises(ConfigError, match=r"stage 0 lr: checkpoint 0.0003 vs spec 0.001") as e:
        train(load_spec(_spec(iterations=2, lr=1e-3)), tmp_path, resume=True, progress=False)
    assert "--resume" in str(e.value) and "iterations" not in str(e.value)
    with pytest.raises(ConfigError, match="1 stage.* vs 2 in the spec"):
        train(load_spec(_spec(stages=[{}, {}], iterations=2)), tmp_path, resume=True,
              progress=False)
    # The same spec resumes.
    assert train(load_spec(_spec(iterations=2)), tmp_path, resume=True, progress=False).exists()


# --------------------------------------------------------------------------------------------
# Policy checkpoints
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("version", ["one", None, 1.5, True],
                         ids=["version_string", "version_none", "version_float",
                              "version_bool"])
def test_checkpoint_with_a_non_numeric_version_names_the_file(tmp_path, version):
    cfg = PolicyConfig(hidden=(4,), taps=1)
    path = save_policy(tmp_path / "policy.pt", build_policy(cfg, 10, 2), cfg)
    ckpt = torch.load(path, weights_only=True)
    ckpt["version"] = version
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match="version must be an integer") as err:
        load_policy(path)
    assert str(path) in str(err.value)


# --------------------------------------------------------------------------------------------
# PettingZoo actions
# --------------------------------------------------------------------------------------------

ZERO = np.zeros(2)
PETTINGZOO_CASES = [
    ("extra_agent", {"robot_0": ZERO, "robot_1": ZERO, "robot_2": ZERO, "robot_9": ZERO},
     r"unknown agent\(s\) \['robot_9'\]"),
    ("missing_agent", {"robot_0": ZERO, "robot_1": ZERO}, r"missing for agents \['robot_2'\]"),
    ("misspelt_agent", {"robot_0": ZERO, "robot_1": ZERO, "robot2": ZERO},
     r"missing for agents \['robot_2'\]"),
    ("wrong_shape", {"robot_0": ZERO, "robot_1": np.zeros(3), "robot_2": ZERO},
     r"robot_1.*shape \(2,\)"),
    ("nan_action", {"robot_0": ZERO, "robot_1": ZERO, "robot_2": np.array([np.nan, 0.0])},
     r"\['robot_2'\] must be finite"),
    ("not_a_dict", [ZERO, ZERO, ZERO], "must be a dict"),
]


@pytest.mark.parametrize(("actions", "message"), [c[1:] for c in PETTINGZOO_CASES],
                         ids=[c[0] for c in PETTINGZOO_CASES])
def test_pettingzoo_refuses_bad_action_dicts(actions, message):
    env = DisksParallelEnv("single_integrator_3", episode_steps=5)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(actions)


def test_pettingzoo_step_before_reset_is_refused():
    env = DisksParallelEnv("single_integrator_3", episode_steps=5)
    with pytest.raises(ValueError, match="reset"):
        env.step({})


# --------------------------------------------------------------------------------------------
# The command line
# --------------------------------------------------------------------------------------------


def _cli(argv, capsys):
    """(exit status, stderr) of `gpg-mujoco argv` run in this process."""
    try:
        rc = cli.main(argv)
    except SystemExit as e:  # argparse's usage errors
        rc = e.code
    return rc, capsys.readouterr().err


def _file(tmp_path, data, name="bad.toml"):
    path = tmp_path / name
    path.write_bytes(data)
    return str(path)


def _folder(path):
    path.mkdir()
    return str(path)


EVAL = ["evaluate", "--task", TASK, "--method", "greedy"]
CLI_CASES = [
    ("evaluate_episodes_0", lambda t: [*EVAL, "--episodes", "0"], "--episodes"),
    ("evaluate_episodes_negative", lambda t: [*EVAL, "--episodes", "-3"], "--episodes"),
    ("evaluate_episodes_text", lambda t: [*EVAL, "--episodes", "many"], "--episodes"),
    ("evaluate_batch_size_0", lambda t: [*EVAL, "--batch-size", "0"], "--batch-size"),
    ("evaluate_n_robots_0", lambda t: [*EVAL, "--n-robots", "0"], "--n-robots"),
    ("evaluate_seed_negative", lambda t: [*EVAL, "--seed", "-1"], "--seed"),
    ("evaluate_no_task", lambda t: ["evaluate", "--method", "greedy"], "--task"),
    ("evaluate_unknown_domain", lambda t: ["evaluate", "--task", "mars/x", "--method",
                                           "greedy"], "mars"),
    ("evaluate_unknown_task", lambda t: ["evaluate", "--task", "disks/nope", "--method",
                                         "greedy"], "unknown task 'nope'"),
    ("evaluate_missing_policy", lambda t: ["evaluate", "--policy", str(t / "no.pt")], "no.pt"),
    ("evaluate_corrupt_policy", lambda t: ["evaluate", "--policy",
                                           _file(t, b"junk", "junk.pt")], "junk.pt"),
    ("transfer_seeds_0", lambda t: ["transfer", "--seeds", "0"], "--seeds"),
    ("transfer_sizes_0", lambda t: ["transfer", "--sizes", "10", "0"], "--sizes"),
    ("transfer_crossings_0", lambda t: ["transfer", "--crossings", "0"], "--crossings"),
    ("transfer_crossings_nan", lambda t: ["transfer", "--crossings", "nan"], "--crossings"),
    ("transfer_vo_max_neighbors_0", lambda t: ["transfer", "--methods", "gpg_vo", "--sizes",
                                               "10", "--vo", "max_neighbors=0", "--out",
                                               str(t / "tv")], "max_neighbors"),
    ("transfer_vo_horizon_negative", lambda t: ["transfer", "--methods", "gpg_vo", "--sizes",
                                                "10", "--vo", "horizon=-1", "--out",
                                                str(t / "tv")], "horizon"),
    ("transfer_vo_lag_not_bool", lambda t: ["transfer", "--methods", "gpg_vo", "--sizes",
                                            "10", "--vo", "lag_compensation=1", "--out",
                                            str(t / "tv")], "lag_compensation"),
    ("study_runs_0", lambda t: ["study", "--runs", "0"], "--runs"),
    ("render_quadrotor_method", lambda t: ["render", "--task", "quadrotors/cube", "--method",
                                           "capt"], "--method"),
    ("render_unknown_domain", lambda t: ["render", "--task", "mars/x"], "unknown domain"),
    ("render_out_under_a_file", lambda t: ["render", "--task", TASK, "--method", "greedy",
                                           "--out", _file(t, b"", "f") + "/v.mp4"],
     "is a file, not a directory"),
    ("render_out_is_a_directory", lambda t: ["render", "--task", TASK, "--method", "greedy",
                                             "--out", _folder(t / "v.mp4")], "is a directory"),
    ("render_out_suffix", lambda t: ["render", "--task", TASK, "--method", "greedy", "--out",
                                     str(t / "v.avi")], ".mp4 or .gif"),
    ("render_still_under_a_file", lambda t: ["render", "--task", TASK, "--method", "greedy",
                                             "--still", _file(t, b"", "f") + "/s.png"],
     "--still"),
    ("render_stride_0", lambda t: ["render", "--stride", "0"], "--stride"),
    ("render_fps_0", lambda t: ["render", "--fps", "0"], "--fps"),
    ("render_steps_negative", lambda t: ["render", "--steps", "-1"], "--steps"),
    ("demo_unknown_domain", lambda t: ["demo", "--tasks", "mars/x"], "mars"),
    ("demo_unknown_quadrotor_task", lambda t: ["demo", "--tasks", "quadrotors/nope"],
     "unknown task 'nope'"),
    ("train_missing_spec", lambda t: ["train", str(t / "none.toml")], "none.toml"),
    ("train_binary_spec", lambda t: ["train", _file(t, b"\x00\xff\xfe")],
     "not a TOML text file"),
    ("train_malformed_spec", lambda t: ["train", _file(t, b"[defaults]\nlr = =\n")],
     "line 2"),
    ("train_empty_spec", lambda t: ["train", _file(t, b"")], "is empty"),
    ("train_iterations_text", lambda t: ["train", _file(
        t, f'[defaults]\ntask = "{TASK}"\niterations = "three"\n'.encode())], "iterations"),
    ("train_stages_scalar", lambda t: ["train", _file(
        t, f'stages = 3\n[defaults]\ntask = "{TASK}"\n'.encode())], "stages"),
    ("no_verb", lambda t: [], "verb"),
    ("unknown_verb", lambda t: ["fly"], "fly"),
]


@pytest.mark.parametrize("argv, message", [c[1:] for c in CLI_CASES],
                         ids=[c[0] for c in CLI_CASES])
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    rc, err = _cli(argv(tmp_path), capsys)
    assert rc == 2
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("gpg-mujoco") and ": error: " in lines[0]
    assert message in lines[0]


@pytest.mark.parametrize("how", ["flag", "environment"])
def test_cli_debug_shows_the_error_itself(tmp_path, monkeypatch, how):
    argv = ["train", str(tmp_path / "none.toml")]
    if how == "flag":
        argv = ["--debug", *argv]
    else:
        monkeypatch.setenv("GPG_MUJOCO_DEBUG", "1")
    with pytest.raises(ConfigError, match="no such file"):
        cli.main(argv)


def test_console_command_prints_one_line_without_traceback(tmp_path):
    run = subprocess.run([sys.executable, "-m", "gpg_mujoco.cli", "train",
                          str(tmp_path / "none.toml")], capture_output=True, text=True,
                         cwd=tmp_path, timeout=300)
    assert run.returncode == 2
    assert run.stderr.strip() == f"gpg-mujoco: error: {tmp_path / 'none.toml'}: no such file"


def test_transfer_default_policy_does_not_depend_on_the_working_directory(tmp_path,
                                                                         monkeypatch):
    import argparse

    monkeypatch.chdir(tmp_path)
    parser = argparse.ArgumentParser()
    transfer.add_arguments(parser)
    policy = Path(parser.parse_args([]).policy)
    assert policy.is_absolute() and (policy / "policy.pt").is_file()


def test_demo_flies_a_quadrotor_task(monkeypatch, capsys, tmp_path):
    calls = []

    def fake(task, n, steps, policy_dir, out_dir, **kw):
        calls.append((task, n, steps, policy_dir.name))
        return {"steps": steps, "coverage": 1.0, "crashed": 0, "path": str(out_dir / "v.mp4"),
                "still": str(out_dir / "v.png")}

    monkeypatch.setattr(demo, "render_quadrotor_demo", fake)
    assert cli.main(["demo", "--tasks", "quadrotors/cube", "quadrotors/random_10",
                     "--out-dir", str(tmp_path), "--quiet"]) == 0
    assert calls == [("cube", 50, 900, demo.QUAD_POLICY),
                     ("random_10", 10, calls[1][2], demo.QUAD_POLICY)]
    assert "quadrotors/cube: 50 quadrotors" in capsys.readouterr().out
