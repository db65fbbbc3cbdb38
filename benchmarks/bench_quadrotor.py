"""Quadrotor benchmark: simulation speed and acceleration tracking of the inner loop.

    nice -n 10 .venv/bin/python benchmarks/bench_quadrotor.py [--out results/bench_quadrotor.json]
                                                              [--quick] [--no-speed]
                                                              [--tracking-only]
                                                              [--transfer [--policy CKPT]]
                                                              [--safety [orca]]
                                                              [--steps K | --crossings C]
                                                              [--words WORD ...]
                                                              [--records FILE]

Speed: physics steps/s (and robot-steps/s) of one arena of N quadrotors, for the inner loops:
"wrench" (numpy rotor-level loop -> xfrc_applied, one mj_step per physics step), "rotors"
(the same loop writing MuJoCo rotor actuators) and "orientation" (lumped thrust motor +
native orientation servo, mj_step(nstep) with no Python per step). Measured over the scripted
take-off (contacts, crash checks and all) and over policy control steps (observation, reward
included).

Tracking, per preset: the RMS error of the mean acceleration over each 10 Hz control period
against random piecewise-constant commands (analysis.tracking_error, seeds 0-3, each 60
periods), as a share of the command RMS, for the shipped inner loop and with each remedy
switched off or replaced (the table says which); and the 2 m/s^2 step responses from hover
(rise, settling, overshoot at the physics rate, and the mean acceleration over the first
100 ms, what a 10 Hz policy sees of a step).

--crosscheck: the same hover and 2 m/s^2 lateral step flown in Crazyflow 0.4.0 (first-principles
dynamics, its Mellinger attitude controller) with gym-pybullet-drones' CF2X numbers put into
its dynamics and controller, beside this project's crazyflie preset; one plot
(docs/results/quadrotor_crazyflow.png). Crazyflow pins its own MuJoCo/JAX, so it runs in its
own virtual environment, created on first use under build/crazyflow_venv (gitignored).

--transfer: swarm episodes on quadrotors/cube and quadrotors/word_w (N = --swarm, --seeds
seeds) flown by a policy checkpoint trained on the 3-D point-mass world (--policy; loaded with
the quadrotor observation layout, so a mismatch fails loudly) or, without --policy, by the
assigned-goal geometric baseline (analysis.AssignedGoalController; centralised assignment).
--safety wraps it in the separation filter, --safety orca in 3-D ORCA (RVO2-3D), e.g.

    python benchmarks/bench_quadrotor.py --no-speed --transfer --safety orca --swarm 50 \
        --seeds 20 --policy assets/policies/transfer_free_goals_3d/policy.pt

Horizon (--transfer): --steps fixes it; without --steps each episode gets the disks transfer
study's rule (gpg_mujoco.studies.transfer.episode_steps, CROSSINGS = 4): the time to cross the
whole layout --crossings (4) times at max_speed, plus 10 s, the layout's size being the
diagonal of the box around the goals and the take-off points (pads at take-off altitude).
That diagonal is at least the farthest start-to-goal distance, so the horizon is at least
4 x farthest / max_speed + 10 s (at N = 300: cube 114 s, W 255 s, GPG 217 s). An episode still
stops once every goal stayed covered 20 control steps (analysis.evaluate).

Words (--words GPG, or --tasks word:GPG): the word on word_w's vertical plane at the W's text
scale, max(8, 0.15 N), enlarged should its closest goal pair come out below the W's at that N
(task_overrides), so a word is never denser than the W.

Records (--records, default results/bench_quadrotor_episodes.json): one JSON record per
(task, N, method incl. safety layer, horizon rule, seed), written as each episode ends, with
wall and CPU time, the horizon, a coverage trace every 5 s and the final state (uncovered
goals, robots on no goal); a rerun skips the recorded episodes, so an interrupted study resumes.
--first-seed and --seeds pick the seeds.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
from scipy.spatial.distance import pdist

from gpg_mujoco.evaluation import wilson
from gpg_mujoco.quadrotor import QuadrotorConfig, QuadrotorWorld
from gpg_mujoco.quadrotor.analysis import (
    SWARM_SEPARATION,
    AssignedGoalController,
    SeparationFilter,
    evaluate,
    step_response,
    time_optimal_tilt_floor,
    tracking_error,
)
from gpg_mujoco.quadrotor.model import PRESETS
from gpg_mujoco.quadrotor.orca3d import SWARM_ORCA, ORCA3DFilter


def speed(n: int, actuation: str, takeoff_s: float, control_steps: int,
          **extra) -> dict:
    cfg = QuadrotorConfig.from_dict({
        "n_robots": n, "actuation": actuation, "takeoff_timeout": takeoff_s,
        "starts": {"name": "grid", "spacing": 1.0},
        "goals": {"name": "random", "center": [0.0, 0.0, 3.0]}, **extra})
    t0 = time.perf_counter()
    world = QuadrotorWorld(cfg)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    world.reset()
    reset = time.perf_counter() - t0
    dt = cfg.world.physics_timestep
    phys = int(round(world.takeoff_time[0] / dt))
    out = {"n_robots": n, "actuation": actuation, "compile_s": build,
           "takeoff_physics_steps": phys, "takeoff_steps_per_s": phys / reset,
           "takeoff_robot_steps_per_s": n * phys / reset}
    if control_steps:
        zero = np.zeros((1, n, 3))
        t0 = time.perf_counter()
        for _ in range(control_steps):
            world.step(zero)
        el = time.perf_counter() - t0
        k = control_steps * cfg.world.control_substeps
        out.update({"control_steps": control_steps, "steps_per_s": k / el,
                    "robot_steps_per_s": n * k / el,
                    "control_steps_per_s": control_steps / el,
                    "crashed": int(world.crashed.sum())})
    return out


# Horizon rule of --transfer when --steps is not given: the disks transfer study's
# (gpg_mujoco.studies.transfer.episode_steps with its CROSSINGS = 4): time to cross the whole
# layout (the diagonal of the box around the goals and the take-off points) 4 times at
# max_speed, plus 10 s. That diagonal bounds every start-to-goal distance, so the horizon is at
# least 4 x (farthest start-to-goal distance) / max_speed + 10 s.
HORIZON_CROSSINGS = 4.0
WORD_TASK = "word:"   # task names "word:GPG": a user-chosen word drawn like quadrotors/word_w


def w_scale(n: int) -> float:
    """Text scale of the W at N robots (its closest goal pair shrinks with N: kept >= 0.25 m)."""
    return max(8.0, 0.15 * n)


def task_overrides(task: str, n: int) -> tuple[str, dict]:
    """(quadrotor task, goal overrides) of a --transfer task name at N robots.

    word_w: the W at text scale w_scale(n). "word:TEXT": TEXT on word_w's vertical plane at
    the same text scale; should its closest goal pair come out below the W's at this N, the
    word is enlarged until it equals it (the text formation's `spacing`). (Sizing every word
    by the W's closest pair instead would be far denser than the W: the W keeps that pair
    only at its vertices, about 0.5 m elsewhere at N = 300, while a word of round letters
    would have every neighbour at it, 0.27 m, closer than ORCA keeps two vehicles.)"""
    if task == "word_w":
        return task, {"goals": {"name": "text", "text": "W", "scale": w_scale(n)}}
    if task.startswith(WORD_TASK):
        from gpg_mujoco.suite.quadrotors import task_config

        def closest(goals: dict) -> float:
            return float(pdist(_layout(task_config("word_w", n_robots=n, goals=goals),
                                       0)[0]).min())

        w_pair = closest(task_overrides("word_w", n)[1]["goals"])
        goals = {"name": "text", "text": task[len(WORD_TASK):], "scale": w_scale(n)}
        if closest(goals) < w_pair:
            goals = {"name": "text", "text": goals["text"], "spacing": w_pair}
        return "word_w", {"goals": goals}
    return task, {}


def _layout(cfg, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(goals (N, 3), take-off points (N, 3)) of episode `seed`, drawn as QuadrotorWorld.reset
    draws them (the generator (seed, 0) of a world seeded with `seed`); no take-off is flown."""
    world = QuadrotorWorld(cfg, seed=seed)
    rng = np.random.default_rng([seed, 0])
    goals = world._sample_goals(rng)
    pads = world._sample_pads(rng)
    return goals, np.c_[pads, np.full(len(pads), cfg.takeoff_altitude)]


