"""Finite-strain visco-hyperelastic membrane: cell-centred finite volumes and Newton (MODEL.md §2, §5, §9).

Problem
-------
On the reference disk Ω (total-Lagrangian), find the in-plane displacement u with::

    ∇0 · (K_r P0) + b = 0                          in Ω
    (K_r P0) · N = T_R N + t_extra                 on ∂Ω,   T_R = p_o (1 + u_R/R) / J0

    P0 = G (F0 − φ² F0⁻ᵀ) + W φ F0⁻ᵀ + 2 η (D0 − (φ̇/φ) I) F0⁻ᵀ
    F0 = I + ∇u,  J0 = det F0,  φ = 1/J0,  L = Ḟ0 F0⁻¹,  D0 = sym L,  φ̇/φ = −tr L,
    tr C = |F0|² + φ²,  η = η(tr C) from a viscosity law (:mod:`fipy_rafts.viscosity`).

``W`` (= Σ w_i Δn_i) and ``K_r`` are given cell fields; ``b`` (body force per
reference area) and ``t_extra`` (dead traction per reference length) are
optional and exist for manufactured-solution tests.  The rigid modes are
removed with three Lagrange multipliers (exact constraints, bordered system)::

    Σ_c ω_c u_c = 0,     Σ_c ω_c (X_c × u_c) = 0,

where ω_c are the cell areas corrected to a vanishing first moment
(Σ ω_c X_c = 0), so that the constraints do not translate a homogeneous
stretch about the disk centre (the follower traction is not translation
invariant).  The multipliers act as a uniform body force/torque that absorbs
the (discretisation-level) net force and moment of the follower traction;
they are reported in ``MechanicsResult.multipliers``.

Time discretisation: backward Euler in the Kelvin–Voigt term,
Ḟ0 = (F0 − F0_old)/dt evaluated face by face, η at the new state.  ``dt=None``
drops the viscous term (elastic equilibrium).

Discretisation (second order in u on Gmsh triangles, measured)
--------------------------------------------------------------
* Unknowns: cell-centred u_c (at the centroids) and one displacement u_b per
  boundary face (at the face centre), plus the three multipliers.
* Face deformation gradients F_f = I + ∇u_f from the sparse face-gradient
  operators of :mod:`fipy_rafts.fv_operators`: two-point difference along the
  line of centres plus the interpolated least-squares cell gradient
  tangentially (over-relaxed non-orthogonal correction).  Cell gradients
  include the boundary unknowns.  On rim faces the tangential part is the
  derivative along the rim from the neighbouring rim unknowns (three-point,
  exact for linear fields, second order on the circle) rather than the owner
  cell's first-order gradient; the normal part is the one-sided difference
  to the rim unknown.  F_f is linear in the unknowns: F = I + 𝔾x.
* Cell equations (force balance, units MPa·µm)::

      R_c = Σ_{f ∈ c} ± K_r,f |f| P0(F_f) N_f + b_c A_c + (Lagrange terms)

  K_r,f, W_f: second-order linear reconstruction at the face centre from
  least-squares cell gradients (zero normal gradient at the rim, as the
  species' no-flux condition implies); ``coefficient_interpolation="mean"``
  gives the two-cell mean instead.
* Boundary equations, one vector per rim face (the traction condition on the
  rim face's own F_b)::

      R_b = |b| [K_r,b P0(F_b) N_b − T_R(u_b, F_b) N_b − t_extra,b]

  with u_R = u_b · N_b and R → r_b = |X_b| (the face centre's radius: the
  hoop stretch of the polygonal rim, so that a homogeneous stretch is an
  exact discrete solution; pass ``radius`` to use a fixed R instead).
* The residual is a vectorised numpy expression; the exact Jacobian is
  assembled by the chain rule, J = 𝔻 · diag(∂(K|f|P0 N)/∂F) · 𝔾 (plus the
  follower-traction derivative and the bordered constraint rows), with
  ∂P0/∂F derived analytically (neo-Hookean + W term + viscous term + η(tr C)
  derivative; checked against finite differences in the tests).

Why scipy.sparse rather than FiPy terms: FiPy's ``DiffusionTerm`` has no
second-order non-orthogonal correction for tensor/vector coefficients
(shared/FIPY_NOTES.md: first order, tens of sweeps, issue #361 crash for
(2,2,2,2) coefficients), and FiPy re-assembles matrices every sweep.  The
operators are therefore assembled with scipy.sparse directly on FiPy's mesh
geometry (cell centres, face centres/normals/areas, face–cell connectivity),
and the Newton matrix is the exact Jacobian of the discrete residual.

Solver
------
Newton with the exact assembled Jacobian.  Linear systems: either a sparse LU
of the bordered Jacobian (``scipy.sparse.linalg.splu`` on the pinned Jacobian
plus a 6×6 Schur step for the multipliers, geometric nested-dissection
ordering), or — default above 8000 cells — GMRES on the exact Jacobian
preconditioned by the LU of the *compact* Jacobian (same tangent, two-point
face gradients only: face-neighbour stencil, ≈4× less fill; the approach of
Cardiff et al. 2025 for cell-centred FV solid mechanics, here with the exact
rather than a finite-difference Jacobian-vector product), reused across
iterations and time steps while it stays effective.  Backtracking line search on the
residual norm (Armijo, step halving; steps that make any face J0 ≤ 0 are
rejected).  Convergence: ‖R‖₂ ≤ tolerance · S with the force scale::

    S = ‖(|W_f| + |p_o| + η_f |F_f − F_old,f|/dt) K_r,f |f|‖ + ‖b A‖ + ‖t_extra |b|‖ + 1e-6 G ‖K_r,f |f|‖

(the applied and internal "active" forces, independent of the initial guess;
the viscous part is the viscous force of the current step; the last term an
absolute floor), constraint rows included in R.  On failure
:class:`MechanicsError` is raised with the residual history; an unconverged
field is never returned as converged.

Cell outputs
------------
F_c = mean of the three face F_f of the cell (face centres average to the
centroid on a triangle, so this is exact for linear F); J0, φ = 1/J0, tr C,
η(tr C) and the in-plane Cauchy stress σ = J0⁻¹ P0 F0ᵀ invariants (mean
stress ½ tr σ and the deviatoric magnitude) from the face values are averaged
the same way.
"""
from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .wellmixed import homogeneous_stretch  # noqa: F401  (re-exported: the §9 root)

