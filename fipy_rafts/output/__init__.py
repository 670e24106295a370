"""A run's files: the run folder and its provenance, the time series, snapshots and checkpoints.

Modules, one concept each:

* :mod:`~fipy_rafts.output.atomic` — crash-safe whole-file writes (temporary file, fsync, rename);
* :mod:`~fipy_rafts.output.provenance` — package versions, git commit, the hash of the resolved scene;
* :mod:`~fipy_rafts.output.run_folder` — one run per folder: layout, lock, session record;
* :mod:`~fipy_rafts.output.timeseries` — the time series CSV;
* :mod:`~fipy_rafts.output.snapshots` — field snapshots (npz, VTU);
* :mod:`~fipy_rafts.output.checkpoints` — restart files and their schedule.

Their public names are importable from here.  No pickle anywhere: npz files
are read with ``allow_pickle=False``.
"""
from .atomic import TEMPORARY_NAME, atomic_path, atomic_write_bytes, atomic_write_json, atomic_write_text
from .checkpoints import (CHECKPOINT_FORMAT_VERSION, Checkpoint, CheckpointError, CheckpointSchedule,
                          read_checkpoint, write_checkpoint)
from .provenance import DEPENDENCIES, git_commit, package_versions, scene_hash
from .run_folder import SESSION_STATES, RunDirectory, RunFolderError, RunLock, check_output_folder
from .snapshots import COLLECTION_NAME, read_snapshot, write_collection, write_snapshot
from .timeseries import TimeSeriesError, TimeSeriesWriter, read_timeseries

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "atomic_write_json", "TEMPORARY_NAME",
           "RunDirectory", "RunLock", "RunFolderError", "check_output_folder", "SESSION_STATES", "CheckpointSchedule",
           "package_versions", "git_commit", "TimeSeriesWriter", "TimeSeriesError", "read_timeseries", "write_snapshot",
           "read_snapshot", "write_collection", "COLLECTION_NAME", "scene_hash", "CheckpointError", "Checkpoint", "write_checkpoint", "read_checkpoint",
           "CHECKPOINT_FORMAT_VERSION", "DEPENDENCIES"]
