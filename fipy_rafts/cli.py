"""The ``fipy-rafts`` command.

    fipy-rafts run SCENE [--set section.key=value ...] [--output DIR] [--restart | --overwrite]
    fipy-rafts analyze SCENE [--set ...] [--json] [--relation full|model]
    fipy-rafts compare SCENE [--set ...] [--ladder HF:TF ...] [--solvers ...] [--reference ...] [--ensemble N]
    fipy-rafts sweep STUDY [--workers N] [--scheduler ADDRESS] [--output DIR] [--set ...]
    fipy-rafts show-defaults
    fipy-rafts scenes

SCENE is a path to a TOML file or the name of a scene in the repository's
``runs/`` folder (``convergence`` means ``runs/convergence.toml``).  Nothing else
in the package imports this module but :mod:`fipy_rafts.launcher`, the process
entry (console script and ``python -m fipy_rafts``), which also turns a Ctrl-C
during the imports into exit status 130.

Exit status: 0 done; 2 refused input (scene, command line, run folder, mesh,
sweep folder in use, scheduler address), one line on stderr, nothing written; 3
the run stopped with a diagnosis (compare: every run stopped; sweep: a run did
not complete); 128 +
the signal number when SIGINT (130) or SIGTERM (143) interrupted a run (its
last accepted step is checkpointed); 141 when stdout was closed early.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from .interrupts import Interrupted, stop_on_signals
from .mesh import MeshError
from .output import RunFolderError
from .scene import SceneError, describe_defaults, load_scene

log = logging.getLogger("fipy_rafts")


#: solvers of `fipy-rafts compare`
SOLVERS = ("staggered", "monolithic")


def runs_dir() -> Path:
    return Path(__file__).resolve().parents[1] / "runs"


def list_scenes() -> list[tuple[str, str]]:
    """(name, first comment line) of each scene file in ``runs/``."""
    out = []
    d = runs_dir()
    if d.is_dir():
        for p in sorted(d.glob("*.toml")):
            first = next((ln.lstrip("# ").strip() for ln in p.read_text().splitlines() if ln.startswith("#")), "")
            out.append((p.stem, first))
    return out


def resolve_scene_path(text: str) -> Path:
    p = Path(text)
    if p.is_file():
        return p
    cand = runs_dir() / f"{text}.toml"
    if cand.is_file():
        return cand
    names = ", ".join(n for n, _ in list_scenes()) or "none"
    raise SceneError(f"{text}: no such scene file, and no scene of that name in runs/ (scenes: {names})")


def _scenes_epilog() -> str:
    lines = ["scenes in runs/:"]
    for name, first in list_scenes():
        lines.append(f"  {name:24s} {first}")
    return "\n".join(lines)


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (and exit status 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="fipy-rafts", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Chemo-mechanics of lipid rafts: Cahn-Hilliard GPCR/MRP species on a "
                    "visco-hyperelastic membrane (FiPy).", epilog=_scenes_epilog())
    p.add_argument("-v", "--verbose", action="store_true", help="debug output")
    p.add_argument("-q", "--quiet", action="store_true", help="warnings only")
    sub = p.add_subparsers(dest="command", required=True)

    def scene_args(sp):
        sp.add_argument("scene", help="scene TOML file or name of a scene in runs/")
        sp.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override a scene value, e.g. --set parameters.young_modulus='13 MPa'")

    r = sub.add_parser("run", help="run a scene, writing results and figures")
    scene_args(r)
    r.add_argument("--output", help="results folder (default: <output.directory>/<scene.name>)")
    r.add_argument("--restart", action="store_true", help="resume from the run folder's checkpoint")
    r.add_argument("--overwrite", action="store_true",
                   help="replace the results of an earlier run in the folder (without it such a folder is refused)")
    a = sub.add_parser("analyze", help="linear stability of the scene's rest state and of uniform states")
    scene_args(a)
    a.add_argument("--json", action="store_true", help="machine-readable output")
    a.add_argument("--relation", choices=("full", "model"), default="full",
                   help="full: with the grad K_r flux (as solved); model: model guide §6 relation")
    c = sub.add_parser("compare", help="staggered vs monolithic over a ladder of resolutions (work-precision)")
    scene_args(c)
    c.add_argument("--ladder", nargs="+", default=None, metavar="HF:TF",
                   help="cell-size and tolerance factors relative to the scene's, e.g. 2:4 1.4:2 1:1")
    c.add_argument("--reference", choices=SOLVERS, default="monolithic",
                   help="solver whose finest run is the reference (one of --solvers)")
    c.add_argument("--solvers", nargs="+", choices=SOLVERS, default=list(SOLVERS))
    c.add_argument("--output", help="folder for the table and plot (default: results/<name>-compare)")
    c.add_argument("--ensemble", type=int, default=0, metavar="N",
                   help="compare on observables over N seeds (ligand.seed = initial.noise_seed = 1..N), "
                        "against a separate reference run per seed (see --reference-refinement)")
    c.add_argument("--reference-refinement", default=None, metavar="HF:TF",
                   help="with --ensemble: cell-size and tolerance factors of the reference runs, finer "
                        "than every rung (default 0.7:0.25)")
    w = sub.add_parser("sweep", help="run a study (runs over scene values and seeds) on dask, resumable",
                       description="Run every run of a study file not already completed; write summary.csv "
                                   "and the study figure.  STUDY is a path or the name of a study in "
                                   "runs/studies/ or runs/paper/.")
    w.add_argument("study", help="study TOML file or name of a study in runs/studies/ or runs/paper/")
    w.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of a local dask cluster, one thread each (default: the number "
                        "of cores; 0: every run in this process)")
    w.add_argument("--scheduler", metavar="ADDRESS", help="address of a running dask scheduler, e.g. "
                   "tcp://host:8786 (a dask-jobqueue cluster); --workers is then ignored")
    w.add_argument("--output", help="sweep folder (default: <output.directory>/<study name>)")
    w.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scene value in every run, e.g. --set mesh.cell_size='0.5 um'")
    sub.add_parser("show-defaults", help="every scene key with its default and meaning")
    sub.add_parser("scenes", help="list the scenes in runs/")
    return p


def _ladder(items) -> list[tuple[float, float]]:
    """``HF:TF`` items as (cell-size factor, tolerance factor) pairs of positive numbers."""
    ladder = []
    for item in items:
        parts = item.split(":")
        try:
            pair = tuple(float(x) for x in parts)
        except ValueError:
            pair = ()
        if len(pair) != 2 or not all(x > 0 and x < float("inf") for x in pair):
            raise SceneError(f"--ladder {item}: expected HF:TF, two positive factors such as 2:4")
        ladder.append(pair)
    return ladder


def _setup_logging(args):
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s", "%H:%M:%S"))
    root = logging.getLogger("fipy_rafts")
    root.handlers[:] = [handler]
    root.setLevel(level)


def _compare_ensemble(scene, ladder, args) -> int:
    from .compare import (DEFAULT_ENSEMBLE_REFERENCE, aggregate_ensemble, compare_ensemble,
                          format_ensemble_table, plot_ensemble_work_precision, verdict)
    from .output import atomic_write_json, atomic_write_text
    refinement = _ladder([args.reference_refinement])[0] if args.reference_refinement else DEFAULT_ENSEMBLE_REFERENCE
    if args.ensemble < 2:
        raise SceneError(f"--ensemble {args.ensemble}: a confidence interval needs at least 2 seeds")
    outdir = _compare_folder(scene, args)
    with stop_on_signals():
        try:
            records = compare_ensemble(scene, ladder, tuple(args.solvers), range(1, args.ensemble + 1),
                                       args.reference, refinement)
        except ValueError as exc:
            raise SceneError(str(exc)) from None
    rows = aggregate_ensemble(records)
    table = format_ensemble_table(rows)
    lines = verdict(rows)[1] if {"staggered", "monolithic"} <= set(args.solvers) else []
    _make_folder(outdir)
    text = (f"ensemble of {args.ensemble} seeds; reference: {args.reference} at cell size x {refinement[0]:g}, "
            f"tolerance x {refinement[1]:g}; mean +- 95 % CI\n{table}\n" + "".join(f"\n{x}" for x in lines) + "\n")
    atomic_write_text(outdir / "compare_ensemble.txt", text)
    atomic_write_json(outdir / "compare_ensemble.json", {"records": records, "rows": rows, "verdict": lines})
    plot_ensemble_work_precision(rows, outdir / "work_precision_ensemble.png")
    print(text + f"table, records and plot in {outdir}")
    return _all_stopped([r["status"] for r in records])


def _compare_folder(scene, args) -> Path:
    """The compare output folder, refused (RunFolderError) before anything runs when it cannot be used."""
    from .output import check_output_folder
    outdir = Path(args.output) if args.output else Path(scene.output.directory) / f"{scene.scene.name}-compare"
    return check_output_folder(outdir)


def _make_folder(path: Path):
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunFolderError(f"{path}: cannot create the folder ({exc.strerror})") from None


def _all_stopped(statuses) -> int:
    """Exit status of a comparison: 3 (with one line) when every run stopped, else 0."""
    stopped = [s for s in statuses if s != "ok"]
    if statuses and len(stopped) == len(statuses):
        print(f"fipy-rafts: every run of the comparison stopped ({stopped[0]})", file=sys.stderr)
        return 3
    return 0


def _tell(text: str):
    """Print to stderr; a closed stderr does not change the exit status."""
    try:
        print(text, file=sys.stderr)
        sys.stderr.flush()
    except (OSError, ValueError):
        pass


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    _setup_logging(args)
    try:
        if args.command == "show-defaults":
            print(describe_defaults())
            return 0
        if args.command == "scenes":
            print(_scenes_epilog())
            return 0
        if args.command == "sweep":
            from .study import find_study, load_study
            from .sweep import run_study
            if args.workers is not None and args.workers < 0:
                raise SceneError(f"--workers {args.workers}: must be >= 0")
            study = load_study(find_study(args.study, [runs_dir() / "studies", runs_dir() / "paper"]),
                               args.overrides)
            from .sweep import SchedulerError
            try:
                with stop_on_signals():          # SIGTERM stops a sweep as SIGINT does
                    result = run_study(study, args.output, workers=args.workers, scheduler=args.scheduler)
            except SchedulerError as exc:
                raise SceneError(str(exc)) from None
            resumed = sum(r.resumed for r in result.records)
            print(f"{len(result.records)} runs: {result.count('completed')} completed ({resumed} earlier), "
                  f"{result.count('stopped')} stopped, {result.count('failed')} failed")
            for r in result.records:
                if r.status != "completed":
                    print(f"  {r.status} {r.run.label}: {r.diagnosis}")
            print(f"summary in {result.summary_path}" +
                  (f", figure {result.figure_path}" if result.figure_path else ""))
            return 0 if result.count("completed") == len(result.records) else 3
        scene = load_scene(resolve_scene_path(args.scene), args.overrides)
        if args.command == "analyze":
            from .stability import analyze_scene, format_report
            result = analyze_scene(scene, morphotaxis=args.relation == "full")
            print(json.dumps(result, indent=2) if args.json else format_report(result))
            return 0
        if args.command == "compare":
            from .compare import DEFAULT_LADDER, compare_scene, format_table, plot_work_precision
            from .output import atomic_write_json, atomic_write_text
            ladder = _ladder(args.ladder) if args.ladder else DEFAULT_LADDER
            if args.reference not in args.solvers:
                raise SceneError(f"--reference {args.reference}: not among --solvers {' '.join(args.solvers)}")
            from .compare import check_support
            check_support(scene, args.solvers, ladder)
            if args.ensemble:
                return _compare_ensemble(scene, ladder, args)
            outdir = _compare_folder(scene, args)
            times = tuple(scene.output.snapshot_times) or (scene.time.end,)
            with stop_on_signals():
                runs, ref, rows = compare_scene(scene, ladder, tuple(args.solvers), args.reference, times)
            table = format_table(rows, times)
            _make_folder(outdir)
            atomic_write_text(outdir / "compare.txt", table + "\n")
            atomic_write_json(outdir / "compare.json", rows)
            plot_work_precision(rows, times, outdir / "work_precision.png")
            print(f"reference: finest {ref.solver} run ({ref.mesh.n_cells} cells, tolerance {ref.tolerance:g})")
            print(table)
            print(f"table and plot in {outdir}")
            return _all_stopped([r.status for r in runs])
        if args.command == "run":
            from .simulation import RunStopped, run_scene
            outdir = Path(args.output) if args.output else Path(scene.output.directory) / scene.scene.name
            try:
                summary = run_scene(scene, outdir, restart=args.restart, overwrite=args.overwrite)
            except RunStopped as exc:
                _tell(f"fipy-rafts: run stopped: {exc}\n  last good state and diagnosis in {outdir}")
                return 3
            except Interrupted as exc:
                _tell(f"fipy-rafts: interrupted ({exc.name}); the last accepted step is checkpointed, resume "
                      f"with --restart --output {outdir}")
                return 128 + exc.signum
            print(f"results in {outdir}")
            for k, v in summary.items():
                print(f"  {k}: {v:.6g}" if isinstance(v, float) else f"  {k}: {v}")
            return 0
    except (SceneError, RunFolderError, MeshError) as exc:
        _tell(f"fipy-rafts: error: {exc}")
        return 2
    except Interrupted as exc:
        _tell(f"fipy-rafts: interrupted ({exc.name})")
        return 128 + exc.signum
    except KeyboardInterrupt:
        _tell("fipy-rafts: interrupted")
        return 130
    except BrokenPipeError:
        # the reader of stdout went away (`fipy-rafts show-defaults | head`): stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except OSError as exc:
        # disk full, a folder that became unwritable: the run recorded what it could
        where = f" ({exc.filename})" if exc.filename else ""
        _tell(f"fipy-rafts: error: could not write{where}: {exc.strerror or exc}")
        return 3
    return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