from .fv_operators import (FVGeometry, face_gradient_operators, face_interpolation_operator,
                           face_normal_difference_operators, fv_geometry, nested_dissection_order)

log = logging.getLogger(__name__)

__all__ = ["MechanicsSolver", "MechanicsResult", "MechanicsError", "homogeneous_stretch",
           "homogeneous_creep_rhs", "nominal_stress", "nominal_stress_and_tangent"]


class MechanicsError(RuntimeError):
    """Newton failed; ``residual_history`` holds the relative residuals."""

    def __init__(self, message, residual_history=(), fatal=False):
        self.residual_history = list(residual_history)
        self.fatal = fatal
        hist = ", ".join(f"{r:.3e}" for r in self.residual_history)
        super().__init__(f"{message}; relative residual history: [{hist}]")


# --------------------------------------------------------------------------- constitutive law

def _cof(F):
    """Cofactor J F⁻ᵀ of 2×2 matrices (..., 2, 2)."""
    c = np.empty_like(F)
    c[..., 0, 0] = F[..., 1, 1]
    c[..., 0, 1] = -F[..., 1, 0]
    c[..., 1, 0] = -F[..., 0, 1]
    c[..., 1, 1] = F[..., 0, 0]
    return c


def _det(F):
    return F[..., 0, 0] * F[..., 1, 1] - F[..., 0, 1] * F[..., 1, 0]


_E = np.zeros((2, 2, 2, 2))          # unit matrices E_kl
for _k in range(2):
    for _l in range(2):
        _E[_k, _l, _k, _l] = 1.0
_DCOF = np.zeros((2, 2, 2, 2))       # ∂cof_ij/∂F_kl
_DCOF[0, 0, 1, 1] = 1.0
_DCOF[0, 1, 1, 0] = -1.0
_DCOF[1, 0, 0, 1] = -1.0
_DCOF[1, 1, 0, 0] = 1.0


def nominal_stress(F, G, W, eta=None, F_old=None, dt=None):
    """P0(F) of MODEL.md §2 (arrays (..., 2, 2); W, eta broadcast over ...).

    The viscous term is included when ``dt`` is not None (``eta`` an array or
    scalar, already evaluated)."""
    J = _det(F)
    c = _cof(F)
    W = np.asarray(W)[..., None, None]
    P = G * F + (-G * J[..., None, None] ** -3 + W * J[..., None, None] ** -2) * c
    if dt is not None:
        Finv = np.swapaxes(c, -1, -2) / J[..., None, None]
        L = np.matmul((F - F_old) / dt, Finv)
        M = 0.5 * (L + np.swapaxes(L, -1, -2)) + np.trace(L, axis1=-2, axis2=-1)[..., None, None] * np.eye(2)
        P = P + 2.0 * np.asarray(eta)[..., None, None] * np.matmul(M, c / J[..., None, None])
    return P


def nominal_stress_and_tangent(F, G, W, law=None, F_old=None, dt=None):
    """P0(F), A = ∂P0_ij/∂F_kl (shape (..., 2, 2, 2, 2)), η and tr C.

    Elastic part (c = cof F = J F⁻ᵀ)::

        P_e = G F − G J⁻³ c + W J⁻² c
        A_e = G δ_ik δ_jl + (3G J⁻⁴ − 2W J⁻³) c_ij c_kl + (W J⁻² − G J⁻³) ∂c_ij/∂F_kl

    Viscous part, P_v = 2η M F⁻ᵀ with L = Ḟ F⁻¹, M = sym L + (tr L) I,
    Ḟ = (F − F_old)/dt::

        ∂L/∂F_kl = (E_kl/dt − L E_kl) F⁻¹,   ∂F⁻ᵀ/∂F_kl = −F⁻ᵀ E_lk F⁻ᵀ
        ∂η/∂F_kl = η′(tr C) (2 F_kl − 2 J⁻³ c_kl)
    """
    J = _det(F)
    c = _cof(F)
    Jb = J[..., None, None]
    Wb = np.asarray(W, dtype=float)[..., None, None]
    P = G * F + (-G * Jb ** -3 + Wb * Jb ** -2) * c
    a1 = (3 * G * Jb ** -4 - 2 * Wb * Jb ** -3)[..., None, None]
    a2 = (Wb * Jb ** -2 - G * Jb ** -3)[..., None, None]
    A = G * _E + a1 * c[..., :, :, None, None] * c[..., None, None, :, :] + a2 * _DCOF
    trC = np.einsum("...ij,...ij->...", F, F) + J ** -2
    eta = None
    if law is not None:
        eta = np.asarray(law.value(trC), dtype=float) * np.ones_like(J)
    if dt is not None:
        Finv = np.swapaxes(c, -1, -2) / Jb
        FinvT = c / Jb
        Fdot = (F - F_old) / dt
        L = np.matmul(Fdot, Finv)
        I2 = np.eye(2)
        M = 0.5 * (L + np.swapaxes(L, -1, -2)) + np.trace(L, axis1=-2, axis2=-1)[..., None, None] * I2
        MFt = np.matmul(M, FinvT)
        etab = eta[..., None, None]
        P = P + 2.0 * etab * MFt
        deta = np.asarray(law.derivative(trC), dtype=float) * np.ones_like(J)
        dtrC = 2.0 * F - 2.0 * Jb ** -3 * c
        for k in range(2):
            for l in range(2):
                Ekl = _E[k, l]
                dL = np.matmul(Ekl / dt - np.matmul(L, Ekl), Finv)
                dM = 0.5 * (dL + np.swapaxes(dL, -1, -2)) + np.trace(dL, axis1=-2, axis2=-1)[..., None, None] * I2
                dFinvT = -np.matmul(np.matmul(FinvT, Ekl.T), FinvT)
                A[..., :, :, k, l] += 2.0 * etab * (np.matmul(dM, FinvT) + np.matmul(M, dFinvT)) \
                    + 2.0 * (deta * dtrC[..., k, l])[..., None, None] * MFt
    return P, A, eta, trC


