"""Evaluation sweeps: a grid of independent cells, run in-process or as Ray tasks, resumable.

A *cell* is a small dict of plain, JSON-able parameters (study, method, formation, N, seed,
policy path, ...) that names one unit of work: one or more whole episodes. Its *key* is the
cell itself as canonical JSON, so a cell whose parameters change is a new cell, never a stale
hit. A cell function is a top-level (importable) function ``fn(cell) -> record`` whose record
is JSON-able and depends only on the cell (every evaluation is seeded), so it can run in any
process, in any order, and give the same record.

`run_sweep` appends one JSON line ``{"key", "cell", "record"}`` per finished cell to the
results file and fsyncs it at once: a killed sweep loses only the cells in flight, and a
re-run with the same file evaluates only the cells not in it (a line torn by the kill is
dropped). The Ray backend runs each cell as a remote task with ``max_retries`` so a task
whose worker dies is rerun elsewhere; Ray is an optional extra and is imported only there.

Wall-clock measurements inside a record (e.g. a rollout's ``decision_time``) are the one
thing that is not reproducible across processes; everything else is bit-identical between
backends. Sweeps whose *purpose* is timing (the planning-time study) are not run here.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

__all__ = ["BACKENDS", "WALL_TIME_FIELDS", "cell_key", "load_results", "run_sweep"]

Cell = Mapping[str, Any]
Record = dict[str, Any]
CellFn = Callable[[Cell], Record]

BACKENDS = ("inprocess", "ray")
#: Record fields that are wall-clock measurements (they differ between runs of a cell).
WALL_TIME_FIELDS = ("decision_time", "decision_time_per_episode", "decision_ms")


def cell_key(cell: Cell) -> str:
    """The cell as canonical JSON (sorted keys, no spaces): stable across processes/runs."""
    if not isinstance(cell, Mapping):
        raise TypeError(f"a sweep cell must be a dict of plain parameters, got "
                        f"{type(cell).__name__}")
    try:
        return json.dumps(cell, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"sweep cell {dict(cell)!r} is not plain JSON (str/int/float/bool/"
                        f"list/dict): {exc}") from exc


def _json_default(o: Any) -> Any:
    # numpy scalars/arrays without importing numpy here
    if hasattr(o, "tolist"):
        return o.tolist()
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _normalise(record: Record) -> Record:
    """The record as it reads back from the file, so fresh and resumed records are equal."""
    return json.loads(json.dumps(record, default=_json_default))


def load_results(path: str | os.PathLike[str]) -> dict[str, Record]:
    """key -> record of the finished cells in a results file (missing file: none).

    A torn last line (a kill mid-write) is ignored and cut off, so the next append starts on a
    clean line; a bad line anywhere else is corruption and raises ValueError.
    """
    path = Path(path)
    if not path.exists():
        return {}
    raw = path.read_bytes()
    lines = raw.split(b"\n")
    done: dict[str, Record] = {}
    good_len = 0
    for i, line in enumerate(lines):
        last = i == len(lines) - 1
        if not line.strip():
            good_len += len(line) + (0 if last else 1)
            continue
        try:
            entry = json.loads(line)
            key, record = entry["key"], entry["record"]
        except (ValueError, KeyError, TypeError) as exc:
            if last:  # torn by a kill: that cell simply is not finished
                break
            raise ValueError(f"{path}:{i + 1}: corrupt sweep results line ({exc}); delete "
                             f"the line or the file to re-run those cells") from exc
        if last:  # complete JSON but the newline was not written: keep it, add the newline
            good_len = len(raw)
            with path.open("ab") as f:
                f.write(b"\n")
            done[key] = record
            return done
        done[key] = record
        good_len += len(line) + 1
    if good_len < len(raw):
        with path.open("r+b") as f:
            f.truncate(good_len)
    return done


class _Writer:
    """Appends one line per finished cell; flush + fsync so a kill keeps every line written."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.f = path.open("a", encoding="utf-8")

    def write(self, key: str, cell: Cell, record: Record) -> None:
        self.f.write(json.dumps({"key": key, "cell": cell, "record": record},
                                default=_json_default) + "\n")
        self.f.flush()
        os.fsync(self.f.fileno())

    def close(self) -> None:
        self.f.close()


