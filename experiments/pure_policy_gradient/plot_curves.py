"""Training-curve figure: GPG vs VPG (pure recipes, 5 robots) and the shipped recipe, per setting.

    python experiments/pure_policy_gradient/plot_curves.py   # reads results/training/*/log.csv
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

RUNS = Path("results/training")
OUT = Path("experiments/pure_policy_gradient/training_curves.png")


def read(run: Path) -> dict[str, list[float]]:
    cols: dict[str, list[float]] = {}
    with open(run / "log.csv") as fh:
        for row in csv.DictReader(fh):
            for k in ("global_iter", "wall_s", "coverage_success", "strict_success", "return",
                      "final_coverage"):
                cols.setdefault(k, []).append(float(row[k]))
            cols.setdefault("phase", []).append(row["phase"])
    return cols


def smooth(x: list[float], k: int = 10) -> list[float]:
    out, acc = [], 0.0
    for i, v in enumerate(x):
        acc += v
        if i >= k:
            acc -= x[i - k]
        out.append(acc / min(i + 1, k))
    return out


def main() -> None:
    if len(sys.argv) > 1 or not RUNS.is_dir():
        raise SystemExit(f"usage: python {OUT.parent}/plot_curves.py (no arguments); it reads "
                         f"the training logs under {RUNS}/ (train the recipes first) and "
                         f"rewrites {OUT}")
    settings = ["single_integrator", "point_mass", "obstacles"]
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    for j, setting in enumerate(settings):  # top row: the pure recipes, GPG vs VPG
        ax = axes[0, j]
        for alg, colour in (("gpg", "tab:blue"), ("vpg", "tab:orange")):
            for variant, style, what in (("", ":", "paper recipe"),
                                         ("free_", "-", "free goals + squash + hold")):
                run = RUNS / f"pure_{alg}_{variant}{setting}_5"
                if not (run / "log.csv").exists():
                    continue
                c = read(run)
                ax.plot(c["global_iter"], smooth(c["coverage_success"]), style, color=colour,
                        label=f"{alg.upper()}, {what}")
        ax.set(title=f"{setting}_5: GPG vs VPG from scratch", xlabel="iteration (64 episodes)",
               ylabel="training-batch coverage success (stochastic)", ylim=(-0.02, 1.02))
        ax.legend(fontsize=7)
    for j, setting in enumerate(settings):
        ax = axes[1, j]
        for n in (3, 5, 10):
            run = RUNS / f"{setting}_{n}"
            if not (run / "log.csv").exists():
                continue
            c = read(run)
            t = [w / 60 for w in c["wall_s"]]
            ax.plot(t, smooth(c["strict_success"], 5), label=f"N={n} strict")
            switch = [t[i] for i in range(1, len(t)) if c["phase"][i] != c["phase"][i - 1]]
            for s in switch:
                ax.axvline(s, color="grey", lw=0.5)
        ax.set(title=f"{setting}: DAgger -> GPG fine-tune (shipped)", xlabel="wall minutes",
               ylabel="training-batch strict success", ylim=(-0.02, 1.02))
        ax.legend(fontsize=8)
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
