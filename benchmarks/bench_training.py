"""Where a recipe's training time goes: seconds per iteration of each phase, and the total.

For each spec (default: the three shipped 10-robot recipes), per stage and phase:

- collect: one iteration's episodes (`batch_episodes` x `episode_steps`), with the expert's
  labels at every visited state in a DAgger phase;
- fit: the imitation update on a buffer holding one iteration's data and on a full buffer
  (`imitation.buffer` iterations: what every iteration after the first `buffer` pays);
- update: the policy-gradient update of a GPG phase;

then the projected wall time of the whole curriculum (the DAgger fit ramps up over the first
`buffer` iterations, then stays at the full-buffer cost), beside `training_wall_s` of the
shipped policy trained from that spec, when there is one. One thread (torch and OpenMP), as
`gpg-mujoco train` runs. Figures are medians of `--repeats` timings of the same iteration;
stage-end evaluations and checkpoints are not counted (a few seconds a stage).

    python benchmarks/bench_training.py [SPEC ...] [--repeats 1]
        [--json results/bench_training.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from gpg_mujoco.evaluation import code_version  # noqa: E402
from gpg_mujoco.gpg import training as tr  # noqa: E402
from gpg_mujoco.gpg.policy import PolicyConfig, build_policy  # noqa: E402
from gpg_mujoco.gpg.rollouts import make_backend, make_world, plan_chunks  # noqa: E402
from gpg_mujoco.resources import policies_dir  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SPECS = [ROOT / "train" / f"{s}_10.toml"
                 for s in ("single_integrator", "point_mass", "obstacles")]


def timed(fn, repeats: int) -> tuple[float, object]:
    """(median seconds of `repeats` calls, the last call's result)."""
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), result


def bench_stage(cfg: tr.TrainConfig, s_idx: int, policy: torch.nn.Module, repeats: int
                ) -> list[dict]:
    """The stage's phases, timed on this policy (its weights do not change the cost)."""
    chunks = plan_chunks(cfg.world_configs(), cfg.batch_episodes, cfg.rollout_chunks)
    rollouts = make_backend("inprocess", chunks, policy, seed=cfg.seed,
                            extras=tr.stage_extras(cfg),
                            safety=None if cfg.safety is None else cfg.safety.layer_kwargs())
    n = chunks[0].config.n_robots
    im, phases = cfg.imitation, []
    if im is not None and im.iterations:
        opt = torch.optim.Adam(policy.parameters(), lr=im.lr)
        kw = {"expert": im.expert, "beta": 0.5, "expert_kwargs": im.expert_kwargs}
        collect, batch = timed(lambda: rollouts.collect(policy, [s_idx, 0, 0], **kw), repeats)
        one = {k: batch[k] for k in ("features", "graph", "labels", "clearance")
               if batch[k] is not None}

        def fit(fill: int) -> float:
            data = {k: torch.cat([v] * fill, dim=1) for k, v in one.items()}
            return timed(lambda: tr.imitation_update(policy, opt, data, im, [0]), repeats)[0]

        fit_1, fit_full = fit(1), fit(im.buffer)
        # The buffer fills over the first `buffer` iterations: iteration i fits min(i+1, B).
        ramp = sum(fit_1 * (i + 1) for i in range(min(im.buffer, im.iterations)))
        stage_s = collect * im.iterations + ramp + fit_full * max(0, im.iterations - im.buffer)
        phases.append({"stage": cfg.name, "phase": "imitation", "iterations": im.iterations,
                       "collect_s": collect, "fit_s": fit_1, "fit_full_buffer_s": fit_full,
                       "iterations_per_s": 1.0 / (collect + fit_full), "projected_s": stage_s})
    if cfg.iterations:
        opt = torch.optim.Adam(policy.parameters(), lr=cfg.lr)
        collect, batch = timed(lambda: rollouts.collect(policy, [s_idx, 1, 0]), repeats)
        update = timed(lambda: tr.pg_update(policy, opt, batch, cfg, n), repeats)[0]
        phases.append({"stage": cfg.name, "phase": "pg", "iterations": cfg.iterations,
                       "collect_s": collect, "update_s": update,
                       "iterations_per_s": 1.0 / (collect + update),
                       "projected_s": (collect + update) * cfg.iterations})
    rollouts.close()
    return phases


def bench_spec(path: Path, repeats: int) -> dict:
    stages = tr.load_spec(path)
    first = stages[0]
    pcfg = PolicyConfig.from_dict(first.policy)
    obs_dim = make_world(first.world_config(), 1, 0).reset()["features"].shape[-1]
    policy = build_policy(pcfg, obs_dim, first.world_config().dim)
    phases = [ph for s_idx, cfg in enumerate(stages)
              for ph in bench_stage(cfg, s_idx, policy, repeats)]
    shipped = policies_dir() / path.stem / "metadata.json"
    wall = json.loads(shipped.read_text()).get("training_wall_s") if shipped.exists() else None
    return {"spec": str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path),
            "policy": pcfg.to_dict(), "phases": phases,
            "projected_s": sum(ph["projected_s"] for ph in phases),
            "shipped_training_wall_s": wall}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("specs", nargs="*", type=Path, default=DEFAULT_SPECS)
    p.add_argument("--repeats", type=int, default=1, help="timings per figure (median)")
    p.add_argument("--json", default="results/bench_training.json")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    missing = [str(s) for s in args.specs if not s.is_file()]
    if missing:
        p.error(f"no such spec file: {', '.join(missing)}")
    torch.set_num_threads(1)
    rows = []
    print(f"{'spec':<34} {'stage:phase':<18} {'iters':>5} {'collect s':>9} {'fit s':>7} "
          f"{'fit full s':>10} {'update s':>8} {'it/s':>6} {'projected s':>11}")
    for spec in args.specs:
        r = bench_spec(spec, args.repeats)
        rows.append(r)
        for ph in r["phases"]:
            def cell(key: str, width: int, ph=ph) -> str:
                return f"{ph[key]:>{width}.2f}" if key in ph else f"{'-':>{width}}"
            print(f"{r['spec']:<34} {ph['stage'] + ':' + ph['phase']:<18} "
                  f"{ph['iterations']:>5} {cell('collect_s', 9)} {cell('fit_s', 7)} "
                  f"{cell('fit_full_buffer_s', 10)} {cell('update_s', 8)} "
                  f"{ph['iterations_per_s']:>6.3f} {ph['projected_s']:>11.0f}")
        shipped = r["shipped_training_wall_s"]
        print(f"{r['spec']:<34} {'total':<18} {'':>5} {'':>9} {'':>7} {'':>10} {'':>8} "
              f"{'':>6} {r['projected_s']:>11.0f}"
              + ("" if shipped is None else f"   (shipped policy's training: {shipped:.0f} s)"),
              flush=True)
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "threads": 1, "cores": os.cpu_count(),
                               "code_version": code_version()}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
