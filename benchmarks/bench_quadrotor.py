"""Quadrotor benchmark: simulation speed and acceleration tracking of the inner loop.

    nice -n 10 .venv/bin/python benchmarks/bench_quadrotor.py [--out results/bench_quadrotor.json]
                                                              [--quick] [--no-speed]
                                                              [--transfer [--policy CKPT]]
                                                              [--safety [orca]]

Speed: physics steps/s (and robot-steps/s) of one arena of N quadrotors, for both inner loops:
"wrench" (numpy SO(3) loop -> xfrc_applied, one mj_step per physics step) and "orientation"
(thrust motor + native orientation servo, mj_step(nstep) with no Python per step). Measured
over the scripted take-off (contacts, crash checks and all) and, for the default loop, over
policy control steps (observation, reward included). Tracking: step responses from hover and
RMS error against random piecewise-constant 10 Hz commands.

--transfer: swarm episodes on quadrotors/cube and quadrotors/word_w (N = --swarm, --seeds
seeds) flown by a policy checkpoint trained on the 3-D point-mass world (--policy; loaded with
the quadrotor observation layout, so a mismatch fails loudly) or, without --policy, by the
assigned-goal geometric baseline (analysis.AssignedGoalController; centralised assignment).
--safety wraps it in the separation filter, --safety orca in 3-D ORCA (RVO2-3D), e.g.

    python benchmarks/bench_quadrotor.py --no-speed --transfer --safety orca --swarm 50 \
        --seeds 20 --policy assets/policies/transfer_free_goals_3d/policy.pt
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import mujoco
import numpy as np

from gpg_mujoco.quadrotor import QuadrotorConfig, QuadrotorWorld
from gpg_mujoco.quadrotor.analysis import (
    SWARM_SEPARATION,
    AssignedGoalController,
    SeparationFilter,
    evaluate,
    step_response,
    tracking_error,
)
from gpg_mujoco.quadrotor.orca3d import SWARM_ORCA, ORCA3DFilter


def speed(n: int, actuation: str, takeoff_s: float, control_steps: int) -> dict:
    cfg = QuadrotorConfig.from_dict({
        "n_robots": n, "actuation": actuation, "takeoff_timeout": takeoff_s,
        "starts": {"name": "grid", "spacing": 1.0},
        "goals": {"name": "random", "center": [0.0, 0.0, 3.0]}})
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


def transfer(policy_path: str | None, n: int, seeds: int, safety: str | None = None,
             steps: int = 900, tasks: tuple[str, ...] = ("cube", "word_w")) -> dict:
    """Swarm episodes on the cube and the W; the policy senses what it was trained with."""
    from gpg_mujoco.suite.quadrotors import task_config

    results = {}
    policy = sensing = None
    if policy_path:
        from gpg_mujoco.gpg.policy import load_policy
        from gpg_mujoco.tasks import sensing_of

        policy, ckpt = load_policy(policy_path)
        policy.eval()
        sensing = sensing_of(ckpt["metadata"])
    for task in tasks:
        overrides: dict = {"n_robots": n, "episode_steps": steps, **(sensing or {})}
        if task == "word_w":      # the W's closest pair shrinks with N: keep it >= 0.25 m
            overrides["goals"] = {"name": "text", "text": "W", "scale": max(8.0, 0.15 * n)}
        cfg = task_config(task, **overrides)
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
        runs = evaluate(controller, cfg, list(range(seeds)))
        summary = {"method": method, "n_robots": n, "episodes": len(runs),
                   "interventions": int(getattr(controller, "interventions", 0)),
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/bench_quadrotor.json")
    ap.add_argument("--quick", action="store_true", help="N = 10, 100 only")
    ap.add_argument("--no-speed", action="store_true", help="skip speed and tracking")
    ap.add_argument("--transfer", action="store_true", help="swarm episodes (see above)")
    ap.add_argument("--policy", default=None, help="checkpoint for --transfer")
    ap.add_argument("--swarm", type=int, default=50, help="robots for --transfer")
    ap.add_argument("--seeds", type=int, default=5, help="episodes per task for --transfer")
    ap.add_argument("--safety", nargs="?", const="separation", choices=("separation", "orca"),
                    help="wrap the controller in a decentralised safety layer: the "
                         "SeparationFilter (bare --safety) or 3-D ORCA (orca3d.ORCA3DFilter)")
    ap.add_argument("--steps", type=int, default=900, help="control steps per episode")
    ap.add_argument("--tasks", nargs="+", default=["cube", "word_w"])
    args = ap.parse_args()
    result: dict = {"mujoco": mujoco.__version__,
                    "machine": platform.processor() or platform.machine()}
    if not args.no_speed:
        result.update(benchmark(args.quick))
    if args.transfer:
        result["transfer"] = transfer(args.policy, args.swarm, args.seeds,
                                      safety=args.safety, steps=args.steps,
                                      tasks=tuple(args.tasks))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")


def benchmark(quick: bool) -> dict:
    sizes = (10, 100) if quick else (10, 100, 1000)
    runs = []
    for n in sizes:
        for act in ("wrench", "orientation"):
            big = n >= 1000
            takeoff = (0.4 if act == "orientation" else 3.0) if big else 15.0
            ctrl = 0 if (big and act == "orientation") else (4 if big else 20)
            r = speed(n, act, takeoff, ctrl)
            runs.append(r)
            print(f"N={n:5d} {act:11s} take-off {r['takeoff_steps_per_s']:8.0f} steps/s"
                  + (f"  policy loop {r['steps_per_s']:8.0f} physics steps/s "
                     f"({r['robot_steps_per_s'] / 1e3:.0f} k robot-steps/s, "
                     f"{r['control_steps_per_s']:.1f} control steps/s)" if ctrl else ""),
                  flush=True)
    responses = []
    for preset in ("crazyflie", "airsim"):
        for act in ("wrench", "orientation"):
            for a in ((2.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 0.0, 2.0)):
                r = step_response(preset, act, accel=a)
                responses.append(r)
                print(f"step {preset:9s} {act:11s} a={a}: rise {r['rise_time_s']:.3f} s, "
                      f"settle(5%) {r['settling_time_s']:.3f} s, steady error "
                      f"{100 * r['steady_state_error_rel']:.2g} %, overshoot "
                      f"{100 * r['overshoot_rel']:.1f} %")
    tracking = []
    for preset in ("crazyflie", "airsim"):
        for act in ("wrench", "orientation"):
            r = tracking_error(preset, act)
            tracking.append(r)
            print(f"tracking {preset:9s} {act:11s} 10 Hz random commands: RMS error "
                  f"{r['rms_error']:.3f} m/s^2 (command RMS {r['rms_command']:.3f})")
    return {"physics_hz": 500, "control_hz": 10, "speed": runs, "step_response": responses,
            "tracking": tracking}


if __name__ == "__main__":
    main()
