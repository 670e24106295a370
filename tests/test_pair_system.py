"""The fast (n, ψ) assembly equals FiPy's assembly of the species terms, for every scheme and option."""
import numpy as np
import pytest
import scipy.sparse as sp

from fipy_rafts import MeshSpec, build_mesh
from fipy_rafts.bdf import bdf_step
from fipy_rafts.pair_system import PairCoefficients, PairSystem
from fipy_rafts.scene import Physics
from fipy_rafts.species import SpeciesSolver


@pytest.fixture(scope="module")
def disk():
    return build_mesh(MeshSpec(radius=2.0, cell_size=0.45))


def _relative(a, b):
    scale = max(np.max(np.abs(b)), 1e-300)
    return np.max(np.abs(a - b)) / scale


CASES = [
    dict(scheme="convex-split"),
    dict(scheme="stabilized"),
    dict(scheme="stabilized", stabilization=2.5),
    dict(scheme="explicit"),
    dict(scheme="convex-split", theta=0.5),
    dict(scheme="convex-split", mobility_law="degenerate"),
    dict(scheme="convex-split", fixed_stress=(0.26, 0.05)),
    dict(scheme="stabilized", mobility_law="degenerate", fixed_stress=(0.3, 0.1), theta=0.5),
    dict(scheme="convex-split", bdf2=True),
    dict(scheme="stabilized", bdf2=True, fixed_stress=(0.26, 0.05)),
    dict(scheme="explicit", bdf2=True, mobility_law="degenerate"),
]


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(f"{k}={v}" for k, v in c.items()))
def test_fast_assembly_equals_fipy(disk, case):
    case = dict(case)
    fixed_stress = case.pop("fixed_stress", None)
    bdf2 = case.pop("bdf2", False)
    rng = np.random.default_rng(3)
    n = disk.n_cells
    xi0 = 0.3 + 0.2 * rng.random(n)
    zeta0 = 0.05 + 0.1 * rng.random(n)
    solver = SpeciesSolver(disk, Physics(), xi0=xi0, zeta0=zeta0, alpha0=1e-2 * rng.random(n), **case)
    if fixed_stress:
        solver.set_fixed_stress(*fixed_stress)
    bdf = None
    dt = 0.37
    if bdf2:
        solver.solve_step(0.5, 2e-2, 1.0 + 0.1 * rng.random(n), sweeps=2)
        solver.accept()
        bdf = bdf_step(2, dt, 0.5)
    # a state away from the accepted one, so that iterate, old state and history all differ
    state = solver.state()
    solver.xi.setValue(np.asarray(solver.xi.value) + 0.05 * rng.standard_normal(n))
    solver.zeta.setValue(np.asarray(solver.zeta.value) + 0.05 * rng.standard_normal(n))
    alpha = 3e-2 * rng.random(n)      # with ζ large enough that r_ξ changes sign from cell to cell
    phi = 1.0 + 0.2 * rng.standard_normal(n)
    systems = solver.fipy_systems(dt, alpha, phi, bdf=bdf)
    assert len(systems) == 2
    for (A_fast, b_fast), (A_fipy, b_fipy) in systems:
        diff = abs(sp.csr_matrix(A_fast) - A_fipy).max()
        assert diff <= 1e-12 * abs(A_fipy).max(), diff
        assert _relative(b_fast, b_fipy) <= 1e-12
    assert state["xi"].shape == (n,)


def test_solve_recovers_a_known_solution_at_every_step_size(disk):
    # the diagonal-pivot LU (plus refinement, plus the pivoting fallback) is exact to round-off from
    # tiny to large steps, where the n-row diagonal V/dt is small against the mobility terms
    system = PairSystem(disk.fipy)
    n = disk.n_cells
    rng = np.random.default_rng(5)
    for dt in (1e-6, 1e-2, 1.0, 100.0):
        c = PairCoefficients(n_diagonal=np.full(n, 1.0 / dt), face_mobility=70.0,
                             psi_diagonal=1.0 + 0.3 * rng.random(n), n_coefficient=15 * rng.random(n) - 0.3,
                             gradient=0.1, rhs_n=np.zeros(n), rhs_psi=np.zeros(n))
        A, _ = system.assemble(c)
        x = rng.standard_normal(2 * n)
        b = A @ x
        n_sol, psi_sol = system.solve(A, b)
        solution = x[system.iperm]          # solve order -> interleaved cell order
        np.testing.assert_allclose(n_sol, solution[0::2], rtol=0, atol=1e-9 * np.abs(x).max())
        np.testing.assert_allclose(psi_sol, solution[1::2], rtol=0, atol=1e-9 * np.abs(x).max())


