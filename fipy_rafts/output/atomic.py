"""Crash-safe whole-file writes: a temporary file in the same folder, fsync, :func:`os.replace`.

Every whole file of a run (snapshot, checkpoint, figure, provenance) is
written to a temporary file in the same folder (mode 0666 minus the umask,
like any new file), flushed and fsync'ed, then renamed over the target with
:func:`os.replace` (atomic on POSIX and Windows within one file system).  A
crash or Ctrl-C leaves either the old file or the new one, never a
half-written file; the temporary file is removed when the writer raises.
"""
from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import secrets
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "atomic_write_json", "TEMPORARY_NAME"]


def _fsync_dir(folder: Path):
    """Make a rename durable (best effort: not every platform can open a folder)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


#: names of the atomic writer's temporary files: ``.<name>.<12 hex digits><suffix>``
TEMPORARY_NAME = re.compile(r"\..+\.[0-9a-f]{12}(\.[A-Za-z0-9]+)?")


def _new_temporary(path: Path, suffix: str) -> Path:
    """Create an empty ``.<name>.<random><suffix>`` next to ``path`` with mode 0666 minus the
    umask (the mode of any other new file; :func:`tempfile.mkstemp` would make it 0600)."""
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}{suffix}"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"{path.parent}: no free temporary name for {path.name}")


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None):
    """Yield a temporary path next to ``path``; rename it over ``path`` on success.

    The temporary file lives in the same folder (so :func:`os.replace` is a
    rename, atomic), is named ``.<name>.<random><suffix>`` (``suffix`` defaults
    to the target's own, for writers that choose the format by extension), and
    is fsync'ed before the rename.  If the body raises, the temporary file is
    deleted and ``path`` is untouched.

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     target = Path(folder) / "table.csv"
    ...     with atomic_path(target) as tmp:
    ...         _ = tmp.write_text("t,xi")
    ...     print(target.read_text(), [p.name for p in Path(folder).iterdir()])
    t,xi ['table.csv']
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _new_temporary(path, path.suffix if suffix is None else suffix)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    _fsync_dir(path.parent)


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, :func:`os.replace`)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
    return path


def atomic_write_text(path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode(encoding))


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def strict_json(obj):
    """``obj`` with NaN and infinities as None (JSON has no NaN: ``null``), numpy values as Python's."""
    if isinstance(obj, np.ndarray):
        obj = obj.tolist()
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    return obj


def atomic_write_json(path, obj) -> Path:
    """Write ``obj`` as indented, strict JSON atomically (numpy scalars/arrays converted; NaN and
    infinities as ``null``)."""
    return atomic_write_text(path, json.dumps(strict_json(obj), indent=2, default=_json_default,
                                              allow_nan=False) + "\n")
