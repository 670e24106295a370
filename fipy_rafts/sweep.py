"""Running a study (:mod:`fipy_rafts.study`): one task per run, in this process or on dask.distributed.

Layout of a sweep's output folder::

    <output>/study.toml         the study file as given
    <output>/runs/<label>/      one run folder per run (simulation.run_scene: provenance, series, figures)
    <output>/summary.csv        one row per run: label, study keys, case, seed, status, resumed,
                                wall time, every summary observable of run_scene, diagnosis, folder
    <output>/study.png          the study figure (plots.plot_study)
    <output>/.lock              while a sweep uses the folder (output.RunLock): a second sweep is refused

Executors
    ``workers = 0``: every run in this process, one after the other (tests,
    debugging).  ``workers = N > 0``: a :class:`distributed.LocalCluster` of
    N worker processes with one thread each; OMP_NUM_THREADS=1 (and the
    MKL/OpenBLAS equivalents) and MPLBACKEND=Agg are set before each worker
    process starts.  ``scheduler = ADDRESS``: the workers of an existing
    dask scheduler (a cluster started with dask-jobqueue, ``dask scheduler``
    and ``dask worker``, ...), which must start with the same environment
    variables.

Resuming
    A run whose folder holds a provenance record with status ``completed`` and
    the run's scene hash (:func:`fipy_rafts.output.scene_hash`) is not run again;
    its summary is read from that record.  A spatial run of the same scene cut
    short (status ``interrupted``, or ``running`` after a killed worker or job)
    restarts from its checkpoint.  Any other run (never started, stopped,
    failed, or written for another scene) runs from the start.  The same holds
    within a sweep when a worker dies (killed, out of memory): dask runs its
    task again on another worker, and that attempt resumes the killed one from
    its checkpoint (its session is kept in the provenance as "interrupted") or
    returns the run it had completed.  One sweep at a
    time per output folder (a lock, as a run takes).  The summary is rebuilt
    from the run folders' provenance: a run whose folder says "completed" for
    its scene is completed in the summary, whatever its worker reported.

Failures
    :class:`simulation.RunStopped` gives status ``stopped``; any other exception
    gives ``failed``, with the traceback in ``<run>/error.txt`` and the
    diagnosis in the run's provenance; a lost worker gives ``failed`` too.
    A failed run never stops the others.

Progress is logged after every finished run: runs done, failed, running,
skipped, and an ETA from the mean wall time per finished run.  The summary is
rewritten (atomically) after every finished run.
"""
from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json
import logging
import math
import os
import time
import traceback
from pathlib import Path

from .output import (RunDirectory, RunFolderError, RunLock, atomic_write_bytes, atomic_write_text,
                     check_output_folder, scene_hash)
from .plots import plot_study
from .simulation import RunStopped, run_scene
from .study import Study, StudyRun, default_output

log = logging.getLogger(__name__)

__all__ = ["run_study", "execute_run", "SweepResult", "RunRecord", "summary_columns", "read_summary",
           "WORKER_ENVIRONMENT", "SchedulerError"]

#: environment of every worker process (set before it starts, so numpy's BLAS sees it)
WORKER_ENVIRONMENT = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                      "MPLBACKEND": "Agg"}
#: provenance states of a run cut short (Ctrl-C, a killed worker or job) that resume from the checkpoint
RESUMABLE = ("interrupted", "running")
#: summary columns that come before the study keys and after them, before the observables
_LEADING = ("run",)
_STATUS = ("status", "resumed", "wall_time_s", "cpu_time_s")   # cpu_time_s: the run's summary (its process)
_TRAILING = ("diagnosis", "folder")


@dataclasses.dataclass
class RunRecord:
    """The outcome of one run: status ``completed``, ``stopped`` or ``failed``."""
    run: StudyRun
    status: str
    wall_time_s: float
    summary: dict
    diagnosis: str = ""
    resumed: bool = False
    environment: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class SweepResult:
    """What :func:`run_study` returns: one record per run, in study order, and the files written."""
    study: Study
    output: Path
    records: list
    summary_path: Path
    figure_path: Path | None

    def count(self, status: str) -> int:
        return sum(r.status == status for r in self.records)