def test_fast_and_fipy_sweeps_give_the_same_step(disk):
    rng = np.random.default_rng(11)
    n = disk.n_cells
    xi0 = 0.4 + 0.05 * rng.standard_normal(n)
    out = {}
    for assembly in ("fast", "fipy"):
        s = SpeciesSolver(disk, Physics(), xi0=xi0, zeta0=0.05, assembly=assembly)
        info = s.solve_step(1e-3, 1e-2, 1.0, sweeps=20, tolerance=1e-12)
        assert info["converged"]
        out[assembly] = (np.array(s.xi.value), np.array(s.zeta.value))
    np.testing.assert_allclose(out["fast"][0], out["fipy"][0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out["fast"][1], out["fipy"][1], rtol=0, atol=1e-12)


def test_coupled_run_is_unchanged_by_the_fast_assembly():
    # the agreement scene (species + viscous mechanics, fixed steps): the fast path changes the
    # trajectory by round-off only, far below the coupling tolerance
    from pathlib import Path

    from fipy_rafts.scene import load_scene
    from fipy_rafts.simulation import Simulation

    path = Path(__file__).resolve().parents[1] / "runs" / "agreement.toml"
    fields = {}
    for assembly in ("fast", "fipy"):
        scene = load_scene(path, [f"solver.species_assembly='{assembly}'", "time.end=40", "output.figures=false",
                                  "solver.mechanics_newton='exact'",
                                  "output.vtu=false", "mesh.cell_size=0.8",
                                  "output.snapshot_times=[]"])
        sim = Simulation(scene, None)
        sim.initialise()
        sim.evolve()
        fields[assembly] = sim.fields()
    tol = scene.solver.coupling_tolerance
    for name in ("xi", "zeta", "phi"):
        assert np.max(np.abs(fields["fast"][name] - fields["fipy"][name])) < 1e-3 * tol


def test_kept_factor_solves_a_nearby_system_or_factorises(disk):
    # solve_from: a kept factor answers a system with nearby diagonals by corrections (to 1e-3 of the
    # start's residual), a far one (another step size) is factorised; drop_kept forgets the factor
    from fipy_rafts.pair_system import KEPT_RESIDUAL
    system = PairSystem(disk.fipy)
    n = disk.n_cells
    rng = np.random.default_rng(7)

    def matrix(curvature, dt=1e-2):
        c = PairCoefficients(n_diagonal=np.full(n, 1.0 / dt), face_mobility=70.0, psi_diagonal=np.ones(n),
                             n_coefficient=curvature, gradient=0.1, rhs_n=np.zeros(n), rhs_psi=np.zeros(n))
        return system.assemble(c)[0]

    k0 = 15 * rng.random(n)
    x = rng.standard_normal(2 * n)
    A0 = matrix(k0)
    system.solve_from(A0, A0 @ x, np.zeros(n), np.zeros(n), "xi")
    assert system.kept_stats == {"kept": 0, "factorized": 1, "corrections": 0}
    A1 = matrix(k0 * (1 + 0.01 * rng.random(n)))          # the next sweep: diagonals moved by 1 %
    b1 = A1 @ x
    start = x[system.iperm] + 1e-2 * rng.standard_normal(2 * n)
    n1, psi1 = system.solve_from(A1, b1, start[0::2], start[1::2], "xi")
    assert system.kept_stats["kept"] == 1 and system.kept_stats["factorized"] == 1
    y = np.empty(2 * n)
    y[0::2], y[1::2] = n1, psi1
    r0 = np.max(np.abs(b1 - A1 @ start[system.perm]))
    assert np.max(np.abs(b1 - A1 @ y[system.perm])) <= KEPT_RESIDUAL * r0
    A2 = matrix(k0, dt=1e-4)                                 # far: factorised, exact to round-off
    n2, _ = system.solve_from(A2, A2 @ x, n1, psi1, "xi")
    assert system.kept_stats["factorized"] == 2
    np.testing.assert_allclose(n2, x[system.iperm][0::2], rtol=0, atol=1e-9 * np.abs(x).max())
    system.drop_kept("xi")
    system.solve_from(A2, A2 @ x, n2, n2, "xi")
    assert system.kept_stats["factorized"] == 3
