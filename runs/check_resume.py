"""Resumed against uninterrupted: how far a run interrupted by SIGINT and resumed with --restart drifts.

Runs the scene of tests/test_resume.py (79 cells, BDF2, viscous mechanics, anderson-reuse) without
interruption, then again with a real SIGINT right after the 5th accepted step and a restart, for each
mechanics Newton variant, and prints per variant: rows compared, rows that differ (any column but
wall_time), the largest relative difference of the observables (time-series columns of the fields) and
the largest difference of the Newton iteration count of a step.

Run::

    OMP_NUM_THREADS=1 python runs/check_resume.py
"""
from __future__ import annotations

import signal
import sys
import tempfile
from pathlib import Path

import numpy as np

from fipy_rafts.interrupts import Interrupted
from fipy_rafts.observables import TIME_SERIES_COLUMNS
from fipy_rafts.output import read_timeseries
from fipy_rafts.scene import load_scene
from fipy_rafts.simulation import run_scene
from fipy_rafts.staggered import StaggeredStepper

TESTS = Path(__file__).resolve().parents[1] / "tests"


def scene_text(newton: str) -> str:
    text = (TESTS / "test_resume.py").read_text().split('SCENE = """')[1].split('"""')[0]
    return text.replace('mechanics_newton = "exact"', f'mechanics_newton = "{newton}"')


def interrupted_run(path: Path, folder: Path, after_accept: int):
    original = StaggeredStepper.accept
    count = [0]

    def accept(self, *args, **kwargs):
        result = original(self, *args, **kwargs)
        count[0] += 1
        if count[0] == after_accept:
            signal.raise_signal(signal.SIGINT)
        return result

    StaggeredStepper.accept = accept
    try:
        run_scene(load_scene(path), folder)
    except Interrupted:
        pass
    finally:
        StaggeredStepper.accept = original
    run_scene(load_scene(path), folder, restart=True)


def main():
    print(f"{'newton':9s} {'rows':>5s} {'differ':>6s} {'max rel. difference':>20s}  {'column':14s} "
          f"{'Newton its':>8s}")
    for newton in ("exact", "modified"):
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            path = tmp / "scene.toml"
            path.write_text(scene_text(newton))
            run_scene(load_scene(path), tmp / "uninterrupted")
            interrupted_run(path, tmp / "resumed", after_accept=5)
            a = read_timeseries(tmp / "uninterrupted" / "timeseries.csv")
            b = read_timeseries(tmp / "resumed" / "timeseries.csv")
        if len(a["t"]) != len(b["t"]):
            print(f"{newton:9s} rows differ in number: {len(a['t'])} against {len(b['t'])}")
            continue
        differ = int(np.sum(np.any([a[c] != b[c] for c in a if c != "wall_time"], axis=0)))
        rel = {c: np.max(np.abs(a[c] - b[c]) / np.maximum(np.abs(a[c]), 1e-300)) for c in TIME_SERIES_COLUMNS}
        worst = max(rel, key=rel.get)
        newton_its = int(np.max(np.abs(a["mechanics_iterations"] - b["mechanics_iterations"])))
        print(f"{newton:9s} {len(a['t']):5d} {differ:6d} {rel[worst]:20.3g}  {worst:14s} {newton_its:8d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
