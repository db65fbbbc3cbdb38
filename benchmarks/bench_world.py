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
  steps (how `gpg/training.py` collects batches);
- vector env (B > 1): the same staggered episodes through the gymnasium vector env
  (`envs.vector_env.DisksVectorEnv`, NEXT_STEP autoreset, info arrays), as a user's own RL
  loop sees the world; "vec/e2e" is its rate over the bare world's;
- TorchRL env (B > 1, when the `torchrl` extra is installed): the same through
  `envs.torchrl_env.DisksTorchRLEnv.step_and_maybe_reset`; "trl/e2e" likewise.
Prints a table and writes JSON (default results/bench_world.json). One thread throughout,
unless `--threads K` gives the world's physics K threads.

Peer: VMAS (the Vectorized Multi-Agent Simulator, `pip install -e '.[vmas]'`). A second table
in the same run puts VMAS's `simple_spread` and `navigation` scenarios beside our bare world,
vector env and TorchRL env, in agent-steps/s (robot-control-steps/s for ours). The comparison
is made fair by running every row under one protocol:
- the same size: 256 parallel envs x 10 agents (VMAS `num_envs=256, n_agents=10`, CPU);
- the same number of steps: `warmup` (20) untimed steps after a reset, then `steps` timed
  steps (200 with --quick, else 1000) per round, three rounds, best round kept; the rounds
  are interleaved (every row runs its round in turn), so a shared machine's changing load
  falls on all rows alike; the first calls' allocations and torch's lazy set-up fall in the
  warm-up;
