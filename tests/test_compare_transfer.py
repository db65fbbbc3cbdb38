"""train/compare_transfer.py puts two transfer tables' cells side by side, each table read
for the method it names (`@gpg_vo`), and refuses a table without that method's rows."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("compare_transfer",
                                               ROOT / "train" / "compare_transfer.py")
compare_transfer = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(compare_transfer)

HEADER = ("| formation | N | method | coverage (mean / min) | time to 95% (s) | "
          "collisions / robot | colliding pairs / robot |\n|---|---|---|---|---|---|---|\n")


def table(path: Path, rows: list[str]) -> Path:
    path.write_text(HEADER + "\n".join(rows) + "\n")
    return path


def test_cells_side_by_side_for_each_tables_method(tmp_path):
    a = table(tmp_path / "a.md", ["| word | 100 | gpg | 1.000 / 1.000 | 47.6 | 0.135 | 0.090 |",
                                  "| word | 1000 | gpg | 0.988 / 0.977 | 522.7 | 53.513 | 3.667 |"])
    b = table(tmp_path / "b.md", ["| word | 100 | gpg | 0.5 / 0.5 | 9.0 | 9.0 | 9.0 |",
                                  "| word | 100 | gpg_vo | 1.000 / 1.000 | 32.1 | 0.000 | 0.000 |",
                                  "| word | 1000 | gpg_vo | 0.998 / 0.996 | - | 0.000 | 0.000 |"])
    compare_transfer.main([f"raw={a}", f"vo={b}@gpg_vo", "--out", str(tmp_path / "out")])
    md = (tmp_path / "out" / "compare.md").read_text()
    assert "| word | 100 | 1.000 / 1.000 | 47.6 / 32.1 | 0.135 / 0.000 | 0.090 / 0.000 |" in md
    assert "| word | 1000 | 0.988 / 0.998 | 522.7 / - | 53.513 / 0.000 | 3.667 / 0.000 |" in md
    assert (tmp_path / "out" / "collisions_vs_n.png").stat().st_size > 0


def test_a_table_without_the_methods_rows_is_refused(tmp_path):
    a = table(tmp_path / "a.md", ["| word | 100 | gpg | 1.000 / 1.000 | 47.6 | 0.135 | 0.090 |"])
    with pytest.raises(ValueError, match="no 'gpg_vo' rows"):
        compare_transfer.read_table(a, "gpg_vo")
