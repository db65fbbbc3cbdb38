"""Side by side: two or more policies' transfer studies, as one table and one plot.

    python train/compare_transfer.py NAME=TRANSFER_MD[@METHOD] [NAME=...] --out DIR
        [--title TEXT] [--note LINE ...] [--md NAME]

Each TRANSFER_MD is a `transfer.md` written by `gpg-mujoco transfer` (the shipped tables are
kept as markdown, so that is what this reads). Writes DIR/NAME (default compare.md: coverage,
time to 95 %, onsets and colliding pairs per robot, the policies' values separated by " / ")
and
DIR/collisions_vs_n.png (onsets per robot against N, one panel per formation: whether
collisions grow with N is the question the plot answers). Each table gives its rows of one
method: `gpg` unless the path ends in @METHOD (e.g. `vo=results/t/transfer.md@gpg_vo`).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

COLUMNS = {"coverage": "coverage (mean / min)", "time_to_95": "time to 95% (s)",
           "onsets": "collisions / robot", "pairs": "colliding pairs / robot"}


def read_table(path: Path, method: str = "gpg") -> dict[tuple[str, int], dict[str, float]]:
    """(formation, N) -> the compared columns, from a `transfer.md` table's `method` rows."""
    lines = [ln for ln in path.read_text().splitlines() if ln.startswith("|")]
    if len(lines) < 2:
        raise ValueError(f"{path}: no markdown table found")
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    missing = [name for name in ("formation", "N", "method", *COLUMNS.values())
               if name not in header]
    if missing:
        raise ValueError(f"{path}: not a transfer table, missing columns {missing}")
    out: dict[tuple[str, int], dict[str, float]] = {}
    for ln in lines[2:]:
        cells = dict(zip(header, (c.strip() for c in ln.strip("|").split("|")), strict=True))
        if cells["method"] != method:
            continue
        out[(cells["formation"], int(cells["N"]))] = {
            key: _number(cells[col].split("/")[0]) for key, col in COLUMNS.items()}
    if not out:
        raise ValueError(f"{path}: no {method!r} rows")
    return out


def _number(text: str) -> float:
    text = text.strip()
    return math.nan if text in ("-", "nan") else float(text)


def _fmt(values: list[float], digits: int) -> str:
    return " / ".join("-" if math.isnan(v) else f"{v:.{digits}f}" for v in values)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tables", nargs="+", help="NAME=path/to/transfer.md[@METHOD]")
    ap.add_argument("--out", required=True)
    ap.add_argument("--title", default="Transfer studies side by side")
    ap.add_argument("--md", default="compare.md", help="name of the table file in --out")
    ap.add_argument("--note", nargs="*", default=[],
                    help="lines printed under the title, e.g. the commands that made the tables")
    args = ap.parse_args(argv)
    names, tables = [], []
    for spec in args.tables:
        name, sep, path = spec.partition("=")
        if not sep:
            raise SystemExit(f"expected NAME=TRANSFER_MD, got {spec!r}")
        path, at, method = path.partition("@")
        names.append(name)
        tables.append(read_table(Path(path), method if at else "gpg"))
    cells = [c for c in tables[0] if all(c in t for t in tables[1:])]
    if not cells:
        raise SystemExit("the tables share no (formation, N) cell")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    joined = " / ".join(names)
    lines = [f"# {args.title}", "", *[ln for note in args.note for ln in (note, "")],
             f"Each cell reads {joined}. Collisions are contact onsets per robot over the "
             "episode; colliding pairs count each pair that touched once.", "",
             "| formation | N | coverage | time to 95% (s) | onsets / robot | "
             "colliding pairs / robot |", "|---|---|---|---|---|---|"]
    for c in cells:
        row = [t[c] for t in tables]
        lines.append(f"| {c[0]} | {c[1]} | {_fmt([r['coverage'] for r in row], 3)} | "
                     f"{_fmt([r['time_to_95'] for r in row], 1)} | "
                     f"{_fmt([r['onsets'] for r in row], 3)} | "
                     f"{_fmt([r['pairs'] for r in row], 3)} |")
    (out / args.md).write_text("\n".join(lines) + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    formations = list(dict.fromkeys(f for f, _ in cells))
    fig, axes = plt.subplots(1, len(formations), figsize=(3.2 * len(formations), 3.6),
                             sharey=True, squeeze=False)
    floor = 1e-3  # zero onsets drawn on the log axis's floor
    for ax, formation in zip(axes[0], formations, strict=True):
        sizes = sorted(n for f, n in cells if f == formation)
        for name, table in zip(names, tables, strict=True):
            ax.plot(sizes, [max(table[(formation, n)]["onsets"], floor) for n in sizes],
                    "-o", ms=4, label=name)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("number of robots N")
        ax.set_title(formation)
    axes[0][0].set_ylabel(f"contact onsets per robot (floor {floor:g})")
    axes[0][-1].legend(fontsize=7, loc="upper left")
    fig.suptitle(args.title)
    fig.tight_layout()
    fig.savefig(out / "collisions_vs_n.png", dpi=120)
    plt.close(fig)
    print(f"wrote {out / args.md} and {out / 'collisions_vs_n.png'}")


if __name__ == "__main__":
    main()