# ------------------------------------------------------------------ one run (on a worker)
def execute_run(scene, folder, restart: bool = False) -> dict:
    """Run one scene into ``folder`` and return a plain record (status, wall time, summary, diagnosis).

    ``restart`` resumes from the folder's checkpoint (``run_scene(..., restart=True)``).  Without it,
    a folder in which an earlier attempt (a task dask ran again after its worker died) completed this
    scene is not run again, and one it left cut short with a checkpoint (status ``running``) is resumed
    from it, so that such a task repeats no work.

    Never raises for a failed run: :class:`RunStopped` gives ``stopped``, any
    other exception ``failed`` (traceback in ``error.txt``, diagnosis in the
    provenance when the run got far enough to write one).
    """
    os.environ["MPLBACKEND"] = "Agg"
    folder = Path(folder)
    environment = {k: os.environ.get(k) for k in WORKER_ENVIRONMENT}
    environment["pid"] = os.getpid()
    t0 = time.perf_counter()
    if not restart:
        # dask runs a task again by itself when the worker running it dies: an earlier attempt of this very
        # call may have completed the run, or been killed after a checkpoint (its session still "running")
        done, restart = _left_in(folder, scene_hash(scene.to_toml()), scene.scene.model)
        if done is not None:
            log.info("run %s: completed by an earlier attempt; not run again", folder.name)
            wall, summary = _completed_summary(done)
            return {"status": "completed", "wall_time_s": wall, "summary": summary, "diagnosis": "",
                    "environment": environment}
        if restart:
            log.warning("run %s: an earlier attempt was cut short (its process was killed); resuming from "
                        "its checkpoint", folder.name)
    try:
        # a run not resumed starts afresh: its folder's earlier results (stopped, failed, another scene) go
        summary = run_scene(scene, folder, restart=restart, overwrite=not restart)
    except RunStopped as exc:
        return {"status": "stopped", "wall_time_s": time.perf_counter() - t0, "summary": {},
                "diagnosis": str(exc), "environment": environment}
    except RunFolderError as exc:   # e.g. in use by another process: its folder is not ours to write
        log.error("run %s refused: %s", folder.name, exc)
        return {"status": "failed", "wall_time_s": time.perf_counter() - t0, "summary": {},
                "diagnosis": f"RunFolderError: {exc}", "environment": environment}
    except Exception as exc:  # any failure of one run is recorded, the sweep goes on
        wall = time.perf_counter() - t0
        diagnosis = f"{type(exc).__name__}: {exc}"
        try:
            folder.mkdir(parents=True, exist_ok=True)
            atomic_write_text(folder / "error.txt", traceback.format_exc())
            if (folder / RunDirectory.PROVENANCE).is_file():
                RunDirectory(folder).finish(wall, "failed", diagnosis)
        except (OSError, ValueError) as write_exc:   # disk full: the failure is still recorded in the summary
            log.error("run %s: could not write error.txt (%s)", folder.name, write_exc)
        log.error("run %s failed: %s", folder.name, diagnosis)
        return {"status": "failed", "wall_time_s": wall, "summary": {}, "diagnosis": diagnosis,
                "environment": environment}
    # the run's own wall time (as in its provenance), so a resumed row reads the same
    wall = float(summary.get("wall_time_s", time.perf_counter() - t0))
    return {"status": "completed", "wall_time_s": wall, "summary": summary, "diagnosis": "",
            "environment": environment}


def _left_in(folder: Path, scene_sha256: str, model: str) -> tuple[dict | None, bool]:
    """What an earlier session left in ``folder`` for the scene of hash ``scene_sha256``.

    Returns ``(provenance, restart)``: the provenance of a completed run of that
    scene (not to be run again), or None and whether to restart from the folder's
    checkpoint (a spatial run of that scene cut short with status in :data:`RESUMABLE`).
    """
    path = folder / RunDirectory.PROVENANCE
    if not path.is_file():
        return None, False
    try:
        prov = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None, False
    if prov.get("scene_sha256") != scene_sha256 and _current_hash(folder) != scene_sha256:
        return None, False
    session = prov.get("session", {})
    if session.get("status") == "completed":
        return prov, False
    restart = (session.get("status") in RESUMABLE and model != "well-mixed"
               and (folder / "checkpoint.npz").is_file())
    return None, restart


def _completed_summary(prov: dict) -> tuple[float, dict]:
    """Wall time and summary of a completed run's provenance (strict JSON: a NaN observable reads back
    as null)."""
    return (float(prov["session"].get("wall_time_s") or math.nan),
            {k: (math.nan if v is None else v) for k, v in prov.get("summary", {}).items()})


