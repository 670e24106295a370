"""Benchmark of the monolithic baseline's Newton linear solve (and of its assembly).

Builds the bordered Jacobian of one coupled step (spots source, noisy ξ, follower load,
strain-sensitive η) on the default Gmsh disk and factorises/solves it with SuperLU under
several column orderings, pivot thresholds, SymmetricMode, equilibration and dof numberings,
plus the optional solvers that are installed.  Prints one table row per setting: wall time of
factorise + solve (best of ``--repeat``), the relative residual ‖Jx + R‖/‖R‖ and the fill
(nnz(L) + nnz(U)) / nnz(J).

Usage (from the repository root)::

    OMP_NUM_THREADS=1 python runs/bench_baseline.py --cell-size 0.25
    OMP_NUM_THREADS=1 python runs/bench_baseline.py --cell-size 0.1 --only-best

Settings that take longer than ``--skip-after`` seconds on the first try are not repeated.
"""
from __future__ import annotations

import argparse
import itertools
import time

import numpy as np
import scipy.sparse.linalg as spla

from fipy_rafts.baseline import LinearSolver, LinearSolverOptions, MonolithicSolver, available_methods
from fipy_rafts.mesh import MeshSpec, build_mesh
from fipy_rafts.scene import scene_from_dict


def jacobian(cell_size, ordering):
    mesh = build_mesh(MeshSpec(cell_size=cell_size))
    scene = scene_from_dict({"initial": {"noise": 0.02}})
    s = MonolithicSolver(mesh, scene, ordering=ordering)
    a0, a1, a2 = s._bdf(1e-3)
    hist = s._history((a0, a1, a2))
    alpha = s.alpha(1e-3)
    t0 = time.perf_counter()
    R, J = s.assemble(s.U, s.lam, a0, hist, alpha)
    t_jac = time.perf_counter() - t0
    t0 = time.perf_counter()
    s.assemble(s.U, s.lam, a0, hist, alpha, want_jacobian=False)
    t_res = time.perf_counter() - t0
    return mesh, s, R, J, t_jac, t_res


def fill(J, o):
    """(nnz(L) + nnz(U)) / nnz(J) of SuperLU with options o (on the equilibrated matrix)."""
    lin = LinearSolver(o)
    A = J.tocsc()
    if o.equilibrate:
        import scipy.sparse as sp
        r = np.asarray(abs(A).max(axis=1).toarray()).ravel()
        A = sp.diags(1 / r) @ A
        c = np.asarray(abs(A).max(axis=0).toarray()).ravel()
        A = (A @ sp.diags(1 / c)).tocsc()
    lu = spla.splu(A, permc_spec=o.permc_spec, diag_pivot_thresh=o.diag_pivot_thresh,
                   options={"SymmetricMode": o.symmetric_mode})
    del lin
    return (lu.L.nnz + lu.U.nnz) / J.nnz


def time_solve(J, R, o, repeat, skip_after):
    lin = LinearSolver(o)
    best = np.inf
    x = None
    for k in range(repeat):
        t0 = time.perf_counter()
        x = lin.solve(J, -R)
        best = min(best, time.perf_counter() - t0)
        if best > skip_after:
            break
    return best, float(np.linalg.norm(J @ x + R) / np.linalg.norm(R))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cell-size", type=float, default=0.25)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--skip-after", type=float, default=5.0)
    ap.add_argument("--only-best", action="store_true", help="only the default and a few known-good settings")
    args = ap.parse_args(argv)

    rows = []
    for ordering in ("interleaved", "blocked"):
        mesh, s, R, J, t_jac, t_res = jacobian(args.cell_size, ordering)
        if ordering == "interleaved":
            print(f"# mesh: {mesh.n_cells} triangles, {s.n_nodes} nodes, {s.size} unknowns, nnz(J) = {J.nnz}")
            print(f"# assembly: Jacobian + residual {t_jac:.2f} s, residual only {t_res:.3f} s")
            print(f"# optional solvers installed: {', '.join(available_methods())}")
        if args.only_best:
            grid = [LinearSolverOptions(), LinearSolverOptions(permc_spec="COLAMD", diag_pivot_thresh=1.0,
                                                               symmetric_mode=False, equilibrate=False)]
        else:
            grid = [LinearSolverOptions(permc_spec=p, diag_pivot_thresh=t, symmetric_mode=sym, equilibrate=eq)
                    for p, t, sym, eq in itertools.product(("COLAMD", "MMD_ATA", "MMD_AT_PLUS_A"),
                                                           (1.0, 0.1, 0.0), (False, True), (True, False))]
            if ordering == "blocked":
                grid = [g for g in grid if g.equilibrate]
        for o in grid:
            t, rel = time_solve(J, R, o, args.repeat, args.skip_after)
            f = fill(J, o) if t < args.skip_after else float("nan")
            rows.append((ordering, o.method, o.permc_spec, o.diag_pivot_thresh, o.symmetric_mode, o.equilibrate,
                         t, rel, f))
            print(f"{ordering:11s} {o.method:9s} {o.permc_spec:13s} thresh={o.diag_pivot_thresh:<4} "
                  f"sym={o.symmetric_mode!s:5s} equil={o.equilibrate!s:5s} {t:8.3f} s  res={rel:.1e}  "
                  f"fill={f:.1f}", flush=True)
        for method in available_methods():
            if method == "splu":
                continue
            t, rel = time_solve(J, R, LinearSolverOptions(method=method), args.repeat, args.skip_after)
            print(f"{ordering:11s} {method:9s} {'':13s} {'':11s} {'':9s} {'':11s} {t:8.3f} s  res={rel:.1e}")
    best = min(rows, key=lambda r: r[6])
    print("# fastest:", best)


if __name__ == "__main__":
    main()
