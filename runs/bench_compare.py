"""Benchmark: ``compare`` (staggered FiPy vs monolithic FE) on a scene over a resolution ladder.

Runs both solvers in this process over the ladder (cell-size factor : time-tolerance factor, as
``fipy-rafts compare``), takes the finest run of the reference solver as the reference, and prints
the compare table (wall time, steps, nonlinear iterations, L2 errors of ξ and φ at the snapshot
times, max-φ and observable errors) followed by where the wall time went in each run:
staggered ``species`` / ``mechanics`` (stepper) / ``step other`` / ``observe`` / ``write``;
monolithic ``assembly`` / ``linear`` (factorisation + solves) / ``other`` / ``observe``.
``--solvers monolithic`` runs the baseline alone (e.g. through the raft burst) and prints its
dt range and Newton iterations per step.

Expected cost (one core), measured on the reference scene with the default ladder 2:4 1.4:2 1:1
(755, 1522 and 2946 cells): ``--end 150`` (before the raft burst) about 75 s; ``--end 200`` (through
the burst at t ≈ 171 s; both solvers resolve it with ``time.growth_limit``) about 21 min, of which the
finest monolithic run is 640 s.  Past the burst the ξ and φ fields of different resolutions are
different patterns (L2 errors O(1)); compare the observables there.

Run from the repository root::

    OMP_NUM_THREADS=1 python runs/bench_compare.py --end 150
    OMP_NUM_THREADS=1 python runs/bench_compare.py runs/agreement.toml --ladder 2:4 1.41:2 1:1
    OMP_NUM_THREADS=1 python runs/bench_compare.py --end 200 --solvers monolithic --ladder 2:4   # burst, baseline only
"""
from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from fipy_rafts.compare import (DEFAULT_LADDER, ENSEMBLE_OBSERVABLES, aggregate_ensemble, compare_ensemble, compare_scene,
                                rereference,
                                format_ensemble_table, format_table, format_timing, plot_ensemble_work_precision,
                                verdict)
from fipy_rafts.scene import load_scene


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scene", nargs="?", default="runs/convergence.toml")
    p.add_argument("--end", type=float, default=None, help="shorten the window to this end time (s)")
    p.add_argument("--ladder", nargs="+", default=None, metavar="HF:TF")
    p.add_argument("--solvers", nargs="+", default=["staggered", "monolithic"])
    p.add_argument("--reference", choices=("staggered", "monolithic"), default="monolithic")
    p.add_argument("--verbose", action="store_true")
    p.add_argument("--ensemble", type=int, default=0, metavar="N",
                   help="observables mode: N seeds per rung, errors against a finer reference per seed")
    p.add_argument("--seeds", default=None, metavar="A-B",
                   help="observables mode: run only seeds A..B of the ensemble (split a study over processes)")
    p.add_argument("--reference-refinement", default="0.7:0.25", metavar="HF:TF",
                   help="observables mode: cell-size and tolerance factors of the reference runs")
    p.add_argument("--records", default=None, help="observables mode: write the run records to this JSON file")
    p.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                   help="observables mode: no runs; aggregate these record files (from --records)")
    p.add_argument("--reference-only", action="store_true",
                   help="observables mode: run only the reference runs of the seeds (for --against)")
    p.add_argument("--against", nargs="+", default=None, metavar="JSON",
                   help="observables mode with --merge: take the errors against the reference runs of these "
                        "record files (e.g. a monolithic reference for rungs recorded against a staggered one)")
    p.add_argument("--observables", nargs="+", default=None,
                   help="observables mode: summary observables to compare (default: compare.ENSEMBLE_OBSERVABLES)")
    p.add_argument("--figure", default="results/bench_compare/work_precision_ensemble.png",
                   help="observables mode: the work-precision figure")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(message)s", datefmt="%H:%M:%S")
    scene = load_scene(args.scene)
    if args.end is not None:
        snaps = [t for t in scene.output.snapshot_times if t < args.end] + [args.end]
        scene = scene.replace(time={"end": args.end}, output={"snapshot_times": snaps})
    ladder = DEFAULT_LADDER if not args.ladder else [tuple(float(x) for x in s.split(":")) for s in args.ladder]
    if args.ensemble or args.merge:
        return observables_mode(scene, ladder, args)
    times = tuple(scene.output.snapshot_times) or (scene.time.end,)
    reference = args.reference if args.reference in args.solvers else args.solvers[0]
    t0 = time.perf_counter()
    runs, ref, rows = compare_scene(scene, ladder, tuple(args.solvers), reference, times)
    print(f"scene {scene.scene.name}, end {scene.time.end:g} s, ladder {ladder}; reference: finest "
          f"{ref.solver} run ({ref.mesh.n_cells} cells)")
    print(format_table(rows, times))
    print()
    print(format_timing(rows))
    for r in runs:
        if r.solver == "monolithic" and len(r.series.get("t", [])) > 1:
            dts = np.diff(r.series["t"])
            print(f"monolithic {r.mesh.n_cells} cells: dt in [{dts.min():.3g}, {dts.max():.3g}] s, "
                  f"{r.iterations / max(r.steps, 1):.2f} Newton iterations per step, status {r.status}")
    print(f"total {time.perf_counter() - t0:.0f} s")


def observables_mode(scene, ladder, args):
    """Ensembles of seeds, errors of the summary observables, the verdict at equal error."""
    names = tuple(args.observables) if args.observables else ENSEMBLE_OBSERVABLES
    if args.merge:
        records = [rec for path in args.merge for rec in json.loads(Path(path).read_text())["records"]]
        seeds = sorted({r["seed"] for r in records})
        if args.against:
            records = rereference(records, [rec for path in args.against
                                            for rec in json.loads(Path(path).read_text())["records"]], names)
        reference = next((r["solver"] for r in records if r["reference"]), "?")
        refinement = next(((r["cell_factor"], r["tolerance_factor"]) for r in records if r["reference"]), ("?", "?"))
    else:
        first, last = (int(x) for x in args.seeds.split("-")) if args.seeds else (1, args.ensemble)
        seeds = list(range(first, last + 1))
        reference = args.reference
        refinement = tuple(float(x) for x in args.reference_refinement.split(":"))
        solvers = () if args.reference_only else tuple(args.solvers)
        records = compare_ensemble(scene, ladder, solvers, seeds, reference, refinement, names)
        if args.records:
            Path(args.records).parent.mkdir(parents=True, exist_ok=True)
            Path(args.records).write_text(json.dumps({"records": records}, indent=1))
    rows = aggregate_ensemble(records, names)
    print(f"scene {scene.scene.name}, end {scene.time.end:g} s, base cell size {scene.mesh.cell_size:g} um, "
          f"tolerance {scene.time.tolerance:g}; {len(seeds)} seeds {seeds[0]}-{seeds[-1]}; reference: {reference} "
          f"at {refinement[0]}:{refinement[1]}; mean +- 95 % CI over the seeds")
    print(format_ensemble_table(rows, names))
    if {"staggered", "monolithic"} <= {r["solver"] for r in rows}:
        print()
        for cost in ("wall", "cpu"):
            print(f"at equal error, {cost} time:")
            for line in verdict(rows, names, cost=cost)[1]:
                print(line)
    Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
    print(f"figure: {plot_ensemble_work_precision(rows, Path(args.figure), names)}")


if __name__ == "__main__":
    main()
