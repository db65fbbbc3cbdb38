"""World throughput: robot-control-steps per second, end to end vs pure physics.

For each B x N it measures, in the same run and on the same compiled scene:
- physics: `DiskWorld.simulate()` alone (one `mujoco.rollout` of every episode's
  control_substeps physics steps);
- one-model physics (B > 1): the same B episodes as B arenas of one MjModel, stepped by one
  `mj_step(nstep=control_substeps)`: cheaper per step, but its solve couples the arenas, so
  an episode's trajectory would depend on its batch (the column prices the exactness);
- end to end: `DiskWorld.step` (actions -> physics -> contacts, reward, kNN observations,
  graph) plus the resets of finished episodes, in two patterns: episodes staggered so about
  B / 200 of them reset at every step (auto-reset), and all B resetting together every 200
  steps (how `training.py` collects batches);
- vector env (B > 1): the same staggered episodes through the gymnasium vector env
  (`envs.vector_env.DisksVectorEnv`, NEXT_STEP autoreset, info arrays), as a user's own RL
  loop sees the world; "vec/e2e" is its rate over the bare world's;
- TorchRL env (B > 1, when the `torchrl` extra is installed): the same through
  `envs.torchrl_env.DisksTorchRLEnv.step_and_maybe_reset`; "trl/e2e" likewise.
Prints a table and writes JSON (default results/bench_world.json). One thread throughout,
unless `--threads K` gives the world's physics K threads.

    python benchmarks/bench_world.py [--quick] [--threads K] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from gpg_mujoco.envs.vector_env import DisksVectorEnv  # noqa: E402
from gpg_mujoco.scene import build_spec  # noqa: E402
from gpg_mujoco.tasks import task_config  # noqa: E402
from gpg_mujoco.world import DiskWorld  # noqa: E402

SIZES = [(256, 5), (256, 10), (1, 100), (1, 1000), (1, 10000)]


def _time(fn, min_time: float) -> float:
    """Seconds per call, measured over at least `min_time` seconds (best of two rounds)."""
    best = np.inf
    for _ in range(2):
        calls, start = 0, time.perf_counter()
        while True:
            fn()
            calls += 1
            elapsed = time.perf_counter() - start
            if elapsed >= min_time and calls >= 3:
                break
        best = min(best, elapsed / calls)
    return best


def one_model(cfg, batch: int) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """B copies of the world's one-arena scene side by side in one compiled model."""
    parent = mujoco.MjSpec()
    child_memory = build_spec(cfg).memory
    parent.memory = batch * child_memory
    parent.option.timestep = cfg.physics_timestep
    parent.option.gravity = [0.0, 0.0, 0.0]
    parent.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    parent.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
    spacing = 3.0 * cfg.arena + 1.0
    cols = math.ceil(math.sqrt(batch))
    for b in range(batch):
        child = build_spec(cfg)
        child.memory = -1
        frame = parent.worldbody.add_frame(pos=[(b % cols) * spacing, (b // cols) * spacing, 0])
        parent.attach(child, frame=frame, prefix=f"arena{b}_")
    model = parent.compile()
    return model, mujoco.MjData(model)


def bench(batch: int, n: int, min_time: float, threads: int = 1) -> dict:
    cfg = task_config("disks", "random_swarm", n_robots=n, episode_steps=200)
    t0 = time.perf_counter()
    world = DiskWorld(cfg, batch_size=batch, seed=0, threads=threads)
    compile_s = time.perf_counter() - t0
    world.reset()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (batch, n, 2))

    def physics() -> None:
        world.simulate()

    joint = None
    if batch > 1:
        model, data = one_model(cfg, batch)
        data.qpos[:] = world.positions.ravel()
        data.ctrl[:] = (actions * cfg.max_speed).ravel()
        joint = _time(lambda: mujoco.mj_step(model, data, nstep=cfg.control_substeps),
                      min_time)

    def end_to_end() -> None:
        res = world.step(actions)
        if res.done.any():
            world.reset(np.flatnonzero(res.done))

    # Stagger the episodes so resets are spread out, as in training with auto-reset.
    world.steps[:] = rng.integers(0, cfg.episode_steps, batch)
    t_phys = _time(physics, min_time)
    world.reset()
    world.steps[:] = rng.integers(0, cfg.episode_steps, batch)
    t_e2e = _time(end_to_end, min_time)
    world.reset()
    t_sync = _time(end_to_end, min_time)  # all episodes in step: one reset of all B per 200
    t_vec = None
    if batch > 1:
        env = DisksVectorEnv(config=cfg, num_envs=batch, threads=threads)
        env.reset(seed=0)
        env.world.steps[:] = rng.integers(0, cfg.episode_steps, batch)
        t_vec = _time(lambda: env.step(actions), min_time)
    t_trl = None
    if batch > 1:
        try:
            import torch

            from gpg_mujoco.envs.torchrl_env import DisksTorchRLEnv
        except ImportError:
            pass
        else:
            tenv = DisksTorchRLEnv(config=cfg, num_envs=batch, threads=threads)
            tenv.set_seed(0)
            td = tenv.reset()
            tenv.world.steps[:] = rng.integers(0, cfg.episode_steps, batch)
            act = torch.as_tensor(actions, dtype=torch.float32)

            def trl_step() -> None:
                nonlocal td
                td.set(("robots", "action"), act)
                _, td = tenv.step_and_maybe_reset(td)

            t_trl = _time(trl_step, min_time)
    robots = batch * n
    return {"batch": batch, "n_robots": n, "threads": threads, "compile_s": compile_s,
            "physics_ms": 1e3 * t_phys, "end_to_end_ms": 1e3 * t_e2e,
            "physics_rate": robots / t_phys, "end_to_end_rate": robots / t_e2e,
            "ratio": t_phys / t_e2e, "us_per_robot": 1e6 * t_e2e / robots,
            "end_to_end_sync_rate": robots / t_sync, "ratio_sync": t_phys / t_sync,
            "one_model_physics_rate": robots / joint if joint else None,
            "vector_env_rate": robots / t_vec if t_vec else None,
            "vector_env_over_end_to_end": t_e2e / t_vec if t_vec else None,
            "torchrl_env_rate": robots / t_trl if t_trl else None,
            "torchrl_env_over_end_to_end": t_e2e / t_trl if t_trl else None,
            "physics_over_one_model": t_phys / joint if joint else None,
            "memory_arena_mb": world.model.narena / 1e6}  # one scratch MjData per world


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short timings, skip N=10000")
    parser.add_argument("--threads", type=int, default=1,
                        help="DiskWorld threads (MuJoCo's rollout pool); the rest is 1 thread")
    parser.add_argument("--json", default="results/bench_world.json")
    args = parser.parse_args()
    sizes = SIZES[:-1] if args.quick else SIZES
    min_time = 0.3 if args.quick else 2.0
    rows = []
    print(f"{'B x N':>12} {'physics/s':>12} {'1-model/s':>11} {'e2e/s':>12} {'e2e/phys':>9} "
          f"{'sync e2e/s':>11} {'sync/phys':>9} {'vec env/s':>11} {'vec/e2e':>8} "
          f"{'trl env/s':>11} {'trl/e2e':>8} "
          f"{'ms/step':>8} {'us/robot':>9} {'compile s':>9}")
    for b, n in sizes:
        r = bench(b, n, min_time, args.threads)
        rows.append(r)
        joint = f"{r['one_model_physics_rate']:>11,.0f}" if b > 1 else f"{'-':>11}"
        vec = (f"{r['vector_env_rate']:>11,.0f} {r['vector_env_over_end_to_end']:>8.2f}"
               if b > 1 else f"{'-':>11} {'-':>8}")
        vec += (f" {r['torchrl_env_rate']:>11,.0f} {r['torchrl_env_over_end_to_end']:>8.2f}"
                if r["torchrl_env_rate"] else f" {'-':>11} {'-':>8}")
        print(f"{b:>5} x {n:<5} {r['physics_rate']:>12,.0f} {joint} "
              f"{r['end_to_end_rate']:>12,.0f} "
              f"{r['ratio']:>9.2f} {r['end_to_end_sync_rate']:>11,.0f} "
              f"{r['ratio_sync']:>9.2f} {vec} {r['end_to_end_ms']:>8.2f} "
              f"{r['us_per_robot']:>9.3f} {r['compile_s']:>9.2f}", flush=True)
    by_n = {(r["batch"], r["n_robots"]): r for r in rows}
    summary = {}
    if (1, 100) in by_n and (1, 10000) in by_n:
        summary["per_robot_cost_10000_over_100"] = (by_n[1, 10000]["us_per_robot"]
                                                    / by_n[1, 100]["us_per_robot"])
        print(f"per-robot cost N=10000 / N=100: {summary['per_robot_cost_10000_over_100']:.2f}")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "summary": summary, "mujoco": mujoco.__version__,
                               "machine": platform.processor() or platform.machine(),
                               "cores": os.cpu_count()}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