def _earlier_run(run: StudyRun, folder: Path) -> tuple[RunRecord | None, bool]:
    """What an earlier sweep left in ``folder`` for this run's scene.

    Returns ``(record, restart)``: the record of a completed run (not to be run
    again), or None and whether to restart from the folder's checkpoint (a
    spatial run of the same scene cut short with status in :data:`RESUMABLE`).
    """
    prov, restart = _left_in(folder, run.scene_sha256, run.scene.scene.model)
    if prov is None:
        return None, restart
    wall, summary = _completed_summary(prov)
    return RunRecord(run=run, status="completed", wall_time_s=wall, summary=summary, resumed=True), False


# ------------------------------------------------------------------ executors
def _in_process(tasks):
    for run, folder, restart in tasks:
        yield run, execute_run(run.scene, folder, restart)


@contextlib.contextmanager
def _dask_client(workers: int | None, scheduler: str | None):
    # distributed is imported only for a dask sweep: the in-process path and the
    # package's other commands do not pay for its import
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SchedulerError(f"--scheduler {scheduler}: no dask scheduler answered within "
                                 f"{SCHEDULER_TIMEOUT:g} s ({type(exc).__name__}); is it running?") from None
        with client:
            yield client
        return
    environ = {**dask.config.get("distributed.nanny.pre-spawn-environ", {}), **WORKER_ENVIRONMENT}
    with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
    with cluster, Client(cluster) as client:
        yield client


#: times a run whose worker was lost is submitted again (from its checkpoint when it has one)
WORKER_RETRIES = 2


def _retry_of(run: StudyRun, folder: Path) -> bool | None:
    """After its worker was lost: None when the run cannot be retried, else whether to restart from its
    checkpoint (it got as far as one) rather than from the start (it never started, or wrote nothing)."""
    earlier, restart = _earlier_run(run, folder)
    if earlier is not None:
        return None                           # it completed after all (the summary reads its provenance)
    return restart                            # cut short with a checkpoint: resume; else from the start


def _on_dask(tasks, client, progress):
    from distributed import as_completed

    futures = {client.submit(execute_run, run.scene, str(folder), restart, pure=False): (run, folder, 0)
               for run, folder, restart in tasks}
    progress.threads = max(sum(client.nthreads().values()), 1)
    log.info("dask: %d runs on %d worker threads (scheduler %s)", len(futures), progress.threads,
             client.scheduler.address)
    pending = as_completed(list(futures))
    for future in pending:
        run, folder, attempt = futures.pop(future)
        try:
            result = future.result()
        except Exception as exc:  # the worker died (killed, out of memory): the others go on
            restart = _retry_of(run, Path(folder)) if attempt < WORKER_RETRIES else None
            future.release()
            if restart is not None:
                log.warning("run %s: its worker was lost (%s); submitted again%s", run.label,
                            type(exc).__name__, " from its checkpoint" if restart else "")
                again = client.submit(execute_run, run.scene, str(folder), restart, pure=False)
                futures[again] = (run, folder, attempt + 1)
                pending.add(again)
                continue
            result = {"status": "failed", "wall_time_s": math.nan, "summary": {},
                      "diagnosis": f"worker lost: {type(exc).__name__}: {exc}", "environment": {}}
        else:
            future.release()
        yield run, result


class _Progress:
    """Counts and ETA of the runs of one sweep."""

    def __init__(self, total: int, skipped: int, threads: int):
        self.total, self.skipped, self.threads = total, skipped, threads
        self.done = self.failed = 0
        self.t0 = time.perf_counter()

    def update(self, record: RunRecord):
        if record.status == "completed":
            self.done += 1
        else:
            self.failed += 1
        finished = self.done + self.failed
        remaining = self.total - finished
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / finished * remaining if finished else math.nan
        log.info("%s %s (%.1f s)%s | done %d, failed %d, running %d, waiting %d, skipped %d | ETA %s",
                 record.run.label, record.status, record.wall_time_s,
                 f": {record.diagnosis}" if record.diagnosis else "", self.done, self.failed,
                 min(self.threads, remaining), max(remaining - self.threads, 0), self.skipped,
                 f"{eta:.0f} s" if math.isfinite(eta) else "-")