def horizon_steps(goals: np.ndarray, starts: np.ndarray, cfg,
                  crossings: float = HORIZON_CROSSINGS) -> int:
    """Control steps of the --transfer horizon rule (see HORIZON_CROSSINGS)."""
    from gpg_mujoco.studies.transfer import episode_steps

    return episode_steps(goals, starts, cfg.world, crossings)


class _Watch:
    """Passes calls through to `controller`, keeping the world it flies and a coverage trace."""

    def __init__(self, controller, every: int = 50) -> None:
        object.__setattr__(self, "controller", controller)
        object.__setattr__(self, "world", None)
        object.__setattr__(self, "every", every)
        object.__setattr__(self, "trace", [])

    def __getattr__(self, name):
        return getattr(self.controller, name)

    def __setattr__(self, name, value) -> None:
        if name == "targets":
            setattr(self.controller, name, value)
        else:
            object.__setattr__(self, name, value)

    def __call__(self, obs, world):
        if world is not self.world:
            object.__setattr__(self, "world", world)
            object.__setattr__(self, "trace", [])
        if int(world.steps[0]) % self.every == 0:
            self.trace.append([int(world.steps[0]) * world.control_timestep,
                               final_state(world)["coverage"]])
        return self.controller(obs, world)


def final_state(world) -> dict:
    """Where the swarm stands: uncovered goals, robots on no goal, their speeds."""
    wc = world.world_config
    pos, goals = world.positions[0], world.goals[0]
    alive = ~world.crashed_mask[0]
    d = np.linalg.norm(goals[:, None] - pos[None], axis=2)          # (goals, robots)
    d[:, ~alive] = np.inf
    covered = d.min(1) <= wc.goal_radius
    on_goal = (d <= wc.goal_radius).any(0)
    free = alive & ~on_goal
    speed = np.linalg.norm(world.velocities[0], axis=1)
    out = {"coverage": float(covered.mean()), "uncovered_goals": int((~covered).sum()),
           "free_robots": int(free.sum())}
    if (~covered).any():
        ug = goals[~covered]
        out.update({"uncovered_goal_nearest_robot_m": [float(np.median(d[~covered].min(1))),
                                                       float(d[~covered].min(1).max())],
                    "uncovered_goal_box": [ug.min(0).round(2).tolist(),
                                           ug.max(0).round(2).tolist()],
                    "free_robot_mean_speed": float(speed[free].mean()) if free.any() else 0.0,
                    "free_robot_nearest_uncovered_goal_m": (
                        float(np.median(d[~covered][:, free].min(0))) if free.any() else None),
                    # how many uncovered goals are some free robot's nearest: fewer than the
                    # free robots means they crowd the same goals
                    "uncovered_goals_chased": (int(len(np.unique(
                        d[~covered][:, free].argmin(0)))) if free.any() else 0)})
    return out


