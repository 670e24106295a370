"""Benchmark of the FV membrane mechanics: a Newton iteration against one factor + solve of its Jacobian.

Run from the repository root with one thread:

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python runs/bench_mechanics.py [--sizes 0.25 0.125 0.0625]
    OMP_NUM_THREADS=1 python runs/bench_mechanics.py --mms-only --sizes 0.5 0.25 0.125 0.0625
    OMP_NUM_THREADS=1 python runs/bench_mechanics.py --hard --sizes 0.5 0.25

(--sizes are Gmsh cell sizes in µm: 0.5, 0.25, 0.125, 0.0625 give ≈ 0.75k, 3k, 12k, 47k cells.)

Cases (E = 5 MPa, p_o = 0.8 MPa, W = four Gaussian rafts of peak 2 MPa, K_r down to 0.85):
  elastic      equilibrium from rest
  visc-100     one backward-Euler step, η = 100 Pa·s (1e-4 MPa·s), dt = 1 s, W raised by 10 %
  strain-4τ0   one step, strain-sensitive η0 = 100 Pa·s, τ = 4 τ0, dt = 1 s
Main table, one row per (code, backend, case): Newton iterations, CPU seconds per Newton iteration,
CPU seconds of one factor + solve of the (pinned, ordered) Jacobian at the solution with the same
backend (PARDISO: numerical phase with the symbolic analysis reused, as inside Newton), and their
ratio (the goal: ≤ 3).  "before" is the mechanics module of revision ``--before`` (loaded from git,
skipped when git or the revision is missing) with its default linear solver (LU below 8000 cells,
GMRES with the compact preconditioner above); "after" is this tree with LU and with GMRES (its
default: the same rule).
The sweep table mimics a coupling loop: solves with W converging geometrically to the target
(u_guess = the previous result), exact Newton against ``jacobian_reuse`` (modified Newton with the
kept factor), converged at every solve or with one correction per solve and the last one converged,
reporting Newton iterations, factorisations and CPU seconds per solve.
``--fe`` adds (``--mms-only`` runs only) the manufactured-solution errors (FV with p_o = 0.5 and 0,
P1 FE on the same triangles with p_o = 0) and the FV observed orders.  ``--hard`` surveys Newton
iteration counts over the hard corners (E 2–13 MPa, p_o 0–1.2 MPa, W peaks 1–3 MPa with W < E,
η 1e-3 … 1e9 Pa·s and strain-sensitive, dt 1e-3 s and 10 s).
"""
from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fipy_rafts.mesh import MeshSpec, build_mesh  # noqa: E402
from fipy_rafts.mechanics import MechanicsSolver, pinned  # noqa: E402
from fipy_rafts.sparse_direct import DirectSolver, pardiso_available  # noqa: E402
from fipy_rafts.viscosity import Newtonian, StrainSensitive  # noqa: E402

#: the mechanics before the fixed-pattern assembly and the DirectSolver (issue 11)
BEFORE_REVISION = "d557484"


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
            solver = MechanicsSolver(mesh, shear_modulus=E / 3.0, outer_pressure=p_o, viscosity_law=None)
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


