"""Benchmark of the FV membrane mechanics: time per solve (elastic, viscous) at ≈3k, 12k, 48k cells.

Run from the repository root with one thread:

    OMP_NUM_THREADS=1 python runs/bench_mechanics.py [--sizes 0.25 0.125 0.0625] [--linear-solver both] [--fe]
    OMP_NUM_THREADS=1 python runs/bench_mechanics.py --mms-only --sizes 0.5 0.25 0.125 0.0625
    OMP_NUM_THREADS=1 python runs/bench_mechanics.py --hard --sizes 0.5 0.25

(--sizes are Gmsh cell sizes in µm: 0.5, 0.25, 0.125, 0.0625 give ≈ 0.75k, 3k, 12k, 47k cells.)

Cases (E = 5 MPa, p_o = 0.8 MPa, W = four Gaussian rafts of peak 2 MPa, K_r down to 0.85):
  elastic      equilibrium from rest
  visc-100     one backward-Euler step, η = 100 Pa·s (1e-4 MPa·s), dt = 1 s, W raised by 10 %
  visc-1e9     one step, η = 1e9 Pa·s (1e3 MPa·s), dt = 1 s
  strain-4τ0   one step, strain-sensitive η0 = 100 Pa·s, τ = 4 τ0, dt = 1 s
Each viscous case also takes a second step ("+1", W raised to 1.2×) from the first.
Prints a table (cells, unknowns, linear solver, case, Newton iterations, seconds, s/iteration, share of
LU factor+solve, GMRES iterations) and the
scaling exponent p of time ∝ cells^p.  ``--fe`` adds (``--mms-only`` runs only) the manufactured-solution
errors (FV with p_o = 0.5 and 0, P1 FE on the same triangles with p_o = 0) and the FV observed orders.
``--hard`` surveys Newton iteration counts over the hard corners (E 2–13 MPa, p_o 0–1.2 MPa, W peaks 1–3 MPa
with W < E, η 1e-3 … 1e9 Pa·s and strain-sensitive, dt 1e-3 s and 10 s).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fipy_rafts.mesh import MeshSpec, build_mesh  # noqa: E402
from fipy_rafts.mechanics import MechanicsSolver  # noqa: E402
from fipy_rafts.viscosity import Newtonian, StrainSensitive  # noqa: E402


def spots(x, y, amplitude):
    centres = [(1.5, 0.5), (-2.0, 1.0), (0.3, -2.2), (3.5, -2.5)]
    return amplitude * sum(np.exp(-((x - a) ** 2 + (y - b) ** 2) / (2 * 0.6 ** 2)) for a, b in centres)


def hard_survey(sizes):
    """Elastic solve from rest, then one step for each (η law, dt), on every hard corner."""
    corners = [(E, p_o, w) for E in (2.0, 5.0, 13.0) for p_o in (0.0, 1.2) for w in (1.0, 1.5, 3.0)
               if w < E]     # W ≳ E = 3G: no stable equilibrium (MechanicsError, see the tests)
    laws = [("1e-3 Pa.s", Newtonian(1e-9)), ("100 Pa.s", Newtonian(1e-4)), ("1e9 Pa.s", Newtonian(1e3)),
            ("strain 4tau0", StrainSensitive(1e-4, 4 * 17.35))]
    print(f"{'cells':>7} {'E':>5} {'p_o':>4} {'W':>4} {'max phi':>8} {'elastic':>7} " +
          " ".join(f"{name + ' dt=' + str(dt):>22}" for name, _ in laws for dt in (1e-3, 10.0)))
    worst = (0, None)
    for h in sizes:
        mesh = build_mesh(MeshSpec(radius=5.0, cell_size=h))
        xc = mesh.cell_centers
        Kr = 1.0 - 0.15 * spots(xc[:, 0], xc[:, 1], 1.0).clip(0, 1)
        for E, p_o, w in corners:
            W = spots(xc[:, 0], xc[:, 1], w)
            solver = MechanicsSolver(mesh, E / 3.0, p_o, None)
            el = solver.solve(W, Kr)
            its = [el.iterations]
            phimax = el.phi.max()
            for _, law in laws:
                solver.law = law
                for dt in (1e-3, 10.0):
                    res = solver.solve(1.1 * W, Kr, dt=dt, u_old=el)
                    its.append(res.iterations)
                    phimax = max(phimax, res.phi.max())
            case = (mesh.n_cells, E, p_o, w)
            if max(its) > worst[0]:
                worst = (max(its), case)
            print(f"{mesh.n_cells:>7} {E:>5.1f} {p_o:>4.1f} {w:>4.1f} {phimax:>8.3f} {its[0]:>7} " +
                  " ".join(f"{i:>22}" for i in its[1:]), flush=True)
    print(f"worst Newton count {worst[0]} at (cells, E, p_o, W peak) = {worst[1]}")


def mms_table(sizes):
    """Manufactured solution: FV errors (p_o = 0.5 and 0), P1 FE error (p_o = 0), FV observed orders."""
    from tests.test_mechanics import fe_mms_error, fv_mms_error
    print(f"{'cells':>7} {'FV err (p_o=0.5)':>17} {'FV err (p_o=0)':>15} {'FE P1 err':>10} {'FV/FE':>6} "
          f"{'FV s':>6} {'FE s':>6} {'FV its':>6} {'FE its':>6}")
    errs, hs = [], []
    for h in sizes:
        mesh = build_mesh(MeshSpec(radius=5.0, cell_size=h))
        e5, _ = fv_mms_error(mesh, 0.5)
        t0 = time.perf_counter()
        e0, res = fv_mms_error(mesh, 0.0)
        tfv = time.perf_counter() - t0
        t0 = time.perf_counter()
        efe, fe_its = fe_mms_error(mesh)
        tfe = time.perf_counter() - t0
        errs.append(e5)
        hs.append(np.sqrt(mesh.area / mesh.n_cells))
        print(f"{mesh.n_cells:>7} {e5:>17.3e} {e0:>15.3e} {efe:>10.3e} {e0 / efe:>6.2f} {tfv:>6.1f} {tfe:>6.1f} "
              f"{res.iterations:>6} {fe_its:>6}", flush=True)
    if len(errs) > 1:
        orders = np.log(np.array(errs[:-1]) / errs[1:]) / np.log(np.array(hs[:-1]) / hs[1:])
        print("FV observed orders (p_o = 0.5):", " ".join(f"{o:.2f}" for o in orders))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=float, nargs="+", default=[0.25, 0.125, 0.0625])
    ap.add_argument("--fe", action="store_true", help="also run the MMS FV vs P1 FE comparison")
    ap.add_argument("--mms-only", action="store_true", help="only the MMS FV vs P1 FE comparison")
    ap.add_argument("--hard", action="store_true",
                    help="only the hard-case survey: Newton iterations over E, p_o, W, η, dt corners")
    ap.add_argument("--ordering", default="nd", choices=["nd", "symmetric", "colamd"])
    ap.add_argument("--linear-solver", default="both", choices=["auto", "lu", "gmres", "both"],
                    help="'both' runs the exact-LU Newton and the compact-preconditioned GMRES Newton")
    args = ap.parse_args()
    if args.hard:
        hard_survey(args.sizes)
        return
    if args.mms_only:
        mms_table(args.sizes)
        return
    rows = []
    solvers = ["lu", "gmres"] if args.linear_solver == "both" else [args.linear_solver]
    print(f"{'cells':>7} {'unknowns':>9} {'solver':<6} {'case':<13} {'iters':>5} {'seconds':>8} {'s/iter':>7} "
          f"{'LU %':>5} {'krylov':>6} {'max phi':>8} {'final rel. residual':>19}")
    for h in args.sizes:
        mesh = build_mesh(MeshSpec(radius=5.0, cell_size=h))
        xc = mesh.cell_centers
        W = spots(xc[:, 0], xc[:, 1], 2.0)
        Kr = 1.0 - 0.15 * spots(xc[:, 0], xc[:, 1], 1.0).clip(0, 1)
        for ls in solvers:
            t0 = time.perf_counter()
            solver = MechanicsSolver(mesh, 5.0 / 3.0, 0.8, Newtonian(1e-4), ordering=args.ordering,
                                     linear_solver=ls)
            setup = time.perf_counter() - t0
            elastic = solver.solve(W, Kr)
            cases = [("elastic", elastic)]
            for name, law in [("visc-100", Newtonian(1e-4)), ("visc-1e9", Newtonian(1e3)),
                              ("strain-4τ0", StrainSensitive(1e-4, 4 * 17.35))]:
                solver.law = law
                cases.append((name, solver.solve(1.1 * W, Kr, dt=1.0, u_old=elastic)))
                # a second step from there (the preconditioner is reused across steps)
                cases.append((name + "+1", solver.solve(1.2 * W, Kr, dt=1.0, u_old=cases[-1][1])))
            for name, res in cases:
                lu = res.timings["factor"] + res.timings["solve"]
                per = res.seconds / max(res.iterations, 1)
                print(f"{mesh.n_cells:>7} {solver.n_unknowns:>9} {solver.linear_solver:<6} {name:<13} "
                      f"{res.iterations:>5} {res.seconds:>8.2f} {per:>7.2f} {100 * lu / res.seconds:>5.0f} "
                      f"{res.timings.get('krylov', 0):>6} {res.phi.max():>8.4f} {res.residual_history[-1]:>19.2e}",
                      flush=True)
                rows.append((mesh.n_cells, f"{solver.linear_solver}:{name}", res.seconds, res.iterations))
            print(f"{'':>7} setup (operators) {setup:.2f} s", flush=True)
    cells = sorted({r[0] for r in rows})
    if len(cells) > 1:
        print("\nscaling exponent p (time per solve ∝ cells^p, finest two meshes):")
        for name in dict.fromkeys(r[1] for r in rows):
            t = {r[0]: r[2] for r in rows if r[1] == name}
            p = np.log(t[cells[-1]] / t[cells[-2]]) / np.log(cells[-1] / cells[-2])
            print(f"  {name:<17} p = {p:.2f}")
    worst = max(rows, key=lambda r: r[3])
    print(f"\nworst Newton count: {worst[3]} ({worst[1]} at {worst[0]} cells)")
    if args.fe:
        mms_table(args.sizes)

if __name__ == "__main__":
    main()
