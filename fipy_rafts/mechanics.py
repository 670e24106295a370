"""Finite-strain visco-hyperelastic membrane: cell-centred finite volumes and Newton (model guide §2, §5, §9).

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
  the chain rule, J_ik = 𝔻 diag(∂(K|f|P0 N)_i/∂F_kl) 𝔾_l (plus the
  follower-traction derivative; the constraint rows are bordered), with
  ∂P0/∂F derived analytically (neo-Hookean + W term + viscous term + η(tr C)
  derivative; checked against finite differences in the tests).  Its
  sparsity pattern never changes: it is computed once, with the sparse map
  from the per-face tangent coefficients to the CSC data
  (:class:`~fipy_rafts.fv_operators.BlockProductPattern`), so that each
  assembly is one sparse–dense product and one gather.

Why scipy.sparse rather than FiPy terms: FiPy's ``DiffusionTerm`` has no
second-order non-orthogonal correction for tensor/vector coefficients
(measured: first order, tens of sweeps, and FiPy issue #361, a crash for
(2,2,2,2) coefficients), and FiPy re-assembles matrices every sweep.  The
operators are therefore assembled with scipy.sparse directly on FiPy's mesh
geometry (cell centres, face centres/normals/areas, face–cell connectivity),
and the Newton matrix is the exact Jacobian of the discrete residual.

Solver
------
Newton with the exact assembled Jacobian.  Linear systems: either a sparse LU
of the bordered Jacobian (the pinned Jacobian factorised by
:class:`~fipy_rafts.sparse_direct.DirectSolver` — SuperLU in the geometric
nested-dissection order, or PARDISO when installed — with the pattern's
ordering and symbolic analysis computed once and reused by every
factorisation, plus a 6×6 Schur step for the multipliers), or — default above
8000 cells — GMRES on the exact Jacobian preconditioned by the LU of the
*compact* Jacobian (same tangent, two-point face gradients only:
face-neighbour stencil, ≈4× less fill; the approach of Cardiff et al. 2025 for
cell-centred FV solid mechanics, here with the exact rather than a
finite-difference Jacobian-vector product), reused across iterations and time
steps while it stays effective.  Backtracking line search on the residual norm
(Armijo, step halving; steps that make any face J0 ≤ 0 are rejected).
Convergence: ‖R‖₂ ≤ tolerance · S with the force scale::

    S = ‖(|W_f| + |p_o| + η_f |F_f − F_old,f|/dt) K_r,f |f|‖ + ‖b A‖ + ‖t_extra |b|‖ + 1e-6 G ‖K_r,f |f|‖

(the applied and internal "active" forces, independent of the initial guess;
the viscous part is the viscous force of the current step; the last term an
absolute floor), constraint rows included in R.  On failure
:class:`MechanicsError` is raised with the residual history; an unconverged
field is never returned as converged.

Factor reuse (``jacobian_reuse=True``, LU): modified Newton.  The bordered LU
of the last exact Jacobian is kept, across iterations and across solves with
the same law, moduli and kind of step (elastic or viscous; W, K_r, dt and the
state may differ).  Each iteration first tries x ← x − J̃⁻¹ R(x) with the kept
factor J̃ (no line search) and accepts it only if ‖R‖ drops by the factor
θ = ``reuse_contraction`` (or meets the tolerance); otherwise the step is
discarded, the Jacobian is factorised at x and an exact damped Newton step is
taken.  An accepted reused step also drops the kept factor when more than
:data:`REUSE_MAX_REMAINING` steps would still be needed at its observed
contraction (a count, so the iteration path does not depend on the machine's
load).  With ``factor_across_steps`` the factor also outlives the time step (the stepper's
:meth:`MechanicsSolver.drop_kept_factor` keeps it), and the owner checkpoints its linearisation point
and loads (:meth:`MechanicsSolver.kept_state`), from which a restart rebuilds the same factor.
The stopping test is the same ‖R‖ ≤ tol · S,
so a converged result is the same discrete solution as with exact Newton (to
the tolerance); a rejected reuse costs one residual evaluation and one solve.
Partial solves (``solve(..., max_iterations=k, require_convergence=False)``)
return the iterate after k corrections with ``converged`` telling whether it
meets the solver's tolerance, e.g. one cheap correction per coupling sweep.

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
import math
import logging
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .constitutive import cofactor, determinant, follower_traction, nominal_stress_and_tangent
from .fv_operators import (BlockProductPattern, FVGeometry, face_gradient_operators, face_interpolation_operator,
                           face_normal_difference_operators, fv_geometry, nested_dissection_order)
from .sparse_direct import BACKENDS, DirectSolver

log = logging.getLogger(__name__)

__all__ = ["MechanicsSolver", "MechanicsResult", "MechanicsError"]


#: a kept factor is dropped when more reused steps than this would still be needed (one reused step,
#: a triangular solve and a residual, costs about a quarter of a factorisation with assembly at
#: 3k–12k cells, runs/bench_mechanics.py)
REUSE_MAX_REMAINING = 4


class MechanicsError(RuntimeError):
    """Newton failed; ``residual_history`` holds the relative residuals."""

    def __init__(self, message, residual_history=(), fatal=False):
        self.residual_history = list(residual_history)
        self.fatal = fatal
        hist = ", ".join(f"{r:.3e}" for r in self.residual_history)
        super().__init__(f"{message}; relative residual history: [{hist}]")


# --------------------------------------------------------------------------- results

@dataclasses.dataclass
class MechanicsResult:
    """Converged mechanics state.

    Attributes
    ----------
    u : (n_cells, 2)       cell-centred displacement (µm)
    u_boundary : (n_b, 2)  displacement at the rim face centres
    rim_u_R : (n_b,)  radial displacement u_R = u · N at the rim face centres (µm)
    rim_phi : (n_b,)  thickness stretch φ = 1/J0 of the rim faces' F0
    rim_points : (n_b, 2)  the rim face centres (reference positions, µm)
    J0, phi, trC, eta : (n_cells,)   cell values (mean of the cell's face F0)
    mean_stress, shear_stress : (n_cells,)  ½ tr σ and |dev σ|/√2 of σ = J0⁻¹ P0 F0ᵀ (MPa)
    face_F : (n_faces, 2, 2)  face deformation gradients (the state for the next viscous step)
    iterations : int   Newton corrections (reused-factor steps included)
    residual_history : list of float   relative residuals ‖R‖/S, one per Newton iterate
    converged : bool   ‖R‖/S ≤ the solver's tolerance (False only after a partial solve)
    multipliers : (3,)  Lagrange multipliers (force/area, force/area, torque/area scale)
    state : (2 n_points + 3,)  the full Newton vector (cells, rim faces, multipliers)
    seconds : float  wall time of the solve
    continuation_steps : int  homotopy stages used (0: the direct Newton converged)
    loads : (W, Kr) cell arrays this state was solved with (the start of a continuation)
    timings : dict  seconds spent in residual/Jacobian assembly ("assembly"), factorisations with their
        border columns ("factor") and further solves ("solve"); counts of factorisations
        ("factorizations"), reused-factor steps tried ("reused_steps") and rejected
        ("rejected_reuse"), GMRES iterations ("krylov")
    """
    u: np.ndarray
    u_boundary: np.ndarray
    rim_u_R: np.ndarray
    rim_phi: np.ndarray
    rim_points: np.ndarray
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


@dataclasses.dataclass(frozen=True)
class _Loads:
    """Constants of one solve: face W (MPa), K_r,f |f| (µm), the rate's dt and F_old (None: elastic)."""
    Wf: np.ndarray
    scale: np.ndarray
    dt: float
    F_old: np.ndarray


# --------------------------------------------------------------------------- bordered linear solve

def pinned(J, pins):
    """A = J + σ E Eᵀ and σ = mean |diag J| (E selects the ``pins``), as used by :class:`_BorderedLU`."""
    sigma = float(np.abs(J.diagonal()).mean())
    E = sp.csc_matrix((np.ones(len(pins)), (pins, np.arange(len(pins)))), shape=(J.shape[0], len(pins)))
    return (J + sigma * (E @ E.T)).tocsc(), sigma


class _BorderedLU:
    """Solve [[J, Cᵀ], [C, 0]] [dx; dλ] = [b1; b2] with one sparse LU of a pinned J.

    The Lagrange rows/columns are dense (means over all cells) and ruin the
    fill of a direct factorisation, and J alone is (nearly) singular (rigid
    modes).  Factor A = J + σ E Eᵀ instead, E selecting three pinned degrees
    of freedom (u_x, u_y at a central cell, u_y at a cell at x = R/2), σ the
    mean |diag J|; then with Y = A⁻¹[b1, E, Cᵀ] the bordered system reduces to
    a 6×6 system for μ = Eᵀdx and dλ (exact algebra, no approximation)::

        dx = Y_b + σ Y_E μ − Y_C dλ,   μ = Eᵀ dx,   C dx = b2

    Parameters
    ----------
    A : sparse (n, n)   the pinned matrix (see :func:`pinned`)
    sigma : float
    C : sparse (3, n)   constraint rows
    pins : (3,) int
    direct : DirectSolver   factorises A (its previous factorisation is replaced)
    rhs : (n + 3,) array or None
        A first right-hand side, solved together with E and Cᵀ (one multi-column solve);
        its solution is ``self.solution``.
    """

    def __init__(self, A, sigma, C, pins, direct, rhs=None):
        n = A.shape[0]
        self.direct = direct.factorize(A)
        self.sigma = sigma
        self.C = C
        self.pins = pins
        columns = np.zeros((n, 6 if rhs is None else 7))
        columns[pins, np.arange(3)] = 1.0
        columns[:, 3:6] = C.T.toarray()
        if rhs is not None:
            columns[:, 6] = rhs[:n]
        Y = self.direct.solve(columns)
        self.YE, self.YC = Y[:, :3], Y[:, 3:6]
        M = np.zeros((6, 6))
        M[:3, :3] = np.eye(3) - sigma * self.YE[pins]
        M[:3, 3:] = self.YC[pins]
        M[3:, :3] = sigma * (C @ self.YE)
        M[3:, 3:] = -(C @ self.YC)
        self.M = M
        self.solution = None if rhs is None else self._combine(Y[:, 6], rhs[n:])

    def solve(self, rhs):
        n = self.YE.shape[0]
        return self._combine(self.direct.solve(rhs[:n]), rhs[n:])

    def _combine(self, Yb, b2):
        """[dx; dλ] from Y_b = A⁻¹ b1 and the constraint right-hand side b2."""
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
    shear_modulus : float, keyword only
        G = E/3 (MPa) — the shear modulus, not Young's modulus E.  All physical arguments are
        keyword only.
    outer_pressure : float
        p_o (MPa) of the follower traction (default 0: no outer pressure).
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
        8000 cells or with ``jacobian_reuse``, GMRES above (per Newton iteration the cheaper of the
        two on single solves, ``runs/bench_mechanics.py``).
    krylov_refactor : int
    coefficient_interpolation : {"linear", "mean"}
        Face values of W and K_r: second-order linear reconstruction (default) or the mean of
        the two cells (the cell value on the rim).
    continuation : bool
        If the direct Newton fails, retry with a Newton homotopy from the initial guess
        (R(x) − (1 − s) R(x0) = 0, s → 1 adaptively); iterations of all stages are counted.
    ordering : {"nd", "symmetric", "colamd"}
        Fill-reducing ordering of the SuperLU backend: "nd" = geometric nested dissection of the
        points (:func:`~fipy_rafts.fv_operators.nested_dissection_order`, both components of a
        point together), "symmetric" = minimum degree on Aᵀ + A, both in SuperLU's symmetric mode
        (diagonal pivots preferred, threshold 0.1); "colamd" = COLAMD with partial pivoting.
        Computed once (the Jacobian's pattern never changes).  PARDISO orders by itself.
    direct_backend : {"auto", "superlu", "pardiso"}
        Sparse LU backend (:class:`~fipy_rafts.sparse_direct.DirectSolver`; "auto": PARDISO when
        the optional pypardiso is installed, else SuperLU).
    jacobian_reuse : bool
        Modified Newton with the last factorised Jacobian (module docstring, "Factor reuse"):
        a step with the kept factor is accepted when it reduces ‖R‖ by ``reuse_contraction``,
        otherwise the Jacobian is refactorised at the current iterate and an exact damped Newton
        step is taken.  The kept factor lives across solves with the same law and the same kind
        of step (elastic or viscous).  LU only.
    reuse_contraction : float
        θ in (0, 1): the residual reduction a reused-factor step must reach.
    factor_across_steps : bool
        With ``jacobian_reuse``: :meth:`drop_kept_factor` (the stepper's end of a step) keeps the
        factor, so the next time step starts with it.  The owner must then checkpoint
        :meth:`kept_state` and restore it with :meth:`set_kept_state` (the factor is rebuilt from
        its linearisation point and loads, bit for bit), or a resumed run would differ.
    """

    def __init__(self, mesh, *, shear_modulus, outer_pressure=0.0, viscosity_law=None, radius=None,
                 tolerance=1e-8, max_iterations=20, body_force=None, boundary_traction=None,
                 linear_solver="auto", ordering="nd", krylov_refactor=12, continuation=True,
                 coefficient_interpolation="linear", direct_backend="auto", jacobian_reuse=False,
                 reuse_contraction=0.5, factor_across_steps=False):
        self.mesh = mesh
        fmesh = getattr(mesh, "fipy", mesh)
        self.geo: FVGeometry = fv_geometry(fmesh)
        g = self.geo
        self.G = float(shear_modulus)
        self.p_o = float(outer_pressure)
        if not (math.isfinite(self.G) and self.G > 0):
            raise ValueError(f"MechanicsSolver: shear_modulus must be a finite number > 0 MPa, got {shear_modulus!r}")
        if not (math.isfinite(self.p_o) and self.p_o >= 0):
            raise ValueError(f"MechanicsSolver: outer_pressure must be a finite number >= 0 MPa, got "
                             f"{outer_pressure!r}")
        self.law = viscosity_law
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        if ordering not in ("nd", "symmetric", "colamd"):
            raise ValueError(f"ordering must be 'nd', 'symmetric' or 'colamd', got {ordering!r}")
        self.ordering = ordering
        if linear_solver not in ("auto", "lu", "gmres"):
            raise ValueError(f"linear_solver must be 'auto', 'lu' or 'gmres', got {linear_solver!r}")
        if linear_solver == "auto":
            linear_solver = "lu" if g.n_cells < 8000 or jacobian_reuse else "gmres"
        self.linear_solver = linear_solver
        if direct_backend not in BACKENDS:
            raise ValueError(f"direct_backend must be one of {BACKENDS}, got {direct_backend!r}")
        if not 0.0 < reuse_contraction < 1.0:
            raise ValueError(f"reuse_contraction must be in (0, 1), got {reuse_contraction}")
        if jacobian_reuse and linear_solver == "gmres":
            raise ValueError("jacobian_reuse needs linear_solver='lu' (GMRES reuses its own preconditioner)")
        self.jacobian_reuse = bool(jacobian_reuse)
        self.reuse_contraction = float(reuse_contraction)
        self.krylov_refactor = int(krylov_refactor)
        self.continuation = bool(continuation)
        self.body_force = None if body_force is None else np.asarray(body_force, dtype=float).reshape(g.n_cells, 2)
        self.boundary_traction = (None if boundary_traction is None
                                  else np.asarray(boundary_traction, dtype=float).reshape(g.n_boundary, 2))
        self.Gx, self.Gy = face_gradient_operators(g)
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
        self.sel_b = sp.csr_matrix((np.ones(nb), (np.arange(nb), g.boundary_face_ids)), shape=(nb, nf))
        xb = g.face_centers[g.boundary_face_ids]
        self.rim_normals = g.face_normals[g.boundary_face_ids]
        self.rim_radius = np.linalg.norm(xb, axis=1) if radius is None else np.full(nb, float(radius))
        self.rim_lengths = g.face_areas[g.boundary_face_ids]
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
        # Jacobian patterns and direct solvers: built at the first Jacobian (the pattern never changes)
        self._backend = direct_backend
        self._patterns = {}
        self._direct = {}
        self._perm = None
        self._kept = None          # (key, _BorderedLU) of the last exact Jacobian (jacobian_reuse)
        self._kept_point = None    # (x, _Loads) at which that Jacobian was factorised
        self.factor_across_steps = bool(factor_across_steps) and self.jacobian_reuse
        self._pre, self._pre_key, self._pre_stale = None, None, False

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
            ub = arr[g.face_cells[0, g.boundary_face_ids]]
            x = self._pack(arr, ub)
            for _ in range(3):   # fixed-point refinement of the rim extrapolation
                F = self.face_F(x)
                P = g.face_cells[0, g.boundary_face_ids]
                d = g.face_centers[g.boundary_face_ids] - g.cell_centers[P]
                ub = arr[P] + np.einsum("bij,bj->bi", F[g.boundary_face_ids] - np.eye(2), d)
                x = self._pack(arr, ub)
            return x
        raise ValueError(f"cannot interpret a state of shape {arr.shape}")

    # ------------------------------------------------------------------ residual and Jacobian
    def _loads(self, W, Kr, dt, F_old):
        """The per-solve constants: face W, K_r |f|, the rate's step and F_old."""
        Wf, Kf = self._face_fields(W, Kr)
        return _Loads(Wf, Kf * self.geo.face_areas, dt, None if dt is None else F_old)

    def residual(self, x, W, Kr, dt=None, F_old=None, *, with_jacobian=False):
        """Residual vector (cells x, rim x, cells y, rim y, constraints) and optionally its Jacobian.

        The Jacobian is ∂R/∂u without the constraint rows and columns (the bordered solve adds
        them), a CSC matrix on [u_x points, u_y points] in the fixed pattern of
        :class:`~fipy_rafts.fv_operators.BlockProductPattern`."""
        r, info = self._evaluate(x, self._loads(W, Kr, dt, F_old), tangent=with_jacobian)
        if r is None:
            return None, None, None
        if not with_jacobian:
            return r, None, info
        return r, self._pattern("full").matrix(info["coefficients"]), info

    def _evaluate(self, x, loads, tangent):
        """R(x) and the face state; with ``tangent`` also the Jacobian coefficients c (n_f + n_b, 2, 2, 3).

        Returns (None, None) when some face has J0 ≤ 0."""
        g = self.geo
        nc, npt = g.n_cells, g.n_points
        F = self.face_F(x)
        J = determinant(F)
        if np.any(J <= 0):
            return None, None
        viscous = loads.dt is not None
        P, A, eta, trC = nominal_stress_and_tangent(F, self.G, loads.Wf, self.law if viscous else None,
                                                     loads.F_old, loads.dt, tangent=tangent)
        scale = loads.scale
        flux = scale[:, None] * np.einsum("fij,fj->fi", P, g.face_normals)
        u, ub, lam = self._unpack(x)
        bf = g.boundary_face_ids
        Nb = self.rim_normals
        uR = np.einsum("bi,bi->b", ub, Nb)
        Jb = J[bf]
        T = follower_traction(self.p_o, uR / self.rim_radius, Jb)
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
        info = dict(F=F, J=J, P=P, eta=eta, trC=trC, constraint=cons, dt=loads.dt,
                    force_scale=self._force_scale(F, loads.Wf, scale, eta, loads.dt, loads.F_old))
        if tangent:
            info["coefficients"] = self._coefficients(F, J, A, T, scale)
        return r, info

    def _coefficients(self, F, J, A, T, scale):
        """Jacobian coefficients c[e, i, k, l] of :meth:`_pattern` (e: faces, then rim faces).

        Faces (cell rows):  c[f, i, k, l] = ∂(K_r |f| P0 N)_i/∂F_kl = K_r,f |f| A_ijkl N_j   (l = x, y)
        Rim faces (rim rows), adding the follower traction |b| T N with dT/dF = −(T/J) cof F and
        dT/du_b,k = p_o N_k/(R J)::

            c[b, i, k, l] = c[f_b, i, k, l] + |b| (T/J) N_i cof(F)_kl,   c[b, i, k, 2] = −|b| N_i p_o N_k/(R J)
        """
        g = self.geo
        nf, nb = g.n_faces, g.n_boundary
        bf = g.boundary_face_ids
        Nb = self.rim_normals
        B = scale[:, None, None, None] * np.einsum("fijkl,fj->fikl", A, g.face_normals)
        Jb = J[bf]
        c = np.zeros((nf + nb, 2, 2, 3))
        c[:nf, :, :, :2] = B
        c[nf:, :, :, :2] = B[bf] + ((self.rim_lengths * T / Jb)[:, None, None, None] * Nb[:, :, None, None]
                                    * cofactor(F[bf])[:, None, :, :])
        dT_du = (self.rim_lengths * self.p_o / (self.rim_radius * Jb))[:, None] * Nb
        c[nf:, :, :, 2] = -Nb[:, :, None] * dT_du[:, None, :]
        return c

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

    def _pattern(self, kind):
        """The fixed Jacobian pattern, "full" (face gradients 𝔾) or "compact" (two-point part only).

        J_ik = L diag(c_ik0) R_x + L diag(c_ik1) R_y + L diag(c_ik2) R_T over the faces followed by
        the rim faces: L = [𝔻 0; 0 I] (cell divergence, rim rows), R_a = [𝔾_a; 𝔾_a on the rim faces],
        R_T = [0; the rim point of each rim face] (the follower term's u_b dependence)."""
        pattern = self._patterns.get(kind)
        if pattern is None:
            g = self.geo
            nc, nb, nf, npt = g.n_cells, g.n_boundary, g.n_faces, g.n_points
            Gl = (self.Gx, self.Gy) if kind == "full" else face_normal_difference_operators(g)
            L = sp.block_diag([self.div, sp.identity(nb)], format="csc")
            rim_point = sp.csr_matrix((np.ones(nb), (np.arange(nb), nc + np.arange(nb))), shape=(nb, npt))
            R = [sp.vstack([G, self.sel_b @ G]) for G in Gl] + [sp.vstack([sp.csr_matrix((nf, npt)), rim_point])]
            pattern = BlockProductPattern(L, R)
            if np.any(pattern.diagonal < 0):
                raise RuntimeError("Jacobian pattern lacks diagonal entries")
            self._patterns[kind] = pattern
        return pattern

    def _nd_permutation(self):
        """Nested-dissection order of the unknowns, both components of a point together (computed once)."""
        if self._perm is None:
            graph = self._pattern("full").block_pattern
            order = nested_dissection_order(self.geo.point_coordinates, graph + graph.T)
            npt = self.geo.n_points
            self._perm = np.stack([order, order + npt], axis=1).ravel()
        return self._perm

    def _direct_solver(self, kind):
        """The DirectSolver of the full or compact Jacobian (one each: both factors may be live)."""
        solver = self._direct.get(kind)
        if solver is None:
            ordering = {"nd": self._nd_permutation, "symmetric": "mmd", "colamd": "colamd"}[self.ordering]
            solver = DirectSolver(ordering() if callable(ordering) else ordering, backend=self._backend,
                                  diag_pivot_thresh=0.1, refine=0)
            self._direct[kind] = solver
        return solver

    @property
    def direct_backend(self) -> str:
        """The sparse LU backend in use ("superlu" or "pardiso")."""
        return self._direct_solver("full").backend

    def _bordered(self, info, kind, timings, rhs=None):
        """Bordered LU of the pinned Jacobian (``kind`` "full" or "compact") at the state of ``info``
        (with ``rhs``: its solution in ``.solution``, from the same multi-column solve)."""
        tic = time.perf_counter()
        pattern = self._pattern(kind)
        data = pattern.data(info["coefficients"])
        sigma = float(np.abs(data[pattern.diagonal]).mean())
        data[pattern.diagonal[self._pins]] += sigma
        A = pattern.matrix(None, data=data)
        toc = time.perf_counter()
        timings["assembly"] += toc - tic
        lu = _BorderedLU(A, sigma, self.C, self._pins, self._direct_solver(kind), rhs=rhs)
        timings["factor"] += time.perf_counter() - toc
        timings["factorizations"] += 1
        return lu

    def drop_kept_factor(self, force=False):
        """Forget the kept Jacobian factor (modified Newton starts from a fresh Jacobian); with
        ``factor_across_steps`` only when ``force``."""
        if force or not self.factor_across_steps:
            self._kept = None

    def kept_state(self) -> dict:
        """What rebuilds the kept factor (:meth:`set_kept_state`): its linearisation point ``x`` and
        loads (face W, K_r |f|, the rate's dt and F_old; ``viscous`` 0/1); empty without a kept factor."""
        if self._kept is None or self._kept_point is None:
            return {}
        x, loads = self._kept_point
        out = {"x": np.array(x), "Wf": np.array(loads.Wf), "scale": np.array(loads.scale),
               "viscous": np.array(float(loads.dt is not None))}
        if loads.dt is not None:
            out.update(dt=np.array(float(loads.dt)), F_old=np.array(loads.F_old))
        return out

    def set_kept_state(self, state: dict):
        """Rebuild the kept factor of :meth:`kept_state` (the same matrix, so the same factor); an
        empty dict drops it."""
        self._kept = self._kept_point = None
        if not state or "x" not in state:
            return
        viscous = bool(float(state["viscous"]))
        loads = _Loads(np.array(state["Wf"], dtype=float), np.array(state["scale"], dtype=float),
                       float(state["dt"]) if viscous else None,
                       np.array(state["F_old"], dtype=float) if viscous else None)
        x = np.array(state["x"], dtype=float)
        r, info = self._evaluate(x, loads, True)
        if r is None:
            raise MechanicsError("kept factor: its linearisation point has J0 <= 0 on some face", fatal=True)
        timings = {"assembly": 0.0, "factor": 0.0, "solve": 0.0, "factorizations": 0}
        # the same multi-column solve as in Newton (the Newton step's column, here zero, beside E and Cᵀ)
        lu = self._bordered(info, "full", timings, rhs=np.zeros_like(r))
        self._kept = (self._reuse_key(loads.dt), lu)
        self._kept_point = (x, loads)

    def _reuse_key(self, dt):
        """Kept factors are reused for the same law, moduli and kind of step (elastic or viscous)."""
        return (dt is None, id(self.law), self.G, self.p_o)

    # ------------------------------------------------------------------ linear solves
    def _linear_solve(self, info, r, rel_residual, timings):
        """Newton step: bordered sparse LU, or GMRES on the exact Jacobian preconditioned by the
        bordered LU of the compact (two-point, face-neighbour) Jacobian."""
        if self.linear_solver == "lu":
            lu = self._bordered(info, "full", timings, rhs=r)
            if self.jacobian_reuse:
                self._kept = (self._reuse_key(info["dt"]), lu)
            return -lu.solution
        key = (dt_key := info.get("dt"), id(self.law) if dt_key is not None else None)
        if self._pre is None or self._pre_key != key or self._pre_stale:
            self._pre = self._bordered(info, "compact", timings)
            self._pre_key, self._pre_stale = key, False
            timings["preconditioner_factorisations"] = timings.get("preconditioner_factorisations", 0) + 1
        tic = time.perf_counter()
        Jac = self._pattern("full").matrix(info["coefficients"])
        timings["assembly"] += time.perf_counter() - tic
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
                self._pre = self._bordered(info, "compact", timings)
                self._pre_key, self._pre_stale = key, False
        log.warning("GMRES did not reach rtol %.1e (true %.1e after %d its, code %d): direct LU for this step",
                    rtol, true, count[0], code)
        return -self._bordered(info, "full", timings, rhs=r).solution

    # ------------------------------------------------------------------ Newton
    def _reused_step(self, x, r, loads, evaluate, tolerance, timings):
        """One modified-Newton step with the kept factor: (x, r, info, norm) if it contracts enough, else None.

        A step is accepted when ‖R_new‖ ≤ θ ‖R‖ (θ = ``reuse_contraction``) or R_new meets the
        tolerance.  After an accepted step the kept factor is dropped (the next iteration refactors)
        when the steps still needed at the observed contraction ρ, log(tol S/‖R_new‖)/log ρ, exceed
        :data:`REUSE_MAX_REMAINING` (a count, not a timing, so that the iteration path and the result
        do not depend on the machine's load)."""
        if self._kept is None or self._kept[0] != self._reuse_key(loads.dt):
            return None
        tic = time.perf_counter()
        dx = -self._kept[1].solve(r)
        timings["solve"] += time.perf_counter() - tic
        timings["reused_steps"] += 1
        if np.all(np.isfinite(dx)):
            r_try, info_try = evaluate(x + dx, False)
            if r_try is not None:
                scale = info_try["force_scale"]
                r_new = np.linalg.norm(r_try)
                rho = r_new / np.linalg.norm(r)
                if rho <= self.reuse_contraction or r_new <= tolerance * scale:
                    if r_new > tolerance * scale and rho > 0.0:
                        remaining = np.log(tolerance * scale / r_new) / np.log(rho)
                        if remaining > REUSE_MAX_REMAINING:
                            self._kept = None
                    return x + dx, r_try, info_try, r_new / scale
        timings["rejected_reuse"] += 1
        self._kept = None
        return None

    def _newton(self, x, loads, timings, shift=None, tolerance=None, max_iterations=None,
                require_convergence=True):
        """Damped Newton on R(x) − shift = 0; returns (x, info, iterations, history) or raises.

        With ``require_convergence=False`` reaching ``max_iterations`` returns the last iterate."""
        tolerance = self.tolerance if tolerance is None else tolerance
        max_iterations = self.max_iterations if max_iterations is None else max_iterations
        history = []
        # exact Newton: trial points carry the tangent (the accepted one is the next linearisation);
        # with reuse the tangent is computed only when a factorisation needs it
        trial_tangent = not self.jacobian_reuse

        def evaluate(xv, tangent):
            tic = time.perf_counter()
            rv, iv = self._evaluate(xv, loads, tangent)
            timings["assembly"] += time.perf_counter() - tic
            if rv is not None and shift is not None:
                rv = rv - shift
            return rv, iv

        r, info = evaluate(x, trial_tangent)
        if r is None:
            raise MechanicsError("initial guess has J0 <= 0 on some face", history, fatal=True)
        norm = np.linalg.norm(r) / info["force_scale"]
        history.append(norm)
        it = 0
        while norm > tolerance:
            if it >= max_iterations:
                if not require_convergence:
                    break
                raise MechanicsError(f"no convergence in {max_iterations} Newton iterations"
                                     f"{self._diagnose(info, loads)}", history)
            if self.jacobian_reuse:
                reused = self._reused_step(x, r, loads, evaluate, tolerance, timings)
                if reused is not None:
                    x, r, info, norm = reused
                    it += 1
                    history.append(norm)
                    log.debug("newton %d (kept factor): rel residual %.3e", it, norm)
                    continue
            if "coefficients" not in info:
                _, info = evaluate(x, True)
            try:
                dx = self._linear_solve(info, r, norm, timings)
                if self.jacobian_reuse:
                    self._kept_point = (x.copy(), loads)
            except RuntimeError as exc:
                raise MechanicsError(f"singular Jacobian at iteration {it} ({exc})", history) from exc
            if not np.all(np.isfinite(dx)):
                raise MechanicsError(f"non-finite Newton step at iteration {it}", history)
            step, accepted = 1.0, False
            r_norm = np.linalg.norm(r)
            for _ in range(30):
                x_try = x + step * dx
                r_try, info_try = evaluate(x_try, trial_tangent)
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
                                     f"{self._diagnose(info, loads)}", history)
            x, r, info, norm = x_try, r_try, info_try, n_try
            history.append(norm)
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
        r0, _ = self._evaluate(x_start, self._loads(W0, K0, dt, F_old), tangent=False)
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
            loads = self._loads(W0 + s_try * (W1 - W0), K0 + s_try * (K1 - K0), dt, F_old)
            try:
                x_new, info, it, hist = self._newton(x, loads, timings, shift=(1.0 - s_try) * r0,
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

    def solve(self, W=0.0, Kr=1.0, dt=None, u_old=None, u_guess=None, continuation=None,
              face_F_old=None, *, tolerance=None, max_iterations=None, require_convergence=True) -> MechanicsResult:
        """Solve for u; ``dt=None`` is elastic, else one implicit step of the Kelvin–Voigt rate
        Ḟ0 = (F0 − F_old)/dt.

        Parameters
        ----------
        W, Kr : cell arrays (n_cells,) or scalars
            The thickening load W (MPa; default 0) and the remodelling Jacobian K_r (default 1: the
            initial fractions).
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
        tolerance : float or None
            Relative residual ‖R‖/S at which this call stops (None: the solver's ``tolerance``).
        max_iterations : int or None
            Newton corrections allowed in this call, reused-factor steps included (None: the
            solver's ``max_iterations``).
        require_convergence : bool
            True: not reaching the tolerance within ``max_iterations`` raises
            :class:`MechanicsError` (then continuation, if enabled).  False: the last iterate is
            returned instead (a partial solve, e.g. one correction per coupling sweep).

        Returns
        -------
        MechanicsResult
            ``converged`` is ‖R‖/S ≤ the solver's own ``tolerance`` at the returned state,
            whatever this call's ``tolerance`` and ``max_iterations``: an iteration that stops
            early on a partial solve reports False, and only a converged result is the answer of
            the discrete problem.  ``timings`` counts factorisations and reused-factor steps.
        """
        t0 = time.perf_counter()
        g = self.geo
        if dt is not None:
            if self.law is None:
                raise ValueError("a viscous step (dt given) needs a viscosity law")
            if not dt > 0:
                raise ValueError(f"dt must be > 0, got {dt}")
        if max_iterations is not None and max_iterations < 0:
            raise ValueError(f"max_iterations must be >= 0, got {max_iterations}")
        x_old = self._state_from(u_old)
        if face_F_old is not None:
            F_old = np.asarray(face_F_old, dtype=float).reshape(g.n_faces, 2, 2)
        else:
            F_old = (u_old.face_F if isinstance(u_old, MechanicsResult) else self.face_F(x_old))
        x = self._state_from(u_guess) if u_guess is not None else x_old.copy()
        timings = {"assembly": 0.0, "factor": 0.0, "solve": 0.0, "factorizations": 0, "reused_steps": 0,
                   "rejected_reuse": 0}
        try:
            x, info, it, history = self._newton(x, self._loads(W, Kr, dt, F_old), timings, tolerance=tolerance,
                                                max_iterations=max_iterations,
                                                require_convergence=require_convergence)
        except MechanicsError as direct:
            if not (self.continuation if continuation is None else continuation) or direct.fatal:
                raise
            start = u_guess if u_guess is not None else u_old
            prev = (start.loads if isinstance(start, MechanicsResult) else None)
            log.info("mechanics: direct Newton failed (%s); continuation", direct)
            x0 = self._state_from(u_guess) if u_guess is not None else x_old.copy()
            x, info, it, history = self._homotopy(x0, direct, prev, W, Kr, dt, F_old, timings)
        result = self._result(x, info, it, history, time.perf_counter() - t0)
        result.timings = timings
        result.continuation_steps = timings.pop("continuation_steps", 0)
        n = g.n_cells
        result.loads = (np.array(np.broadcast_to(np.asarray(W, dtype=float), (n,))),
                        np.array(np.broadcast_to(np.asarray(Kr, dtype=float), (n,))))
        log.debug("mechanics: %d Newton iterations (%d factorisations), rel. residual %.2e, %.2f s", it,
                  timings["factorizations"], history[-1], result.seconds)
        return result

    def _diagnose(self, info, loads):
        """Hint for a failed solve: the homogeneous area stiffness dT/dJ0 = G(1 + 2 J0⁻³) − W/J0² per face."""
        J = info["J"]
        Wf = loads.Wf
        k = self.G * (1.0 + 2.0 * J ** -3) - Wf / J ** 2
        msg = f" (at the last iterate J0 in [{J.min():.3g}, {J.max():.3g}]"
        if np.any(k < 0):
            msg += (f"; area stiffness G(1 + 2/J0³) − W/J0² < 0 on {int(np.sum(k < 0))} faces, min {k.min():.3g} MPa:"
                    f" W (max {np.max(Wf):.3g} MPa) beats the membrane's area stiffness (W ≳ E = 3G = "
                    f"{3 * self.G:.3g} MPa at rest), the equilibrium is unstable or absent")
        return msg + ")"

    def _result(self, x, info, iterations, history, seconds):
        F = info["F"]
        u, ub, lam = self._unpack(x)
        M = self._cell_face_mean
        Fc = np.stack([M @ F[:, i, j] for i in range(2) for j in range(2)], axis=1).reshape(-1, 2, 2)
        J0 = determinant(Fc)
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
        bf = self.geo.boundary_face_ids
        return MechanicsResult(u=u, u_boundary=ub, rim_u_R=np.einsum("bi,bi->b", ub, self.rim_normals),
                               rim_phi=1.0 / info["J"][bf], rim_points=self.geo.face_centers[bf].copy(),
                               J0=J0, phi=phi, trC=trC, eta=eta,
                               mean_stress=M @ mean_f, shear_stress=M @ shear_f, face_F=F,
                               iterations=iterations, residual_history=list(history),
                               converged=bool(history[-1] <= self.tolerance),
                               multipliers=lam.copy(), state=x.copy(), seconds=seconds)
