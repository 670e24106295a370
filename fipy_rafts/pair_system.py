r"""The coupled (n, ψ) finite-volume system of one species: fixed-pattern assembly and direct solve.

The species equations of :mod:`fipy_rafts.species` are written as FiPy terms; those terms are the
definition of the discretisation.  FiPy rebuilds every term's matrix on each sweep (about 30 µs per
cell) and factorises with COLAMD, whose fill grows fast on these saddle-point systems.  This module
assembles the *same* matrix and right-hand side directly into a sparsity pattern computed once per
mesh, and factorises it in a fill-reducing order computed once per mesh.  ``tests/test_pair_system.py``
checks, for every scheme and option of the species solver, that both give the same matrix and
right-hand side to round-off.

System
------
On cell c (area :math:`V_c`), with interior faces f = (L, R), face weight
:math:`w_f = |f|/d_f` (face length over the distance between the two cell centres, FiPy's
two-point flux without non-orthogonal correction) and no flux through the rim:

.. math::

    V_c\, d^n_c\, n_c - \sum_{f\ni c} M_f w_f (\psi_{nb} - \psi_c) &= V_c\, b^n_c, \\
    V_c\, d^\psi_c\, \psi_c - V_c\, k_c\, n_c + \gamma \sum_{f\ni c} w_f (n_{nb} - n_c) &= V_c\, b^\psi_c,

with cell coefficients :math:`d^n` (transient and implicit reaction part), :math:`d^\psi`
(= 1/K_r), :math:`k` (the implicit part of f′ minus the fixed-stress stiffness), face mobilities
:math:`M_f`, the gradient coefficient γ, and right-hand sides :math:`b^n, b^\psi` per unit area
(:class:`PairCoefficients`).  FiPy's row scaling (each row integrated over its cell) is kept.

Unknown order and factorisation
-------------------------------
The unknowns are interleaved per cell, (n_0, ψ_0, n_1, ψ_1, …), and permuted once by a geometric
nested dissection of the cells (:func:`fipy_rafts.fv_operators.nested_dissection_order`, both
unknowns of a cell together).  The factorisation is :class:`fipy_rafts.sparse_direct.DirectSolver`
in that order: SuperLU with diagonal pivots (``diag_pivot_thresh=0``), or PARDISO when the optional
pypardiso is installed, then one step of iterative refinement; if the refined residual is not at
round-off level the matrix is refactorised by SuperLU with threshold pivoting.  Measured on the
R = 5 µm disk, one SuperLU factor + solve: 11 ms at 2946 cells and 60 ms at 11.7k cells, against
18–29 ms and 170–280 ms with COLAMD on FiPy's blocked order (fill 11.8 against 16–17 at 2946
cells); SuperLU's own MMD on AᵀA + A took 58 ms and 6–7 s, ordering included
(``runs/bench_species.py``, ``runs/bench_direct.py``).

The matrix changes with every sweep (1/K_r, the convex curvature of f′ and the reaction rates are
evaluated at the latest iterate), so a factorisation is reused as the exact inverse only when the
caller says the coefficients are unchanged (:meth:`PairSystem.solve` with ``reuse=True``): the
stabilised scheme with constant mobility, K_r ≡ 1 and no reactions at a repeated step size (the
generic Cahn–Hilliard mode).

Kept factors (:meth:`PairSystem.solve_from`): within one time step the matrices of successive
coupling sweeps differ only in cell diagonals (1/K_r, f_c″, the rates) by the change of the iterate.
The species solver keeps the factor K of its last factorised matrix per species and solves the new
system A y = b from the current iterate x by corrections y ← y + K⁻¹(b − A y), at most
:data:`KEPT_CORRECTIONS` of them, until ‖b − A y‖∞ ≤ :data:`KEPT_RESIDUAL` ‖b − A x‖∞ (or round-off,
:data:`KEPT_FLOOR` ‖b‖∞); otherwise A is factorised (and kept) as before.  The answer is
the solution of the same linear system to that relative residual, and the coupling sweeps converge
to the same fixed point.  The species solver drops its kept factors at the end of each step (accept,
reject, a new state or step size), so no factor outlives a step and a restart from a checkpoint
repeats a step exactly.  (Kept across steps as well, with the kept matrices in the checkpoint, the
first sweep of a step often refactorised after wasted corrections: no gain before the burst and 24 %
more species CPU per step in it, 107 against 86 ms at 300–600 s of the reference scene, 2946 cells.)
"""
from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np
import scipy.sparse as sp

from .fv_operators import nested_dissection_order
from .sparse_direct import DirectSolver, DirectSolverError

log = logging.getLogger(__name__)

__all__ = ["PairSystem", "PairCoefficients", "PairSolveError"]

#: refined relative residual above which the diagonal-pivot factorisation is redone with pivoting
REFINED_RESIDUAL_LIMIT = 1e-10
#: a solve with a kept factor must reduce the residual of the current iterate by this factor ...
KEPT_RESIDUAL = 1e-3
#: ... within this many corrections, else the matrix is factorised
KEPT_CORRECTIONS = 3
#: residual ‖b − A y‖∞/‖b‖∞ at which a kept-factor solve counts as exact (round-off of a fresh factorisation)
KEPT_FLOOR = 1e-14


