"""One run per folder: the folder layout, its lock and the session record in provenance.json.

:meth:`RunDirectory.session` holds a folder for one run: a :class:`RunLock`
refuses a second process, a folder with an earlier run's results is refused
unless that run is resumed or ``overwrite`` clears it, and every refusal
(:class:`RunFolderError`) leaves the folder as it was.  Each session's end is
recorded in ``provenance.json`` (:data:`SESSION_STATES`); a session still
marked "running" when the next one starts was killed, and is recorded as
"interrupted".
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import platform
import socket
import sys
import tomllib
from pathlib import Path
from typing import Mapping

try:
    import fcntl
except ImportError:  # Windows: RunLock falls back to exclusive creation
    fcntl = None

from .atomic import TEMPORARY_NAME, atomic_write_json, atomic_write_text
from .provenance import git_commit, now, package_versions, scene_hash

log = logging.getLogger(__name__)

__all__ = ["RunDirectory", "RunLock", "RunFolderError", "SESSION_STATES", "check_output_folder"]


class RunFolderError(RuntimeError):
    """A run folder that cannot be used as asked (in use, holds another run's results, not a
    writable folder, no usable checkpoint); the folder was left as it was."""


def check_output_folder(path) -> Path:
    """Refuse (:class:`RunFolderError`) an output folder that cannot be used, without creating anything:
    a file in its place, a folder that is not writable, or one that cannot be created (its first existing
    parent is a file or not writable)."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise RunFolderError(f"{path}: exists and is not a folder")
        if not os.access(path, os.W_OK | os.X_OK):
            raise RunFolderError(f"{path}: cannot write there (permission denied)")
        return path
    parent = path.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise RunFolderError(f"{path}: cannot create the folder ({parent} is not a folder)")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise RunFolderError(f"{path}: cannot create the folder (permission denied in {parent})")
    return path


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

    def __init__(self, folder, what: str = "run"):
        self.folder = Path(folder)
        self.path = self.folder / self.NAME
        self.what = what
        self._fd = None

    def _owner(self) -> str:
        try:
            info = json.loads(self.path.read_text())
            return f"pid {info['pid']} on {info['host']} since {info['since']}"
        except (OSError, ValueError, KeyError, TypeError):
            return "owner unknown"

    def _refuse(self):
        raise RunFolderError(f"{self.folder}: in use by another {self.what} ({self._owner()}); wait for it to "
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
        try:
            os.ftruncate(fd, 0)
            os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": now()}).encode())
        except OSError as exc:              # disk full: no empty lock file left behind
            with contextlib.suppress(OSError):
                self.path.unlink()
            os.close(fd)
            raise RunFolderError(f"{self.folder}: cannot write there ({exc.strerror})") from None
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
    RUN_FOLDERS = {"snapshots": ("t*.npz", "t*.vtu", "fields.pvd"), "figures": ("*.png", "animation.gif")}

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
        created = []                         # the folders this session creates, innermost first
        for p in [self.path, *self.path.parents]:
            if p.exists():
                break
            created.append(p)
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            for p in created:
                with contextlib.suppress(OSError):
                    p.rmdir()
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
            for p in created:                # a refused or empty session leaves no folder, nor its parents
                try:
                    p.rmdir()
                except OSError:
                    break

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
                "start_time": now(),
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
        session.update(end_time=now(), wall_time_s=float(wall_time), status=str(status),
                       message=str(message))
        if summary is not None:
            record["summary"] = dict(summary)
        atomic_write_json(self.provenance_path, record)
        self._provenance = record
        return record
