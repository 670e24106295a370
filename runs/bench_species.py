"""Benchmark of the FiPy species solver (not a test): time per step and per sweep, and the split
between coefficient updates (numpy), FiPy matrix preparation and the linear solve (scipy LU).

Setup: the disk R = 5 µm, the "consistent" parameter set, ξ = 0.3 ± 0.01 noise (spinodal side),
ζ = 0.05, φ ≡ 1, α = 2e-3 /s, convex splitting, Δt = 1e-3 s; each step runs a fixed number of
block Gauss–Seidel sweeps (one coupled (n, ψ) solve per species per sweep).

Run::

    OMP_NUM_THREADS=1 python runs/bench_species.py [--sizes 0.25 0.125 0.0625] [--steps 2] [--sweeps 3]

(cell sizes 0.25, 0.125, 0.0625 µm give ≈ 3k, 12k and 48k triangles).  Prints a table.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from fipy_rafts import MeshSpec, build_mesh
from fipy_rafts.scene import Physics
from fipy_rafts.species import SpeciesSolver


def bench(cell_size, steps, sweeps, dt=1e-3, scheme="convex-split"):
    mesh = build_mesh(MeshSpec(radius=5.0, cell_size=cell_size))
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    solver = SpeciesSolver(mesh, Physics(), xi0=0.3 + 0.01 * rng.standard_normal(mesh.n_cells),
                           zeta0=0.05, scheme=scheme)
    build = time.perf_counter() - t0
    solver.solve_step(dt, 2e-3, 1.0, sweeps=1)          # warm-up (first assembly)
    solver.reject()
    totals = {"wall": 0.0, "update_seconds": 0.0, "prepare_seconds": 0.0, "solve_seconds": 0.0}
    n_sweeps = 0
    for _ in range(steps):
        t0 = time.perf_counter()
        info = solver.solve_step(dt, 2e-3, 1.0, sweeps=sweeps)
        solver.accept()
        totals["wall"] += time.perf_counter() - t0
        for key in ("update_seconds", "prepare_seconds", "solve_seconds"):
            totals[key] += info[key]
        n_sweeps += info["sweeps"]
    return mesh.n_cells, build, {k: v for k, v in totals.items()}, steps, n_sweeps


def main(argv=None):
    ap = argparse.ArgumentParser(description="FiPy species solver timings")
    ap.add_argument("--sizes", type=float, nargs="+", default=[0.25, 0.125, 0.0625])
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--sweeps", type=int, default=3)
    args = ap.parse_args(argv)
    print("# species solver: 2 species x (n, psi) coupled FiPy pairs, scipy LU; times in seconds;")
    print("# a sweep = one coupled solve per species (2 LU solves); columns after s/sweep are per sweep")
    print(f"{'cells':>7s} {'build':>7s} {'s/step':>8s} {'s/sweep':>8s} {'update':>8s} "
          f"{'fipy prep':>9s} {'LU solve':>9s} {'prep %':>7s} {'us/cell/sweep':>13s}")
    for h in args.sizes:
        cells, build, t, steps, n_sweeps = bench(h, args.steps, args.sweeps)
        per_sweep = t["wall"] / n_sweeps
        prep = t["prepare_seconds"] / n_sweeps
        solve = t["solve_seconds"] / n_sweeps
        update = t["update_seconds"] / n_sweeps
        print(f"{cells:7d} {build:7.2f} {t['wall'] / steps:8.3f} {per_sweep:8.3f} {update:8.4f} "
              f"{prep:9.3f} {solve:9.3f} {100 * prep / per_sweep:7.1f} {1e6 * per_sweep / cells:13.1f}")


if __name__ == "__main__":
    main()