# ------------------------------------------------------------------ summary
def summary_columns(study: Study, records) -> list[str]:
    """Run label, study keys, case, seed, status, then every summary observable (first-seen order)."""
    cols = list(_LEADING) + list(study.keys) + (["case"] if study.has_cases else []) + ["seed"] + list(_STATUS)
    observables = {}
    for rec in records:
        for k, v in rec.summary.items():
            if k not in cols and (v is None or isinstance(v, (int, float, str, bool))):
                observables.setdefault(k, None)
    return cols + [k for k in observables if k not in cols] + list(_TRAILING)


def _cell(value):
    if value is None:
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return repr(value)
    return value


def _write_summary(study: Study, records, path: Path, output: Path):
    cols = summary_columns(study, records)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(cols)
    for rec in records:
        row = {**rec.summary, **rec.run.values, "run": rec.run.label, "case": rec.run.case, "seed": rec.run.seed,
               "status": rec.status, "resumed": rec.resumed, "wall_time_s": rec.wall_time_s,
               "diagnosis": rec.diagnosis, "folder": os.path.relpath(_run_folder(output, rec.run), output)}
        writer.writerow([_cell(row.get(c)) for c in cols])
    atomic_write_text(path, buf.getvalue())


def read_summary(path) -> list[dict]:
    """Rows of a ``summary.csv``: numbers as float ("nan" as NaN), empty cells as None, others as strings."""
    rows = []
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            rows.append({k: _parse_cell(v) for k, v in row.items()})
    return rows


def _parse_cell(text: str):
    if text == "":
        return None
    try:
        return float(text)
    except ValueError:
        return text


def _current_hash(folder: Path) -> str | None:
    """The scene hash of a run folder's resolved scene as this version computes it (None if unreadable).

    A folder written by an earlier version carries that version's hash in its provenance and its name;
    its scene may differ from today's resolution only by retired keys, which the hash leaves out."""
    try:
        return scene_hash((folder / "scene.toml").read_text())
    except (OSError, ValueError):
        return None


def _run_folder(output: Path, run: StudyRun) -> Path:
    """The run's folder: ``runs/<label>``, or an earlier version's folder of the same run (same label
    before the hash, same scene hash as computed today) when that one exists instead."""
    folder = output / "runs" / run.label
    if folder.exists():
        return folder
    stem = run.label.rsplit("__", 1)[0]
    for other in sorted((output / "runs").glob(f"{stem}__*")):
        if other.is_dir() and _current_hash(other) == run.scene_sha256:
            return other
    return folder


# ------------------------------------------------------------------ the sweep
def run_study(study: Study, output=None, workers: int | None = None, scheduler: str | None = None,
              figure: bool = True) -> SweepResult:
    """Run every run of ``study`` not already completed, and write the summary and the figure.

    Parameters
    ----------
    study : Study
    output : path-like, optional
        Sweep folder (default :func:`fipy_rafts.study.default_output`).
    workers : int, optional
        0: in this process.  N > 0: a LocalCluster of N single-threaded
        worker processes.  None: N = the number of cores.  Ignored with
        ``scheduler``.
    scheduler : str, optional
        Address of a running dask scheduler (``tcp://host:8786``).
    figure : bool
        Write ``study.png`` (:func:`fipy_rafts.plots.plot_study`).
    """
    output = Path(output) if output is not None else default_output(study)
    check_output_folder(output)               # before anything is created or computed
    if scheduler:
        _check_scheduler_address(scheduler)
    created = not output.exists()
    try:
        output.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunFolderError(f"{output}: cannot create the folder ({exc.strerror})") from None
    try:
        with RunLock(output, what="sweep"):   # one sweep per folder (the lock goes with its owner, even killed)
            return _run_study_locked(study, output, workers, scheduler, figure)
    finally:
        if created:                           # a sweep refused before it wrote anything leaves no folder
            with contextlib.suppress(OSError):
                output.rmdir()


class SchedulerError(ValueError):
    """A dask scheduler address that does not parse, or a scheduler that does not answer."""


#: seconds to wait for a dask scheduler to answer
SCHEDULER_TIMEOUT = 10.0
_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx", "inproc")


