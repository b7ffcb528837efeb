"""The diagnostics table, ``diagnostics.csv``: one row of CSV_COLUMNS per saved frame.

The only append of a run folder is a row, one ``write`` of a whole line
(:func:`~fem_granular.runfolder.safe.append_line`); a partial last line (a full disk) is
dropped when the run is resumed.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from ..diagnostics import COLUMNS
from .names import CSV, RunFolderError
from .safe import append_line, read_run_file, write_file

#: The columns of diagnostics.csv: the diagnostics of a state, then the step that led to
#: it, the steps rejected so far by the adaptive controller, and the wall time since the
#: start of the run.
CSV_COLUMNS = (*COLUMNS, "dt", "rejected", "wall_time")

_INT_COLUMNS = ("step", "rejected")


def _row_line(row: dict) -> str:
    return ",".join(str(int(row[k])) if k in _INT_COLUMNS else repr(float(row[k]))
                    for k in CSV_COLUMNS) + "\n"


def _header() -> str:
    return ",".join(CSV_COLUMNS) + "\n"


def append_row(folder: Path, row: dict) -> None:
    """Append ``row`` to the table of ``folder`` (made, with its header, if missing)."""
    if not (Path(folder) / CSV).exists():
        write_file(folder, CSV, _header())
    append_line(folder, CSV, _row_line(row))


def write_rows(folder: Path, rows: list[dict]) -> None:
    """Write the table to hold exactly ``rows`` (atomically)."""
    write_file(folder, CSV, _header() + "".join(_row_line(r) for r in rows))


def read_rows(folder: Path, strict: bool = True) -> list[dict]:
    """The rows of ``diagnostics.csv``; a cut last line is dropped unless ``strict``.

    Raises
    ------
    RunFolderError
        The header is not CSV_COLUMNS, or a row other than a cut last one is malformed.
    """
    path = Path(folder) / CSV
    if not os.path.lexists(path):
        return []
    text = read_run_file(folder, CSV, "diagnostics table")
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    elif lines and not strict:
        lines.pop()                          # no newline at the end: a row cut mid-write
    if not lines:
        return []
    if tuple(lines[0].split(",")) != CSV_COLUMNS:
        raise RunFolderError(f"{path}: its header is not the diagnostics columns "
                             f"({', '.join(CSV_COLUMNS)}).")
    rows = []
    for n, line in enumerate(csv.reader(lines[1:]), start=2):
        try:
            if len(line) != len(CSV_COLUMNS):
                raise ValueError(f"{len(line)} values for {len(CSV_COLUMNS)} columns")
            rows.append({k: (int(v) if k in _INT_COLUMNS else float(v))
                         for k, v in zip(CSV_COLUMNS, line, strict=True)})
        except ValueError as err:
            raise RunFolderError(f"{path}, line {n}: not a diagnostics row ({err}).") from err
    return rows


def read_diagnostics(folder: str | Path) -> dict[str, np.ndarray]:
    """The diagnostics table of a run folder as a dict of column arrays."""
    rows = read_rows(Path(folder), strict=False)
    return {k: np.array([r[k] for r in rows], dtype=float) for k in (CSV_COLUMNS if rows else ())}

