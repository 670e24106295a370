"""Benchmark of `fipy-rafts sweep`: wall time of a study with 1 and with 2 LocalCluster workers.

Runs the study (default runs/studies/well-mixed-E.toml, 3 runs) into a fresh folder for each worker count,
interleaved (1, 2, 1, 2, ...) so both see the same machine load, and prints per worker count the sweep's
wall time (cluster start and stop included), the sum of the runs' own wall and CPU times, the driver's CPU time,
and the speed-up from 1 to 2 workers (a ratio of mean wall times on one machine).

    OMP_NUM_THREADS=1 python runs/bench_sweep.py                        # tiny study, 2 repetitions
    OMP_NUM_THREADS=1 python runs/bench_sweep.py runs/paper/fig3B-activation-vs-E.toml --repeat 1 \\
        --set time.end='300 s' --set mesh.cell_size='0.5 um'
"""
import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fipy_rafts.study import load_study  # noqa: E402
from fipy_rafts.sweep import run_study  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("study", nargs="?", default=str(Path(__file__).parent / "studies" / "well-mixed-E.toml"))
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--set", dest="overrides", action="append", default=[])
    args = p.parse_args()
    study = load_study(args.study, args.overrides)
    rows = {w: [] for w in args.workers}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeat):
            for w in args.workers:
                out = Path(tmp) / f"w{w}-r{rep}"
                wall0, cpu0 = time.perf_counter(), time.process_time()
                result = run_study(study, out, workers=w, figure=False)
                wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
                runs = sum(r.wall_time_s for r in result.records)
                run_cpu = sum(float(r.summary.get("cpu_time_s", float("nan"))) for r in result.records)
                ok = result.count("completed")
                rows[w].append((wall, runs, cpu, ok, run_cpu))
    n = len(study.runs)
    print(f"study {study.name}: {n} runs, {args.repeat} repetitions, {os.cpu_count()} cores, "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}")
    print(f"{'workers':>7} {'sweep wall [s]':>22} {'mean':>7} {'sum of run walls [s]':>21} "
          f"{'sum of run CPUs [s]':>20} {'driver CPU [s]':>15} {'completed':>9}")
    for w, rs in rows.items():
        walls = " ".join(f"{r[0]:.1f}" for r in rs)
        print(f"{w:>7} {walls:>22} {statistics.mean(r[0] for r in rs):>7.1f} "
              f"{statistics.mean(r[1] for r in rs):>21.1f} {statistics.mean(r[4] for r in rs):>20.1f} "
              f"{statistics.mean(r[2] for r in rs):>15.2f} "
              f"{min(r[3] for r in rs):>6}/{n}")
    if 1 in rows and 2 in rows:
        ratio = statistics.mean(r[0] for r in rows[1]) / statistics.mean(r[0] for r in rows[2])
        print(f"speed-up 1 -> 2 workers (mean sweep wall): {ratio:.2f}x")


if __name__ == "__main__":
    main()
