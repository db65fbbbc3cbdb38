"""Quadrotor benchmark: simulation speed and acceleration tracking of the inner loop.

    nice -n 10 .venv/bin/python benchmarks/bench_quadrotor.py [--out results/bench_quadrotor.json]
                                                              [--quick] [--no-speed]
                                                              [--tracking-only]
                                                              [--transfer [--policy CKPT]]
                                                              [--safety [orca]]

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
    ap.add_argument("--tracking-only", action="store_true",
                    help="only the tracking table and step responses")
    ap.add_argument("--crosscheck", action="store_true",
                    help="only the Crazyflow cross-check and its plot (see above)")
    ap.add_argument("--plot", default="docs/results/quadrotor_crazyflow.png",
                    help="where --crosscheck writes its plot")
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
                                      tasks=tuple(args.tasks))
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
