"""Tests of the sparse direct-solver interface (fipy_rafts.sparse_direct).

Every backend and ordering against a dense solve, on a random nonsymmetric matrix and on a
species-type (n, ψ) pair block; reuse of the pattern analysis; failure paths.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from fipy_rafts import sparse_direct
from fipy_rafts.mesh import MeshSpec, build_mesh
from fipy_rafts.fv_operators import fv_geometry, nested_dissection_order
from fipy_rafts.sparse_direct import DirectSolver, DirectSolverError, pardiso_available

BACKENDS = ["superlu"] + (["pardiso"] if pardiso_available() else [])


def random_matrix(n=200, seed=1):
    A = sp.random(n, n, density=0.03, random_state=seed) + sp.diags(3.0 + np.arange(n) % 5)
    return sp.csc_matrix(A)


def pair_block(mesh, dt=1.0, M=3e3, gamma=0.1, c=20.0):
    """[[V/dt, −M L], [γ L − c V, V/K_r]] with rows interleaved n/ψ per cell (L the two-point Laplacian)."""
    g = fv_geometry(mesh.fipy)
    P, Q = g.face_cells
    inner = Q >= 0
    T = g.face_areas[inner] / np.linalg.norm(g.cell_centers[Q[inner]] - g.cell_centers[P[inner]], axis=1)
    nc = g.n_cells
    p, q = P[inner], Q[inner]
    Lap = sp.csr_matrix((np.concatenate([T, T, -T, -T]), (np.concatenate([p, q, p, q]), np.concatenate([q, p, p, q]))),
                        shape=(nc, nc))
    V = sp.diags(g.cell_areas)
    Kr = 1.0 - 0.15 * np.random.default_rng(0).random(nc)
    A = sp.bmat([[V / dt, -M * Lap], [gamma * Lap - c * V, sp.diags(g.cell_areas / Kr)]]).tocsr()
    inter = np.stack([np.arange(nc), nc + np.arange(nc)], axis=1).ravel()
    order = nested_dissection_order(g.cell_centers, abs(Lap) + sp.identity(nc))
    return A[inter][:, inter].tocsc(), np.stack([2 * order, 2 * order + 1], axis=1).ravel()


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("ordering", ["mmd", "colamd", "natural", "array", "callable", "superlu:COLAMD",
                                      "superlu:MMD_AT_PLUS_A"])
@pytest.mark.parametrize("fmt", ["csc", "csr"])
def test_solves_random_matrix(backend, ordering, fmt):
    A = random_matrix()
    n = A.shape[0]
    perm = np.random.default_rng(2).permutation(n)
    order = {"array": perm, "callable": lambda _: perm}.get(ordering, ordering)
    solver = DirectSolver(order, backend=backend, refine=1).factorize(A.asformat(fmt))
    rng = np.random.default_rng(3)
    b = rng.standard_normal(n)
    B = rng.standard_normal((n, 4))
    dense = A.toarray()
    np.testing.assert_allclose(solver.solve(b), np.linalg.solve(dense, b), rtol=1e-10, atol=1e-12)
    # several columns at once (column-major for PARDISO, any layout in)
    np.testing.assert_allclose(solver.solve(B), np.linalg.solve(dense, B), rtol=1e-10, atol=1e-12)
    assert solver.stats["analyses"] == 1 and solver.stats["factorizations"] == 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_pattern_analysis_reused_until_the_pattern_changes(backend):
    A = random_matrix()
    solver = DirectSolver("mmd", backend=backend)
    solver.factorize(A)
    rng = np.random.default_rng(4)
    b = rng.standard_normal(A.shape[0])
    A2 = A.copy()
    A2.data = A2.data * (1.0 + 0.1 * rng.standard_normal(A2.nnz))
    solver.factorize(A2)
    assert solver.stats["analyses"] == 1 and solver.stats["factorizations"] == 2
    np.testing.assert_allclose(A2 @ solver.solve(b), b, rtol=1e-10, atol=1e-10)
    A3 = random_matrix(seed=7)              # another pattern: analysed again
    solver.factorize(A3)
    assert solver.stats["analyses"] == 2
    np.testing.assert_allclose(A3 @ solver.solve(b), b, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("backend", BACKENDS)
def test_species_pair_block(backend):
    """The interleaved (n, ψ) block of a Cahn–Hilliard pair with the cell nested-dissection order."""
    mesh = build_mesh(MeshSpec(radius=5.0, cell_size=1.0))
    A, order = pair_block(mesh)
    b = np.random.default_rng(5).standard_normal(A.shape[0])
    for ordering in (order, "mmd"):
        solver = DirectSolver(ordering, backend=backend, diag_pivot_thresh=0.1).factorize(A)
        x = solver.solve(b)
        assert np.linalg.norm(A @ x - b) <= 1e-10 * np.linalg.norm(b)


@pytest.mark.parametrize("ordering, spec", [("natural", "NATURAL"), ("superlu:COLAMD", "COLAMD"),
                                           ("superlu:MMD_AT_PLUS_A", "MMD_AT_PLUS_A")])
@pytest.mark.parametrize("symmetric", [True, False])
def test_superlu_with_explicit_mode_is_splu_with_those_options(ordering, spec, symmetric):
    """With ``symmetric_mode`` given, "natural" and "superlu:SPEC" factorise as scipy's splu with that
    permc_spec, threshold and mode, bit for bit (the baseline's LinearSolver relies on it)."""
    A = random_matrix()
    b = np.random.default_rng(6).standard_normal(A.shape[0])
    solver = DirectSolver(ordering, backend="superlu", diag_pivot_thresh=1e-3, symmetric_mode=symmetric, refine=0)
    x = solver.factorize(A).solve(b)
    ref = spla.splu(A, permc_spec=spec, diag_pivot_thresh=1e-3, options=dict(SymmetricMode=symmetric)).solve(b)
    assert np.array_equal(x, ref)


def test_singular_matrix_raises():
    A = random_matrix().tolil()
    A[:, 5] = 0.0
    with pytest.raises(DirectSolverError):
        DirectSolver("mmd", backend="superlu").factorize(sp.csc_matrix(A))


@pytest.mark.parametrize("backend", BACKENDS)
def test_non_finite_solution_raises(backend):
    A = random_matrix()
    A.data[0] = np.nan
    with pytest.raises(DirectSolverError):
        DirectSolver("mmd", backend=backend).factorize(A).solve(np.ones(A.shape[0]))


def test_bad_input_raises(monkeypatch):
    with pytest.raises(DirectSolverError):
        DirectSolver(backend="superlu").solve(np.ones(3))
    with pytest.raises(ValueError):
        DirectSolver(np.array([0, 0, 1]), backend="superlu").factorize(sp.identity(3, format="csc"))
    with pytest.raises(ValueError):
        DirectSolver("metis")
    with pytest.raises(ValueError):
        DirectSolver("superlu:METIS")
    with pytest.raises(ValueError):
        DirectSolver(backend="mumps")
    with pytest.raises(ValueError):
        DirectSolver(backend="superlu").factorize(sp.csc_matrix(np.ones((2, 3))))
    monkeypatch.setattr(sparse_direct, "_pypardiso", None)
    with pytest.raises(ValueError):
        DirectSolver(backend="pardiso")
    assert DirectSolver(backend="auto").backend == "superlu"


@pytest.mark.parametrize("backend", BACKENDS)
def test_solution_does_not_depend_on_the_solver_history(backend):
    """Equal matrices give bitwise equal solutions whatever was factorised before on the same
    pattern (a restarted run must repeat an uninterrupted one exactly)."""
    A = random_matrix()
    rng = np.random.default_rng(6)
    A2 = A.copy()
    A2.data = A.data * (1.0 + 0.3 * rng.standard_normal(A.nnz))
    b = rng.standard_normal(A.shape[0])
    warm = DirectSolver("mmd", backend=backend).factorize(A).factorize(A2)
    cold = DirectSolver("mmd", backend=backend).factorize(A2)
    assert np.array_equal(warm.solve(b), cold.solve(b))


@pytest.mark.skipif(not pardiso_available(), reason="PARDISO (optional) not installed")
def test_a_new_pardiso_factorisation_does_not_search_the_disk_for_mkl(monkeypatch):
    """pypardiso searches the environment's library folders for MKL (glob over lib*/**) each time a
    solver is made unless PYPARDISO_MKL_RT names the library: four solvers a run, 0.1-0.6 s each."""
    import glob
    calls = []
    real = glob.glob
    monkeypatch.setattr(glob, "glob", lambda *a, **k: calls.append(a) or real(*a, **k))
    A = sp.random(40, 40, density=0.2, random_state=1, format="csr") + 10 * sp.eye(40, format="csr")
    x = DirectSolver(backend="pardiso").factorize(A.tocsr()).solve(np.ones(40))
    np.testing.assert_allclose(A @ x, np.ones(40), rtol=1e-10)
    assert calls == []
