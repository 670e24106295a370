"""Restart files and when to write them.

:func:`write_checkpoint` stores the state arrays, JSON metadata, a format
version and :func:`~fipy_rafts.output.provenance.scene_hash` of the resolved
scene.  :func:`read_checkpoint` refuses (:class:`CheckpointError`) a
checkpoint written for another scene and names the keys that differ.
:class:`CheckpointSchedule` says when to write one: by simulated time and by
wall time.  No pickle: npz files are read with ``allow_pickle=False``.
"""
from __future__ import annotations

import hashlib
import json
import logging
import time
import zipfile
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from .atomic import _json_default, atomic_path
from .provenance import exact_differences, scene_differences, scene_hash

log = logging.getLogger(__name__)

__all__ = ["CHECKPOINT_FORMAT_VERSION", "CheckpointError", "Checkpoint", "write_checkpoint", "read_checkpoint",
           "CheckpointSchedule"]

#: bump when the checkpoint layout changes; older files are refused
CHECKPOINT_FORMAT_VERSION = 2


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used for this restart (wrong scene, format, or damaged)."""


class Checkpoint(dict):
    """The state arrays of a checkpoint (a dict) with ``metadata``, ``scene_sha256``,
    ``scene_toml`` and ``format_version`` attributes."""

    metadata: dict
    scene_sha256: str
    scene_toml: str
    format_version: int


_CK_PREFIX = "state_"


def state_digest(arrays: Mapping[str, np.ndarray]) -> str:
    """SHA-256 over the state arrays' names, dtypes, shapes and bytes (sorted by name)."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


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
                     __metadata_json__=np.array(meta_json),
                     __state_sha256__=np.array(state_digest(arrays)), **arrays)
    log.info("checkpoint -> %s", path)
    return path


def read_checkpoint(path, scene_toml_text: str | None = None, also_ignore: Iterable[str] = ()) -> Checkpoint:
    """Read a checkpoint; with ``scene_toml_text``, refuse one written for another scene.

    ``also_ignore``: scene keys that may differ besides those the checkpoint was written to ignore (keys
    a newer version lets change on restart).  The state arrays are checked against the digest the
    checkpoint carries (checkpoints written before it carried one are read unchecked).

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
            raw = {k: data[k] for k in data.files if k.startswith(_CK_PREFIX)}
            digest = str(data["__state_sha256__"]) if "__state_sha256__" in data.files else None
            state = {k[len(_CK_PREFIX):]: (v[()] if v.ndim == 0 else v) for k, v in raw.items()}
    except CheckpointError:
        raise
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise CheckpointError(f"{path}: not a readable fipy_rafts checkpoint ({exc})") from None
    if digest is not None and state_digest(raw) != digest:
        raise CheckpointError(f"{path}: the checkpoint's fields do not match their digest (the file was "
                              "changed after it was written); restart refused")
    if scene_toml_text is not None:
        new_hash = scene_hash(scene_toml_text, ignore)
        wider = tuple(dict.fromkeys(ignore + tuple(also_ignore)))
        # the stored text hashed by this version's rules too: a checkpoint of an earlier version whose
        # scene differs only by retired keys (or keys this version lets change) is the same run
        same = (new_hash == stored_hash or new_hash == scene_hash(stored_text, ignore)
                or scene_hash(scene_toml_text, wider) == scene_hash(stored_text, wider))
        diffs = [] if same else scene_differences(stored_text, scene_toml_text, wider)
        if same:
            diffs = exact_differences(stored_text, scene_toml_text, wider)
            if diffs:
                new_hash = "exact values"
        if diffs or not same:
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