def load_before(revision):
    """The mechanics code of a git revision as fipy_rafts._mechanics_before (None if unavailable),
    run against this tree's other modules: the files of the package fipy_rafts/mechanics/, or, for
    revisions before that package, the single module mechanics.py of fipy_rafts/."""
    def git(*args):
        return subprocess.run(["git", *args], cwd=REPO, check=True, capture_output=True, text=True).stdout

    try:
        paths = [p for p in git("ls-tree", "--name-only", revision, "fipy_rafts/mechanics/").split()
                 if p.endswith(".py")]
        single = not paths
        if single:
            paths = ["fipy_rafts/" + "mechanics.py"]
        sources = {Path(p).name: git("show", f"{revision}:{p}") for p in paths}
    except (OSError, subprocess.CalledProcessError) as exc:
        print(f"(no 'before' column: cannot read revision {revision}: {exc})")
        return None
    folder = Path(tempfile.mkdtemp(prefix="mechanics-before-"))
    for name, text in sources.items():
        (folder / name).write_text(text)
    name = "fipy_rafts._mechanics_before"
    if single:
        spec = importlib.util.spec_from_file_location(name, folder / "mechanics.py")
    else:
        spec = importlib.util.spec_from_file_location(name, folder / "__init__.py",
                                                      submodule_search_locations=[str(folder)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def cpu_solve(solver, *args, **kwargs):
    """(result, CPU seconds) of solver.solve."""
    t0 = time.process_time()
    res = solver.solve(*args, **kwargs)
    return res, time.process_time() - t0


def factor_solve_cpu(solver, state, W, Kr, dt, F_old, backend, repeats=3):
    """Best CPU seconds of one factorisation + one solve of the pinned Jacobian at ``state``
    (the pattern analysed beforehand: ordering, and PARDISO's symbolic phase, reused)."""
    r, Jac, _ = solver.residual(state, W, Kr, dt, F_old, with_jacobian=True)
    A, _ = pinned(Jac, solver._pins)
    direct = DirectSolver(solver._nd_permutation(), backend=backend, diag_pivot_thresh=0.1, refine=0)
    direct.factorize(A)
    b = r[:A.shape[0]]
    best = np.inf
    for _ in range(repeats):
        t0 = time.process_time()
        direct.factorize(A)
        direct.solve(b)
        best = min(best, time.process_time() - t0)
    direct.release()
    return best


CASES = [("elastic", None, 1.0), ("visc-100", Newtonian(1e-4), 1.1), ("strain-4τ0", StrainSensitive(1e-4, 4 * 17.35), 1.1)]


def run_cases(solver, W, Kr):
    """[(case, result, cpu seconds, (W, dt, F_old))] for the cases, viscous ones from the elastic state."""
    out = []
    elastic, cpu = cpu_solve(solver, W, Kr)
    out.append(("elastic", elastic, cpu, (W, None, None)))
    for name, law, factor in CASES[1:]:
        solver.law = law
        res, cpu = cpu_solve(solver, factor * W, Kr, dt=1.0, u_old=elastic)
        out.append((name, res, cpu, (factor * W, 1.0, elastic.face_F)))
    return out


def sweep_table(mesh, W, Kr, backends, sweeps=6):
    """Coupling-like sequence: W_k = 1.02 W (1 + 0.05 (0.3)^k), k = 0 … sweeps−1, u_guess = the previous
    result, from the state at W.  Strategies: exact Newton to the tolerance each solve; modified Newton
    (jacobian_reuse) to the tolerance; modified Newton with one correction per solve
    (max_iterations=1, require_convergence=False) and the last solve to the tolerance."""
    print(f"\n{'cells':>7} {'backend':<8} {'strategy':<21} {'iterations per solve':<24} {'factorisations':>14} "
          f"{'reused':>6} {'rejected':>8} {'CPU s':>7} {'CPU s/solve':>11} {'last residual':>13}")
    strategies = [("exact", False, False), ("modified", True, False), ("modified-1/sweep", True, True)]
    for backend in backends:
        for name, reuse, partial in strategies:
            solver = MechanicsSolver(mesh, shear_modulus=5.0 / 3.0, outer_pressure=0.8,
                                     viscosity_law=Newtonian(1e-4), direct_backend=backend,
                                     jacobian_reuse=reuse)
            state = solver.solve(W, Kr)            # the last accepted step (also builds the patterns)
            its, facts, reused, rejected, cpu = [], 0, 0, 0, 0.0
            for k in range(sweeps):
                one = partial and k < sweeps - 1
                res, c = cpu_solve(solver, W * (1.0 + 0.05 * 0.3 ** k) * 1.02, Kr, u_guess=state,
                                   max_iterations=1 if one else None, require_convergence=not one)
                state = res
                its.append(res.iterations)
                facts += res.timings["factorizations"]
                reused += res.timings["reused_steps"]
                rejected += res.timings["rejected_reuse"]
                cpu += c
            label = f"{name}({solver.linear_solver})"
            print(f"{mesh.n_cells:>7} {backend:<8} {label:<21} {' '.join(map(str, its)):<24} {facts:>14} "
                  f"{reused:>6} {rejected:>8} {cpu:>7.2f} {cpu / sweeps:>11.3f} {state.residual_history[-1]:>13.2e}",
                  flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=float, nargs="+", default=[0.25, 0.125, 0.0625])
    ap.add_argument("--fe", action="store_true", help="also run the MMS FV vs P1 FE comparison")
    ap.add_argument("--mms-only", action="store_true", help="only the MMS FV vs P1 FE comparison")
    ap.add_argument("--hard", action="store_true",
                    help="only the hard-case survey: Newton iterations over E, p_o, W, η, dt corners")
    ap.add_argument("--before", default=BEFORE_REVISION, help="git revision of the 'before' mechanics ('' skips)")
    ap.add_argument("--no-gmres", action="store_true", help="skip the after(gmres) rows")
    ap.add_argument("--no-sweeps", action="store_true", help="skip the coupling-like sweep table")
    args = ap.parse_args()
    if args.hard:
        hard_survey(args.sizes)
        return
    if args.mms_only:
        mms_table(args.sizes)
        return
    before = load_before(args.before) if args.before else None
    backends = ["superlu"] + (["pardiso"] if pardiso_available() else [])
    print(f"{'cells':>7} {'unknowns':>9} {'code':<12} {'backend':<8} {'case':<11} {'iters':>5} {'CPU s/iter':>10} "
          f"{'wall s/iter':>11} {'factor+solve':>12} {'ratio':>6} {'factorisations':>14} {'rel. residual':>13}")
    meshes = []
    for h in args.sizes:
        mesh = build_mesh(MeshSpec(radius=5.0, cell_size=h))
        meshes.append(mesh)
        xc = mesh.cell_centers
        W = spots(xc[:, 0], xc[:, 1], 2.0)
        Kr = 1.0 - 0.15 * spots(xc[:, 0], xc[:, 1], 1.0).clip(0, 1)
        reference = MechanicsSolver(mesh, shear_modulus=5.0 / 3.0, outer_pressure=0.8, viscosity_law=Newtonian(1e-4),
                                    direct_backend="superlu")
        yardstick = {}
        runs = []
        if before is not None:
            runs.append(("before", "superlu", before.MechanicsSolver(mesh, 5.0 / 3.0, 0.8, Newtonian(1e-4))))
        for linear_solver in ("lu",) if args.no_gmres else ("lu", "gmres"):
            for backend in backends:
                runs.append(("after", backend, MechanicsSolver(mesh, shear_modulus=5.0 / 3.0, outer_pressure=0.8,
                                                               viscosity_law=Newtonian(1e-4),
                                                               direct_backend=backend,
                                                               linear_solver=linear_solver)))
        for code, backend, solver in runs:
            solver.solve(W, Kr)            # warm-up: operators, patterns, orderings
            for name, res, cpu, (Wc, dt, F_old) in run_cases(solver, W, Kr):
                key = (name, backend)
                if key not in yardstick:
                    reference.law = solver.law
                    yardstick[key] = factor_solve_cpu(reference, res.state, Wc, Kr, dt, F_old, backend)
                its = max(res.iterations, 1)
                label = f"{code}({solver.linear_solver})"
                if "factorizations" in res.timings:
                    facts = res.timings["factorizations"]
                else:                     # the before code counts only preconditioner refactorisations
                    facts = (res.iterations if solver.linear_solver == "lu"
                             else res.timings.get("preconditioner_factorisations", 0))
                print(f"{mesh.n_cells:>7} {solver.n_unknowns:>9} {label:<12} {backend:<8} {name:<11} "
                      f"{res.iterations:>5} {cpu / its:>10.3f} {res.seconds / its:>11.3f} {yardstick[key]:>12.3f} "
                      f"{cpu / its / yardstick[key]:>6.2f} {facts:>14} {res.residual_history[-1]:>13.2e}",
                      flush=True)
    if not args.no_sweeps:
        for mesh in meshes:
            xc = mesh.cell_centers
            sweep_table(mesh, spots(xc[:, 0], xc[:, 1], 2.0),
                        1.0 - 0.15 * spots(xc[:, 0], xc[:, 1], 1.0).clip(0, 1), backends)
    if args.fe:
        mms_table(args.sizes)


if __name__ == "__main__":
    main()
