"""Writing the studies' tables: CSV files for the raw numbers, Markdown for the reports."""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any


def write_csv(path: Path, columns: Sequence[str], rows: Iterable[Sequence[Any]]) -> int:
    """Write a CSV with a header line; floats keep full precision (repr). Returns row count."""
    n = 0
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow([_cell(v) for v in r])
            n += 1
    return n


def write_csv_blocks(path: Path, columns: Sequence[str], blocks: Iterable[dict[str, Any]]) -> int:
    """Like :func:`write_csv` for large numeric tables: each block maps every column to a
    1-D array or a scalar (repeated). Converted by numpy (shortest round-trip repr for floats,
    as Python's); about 6x faster than the row-by-row writer. Returns row count."""
    import numpy as np

    n_rows = 0
    with open(path, "w", newline="") as fh:
        fh.write(",".join(columns) + "\n")
        for block in blocks:
            n = max(int(np.size(v)) for v in block.values() if np.ndim(v) > 0)
            cols = []
            for c in columns:
                v = block[c]
                if np.ndim(v) == 0:
                    cols.append([str(_cell(v))] * n)
                else:
                    cols.append(np.asarray(v).reshape(-1).astype(str).tolist())
            fh.write("\n".join(map(",".join, zip(*cols, strict=True))))
            fh.write("\n")
            n_rows += n
    return n_rows


def _cell(v: Any) -> Any:
    if hasattr(v, "item"):  # numpy scalar
        v = v.item()
    if isinstance(v, float):
        return repr(v)
    return v


def md_table(headers: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A GitHub-flavoured Markdown table (first column left-aligned, the rest right-aligned)."""
    lines = [
        "| " + " | ".join(headers) + " |",
        "| " + " | ".join([":---"] + ["---:"] * (len(headers) - 1)) + " |",
    ]
    for r in rows:
        lines.append("| " + " | ".join(str(c) for c in r) + " |")
    return "\n".join(lines) + "\n"


def fmt_num(x: float | None, digits: int = 2) -> str:
    """A published or computed value for a table cell ("—" when there is none)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:,.{digits}f}"