class PairSolveError(RuntimeError):
    """The direct solve failed or produced non-finite values."""


@dataclasses.dataclass
class PairCoefficients:
    """Coefficients of one (n, ψ) system (module docstring); cell arrays per unit area.

    Attributes
    ----------
    n_diagonal : (N,) array
        d^n: a0/Δt plus the implicit (decaying) part of the reaction rate.
    face_mobility : float or (n_faces,) array
        M_f on all faces of the FiPy mesh (exterior faces are ignored).
    psi_diagonal : (N,) array
        d^ψ = 1/K_r.
    n_coefficient : (N,) array
        k: the implicit part of f′ minus the fixed-stress stiffness.
    gradient : float
        γ.
    rhs_n, rhs_psi : (N,) arrays
        b^n and b^ψ.
    """

    n_diagonal: np.ndarray
    face_mobility: object
    psi_diagonal: np.ndarray
    n_coefficient: np.ndarray
    gradient: float
    rhs_n: np.ndarray
    rhs_psi: np.ndarray


class PairSystem:
    """Fixed-pattern assembly and direct solve of the (n, ψ) system on one FiPy mesh.

    Built once per mesh and shared by the species of a solver.  :meth:`assemble` returns the matrix
    (CSC, in the solve order) and the right-hand side; :meth:`solve` factorises and solves it;
    :meth:`to_fipy_order` maps a solve-order system to FiPy's blocked (n-rows, ψ-rows) order.

    Parameters
    ----------
    fmesh : fipy Mesh2D
    backend : {"auto", "superlu", "pardiso"}
        The direct solver (:class:`fipy_rafts.sparse_direct.DirectSolver`): PARDISO when the optional
        pypardiso is installed, else SuperLU.
    """

    def __init__(self, fmesh, backend="auto"):
        interior = np.asarray(fmesh.interiorFaces)
        left, right = np.asarray(fmesh.faceCellIDs.filled(0))[:, interior]
        self.interior = interior
        self.left, self.right = left.astype(np.int64), right.astype(np.int64)
        self.weights = np.asarray(fmesh._faceAreas)[interior] / np.asarray(fmesh._cellDistances)[interior]
        self.volumes = np.asarray(fmesh.cellVolumes, dtype=float)
        n = self.n_cells = len(self.volumes)
        self.size = 2 * n
        cells = np.arange(n)
        L, R = self.left, self.right
        # entries in a fixed order: nn diag, nψ diag, nψ off (L,R), (R,L), ψψ diag, ψn diag, ψn off
        rows = np.concatenate([2 * cells, 2 * cells, 2 * L, 2 * R, 2 * cells + 1, 2 * cells + 1,
                               2 * L + 1, 2 * R + 1])
        cols = np.concatenate([2 * cells, 2 * cells + 1, 2 * R + 1, 2 * L + 1, 2 * cells + 1, 2 * cells,
                               2 * R, 2 * L])
        # fill-reducing order of the cells (the graph is the face adjacency), both unknowns together
        adjacency = sp.coo_matrix((np.ones(len(L)), (L, R)), shape=(n, n)).tocsr()
        centers = np.asarray(fmesh.cellCenters).T
        cell_order = nested_dissection_order(centers, adjacency + adjacency.T)
        self.perm = np.stack([2 * cell_order, 2 * cell_order + 1], axis=1).ravel()
        self.iperm = np.empty_like(self.perm)
        self.iperm[self.perm] = np.arange(self.size)
        rp, cp = self.iperm[rows], self.iperm[cols]
        keys = cp * self.size + rp                         # column-major: CSC order
        unique, self._slot = np.unique(keys, return_inverse=True)
        self._indices = (unique % self.size).astype(np.int32)
        self._indptr = np.searchsorted(unique // self.size, np.arange(self.size + 1)).astype(np.int32)
        self.nnz = len(unique)
        self.factor_seconds = 0.0
        self.assembly_seconds = 0.0
        #: the factorisation (the matrix is already in its fill-reducing order: "natural")
        self.direct = DirectSolver("natural", backend=backend, diag_pivot_thresh=0.0, refine=1)
        self._pivoting = DirectSolver("natural", backend="superlu", diag_pivot_thresh=0.1, refine=1)
        self._backend = backend
        #: per slot (a species): its DirectSolver and whether its factor may be used (solve_from)
        self._kept = {}
        #: kept-factor solves: "kept" (answered by corrections), "factorized", "corrections"
        self.kept_stats = {"kept": 0, "factorized": 0, "corrections": 0}

    # ------------------------------------------------------------ assembly
    def face_sums(self, face_values):
        """Σ_{f ∋ c} face_values_f over the interior faces of each cell."""
        n = self.n_cells
        return np.bincount(self.left, face_values, n) + np.bincount(self.right, face_values, n)

    def assemble(self, c: PairCoefficients):
        """(A, b): the system in the solve order (CSC matrix, right-hand side)."""
        t0 = time.perf_counter()
        V = self.volumes
        mobility = c.face_mobility
        if np.ndim(mobility) == 0:
            mw = float(mobility) * self.weights
        else:
            mw = np.asarray(mobility, dtype=float)[self.interior] * self.weights
        gw = float(c.gradient) * self.weights
        values = np.concatenate([c.n_diagonal * V, self.face_sums(mw), -mw, -mw, c.psi_diagonal * V,
                                 -c.n_coefficient * V - self.face_sums(gw), gw, gw])
        data = np.bincount(self._slot, values, self.nnz)
        A = sp.csc_matrix((data, self._indices, self._indptr), shape=(self.size, self.size))
        b = np.empty(self.size)
        b[0::2] = c.rhs_n * V
        b[1::2] = c.rhs_psi * V
        self.assembly_seconds += time.perf_counter() - t0
        return A, b[self.perm]

    # ------------------------------------------------------------ solve
    def solve(self, A, b, reuse=False):
        """Solve A x = b (solve order); returns (n, ψ) cell arrays.

        ``reuse=True`` keeps the factorisation of the previous call (the caller guarantees that A
        has not changed)."""
        t0 = time.perf_counter()
        try:
            if not (reuse and self.direct.factorized):
                self.direct.factorize(A)
            A = self.direct.matrix
            x, _ = self._checked(A, b, self.direct.solve(b))
        except DirectSolverError as exc:
            raise PairSolveError(f"the (n, psi) direct solve failed: {exc}") from None
        finally:
            self.factor_seconds += time.perf_counter() - t0
        x = x[self.iperm]
        return x[0::2], x[1::2]

    def _checked(self, A, b, x):
        """(x, True), or the threshold-pivoting solution and False when the refined residual of the
        diagonal-pivot solution x is not at round-off."""
        r = np.max(np.abs(b - A @ x))
        scale = np.max(np.abs(b)) + 1e-300
        if r > REFINED_RESIDUAL_LIMIT * scale:
            log.debug("pair solve: refined residual %.2e with diagonal pivots; refactorising with "
                      "threshold pivoting", r / scale)
            return self._pivoting.factorize(A).solve(b), False
        return x, True

    def solve_from(self, A, b, n, psi, slot):
        """Solve A y = b (solve order) starting from the iterate (n, ψ) with the kept factor of
        ``slot`` (module docstring, "Kept factors"); factorises A, and keeps it, when there is no
        kept factor or it does not reach :data:`KEPT_RESIDUAL` in :data:`KEPT_CORRECTIONS`
        corrections.  Returns (n, ψ) cell arrays."""
        t0 = time.perf_counter()
        entry = self._kept.get(slot)
        try:
            if entry is not None and entry[1]:
                direct = entry[0]
                x = np.empty(self.size)
                x[0::2], x[1::2] = n, psi
                y = x[self.perm]
                r = b - A @ y
                r0 = np.max(np.abs(r))
                target = max(KEPT_RESIDUAL * r0, KEPT_FLOOR * (np.max(np.abs(b)) + 1e-300))
                for _ in range(KEPT_CORRECTIONS):
                    if not np.max(np.abs(r)) > target:
                        break
                    y = y + direct._apply(r)
                    self.kept_stats["corrections"] += 1
                    r = b - A @ y
                if np.all(np.isfinite(y)) and not np.max(np.abs(r)) > target:
                    self.kept_stats["kept"] += 1
                    y = y[self.iperm]
                    return y[0::2], y[1::2]
            if entry is None:
                entry = [DirectSolver("natural", backend=self._backend, diag_pivot_thresh=0.0, refine=1), False]
                self._kept[slot] = entry
            entry[1] = False
            direct = entry[0]
            direct.factorize(A)
            x, entry[1] = self._checked(A, b, direct.solve(b))
            self.kept_stats["factorized"] += 1
        except DirectSolverError as exc:
            if entry is not None:
                entry[1] = False
            raise PairSolveError(f"the (n, psi) direct solve failed: {exc}") from None
        finally:
            self.factor_seconds += time.perf_counter() - t0
        x = x[self.iperm]
        return x[0::2], x[1::2]

    def drop_kept(self, slot=None):
        """Forget the kept factor of ``slot`` (None: of every slot); the solvers and their analysis stay."""
        for key, entry in self._kept.items():
            if slot is None or key == slot:
                entry[1] = False

    # ------------------------------------------------------------ comparisons
    def to_fipy_order(self, A, b):
        """The solve-order system in FiPy's blocked order (n rows/columns first, then ψ)."""
        n = self.n_cells
        blocked = np.concatenate([2 * np.arange(n), 2 * np.arange(n) + 1])   # FiPy index -> interleaved
        idx = self.iperm[blocked]
        return A[idx][:, idx], b[idx]