# --------------------------------------------------------------------------- exact homogeneous states

def homogeneous_creep_rhs(J, G, p_o, W=0.0, Kr=1.0, eta=1.0):
    """dJ0/dt of homogeneous Kelvin–Voigt creep, 3 η J̇0/J0 = p_o/K_r − G(J0 − J0⁻²) − W/J0.

    Derivation: F0 = λI ⇒ L = (λ̇/λ) I, D0 = (λ̇/λ) I, φ̇/φ = −2λ̇/λ, so
    P0 = [G(λ − λ⁻⁵) + W λ⁻³ + 6 η λ̇/λ²] I; the rim balance
    K_r P0 = p_o (1 + u_R/R)/J0 = p_o/λ times λ, with J0 = λ², J̇0/J0 = 2λ̇/λ.
    ``eta`` may be a callable of tr C = 2 J0 + J0⁻².
    """
    e = eta(2 * J + J ** -2) if callable(eta) else eta
    return J * (p_o / Kr - G * (J - J ** -2) - W / J) / (3.0 * e)


# --------------------------------------------------------------------------- results

@dataclasses.dataclass
class MechanicsResult:
    """Converged mechanics state.

    Attributes
    ----------
    u : (n_cells, 2)       cell-centred displacement (µm)
    u_boundary : (n_b, 2)  displacement at the rim face centres
    J0, phi, trC, eta : (n_cells,)   cell values (mean of the cell's face F0)
    mean_stress, shear_stress : (n_cells,)  ½ tr σ and |dev σ|/√2 of σ = J0⁻¹ P0 F0ᵀ (MPa)
    face_F : (n_faces, 2, 2)  face deformation gradients (the state for the next viscous step)
    iterations : int
    residual_history : list of float   relative residuals ‖R‖/S, one per Newton iterate
    converged : bool
    multipliers : (3,)  Lagrange multipliers (force/area, force/area, torque/area scale)
    state : (2 n_points + 3,)  the full Newton vector (cells, rim faces, multipliers)
    seconds : float  wall time of the solve
    continuation_steps : int  homotopy stages used (0: the direct Newton converged)
    loads : (W, Kr) cell arrays this state was solved with (the start of a continuation)
    timings : dict  seconds spent in residual/Jacobian assembly ("assembly") and LU ("factor", "solve")
    """
    u: np.ndarray
    u_boundary: np.ndarray
    J0: np.ndarray
    phi: np.ndarray
    trC: np.ndarray
    eta: np.ndarray
    mean_stress: np.ndarray
    shear_stress: np.ndarray
    face_F: np.ndarray
    iterations: int
    residual_history: list
    converged: bool
    multipliers: np.ndarray
    state: np.ndarray
    seconds: float = 0.0
    continuation_steps: int = 0
    loads: tuple = None
    timings: dict = dataclasses.field(default_factory=dict)


# --------------------------------------------------------------------------- bordered linear solve

class _BorderedLU:
    """Solve [[J, Cᵀ], [C, 0]] [dx; dλ] = [b1; b2] with one sparse LU of a pinned J.

    The Lagrange rows/columns are dense (means over all cells) and ruin the
    fill of a direct factorisation, and J alone is (nearly) singular (rigid
    modes).  Factor A = J + σ E Eᵀ instead, E selecting three pinned degrees
    of freedom (u_x, u_y at a central cell, u_y at a cell at x = R/2), σ the
    mean |diag J|; then with Y = A⁻¹[b1, E, Cᵀ] the bordered system reduces to
    a 6×6 system for μ = Eᵀdx and dλ (exact algebra, no approximation)::

        dx = Y_b + σ Y_E μ − Y_C dλ,   μ = Eᵀ dx,   C dx = b2
    """

    def __init__(self, J, C, pins, ordering="symmetric", refine=True, perm=None):
        n = J.shape[0]
        self.refine = refine
        self.perm = perm
        diag = np.abs(J.diagonal())
        self.sigma = sigma = float(diag.mean())
        E = sp.csc_matrix((np.ones(3), (pins, np.arange(3))), shape=(n, 3))
        A = (J + sigma * (E @ E.T)).tocsc()
        self.A = A
        if ordering == "nd":
            # factor A[perm][:, perm] in the given (nested-dissection) order
            self.lu = spla.splu(A[perm][:, perm].tocsc(), permc_spec="NATURAL", diag_pivot_thresh=0.1,
                                options=dict(SymmetricMode=True))
            self.inv = np.empty_like(perm)
            self.inv[perm] = np.arange(n)
        elif ordering == "symmetric":
            self.lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.1,
                                options=dict(SymmetricMode=True))
        else:
            self.lu = spla.splu(A, permc_spec="COLAMD")
        self.C = C
        self.pins = pins
        self.YE = self._lu_solve(E.toarray())
        self.YC = self._lu_solve(C.T.toarray())
        M = np.zeros((6, 6))
        M[:3, :3] = np.eye(3) - sigma * self.YE[pins]
        M[:3, 3:] = self.YC[pins]
        M[3:, :3] = sigma * (C @ self.YE)
        M[3:, 3:] = -(C @ self.YC)
        self.M = M

    def _lu_solve(self, b):
        if self.perm is None:
            return self.lu.solve(b)
        return self.lu.solve(b[self.perm])[self.inv]

    def _solveA(self, b):
        y = self._lu_solve(b)
        if self.refine:
            # one step of iterative refinement (cheap: triangular solves)
            y += self._lu_solve(b - self.A @ y)
        return y

    def solve(self, rhs):
        n = self.A.shape[0]
        b1, b2 = rhs[:n], rhs[n:]
        Yb = self._solveA(b1)
        rhs6 = np.concatenate([Yb[self.pins], b2 - self.C @ Yb])
        z = np.linalg.solve(self.M, rhs6)
        mu, dlam = z[:3], z[3:]
        dx = Yb + self.sigma * (self.YE @ mu) - self.YC @ dlam
        return np.concatenate([dx, dlam])


