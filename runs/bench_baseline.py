"""Benchmark of the monolithic baseline's Newton linear solve and of its assembly.

Default mode: builds the bordered Jacobian of one coupled step (spots source, noisy ξ, follower
load, strain-sensitive η) on the default Gmsh disk and factorises/solves it with SuperLU under
several column orderings, pivot thresholds, SymmetricMode, equilibration and dof numberings,
plus the optional solvers that are installed.  Prints one table row per setting: wall time of
factorise + solve (best of ``--repeat``), the relative residual ‖Jx + R‖/‖R‖ and the fill
(nnz(L) + nnz(U)) / nnz(J).  Columns ``jac`` and ``res`` are the assembly times of the Jacobian
(with the residual) and of the residual alone.  Settings that take longer than ``--skip-after``
seconds on the first try are not repeated.

``--assembly``: assembly against linear solve per Newton iteration, for the coupled step
(model ``full``) and for given species (model ``mechanics``: the mechanics-only system, and
``unknowns="all"``, the six-field system with frozen species rows): best of ``--repeat`` of the
Jacobian assembly (wall and CPU seconds), the residual assembly, factorise + solve, and the ratio
assembly/LU (CPU); then a coupled step's split of ``MonolithicSolver.timing`` (wall) and its CPU time.

Usage (from the repository root)::

    OMP_NUM_THREADS=1 python runs/bench_baseline.py --cell-size 0.25
    OMP_NUM_THREADS=1 python runs/bench_baseline.py --cell-size 0.35 0.25 0.177 0.125 0.095 --only-default
    OMP_NUM_THREADS=1 python runs/bench_baseline.py --assembly --cell-size 0.5 0.25 0.125 --repeat 5
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from fipy_rafts.bdf import bdf_step
from fipy_rafts.baseline import LinearSolver, LinearSolverOptions, MonolithicSolver, available_methods
from fipy_rafts.mesh import MeshSpec, build_mesh
from fipy_rafts.scene import scene_from_dict


def jacobian(cell_size, ordering, rim_gradient="recovered"):
    mesh = build_mesh(MeshSpec(cell_size=cell_size))
    scene = scene_from_dict({"initial": {"noise": 0.02}})
    s = MonolithicSolver(mesh, scene, ordering=ordering, rim_gradient=rim_gradient)
    a0, a1, a2 = s.rate_coefficients(bdf_step(1, 1e-3))
    hist = s._history((a0, a1, a2))
    alpha = s.alpha(1e-3)
    t0 = time.perf_counter()
    R, J = s.assemble(s.U, s.lam, a0, hist, alpha)
    t_jac = time.perf_counter() - t0
    t0 = time.perf_counter()
    s.assemble(s.U, s.lam, a0, hist, alpha, want_jacobian=False)
    t_res = time.perf_counter() - t0
    return mesh, s, R, J, t_jac, t_res


def _best(func, repeat):
    """(best wall, best CPU) seconds of ``repeat`` calls, and the last result."""
    wall = cpu = np.inf
    out = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = func()
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
    return wall, cpu, out


def assembly_table(cell_sizes, repeat):
    print(f"{'triangles':>9s} {'model':13s} {'unknowns':>8s} {'jac wall':>9s} {'jac cpu':>8s} {'res cpu':>8s} "
          f"{'LU wall':>8s} {'LU cpu':>8s} {'jac/LU':>6s}")
    cases = (("full", "auto", {"initial": {"noise": 0.02}}),
             ("mechanics", "auto", {"scene": {"model": "mechanics"}}),
             ("mechanics", "all", {"scene": {"model": "mechanics"}}))
    for cell_size in cell_sizes:
        mesh = build_mesh(MeshSpec(cell_size=cell_size))
        for model, unknowns, settings in cases:
            s = MonolithicSolver(mesh, scene_from_dict(settings), unknowns=unknowns)
            if model == "mechanics":
                s.set_fields(xi=0.1 + 0.05 * np.cos(np.asarray(s.skmesh.p)[0]))
            a0, a1, a2 = s.rate_coefficients(bdf_step(1, 1e-3))
            hist, alpha = s._history((a0, a1, a2)), s.alpha(1e-3)
            jw, jc, (R, J) = _best(lambda: s.assemble(s.U, s.lam, a0, hist, alpha), repeat)
            _, rc, _ = _best(lambda: s.assemble(s.U, s.lam, a0, hist, alpha, want_jacobian=False), repeat)
            lw, lc, _ = _best(lambda: s.linear.solve(J, -R), repeat)
            label = model + ("" if unknowns == "auto" else "/all")
            print(f"{mesh.n_cells:9d} {label:13s} {s.size:8d} {jw:8.4f}s {jc:7.4f}s {rc:7.4f}s {lw:7.4f}s {lc:7.4f}s "
                  f"{jc / lc:6.2f}", flush=True)
        s = MonolithicSolver(mesh, scene_from_dict({"initial": {"noise": 0.02}}))
        s.step(1e-3)                                   # warm-up (cached geometry)
        s.timing = dict.fromkeys(s.timing, 0.0)
        c0 = time.process_time()
        iterations = sum(s.step(1e-3).iterations for _ in range(2))
        parts = "  ".join(f"{k} {v / 2:.3f} s" for k, v in s.timing.items())
        print(f"{mesh.n_cells:9d} coupled step (dt = 1e-3 s, mean of 2 after a warm-up, {iterations / 2:g} Newton "
              f"iterations): wall {parts}; cpu {(time.process_time() - c0) / 2:.3f} s", flush=True)


def settings(full):
    """The compared settings: (dof numbering, LinearSolverOptions)."""
    out = [("interleaved", LinearSolverOptions())]                                  # the default
    out += [("interleaved", LinearSolverOptions(diag_pivot_thresh=t)) for t in (0.0, 1e-2)]
    out += [("interleaved", LinearSolverOptions(pair_rows=False)),
            ("interleaved", LinearSolverOptions(equilibrate=True))]
    out += [("interleaved", LinearSolverOptions(ordering="superlu", permc_spec="COLAMD", diag_pivot_thresh=t))
            for t in (0.0, 1e-3, 0.1, 1.0)]
    out += [("blocked", LinearSolverOptions(ordering="superlu", permc_spec="COLAMD", diag_pivot_thresh=0.0)),
            ("blocked", LinearSolverOptions())]
    if full:
        out += [("interleaved", LinearSolverOptions(ordering="superlu", permc_spec=p, diag_pivot_thresh=t))
                for p in ("MMD_ATA", "MMD_AT_PLUS_A") for t in (0.0, 1.0)]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cell-size", type=float, nargs="+", default=[0.25])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--skip-after", type=float, default=5.0)
    ap.add_argument("--only-default", action="store_true", help="only the default setting (size scans)")
    ap.add_argument("--full", action="store_true", help="also SuperLU's MMD orderings (slow: minutes)")
    ap.add_argument("--assembly", action="store_true", help="assembly against linear solve (module docstring)")
    args = ap.parse_args(argv)
    if args.assembly:
        assembly_table(args.cell_size, args.repeat)
        return
    print(f"# optional solvers installed: {', '.join(available_methods())}")
    print(f"{'triangles':>9s} {'unknowns':>8s} {'numbering':11s} {'setting':44s} {'LU+solve':>9s} "
          f"{'rel.res':>8s} {'fill':>5s} {'jac':>6s} {'res':>6s}")
    for cell_size in args.cell_size:
        cache = {}
        grid = settings(args.full)[:1] if args.only_default else settings(args.full)
        grid += [("interleaved", LinearSolverOptions(method=m)) for m in available_methods() if m != "splu"]
        for numbering, o in grid:
            if numbering not in cache:
                cache[numbering] = jacobian(cell_size, numbering)
            mesh, s, R, J, t_jac, t_res = cache[numbering]
            lin = LinearSolver(o, structure=s.linear_structure)
            best, rel = np.inf, np.nan
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                x = lin.solve(J, -R)
                best = min(best, time.perf_counter() - t0)
                rel = float(np.linalg.norm(J @ x + R) / np.linalg.norm(R))
                if best > args.skip_after:
                    break
            label = (f"{o.method} {o.ordering}" + (f" {o.permc_spec}" if o.ordering == "superlu" else "")
                     + f" thr={o.diag_pivot_thresh:g}" + ("" if o.pair_rows else " unpaired")
                     + (" equil" if o.equilibrate else ""))
            fill_ = getattr(lin, "last_fill", float("nan"))
            print(f"{mesh.n_cells:9d} {s.size:8d} {numbering:11s} {label:44s} {best:8.3f}s {rel:8.1e} "
                  f"{fill_:5.1f} {t_jac:5.2f}s {t_res:5.3f}s", flush=True)


if __name__ == "__main__":
    main()
