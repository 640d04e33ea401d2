"""Trajectory and waypoint files in CSV: read strictly, every problem named by line and column.

A trajectory file has the header `t,x,y,theta,v,omega` (any order; SI units, t relative from 0),
a waypoint file the header `x,y`; one sample per line, blank lines and lines starting with '#' skipped.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from harness.errors import EXIT_ERROR, CliError

WAYPOINT_FIELDS = ("x", "y")


def read_text(path: str | Path) -> str:
    """The file's text, or a CliError naming the file and the problem."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CliError(f"{path}: no such file", EXIT_ERROR) from None
    except IsADirectoryError:
        raise CliError(f"{path}: is a directory, not a file", EXIT_ERROR) from None
    except UnicodeDecodeError as exc:
        raise CliError(f"{path}: not UTF-8 text (byte {exc.start})", EXIT_ERROR) from None
    except OSError as exc:
        raise CliError(f"{path}: cannot read: {exc.strerror}", EXIT_ERROR) from None


def read_columns(path: str | Path, fields: tuple[str, ...]) -> dict[str, list[float]]:
    """The named numeric columns of a CSV file with a header; no other column is allowed."""
    rows = [(n, row) for n, row in enumerate(csv.reader(read_text(path).splitlines()), start=1)
            if row and any(cell.strip() for cell in row) and not row[0].lstrip().startswith("#")]
    if not rows:
        raise CliError(f"{path}: empty, expected a header {','.join(fields)}", EXIT_ERROR)
    header_line, header = rows[0]
    names = [cell.strip() for cell in header]
    missing = [f for f in fields if f not in names]
    if missing:
        raise CliError(f"{path}: line {header_line}: header lacks column(s) {', '.join(missing)} "
                       f"(expected {','.join(fields)}, got {','.join(names)})", EXIT_ERROR)
    unknown = [name for name in names if name not in fields]
    if unknown:
        raise CliError(f"{path}: line {header_line}: unknown column(s) {', '.join(map(repr, unknown))} "
                       f"(expected {','.join(fields)})", EXIT_ERROR)
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise CliError(f"{path}: line {header_line}: column(s) {', '.join(repeated)} appear twice",
                       EXIT_ERROR)
    columns: dict[str, list[float]] = {f: [] for f in fields}
    for line, row in rows[1:]:
        if len(row) != len(names):
            raise CliError(f"{path}: line {line}: {len(row)} cells, the header has {len(names)}", EXIT_ERROR)
        for name, cell in zip(names, row, strict=True):
            columns[name].append(_number(cell, path, line, name))
    if not rows[1:]:
        raise CliError(f"{path}: no data rows after the header", EXIT_ERROR)
    return columns


def _number(cell: str, path: str | Path, line: int, column: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise CliError(f"{path}: line {line}, column {column}: not a number: {cell.strip()!r}",
                       EXIT_ERROR) from None
    if not math.isfinite(value):
        raise CliError(f"{path}: line {line}, column {column}: not finite: {cell.strip()!r}", EXIT_ERROR)
    return value


def read_trajectory_csv(path: str | Path) -> dict[str, list[float]]:
    """Columns t, x, y, theta, v, omega of a trajectory file (the payload's "samples")."""
    from vtrack.trajectory import FIELDS  # numpy comes with it: not at `vtrack --help`

    return read_columns(path, FIELDS)


def read_waypoints_csv(path: str | Path) -> list[list[float]]:
    """[[x, y], ...] of a waypoint file (the payload's "waypoints")."""
    columns = read_columns(path, WAYPOINT_FIELDS)
    return [[x, y] for x, y in zip(columns["x"], columns["y"], strict=True)]