def load_records(path: Path | None) -> list[dict]:
    if path is None or not path.exists():
        return []
    return json.loads(path.read_text())["records"]


def save_records(path: Path, records: list[dict]) -> None:
    """Write all records atomically (a killed run leaves the last complete file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps({"records": records}, indent=1))
    os.replace(tmp, path)


def goal_spec(cfg) -> dict:
    g = cfg.world.goals
    return {"name": g.name, "scale": g.scale, "params": dict(g.params)}


def record_key(r: dict) -> tuple:
    """What makes two episodes the same: a rerun skips a record with this key."""
    return (r["task"], r["n_robots"], r["method"], r["horizon_rule"], r["seed"],
            json.dumps(r["goal_spec"], sort_keys=True))


def task_label(r: dict) -> str:
    """The task, and for words how the word was sized."""
    if not r["task"].startswith(WORD_TASK):
        return r["task"]
    g = r["goal_spec"]
    size = (f"spacing {g['params']['spacing']:.3g} m" if "spacing" in g["params"] else
            f"scale {g['scale']:g} m")
    return f"{r['task']} ({size})"


def transfer(policy_path: str | None, n: int, seeds: int, safety: str | None = None,
             steps: int | None = None, tasks: tuple[str, ...] = ("cube", "word_w"),
             records_path: str | Path | None = None, first_seed: int = 0,
             crossings: float = HORIZON_CROSSINGS, terminal_velocity: bool = False) -> dict:
    """Swarm episodes on the cube, the W and words; the policy senses what it was trained with.

    `steps` fixes the horizon; None scales it per episode to the layout (horizon_steps).
    Each episode is one record in `records_path` (JSON), written as soon as it ends; records
    already there (same task, N, method, horizon rule, seed) are kept and not flown again."""
    from gpg_mujoco.suite.quadrotors import task_config

    records_path = None if records_path is None else Path(records_path)
    records = load_records(records_path)
    done = {record_key(r): r for r in records}
    rule = f"steps={steps}" if steps is not None else f"crossings={crossings:g}"
    try:    # the code the episodes ran (others change the repository meanwhile)
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, cwd=Path(__file__).resolve().parent).stdout.strip()
    except OSError:
        head = ""
    results = {}
    policy = sensing = None
    if policy_path:
        from gpg_mujoco.gpg.policy import load_policy
        from gpg_mujoco.tasks import sensing_of

        policy, ckpt = load_policy(policy_path)
        policy.eval()
        sensing = sensing_of(ckpt["metadata"])
    for task in tasks:
        base, goal_overrides = task_overrides(task, n)
        overrides: dict = {"n_robots": n, **goal_overrides, **(sensing or {})}
        if terminal_velocity:
            overrides["terminal_velocity"] = True
        cfg = task_config(base, **overrides)
        if policy is not None:
            from gpg_mujoco.controllers import policy_controller
            from gpg_mujoco.sim.observation import ObservationLayout

            layout = ObservationLayout.from_config(cfg.world)
            saved = ckpt["metadata"].get("observation_layout")
            if saved != layout.to_dict():
                raise ValueError(f"policy layout {saved} != quadrotor task {layout.to_dict()}")
            controller, method = policy_controller(policy), f"policy:{policy_path}"
        else:
            controller, method = AssignedGoalController(), "assigned_goal_baseline"
        if safety == "separation":
            controller = SeparationFilter(controller, **SWARM_SEPARATION)
            method += "+separation"
        elif safety == "orca":
            controller = ORCA3DFilter(controller, **SWARM_ORCA)
            method += "+orca3d"
        if terminal_velocity:
            method += "+terminal_velocity"
        watch = _Watch(controller)
        runs = []
        for seed in range(first_seed, first_seed + seeds):
            key = record_key({"task": task, "n_robots": n, "method": method,
                              "horizon_rule": rule, "seed": seed, "goal_spec": goal_spec(cfg)})
            if key in done:
                runs.append(done[key])
                print(f"  {task} seed {seed}: done before (coverage "
                      f"{done[key]['coverage']:.3f}), skipped", flush=True)
                continue
            goals, starts = _layout(cfg, seed)
            horizon = steps if steps is not None else horizon_steps(goals, starts, cfg,
                                                                    crossings)
            before = int(getattr(controller, "interventions", 0))
            cpu0, wall0 = time.process_time(), time.perf_counter()
            run = evaluate(watch, cfg.replace(episode_steps=horizon), [seed])[0]
            cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
            # evaluate's wall_s is the flight after take-off; wall_s here is the whole
            # episode (model build, scripted take-off, flight), as cpu_s is
            run["flight_wall_s"] = run.pop("wall_s")
            world = watch.world
            if not np.allclose(world.goals[0], goals):  # the horizon was of this layout
                raise RuntimeError(f"{task} seed {seed}: the layout drawn differs from the "
                                   "episode's")
            dist = np.linalg.norm(goals[:, None] - starts[None], axis=2)
            run.update({"task": task, "method": method, "safety": safety or "none",
                        "git_head": head,
                        "horizon_rule": rule, "episode_steps": horizon,
                        "farthest_start_goal_m": float(dist.max()),
                        "closest_goal_pair_m": float(pdist(goals).min()),
                        "goal_spec": goal_spec(cfg),
                        "interventions": int(getattr(controller, "interventions", 0)) - before,
                        "wall_s": wall, "cpu_s": cpu, "final_state": final_state(world),
                        "final_positions": np.round(world.positions[0], 3).tolist(),
                        "final_velocities": np.round(world.velocities[0], 3).tolist(),
                        "goals": np.round(goals, 3).tolist(),
                        "coverage_trace": watch.trace})
            runs.append(run)
            if records_path is not None:
                records = [r for r in records if record_key(r) != key] + [run]
                save_records(records_path, records)
            full = run["time_to_full_coverage_s"]
            print(f"  {task} N={n} seed {seed}: coverage {run['coverage']:.3f}, crashed "
                  f"{run['crashed_robots']}, full at "
                  f"{'-' if full is None else f'{full:.1f} s'}, "
                  f"{run['control_steps']}/{horizon} steps, wall {run['wall_s']:.0f} s, "
                  f"CPU {cpu:.0f} s", flush=True)
        summary = {"method": method, "n_robots": n, "episodes": len(runs), "horizon_rule": rule,
                   "interventions": int(sum(r.get("interventions", 0) for r in runs)),
                   "mean_coverage": float(np.mean([r["coverage"] for r in runs])),
                   "min_coverage": float(np.min([r["coverage"] for r in runs])),
                   "crashed_robots_total": int(sum(r["crashed_robots"] for r in runs)),
                   "success_rate": float(np.mean([r["success"] for r in runs])),
                   "runs": runs}
        results[task] = summary
        print(f"transfer {task:7s} N={n} {method}: coverage mean {summary['mean_coverage']:.3f}"
              f" (min {summary['min_coverage']:.3f}), crashed robots "
              f"{summary['crashed_robots_total']}, success {summary['success_rate']:.2f}",
              flush=True)
    return results


def report(records: list[dict], target: int = 20) -> str:
    """Markdown: one table row per (task, N, method, horizon rule) of the episode records."""
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        groups.setdefault((task_label(r), r["n_robots"], r["safety"], r["horizon_rule"]),
                          []).append(r)
    head = ("| task | N | safety | seeds done | coverage mean / min | coverage 1.00 (Wilson 95 %)"
            " | crashed vehicles (total) | episodes with 0 crashes | time to full coverage, s:"
            " mean (range) | control steps: mean (range) / horizon | wall s / episode: mean "
            "(range) | CPU s / episode: mean (range) |")
    lines = [head, "|" + "---|" * head.count(" | ") + "---|"]

    def rng(xs: list[float], f: str = ".0f") -> str:
        return "-" if not xs else (f"{np.mean(xs):{f}} ({min(xs):{f}}-{max(xs):{f}})")

    for (task, n, safety, rule), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["seed"])
        cov = [r["coverage"] for r in rs]
        k = sum(c >= 1.0 for c in cov)
        lo, hi = wilson(k, len(rs))
        full = [r["time_to_full_coverage_s"] for r in rs if r["time_to_full_coverage_s"]
                is not None]
        horizons = sorted({r["episode_steps"] for r in rs})
        seeds = [r["seed"] for r in rs]
        seed_txt = (f"{len(rs)}/{target} (seeds {seeds[0]}-{seeds[-1]})"
                    if seeds == list(range(seeds[0], seeds[-1] + 1)) else
                    f"{len(rs)}/{target} (seeds {', '.join(map(str, seeds))})")
        lines.append(
            f"| {task} | {n} | {safety} | {seed_txt} | {np.mean(cov):.3f} / {min(cov):.3f} | "
            f"{k}/{len(rs)} ({lo:.2f}-{hi:.2f}) | {sum(r['crashed_robots'] for r in rs)} | "
            f"{sum(r['crashed_robots'] == 0 for r in rs)}/{len(rs)} | "
            f"{rng(full, '.1f')} ({len(full)} reached) | "
            f"{rng([r['control_steps'] for r in rs])} / "
            f"{horizons[0] if len(horizons) == 1 else f'{horizons[0]}-{horizons[-1]}'} "
            f"({rule}) | "
            f"{rng([r['wall_s'] for r in rs])} | {rng([r['cpu_s'] for r in rs])} |")
    return "\n".join(lines)


class _Parser(argparse.ArgumentParser):
    """Bad option values: one line naming the option and what it allows."""

    def error(self, message: str) -> None:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _bounded(kind: type, low: float, name: str, strict: bool = False):
    """argparse type: a `kind` number >= low (> low if strict), else one clear line."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            value = None
        if value is None or not math.isfinite(value) or (value <= low if strict
                                                         else value < low):
            word = "integer" if kind is int else "number"
            raise argparse.ArgumentTypeError(
                f"must be {'an' if kind is int else 'a'} {word} "
                f"{'>' if strict else '>='} {low:g}, got {text!r}")
        return value
    parse.__name__ = name
    return parse


