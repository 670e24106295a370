"""Run folders: time series (CSV), field snapshots (npz, VTU), checkpoints, provenance.

Crash safety
    Every whole file (snapshot, checkpoint, figure, provenance) is written to a
    temporary file in the same folder (mode 0666 minus the umask, like any new
    file), flushed and fsync'ed, then renamed over the target with
    :func:`os.replace` (atomic on POSIX and Windows within one file system).  A
    crash or Ctrl-C leaves either the old file or the new one, never a
    half-written file; the temporary file is removed when the writer raises.
    The time series is the one file that grows: each row is a single ``write``
    of one complete line to a file opened for appending, so after a crash at
    most the last line can be incomplete, and :func:`read_timeseries` drops
    such a line.

One run per folder
    :meth:`RunDirectory.session` holds a folder for one run: a :class:`RunLock`
    refuses a second process, a folder with an earlier run's results is refused
    unless that run is resumed or ``overwrite`` clears it, and every refusal
    (:class:`RunFolderError`) leaves the folder as it was.  Each session's end
    is recorded in ``provenance.json`` (:data:`SESSION_STATES`); a session
    still marked "running" when the next one starts was killed, and is
    recorded as "interrupted".

Restart
    :func:`write_checkpoint` stores the state arrays, JSON metadata, a format
    version and :func:`scene_hash` of the resolved scene.  :func:`read_checkpoint`
    refuses (:class:`CheckpointError`) a checkpoint written for another scene
    and names the keys that differ.  :class:`TimeSeriesWriter` with
    ``restart_time`` drops the rows written after the checkpoint, so a resumed
    run's CSV equals the uninterrupted run's.  :class:`CheckpointSchedule`
    says when to write one: by simulated time and by wall time.

No pickle anywhere: npz files are read with ``allow_pickle=False``.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import logging
import os
import platform
import re
import secrets
import socket
import subprocess
import sys
import time
import tomllib
import zipfile
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

try:
    import fcntl
except ImportError:  # Windows: RunLock falls back to exclusive creation
    fcntl = None

log = logging.getLogger(__name__)

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "atomic_write_json", "RunDirectory",
           "RunLock", "RunFolderError", "SESSION_STATES", "CheckpointSchedule", "package_versions",
           "git_commit", "TimeSeriesWriter", "read_timeseries", "write_snapshot", "read_snapshot",
           "scene_hash", "CheckpointError", "Checkpoint", "write_checkpoint", "read_checkpoint",
           "CHECKPOINT_FORMAT_VERSION", "DEPENDENCIES"]

#: distributions whose versions go into provenance.json
DEPENDENCIES = ("fipy_rafts", "fipy", "gmsh", "numpy", "scipy", "matplotlib", "pint", "meshio",
                "scikit-fem")

#: bump when the checkpoint layout changes; older files are refused
CHECKPOINT_FORMAT_VERSION = 2


# ----------------------------------------------------------------- atomic files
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


def atomic_write_json(path, obj) -> Path:
    """Write ``obj`` as indented JSON atomically (numpy scalars/arrays converted)."""
    return atomic_write_text(path, json.dumps(obj, indent=2, default=_json_default, allow_nan=True) + "\n")


# ----------------------------------------------------------------- provenance
def package_versions(names: Iterable[str] = DEPENDENCIES) -> dict:
    """Installed versions of distributions (``None`` when not installed)."""
    from importlib import metadata

    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_commit(folder=None) -> dict:
    """Commit of the git checkout holding ``folder`` (default: this package).

    Returns ``{"commit": sha or None, "dirty": bool or None}``; any failure
    (no git, not a repository, time-out) gives ``None`` values.
    """
    folder = Path(folder) if folder is not None else Path(__file__).resolve().parent

    def run(*args):
        return subprocess.run(["git", *args], cwd=folder, capture_output=True, text=True, timeout=10,
                              check=True).stdout.strip()

    try:
        commit = run("rev-parse", "HEAD")
        dirty = bool(run("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": dirty}


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


class RunFolderError(RuntimeError):
    """A run folder that cannot be used as asked (in use, holds another run's results, not a
    writable folder, no usable checkpoint); the folder was left as it was."""


#: session states recorded in provenance.json
SESSION_STATES = ("running", "completed", "stopped", "failed", "interrupted")


class RunLock:
    """Exclusive use of a run folder by one process.

    ``<folder>/.lock`` carries an advisory :func:`fcntl.flock` lock and the
    owner's pid, host and start time (JSON).  The operating system drops the
    lock when its owner ends in any way, SIGKILL included, so a file left by
    a killed run never blocks the next one; a second process is refused with
    :class:`RunFolderError` naming the owner.  The owner removes the file when
    it releases the lock.  Without :mod:`fcntl` (Windows) the file is created
    exclusively instead, and a killed run's file must be removed by hand.
    """

    NAME = ".lock"

    def __init__(self, folder):
        self.folder = Path(folder)
        self.path = self.folder / self.NAME
        self._fd = None

    def _owner(self) -> str:
        try:
            info = json.loads(self.path.read_text())
            return f"pid {info['pid']} on {info['host']} since {info['since']}"
        except (OSError, ValueError, KeyError, TypeError):
            return "owner unknown"

    def _refuse(self):
        raise RunFolderError(f"{self.folder}: in use by another run ({self._owner()}); wait for it to "
                             "end or choose another --output")

    def _open(self) -> int:
        flags = os.O_RDWR | os.O_CREAT | (0 if fcntl is not None else os.O_EXCL)
        while True:
            try:
                fd = os.open(self.path, flags, 0o666)
            except FileExistsError:
                self._refuse()
            except OSError as exc:
                raise RunFolderError(f"{self.folder}: cannot write there ({exc.strerror})") from None
            if fcntl is None:
                return fd
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                self._refuse()
            try:   # the previous owner may have removed the file between our open and flock
                if os.stat(self.path).st_ino == os.fstat(fd).st_ino:
                    return fd
            except FileNotFoundError:
                pass
            os.close(fd)

    def acquire(self) -> "RunLock":
        fd = self._open()
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": _now()}).encode())
        self._fd = fd
        return self

    def release(self):
        if self._fd is None:
            return
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        os.close(self._fd)
        self._fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


class RunDirectory:
    """One run's results folder and the names of what goes in it.

    Layout::

        <path>/provenance.json     scene, versions, git, mesh figures, sessions, wall time
        <path>/scene.toml          the resolved scene (every value, with units)
        <path>/timeseries.csv      observables per step (TimeSeriesWriter)
        <path>/checkpoint.npz      latest restart state (write_checkpoint)
        <path>/snapshots/          fields at the scene's snapshot times (npz, vtu)
        <path>/figures/            PNG maps and time-series plots
        <path>/.lock               while a run uses the folder (RunLock)

    Nothing is created until something is written.  :meth:`session` holds the
    folder for one run (lock, refusal or clearing of earlier results).  On a
    restart, :meth:`write_provenance` keeps the earlier sessions in
    ``previous_sessions``.
    """

    PROVENANCE = "provenance.json"
    #: files a run writes at the top of its folder
    RUN_FILES = ("provenance.json", "scene.toml", "timeseries.csv", "checkpoint.npz")
    #: sub-folders a run writes, with the patterns of the files it puts there
    RUN_FOLDERS = {"snapshots": ("t*.npz", "t*.vtu"), "figures": ("*.png",)}

    def __init__(self, path):
        self.path = Path(path)
        self._provenance: dict | None = None

    # folder use
    def results(self) -> list[Path]:
        """The files of a run present in the folder (empty for a new or foreign folder)."""
        if not self.path.is_dir():
            return []
        found = [self.path / n for n in self.RUN_FILES if (self.path / n).is_file()]
        for sub, patterns in self.RUN_FOLDERS.items():
            if (self.path / sub).is_dir():
                found += sorted(p for pat in patterns for p in (self.path / sub).glob(pat) if p.is_file())
        return found

    def clear(self):
        """Delete the run's files (:meth:`results`) and its empty sub-folders; other files stay."""
        for p in self.results():
            p.unlink()
        for sub in self.RUN_FOLDERS:
            with contextlib.suppress(OSError):
                (self.path / sub).rmdir()

    def _status(self) -> str:
        """The last session's status, read while holding the lock (so "running" means it was killed)."""
        try:
            status = str(self.read_provenance()["session"]["status"])
        except (OSError, ValueError, KeyError, TypeError):
            return "unknown"
        return "killed while running" if status == "running" else status

    @contextlib.contextmanager
    def _sweeping_temporaries(self):
        """Remove the atomic writer's temporary files left in the folder when the block ends (the
        lock is held: any such file is a leftover of a killed process or of a signal that arrived
        between creating a temporary file and guarding it)."""
        try:
            yield
        finally:
            for folder in [self.path] + [self.path / sub for sub in self.RUN_FOLDERS]:
                if folder.is_dir():
                    for p in folder.iterdir():
                        if TEMPORARY_NAME.fullmatch(p.name) and p.is_file():
                            with contextlib.suppress(OSError):
                                p.unlink()

    @contextlib.contextmanager
    def session(self, *, restart: bool = False, overwrite: bool = False):
        """Hold the folder for one run: create it if needed, take the :class:`RunLock`, then

        - ``restart``: require ``checkpoint.npz``;
        - otherwise refuse a folder that holds a run's results (:meth:`results`) unless
          ``overwrite``, which clears them first.

        A folder this session created is removed again when the session ends with it empty
        (a run that failed before writing anything).  Raises :class:`RunFolderError`.
        """
        if restart and overwrite:
            raise RunFolderError("--restart resumes the run in the folder and --overwrite replaces it: "
                                 "choose one")
        if self.path.exists() and not self.path.is_dir():
            raise RunFolderError(f"{self.path}: exists and is not a folder")
        created = not self.path.exists()
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunFolderError(f"{self.path}: cannot create the folder ({exc.strerror})") from None
        try:
            with RunLock(self.path), self._sweeping_temporaries():
                if restart and not self.checkpoint_path.is_file():
                    raise RunFolderError(f"{self.path}: no checkpoint to restart from")
                found = self.results()
                if found and not restart:
                    if not overwrite:
                        raise RunFolderError(
                            f"{self.path}: holds the results of an earlier run (status {self._status()}, "
                            f"{len(found)} files); --restart resumes it, --overwrite replaces it")
                    log.info("--overwrite: removing %d files of the earlier run in %s", len(found), self.path)
                    self.clear()
                yield self
        finally:
            if created:
                with contextlib.suppress(OSError):
                    self.path.rmdir()

    # file names
    @property
    def provenance_path(self) -> Path:
        return self.path / self.PROVENANCE

    @property
    def scene_path(self) -> Path:
        return self.path / "scene.toml"

    @property
    def timeseries_path(self) -> Path:
        return self.path / "timeseries.csv"

    @property
    def checkpoint_path(self) -> Path:
        return self.path / "checkpoint.npz"

    @property
    def snapshots_dir(self) -> Path:
        d = self.path / "snapshots"
        d.mkdir(parents=True, exist_ok=True)
        return d

    @property
    def figures_dir(self) -> Path:
        d = self.path / "figures"
        d.mkdir(parents=True, exist_ok=True)
        return d

    def snapshot_stem(self, t: float) -> Path:
        """``snapshots/t<seconds>`` with zero-padded milliseconds, so names sort by time."""
        return self.snapshots_dir / f"t{t:012.3f}s"

    def read_provenance(self) -> dict:
        return json.loads(self.provenance_path.read_text())

    def write_provenance(self, scene_toml_text: str, mesh_quality: Mapping | None = None,
                         extra: Mapping | None = None, *, restart: bool = False) -> dict:
        """Write ``provenance.json`` and ``scene.toml`` at the start of a session.

        Parameters
        ----------
        scene_toml_text : str
            The resolved scene (``Scene.to_toml()``); stored verbatim, parsed,
            and hashed with :func:`scene_hash`.
        mesh_quality : dict
            ``MembraneMesh.quality()``.
        extra : dict
            Anything else worth keeping (solver choices, cell count, ...).
        restart : bool
            Keep an existing file's sessions as ``previous_sessions``.

        Returns
        -------
        dict
            The record written (also kept for :meth:`finish`).
        """
        previous = []
        if restart and self.provenance_path.is_file():
            try:
                old = self.read_provenance()
            except (OSError, json.JSONDecodeError) as exc:
                log.warning("could not read earlier provenance (%s); starting a new record", exc)
            else:
                last = dict(old.get("session", {}))
                if last.get("status") == "running":
                    # that process ended without recording it (SIGKILL, power loss)
                    last.update(status="interrupted", message="the process ended without recording its end "
                                "(killed, or the machine stopped)")
                previous = list(old.get("previous_sessions", [])) + [last]
        try:
            scene = tomllib.loads(scene_toml_text)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"write_provenance: the scene text is not valid TOML ({exc})") from None
        record = {
            "format": "fipy_rafts-provenance/1",
            "scene": scene,
            "scene_toml": scene_toml_text,
            "scene_sha256": scene_hash(scene_toml_text),
            "mesh_quality": dict(mesh_quality or {}),
            "session": {
                "start_time": _now(),
                "end_time": None,
                "wall_time_s": None,
                "status": "running",
                "message": "",
                "restart": bool(restart),
                "command_line": list(sys.argv),
                "cwd": os.getcwd(),
                "python": sys.version,
                "python_executable": sys.executable,
                "platform": platform.platform(),
                "machine": platform.machine(),
                "cpu_count": os.cpu_count(),
                "threads": {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                           "MKL_NUM_THREADS", "FIPY_SOLVERS")},
                "packages": package_versions(),
                "git": git_commit(),
                "extra": dict(extra or {}),
            },
            "previous_sessions": previous,
        }
        atomic_write_text(self.scene_path, scene_toml_text)
        atomic_write_json(self.provenance_path, record)
        self._provenance = record
        return record

    def finish(self, wall_time: float, status: str = "completed", message: str = "",
               summary: Mapping | None = None) -> dict:
        """Record the end of the session: wall time (s), status (:data:`SESSION_STATES`), message,
        optional summary."""
        record = self._provenance if self._provenance is not None else self.read_provenance()
        session = record["session"]
        session.update(end_time=_now(), wall_time_s=float(wall_time), status=str(status),
                       message=str(message))
        if summary is not None:
            record["summary"] = dict(summary)
        atomic_write_json(self.provenance_path, record)
        self._provenance = record
        return record


