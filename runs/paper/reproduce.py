"""Run the paper's studies one after another (resumable), then draw their figures and tables.

    OMP_NUM_THREADS=1 python runs/paper/reproduce.py --workers 2                  # every study, in ORDER
    OMP_NUM_THREADS=1 python runs/paper/reproduce.py --only fig3B fig6 --workers 2
    python runs/paper/reproduce.py --figures-only                                 # redraw from results/

Each study runs with `fipy_rafts.sweep.run_study` into <results>/paper-<figure> (default results/), exactly
as `fipy-rafts sweep runs/paper/<study>.toml --output results/paper-<figure>` does: a completed run is
skipped, an interrupted one resumes from its checkpoint, so running this again continues where it stopped.
Cost at the converged mesh (0.15 um, 8144 cells), measured on 2026-12-24 from an empty results folder
with `/usr/bin/time -v` on 2 otherwise idle workers: 104 runs in 63.6 min wall, 6287 + 1125 s CPU
(Fig. 3B 1358 s, Fig. 6 560 s, Fig. 5B 390 s, Fig. 3A 766 s, Figs 3C-D 222 s, Fig. 7 512 s); every run
had the same steps as the committed one (runs/paper/summaries/), activation within 1e-4 and max phi
within 6e-4 relative.
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: the studies in the order they run: Figs 3B/4 first (the main figure; its runs also serve Figs 3A and
#: 3C-D), then Fig. 6 (its calibrated-p_o runs are Fig. 5B's tau0 runs), Fig. 5B, Fig. 3A, Figs 3C-D, Fig. 7
ORDER = ("fig3B", "fig6", "fig5B", "fig3A", "fig3CD", "fig7")


def study_file(figure: str) -> Path:
    matches = sorted(HERE.glob(f"{figure}-*.toml"))
    if len(matches) != 1:
        raise SystemExit(f"reproduce.py: expected one study file runs/paper/{figure}-*.toml, found {len(matches)}")
    return matches[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", nargs="+", choices=ORDER, help="these studies only (in ORDER)")
    ap.add_argument("--workers", type=int, default=None, help="dask workers (default: the number of cores)")
    ap.add_argument("--results", default="results", help="parent folder of the sweep folders (default results/)")
    ap.add_argument("--figures", default=str(HERE / "figures"), help="folder of the figures and tables")
    ap.add_argument("--figures-only", action="store_true", help="draw from the existing sweep folders only")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MPLBACKEND", "Agg")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s", datefmt="%H:%M:%S")
    from fipy_rafts.study import load_study
    from fipy_rafts.sweep import run_study

    chosen = [f for f in ORDER if not args.only or f in args.only]
    results = Path(args.results)
    if not args.figures_only:
        for figure in chosen:
            t0, c0 = time.perf_counter(), time.process_time()
            result = run_study(load_study(study_file(figure)), results / f"paper-{figure}", workers=args.workers)
            logging.info("%s: %d of %d runs completed, %.0f s wall", figure, result.count("completed"),
                         len(result.records), time.perf_counter() - t0)
    sys.path.insert(0, str(HERE))
    import figures

    folders = [str(results / f"paper-{f}") for f in ORDER if (results / f"paper-{f}" / "summary.csv").is_file()]
    return figures.main(["--model", *folders, "--out", args.figures])


if __name__ == "__main__":
    sys.exit(main())