def _word(text: str) -> str:
    from gpg_mujoco.sim.font import SUPPORTED

    bad = sorted({c for c in text.upper() if c not in SUPPORTED})
    if not text.strip() or bad:
        raise argparse.ArgumentTypeError(
            f"takes words of the characters {SUPPORTED.strip()!r} and space (lower "
            f"case drawn as capitals), got {text!r}" + (f" (not drawable: {bad})" if bad else ""))
    return text.upper()


def _quadrotor_task(name: str) -> str:
    from gpg_mujoco.tasks import domain_tasks

    known = sorted(domain_tasks("quadrotors"))
    if name not in known and not name.startswith(WORD_TASK):
        raise argparse.ArgumentTypeError(
            f"takes quadrotor tasks {known} or {WORD_TASK}TEXT, got {name!r}")
    if name.startswith(WORD_TASK):
        return WORD_TASK + _word(name[len(WORD_TASK):])
    return name


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = _Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/bench_quadrotor.json")
    ap.add_argument("--quick", action="store_true", help="N = 10, 100 only")
    ap.add_argument("--no-speed", action="store_true", help="skip speed and tracking")
    ap.add_argument("--tracking-only", action="store_true",
                    help="only the tracking table and step responses")
    ap.add_argument("--crosscheck", action="store_true",
                    help="only the Crazyflow cross-check and its plot (see above)")
    ap.add_argument("--plot", default="docs/results/quadrotor_crazyflow.png",
                    help="where --crosscheck writes its plot")
    ap.add_argument("--transfer", action="store_true", help="swarm episodes (see above)")
    ap.add_argument("--policy", default=None, help="checkpoint for --transfer")
    ap.add_argument("--swarm", type=_bounded(int, 2, "--swarm"), default=50,
                    help="robots for --transfer (>= 2)")
    ap.add_argument("--seeds", type=_bounded(int, 1, "--seeds"), default=5,
                    help="episodes per task for --transfer (>= 1): seeds --first-seed, ...")
    ap.add_argument("--first-seed", type=_bounded(int, 0, "--first-seed"), default=0,
                    help="first seed for --transfer (>= 0)")
    ap.add_argument("--safety", nargs="?", const="separation", choices=("separation", "orca"),
                    help="wrap the controller in a decentralised safety layer: the "
                         "SeparationFilter (bare --safety) or 3-D ORCA (orca3d.ORCA3DFilter)")
    ap.add_argument("--steps", type=_bounded(int, 1, "--steps"), default=None,
                    help="control steps per episode (>= 1); default: scaled to each "
                         "episode's layout (--crossings, see above)")
    ap.add_argument("--crossings", type=_bounded(float, 0.0, "--crossings", strict=True),
                    default=HORIZON_CROSSINGS,
                    help="horizon without --steps: layout crossings at max_speed (> 0), "
                         "+ 10 s")
    ap.add_argument("--terminal-velocity", action="store_true",
                    help="--transfer with the inner loop's terminal_velocity planner on")
    ap.add_argument("--tasks", nargs="+", type=_quadrotor_task, default=["cube", "word_w"],
                    help="quadrotor tasks, or word:TEXT")
    ap.add_argument("--words", nargs="+", type=_word, default=[],
                    help="words drawn on word_w's vertical plane, as dense as the W "
                         "(added to --tasks as word:TEXT), e.g. --words GPG")
    ap.add_argument("--records", default="results/bench_quadrotor_episodes.json",
                    help="--transfer: one record per episode, written as each ends; a rerun "
                         "skips the episodes recorded there ('' for none)")
    ap.add_argument("--report", metavar="RECORDS", default=None,
                    help="only print the markdown table of an episode records file")
    args = ap.parse_args(argv)
    args.tasks = list(dict.fromkeys(args.tasks + [WORD_TASK + w for w in args.words]))
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.report:
        print(report(load_records(Path(args.report))))
        return
    result: dict = {"mujoco": mujoco.__version__,
                    "machine": platform.processor() or platform.machine()}
    if args.crosscheck:
        result.update(crosscheck(Path(args.plot)))
    elif args.tracking_only:
        result.update(tracking_table())
    elif not args.no_speed:
        result.update(benchmark(args.quick))
        result.update(tracking_table())
    if args.transfer:
        result["transfer"] = transfer(args.policy, args.swarm, args.seeds,
                                      safety=args.safety, steps=args.steps,
                                      tasks=tuple(args.tasks),
                                      records_path=args.records or None,
                                      first_seed=args.first_seed, crossings=args.crossings,
                                      terminal_velocity=args.terminal_velocity)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")