# --------------------------------------------------------------------------- solver

class MechanicsSolver:
    """Newton solver of the discrete membrane balance on a :class:`~fipy_rafts.mesh.MembraneMesh`.

    Parameters
    ----------
    mesh : MembraneMesh (or anything with a ``.fipy`` Mesh2D)
    shear_modulus : float
        G = E/3 (MPa).
    outer_pressure : float
        p_o (MPa) of the follower traction.
    viscosity_law : ViscosityLaw or None
        Used when ``solve`` gets a ``dt``; None means elastic only.
    radius : float or None
        R in T_R = p_o (1 + u_R/R)/J0; None uses each rim face centre's radius.
    tolerance : float
        Relative residual ‖R‖/S required (see module docstring).
    max_iterations : int
    body_force : (n_cells, 2) or None
        b per reference area (MPa/µm), for manufactured solutions.
    boundary_traction : (n_b, 2) or None
        Extra dead traction t_extra per reference length (MPa) on the rim faces.
    linear_solver : {"auto", "lu", "gmres"}
        "lu": bordered sparse LU of the exact Jacobian each Newton iteration.  "gmres": GMRES on
        the exact Jacobian, preconditioned by the bordered LU of the compact Jacobian (face-neighbour
        stencil: two-point normal part of the face gradients only, cf. Cardiff et al. 2025), forcing
        term min(1e-2, max(‖R‖/S, 0.1 tol S/‖R‖)).  The compact LU is kept across Newton iterations
        and solves (same dt and law) until GMRES needs more than ``krylov_refactor`` iterations; a
        GMRES failure refactors and retries, then falls back to the exact LU.  "auto": LU below
        8000 cells, GMRES above.
    krylov_refactor : int
    coefficient_interpolation : {"linear", "mean"}
        Face values of W and K_r: second-order linear reconstruction (default) or the mean of
        the two cells (the cell value on the rim).
    continuation : bool
        If the direct Newton fails, retry with a Newton homotopy from the initial guess
        (R(x) − (1 − s) R(x0) = 0, s → 1 adaptively); iterations of all stages are counted.
    ordering : {"nd", "symmetric", "colamd"}
        Sparse LU flavour: "nd" = geometric nested dissection of the points
        (:func:`~fipy_rafts.fv_operators.nested_dissection_order`, both components of a point
        together) in SuperLU symmetric mode; "symmetric" = SuperLU symmetric mode with MMD on
        Aᵀ + A; both prefer diagonal pivots (threshold 0.1); "colamd" = COLAMD with partial pivoting.
    """

    def __init__(self, mesh, shear_modulus, outer_pressure, viscosity_law=None, *, radius=None,
                 tolerance=1e-8, max_iterations=20, body_force=None, boundary_traction=None,
                 linear_solver="auto", ordering="nd", krylov_refactor=12, continuation=True,
                 coefficient_interpolation="linear"):
        self.mesh = mesh
        fmesh = getattr(mesh, "fipy", mesh)
        self.geo: FVGeometry = fv_geometry(fmesh)
        g = self.geo
        self.G = float(shear_modulus)
        self.p_o = float(outer_pressure)
        self.law = viscosity_law
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        if ordering not in ("nd", "symmetric", "colamd"):
            raise ValueError(f"ordering must be 'nd', 'symmetric' or 'colamd', got {ordering!r}")
        self._perm = None
        self.ordering = ordering
        if linear_solver not in ("auto", "lu", "gmres"):
            raise ValueError(f"linear_solver must be 'lu' or 'gmres', got {linear_solver!r}")
        if linear_solver == "auto":
            linear_solver = "lu" if g.n_cells < 8000 else "gmres"
        self.linear_solver = linear_solver
        self.krylov_refactor = int(krylov_refactor)
        self.continuation = bool(continuation)
        self._pre, self._pre_key, self._pre_stale = None, None, False
        self.body_force = None if body_force is None else np.asarray(body_force, dtype=float).reshape(g.n_cells, 2)
        self.boundary_traction = (None if boundary_traction is None
                                  else np.asarray(boundary_traction, dtype=float).reshape(g.n_boundary, 2))
        self.Gx, self.Gy = face_gradient_operators(g)
        self._Gn = face_normal_difference_operators(g)
        if coefficient_interpolation not in ("linear", "mean"):
            raise ValueError(f"coefficient_interpolation must be 'linear' or 'mean', got {coefficient_interpolation!r}")
        self._face_interp = face_interpolation_operator(g) if coefficient_interpolation == "linear" else None
        nf, nc, nb, npt = g.n_faces, g.n_cells, g.n_boundary, g.n_points
        self.n_unknowns = 2 * npt + 3
        # signed divergence: cell P gets +flux, cell Q (interior) −flux
        P, Q = g.face_cells
        inner = Q >= 0
        rows = np.concatenate([P, Q[inner]])
        cols = np.concatenate([np.arange(nf), np.flatnonzero(inner)])
        vals = np.concatenate([np.ones(nf), -np.ones(inner.sum())])
        self.div = sp.csr_matrix((vals, (rows, cols)), shape=(nc, nf))
        self.sel_b = sp.csr_matrix((np.ones(nb), (np.arange(nb), g.boundary_faces)), shape=(nb, nf))
        xb = g.face_centers[g.boundary_faces]
        self.rim_normals = g.face_normals[g.boundary_faces]
        self.rim_radius = np.linalg.norm(xb, axis=1) if radius is None else np.full(nb, float(radius))
        self.rim_lengths = g.face_areas[g.boundary_faces]
        # constraint weights: areas with vanishing first moment
        A, X = g.cell_areas, g.cell_centers
        Xbar = (A[:, None] * X).sum(0)
        Mm = np.einsum("c,ci,cj->ij", A, X, X)
        beta = np.linalg.solve(Mm, Xbar)
        w = A * (1.0 - X @ beta)
        w /= w.sum()
        self.constraint_weights = w
        Rref = np.sqrt(A.sum() / np.pi)
        self.length_scale = Rref
        # constraint rows on [ux_points, uy_points]
        Ct = np.zeros((3, 2 * npt))
        Ct[0, :nc] = w
        Ct[1, npt:npt + nc] = w
        Ct[2, :nc] = -w * X[:, 1] / Rref
        Ct[2, npt:npt + nc] = w * X[:, 0] / Rref
        self.constraint_scale = self.G * nc
        self.C = sp.csr_matrix(Ct * self.constraint_scale)
        # three pinned degrees of freedom regularise the Jacobian for the bordered solve
        a = int(np.argmin(np.linalg.norm(X, axis=1)))
        b = int(np.argmin(np.linalg.norm(X - np.array([0.5 * Rref, 0.0]), axis=1)))
        self._pins = np.array([a, npt + a, npt + b])
        self._cell_face_mean = sp.csr_matrix(
            (np.full(3 * nc, 1.0 / 3.0), (np.repeat(np.arange(nc), 3), g.cell_faces.ravel())), shape=(nc, nf))

    # ------------------------------------------------------------------ pieces
    def _face_fields(self, W, Kr):
        """W and K_r at the faces (:func:`~fipy_rafts.fv_operators.face_interpolation_operator`,
        or the mean of the two cells with ``coefficient_interpolation="mean"``)."""
        g = self.geo
        W = np.broadcast_to(np.asarray(W, dtype=float), (g.n_cells,))
        Kr = np.broadcast_to(np.asarray(Kr, dtype=float), (g.n_cells,))
        if self._face_interp is not None:
            return self._face_interp @ W, self._face_interp @ Kr
        P, Q = g.face_cells
        Qc = np.where(Q >= 0, Q, P)
        return 0.5 * (W[P] + W[Qc]), 0.5 * (Kr[P] + Kr[Qc])

    def face_F(self, x):
        """F_f = I + ∇u_f for the Newton vector x, shape (n_faces, 2, 2)."""
        npt = self.geo.n_points
        ux, uy = x[:npt], x[npt:2 * npt]
        F = np.empty((self.geo.n_faces, 2, 2))
        F[:, 0, 0] = 1.0 + self.Gx @ ux
        F[:, 0, 1] = self.Gy @ ux
        F[:, 1, 0] = self.Gx @ uy
        F[:, 1, 1] = 1.0 + self.Gy @ uy
        return F

    def _pack(self, u_cells, u_rim, lam=None):
        npt = self.geo.n_points
        x = np.zeros(self.n_unknowns)
        x[:npt] = np.concatenate([u_cells[:, 0], u_rim[:, 0]])
        x[npt:2 * npt] = np.concatenate([u_cells[:, 1], u_rim[:, 1]])
        if lam is not None:
            x[2 * npt:] = lam
        return x

    def _unpack(self, x):
        g = self.geo
        npt, nc = g.n_points, g.n_cells
        u = np.stack([x[:nc], x[npt:npt + nc]], axis=1)
        ub = np.stack([x[nc:npt], x[npt + nc:2 * npt]], axis=1)
        return u, ub, x[2 * npt:]

    def _state_from(self, obj):
        """Accept a MechanicsResult, a full Newton vector, or None (rest)."""
        if obj is None:
            return np.zeros(self.n_unknowns)
        if isinstance(obj, MechanicsResult):
            return obj.state.copy()
        arr = np.asarray(obj, dtype=float)
        if arr.shape == (self.n_unknowns,):
            return arr.copy()
        g = self.geo
        if arr.shape == (g.n_cells, 2):
            # cell field only: rim values by linear extrapolation from the owner cell,
            # with the cell gradient of the neighbouring cells only (rim unknowns taken as the owner's value)
            ub = arr[g.face_cells[0, g.boundary_faces]]
            x = self._pack(arr, ub)
            for _ in range(3):   # fixed-point refinement of the rim extrapolation
                F = self.face_F(x)
                P = g.face_cells[0, g.boundary_faces]
                d = g.face_centers[g.boundary_faces] - g.cell_centers[P]
                ub = arr[P] + np.einsum("bij,bj->bi", F[g.boundary_faces] - np.eye(2), d)
                x = self._pack(arr, ub)
            return x
        raise ValueError(f"cannot interpret a state of shape {arr.shape}")

    def residual(self, x, W, Kr, dt=None, F_old=None, *, with_jacobian=False):
        """Residual vector (cells x, rim x, cells y, rim y, constraints) and optionally its Jacobian."""
        g = self.geo
        nc, nb, npt = g.n_cells, g.n_boundary, g.n_points
        Wf, Kf = self._face_fields(W, Kr)
        F = self.face_F(x)
        J = _det(F)
        if np.any(J <= 0):
            return None, None, None
        Fo = None if dt is None else F_old
        P, A, eta, trC = nominal_stress_and_tangent(F, self.G, Wf, self.law if dt is not None else None,
                                                     Fo, dt)
        N = g.face_normals
        scale = Kf * g.face_areas
        flux = scale[:, None] * np.einsum("fij,fj->fi", P, N)
        u, ub, lam = self._unpack(x)
        bf = g.boundary_faces
        Nb = self.rim_normals
        uR = np.einsum("bi,bi->b", ub, Nb)
        Jb = J[bf]
        T = self.p_o * (1.0 + uR / self.rim_radius) / Jb
        rim = flux[bf] - (self.rim_lengths * T)[:, None] * Nb
        if self.boundary_traction is not None:
            rim -= self.rim_lengths[:, None] * self.boundary_traction
        cells = self.div @ flux
        if self.body_force is not None:
            cells += self.body_force * g.cell_areas[:, None]
        lagr = self.C.T @ lam           # (2 npt,)
        cells[:, 0] += lagr[:nc]
        cells[:, 1] += lagr[npt:npt + nc]
        cons = self.C @ x[:2 * npt]
        r = np.concatenate([cells[:, 0], rim[:, 0], cells[:, 1], rim[:, 1], cons])
        info = dict(F=F, J=J, P=P, eta=eta, trC=trC, force_scale=self._force_scale(F, Wf, scale, eta, dt, F_old),
                    constraint=cons, dt=dt)
        if not with_jacobian:
            return r, None, info
        # dflux_i/dH_kl = scale * A_ijkl N_j
        B = scale[:, None, None, None] * np.einsum("fijkl,fj->fikl", A, N)
        # rim: − |b| N_i dT/dH_kl,  dT/dF = −T/J cof(F)
        cofb = _cof(F[bf])
        Bb = B[bf] + (self.rim_lengths * T / Jb)[:, None, None, None] * Nb[:, :, None, None] * cofb[:, None, :, :]
        dT_du = (self.rim_lengths * self.p_o / (self.rim_radius * Jb))[:, None] * Nb   # d T|b| / d ub_k
        Juu = self._assemble(B, Bb, dT_du, (self.Gx, self.Gy))
        if self.linear_solver == "gmres":
            info["compact"] = self._assemble(B, Bb, dT_du, self._Gn)
        # the bordered constraint rows/columns (C) are handled by _BorderedLU
        return r, Juu, info

    def _force_scale(self, F, Wf, scale, eta, dt, F_old):
        """S = ‖(|W_f| + |p_o| + η_f |F_f − F_old,f|/dt) K_r,f |f|‖ + ‖b A‖ + ‖t_extra |b|‖ + 1e-6 G ‖K_r,f |f|‖."""
        visc = 0.0
        if dt is not None:
            visc = eta / dt * np.linalg.norm((F - F_old).reshape(-1, 4), axis=1)
        S = np.linalg.norm((np.abs(Wf) + abs(self.p_o) + visc) * scale)
        if self.body_force is not None:
            S += np.linalg.norm(self.body_force * self.geo.cell_areas[:, None])
        if self.boundary_traction is not None:
            S += np.linalg.norm(self.boundary_traction * self.rim_lengths[:, None])
        return float(S + 1e-6 * self.G * np.linalg.norm(scale))

    def _assemble(self, B, Bb, dT_du, Gl):
        """J = [𝔻 diag(B) 𝔾 ; rim rows] for the face-gradient operators ``Gl`` (full or compact)."""
        g = self.geo
        nc, nb, npt = g.n_cells, g.n_boundary, g.n_points
        Nb = self.rim_normals
        rim_G = [self.sel_b @ G for G in Gl]
        blocks = [[None, None], [None, None]]
        for i in range(2):
            for k in range(2):
                face_op = sp.diags(B[:, i, k, 0]) @ Gl[0] + sp.diags(B[:, i, k, 1]) @ Gl[1]
                rim_op = sp.diags(Bb[:, i, k, 0]) @ rim_G[0] + sp.diags(Bb[:, i, k, 1]) @ rim_G[1]
                rim_op = rim_op + sp.csr_matrix((-Nb[:, i] * dT_du[:, k], (np.arange(nb), nc + np.arange(nb))),
                                                shape=(nb, npt))
                blocks[i][k] = sp.vstack([self.div @ face_op, rim_op])
        return sp.bmat(blocks, format="csr")

    def _permutation(self, Jac):
        """Nested-dissection order of the unknowns (computed once: the pattern never changes)."""
        if self.ordering != "nd":
            return None
        if self._perm is None:
            npt = self.geo.n_points
            a = abs(Jac).tocsr()
            graph = a[:npt, :npt] + a[:npt, npt:] + a[npt:, :npt] + a[npt:, npt:]
            graph = graph + graph.T
            order = nested_dissection_order(self.geo.point_coordinates, graph)
            self._perm = np.stack([order, order + npt], axis=1).ravel()
        return self._perm

    def _linear_solve(self, Jac, info, r, rel_residual, timings):
        """Newton step: bordered sparse LU, or GMRES on the exact Jacobian preconditioned by the
        bordered LU of the compact (two-point, face-neighbour) Jacobian."""
        tic = time.perf_counter()
        if self.linear_solver == "lu":
            lu = _BorderedLU(Jac, self.C, self._pins, self.ordering, perm=self._permutation(Jac))
            timings["factor"] += time.perf_counter() - tic
            tic = time.perf_counter()
            dx = -lu.solve(r)
            timings["solve"] += time.perf_counter() - tic
            return dx
        key = (dt_key := info.get("dt"), id(self.law) if dt_key is not None else None)
        if self._pre is None or self._pre_key != key or self._pre_stale:
            self._pre = _BorderedLU(info["compact"], self.C, self._pins, self.ordering, refine=False,
                                    perm=self._permutation(Jac))
            self._pre_key, self._pre_stale = key, False
            timings["preconditioner_factorisations"] = timings.get("preconditioner_factorisations", 0) + 1
        timings["factor"] += time.perf_counter() - tic
        n = Jac.shape[0]
        C = self.C

        def matvec(v):
            out = np.empty(n + 3)
            out[:n] = Jac @ v[:n] + C.T @ v[n:]
            out[n:] = C @ v[:n]
            return out

        Aop = spla.LinearOperator((n + 3, n + 3), matvec=matvec)
        # forcing term η_k = min(1e-2, max(‖R‖/S, 0.1 tol S/‖R‖)): quadratic outer convergence, never
        # tighter than the final tolerance needs
        rtol = min(1e-2, max(rel_residual, 0.1 * self.tolerance / max(rel_residual, 1e-300)))
        for attempt in range(2):
            tic = time.perf_counter()
            Mop = spla.LinearOperator((n + 3, n + 3), matvec=self._pre.solve)
            count = [0]

            def cb(_):
                count[0] += 1

            dx, code = spla.gmres(Aop, -r, M=Mop, rtol=rtol, atol=0.0, restart=60, maxiter=2,
                                  callback=cb, callback_type="pr_norm")
            true = np.linalg.norm(matvec(dx) + r) / np.linalg.norm(r)
            timings["solve"] += time.perf_counter() - tic
            timings["krylov"] = timings.get("krylov", 0) + count[0]
            ok = bool(np.isfinite(true) and true <= 10 * rtol)     # true residual; scipy checks a preconditioned one
            if count[0] > self.krylov_refactor or not ok:
                self._pre_stale = True       # refactor the compact Jacobian at the next use
            if ok:
                return dx
            if attempt == 0:
                tic = time.perf_counter()
                self._pre = _BorderedLU(info["compact"], self.C, self._pins, self.ordering, refine=False,
                                        perm=self._permutation(Jac))
                self._pre_key, self._pre_stale = key, False
                timings["factor"] += time.perf_counter() - tic
        log.warning("GMRES did not reach rtol %.1e (true %.1e after %d its, code %d): direct LU for this step",
                    rtol, true, count[0], code)
        tic = time.perf_counter()
        lu = _BorderedLU(Jac, self.C, self._pins, self.ordering, perm=self._permutation(Jac))
        dx = -lu.solve(r)
        timings["factor"] += time.perf_counter() - tic
        return dx

    # ------------------------------------------------------------------ Newton
    def _newton(self, x, W, Kr, dt, F_old, timings, shift=None, tolerance=None, max_iterations=None):
        """Damped Newton on R(x) − shift = 0; returns (x, info, iterations, history) or raises."""
        tolerance = self.tolerance if tolerance is None else tolerance
        max_iterations = self.max_iterations if max_iterations is None else max_iterations
        history = []

        def evaluate(xv, jac):
            tic = time.perf_counter()
            rv, Jv, iv = self.residual(xv, W, Kr, dt, F_old, with_jacobian=jac)
            timings["assembly"] += time.perf_counter() - tic
            if rv is not None and shift is not None:
                rv = rv - shift
            return rv, Jv, iv

        r, Jac, info = evaluate(x, True)
        if r is None:
            raise MechanicsError("initial guess has J0 <= 0 on some face", history, fatal=True)
        norm = np.linalg.norm(r) / info["force_scale"]
        history.append(norm)
        it = 0
        while norm > tolerance:
            if it >= max_iterations:
                raise MechanicsError(f"no convergence in {max_iterations} Newton iterations"
                                     f"{self._diagnose(info, W)}", history)
            try:
                dx = self._linear_solve(Jac, info, r, norm, timings)
            except RuntimeError as exc:
                raise MechanicsError(f"singular Jacobian at iteration {it} ({exc})", history) from exc
            if not np.all(np.isfinite(dx)):
                raise MechanicsError(f"non-finite Newton step at iteration {it}", history)
            step, accepted = 1.0, False
            r_norm = np.linalg.norm(r)
            for _ in range(30):
                x_try = x + step * dx
                r_try, _, info_try = evaluate(x_try, False)
                if r_try is not None:
                    n_try = np.linalg.norm(r_try) / info_try["force_scale"]
                    # Armijo on the unscaled norm (the force scale moves with the viscous part)
                    if np.linalg.norm(r_try) <= (1.0 - 1e-4 * step) * r_norm or n_try <= tolerance:
                        accepted = True
                        break
                step *= 0.5
            it += 1
            if not accepted:
                history.append(float("nan"))
                raise MechanicsError(f"line search failed at iteration {it} (no decrease down to step {step:.1e})"
                                     f"{self._diagnose(info, W)}", history)
            x, r, info, norm = x_try, r_try, info_try, n_try
            history.append(norm)
            if norm > tolerance:
                r, Jac, info = evaluate(x, True)
            log.debug("newton %d: step %.3g rel residual %.3e", it, step, norm)
        return x, info, it, history

    def _homotopy(self, x_start, direct, prev_loads, W, Kr, dt, F_old, timings):
        """Load continuation with a Newton-homotopy correction, s: 0 → 1 in adaptive steps::

            R(x; W_s, K_s) − (1 − s) R(x_start; W_prev, K_prev) = 0,   W_s = W_prev + s (W − W_prev)

        W_prev, K_prev are the fields the starting state was solved with (stored in its
        MechanicsResult), else the target fields (pure Newton homotopy).  x_start solves the
        s = 0 problem exactly; s = 1 is the true problem.  Used only when the direct Newton fails
        (snap-through of a raft under a large load increment, say).  Every Newton iteration, the
        failed direct ones included, is counted; if the step in s falls below 1/256 the solve
        fails with all residual histories.
        """
        n = self.geo.n_cells
        W1 = np.broadcast_to(np.asarray(W, dtype=float), (n,))
        K1 = np.broadcast_to(np.asarray(Kr, dtype=float), (n,))
        W0, K0 = (W1, K1) if prev_loads is None else prev_loads
        r0, _, _ = self.residual(x_start, W0, K0, dt, F_old)
        if r0 is None:
            raise MechanicsError(f"continuation: start state invalid (direct Newton: {direct})",
                                 direct.residual_history)
        history = list(direct.residual_history)
        total = max(len(history) - 1, 0)
        s, ds, x = 0.0, 0.25, x_start
        steps = 0
        info = None
        while s < 1.0:
            s_try = min(1.0, s + ds)
            last = s_try >= 1.0
            try:
                x_new, info, it, hist = self._newton(x, W0 + s_try * (W1 - W0), K0 + s_try * (K1 - K0), dt, F_old,
                                                     timings, shift=(1.0 - s_try) * r0,
                                                     tolerance=self.tolerance if last else 1e-6)
            except MechanicsError as exc:
                total += max(len(exc.residual_history) - 1, 0)
                history += exc.residual_history
                ds *= 0.5
                if ds < 1.0 / 256:
                    raise MechanicsError(f"continuation stalled at s = {s:.4f} (direct Newton: {direct})",
                                         history) from exc
                continue
            total += it
            history += hist
            steps += 1
            s, x = s_try, x_new
            ds = min(2.0 * ds, 1.0)
        timings["continuation_steps"] = steps
        return x, info, total, history

    def solve(self, W, Kr, dt=None, u_old=None, u_guess=None, continuation=None,
              face_F_old=None) -> MechanicsResult:
        """Solve for u; ``dt=None`` is elastic, else one implicit step of the Kelvin–Voigt rate
        Ḟ0 = (F0 − F_old)/dt.

        Parameters
        ----------
        W, Kr : cell arrays (n_cells,) or scalars
        dt : float or None
            The effective step of the rate.  Backward Euler: the step itself.  BDF2 (any
            multistep rate Ḟ = (a0 F + a1 F_n + a2 F_n−1)/Δt) is the same formula with
            dt = Δt/a0 and F_old = −(a1 F_n + a2 F_n−1)/a0 (``face_F_old``).
        u_old : MechanicsResult, Newton vector, (n_cells, 2) array, or None (rest state)
            The state the step starts from (its face F0 is F_old unless ``face_F_old`` is given).
        u_guess : same kinds; default ``u_old``.
        continuation : bool or None
            Fall back to load continuation when direct Newton fails (None: the solver's setting).
        face_F_old : (n_faces, 2, 2) array or None
            F_old of the rate, overriding the face F0 of ``u_old``.
        """
        t0 = time.perf_counter()
        g = self.geo
        if dt is not None:
            if self.law is None:
                raise ValueError("a viscous step (dt given) needs a viscosity law")
            if not dt > 0:
                raise ValueError(f"dt must be > 0, got {dt}")
        x_old = self._state_from(u_old)
        if face_F_old is not None:
            F_old = np.asarray(face_F_old, dtype=float).reshape(g.n_faces, 2, 2)
        else:
            F_old = (u_old.face_F if isinstance(u_old, MechanicsResult) else self.face_F(x_old))
        x = self._state_from(u_guess) if u_guess is not None else x_old.copy()
        timings = {"assembly": 0.0, "factor": 0.0, "solve": 0.0}
        args = (W, Kr, dt, F_old, timings)
        try:
            x, info, it, history = self._newton(x, *args)
        except MechanicsError as direct:
            if not (self.continuation if continuation is None else continuation) or direct.fatal:
                raise
            start = u_guess if u_guess is not None else u_old
            prev = (start.loads if isinstance(start, MechanicsResult) else None)
            log.info("mechanics: direct Newton failed (%s); continuation", direct)
            x0 = self._state_from(u_guess) if u_guess is not None else x_old.copy()
            x, info, it, history = self._homotopy(x0, direct, prev, *args)
        result = self._result(x, info, W, Kr, dt, it, history, time.perf_counter() - t0)
        result.timings = timings
        result.continuation_steps = timings.pop("continuation_steps", 0)
        n = g.n_cells
        result.loads = (np.array(np.broadcast_to(np.asarray(W, dtype=float), (n,))),
                        np.array(np.broadcast_to(np.asarray(Kr, dtype=float), (n,))))
        log.debug("mechanics: %d Newton iterations, rel. residual %.2e, %.2f s", it, history[-1], result.seconds)
        return result

    def _diagnose(self, info, W):
        """Hint for a failed solve: the homogeneous area stiffness dT/dJ0 = G(1 + 2 J0⁻³) − W/J0² per face."""
        J = info["J"]
        Wf, _ = self._face_fields(W, 1.0)
        k = self.G * (1.0 + 2.0 * J ** -3) - Wf / J ** 2
        msg = f" (at the last iterate J0 in [{J.min():.3g}, {J.max():.3g}]"
        if np.any(k < 0):
            msg += (f"; area stiffness G(1 + 2/J0³) − W/J0² < 0 on {int(np.sum(k < 0))} faces, min {k.min():.3g} MPa:"
                    f" W (max {np.max(Wf):.3g} MPa) beats the membrane's area stiffness (W ≳ E = 3G = "
                    f"{3 * self.G:.3g} MPa at rest), the equilibrium is unstable or absent")
        return msg + ")"

    def _result(self, x, info, W, Kr, dt, iterations, history, seconds):
        F = info["F"]
        u, ub, lam = self._unpack(x)
        M = self._cell_face_mean
        Fc = np.stack([M @ F[:, i, j] for i in range(2) for j in range(2)], axis=1).reshape(-1, 2, 2)
        J0 = _det(Fc)
        phi = 1.0 / J0
        trC = np.einsum("cij,cij->c", Fc, Fc) + phi ** 2
        if self.law is not None:
            eta = np.asarray(self.law.value(trC), dtype=float) * np.ones_like(J0)
        else:
            eta = np.full_like(J0, np.nan)
        sigma = np.matmul(info["P"], np.swapaxes(F, 1, 2)) / info["J"][:, None, None]
        mean_f = 0.5 * (sigma[:, 0, 0] + sigma[:, 1, 1])
        dev = sigma - mean_f[:, None, None] * np.eye(2)
        shear_f = np.sqrt(0.5 * np.einsum("fij,fij->f", dev, dev))
        return MechanicsResult(u=u, u_boundary=ub, J0=J0, phi=phi, trC=trC, eta=eta,
                               mean_stress=M @ mean_f, shear_stress=M @ shear_f, face_F=F,
                               iterations=iterations, residual_history=list(history), converged=True,
                               multipliers=lam.copy(), state=x.copy(), seconds=seconds)
