"""Sparse direct solvers on the project's two matrix kinds: SuperLU orderings against PARDISO.

Run from the repository root with one thread (PARDISO needs ``pip install .[pardiso]``):

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python runs/bench_direct.py [--sizes 0.25 0.125 0.0625]

Matrices (sizes are Gmsh cell sizes in µm: 0.25, 0.125, 0.0625 give 2946, 11.7k, 46.6k cells):
  species     the (n, ψ) pair block of one Cahn–Hilliard species, 2N × 2N with the rows interleaved
              n/ψ per cell: [[V/dt, −M L], [γ L − c V, V/K_r]], L the two-point Laplacian
              (dt = 1 s, M = 3e3 µm²/(MPa s), γ = 0.1 MPa µm², c = 20 MPa, K_r in [0.85, 1])
  mechanics   the pinned mechanics Jacobian at the elastic raft state of runs/bench_mechanics.py
Every row goes through :class:`fipy_rafts.sparse_direct.DirectSolver` (the code path the solvers
use): "first" is the first factorisation of the pattern (ordering / PARDISO analysis included),
"factor" a later factorisation with new values (ordering, or PARDISO's symbolic phase, reused),
"solve" one right-hand side; CPU milliseconds, best of three.  "fill" is nnz(L + U) and
"residual" ‖A x − b‖/‖b‖ without refinement.  SuperLU orderings: COLAMD with partial pivoting,
minimum degree on Aᵀ + A ("mmd") and geometric nested dissection of the cells/points with both
unknowns of a cell/point together ("nd"), the last two in symmetric mode with the diagonal pivot
threshold shown.  PARDISO: "metis" is the DirectSolver default (no weighted matching or scaling: the
analysis depends on the pattern only), "metis+wm" MKL's default weighted matching and scaling
(computed from the first matrix of the pattern, so results depend on the solver's history).
Minimum degree with threshold 0.1 on the species block pivots off the diagonal
and fills in catastrophically (run at the smallest size only).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fipy_rafts.mechanics import MechanicsSolver, pinned  # noqa: E402
from fipy_rafts.mesh import MeshSpec, build_mesh  # noqa: E402
from fipy_rafts.sparse_direct import DirectSolver, pardiso_available  # noqa: E402
from fipy_rafts.viscosity import Newtonian  # noqa: E402
from tests.test_mechanics import raft_spots as spots  # noqa: E402
from tests.test_sparse_direct import pair_block  # noqa: E402


def mechanics_matrix(mesh):
    """(pinned Jacobian, nested-dissection order of the unknowns) at the elastic raft state."""
    xc = mesh.cell_centers
    W = spots(xc[:, 0], xc[:, 1], 2.0)
    Kr = 1.0 - 0.15 * spots(xc[:, 0], xc[:, 1], 1.0).clip(0, 1)
    solver = MechanicsSolver(mesh, shear_modulus=5.0 / 3.0, outer_pressure=0.8, viscosity_law=Newtonian(1e-4),
                             linear_solver="lu")
    state = solver.solve(W, Kr)
    _, Jac, _ = solver.residual(state.state, W, Kr, with_jacobian=True)
    A, _ = pinned(Jac, solver._pins)
    return A, solver._nd_permutation()


def cpu_best(fun, repeats=3):
    best = np.inf
    for _ in range(repeats):
        t0 = time.process_time()
        fun()
        best = min(best, time.process_time() - t0)
    return best


def measure(A, ordering, backend, threshold, matching=False):
    """(first, factor, solve) CPU seconds, fill, residual of one DirectSolver configuration."""
    rng = np.random.default_rng(1)
    b = rng.standard_normal(A.shape[0])
    A2 = A.copy()
    A2.data = A.data * (1.0 + 1e-3 * rng.standard_normal(A.nnz))    # same pattern, new values
    options = dict(backend=backend, diag_pivot_thresh=threshold, refine=0, pardiso_matching=matching)
    first = cpu_best(lambda: DirectSolver(ordering, **options).factorize(A).release(), repeats=1)
    solver = DirectSolver(ordering, **options)
    solver.factorize(A)
    factor = cpu_best(lambda: solver.factorize(A2))
    solve = cpu_best(lambda: solver.solve(b))
    residual = np.linalg.norm(A2 @ solver.solve(b) - b) / np.linalg.norm(b)
    fill = solver.fill
    solver.release()
    return first, factor, solve, fill, residual


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=float, nargs="+", default=[0.25, 0.125, 0.0625])
    ap.add_argument("--kinds", nargs="+", default=["species", "mechanics"], choices=["species", "mechanics"])
    args = ap.parse_args()
    if not pardiso_available():
        print("(pypardiso not installed: SuperLU rows only; pip install .[pardiso])")
    print(f"{'matrix':<10} {'cells':>7} {'n':>7} {'nnz':>8} {'backend':<8} {'ordering':<9} {'thr':>4} "
          f"{'first ms':>9} {'factor ms':>9} {'solve ms':>8} {'fill':>10} {'residual':>9} {'vs best SuperLU':>15}")
    for h in args.sizes:
        mesh = build_mesh(MeshSpec(radius=5.0, cell_size=h))
        for kind in args.kinds:
            A, nd = pair_block(mesh) if kind == "species" else mechanics_matrix(mesh)
            configs = [("superlu", "colamd", 1.0), ("superlu", "mmd", 0.0)]
            if kind == "mechanics" or mesh.n_cells < 5000:
                configs.append(("superlu", "mmd", 0.1))
            configs += [("superlu", "nd", 0.0), ("superlu", "nd", 0.1)]
            if pardiso_available():
                configs += [("pardiso", "metis", 0.0), ("pardiso", "metis+wm", 0.0)]
            rows = []
            for backend, ordering, thr in configs:
                order = nd if ordering == "nd" else ("mmd" if backend == "pardiso" else ordering)  # PARDISO: METIS
                rows.append((backend, ordering, thr, *measure(A, order, backend, thr, ordering == "metis+wm")))
            best = min(r[4] for r in rows if r[0] == "superlu")
            for backend, ordering, thr, first, factor, solve, fill, residual in rows:
                thr_text = f"{thr:.1f}" if backend == "superlu" else "-"
                print(f"{kind:<10} {mesh.n_cells:>7} {A.shape[0]:>7} {A.nnz:>8} {backend:<8} {ordering:<9} "
                      f"{thr_text:>4} {1e3 * first:>9.1f} {1e3 * factor:>9.1f} {1e3 * solve:>8.2f} {fill:>10} "
                      f"{residual:>9.1e} {best / factor:>14.2f}x", flush=True)


if __name__ == "__main__":
    main()
