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

__all__ = ["TimeSeriesWriter", "TimeSeriesError", "read_timeseries"]


class TimeSeriesError(ValueError):
    """A time series that cannot be continued or read (one line: the file and what is wrong)."""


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
    complete : bool
        With ``restart_time``: the file must hold every row up to ``restart_time`` (the checkpoint's time):
        the rows must parse, start at t = 0, end at exactly ``restart_time``, and each row's ``t`` must follow
        the previous one by its ``dt`` (when there is a ``dt`` column); otherwise :class:`TimeSeriesError`
        and the file is left as it was — never a silent gap in the resumed series.  A missing file is
        refused the same way.
    """

    def __init__(self, path, columns: Sequence[str], restart_time: float | None = None,
                 fsync: bool = False, complete: bool = False):
        self.path = Path(path)
        self.columns = tuple(columns)
        if not self.columns or self.columns[0] != "t":
            raise ValueError("TimeSeriesWriter: the first column must be 't'")
        if len(set(self.columns)) != len(self.columns):
            raise ValueError("TimeSeriesWriter: duplicate column names")
        self.fsync = fsync
        header = ",".join(self.columns) + "\n"
        if restart_time is not None and complete and not self.path.is_file():
            raise TimeSeriesError(f"{self.path}: missing; the restart cannot continue the time series up to "
                                  f"the checkpoint at t = {restart_time:.6g} s (start a new run with --overwrite)")
        if restart_time is not None and self.path.is_file():
            kept = self._kept_lines(restart_time)
            if complete:
                self._check_complete(kept, restart_time)
            atomic_write_text(self.path, header + "".join(kept))
            log.info("time series %s: kept %d rows with t <= %g", self.path, len(kept), restart_time)
        else:
            if restart_time is not None:
                log.warning("time series %s missing at restart; starting a new file", self.path)
            atomic_write_text(self.path, header)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)

    def _kept_lines(self, restart_time: float) -> list[str]:
        try:
            lines = self.path.read_text().splitlines(keepends=True)
        except (OSError, UnicodeDecodeError) as exc:
            raise TimeSeriesError(f"{self.path}: cannot read it ({exc})") from None
        if not lines:
            return []
        found = tuple(lines[0].strip().split(","))
        if found != self.columns:
            extra = sorted(set(found) - set(self.columns))[:3]
            missing = sorted(set(self.columns) - set(found))[:3]
            raise TimeSeriesError(f"{self.path}: its header differs from this run's columns (unexpected: "
                                  f"{', '.join(extra) or 'none'}; missing: {', '.join(missing) or 'none'}"
                                  f"{'; same names, other order' if not extra and not missing else ''}); "
                                  "cannot resume it")
        kept = []
        for line in lines[1:]:
            if not line.endswith("\n"):
                break  # incomplete last row of a crash
            fields = line.rstrip("\n").split(",")
            if len(fields) != len(self.columns):
                break
            try:
                values = [float(x) for x in fields]
            except ValueError:
                break
            if values[0] > restart_time:
                break
            kept.append(line)
        return kept

    def _check_complete(self, kept: list[str], restart_time: float):
        where = f"{self.path}: cannot resume the time series"
        rows = [[float(x) for x in line.rstrip("\n").split(",")] for line in kept]
        if not rows or rows[0][0] != 0.0 or rows[-1][0] != restart_time:
            span = f"from t = {rows[0][0]:.6g} s to {rows[-1][0]:.6g} s" if rows else "none"
            raise TimeSeriesError(f"{where}: its readable rows run {span}, the checkpoint is at "
                                  f"t = {restart_time:.6g} s (a row is missing or does not parse); start a new "
                                  "run with --overwrite")
        if "dt" in self.columns:
            i_dt = self.columns.index("dt")
            for k in range(1, len(rows)):
                t0, t1, dt = rows[k - 1][0], rows[k][0], rows[k][i_dt]
                if not abs(t1 - (t0 + dt)) <= 1e-9 * max(1.0, abs(t1)):
                    raise TimeSeriesError(f"{where}: row {k + 1} (t = {t1:.6g} s) does not follow the row before "
                                          f"(t = {t0:.6g} s) by its dt = {dt:.6g} s; start a new run with --overwrite")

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
    """Columns of a time-series CSV as float arrays (an incomplete last line is dropped).

    Raises
    ------
    TimeSeriesError
        Not a readable time series (missing, not text, no ``t`` column first, a row that does not parse).
    """
    try:
        lines = Path(path).read_text().splitlines(keepends=True)
    except (OSError, UnicodeDecodeError) as exc:
        raise TimeSeriesError(f"{path}: cannot read it as a time series ({exc})") from None
    if not lines:
        raise TimeSeriesError(f"{path}: empty time series")
    columns = lines[0].strip().split(",")
    if columns[0] != "t":
        raise TimeSeriesError(f"{path}: not a time series (its first column is {columns[0][:40]!r}, not 't')")
    rows = []
    for i, line in enumerate(lines[1:], 2):
        fields = line.rstrip("\n").split(",")
        if not line.endswith("\n") or len(fields) != len(columns):
            break
        try:
            rows.append([float(x) for x in fields])
        except ValueError:
            raise TimeSeriesError(f"{path}: line {i} does not parse as numbers") from None
    data = np.array(rows, dtype=float).reshape(-1, len(columns))
    return {c: data[:, i].copy() for i, c in enumerate(columns)}