def _single_thread(fn: CellFn, cell: Cell) -> Record:
    """Run one cell with torch on one thread (one task = one core; reductions reproducible)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return fn(cell)
    finally:
        torch.set_num_threads(threads)


def _ray_module() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise ImportError("the Ray sweep backend (--ray) needs Ray, an optional extra: "
                          "pip install .[ray]") from exc
    return ray


def run_sweep(cells: Iterable[Cell], fn: CellFn, results_path: str | os.PathLike[str], *,
              backend: str = "inprocess", progress: bool = True, desc: str = "sweep",
              max_retries: int = 3, ray_init: Mapping[str, Any] | None = None
              ) -> list[Record]:
    """Evaluate `fn` on every cell not already in `results_path`; records ordered like `cells`.

    backend "inprocess" runs the cells one after another here; "ray" submits each as a Ray
    task (1 CPU, `max_retries` reruns when its worker dies; an exception raised by `fn` is a
    bug, not retried, and stops the sweep), connecting to ``RAY_ADDRESS`` or starting a local
    Ray (with `ray_init` keyword arguments, e.g. ``{"num_cpus": 2}``) unless one is already
    initialised; a Ray started here stays up for later sweeps. Each record is written as its
    task finishes.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown sweep backend {backend!r}; choose from {BACKENDS}")
    if not callable(fn):
        raise TypeError(f"the cell function must be callable, got {type(fn).__name__}")
    if max_retries < 0:
        raise ValueError(f"max_retries must be >= 0, got {max_retries}")
    cells = [dict(c) if isinstance(c, Mapping) else c for c in cells]
    keys = [cell_key(c) for c in cells]
    dups = sorted(k for k, n in Counter(keys).items() if n > 1)
    if dups:
        raise ValueError(f"duplicate sweep cells (each must be unique): {dups[:3]}")
    path = Path(results_path)
    done = load_results(path)
    todo = [(k, c) for k, c in zip(keys, cells, strict=True) if k not in done]
    if todo:
        writer = _Writer(path)
        bar = tqdm(total=len(cells), initial=len(cells) - len(todo), desc=desc,
                   disable=not progress)
        try:
            if backend == "inprocess":
                for key, cell in todo:
                    record = _normalise(_single_thread(fn, cell))
                    writer.write(key, cell, record)
                    done[key] = record
                    bar.update(1)
            else:
                _run_ray(todo, fn, writer, done, bar, max_retries, ray_init)
        finally:
            bar.close()
            writer.close()
    return [done[k] for k in keys]


def _run_ray(todo: Sequence[tuple[str, Cell]], fn: CellFn, writer: _Writer,
             done: dict[str, Record], bar: tqdm, max_retries: int,
             ray_init: Mapping[str, Any] | None) -> None:
    ray = _ray_module()
    if not ray.is_initialized():
        # Left running for the process's next sweep (its workers stay warm); Ray shuts it
        # down at exit.
        ray.init(address=os.environ.get("RAY_ADDRESS"), ignore_reinit_error=True,
                 log_to_driver=False, **dict(ray_init or {}))
    task = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(
        _single_thread)
    fn_ref = ray.put(fn)
    pending = {task.remote(fn_ref, cell): (key, cell) for key, cell in todo}
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                key, cell = pending.pop(ref)
                record = _normalise(ray.get(ref))
                writer.write(key, cell, record)
                done[key] = record
                bar.update(1)
    except BaseException:
        for ref in pending:  # finished cells are saved; do not leave work running
            ray.cancel(ref, force=True)
        raise
