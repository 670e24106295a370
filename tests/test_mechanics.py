"""Tests of the finite-volume membrane mechanics (fipy_rafts.mechanics).

Exact checks (model guide §9): homogeneous follower-traction state, homogeneous
Kelvin–Voigt creep against the well-mixed ODE; a finite-strain manufactured
solution on three Gmsh disks (observed order) and against P1 finite elements
(scikit-fem) on the same triangles; Jacobian against finite differences; the
hard parameter corners with the Newton iteration counts.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg  # noqa: F401  (sp.linalg.norm)

from fipy_rafts.mesh import MeshSpec, build_mesh
from fipy_rafts.constitutive import nominal_stress, nominal_stress_and_tangent
from fipy_rafts.homogeneous import creep_rate, homogeneous_J0
from fipy_rafts.mechanics import MechanicsError, MechanicsSolver
from fipy_rafts.sparse_direct import pardiso_available
from fipy_rafts.viscosity import Newtonian, StrainSensitive

RADIUS = 5.0


@pytest.fixture(scope="module")
def mesh_coarse():
    return build_mesh(MeshSpec(radius=RADIUS, cell_size=0.5))


@pytest.fixture(scope="module")
def mesh_3k():
    return build_mesh(MeshSpec(radius=RADIUS, cell_size=0.25))


# --------------------------------------------------------------------------- manufactured solution

def mms_displacement(x, y):
    """Smooth, non-uniform, finite-strain field (|F0 − I| up to ≈ 0.3), odd/even so that
    its mean and mean rotation vanish (the solver's constraints)."""
    a, b = 0.30, 0.25
    ux = a * np.sin(np.pi * x / RADIUS) * (1 + 0.5 * np.cos(np.pi * y / RADIUS)) + 0.15 * x * y ** 2 / RADIUS ** 2
    uy = b * np.sin(0.8 * np.pi * y / RADIUS) * (1 + 0.4 * np.cos(np.pi * x / RADIUS)) + 0.1 * y * x ** 2 / RADIUS ** 2
    return np.stack([ux, uy], axis=-1)


def mms_gradient(x, y):
    """∇u of :func:`mms_displacement`, shape (..., 2, 2), [i, j] = ∂u_i/∂x_j."""
    a, b = 0.30, 0.25
    k = np.pi / RADIUS
    g = np.empty(np.shape(x) + (2, 2))
    g[..., 0, 0] = a * k * np.cos(k * x) * (1 + 0.5 * np.cos(k * y)) + 0.15 * y ** 2 / RADIUS ** 2
    g[..., 0, 1] = -a * np.sin(k * x) * 0.5 * k * np.sin(k * y) + 0.3 * x * y / RADIUS ** 2
    g[..., 1, 0] = -b * np.sin(0.8 * k * y) * 0.4 * k * np.sin(k * x) + 0.2 * y * x / RADIUS ** 2
    g[..., 1, 1] = b * 0.8 * k * np.cos(0.8 * k * y) * (1 + 0.4 * np.cos(k * x)) + 0.1 * x ** 2 / RADIUS ** 2
    return g


def mms_Kr(x, y):
    return 1.0 - 0.2 * np.exp(-((x - 1.0) ** 2 + (y + 0.5) ** 2) / 4.0)


def mms_W(x, y):
    return 1.0 * np.exp(-((x + 1.5) ** 2 + (y - 1.0) ** 2) / 3.0)


MMS_G = 5.0 / 3.0


def mms_flux(x, y):
    """K_r P0(F_exact) at points, shape (..., 2, 2)."""
    F = np.eye(2) + mms_gradient(x, y)
    return mms_Kr(x, y)[..., None, None] * nominal_stress(F, MMS_G, mms_W(x, y))


def mms_body_force(x, y, delta=1e-3):
    """b = −∇·(K_r P0(F_exact)), 4th-order central differences of the exact flux."""
    def d(fun_shift):
        return (-fun_shift(2) + 8 * fun_shift(1) - 8 * fun_shift(-1) + fun_shift(-2)) / (12 * delta)
    dPx = d(lambda s: mms_flux(x + s * delta, y))[..., :, 0]
    dPy = d(lambda s: mms_flux(x, y + s * delta))[..., :, 1]
    return -(dPx + dPy)


def mms_rim_traction(solver, p_o):
    """Dead traction t_extra so that the exact field satisfies the rim condition with follower p_o."""
    geo = solver.geo
    xb = geo.face_centers[geo.boundary_face_ids]
    N = solver.rim_normals
    P = mms_flux(xb[:, 0], xb[:, 1])
    F = np.eye(2) + mms_gradient(xb[:, 0], xb[:, 1])
    J = np.linalg.det(F)
    uR = np.einsum("bi,bi->b", mms_displacement(xb[:, 0], xb[:, 1]), N)
    T = p_o * (1 + uR / solver.rim_radius) / J
    return np.einsum("bij,bj->bi", P, N) - T[:, None] * N


def fv_mms_error(mesh, p_o=0.5):
    """Relative cell-centroid L2 error of u for the manufactured problem; returns (error, result)."""
    xc = mesh.cell_centers
    solver = MechanicsSolver(mesh, shear_modulus=MMS_G, outer_pressure=p_o, viscosity_law=None,
                             body_force=mms_body_force(xc[:, 0], xc[:, 1]))
    solver.boundary_traction = mms_rim_traction(solver, p_o)
    res = solver.solve(mms_W(xc[:, 0], xc[:, 1]), mms_Kr(xc[:, 0], xc[:, 1]))
    exact = mms_displacement(xc[:, 0], xc[:, 1])
    A = mesh.cell_areas
    err = np.sqrt(np.sum(A[:, None] * (res.u - exact) ** 2) / np.sum(A[:, None] * exact ** 2))
    return err, res


def fe_mms_error(mesh, tol=1e-10):
    """P1 finite elements (scikit-fem) on the same triangles, same problem with p_o = 0.

    Newton on ∫ K_r P0(∇u_h) : ∇v − ∫ b·v − ∫_∂ t·v = 0 with the consistent
    tangent, rigid modes removed by the same Lagrange constraints (∫u = 0,
    ∫ x × u = 0) through the solver's bordered LU.  Returns the relative L2 error.
    """
    import skfem
    from skfem.helpers import dot
    from fipy_rafts.mechanics import _BorderedLU, pinned
    from fipy_rafts.sparse_direct import DirectSolver

    m = skfem.MeshTri(mesh.vertices.T.copy(), mesh.triangles.T.copy())
    e = skfem.ElementVector(skfem.ElementTriP1())
    basis = skfem.Basis(m, e, intorder=4)
    fbasis = skfem.FacetBasis(m, e, intorder=4)

    def grads(w):
        g = np.moveaxis(np.asarray(w["uh"].grad), (0, 1), (-2, -1))
        return g

    @skfem.LinearForm
    def residual(v, w):
        x, y = w.x
        F = np.eye(2) + grads(w)
        P = mms_Kr(x, y)[..., None, None] * nominal_stress(F, MMS_G, mms_W(x, y))
        P = np.moveaxis(P, (-2, -1), (0, 1))
        b = np.moveaxis(mms_body_force(x, y), -1, 0)
        return np.einsum("ij...,ij...->...", P, v.grad) - dot(b, v)

    @skfem.BilinearForm
    def tangent(u, v, w):
        x, y = w.x
        F = np.eye(2) + grads(w)
        _, A, _, _ = nominal_stress_and_tangent(F, MMS_G, mms_W(x, y))
        A = mms_Kr(x, y)[..., None, None, None, None] * A
        A = np.moveaxis(A, (-4, -3, -2, -1), (0, 1, 2, 3))
        return np.einsum("ijkl...,kl...,ij...->...", A, u.grad, v.grad)

    @skfem.LinearForm
    def traction(v, w):
        x, y = w.x
        P = np.moveaxis(mms_flux(x, y), (-2, -1), (0, 1))
        t = np.einsum("ij...,j...->i...", P, w.n)
        return dot(t, v)

    @skfem.LinearForm
    def cons_x(v, w):
        return v[0]

    @skfem.LinearForm
    def cons_y(v, w):
        return v[1]

    @skfem.LinearForm
    def cons_rot(v, w):
        x, y = w.x
        return (x * v[1] - y * v[0]) / RADIUS

    area = np.pi * RADIUS ** 2
    C = np.stack([cons_x.assemble(basis), cons_y.assemble(basis), cons_rot.assemble(basis)]) / area
    C = MMS_G * len(mesh.triangles) * C
    import scipy.sparse as sp
    Cs = sp.csr_matrix(C)
    t_ext = traction.assemble(fbasis)
    dofs = basis.nodal_dofs
    origin = int(np.argmin(np.linalg.norm(mesh.vertices, axis=1)))
    half = int(np.argmin(np.linalg.norm(mesh.vertices - [0.5 * RADIUS, 0.0], axis=1)))
    pins = np.array([dofs[0, origin], dofs[1, origin], dofs[1, half]])
    uh = np.zeros(basis.N)
    lam = np.zeros(3)
    scale = np.linalg.norm(t_ext)
    for it in range(20):
        w = basis.interpolate(uh)
        r = residual.assemble(basis, uh=w) - t_ext + Cs.T @ lam
        rc = Cs @ uh
        if np.sqrt(np.linalg.norm(r) ** 2 + np.linalg.norm(rc) ** 2) <= tol * scale:
            break
        K = tangent.assemble(basis, uh=w).tocsc()
        A, sigma = pinned(K, pins)
        step = _BorderedLU(A, sigma, Cs, pins, DirectSolver("mmd", diag_pivot_thresh=0.1)).solve(
            -np.concatenate([r, rc]))
        uh += step[:-3]
        lam += step[-3:]
    else:
        raise RuntimeError("FE Newton did not converge")

    @skfem.Functional
    def err2(w):
        x, y = w.x
        ex = np.moveaxis(mms_displacement(x, y), -1, 0)
        return dot(w["uh"] - ex, w["uh"] - ex)

    @skfem.Functional
    def ref2(w):
        x, y = w.x
        ex = np.moveaxis(mms_displacement(x, y), -1, 0)
        return dot(ex, ex)

    w = basis.interpolate(uh)
    return float(np.sqrt(err2.assemble(basis, uh=w) / ref2.assemble(basis, uh=w))), it


def raft_spots(x, y, amplitude):
    """Four Gaussian 'rafts' (σ = 0.6 µm) of peak ``amplitude``: a heterogeneous W field."""
    centres = [(1.5, 0.5), (-2.0, 1.0), (0.3, -2.2), (3.5, -2.5)]
    return amplitude * sum(np.exp(-((x - a) ** 2 + (y - b) ** 2) / (2 * 0.6 ** 2)) for a, b in centres)


# --------------------------------------------------------------------------- constitutive law and Jacobian

def test_tangent_matches_finite_differences():
    """∂P0/∂F (elastic + W + viscous + strain-sensitive η) against central differences."""
    rng = np.random.default_rng(1)
    F = np.eye(2) + 0.25 * rng.standard_normal((6, 2, 2))
    F_old = F - 0.05 * rng.standard_normal((6, 2, 2))
    W = rng.uniform(0, 2, 6)
    law = StrainSensitive(eta0=0.3, tau=17.35)
    dt = 0.7
    P, A, eta, trC = nominal_stress_and_tangent(F, 1.3, W, law, F_old, dt)
    assert np.allclose(eta, law.value(trC))
    np.testing.assert_allclose(P, nominal_stress(F, 1.3, W, eta, F_old, dt), rtol=1e-13, atol=1e-13)
    h = 1e-6
    for k in range(2):
        for l in range(2):
            dF = np.zeros((2, 2))
            dF[k, l] = h
            Pp = nominal_stress_and_tangent(F + dF, 1.3, W, law, F_old, dt)[0]
            Pm = nominal_stress_and_tangent(F - dF, 1.3, W, law, F_old, dt)[0]
            np.testing.assert_allclose(A[..., k, l], (Pp - Pm) / (2 * h), rtol=1e-6, atol=1e-6)


def test_discrete_jacobian_matches_finite_differences(mesh_coarse):
    """The assembled Jacobian (face gradients, follower traction, viscous term) against FD of the residual."""
    xc = mesh_coarse.cell_centers
    solver = MechanicsSolver(mesh_coarse, shear_modulus=1.5, outer_pressure=0.9,
                             viscosity_law=StrainSensitive(eta0=0.05))
    W = raft_spots(xc[:, 0], xc[:, 1], 1.5)
    Kr = 1.0 - 0.1 * raft_spots(xc[:, 0], xc[:, 1], 1.0).clip(0, 1)
    rng = np.random.default_rng(2)
    x_old = np.zeros(solver.n_unknowns)
    pts = solver.geo.point_coordinates
    npt = solver.geo.n_points
    x_old[:npt] = 0.05 * pts[:, 0] + 0.02 * np.sin(pts[:, 1])
    x_old[npt:2 * npt] = 0.03 * pts[:, 1] ** 2 / RADIUS
    x = x_old + 0.01 * rng.standard_normal(solver.n_unknowns)
    F_old = solver.face_F(x_old)
    r, Jac, _ = solver.residual(x, W, Kr, 0.2, F_old, with_jacobian=True)
    n = Jac.shape[0]
    v = rng.standard_normal(n)
    h = 1e-6
    rp, _, _ = solver.residual(np.concatenate([x[:n] + h * v, x[n:]]), W, Kr, 0.2, F_old)
    rm, _, _ = solver.residual(np.concatenate([x[:n] - h * v, x[n:]]), W, Kr, 0.2, F_old)
    fd = (rp - rm)[:n] / (2 * h)
    assert np.linalg.norm(Jac @ v - fd) <= 1e-6 * np.linalg.norm(fd)


def reference_tangent(F, G, W, law, F_old, dt):
    """P0 and ∂P0/∂F with the viscous tangent summed entry by entry over (k, l) (a plain reference)."""
    P, A, eta, trC = nominal_stress_and_tangent(F, G, W, law, None, None)     # elastic part, η
    if dt is None:
        return P, A
    J = np.linalg.det(F)
    Finv = np.linalg.inv(F)
    FinvT = np.swapaxes(Finv, -1, -2)
    L = np.matmul((F - F_old) / dt, Finv)
    M = 0.5 * (L + np.swapaxes(L, -1, -2)) + np.trace(L, axis1=-2, axis2=-1)[..., None, None] * np.eye(2)
    MFt = np.matmul(M, FinvT)
    P = P + 2.0 * eta[..., None, None] * MFt
    deta = law.derivative(trC) * np.ones_like(J)
    dtrC = 2.0 * F - 2.0 * J[..., None, None] ** -2 * FinvT          # ∂(|F|² + J⁻²)/∂F
    A = A.copy()
    for k in range(2):
        for l in range(2):
            E = np.zeros((2, 2))
            E[k, l] = 1.0
            dL = np.matmul(E / dt - np.matmul(L, E), Finv)
            dM = 0.5 * (dL + np.swapaxes(dL, -1, -2)) + np.trace(dL, axis1=-2, axis2=-1)[..., None, None] * np.eye(2)
            dFinvT = -np.matmul(np.matmul(FinvT, E.T), FinvT)
            A[..., :, :, k, l] += 2.0 * eta[..., None, None] * (np.matmul(dM, FinvT) + np.matmul(M, dFinvT)) \
                + 2.0 * (deta * dtrC[..., k, l])[..., None, None] * MFt
    return P, A


def reference_residual_and_jacobian(solver, x, W, Kr, dt=None, F_old=None):
    """Residual and Jacobian assembled term by term with explicit sparse products
    (𝔻 diag(B) 𝔾 per component block, ``bmat`` of the blocks): the reference for the fixed-pattern path."""
    g = solver.geo
    nc, nb, npt = g.n_cells, g.n_boundary, g.n_points
    Wf, Kf = solver._face_fields(W, Kr)
    F = solver.face_F(x)
    J = np.linalg.det(F)
    P, A = reference_tangent(F, solver.G, Wf, solver.law if dt is not None else None, F_old, dt)
    N = g.face_normals
    scale = Kf * g.face_areas
    flux = scale[:, None] * np.einsum("fij,fj->fi", P, N)
    npt = g.n_points
    ub = np.stack([x[nc:npt], x[npt + nc:2 * npt]], axis=1)
    lam = x[2 * npt:]
    bf = g.boundary_face_ids
    Nb = solver.rim_normals
    Jb = J[bf]
    T = solver.p_o * (1.0 + np.einsum("bi,bi->b", ub, Nb) / solver.rim_radius) / Jb
    rim = flux[bf] - (solver.rim_lengths * T)[:, None] * Nb
    cells = solver.div @ flux
    lagr = solver.C.T @ lam
    cells[:, 0] += lagr[:nc]
    cells[:, 1] += lagr[npt:npt + nc]
    r = np.concatenate([cells[:, 0], rim[:, 0], cells[:, 1], rim[:, 1], solver.C @ x[:2 * npt]])
    B = scale[:, None, None, None] * np.einsum("fijkl,fj->fikl", A, N)
    cofb = np.linalg.inv(F[bf]).swapaxes(-1, -2) * Jb[:, None, None]
    Bb = B[bf] + (solver.rim_lengths * T / Jb)[:, None, None, None] * Nb[:, :, None, None] * cofb[:, None, :, :]
    dT_du = (solver.rim_lengths * solver.p_o / (solver.rim_radius * Jb))[:, None] * Nb
    Gl = (solver.Gx, solver.Gy)
    rim_G = [solver.sel_b @ G for G in Gl]
    blocks = [[None, None], [None, None]]
    for i in range(2):
        for k in range(2):
            face_op = sp.diags(B[:, i, k, 0]) @ Gl[0] + sp.diags(B[:, i, k, 1]) @ Gl[1]
            rim_op = sp.diags(Bb[:, i, k, 0]) @ rim_G[0] + sp.diags(Bb[:, i, k, 1]) @ rim_G[1]
            rim_op = rim_op + sp.csr_matrix((-Nb[:, i] * dT_du[:, k], (np.arange(nb), nc + np.arange(nb))),
                                            shape=(nb, npt))
            blocks[i][k] = sp.vstack([solver.div @ face_op, rim_op])
    return r, sp.bmat(blocks, format="csr")


@pytest.mark.parametrize("law, dt", [(None, None), (Newtonian(0.05), 0.2), (StrainSensitive(eta0=0.05), 0.2)],
                         ids=["elastic", "viscous", "strain-sensitive"])
def test_fixed_pattern_assembly_equals_reference(mesh_coarse, law, dt):
    """Residual and Jacobian of the fixed-pattern path (one sparse map + gather) equal the term-by-term
    sparse-product assembly to 1e-12 relative, on a random finite-strain state."""
    xc = mesh_coarse.cell_centers
    solver = MechanicsSolver(mesh_coarse, shear_modulus=1.5, outer_pressure=0.9, viscosity_law=law)
    W = raft_spots(xc[:, 0], xc[:, 1], 1.5)
    Kr = 1.0 - 0.1 * raft_spots(xc[:, 0], xc[:, 1], 1.0).clip(0, 1)
    rng = np.random.default_rng(5)
    pts = solver.geo.point_coordinates
    npt = solver.geo.n_points
    x_old = np.zeros(solver.n_unknowns)
    x_old[:npt] = 0.05 * pts[:, 0] + 0.02 * np.sin(pts[:, 1])
    x_old[npt:2 * npt] = 0.03 * pts[:, 1] ** 2 / RADIUS
    x = x_old + 0.01 * rng.standard_normal(solver.n_unknowns)
    F_old = solver.face_F(x_old) if dt is not None else None
    r, Jac, _ = solver.residual(x, W, Kr, dt, F_old, with_jacobian=True)
    r_ref, J_ref = reference_residual_and_jacobian(solver, x, W, Kr, dt, F_old)
    assert np.linalg.norm(r - r_ref) <= 1e-12 * np.linalg.norm(r_ref)
    diff = (Jac - J_ref).tocsr()
    assert abs(diff).max() <= 1e-12 * abs(J_ref).max()
    assert sp.linalg.norm(diff) <= 1e-12 * sp.linalg.norm(J_ref)
    assert Jac.format == "csc" and Jac.has_sorted_indices


def test_block_product_pattern_random():
    """BlockProductPattern on random operators: Σ_l L diag(c_ijl) R_l per block, pattern kept."""
    from fipy_rafts.fv_operators import BlockProductPattern
    rng = np.random.default_rng(3)
    L = sp.random(40, 70, density=0.04, random_state=1)
    R = [sp.random(70, 40, density=0.08, random_state=s) for s in (2, 3)]
    pattern = BlockProductPattern(L, R, n_blocks=2)
    for _ in range(2):
        c = rng.standard_normal((70, 2, 2, 2))
        A = pattern.matrix(c)
        ref = sp.bmat([[sum(L @ sp.diags(c[:, i, j, l]) @ R[l] for l in range(2)) for j in range(2)]
                       for i in range(2)])
        assert abs(A - ref).max() <= 1e-14 * abs(ref).max()
        assert np.array_equal(A.indptr, pattern.indptr) and np.array_equal(A.indices, pattern.indices)
    with pytest.raises(ValueError):
        pattern.data(np.zeros((70, 2, 2, 3)))


# --------------------------------------------------------------------------- exact homogeneous states (§9)

@pytest.mark.parametrize("E, p_o, W, Kr", [
    (5.0, 0.8, 0.0, 1.0),        # model guide §9 example: φ ≈ 0.84
    (2.0, 1.2, 0.0, 1.0),
    (13.0, 0.0, 3.0, 1.0),
    (5.0, 0.4, 1.0, 0.8),
    (2.0, 0.0, 1.2, 1.0),        # φ ≈ 1.8
])
def test_homogeneous_follower_state(mesh_coarse, E, p_o, W, Kr):
    G = E / 3.0
    J_exact = homogeneous_J0(G, p_o, W, Kr)
    assert abs(G * (J_exact - J_exact ** -2) + W / J_exact - p_o / Kr) < 1e-13
    solver = MechanicsSolver(mesh_coarse, shear_modulus=G, outer_pressure=p_o)
    res = solver.solve(np.full(mesh_coarse.n_cells, W), np.full(mesh_coarse.n_cells, Kr))
    assert res.converged and res.iterations <= 10
    assert np.max(np.abs(res.J0 - J_exact)) <= 1e-8
    np.testing.assert_allclose(res.phi, 1.0 / res.J0, rtol=1e-14)
    # the displacement is the uniform stretch (λ − 1) X about the disk centre
    lam = np.sqrt(J_exact)
    assert np.max(np.abs(res.u - (lam - 1.0) * mesh_coarse.cell_centers)) <= 1e-8 * RADIUS
    np.testing.assert_allclose(res.trC, 2 * J_exact + J_exact ** -2, rtol=1e-8)
    # rim outputs: u_R = (λ − 1) r at the rim face centres, φ = 1/J0 there
    r_rim = np.linalg.norm(res.rim_points, axis=1)
    assert np.max(np.abs(res.rim_u_R - (lam - 1.0) * r_rim)) <= 1e-8 * RADIUS
    assert np.max(np.abs(res.rim_phi - 1.0 / J_exact)) <= 1e-8


def test_mechanics_physical_arguments_are_keyword_only_with_defaults(mesh_coarse):
    """G cannot be passed positionally (E in its place would silently solve another problem);
    p_o, W and K_r default to 0, 0 and 1: the unloaded membrane stays at rest."""
    with pytest.raises(TypeError):
        MechanicsSolver(mesh_coarse, 5.0 / 3.0, 0.8)
    res = MechanicsSolver(mesh_coarse, shear_modulus=5.0 / 3.0).solve()
    assert res.converged and np.max(np.abs(res.u)) <= 1e-10 and np.max(np.abs(res.rim_phi - 1.0)) <= 1e-12


def test_homogeneous_stretch_paper_example():
    J = homogeneous_J0(5.0 / 3.0, 0.8, 0.0, 1.0)
    assert abs(1.0 / J - 0.84) < 0.005


def _creep_run(solver, n_cells, W, p_o, dt, steps):
    res = None
    J = []
    for _ in range(steps):
        res = solver.solve(np.full(n_cells, W), np.ones(n_cells), dt=dt, u_old=res)
        J.append(res.J0.mean())
        assert np.ptp(res.J0) <= 1e-9
    return np.array(J), res


@pytest.mark.parametrize("law", [Newtonian(1e3), StrainSensitive(eta0=60.0, tau=17.35)], ids=["newtonian", "strain"])
def test_homogeneous_creep(mesh_coarse, law):
    """Step in p_o at t = 0 from rest, η = 1e9 Pa·s (1e3 MPa·s): J0(t) vs the well-mixed ODE.

    3 η J̇0/J0 = p_o/K_r − G(J0 − J0⁻²) − W/J0.  (a) FV equals backward Euler of the
    ODE with the same dt to ≤ 1e-8 (Newton tolerance) — backward Euler *in F0* as the solver does it
    (Ḟ0 = (F0 − F0_old)/dt, so J̇0/J0 = 2λ̇/λ → 2(λ − λ_old)/(λ dt), λ = √J0); (b) backward Euler converges at rate 1 in dt to
    the solve_ivp solution; (c) the Richardson extrapolation of the FV runs at dt and
    dt/2 matches the ODE to ≤ 1e-4.
    """
    from scipy.integrate import solve_ivp
    from scipy.optimize import brentq

    G, p_o, W = 5.0 / 3.0, 0.8, 0.3
    eta = law.value if law.strain_dependent else law.eta0
    J_inf = homogeneous_J0(G, p_o, W)
    relax = 3 * law.reference / (G * 3 - W)       # ≈ relaxation time at rest
    t_end = relax
    solver = MechanicsSolver(mesh_coarse, shear_modulus=G, outer_pressure=p_o, viscosity_law=law)
    n = mesh_coarse.n_cells
    ode = solve_ivp(lambda t, J: creep_rate(J, G, p_o, W, 1.0, eta), (0, t_end), [1.0],
                    method="Radau", rtol=1e-12, atol=1e-14, dense_output=True)
    errors = []
    fv = {}
    rate = 1.0
    for steps in (8, 16):
        dt = t_end / steps
        J_fv, _ = _creep_run(solver, n, W, p_o, dt, steps)
        # backward Euler of the ODE, same dt
        J_be, Jn = [], 1.0
        for _ in range(steps):
            lam_old = np.sqrt(Jn)
            Jn = brentq(lambda J: 2 * (np.sqrt(J) - lam_old) / np.sqrt(J) - dt * creep_rate(
                J, G, p_o, W, 1.0, eta) / J, 0.2, 5.0, xtol=1e-15)
            J_be.append(Jn)
        assert np.max(np.abs(J_fv - np.array(J_be))) <= 1e-8     # the Newton tolerance
        t = dt * np.arange(1, steps + 1)
        errors.append(np.max(np.abs(J_fv - ode.sol(t)[0])))
        fv[steps] = J_fv
    observed = np.log2(errors[0] / errors[1])
    assert observed >= rate - 0.15
    extrapolated = 2 * fv[16][1::2] - fv[8]
    t8 = t_end / 8 * np.arange(1, 9)
    assert np.max(np.abs(extrapolated - ode.sol(t8)[0])) <= 1e-4
    assert abs(fv[16][-1] - J_inf) < abs(1.0 - J_inf)      # creeping towards the elastic state


def test_small_viscosity_large_step_is_elastic(mesh_coarse):
    """η/(4G) ≪ dt: a viscous step lands on the elastic equilibrium."""
    xc = mesh_coarse.cell_centers
    W = raft_spots(xc[:, 0], xc[:, 1], 1.5)
    solver = MechanicsSolver(mesh_coarse, shear_modulus=5.0 / 3.0, outer_pressure=0.8, viscosity_law=Newtonian(1e-9))
    elastic = solver.solve(W, 1.0)
    viscous = solver.solve(W, 1.0, dt=10.0, u_old=None)
    assert np.max(np.abs(viscous.u - elastic.u)) <= 1e-8 * RADIUS
    assert viscous.iterations <= 10


# --------------------------------------------------------------------------- manufactured solution

def test_mms_second_order():
    """Finite-strain MMS (|F0 − I| ≤ 0.33, follower p_o = 0.5, non-uniform K_r and W) on three disks."""
    rate = 2.0
    errors, sizes, gradmax = [], [], 0.0
    for h in (0.5, 0.25, 0.125):
        mesh = build_mesh(MeshSpec(radius=RADIUS, cell_size=h))
        err, res = fv_mms_error(mesh, p_o=0.5)
        assert res.iterations <= 10
        errors.append(err)
        sizes.append(np.sqrt(mesh.area / mesh.n_cells))
        xc = mesh.cell_centers
        gradmax = max(gradmax, np.abs(mms_gradient(xc[:, 0], xc[:, 1])).max())
    assert 0.25 <= gradmax <= 0.4
    slope = np.polyfit(np.log(sizes), np.log(errors), 1)[0]
    finest = np.log(errors[1] / errors[2]) / np.log(sizes[1] / sizes[2])
    assert slope >= rate - 0.2, (errors, slope)
    assert finest >= rate - 0.2, (errors, finest)
    assert errors[-1] < 1.5e-3


def test_mms_against_p1_fe_3k(mesh_3k):
    """Same problem (p_o = 0) with P1 FE on the same triangles: FV error within 3× of FE."""
    err_fv, _ = fv_mms_error(mesh_3k, p_o=0.0)
    err_fe, _ = fe_mms_error(mesh_3k)
    assert err_fv <= 3.0 * err_fe, (err_fv, err_fe)


@pytest.mark.slow
def test_mms_against_p1_fe_12k():
    mesh = build_mesh(MeshSpec(radius=RADIUS, cell_size=0.125))
    err_fv, _ = fv_mms_error(mesh, p_o=0.0)
    err_fe, _ = fe_mms_error(mesh)
    assert err_fv <= 3.0 * err_fe, (err_fv, err_fe)


# --------------------------------------------------------------------------- hard cases and failure

HARD = [(E, p_o, W_peak) for E in (2.0, 13.0) for p_o in (0.0, 1.2) for W_peak in (1.0, 3.0)
        if not (E == 2.0 and W_peak == 3.0)] + [(5.0, 0.0, 3.0), (5.0, 1.2, 3.0), (2.0, 0.0, 1.5)]


@pytest.mark.parametrize("E, p_o, W_peak", HARD)
def test_hard_cases_newton_iterations(mesh_coarse, E, p_o, W_peak):
    """Elastic solve from rest, then viscous steps for η = 1e-3 Pa·s … 1e9 Pa·s, dt = 1e-3 s and 10 s:
    every solve converges in ≤ 10 Newton iterations."""
    xc = mesh_coarse.cell_centers
    W = raft_spots(xc[:, 0], xc[:, 1], W_peak)
    Kr = 1.0 - 0.15 * raft_spots(xc[:, 0], xc[:, 1], 1.0).clip(0, 1)
    solver = MechanicsSolver(mesh_coarse, shear_modulus=E / 3.0, outer_pressure=p_o, viscosity_law=Newtonian(1e-9))
    elastic = solver.solve(W, Kr)
    assert elastic.iterations <= 10
    for law in (Newtonian(1e-9), Newtonian(1e-4), Newtonian(1e3), StrainSensitive(eta0=1e-4, tau=4 * 17.35)):
        solver.law = law
        for dt in (1e-3, 10.0):
            res = solver.solve(1.1 * W, Kr, dt=dt, u_old=elastic)
            assert res.converged and res.iterations <= 10, (law, dt, res.residual_history)
            assert res.residual_history[-1] <= 1e-8


def test_failure_raises_with_history(mesh_coarse):
    xc = mesh_coarse.cell_centers
    solver = MechanicsSolver(mesh_coarse, shear_modulus=5.0 / 3.0, outer_pressure=0.8, max_iterations=1,
                             continuation=False)
    with pytest.raises(MechanicsError) as info:
        solver.solve(raft_spots(xc[:, 0], xc[:, 1], 2.0), 1.0)
    assert len(info.value.residual_history) == 2
    assert "history" in str(info.value)


def test_unstable_membrane_is_reported(mesh_coarse):
    """W well above E (= 3G): the W term beats the area stiffness; Newton must fail loudly
    (direct Newton here; with continuation the homotopy stalls the same way, only slower)."""
    xc = mesh_coarse.cell_centers
    solver = MechanicsSolver(mesh_coarse, shear_modulus=2.0 / 3.0, outer_pressure=0.0, continuation=False)
    with pytest.raises(MechanicsError) as info:
        solver.solve(raft_spots(xc[:, 0], xc[:, 1], 3.0), 1.0)
    assert "area stiffness" in str(info.value)


def test_snap_through_needs_continuation(mesh_coarse):
    """E = 2 MPa, p_o = 1.2 MPa: raising the raft W from 1.5 to 1.65 MPa snaps the rafts from
    J0 ≈ 0.63 to ≈ 0.50 (found by load continuation).  The direct Newton fails and says so; the
    built-in Newton homotopy finds the same state as the continuation."""
    xc = mesh_coarse.cell_centers
    Kr = 1.0 - 0.15 * raft_spots(xc[:, 0], xc[:, 1], 1.0).clip(0, 1)
    G, p_o = 2.0 / 3.0, 1.2
    path = MechanicsSolver(mesh_coarse, shear_modulus=G, outer_pressure=p_o)
    state = None
    for w in np.arange(1.0, 1.651, 0.05):
        state = path.solve(raft_spots(xc[:, 0], xc[:, 1], w), Kr, u_guess=state)
    start = path.solve(raft_spots(xc[:, 0], xc[:, 1], 1.5), Kr)
    direct = MechanicsSolver(mesh_coarse, shear_modulus=G, outer_pressure=p_o, continuation=False)
    with pytest.raises(MechanicsError):
        direct.solve(raft_spots(xc[:, 0], xc[:, 1], 1.65), Kr, u_guess=start)
    res = MechanicsSolver(mesh_coarse, shear_modulus=G, outer_pressure=p_o).solve(raft_spots(xc[:, 0], xc[:, 1],
                          1.65), Kr, u_guess=start)
    assert res.continuation_steps >= 1
    assert res.residual_history[-1] <= 1e-8
    assert np.max(np.abs(res.u - state.u)) <= 1e-7 * RADIUS


def test_new_viscosity_law_needs_no_solver_change(mesh_coarse):
    """A law registered as one small class (value + derivative) runs through tangent and Newton."""
    from fipy_rafts import viscosity

    @viscosity.register("exponential-test")
    class Exponential(viscosity.ViscosityLaw):
        strain_dependent = True

        def __init__(self, eta0, kappa):
            self.eta0, self.kappa = eta0, kappa

        def value(self, trC):
            return self.eta0 * np.exp(self.kappa * (np.asarray(trC) - 3.0))

        def derivative(self, trC):
            return self.kappa * self.value(trC)

    try:
        law = Exponential(0.02, 3.0)
        F = np.eye(2) + np.array([[0.2, 0.05], [-0.1, 0.15]])
        F_old = np.eye(2) + 0.8 * (F - np.eye(2))
        _, A, _, _ = nominal_stress_and_tangent(F, 1.0, 0.5, law, F_old, 0.1)
        h = 1e-6
        dF = np.zeros((2, 2))
        dF[0, 1] = h
        fd = (nominal_stress_and_tangent(F + dF, 1.0, 0.5, law, F_old, 0.1)[0]
              - nominal_stress_and_tangent(F - dF, 1.0, 0.5, law, F_old, 0.1)[0]) / (2 * h)
        np.testing.assert_allclose(A[..., 0, 1], fd, rtol=1e-6, atol=1e-8)
        xc = mesh_coarse.cell_centers
        W = raft_spots(xc[:, 0], xc[:, 1], 1.5)
        solver = MechanicsSolver(mesh_coarse, shear_modulus=5.0 / 3.0, outer_pressure=0.8, viscosity_law=law)
        res = solver.solve(W, 1.0, dt=0.05)
        assert res.iterations <= 10
        np.testing.assert_allclose(res.eta, law.value(res.trC))
        assert res.eta.max() > 0.02
    finally:
        viscosity.LAWS.pop("exponential-test", None)


def test_cell_array_warm_start(mesh_coarse):
    """u_guess as a plain (n_cells, 2) array (rim values extrapolated, so only approximate there):
    converges to the same field in no more iterations than from rest."""
    xc = mesh_coarse.cell_centers
    W = raft_spots(xc[:, 0], xc[:, 1], 1.5)
    solver = MechanicsSolver(mesh_coarse, shear_modulus=5.0 / 3.0, outer_pressure=0.8)
    ref = solver.solve(W, 1.0)
    again = solver.solve(W, 1.0, u_guess=ref.u)
    assert again.iterations <= ref.iterations
    assert np.max(np.abs(again.u - ref.u)) <= 1e-8 * RADIUS


@pytest.mark.parametrize("linear_solver, ordering, backend", [
    ("lu", "symmetric", "superlu"), ("lu", "colamd", "superlu"), ("gmres", "nd", "superlu"),
    ("gmres", "symmetric", "superlu"), ("lu", "nd", "pardiso"), ("gmres", "nd", "pardiso")])
def test_linear_solver_variants_agree(mesh_coarse, linear_solver, ordering, backend):
    """GMRES with the compact preconditioner, the other LU orderings and PARDISO give the default
    (LU, nested dissection, SuperLU) solution."""
    if backend == "pardiso" and not pardiso_available():
        pytest.skip("pypardiso not installed")
    xc = mesh_coarse.cell_centers
    W = raft_spots(xc[:, 0], xc[:, 1], 2.0)
    ref_solver = MechanicsSolver(mesh_coarse, shear_modulus=5.0 / 3.0, outer_pressure=0.8,
                                 viscosity_law=Newtonian(1e-4), direct_backend="superlu")
    ref = ref_solver.solve(W, 1.0)
    ref_visc = ref_solver.solve(1.1 * W, 1.0, dt=1.0, u_old=ref)
    solver = MechanicsSolver(mesh_coarse, shear_modulus=5.0 / 3.0, outer_pressure=0.8, viscosity_law=Newtonian(1e-4),
                             linear_solver=linear_solver,
                             ordering=ordering, direct_backend=backend)
    assert solver.direct_backend == backend
    res = solver.solve(W, 1.0)
    visc = solver.solve(1.1 * W, 1.0, dt=1.0, u_old=res)
    assert res.iterations <= 10 and visc.iterations <= 10
    assert np.max(np.abs(res.u - ref.u)) <= 1e-8 * RADIUS
    assert np.max(np.abs(visc.u - ref_visc.u)) <= 1e-8 * RADIUS
    if linear_solver == "gmres":
        assert res.timings["krylov"] >= res.iterations


def test_nested_dissection_is_a_permutation(mesh_coarse):
    from fipy_rafts.fv_operators import nested_dissection_order
    solver = MechanicsSolver(mesh_coarse, shear_modulus=1.0, outer_pressure=0.0)
    _, Jac, _ = solver.residual(np.zeros(solver.n_unknowns), 0.0, 1.0, with_jacobian=True)
    perm = solver._nd_permutation()
    assert np.array_equal(np.sort(perm), np.arange(Jac.shape[0]))
    order = nested_dissection_order(solver.geo.point_coordinates, abs(Jac[:solver.geo.n_points, :solver.geo.n_points]))
    assert np.array_equal(np.sort(order), np.arange(solver.geo.n_points))


# --------------------------------------------------------------------------- factor reuse and partial solves

def _sweep_loads(mesh):
    xc = mesh.cell_centers
    W = raft_spots(xc[:, 0], xc[:, 1], 2.0)
    Kr = 1.0 - 0.15 * raft_spots(xc[:, 0], xc[:, 1], 1.0).clip(0, 1)
    return W, Kr, [W * (1.0 + 0.05 * 0.3 ** k) for k in range(4)]


@pytest.mark.parametrize("law, dt", [(None, None), (StrainSensitive(eta0=1e-2), 0.5)], ids=["elastic", "viscous"])
def test_jacobian_reuse_gives_the_exact_newton_answer(mesh_coarse, law, dt):
    """Modified Newton with the kept factor over a sweep-like load sequence: the same converged states
    as exact Newton (to the Newton tolerance), with reused steps and fewer factorisations."""
    W, Kr, loads = _sweep_loads(mesh_coarse)
    exact = MechanicsSolver(mesh_coarse, shear_modulus=5.0 / 3.0, outer_pressure=0.8, viscosity_law=law)
    reuse = MechanicsSolver(mesh_coarse, shear_modulus=5.0 / 3.0, outer_pressure=0.8, viscosity_law=law,
                            jacobian_reuse=True)
    start_e, start_r = exact.solve(W, Kr), reuse.solve(W, Kr)
    counts = {"exact": 0, "reuse": 0}
    state_e, state_r = start_e, start_r
    for Wk in loads:
        state_e = exact.solve(Wk, Kr, dt=dt, u_old=start_e if dt else None, u_guess=state_e)
        state_r = reuse.solve(Wk, Kr, dt=dt, u_old=start_r if dt else None, u_guess=state_r)
        counts["exact"] += state_e.timings["factorizations"]
        counts["reuse"] += state_r.timings["factorizations"]
        assert state_r.converged and state_r.residual_history[-1] <= 1e-8
        assert np.max(np.abs(state_r.u - state_e.u)) <= 1e-7 * RADIUS
        np.testing.assert_allclose(state_r.phi, state_e.phi, rtol=1e-7)
    assert state_r.timings["reused_steps"] >= 1
    assert counts["reuse"] < counts["exact"]


def test_reuse_rejection_falls_back_to_exact_newton(mesh_coarse):
    """A kept factor that never contracts enough (θ tiny) is rejected at every try: the solve then
    refactorises and converges to the exact-Newton answer."""
    W, Kr, loads = _sweep_loads(mesh_coarse)
    exact = MechanicsSolver(mesh_coarse, shear_modulus=5.0 / 3.0, outer_pressure=0.8)
    strict = MechanicsSolver(mesh_coarse, shear_modulus=5.0 / 3.0, outer_pressure=0.8, jacobian_reuse=True,
                             reuse_contraction=1e-12)
    strict.solve(W, Kr)
    res = strict.solve(loads[0], Kr)
    ref = exact.solve(loads[0], Kr)
    assert res.timings["rejected_reuse"] >= 1
    assert res.timings["factorizations"] >= 1
    assert res.converged
    assert np.max(np.abs(res.u - ref.u)) <= 1e-8 * RADIUS


def test_partial_solve_returns_unconverged_iterate(mesh_coarse):
    """max_iterations per call: with require_convergence=False one correction comes back flagged
    unconverged (history of two residuals); with the default it raises; the solver's own limits are
    unchanged and a looser per-call tolerance stops early without claiming convergence."""
    W, Kr, _ = _sweep_loads(mesh_coarse)
    solver = MechanicsSolver(mesh_coarse, shear_modulus=5.0 / 3.0, outer_pressure=0.8, continuation=False)
    one = solver.solve(W, Kr, max_iterations=1, require_convergence=False)
    assert one.iterations == 1 and len(one.residual_history) == 2
    assert not one.converged and one.residual_history[1] < one.residual_history[0]
    with pytest.raises(MechanicsError):
        solver.solve(W, Kr, max_iterations=1)
    loose = solver.solve(W, Kr, tolerance=1e-3)
    assert loose.residual_history[-1] <= 1e-3
    assert loose.converged == (loose.residual_history[-1] <= solver.tolerance)
    full = solver.solve(W, Kr, u_guess=one)
    assert full.converged and solver.max_iterations == 20 and solver.tolerance == 1e-8
    with pytest.raises(ValueError):
        solver.solve(W, Kr, max_iterations=-1)


def test_reuse_options_validated(mesh_coarse):
    with pytest.raises(ValueError):
        MechanicsSolver(mesh_coarse, shear_modulus=1.0, outer_pressure=0.0, jacobian_reuse=True, linear_solver="gmres")
    with pytest.raises(ValueError):
        MechanicsSolver(mesh_coarse, shear_modulus=1.0, outer_pressure=0.0, reuse_contraction=1.0)
    with pytest.raises(ValueError):
        MechanicsSolver(mesh_coarse, shear_modulus=1.0, outer_pressure=0.0, direct_backend="umfpack")
