"""The time series CSV: one row per accepted step, appended one whole line at a time.

Each row is a single ``write`` of one complete line to a file opened for
appending, so after a crash at most the last line can be incomplete, and
:func:`read_timeseries` drops such a line.  :class:`TimeSeriesWriter` with
``restart_time`` drops the rows written after the checkpoint, so a resumed
run's CSV equals the uninterrupted run's.
"""
from __future__ import annotations

import contextlib
import logging
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .atomic import atomic_write_text

log = logging.getLogger(__name__)

__all__ = ["TimeSeriesWriter", "read_timeseries"]


def _format(value) -> str:
    if value is None:
        return "nan"
    if isinstance(value, (bool, np.bool_)):
        return str(int(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return repr(float(value))  # shortest string that round-trips exactly


class TimeSeriesWriter:
    """Append one CSV row per step; every row is one complete line.

    The first column must be ``t``.  Values are written with :func:`repr` of
    the float (exact round trip); missing values as ``nan``.  Each row is one
    :func:`os.write` of a whole line on a descriptor opened with ``O_APPEND``,
    so the file is readable at any moment and after a crash.

    Parameters
    ----------
    path : path-like
    columns : sequence of str
        Column names, ``columns[0] == "t"``.
    restart_time : float, optional
        Resume an existing file: keep the header (it must match ``columns``)
        and the rows with ``t <= restart_time``, drop the rest (and any
        incomplete last line); the kept rows are rewritten atomically.
        Without it an existing file is replaced by a new one.
    fsync : bool
        Also fsync after every row (survives power loss; slower).
    """

    def __init__(self, path, columns: Sequence[str], restart_time: float | None = None,
                 fsync: bool = False):
        self.path = Path(path)
        self.columns = tuple(columns)
        if not self.columns or self.columns[0] != "t":
            raise ValueError("TimeSeriesWriter: the first column must be 't'")
        if len(set(self.columns)) != len(self.columns):
            raise ValueError("TimeSeriesWriter: duplicate column names")
        self.fsync = fsync
        header = ",".join(self.columns) + "\n"
        if restart_time is not None and self.path.is_file():
            kept = self._kept_lines(restart_time)
            atomic_write_text(self.path, header + "".join(kept))
            log.info("time series %s: kept %d rows with t <= %g", self.path, len(kept), restart_time)
        else:
            if restart_time is not None:
                log.warning("time series %s missing at restart; starting a new file", self.path)
            atomic_write_text(self.path, header)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)

    def _kept_lines(self, restart_time: float) -> list[str]:
        lines = self.path.read_text().splitlines(keepends=True)
        if not lines:
            return []
        found = tuple(lines[0].strip().split(","))
        if found != self.columns:
            raise ValueError(f"TimeSeriesWriter: {self.path} has columns {found}, expected {self.columns}; "
                             "cannot resume it")
        kept = []
        for line in lines[1:]:
            if not line.endswith("\n"):
                break  # incomplete last row of a crash
            fields = line.rstrip("\n").split(",")
            if len(fields) != len(self.columns):
                break
            try:
                t = float(fields[0])
            except ValueError:
                break
            if t > restart_time:
                break
            kept.append(line)
        return kept

    def write(self, row: Mapping[str, float]):
        """Append one row; keys must be column names, missing columns are NaN."""
        unknown = set(row) - set(self.columns)
        if unknown:
            raise KeyError(f"TimeSeriesWriter: unknown columns {sorted(unknown)}")
        if "t" not in row:
            raise KeyError("TimeSeriesWriter: every row needs 't'")
        line = ",".join(_format(row.get(c)) for c in self.columns) + "\n"
        os.write(self._fd, line.encode())
        if self.fsync:
            os.fsync(self._fd)

    def close(self):
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        with contextlib.suppress(Exception):
            self.close()


def read_timeseries(path) -> dict[str, np.ndarray]:
    """Columns of a time-series CSV as float arrays (an incomplete last line is dropped)."""
    lines = Path(path).read_text().splitlines(keepends=True)
    if not lines:
        raise ValueError(f"{path}: empty time series")
    columns = lines[0].strip().split(",")
    rows = []
    for line in lines[1:]:
        fields = line.rstrip("\n").split(",")
        if not line.endswith("\n") or len(fields) != len(columns):
            break
        rows.append([float(x) for x in fields])
    data = np.array(rows, dtype=float).reshape(-1, len(columns))
    return {c: data[:, i].copy() for i, c in enumerate(columns)}
