"""Monolithic P1 finite-element baseline: one Newton solve for all fields per time step.

Discretisation
--------------
* Space: P1 (linear) triangles on the Gmsh mesh of :func:`fipy_rafts.mesh.build_mesh`
  (``MembraneMesh.vertices`` / ``.triangles``), six nodal unknowns
  ``(u1, u2, ξ, μ_ξ, ζ, μ_ζ)`` (mixed P1–P1 Cahn–Hilliard with μ as unknown; the scene model
  ``"mechanics"``, given species, solves u1, u2 alone), total-Lagrangian
  weak forms on the reference disk (:mod:`fipy_rafts.baseline.pointwise`), quadrature of
  order ``quadrature_order`` (default 4, six points) in the triangles and on the rim facets.
* Rigid modes: three Lagrange multipliers λ enforce ``∫ u1 dA = ∫ u2 dA = 0`` and zero mean
  rotation ``∫ ½(∂1u2 − ∂2u1) dA = 0`` (bordered Jacobian; each constraint row is scaled to a
  largest entry G). At a converged state λ are the reactions of the constraints (≈ 0 when the
  follower load is balanced).
* Time: BDF1 (backward Euler) or variable-step BDF2 (``time.scheme``; the first step is BDF1),
  fully implicit: reactions, ligand source α(t_{n+1}), viscosity η(tr C_{n+1}) and the follower
  traction all at the new time level; ``Ż ≈ (a0 Z_{n+1} + a1 Z_n + a2 Z_{n−1})/Δt`` with the
  coefficients of :func:`fipy_rafts.bdf.bdf_step` (the staggered solver's formula).
* Newton: exact Jacobian (bulk: :func:`~fipy_rafts.baseline.jacobian.bulk_jacobian`, analytic
  species and μ rows and a complex step of the stress in ∇u; rim: complex step of the follower
  traction, :func:`~fipy_rafts.baseline.assembly.linearize`), backtracking line search on the
  Jacobi-scaled residual merit ``‖R_i /(|J_ii| s_f)‖₂/√n`` (``s_f`` field scales, below), and
  convergence when the scaled update ``max_f ‖δU_f‖∞ / s_f ≤ solver.newton_tolerance``, from the
  linear extrapolation of the last two accepted states (``predictor``).
  Field scales ``s_f = max(‖U_f‖∞, floor_f)`` with floors 10⁻³R (u), 10⁻³ (n), 10⁻³·max(G, 1/(2ε)) (μ).
* Time-step control: :class:`fipy_rafts.step_control.StepController`, the staggered solver's controller
  with the same scene keys (``time.tolerance``, ``error_norm``, ``scheme``, ``dt_*``,
  ``adaptive``, ``growth_limit``, ``solver.species_min/max``), so a tolerance means the same in both
  solvers.  Its error vector y = (ξ, ζ, φ) holds the triangles' (the FiPy cells') values, cell areas
  as rms weights: P1 centroid values of ξ and ζ and the cell φ of :meth:`MonolithicSolver.cell_fields`.
  The growth-rate limit (:class:`fipy_rafts.stability.GrowthRateLimit`) reads the triangles'
  centroid ξ, ζ and P1 gradients; the species range check reads the nodal ξ, ζ.  The solver
  implements the controller's protocol (:meth:`~MonolithicSolver.solve_step`, ``trial_vector``,
  ``state_vector``, ``accept``, ``reject``, ``snapshot``/``restore``, ``species_fields``); a failed
  Newton raises :class:`fipy_rafts.step_control.StepFailure`.

Scene keys: ``[parameters]``, ``[viscosity]`` (any registered law: the Jacobian uses its
``value`` and ``derivative``), ``[ligand]``, ``[initial]``, ``[time]`` (all keys), ``[solver]``
``newton_tolerance``, ``newton_max_iterations``, ``species_min``/``species_max`` (a run stops with
:class:`fipy_rafts.step_control.StepStop`).  Staggered-only keys (``coupling*``, ``fixed_stress``,
``max_sweeps``, ``linear_solver``, ``mechanics``) are ignored: they choose how the staggered solver
iterates to the same backward-Euler step, not the model.  The viscous term is always kept,
implicitly (the staggered ``mechanics = "auto"`` drops it when η/(4G) < 10⁻⁴ Δt, a change of the
step's solution of that relative order); the linear solves are always direct
(:mod:`fipy_rafts.baseline.linear`).

Same problem as the staggered solver
------------------------------------
The two solvers differ only by their discretisations; the data they take from the scene are
made identical where a choice exists:

* Ligand pattern ι(x): the same pattern function (:mod:`fipy_rafts.ligand`, same seeded spot
  centres), evaluated at the quadrature points, divided by the **staggered solver's
  normalisation constant** (its area-weighted mean over the FiPy cell centres of this mesh).  On
  a given mesh both solvers therefore apply the same α(x, t) = k_b (Q_L/Q) g(t) ι(x)/c_h, with
  c_h the midpoint-rule approximation, O(h²), of the continuous mean; normalising at the
  quadrature points instead would give a different constant and a different total source
  on the same mesh.  A ``file`` pattern, given at the cells, is taken piecewise constant.
* Initial noise (``initial.noise`` a, seed ``initial.noise_seed``): the staggered solver's
  realisation, ξ⁰ + a(2U − 1) per FiPy cell from the same PCG64 stream
  (:func:`initial_cell_xi`), moved to the nodes by the lumped L2 projection
  (:meth:`MonolithicSolver.cells_to_nodes`, conserving ∫ξ).  Cell-wise white noise has no
  continuous limit, so a noisy scene converges to nothing under refinement: compare solvers on
  scenes without noise (tests/test_compare.py).

Initial state: u = 0, ξ = ξ⁰ (+ the noise above), ζ = ζ⁰, μ_i = f′(n_i) (μ has no time
derivative: the first Newton solve makes it consistent).

Timing: ``timing`` accumulates wall seconds of ``assembly`` (residuals and Jacobians),
``linear`` (factorisations and solves) and ``other`` (the rest of the steps and of
:meth:`~MonolithicSolver.advance`: history, line-search bookkeeping, the controller's error estimates).
"""
from __future__ import annotations