# Rows of the tracking table: (label, actuation, config overrides).
TRACKING_VARIANTS = (
    ("shipped (rotor-level, numpy wrench)", "wrench", {}),
    ("MuJoCo rotor actuators", "rotors", {}),
    ("no velocity feedback", "wrench", {"velocity_feedback": False}),
    ("no rotor-lag compensation", "wrench", {"rotor_lag_compensation": False}),
    ("+ acceleration lead 20 ms", "wrench", {"acceleration_lead": 0.02}),
    ("terminal-velocity planner", "wrench", {"terminal_velocity": True}),
    ("ideal rotors (rotor_tau 0)", "wrench", {"rotor_tau": 0.0}),
    ("slow rotors (rotor_tau 0.145 s)", "wrench", {"rotor_tau": 0.145}),
    ("lumped thrust + orientation servo", "orientation", {}),
)
TRACKING_SEEDS = (0, 1, 2, 3)


def tracking_table(presets: tuple[str, ...] = ("crazyflie", "airsim")) -> dict:
    """The tracking table and step responses per preset (printed as they come)."""
    rows, steps = [], []
    for preset in presets:
        print(f"tracking, {preset}: RMS error / command RMS over 10 Hz random commands, "
              f"seeds {list(TRACKING_SEEDS)}", flush=True)
        for label, act, extra in TRACKING_VARIANTS:
            runs = [tracking_error(preset, act, seed=s, **extra) for s in TRACKING_SEEDS]
            ratio = [r["rms_error"] / r["rms_command"] for r in runs]
            row = {"preset": preset, "variant": label, "actuation": act, "overrides": extra,
                   "rms_error": float(np.mean([r["rms_error"] for r in runs])),
                   "rms_command": float(np.mean([r["rms_command"] for r in runs])),
                   "ratio_mean": float(np.mean(ratio)), "ratio_max": float(np.max(ratio)),
                   "rms_error_per_axis": np.mean([r["rms_error_per_axis"] for r in runs],
                                                 axis=0).tolist(),
                   "crashed": any(r["crashed"] for r in runs)}
            rows.append(row)
            ax = row["rms_error_per_axis"]
            print(f"  {label:36s} {row['rms_error']:.3f} / {row['rms_command']:.3f} m/s^2 = "
                  f"{100 * row['ratio_mean']:5.1f} % (max {100 * row['ratio_max']:5.1f} %), "
                  f"axes x y z {ax[0]:.2f} {ax[1]:.2f} {ax[2]:.2f}"
                  + ("  CRASHED" if row["crashed"] else ""), flush=True)
        alpha = float(PRESETS[preset].max_angular_accel[:2].min())
        floor = [time_optimal_tilt_floor(alpha, seed=s) for s in TRACKING_SEEDS]
        rows.append({"preset": preset, "variant": "time-optimal tilt floor",
                     "max_angular_accel": alpha, "ratio_mean": float(np.mean(floor)),
                     "ratio_max": float(np.max(floor))})
        print(f"  {'floor: time-optimal tilt, no lag':36s} at {alpha:.0f} rad/s^2: "
              f"{100 * np.mean(floor):5.1f} % (max {100 * np.max(floor):5.1f} %)", flush=True)
        for a in ((2.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 0.0, 2.0)):
            r = step_response(preset, "wrench", accel=a, duration=1.0)
            r = {k: v for k, v in r.items() if k not in ("time_s", "accel_along_command")}
            steps.append(r)
            first = r["first_period_mean_accel"]
            print(f"  step {r['axis']} 2 m/s^2: first 100 ms mean {first:.2f} m/s^2, rise "
                  f"{1e3 * r['rise_time_s']:.0f} ms, settle(5%) "
                  f"{1e3 * r['settling_time_s']:.0f} ms, overshoot {100 * r['overshoot_rel']:.0f}"
                  f" %, steady error {100 * r['steady_state_error_rel']:.2g} %", flush=True)
    return {"tracking_table": rows, "step_response": steps}


