"""Benchmark of the species solver (not a test): one sweep of both species against the bare limit.

Setup: the disk R = 5 µm, the "consistent" parameter set, ξ = 0.3 ± 0.01 noise (spinodal side),
ζ = 0.05, φ ≡ 1, α = 2e-3 /s, convex splitting, Δt = 1e-3 s; each step runs a fixed number of
block Gauss–Seidel sweeps (one coupled (n, ψ) solve per species per sweep).

Columns, per sweep of both species (seconds):

* ``fast``: ``SpeciesSolver.solve_step`` with the fixed-pattern assembly (the default), split into
  coefficient updates (numpy), assembly and factor + solve;
* ``fipy``: the same sweep through FiPy's own assembly and its default COLAMD LU (``--fipy``; slow
  above 12k cells, so off by default at 46.6k);
* ``bare``: the bare limit, twice (one per species) a same-size (n, ψ) block assembled with scipy
  from the face–cell incidence (COO → CSC) and factorised + solved once by SuperLU in the best
  ordering measured (nested dissection, diagonal pivots); ``fast/bare`` is the goal ratio (≤ 2).

Run::

    OMP_NUM_THREADS=1 python runs/bench_species.py [--sizes 0.25 0.125 0.0625] [--steps 2] [--sweeps 3] [--fipy]

(cell sizes 0.25, 0.125, 0.0625 µm give 2946, 11.7k and 46.6k triangles).  Prints a table.
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from scipy.sparse.linalg import splu  # noqa: E402

from fipy_rafts import MeshSpec, build_mesh  # noqa: E402
from fipy_rafts.pair_system import PairSystem  # noqa: E402
from fipy_rafts.scene import Physics  # noqa: E402
from fipy_rafts.species import SpeciesSolver  # noqa: E402


def sweep_time(mesh, assembly, steps, sweeps, dt=1e-3):
    rng = np.random.default_rng(0)
    solver = SpeciesSolver(mesh, Physics(), xi0=0.3 + 0.01 * rng.standard_normal(mesh.n_cells),
                           zeta0=0.05, assembly=assembly)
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
    return {k: v / n_sweeps for k, v in totals.items()}


def bare_limit(mesh, repeats=3, dt=1e-3):
    """Seconds for one (n, ψ) block: COO assembly from the face–cell incidence + best SuperLU."""
    system = PairSystem(mesh.fipy)          # only for its ordering and geometry
    n = system.n_cells
    L, R, w, V = system.left, system.right, system.weights, system.volumes
    rng = np.random.default_rng(1)
    cells = np.arange(n)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        mw, gw = 70.0 * w, 0.1 * w
        dm = np.bincount(L, mw, n) + np.bincount(R, mw, n)
        dg = np.bincount(L, gw, n) + np.bincount(R, gw, n)
        rows = np.concatenate([2 * cells, 2 * cells, 2 * L, 2 * R, 2 * cells + 1, 2 * cells + 1, 2 * L + 1, 2 * R + 1])
        cols = np.concatenate([2 * cells, 2 * cells + 1, 2 * R + 1, 2 * L + 1, 2 * cells + 1, 2 * cells, 2 * R, 2 * L])
        vals = np.concatenate([V / dt, dm, -mw, -mw, V, -15 * V * rng.random(n) - dg, gw, gw])
        p = system.iperm
        A = sp.csc_matrix((vals, (p[rows], p[cols])), shape=(2 * n, 2 * n))
        b = rng.standard_normal(2 * n)
        lu = splu(A, permc_spec="NATURAL", diag_pivot_thresh=0.0)
        lu.solve(b)
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=float, nargs="+", default=[0.25, 0.125, 0.0625])
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--sweeps", type=int, default=3)
    ap.add_argument("--fipy", action="store_true", help="also time FiPy's own assembly and LU")
    args = ap.parse_args(argv)
    print("# species sweep (both species) against the bare limit (2 x one (n, psi) block), seconds per sweep")
    print(f"{'cells':>7s} {'fast':>8s} {'update':>8s} {'assembly':>8s} {'LU':>8s} {'bare':>8s} "
          f"{'fast/bare':>9s} {'fipy':>8s} {'fipy/fast':>9s}")
    for h in args.sizes:
        mesh = build_mesh(MeshSpec(radius=5.0, cell_size=h))
        fast = sweep_time(mesh, "fast", args.steps, args.sweeps)
        bare = 2 * bare_limit(mesh)
        fipy = sweep_time(mesh, "fipy", 1, 1)["wall"] if args.fipy else float("nan")
        print(f"{mesh.n_cells:7d} {fast['wall']:8.4f} {fast['update_seconds']:8.4f} {fast['prepare_seconds']:8.4f} "
              f"{fast['solve_seconds']:8.4f} {bare:8.4f} {fast['wall'] / bare:9.2f} {fipy:8.3f} "
              f"{fipy / fast['wall']:9.1f}")


if __name__ == "__main__":
    main()