# ----------------------------------------------------------------- time series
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


# ----------------------------------------------------------------- snapshots
_RESERVED = ("vertices", "triangles", "cell_areas", "t", "field_names")


def write_snapshot(path_stem, mesh, t: float, fields: Mapping[str, np.ndarray], vtu: bool = True) -> dict:
    """Write the cell fields at time ``t`` as ``<stem>.npz`` and (optionally) ``<stem>.vtu``.

    The npz holds ``vertices`` (n_v, 2), ``triangles`` (n_c, 3), ``cell_areas``,
    ``t`` and one array ``field_<name>`` per field (cells first: shape (n_c,)
    or (n_c, k)), plus ``field_names``.  The VTU (meshio, ParaView) has the
    points with z = 0, one ``triangle`` block and the fields as cell data;
    2-component vectors are padded to 3 so ParaView shows them as vectors.
    Both files are written atomically.

    Parameters
    ----------
    path_stem : path-like
        Target without extension, e.g. ``RunDirectory.snapshot_stem(t)``.
    mesh : MembraneMesh
        Anything with ``vertices``, ``triangles``, ``cell_areas``.
    fields : dict name -> array
        Names of letters, digits and ``_``.

    Returns
    -------
    dict
        ``{"npz": Path, "vtu": Path or None}``.
    """
    stem = Path(path_stem)
    n_cells = len(mesh.triangles)
    arrays = {}
    for name, value in fields.items():
        if not name.replace("_", "").isalnum() or not name.isascii():
            raise ValueError(f"write_snapshot: field name {name!r} must be ASCII letters, digits, _")
        a = np.asarray(value)
        if a.ndim == 0:
            a = np.full(n_cells, a, dtype=float)
        if a.shape[0] != n_cells:
            raise ValueError(f"write_snapshot: field {name!r} has {a.shape[0]} values for {n_cells} cells")
        arrays[name] = a
    npz = stem.with_name(stem.name + ".npz")
    with atomic_path(npz) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, vertices=np.asarray(mesh.vertices), triangles=np.asarray(mesh.triangles),
                     cell_areas=np.asarray(mesh.cell_areas), t=np.float64(t),
                     field_names=np.array(list(arrays), dtype=str),
                     **{f"field_{k}": v for k, v in arrays.items()})
    out = {"npz": npz, "vtu": None}
    if vtu:
        import meshio

        pts = np.zeros((len(mesh.vertices), 3))
        pts[:, :2] = mesh.vertices
        cell_data = {}
        for k, v in arrays.items():
            v = np.asarray(v, dtype=float)
            if v.ndim == 2 and v.shape[1] == 2:
                v = np.column_stack([v, np.zeros(n_cells)])
            cell_data[k] = [v]
        m = meshio.Mesh(pts, [("triangle", np.asarray(mesh.triangles))], cell_data=cell_data,
                        field_data={}, )
        vtu_path = stem.with_name(stem.name + ".vtu")
        with atomic_path(vtu_path) as tmp:
            meshio.write(tmp, m, file_format="vtu")
        out["vtu"] = vtu_path
    log.debug("snapshot t = %g s -> %s", t, npz)
    return out