CRAZYFLOW_VENV = Path(__file__).resolve().parents[1] / "build" / "crazyflow_venv"
CRAZYFLOW_SPEC = "crazyflow==0.4.0"

# Runs inside Crazyflow's venv: reads the CF2X numbers and the manoeuvre as JSON on stdin,
# prints the velocity at every 500 Hz step as JSON.
_CRAZYFLOW_CHILD = r"""
import json, sys
import numpy as np
import jax.numpy as jnp
from crazyflow.control import Control
from crazyflow.sim import Sim

a = json.load(sys.stdin)
sim = Sim(drone="cf2x_L250", dynamics="first_principles", control=Control.attitude,
          freq=a["freq"], attitude_freq=a["freq"])
d = sim.data


def like(old, x):  # x in the shape of the parameter it replaces (batched per world)
    x = np.asarray(x, dtype=np.float32)
    return jnp.asarray(np.broadcast_to(x.reshape(()) if x.size == 1 else x, np.shape(old)))


J = np.diag(a["inertia"])
new = {"mass": [a["mass"]], "L": [a["lever"]], "J": J, "J_inv": np.linalg.inv(J),
       "rpm2thrust": [0.0, 0.0, a["kf"]], "rpm2torque": [0.0, 0.0, a["km"]],
       "drag_matrix": np.diag(a["drag"])}
if a["rotor_dyn_coef"]:
    new["rotor_dyn_coef"] = a["rotor_dyn_coef"]
params = d.params.replace(**{k: like(getattr(d.params, k), v) for k, v in new.items()})
ctrl = {"thrust_max": [a["rotor_max_thrust"]], "L": [a["lever"]],
        "thrust2torque": [a["km"] / a["kf"]], "rpm2thrust": [0.0, 0.0, a["kf"]]}
att, ft = d.controls.attitude, d.controls.force_torque
att = att.replace(params={k: like(v, ctrl[k]) if k in ctrl else v
                          for k, v in att.params.items()})
ft = ft.replace(params={k: like(v, ctrl[k]) if k in ctrl else v
                        for k, v in ft.params.items()})
controls = d.controls.replace(attitude=att, force_torque=ft)
f32 = lambda x: jnp.asarray(np.asarray(x, dtype=np.float32))
hover_rpm = float(np.sqrt(a["mass"] * 9.81 / (4 * a["kf"])))
states = d.states.replace(pos=f32([[[0.0, 0.0, 1.0]]]),
                          rotor_vel=f32([[[hover_rpm] * 4]]))
sim.data = d.replace(params=params, controls=controls, states=states)
vel, pos = [], []
for cmd, n in a["segments"]:
    sim.attitude_control(f32([[cmd]]))
    for _ in range(n):
        sim.step(1)
        vel.append(np.asarray(sim.data.states.vel)[0, 0].tolist())
        pos.append(np.asarray(sim.data.states.pos)[0, 0].tolist())
print(json.dumps({"vel": vel, "pos": pos}))
"""