- the same episode pattern: 200-step episodes all starting together, every env reset when its
  episode ends (VMAS `max_steps=200`, `env.reset()`; ours `DiskWorld.reset`, the vector env's
  NEXT_STEP autoreset, TorchRL's `step_and_maybe_reset`), so resets are in the timed window of
  both;
- one fixed batch of uniform random actions in the action range, made before timing;
- one thread: `torch.set_num_threads(1)` (VMAS is torch; so is our TorchRL env) and our world
  at `threads=1` even under `--threads K`; OMP_NUM_THREADS=1 by default.
What one step is differs, and the table's last column says it: one of our steps is
`control_substeps` (5) MuJoCo steps of 10 ms (implicitfast integrator, disk-disk contacts
solved as constraints; random_swarm has no walls or obstacles) plus the kNN observations,
reward and graph; one VMAS step is its own vectorised 2-D point-mass integration (`dt` 0.1 s,
split into the scenario's substeps, collisions as penalty forces between every pair of
agents) plus its observations (navigation: a 12-ray lidar per agent; simple_spread: every
agent's and landmark's relative position), rewards and dones. A row's rate is agent-steps per
wall second, not per simulated second (ours advances 50 ms a step, VMAS 100 ms); "cpu ms" is
the process's CPU time per step, less sensitive to other jobs on the machine; "/world" is a
row's rate over DiskWorld.step's.
Without vmas installed the VMAS rows are skipped with one printed line.

Findings (vmas 1.5.2, torch 2.13 CPU, 200 timed steps as in --quick; one full --quick run and
one run of the peer table alone, on 2 shared cores under a load average of ~4.7 from other
jobs, so rates moved by up to 1.6x between runs; trust ratios within a run more than rates):
at 256 x 10, DiskWorld.step ran 226k-233k robot-steps/s (~11 ms a step), the vector env and
the TorchRL env 0.80-1.08x of it; VMAS simple_spread ran 70k-113k agent-steps/s (23-37 ms a
step, 0.30-0.50x of DiskWorld.step) and VMAS navigation 33k-53k (48-77 ms, 0.15-0.23x; its
lidar casts 12 rays against every other agent). On one CPU thread our MuJoCo step with
contact, kNN observations and graph is thus 2-3.3x (simple_spread) and 4.3-6.7x (navigation)
faster per agent-step than VMAS's simpler 2-D step, though VMAS advances twice the simulated
time a step (100 ms vs 50 ms). VMAS is built for GPU batches of thousands of envs; this table
says nothing about that regime, only about CPU, one thread, 256 x 10.

    python benchmarks/bench_world.py [--quick] [--threads K] [--json PATH] [--no-peers]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from gpg_mujoco.envs.vector_env import DisksVectorEnv  # noqa: E402
from gpg_mujoco.sim.config import WorldConfig  # noqa: E402
from gpg_mujoco.sim.scene import build_spec  # noqa: E402
from gpg_mujoco.sim.world import DiskWorld  # noqa: E402
from gpg_mujoco.tasks import task_config  # noqa: E402

SIZES = [(256, 5), (256, 10), (1, 100), (1, 1000), (1, 10000)]
PEER_SIZE = (256, 10)  # envs x agents of the VMAS comparison
PEER_EPISODE = 200  # steps per episode, ours and VMAS's max_steps
VMAS_SCENARIOS = ["simple_spread", "navigation"]


def _time(fn: Callable[[], None], min_time: float) -> float:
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


def one_model(cfg: WorldConfig, batch: int) -> tuple[mujoco.MjModel, mujoco.MjData]:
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
    """One row of the main table: physics, end-to-end and env rates at B x N."""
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


Stepper = tuple[str, str, str, Callable[[], None]]  # simulator, what, one step is, step()


def _time_interleaved(steppers: list[Stepper], steps: int, warmup: int,
                      rounds: int) -> list[tuple[float, float]]:
    """(wall, CPU) seconds per step of each stepper: `warmup` untimed steps each, then `rounds`
    rounds in which every stepper runs `steps` timed steps in turn; best round of each.
    Interleaving spreads a shared machine's changing load over all rows alike."""
    for *_, step in steppers:
        for _ in range(warmup):
            step()
    best = [(np.inf, np.inf)] * len(steppers)
    for _ in range(rounds):
        for i, (*_, step) in enumerate(steppers):
            wall, cpu = time.perf_counter(), time.process_time()
            for _ in range(steps):
                step()
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            best[i] = (min(best[i][0], wall / steps), min(best[i][1], cpu / steps))
    return best


def peers_ours(batch: int, n: int) -> list[Stepper]:
    """Our world, vector env and TorchRL env (when installed) at batch x n, one thread."""
    import torch

    cfg = task_config("disks", "random_swarm", n_robots=n, episode_steps=PEER_EPISODE)
    actions = np.random.default_rng(0).uniform(-1, 1, (batch, n, 2))
    step_is = (f"{cfg.control_substeps} MuJoCo steps x {1e3 * cfg.physics_timestep:.0f} ms "
               "w/ contact + kNN obs, reward, graph")
    world = DiskWorld(cfg, batch_size=batch, seed=0, threads=1)
    world.reset()

    def world_step() -> None:
        res = world.step(actions)
        if res.done.any():
            world.reset(np.flatnonzero(res.done))

    env = DisksVectorEnv(config=cfg, num_envs=batch, threads=1)
    env.reset(seed=0)
    steppers = [("gpg-mujoco", "DiskWorld.step", step_is, world_step),
                ("gpg-mujoco", "gymnasium vector env", step_is, lambda: env.step(actions))]
    try:
        from gpg_mujoco.envs.torchrl_env import DisksTorchRLEnv
    except ImportError:
        print("torchrl not installed: TorchRL peer row skipped")
        return steppers
    tenv = DisksTorchRLEnv(config=cfg, num_envs=batch, threads=1)
    tenv.set_seed(0)
    td = tenv.reset()
    act = torch.as_tensor(actions, dtype=torch.float32)

    def trl_step() -> None:
        nonlocal td
        td.set(("robots", "action"), act)
        _, td = tenv.step_and_maybe_reset(td)

    return steppers + [("gpg-mujoco", "TorchRL env", step_is, trl_step)]


def _vmas_stepper(vmas: Any, scenario: str, batch: int, n: int) -> Stepper:
    """One VMAS scenario on CPU, fixed random actions, every finished env reset."""
    import torch

    env = vmas.make_env(scenario=scenario, num_envs=batch, device="cpu", n_agents=n, seed=0,
                        max_steps=PEER_EPISODE, continuous_actions=True)
    assert len(env.agents) == n, (scenario, len(env.agents))
    env.reset()
    gen = torch.Generator().manual_seed(0)
    actions = [(2 * torch.rand(batch, env.get_agent_action_size(a), generator=gen) - 1)
               * a.u_range for a in env.agents]

    def step() -> None:
        _, _, done, _ = env.step(actions)
        if done.all():
            env.reset()
        elif done.any():  # navigation ends an env early once every agent is on its goal
            for i in torch.nonzero(done).flatten().tolist():
                env.reset_at(i)

    substeps = getattr(env.world, "_substeps", 1)
    obs = "12-ray lidar" if scenario == "navigation" else "all-agent obs"
    step_is = (f"VMAS 2-D {substeps} x {1e3 * env.world.dt / substeps:.0f} ms, "
               f"penalty collisions + {obs}, reward")
    return "vmas", scenario, step_is, step


def peers(steps: int, warmup: int = 20, rounds: int = 3) -> dict:
    """The peer table: ours and VMAS at PEER_SIZE, same steps, one thread; prints it."""
    import torch

    torch.set_num_threads(1)
    batch, n = PEER_SIZE
    print(f"\npeer comparison: {batch} envs x {n} agents, {warmup} warm-up + {steps} timed "
          f"steps x {rounds} interleaved rounds (best), {PEER_EPISODE}-step episodes, 1 thread")
    steppers = peers_ours(batch, n)
    try:
        import vmas
    except ImportError:
        vmas = None
        print("vmas not installed (pip install -e '.[vmas]'): VMAS rows skipped")
    else:
        steppers += [_vmas_stepper(vmas, sc, batch, n) for sc in VMAS_SCENARIOS]
    times = _time_interleaved(steppers, steps, warmup, rounds)
    rows = [{"simulator": sim, "what": what, "step_is": step_is, "batch": batch, "n_agents": n,
             "ms_per_step": 1e3 * wall, "cpu_ms_per_step": 1e3 * cpu,
             "agent_steps_per_s": batch * n / wall, "over_disk_world": times[0][0] / wall}
            for (sim, what, step_is, _), (wall, cpu) in zip(steppers, times, strict=True)]
    print(f"{'simulator':>10} {'what':<21} {'agent-steps/s':>13} {'ms/step':>8} {'cpu ms':>7} "
          f"{'/world':>6}  one step is")
    for r in rows:
        print(f"{r['simulator']:>10} {r['what']:<21} {r['agent_steps_per_s']:>13,.0f} "
              f"{r['ms_per_step']:>8.2f} {r['cpu_ms_per_step']:>7.2f} "
              f"{r['over_disk_world']:>6.2f}  {r['step_is']}")
    return {"batch": batch, "n_agents": n, "steps": steps, "warmup": warmup, "rounds": rounds,
            "episode_steps": PEER_EPISODE, "threads": 1,
            "vmas": vmas.__version__ if vmas else None, "rows": rows}


def main() -> None:
    """Run the main table, then the peer table; write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short timings, skip N=10000")
    parser.add_argument("--threads", type=int, default=1,
                        help="DiskWorld threads (MuJoCo's rollout pool); the rest is 1 thread")
    parser.add_argument("--json", default="results/bench_world.json")
    parser.add_argument("--no-peers", action="store_true",
                        help="skip the peer table (ours vs VMAS at 256 x 10)")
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
    peer = None if args.no_peers else peers(200 if args.quick else 1000)
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "summary": summary, "peers": peer,
                               "mujoco": mujoco.__version__,
                               "machine": platform.processor() or platform.machine(),
                               "cores": os.cpu_count()}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