def read_snapshot(path) -> dict:
    """Read a snapshot npz: ``{"t", "vertices", "triangles", "cell_areas", "fields": {name: array}}``."""
    with np.load(path, allow_pickle=False) as data:
        names = [str(x) for x in data["field_names"]]
        return {"t": float(data["t"]), "vertices": data["vertices"], "triangles": data["triangles"],
                "cell_areas": data["cell_areas"], "fields": {k: data[f"field_{k}"] for k in names}}


# ----------------------------------------------------------------- checkpoints
class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used for this restart (wrong scene, format, or damaged)."""


def _flatten(d: Mapping, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _canonical_scene(scene_toml_text: str, ignore: Iterable[str] = ()) -> dict:
    try:
        flat = _flatten(tomllib.loads(scene_toml_text))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"scene text is not valid TOML ({exc})") from None
    for key in ignore:
        flat.pop(key, None)
    return flat


def scene_hash(scene_toml_text: str, ignore: Iterable[str] = ()) -> str:
    """SHA-256 of the resolved scene's values (comments and layout do not count).

    The TOML is parsed and re-serialised as sorted JSON, so the comment line
    naming the source file and the key order do not change the hash.  Dotted
    keys in ``ignore`` (e.g. ``"time.end"`` to allow extending a run) are
    left out.
    """
    flat = _canonical_scene(scene_toml_text, ignore)
    return hashlib.sha256(json.dumps(flat, sort_keys=True, default=str).encode()).hexdigest()


class Checkpoint(dict):
    """The state arrays of a checkpoint (a dict) with ``metadata``, ``scene_sha256``,
    ``scene_toml`` and ``format_version`` attributes."""

    metadata: dict
    scene_sha256: str
    scene_toml: str
    format_version: int


_CK_PREFIX = "state_"


def write_checkpoint(path, state: Mapping[str, np.ndarray], *, scene_toml_text: str,
                     metadata: Mapping | None = None, ignore: Iterable[str] = ()) -> Path:
    """Write a restart file atomically as npz (no pickle).

    Parameters
    ----------
    path : path-like
        Usually ``RunDirectory.checkpoint_path``.
    state : dict name -> array or scalar
        Everything the stepper needs to resume bit for bit (fields, old
        fields of multistep schemes, t, dt, step, accelerator history, ...).
        Numeric or boolean dtypes only; bits and dtypes are kept exactly.
    scene_toml_text : str
        The resolved scene; its :func:`scene_hash` (with ``ignore``) and text
        are stored.
    metadata : dict
        JSON-serialisable extras (step counts, wall time so far, the next
        snapshot index...).  Floats survive exactly (JSON uses repr).
    """
    arrays = {}
    for name, value in state.items():
        a = np.asarray(value)
        if a.dtype.kind not in "biufc":
            raise TypeError(f"write_checkpoint: state {name!r} has dtype {a.dtype}; numeric arrays only "
                            "(put other data in metadata)")
        arrays[_CK_PREFIX + name] = a
    ignore = tuple(ignore)
    meta_json = json.dumps(dict(metadata or {}), default=_json_default, allow_nan=True)
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, __format_version__=np.int64(CHECKPOINT_FORMAT_VERSION),
                     __scene_sha256__=np.array(scene_hash(scene_toml_text, ignore)),
                     __scene_toml__=np.array(scene_toml_text),
                     __hash_ignore__=np.array(list(ignore), dtype=str).reshape(-1),
                     __metadata_json__=np.array(meta_json), **arrays)
    log.info("checkpoint -> %s", path)
    return path


def _scene_differences(old_text: str, new_text: str, ignore: Iterable[str]) -> list[str]:
    try:
        a, b = _canonical_scene(old_text, ignore), _canonical_scene(new_text, ignore)
    except ValueError:
        return []
    diffs = []
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            diffs.append(f"{k}: {a.get(k, '(absent)')!r} -> {b.get(k, '(absent)')!r}")
    return diffs


def read_checkpoint(path, scene_toml_text: str | None = None) -> Checkpoint:
    """Read a checkpoint; with ``scene_toml_text``, refuse one written for another scene.

    Raises
    ------
    CheckpointError
        Missing or unreadable file, unknown format version, or a scene hash
        that differs from that of ``scene_toml_text`` (the message lists the
        differing keys, old -> new).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no checkpoint to restart from")
    try:
        with np.load(path, allow_pickle=False) as data:
            version = int(data["__format_version__"])
            if version != CHECKPOINT_FORMAT_VERSION:
                raise CheckpointError(f"{path}: checkpoint format {version}, this fipy_rafts reads format "
                                      f"{CHECKPOINT_FORMAT_VERSION}")
            stored_hash = str(data["__scene_sha256__"])
            stored_text = str(data["__scene_toml__"])
            ignore = tuple(str(x) for x in data["__hash_ignore__"])
            metadata = json.loads(str(data["__metadata_json__"]))
            state = {k[len(_CK_PREFIX):]: (data[k][()] if data[k].ndim == 0 else data[k])
                     for k in data.files if k.startswith(_CK_PREFIX)}
    except CheckpointError:
        raise
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise CheckpointError(f"{path}: not a readable fipy_rafts checkpoint ({exc})") from None
    if scene_toml_text is not None:
        new_hash = scene_hash(scene_toml_text, ignore)
        if new_hash != stored_hash:
            diffs = _scene_differences(stored_text, scene_toml_text, ignore)
            shown = "; ".join(diffs[:10]) + (f"; ... ({len(diffs)} keys)" if len(diffs) > 10 else "")
            raise CheckpointError(
                f"{path}: restart refused, the scene differs from the checkpoint's "
                f"(scene hash {new_hash[:12]} != {stored_hash[:12]})" + (f": {shown}" if shown else "")
                + ". Restart with the original scene, or start a new run (--overwrite replaces this one).")
    ck = Checkpoint(state)
    ck.metadata = metadata
    ck.scene_sha256 = stored_hash
    ck.scene_toml = stored_text
    ck.format_version = version
    return ck


class CheckpointSchedule:
    """When to write a checkpoint: every ``interval`` of simulated time and every
    ``wall_interval`` seconds of wall time, whichever comes first.

    Parameters
    ----------
    interval : float
        Simulated time between checkpoints (s).
    wall_interval : float
        Wall time between checkpoints (s), so that a short run (or a slow stretch of a long one)
        also has a recent checkpoint when it is killed.
    next_time : float, optional
        Simulated time of the next checkpoint (default ``interval``; a restart passes the stored one).
    clock : callable
        Wall clock (s), :func:`time.monotonic` by default.
    """

    def __init__(self, interval: float, wall_interval: float, next_time: float | None = None,
                 clock=time.monotonic):
        self.interval = float(interval)
        self.wall_interval = float(wall_interval)
        self.next_time = self.interval if next_time is None else float(next_time)
        self._clock = clock
        self._last_wall = clock()

    def due(self, t: float) -> bool:
        return t >= self.next_time or self._clock() - self._last_wall >= self.wall_interval

    def written(self, t: float):
        """A checkpoint at simulated time ``t`` was written: the next one is due at ``t + interval``."""
        self.next_time = t + self.interval
        self._last_wall = self._clock()