def _crazyflow_python() -> Path:
    """Crazyflow's interpreter, its venv created and filled on first use."""
    py = CRAZYFLOW_VENV / "bin" / "python"
    if not py.exists():
        print(f"creating {CRAZYFLOW_VENV} with {CRAZYFLOW_SPEC} (first use)", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(CRAZYFLOW_VENV)], check=True)
        subprocess.run([str(py), "-m", "pip", "install", "-q", CRAZYFLOW_SPEC], check=True)
    return py


def crosscheck(out_png: Path, hover_s: float = 0.5, step_s: float = 1.0,
               accel: float = 2.0) -> dict:
    """Hover, then a lateral step, in Crazyflow and here, with the CF2X numbers."""
    from gpg_mujoco.quadrotor.analysis import _single
    from gpg_mujoco.quadrotor.control import acceleration_to_commands

    p = PRESETS["crazyflie"]
    freq = 500
    # The attitude command of the exact acceleration map, as both inner loops receive it.
    cmd = acceleration_to_commands(np.array([accel, 0.0, 0.0]), p.mass, p.max_thrust)
    hover = [0.0, 0.0, 0.0, p.hover_thrust]
    step = [float(cmd.roll), float(cmd.pitch), 0.0, float(cmd.thrust)]
    omega = 2 * math.pi / 60 * math.sqrt(p.hover_thrust / 4 / p.kf) * 4
    args = {"freq": freq, "mass": p.mass, "inertia": list(p.inertia),
            "lever": p.arm_length / math.sqrt(2), "kf": p.kf, "km": p.km,
            "rotor_max_thrust": p.rotor_max_thrust,
            # gym-pybullet-drones' rpm drag, linearised at hover (Crazyflow's drag is linear)
            "drag": [-c * omega for c in p.drag_coeff],
            "segments": [[hover, int(hover_s * freq)], [step, int(step_s * freq)]]}
    py = _crazyflow_python()
    runs = {}
    env = dict(os.environ, OMP_NUM_THREADS="1", JAX_PLATFORMS="cpu")
    for label, coef in (("Crazyflow, its identified rotor dynamics", None),
                        ("Crazyflow, rotors matched to rotor_tau 0.02 s", [25.0, 0.0, 25.0, 0.0])):
        res = subprocess.run([str(py), "-c", _CRAZYFLOW_CHILD], input=json.dumps(
            dict(args, rotor_dyn_coef=coef)), capture_output=True, text=True, env=env,
            check=True)
        runs[label] = json.loads(res.stdout.strip().splitlines()[-1])
    # This project: the crazyflie preset hovering at 1 m, the acceleration re-sent at 10 Hz.
    for label, extra in (("gpg-mujoco crazyflie (shipped loop)", {}),
                         ("gpg-mujoco, no velocity feedback", {"velocity_feedback": False})):
        w = _single("crazyflie", "wrench", 1.0 / freq, freq // 10, accel, altitude=1.0,
                    **extra)
        vel, pos = [], []
        for k in range(int((hover_s + step_s) * freq)):
            if k % (freq // 10) == 0:
                u = [0.0, 0.0, 0.0] if k < hover_s * freq else [1.0, 0.0, 0.0]
                w._apply_accel(w.acceleration_command(np.array([[u]])))
            w._physics(1)
            vel.append(w.velocities[0, 0].tolist())
            pos.append(w.positions[0, 0].tolist())
        runs[label] = {"vel": vel, "pos": pos}
    t = np.arange(1, int((hover_s + step_s) * freq) + 1) / freq - hover_s
    summary = {}
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for label, r in runs.items():
        v, q = np.array(r["vel"]), np.array(r["pos"])
        acc = np.diff(np.r_[v[:1] * 0 + v[0], v], axis=0)[:, 0] * freq
        i0 = int(hover_s * freq)
        first = float((v[i0 + freq // 10 - 1, 0] - v[i0 - 1, 0]) * 10)
        summary[label] = {"first_100ms_mean_accel": first,
                          "accel_at_0.5s": float(np.mean(acc[i0 + freq // 2 - 10:
                                                             i0 + freq // 2 + 10])),
                          "hover_drift_m": float(np.linalg.norm(q[i0 - 1] - [0, 0, 1.0])
                                                 if "Crazyflow" in label else
                                                 np.linalg.norm(q[i0 - 1] - q[0])),
                          "altitude_change_m": float(q[-1, 2] - q[i0 - 1, 2])}
        ax1.plot(t, acc, label=label, lw=1.2)
        ax2.plot(t, q[:, 2] - q[i0 - 1, 2], lw=1.2)
        print(f"  {label:46s} first 100 ms {first:5.2f} m/s^2, at 0.5 s "
              f"{summary[label]['accel_at_0.5s']:5.2f} m/s^2, altitude change "
              f"{summary[label]['altitude_change_m']:+.3f} m", flush=True)
    ax1.axhline(accel, color="k", lw=0.6, ls="--")
    ax1.set_ylabel("x acceleration (m/s^2)")
    ax1.set_ylim(-1.0, 3.5)
    ax1.legend(fontsize=7)
    ax1.set_title("CF2X: hover, then a 2 m/s^2 lateral step at t = 0")
    ax2.set_ylabel("altitude change (m)")
    ax2.set_xlabel("time since the step (s)")
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    print(f"wrote {out_png}")
    return {"crosscheck": summary}


def benchmark(quick: bool) -> dict:
    sizes = (10, 100) if quick else (10, 100, 1000)
    runs = []
    for n in sizes:
        for act in ("wrench", "rotors", "orientation"):
            big = n >= 1000
            takeoff = (0.4 if act == "orientation" else 3.0) if big else 15.0
            ctrl = 0 if (big and act == "orientation") else (4 if big else 20)
            if act == "rotors" and big:     # MuJoCo site actuators: O(N nv) a step, as above
                takeoff, ctrl = 0.4, 0
            r = speed(n, act, takeoff, ctrl)
            runs.append(r)
            print(f"N={n:5d} {act:11s} take-off {r['takeoff_steps_per_s']:8.0f} steps/s"
                  + (f"  policy loop {r['steps_per_s']:8.0f} physics steps/s "
                     f"({r['robot_steps_per_s'] / 1e3:.0f} k robot-steps/s, "
                     f"{r['control_steps_per_s']:.1f} control steps/s)" if ctrl else ""),
                  flush=True)
    return {"physics_hz": 500, "control_hz": 10, "speed": runs}


if __name__ == "__main__":
    main()