def _check_scheduler_address(address: str):
    """Refuse an address that is not ``scheme://host:port`` (:class:`SchedulerError`)."""
    scheme, sep, rest = str(address).partition("://")
    host, colon, port = rest.rpartition(":")
    if not sep or scheme not in _SCHEMES or (scheme != "inproc" and (not colon or not host or not port.isdigit()
                                                                     or not 0 < int(port) < 65536)):
        raise SchedulerError(f"--scheduler {address}: not a dask scheduler address; expected "
                             "scheme://host:port, e.g. tcp://127.0.0.1:8786 (schemes: "
                             f"{', '.join(_SCHEMES)})")


def _from_provenance(rec: RunRecord, output: Path) -> RunRecord:
    """``rec``, or the completed record its run folder's provenance holds for the same scene (a worker lost
    after its run completed, a run another process finished): the summary says what the folders say."""
    if rec.status == "completed":
        return rec
    earlier, _ = _earlier_run(rec.run, _run_folder(output, rec.run))
    if earlier is None:
        return rec
    earlier.resumed = rec.resumed
    return earlier


def _run_study_locked(study: Study, output: Path, workers, scheduler, figure) -> SweepResult:
    summary_path = output / "summary.csv"
    records: dict[str, RunRecord] = {}
    tasks = []
    for run in study.runs:
        folder = _run_folder(output, run)
        earlier, restart = _earlier_run(run, folder)
        if earlier is not None:
            records[run.label] = earlier
        else:
            tasks.append((run, folder, restart))
    log.info("study %s: %d runs, %d completed earlier, %d to run (%d from a checkpoint), into %s", study.name,
             len(study.runs), len(records), len(tasks), sum(t[2] for t in tasks), output)

    def ordered():
        return [_from_provenance(records[r.label], output) for r in study.runs if r.label in records]

    try:
        _execute(study, output, tasks, records, workers, scheduler, ordered, summary_path)
    except KeyboardInterrupt as exc:          # SIGINT or SIGTERM (Interrupted): the workers are gone now
        name = getattr(exc, "name", "SIGINT")
        _mark_interrupted([folder for _, folder, _ in tasks],
                          f"{name}: the sweep was interrupted; run the sweep again to resume from the checkpoint")
        with contextlib.suppress(OSError):
            _write_summary(study, ordered(), summary_path, output)
        raise
    final = ordered()
    _write_summary(study, final, summary_path, output)
    figure_path = None
    if figure:
        figure_path = plot_study(read_summary(summary_path), study.figure, output / "study.png", title=study.name)
    n_ok = sum(r.status == "completed" for r in final)
    log.info("study %s: %d completed (%d earlier), %d not; summary %s", study.name, n_ok,
             sum(r.resumed for r in final), len(final) - n_ok, summary_path)
    return SweepResult(study=study, output=output, records=final, summary_path=summary_path,
                       figure_path=figure_path)


def _mark_interrupted(folders, message: str):
    """Record "interrupted" for each run folder whose provenance still says "running" and whose lock no
    process holds any more (its worker was stopped with the sweep)."""
    for folder in folders:
        folder = Path(folder)
        if not (folder / RunDirectory.PROVENANCE).is_file():
            continue                          # never started: nothing to record
        try:
            with RunLock(folder):
                run = RunDirectory(folder)
                session = run.read_provenance().get("session", {})
                if session.get("status") == "running":
                    run.finish(float(session.get("wall_time_s") or 0.0), "interrupted", message)
        except (RunFolderError, OSError, ValueError, AttributeError):
            continue                          # still held, or unreadable: the next session records it


def _execute(study, output, tasks, records, workers, scheduler, ordered, summary_path):
    with contextlib.ExitStack() as stack:
        results = ()
        if tasks:
            if workers is None and scheduler is None:
                workers = os.cpu_count() or 1
            progress = _Progress(len(tasks), len(records), threads=1)
            if scheduler or workers:          # connected before anything is written
                client = stack.enter_context(_dask_client(workers, scheduler))
                results = _on_dask(tasks, client, progress)
            else:
                results = _in_process(tasks)
        if study.path.is_file():
            atomic_write_bytes(output / "study.toml", study.path.read_bytes())
        for run, result in results:
            rec = RunRecord(run=run, status=result["status"], wall_time_s=result["wall_time_s"],
                            summary=dict(result["summary"]), diagnosis=result["diagnosis"],
                            environment=dict(result["environment"]))
            records[run.label] = rec
            progress.update(rec)
            _write_summary(study, ordered(), summary_path, output)