import logging
import time as _time

import numpy as np
import scipy.sparse as sp

from .. import kinetics
from ..double_well import double_well_derivative
from ..bdf import bdf_step
from ..constitutive import eta_of_trC, kinematics
from ..ligand import make_ligand
from ..initial import initial_cell_xi
from ..step_control import TIME_SCHEMES, StepController, StepFailure, StepInfo
from .assembly import (SparsePattern, dof_map, element_data, element_matrices, element_residuals, facet_data,
                       linearize, patch_gradient_weights, recovered_rim_gradient, basis_products)
from .jacobian import bulk_jacobian, integrated_stress
from .linear import LinearSolver, LinearSolverOptions
from .pointwise import (MU_XI, MU_ZETA, N_FIELDS, RIM_INPUTS, U1, U2, XI, ZETA, PointParameters, bulk_residual,
                        rim_residual)

log = logging.getLogger(__name__)

__all__ = ["MonolithicSolver"]


class MonolithicSolver:
    """All P1 fields in one Newton solve per time step (u1, u2 alone for given species).

    Parameters
    ----------
    mesh : MembraneMesh
    scene : Scene
        Physics, viscosity law, ligand source, initial state, time and solver sections.
        ``scene.scene.model`` must be ``"full"`` or ``"mechanics"`` (species held fixed).
    linear_solver : LinearSolverOptions, str or None
        Options of the direct solve (a string is the ``method``).
    time_scheme : {"bdf1", "bdf2"} or None
        The BDF order of the steps; None: the scene's ``time.scheme``.
    quadrature_order : int
    ordering : {"interleaved", "blocked"}
        Global dof numbering (node-major or field-major).
    chunk_size : int
        Triangles linearised at once (memory ~ 2.5 kB × quadrature points × chunk).  The geometric
        factors of the element matrices are kept for every triangle (4 kB each at six points).
    rim_gradient : {"recovered", "element"}
        ∇u used for det F0 in the follower traction on the rim: a quadratic least-squares patch
        fit (second order; :func:`~fipy_rafts.baseline.assembly.recovered_rim_gradient`) or the
        adjacent triangle's constant P1 gradient (first order at the rim: the L2 error of u
        then converges at order 1).
    body_force, rim_traction : callables or None
        Manufactured loads for verification: ``body_force(X) -> (..., 2)`` and
        ``rim_traction(X, N) -> (..., 2)`` at reference points (added to the physics).
    law : ViscosityLaw or None
        Overrides the scene's law (any object with ``value``/``derivative`` of tr C).
    predictor : bool
        Start Newton from the linear extrapolation of the last two accepted states (as the
        staggered solver starts its sweeps; the step's solution changes only within the Newton
        tolerance); False: from the committed state.
    unknowns : {"auto", "all"}
        ``auto``: the scene model ``"mechanics"`` (given species) solves only u1, u2 and the
        multipliers (assembly, factorisation), the species columns of U held; ``all``: always the
        six fields (the species rows then read ṅ = 0).

    Attributes
    ----------
    constraint_target : ndarray (3,)
        Right-hand side of the scaled rigid-mode rows ``B u = target`` (zero: no mean
        translation or rotation; a manufactured solution sets its own moments).

    Examples
    --------
    >>> from fipy_rafts import build_mesh, scene_from_dict
    >>> scene = scene_from_dict({"mesh": {"cell_size": "2 um"}})
    >>> solver = MonolithicSolver(build_mesh(scene.mesh_spec(), cache=False), scene)
    >>> info = solver.step(1.0)
    >>> info.converged, info.iterations <= 10, sorted(solver.cell_fields())[:4]
    (True, True, ['J0', 'J0_element', 'Kr', 'area'])
    """

    def __init__(self, mesh, scene, *, linear_solver=None, time_scheme=None, quadrature_order=4,
                 ordering="interleaved", chunk_size=256, rim_gradient="recovered", body_force=None,
                 rim_traction=None, law=None, unknowns="auto", predictor=True):
        from skfem import MeshTri

        time_scheme = scene.time.scheme if time_scheme is None else time_scheme
        if time_scheme not in TIME_SCHEMES:
            raise ValueError(f"time_scheme {time_scheme!r}: expected one of {', '.join(TIME_SCHEMES)}")
        self.mesh = mesh
        self.scene = scene
        self.prm = PointParameters.from_scene(scene, law=law)
        self.time_scheme = time_scheme
        self.chunk_size = int(chunk_size)
        if isinstance(linear_solver, str):
            linear_solver = LinearSolverOptions(method=linear_solver)
        self.skmesh = MeshTri(np.asarray(mesh.vertices, float).T.copy(), np.asarray(mesh.triangles).T.copy())
        self.growth_limit = None
        self.predictor = bool(predictor)
        if scene.time.growth_limit > 0:
            from ..stability import GrowthRateLimit
            from ..viscosity import make_law
            self.growth_limit = GrowthRateLimit.from_scene(scene, viscosity=(law or make_law(scene.viscosity)).reference,
                                                           centers=np.asarray(mesh.cell_centers, float))
        self.elem = element_data(self.skmesh, quadrature_order)
        if rim_gradient not in ("recovered", "element"):
            raise ValueError(f"rim_gradient {rim_gradient!r}: expected 'recovered' or 'element'")
        self.rim = facet_data(self.skmesh, quadrature_order)
        if rim_gradient == "recovered":
            self.rim = recovered_rim_gradient(self.rim, self.skmesh.p.T, self.skmesh.t.T)
        triangles = np.asarray(mesh.triangles)
        centroids = np.asarray(mesh.vertices, float)[triangles].mean(axis=1)
        self._centroid_gradient = patch_gradient_weights(mesh.vertices, triangles, np.arange(len(triangles)),
                                                         centroids[:, None])
        self.n_nodes = self.skmesh.p.shape[1]
        if unknowns not in ("auto", "all"):
            raise ValueError(f"unknowns {unknowns!r}: expected 'auto' or 'all'")
        #: the solved fields are the first ``n_unknowns`` of (u1, u2, ξ, μ_ξ, ζ, μ_ζ): only u1, u2 for the
        #: scene model "mechanics" (given species), all six otherwise
        self.mechanics_only = unknowns == "auto" and self.prm.frozen_species
        self.n_unknowns = 2 if self.mechanics_only else N_FIELDS
        self.n_field_dofs = self.n_unknowns * self.n_nodes
        self.size = self.n_field_dofs + 3
        self.ordering = ordering
        self.dofs = dof_map(np.arange(self.n_nodes), self.n_nodes, self.n_unknowns, ordering)  # (n_nodes, n_unknowns)
        self.radius = float(np.max(np.linalg.norm(mesh.vertices, axis=1)))
        self._build_constraints()
        self.constraint_target = np.zeros(3)
        # rows of a node block: each species' μ-equation on the species column (see linear.py)
        self.linear_structure = {
            "triangles": self.elem.nodes, "dofs": self.dofs, "n_extra": 3,
            "row_pairing": (U1, U2, MU_XI, XI, MU_ZETA, ZETA)[:self.n_unknowns],
            "couplings": [(self.rim.nodes, self.rim.trial[1])]}
        self.linear = LinearSolver(linear_solver, structure=self.linear_structure)
        self._build_pattern()
        self._chunks = None
        self._hat_gradients = np.ascontiguousarray(self.elem.T[:, 0, :, 1:3])   # P1: constant per triangle
        self._body = None if body_force is None else np.asarray(body_force(self.elem.X), float)
        self._rim_extra = None if rim_traction is None else np.asarray(rim_traction(self.rim.X, self.rim.N), float)
        self._build_ligand()
        self.assembly_seconds = 0.0
        #: wall seconds of :meth:`step` by part (module docstring, "Timing")
        self.timing = {"assembly": 0.0, "linear": 0.0, "other": 0.0}
        self.reset()

    # ------------------------------------------------------------------ setup
    def _build_ligand(self):
        """ι at the element quadrature points, normalised like the staggered solver's.

        The staggered solver scales the pattern function to mean 1 at the FiPy cell centres
        (area-weighted, :func:`fipy_rafts.ligand.make_ligand`).  Here the same function is
        evaluated at the quadrature points and divided by that same constant: the pattern is
        evaluated on the cell centres (weights = cell areas) and the quadrature points (weight 0)
        in one call, so the mean is taken over the cells only.  A ``file`` pattern, given at the
        cells, is taken piecewise constant.
        """
        sc = self.scene
        cfg = sc.ligand
        cells, areas = np.asarray(self.mesh.cell_centers, float), np.asarray(self.mesh.cell_areas, float)
        if cfg.pattern == "file":
            src = make_ligand(cfg, sc.parameters, points=cells, weights=areas, domain_radius=sc.mesh.radius,
                              shape=sc.mesh.shape)
            self._pattern = np.repeat(src.pattern[:, None], self.elem.dx.shape[1], axis=1)
        else:
            quad = self.elem.X.reshape(-1, 2)
            src = make_ligand(cfg, sc.parameters, points=np.concatenate([cells, quad]),
                              weights=np.concatenate([areas, np.zeros(len(quad))]),
                              domain_radius=sc.mesh.radius, shape=sc.mesh.shape)
            self._pattern = src.pattern[len(cells):].reshape(self.elem.dx.shape)
        self.ligand = src

    def alpha(self, t):
        """α_ξ at the element quadrature points, (n_triangles, n_points)."""
        return self.ligand.amplitude(t) * self._pattern

    def _build_constraints(self):
        """Scaled rigid-mode rows B (3, n_field_dofs): mean u1, mean u2, mean rotation."""
        e = self.elem
        w = e.dx  # (n, q)
        lumped = np.bincount(e.nodes.ravel(), weights=np.einsum("eqa,eq->ea", e.T[..., 0], w).ravel(),
                             minlength=self.n_nodes)
        d1 = np.bincount(e.nodes.ravel(), weights=np.einsum("eqa,eq->ea", e.T[..., 1], w).ravel(),
                         minlength=self.n_nodes)
        d2 = np.bincount(e.nodes.ravel(), weights=np.einsum("eqa,eq->ea", e.T[..., 2], w).ravel(),
                         minlength=self.n_nodes)
        G = self.prm.shear_modulus
        rows, cols, vals = [], [], []
        for k, (field, weights) in enumerate([(U1, lumped), (U2, lumped)]):
            rows.append(np.full(self.n_nodes, k))
            cols.append(self.dofs[:, field])
            vals.append(weights * G / np.max(np.abs(weights)))
        rot_scale = G / max(np.max(np.abs(d1)), np.max(np.abs(d2)))
        rows += [np.full(self.n_nodes, 2), np.full(self.n_nodes, 2)]
        cols += [self.dofs[:, U1], self.dofs[:, U2]]
        vals += [-d2 * rot_scale, d1 * rot_scale]  # ∝ ∫ (∂1u2 − ∂2u1) dA
        rows, cols, vals = (np.concatenate(x) for x in (rows, cols, vals))
        keep = vals != 0
        self.B = sp.csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=(3, self.n_field_dofs))
        self._B_coo = self.B.tocoo()

    def _build_pattern(self):
        def block(data):
            d = self.dofs[data.nodes]  # (n, 3, nf) test side
            dt = self.dofs[data.trial[1]]  # (n, P, nf) trial side
            n, na, nb = d.shape[0], d.shape[1], dt.shape[1]
            nf = self.n_unknowns
            rows = np.broadcast_to(d[:, :, :, None, None], (n, na, nf, nb, nf))
            cols = np.broadcast_to(dt[:, None, None, :, :], (n, na, nf, nb, nf))
            return rows, cols
        c = self._B_coo
        groups = [block(self.elem), block(self.rim),
                  (self.n_field_dofs + c.row, c.col), (c.col, self.n_field_dofs + c.row)]
        self.pattern = SparsePattern(groups, self.size)

    # ------------------------------------------------------------------ state
    def initial_state(self):
        """Nodal fields (n_nodes, 6) and multipliers of the scene's initial state."""
        ini = self.scene.initial
        U = np.zeros((self.n_nodes, N_FIELDS))
        U[:, XI] = ini.xi
        if ini.noise > 0:
            U[:, XI] = self.cells_to_nodes(initial_cell_xi(ini, self.mesh.n_cells))
        U[:, ZETA] = ini.zeta
        U[:, MU_XI] = double_well_derivative(U[:, XI], self.prm.epsilon)
        U[:, MU_ZETA] = double_well_derivative(U[:, ZETA], self.prm.epsilon)
        return U, np.zeros(3)

    def cells_to_nodes(self, values):
        """Lumped L2 projection of piecewise-constant cell (triangle) values onto P1: each node
        gets the area-weighted mean of its triangles.  Conserves the integral exactly."""
        tri = np.asarray(self.mesh.triangles)
        areas = np.repeat(np.asarray(self.mesh.cell_areas, float), 3)
        num = np.bincount(tri.ravel(), weights=areas * np.repeat(np.asarray(values, float), 3),
                          minlength=self.n_nodes)
        return num / np.bincount(tri.ravel(), weights=areas, minlength=self.n_nodes)

    def reset(self, t=0.0):
        """The scene's initial state at time ``t``, no history, a fresh :attr:`controller`."""
        self.U, self.lam = self.initial_state()
        self.t = float(t)
        self.U_prev = None
        self.dt_prev = None
        self.steps = 0
        self.newton_iterations = 0
        self._trial = None
        self.controller = self._make_controller()
        self._revision = 0
        self._controller_revision = -1

    def state(self) -> dict:
        """A copy of everything :meth:`step` depends on."""
        return {"t": self.t, "U": self.U.copy(), "lam": self.lam.copy(),
                "U_prev": None if self.U_prev is None else self.U_prev.copy(), "dt_prev": self.dt_prev,
                "steps": self.steps}

    def set_state(self, state: dict):
        self.t = float(state["t"])
        self.U = np.array(state["U"], dtype=float).reshape(self.n_nodes, N_FIELDS)
        self.lam = np.array(state.get("lam", np.zeros(3)), dtype=float)
        self.U_prev = None if state.get("U_prev") is None else np.array(state["U_prev"], dtype=float)
        self.dt_prev = state.get("dt_prev")
        self.steps = int(state.get("steps", 0))
        self._trial = None
        self._revision += 1

    def set_fields(self, **fields):
        """Set nodal fields by name (u1, u2, xi, mu_xi, zeta, mu_zeta) and drop the BDF history."""
        from .pointwise import FIELD_NAMES
        for name, value in fields.items():
            self.U[:, FIELD_NAMES.index(name)] = value
        self.U_prev = None
        self.dt_prev = None
        self._revision += 1

    # ------------------------------------------------------------------ assembly
    @staticmethod
    def rate_coefficients(bdf):
        """(a0, a1, a2)/Δt of a :class:`fipy_rafts.bdf.BDFStep`: Ż ≈ (a0 Z_{n+1} + a1 Z_n + a2 Z_{n−1})/Δt."""
        return bdf.a0 / bdf.dt, bdf.a1 / bdf.dt, bdf.a2 / bdf.dt

    def _history(self, coeffs):
        a0, a1, a2 = coeffs
        hist = a1 * self.elem.interpolate(self.U)
        if a2:
            hist += a2 * self.elem.interpolate(self.U_prev)
        return hist

    def assemble(self, U, lam, a0, hist, alpha, want_jacobian=True):
        """Residual vector (size n_field_dofs + 3) and, optionally, the CSC Jacobian."""
        t0 = _time.perf_counter()
        try:
            return self._assemble(U, lam, a0, hist, alpha, want_jacobian)
        finally:
            self.assembly_seconds += _time.perf_counter() - t0

    def _bulk_chunks(self):
        """Chunks of ``chunk_size`` triangles: (slice, test functions T, weighted T·dx, nodes, dofs),
        and the cached test–trial products of the element matrices (built at the first Jacobian)."""
        if self._chunks is None:
            e = self.elem
            self._chunks = [(sl, e.T[sl], e.T[sl] * e.dx[sl][:, :, None, None], e.nodes[sl], self.dofs[e.nodes[sl]].ravel())
                            for sl in (slice(a, min(a + self.chunk_size, e.n)) for a in range(0, e.n, self.chunk_size))]
            self._products = [None] * len(self._chunks)
        return self._chunks

    def _mechanics_bulk(self, U, a0, hist, R, want_jacobian):
        """The bulk momentum rows of the mechanics-only system, element-integrated
        (:func:`~fipy_rafts.baseline.jacobian.integrated_stress`): adds the residual to R and returns
        the element matrices K[e, a, i, b, j] = Σ_ml ∂_m φ_a ∂S[i, m]/∂(∇u)[j, l] ∂_l φ_b (or None)."""
        e = self.elem
        G = self._hat_gradients                                         # (n, 3, 2)
        Un = U[e.nodes]                                                 # (n, 3, 6)
        grad_u = np.matmul(Un[..., :2].transpose(0, 2, 1), G)           # (n, 2, 2): ∂u_i/∂X_k
        species = np.matmul(e.T[..., 0], Un[..., [XI, ZETA]])          # (n, q, 2)
        S, dS = integrated_stress(grad_u, hist[:, 0, 0:2, 1:3], a0, species[..., 0], species[..., 1], e.dx,
                                  self.prm)
        Rloc = np.matmul(G, S.transpose(0, 2, 1))                       # (n, 3, 2): Σ_b ∂_b φ_a S[i, b]
        if self._body is not None:
            Rloc -= np.einsum("eqa,eq,eqi->eai", e.T[..., 0], e.dx, self._body)
        R += np.bincount(self.dofs[e.nodes].ravel(), weights=Rloc.ravel(), minlength=self.size)
        if not want_jacobian:
            return None
        # Σ_m ∂_m φ_a dS[i, m, j, l], then Σ_l (...) ∂_l φ_b
        left = G[:, :, None, 0, None, None] * dS[:, None, :, 0] + G[:, :, None, 1, None, None] * dS[:, None, :, 1]
        return (left[:, :, :, None, :, 0] * G[:, None, None, :, 0, None]
                + left[:, :, :, None, :, 1] * G[:, None, None, :, 1, None])

    def _assemble(self, U, lam, a0, hist, alpha, want_jacobian):
        R = np.zeros(self.size)
        data = self.pattern.new_data() if want_jacobian else None
        e = self.elem
        prm = self.prm
        nf = self.n_unknowns
        blocks = []
        chunks = [] if self.mechanics_only else self._bulk_chunks()
        if self.mechanics_only:
            blocks.append(self._mechanics_bulk(U, a0, hist, R, want_jacobian))
        for k, (sl, T, Tw, nodes, dofs) in enumerate(chunks):
            Z = np.einsum("eqam,eai->imeq", T, U[nodes])       # field-first (6, 3, n, q)
            h = np.ascontiguousarray(np.moveaxis(hist[sl], (2, 3), (0, 1)))
            body = None if self._body is None else np.moveaxis(self._body[sl], -1, 0)
            if want_jacobian:
                Res, D = bulk_jacobian(Z, a0, h, alpha[sl], prm, body, mechanics_only=self.mechanics_only,
                                       uniform_gradient=True)
                if self._products[k] is None:
                    self._products[k] = basis_products(T, e.dx[sl])
                M = np.transpose(D, (4, 5, 1, 3, 0, 2))        # (n, q, m, l, i, j): D's own layout
                blocks.append(element_matrices(T, e.dx[sl], M, products=self._products[k]))
            else:
                Res = bulk_residual(Z, a0, h, alpha[sl], prm, body)[:nf]
            Rloc = np.einsum("eqam,imeq->eai", Tw, Res)
            R += np.bincount(dofs, weights=Rloc.ravel(), minlength=self.size)
        if want_jacobian:
            self.pattern.add(data, 0, np.concatenate(blocks))
        f = self.rim
        Zf = f.interpolate(U)
        X, N = np.moveaxis(f.X, -1, 0), np.moveaxis(f.N, -1, 0)
        extra = None if self._rim_extra is None else np.moveaxis(self._rim_extra, -1, 0)
        if want_jacobian:
            X, N = X[:, None], N[:, None]
            extra = None if extra is None else extra[:, None]
        Res, M = linearize(lambda Zc: rim_residual(Zc, X, N, prm.outer_pressure, extra), Zf, want_jacobian,
                           RIM_INPUTS)
        Rloc = element_residuals(f.T, f.dx, Res[..., :nf, :])      # tested with the P1 hats of the triangle
        R += np.bincount(self.dofs[f.nodes].ravel(), weights=Rloc.ravel(), minlength=self.size)
        Uflat = self._flatten(U)
        R[:self.n_field_dofs] += self.B.T @ lam
        R[self.n_field_dofs:] = self.B @ Uflat - self.constraint_target
        if not want_jacobian:
            return R, None
        K = element_matrices(f.T, f.dx, np.ascontiguousarray(M[..., :nf, :nf]), f.trial[0])
        self.pattern.add(data, 1, K)
        self.pattern.add(data, 2, self._B_coo.data)
        self.pattern.add(data, 3, self._B_coo.data)
        return R, self.pattern.matrix(data)

    def constraint_moments(self, U):
        """The scaled rigid-mode moments ``B u`` of nodal fields U (n_nodes, 6)."""
        return self.B @ self._flatten(U)

    def _flatten(self, U):
        """The unknowns' dof vector of nodal fields U (n_nodes, 6)."""
        x = np.empty(self.n_field_dofs)
        x[self.dofs.ravel()] = U[:, :self.n_unknowns].ravel()
        return x

    def _unflatten(self, x, base=None):
        """Nodal fields (n_nodes, 6): the unknowns from x, the given fields from ``base`` (default U)."""
        U = np.array(self.U if base is None else base, dtype=float)
        U[:, :self.n_unknowns] = x[self.dofs]
        return U

    # ------------------------------------------------------------------ Newton
    def _field_scales(self, U):
        p = self.prm
        floors = np.array([1e-3 * self.radius] * 2 + [1e-3, 1e-3 * max(p.shear_modulus, 0.5 / p.epsilon)] * 2)
        return np.maximum(np.max(np.abs(U), axis=0), floors)

    def newton(self, U0, lam0, a0, hist, alpha):
        """Damped Newton from (U0, lam0); returns (U, lam, converged, record).

        Globalisation by the natural monotonicity test (Deuflhard): a trial step
        ``x + s δ`` is accepted when the simplified correction ``δ̄ = −J⁻¹R(x + sδ)`` (same LU)
        satisfies ``‖δ̄‖ ≤ (1 − s/4)‖δ‖`` in the field-scaled RMS norm; otherwise ``s`` is halved
        (down to 1/64, then the step fails).  Converged when the scaled max-norm of δ (or of δ̄
        after a full step, which is then added) is ≤ ``solver.newton_tolerance``."""
        sol = self.scene.solver
        tol, maxit = sol.newton_tolerance, sol.newton_max_iterations
        nfd = self.n_field_dofs
        x = np.concatenate([self._flatten(U0), lam0])
        scales = self._field_scales(U0)
        sflat = self._flatten(np.broadcast_to(scales, U0.shape))

        def unpack(x):
            return self._unflatten(x[:nfd], U0), x[nfd:]

        def rms(d):
            return float(np.sqrt(np.mean((d[:nfd] / sflat) ** 2)))

        def maxnorm(d):
            return float(np.max(np.abs(d[:nfd]) / sflat))

        rec = {"residuals": [], "raw": [], "updates": [], "damping": []}
        R, J = self.assemble(*unpack(x), a0, hist, alpha)
        diag = np.abs(J.diagonal()[:nfd])
        diag[diag == 0] = 1.0
        weight = 1.0 / (diag * sflat)

        def merit(R):
            return float(np.sqrt(np.mean((R[:nfd] * weight) ** 2)))

        converged = False
        for it in range(maxit):
            rec["residuals"].append(merit(R))
            rec["raw"].append(float(np.linalg.norm(R)))
            if not np.isfinite(rec["residuals"][-1]):
                break
            try:
                solve = self.linear.factorize(J)
                dx = solve(-R)
            except (RuntimeError, np.linalg.LinAlgError) as exc:
                log.warning("linear solve failed: %s", exc)
                break
            upd = maxnorm(dx)
            rec["updates"].append(upd)
            if upd <= tol:
                x = x + dx
                rec["damping"].append(1.0)
                converged = True
                break
            norm_dx = rms(dx)
            s = 1.0
            accepted = False
            while s >= 1.0 / 64:
                xt = x + s * dx
                Rt, _ = self.assemble(*unpack(xt), a0, hist, alpha, want_jacobian=False)
                if np.all(np.isfinite(Rt)):
                    dbar = solve(-Rt)
                    if rms(dbar) <= (1.0 - s / 4.0) * norm_dx:
                        accepted = True
                        break
                s *= 0.5
            rec["damping"].append(s)
            if not accepted:
                break
            x = xt
            if s == 1.0 and maxnorm(dbar) <= tol:
                x = x + dbar
                converged = True
                break
            R, J = self.assemble(*unpack(x), a0, hist, alpha)
        # residual at the accepted state, so the history shows the last contraction
        U, lam = unpack(x)
        Rf, _ = self.assemble(U, lam, a0, hist, alpha, want_jacobian=False)
        rec["residuals"].append(merit(Rf))
        rec["raw"].append(float(np.linalg.norm(Rf)))
        return U, lam.copy(), converged, rec

    # ------------------------------------------------------------------ time stepping
    def order(self) -> int:
        """Order of the next fixed step: the scheme's, limited by the accepted history."""
        return 2 if self.time_scheme == "bdf2" and self.U_prev is not None and self.dt_prev else 1

    def _newton_step(self, bdf) -> StepInfo:
        """Newton for the BDF step ``bdf`` from the committed state; on convergence the result is
        kept as the trial (:meth:`accept` commits it)."""
        if bdf.order == 2 and (self.U_prev is None or not self.dt_prev):
            raise ValueError("BDF2 needs an accepted step behind the committed state")
        t0 = _time.perf_counter()
        lin0, asm0 = self.linear.seconds, self.assembly_seconds
        dt = bdf.dt
        coeffs = self.rate_coefficients(bdf)
        hist = self._history(coeffs)
        t_new = self.t + dt
        alpha = self.alpha(t_new)
        U0 = self.U
        if self.predictor and self.U_prev is not None and self.dt_prev:
            U0 = bdf_step(2, dt, self.dt_prev).extrapolate(self.U, self.U_prev)
            U0[:, self.n_unknowns:] = self.U[:, self.n_unknowns:]          # given fields stay
        U, lam, ok, rec = self.newton(U0, self.lam, coeffs[0], hist, alpha)
        info = StepInfo(t=t_new, dt=dt, converged=ok, iterations=len(rec["updates"]), residuals=rec["residuals"],
                        raw_residuals=rec["raw"], updates=rec["updates"], damping=rec["damping"],
                        multipliers=lam, seconds=0.0, linear_seconds=self.linear.seconds - lin0,
                        assembly_seconds=self.assembly_seconds - asm0, order=bdf.order)
        self.newton_iterations += info.iterations
        self._trial = (U, lam) if ok else None
        if not ok:
            info.message = "Newton did not converge"
        log.debug("t=%.6g dt=%.3g order=%d newton=%d conv=%s res=%s", t_new, dt, bdf.order, info.iterations, ok,
                  ["%.1e" % r for r in rec["residuals"]])
        info.seconds = _time.perf_counter() - t0
        self.timing["assembly"] += info.assembly_seconds
        self.timing["linear"] += info.linear_seconds
        self.timing["other"] += info.seconds - info.assembly_seconds - info.linear_seconds
        return info

    def solve_step(self, bdf) -> StepInfo:
        """A trial step (:class:`fipy_rafts.bdf.BDFStep`) from the committed state, nothing committed;
        raises :class:`~fipy_rafts.step_control.StepFailure` when Newton does not converge."""
        info = self._newton_step(bdf)
        if not info.converged:
            raise StepFailure(f"Newton did not converge in {info.iterations} iterations (dt = {bdf.dt:.3g} s, "
                              f"scaled residuals {', '.join('%.1e' % r for r in info.residuals)})", "newton",
                              info.residuals)
        return info

    def accept(self, dt, t_new=None):
        """Commit the trial; the time becomes ``t_new`` (exactly) or t + dt."""
        U, lam = self._trial
        self.U_prev, self.U, self.lam = self.U, U, lam
        self.dt_prev = float(dt)
        self.t = self.t + dt if t_new is None else float(t_new)
        self.steps += 1
        self._revision += 1
        self._trial = None

    def reject(self):
        self._trial = None

    def snapshot(self):
        return self.state()

    def restore(self, snapshot):
        self.set_state(snapshot)

    def _vector(self, U):
        """y = (ξ, ζ, φ) at the triangles (the FiPy cells): the step controller's error vector, the
        same quantity as the staggered solver's (centroid values of the P1 species, cell φ)."""
        tri = np.asarray(self.mesh.triangles)
        return np.concatenate([U[tri, XI].mean(axis=1), U[tri, ZETA].mean(axis=1), self._cell_phi(U)])

    def trial_vector(self):
        return self._vector(self._trial[0])

    def state_vector(self):
        return self._vector(self.U)

    def species_fields(self) -> dict:
        """Nodal ξ and ζ of the committed state (a P1 field's extremes are at its nodes)."""
        return {"xi": self.U[:, XI].copy(), "zeta": self.U[:, ZETA].copy()}

    def step(self, dt, t=None) -> StepInfo:
        """One fixed step of order :meth:`order` from ``self.t`` (``t``, if given, must equal it),
        accepted when Newton converges; on failure the state is unchanged and ``info.converged``
        is False."""
        if t is not None and abs(t - self.t) > 1e-12 * max(1.0, abs(self.t)):
            raise ValueError(f"step(t={t}): the solver is at t = {self.t}")
        info = self._newton_step(bdf_step(self.order(), dt, self.dt_prev if self.order() == 2 else None))
        if info.converged:
            self.accept(dt)
        return info

    def _make_controller(self) -> StepController:
        """The scene's step control (:class:`fipy_rafts.step_control.StepController`): ``time.tolerance``,
        ``error_norm`` (area weights of the triangles), ``scheme``, ``dt_*``, ``adaptive``,
        ``growth_limit`` and the species range ``solver.species_min/max``."""
        limit = (lambda solver: solver._growth_dt_limit()) if self.growth_limit is not None else None
        return StepController.from_scene(self.scene, weights=np.tile(np.asarray(self.mesh.cell_areas, float), 3),
                                         growth_limit=limit, scheme=self.time_scheme)

    def _sync_controller(self):
        """Give the controller the solver's accepted history when the state changed behind its back
        (fixed :meth:`step` calls, :meth:`set_state`, :meth:`set_fields`)."""
        ctl = self.controller
        if self._controller_revision == self._revision:
            return
        if self.U_prev is not None and self.dt_prev:
            ctl.seed([self.state_vector(), self._vector(self.U_prev)], [self.dt_prev])
        else:
            ctl.start(self.state_vector())

    def advance(self, t_end, *, stop_times=(), callback=None) -> list:
        """Step to ``t_end`` under :attr:`controller` (the scene's step control, shared with the
        staggered solver); returns the list of :class:`~fipy_rafts.step_control.StepOutcome`.

        ``stop_times`` are hit exactly (output times; the kernel's breakpoints are added).
        ``callback(solver, outcome)`` runs after every accepted step.  Raises
        :class:`~fipy_rafts.step_control.StepStop` when the step reaches ``time.dt_min`` or a nodal ξ or ζ
        leaves ``[solver.species_min, solver.species_max]``.  Calling it again continues with the
        step size and history it left off with."""
        self._sync_controller()

        def timed_step(solver, mark):
            t0 = _time.perf_counter()
            parts0 = self.timing["assembly"] + self.timing["linear"] + self.timing["other"]
            try:
                return self.controller.advance(self, mark)
            finally:
                parts = self.timing["assembly"] + self.timing["linear"] + self.timing["other"] - parts0
                self.timing["other"] += _time.perf_counter() - t0 - parts
                self._controller_revision = self._revision

        stops = tuple(stop_times) + tuple(self.ligand.kernel.breakpoints())
        return self.controller.advance_to(self, t_end, stop_times=stops, callback=callback, step=timed_step)

    def _growth_dt_limit(self):
        """``time.growth_limit`` / s_max, the staggered solver's rule (:class:`stability.GrowthRateLimit`)
        on the triangles: centroid ξ, ζ and the P1 gradients max(|∇ξ|, |∇ζ|)."""
        if self.growth_limit is None:
            return np.inf
        grad = self._triangle_gradients([XI, ZETA])          # (2, 2, n_triangles)
        norms = np.hypot(grad[:, 0], grad[:, 1])
        tri = np.asarray(self.mesh.triangles)
        xi, zeta = self.U[tri, XI].mean(axis=1), self.U[tri, ZETA].mean(axis=1)
        return self.growth_limit.dt_limit(xi, zeta, np.maximum(norms[0], norms[1]))

    def _triangle_gradients(self, cols, U=None):
        """P1 gradients (constant per triangle) of the nodal fields ``cols`` of U (default: the
        committed state): shape (len(cols), 2, n)."""
        U = self.U if U is None else U
        T0 = self.elem.T[:, 0]  # (n, a, m): basis gradients, constant on P1 triangles
        return np.einsum("eak,eai->ike", T0[..., 1:3], U[self.elem.nodes][..., cols])

    def _cell_phi(self, U):
        """The cell φ of nodal fields U (``cell_fields()["phi"]``: from the recovered gradient)."""
        return kinematics(self.recovered_gradient(U))["phi"]

    # ------------------------------------------------------------------ outputs
    def nodal_fields(self) -> dict:
        from .pointwise import FIELD_NAMES
        return {name: self.U[:, i].copy() for i, name in enumerate(FIELD_NAMES)}

    def cell_fields(self) -> dict:
        """Fields at the triangles (the FiPy cells, same order).

        Keys: xi, zeta, mu_xi, mu_zeta, u1, u2 (P1 values at the centroids); J0, phi = 1/J0,
        trC = |F0|² + φ², eta = η(tr C) from the recovered deformation gradient at the centroid
        (:meth:`recovered_gradient`, second order); J0_element, phi_element from the triangle's
        constant P1 gradient (first order); Kr = K_r(centroid ξ, ζ); area."""
        tri = np.asarray(self.mesh.triangles)
        cent = self.U[tri].mean(axis=1)
        k = kinematics(self.recovered_gradient())
        k_element = kinematics(self._triangle_gradients([U1, U2]))
        p = self.prm
        out = {"xi": cent[:, XI], "zeta": cent[:, ZETA], "mu_xi": cent[:, MU_XI], "mu_zeta": cent[:, MU_ZETA],
               "u1": cent[:, U1], "u2": cent[:, U2], "J0": k["J"], "phi": k["phi"], "trC": k["trC"],
               "J0_element": k_element["J"], "phi_element": k_element["phi"],
               "eta": eta_of_trC(p.law, k["trC"]),
               "Kr": kinetics.remodelling_jacobian(cent[:, XI], cent[:, ZETA], p.density_ratio, p.xi0, p.zeta0),
               "area": np.asarray(self.mesh.cell_areas).copy()}
        return out

    def recovered_gradient(self, U=None):
        """∇u at the triangles' centroids from the quadratic patch fit of the nodal u
        (:func:`~fipy_rafts.baseline.assembly.patch_gradient_weights`): ∇u + O(h²) for smooth u,
        exact for linear u.  Shape (2, 2, n_triangles), ``[a, b] = ∂u_a/∂X_b``; U defaults to the
        committed state."""
        U = self.U if U is None else U
        weights, nodes = self._centroid_gradient
        return np.einsum("epb,epa->abe", weights[:, 0], U[nodes][..., [U1, U2]])

    def integrals(self) -> dict:
        """Exact P1 integrals of ξ and ζ and the area (species amounts)."""
        e = self.elem
        vals = np.einsum("eqa,eai->eqi", e.T[..., 0], self.U[e.nodes])
        tot = np.einsum("eqi,eq->i", vals, e.dx)
        return {"xi": float(tot[XI]), "zeta": float(tot[ZETA]), "area": float(e.dx.sum())}
