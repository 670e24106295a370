"""The finite-volume discretisation of the membrane balance (model guide §10, "Mechanics").

:class:`MembraneDiscretisation` holds the operators on FiPy's mesh geometry (face gradients, the
signed divergence, the rim rows, the rigid-mode constraint rows), evaluates the residual of the
cell and rim equations with the face state, the exact Jacobian's coefficients in its fixed
pattern and the force scale of the stopping test, and the cell outputs of a state.  The Newton
iteration that solves it is :class:`fipy_rafts.mechanics.newton.MechanicsSolver`.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.sparse as sp

from ..constitutive import cofactor, determinant, follower_traction, nominal_stress_and_tangent
from ..fv_operators import (BlockProductPattern, FVGeometry, face_gradient_operators, face_interpolation_operator,
                            face_normal_difference_operators, fv_geometry, nested_dissection_order)
from .bordered import rigid_mode_pins
from .result import MechanicsResult

__all__ = ["Loads", "MembraneDiscretisation"]


@dataclasses.dataclass(frozen=True)
class Loads:
    """Constants of one solve: face W (MPa), K_r,f |f| (µm), the rate's dt and F_old (None: elastic)."""
    Wf: np.ndarray
    scale: np.ndarray
    dt: float
    F_old: np.ndarray


class MembraneDiscretisation:
    """Residual, Jacobian and cell outputs of the discrete membrane balance on a
    :class:`~fipy_rafts.mesh.MembraneMesh` (the physical parameters of
    :class:`~fipy_rafts.mechanics.MechanicsSolver`, which documents them).

    The unknowns (the Newton vector x) are u_x at the cell centroids then the rim face centres,
    the same for u_y, and the three Lagrange multipliers.
    """

    def __init__(self, mesh, *, shear_modulus, outer_pressure=0.0, viscosity_law=None, radius=None,
                 body_force=None, boundary_traction=None, coefficient_interpolation="linear"):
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
        self._pins = rigid_mode_pins(X, Rref, npt)
        self._cell_face_mean = sp.csr_matrix(
            (np.full(3 * nc, 1.0 / 3.0), (np.repeat(np.arange(nc), 3), g.cell_faces.ravel())), shape=(nc, nf))
        # Jacobian patterns (built at the first Jacobian: the pattern never changes)
        self._patterns = {}
        self._perm = None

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
        return Loads(Wf, Kf * self.geo.face_areas, dt, None if dt is None else F_old)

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


    def _cell_outputs(self, x, info):
        """The fields of a :class:`~fipy_rafts.mechanics.result.MechanicsResult` at the state x with
        the face state ``info``: displacements, rim values, the cell means of the face F0 and what
        follows from them, the stress invariants, the multipliers and x itself."""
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
        return dict(u=u, u_boundary=ub, rim_u_R=np.einsum("bi,bi->b", ub, self.rim_normals),
                    rim_phi=1.0 / info["J"][bf], rim_points=self.geo.face_centers[bf].copy(),
                    J0=J0, phi=phi, trC=trC, eta=eta,
                    mean_stress=M @ mean_f, shear_stress=M @ shear_f, face_F=F,
                    multipliers=lam.copy(), state=x.copy())
