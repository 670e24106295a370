"""Sparse direct solves of the bordered Newton Jacobian.

scipy's SuperLU (:func:`scipy.sparse.linalg.splu`) is the default and the
only required solver.  On these coupled Jacobians its speed is dominated by
*pivoting* and by the column order: the mixed Cahn–Hilliard block pairs a
mass-matrix diagonal (μ rows, ~h²) with large off-diagonal mobility entries (~L),
so threshold partial pivoting keeps swapping rows and destroys any fill-reducing
order.  Measured by ``runs/bench_baseline.py`` (2.9k triangles, 9.2k unknowns, one
core, shared machine; factorise + solve, fill = nnz(L+U)/nnz(J)):

    ================================================  ========  =====
    setting                                           time      fill
    ================================================  ========  =====
    node-mmd, paired rows, threshold 1e-3 (default)   0.25-0.33 s  5.6
    node-mmd, threshold 1e-2                          1.3 s     12.6
    SuperLU COLAMD, threshold 1e-3 / 0.1 / 1.0        1.3 / 1.9 / 3.8 s   20 / 27 / 42
    SuperLU MMD_AT_PLUS_A or MMD_ATA (any threshold)  4-80 s    (not kept)
    ================================================  ========  =====

and with the default: 4.8k unknowns 0.06 s, 18k 0.55 s, 36k 1.2 s, 62k (20k triangles) 5.6 s.

Default (``ordering="node-mmd"``), measured fastest by ``runs/bench_baseline.py``:

1. a fill-reducing order of the *nodes* (minimum degree on the P1 node graph, via
   SuperLU's ``MMD_AT_PLUS_A`` on that small symmetric graph), expanded to the six
   dofs of each node, the three multipliers last;
2. rows paired per node as (u1, u2, μ_ξ-eq, ξ-eq, μ_ζ-eq, ζ-eq) against the columns
   (u1, u2, ξ, μ_ξ, ζ, μ_ζ), so the large entries (γ∇, L K_r∇) sit on the diagonal;
3. SuperLU with ``permc_spec="NATURAL"`` and ``diag_pivot_thresh=1e-3`` (diagonal pivots
   unless one is tiny: the multiplier rows have a zero diagonal until fill arrives).

Relative residuals ‖Jx + R‖/‖R‖ stay at 1e-14–1e-15.  ``ordering="superlu"`` uses
SuperLU's own ``permc_spec`` on the unpermuted matrix instead.

The factorisation itself is :class:`fipy_rafts.sparse_direct.DirectSolver`, the one the staggered
solver uses (no iterative refinement here); this module adds what is the baseline's own: the node
block permutation, the row/column equilibration and the options.  ``method="pypardiso"`` (or
``"auto"`` where it is installed) takes PARDISO, Intel MKL through the optional pypardiso, which
``make setup`` installs with the ``pardiso`` extra where PyPI has a wheel; it orders the
(node-permuted) matrix by itself.  No other direct solver is supported.

Row/column equilibration (``equilibrate=True``) divides each row and then each column by its
largest magnitude before factorising (off by default: with the default ordering it raised
the fill from 5.6 to 9.9).
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..sparse_direct import PERMC_SPECS, DirectSolver, pardiso_available

__all__ = ["LinearSolverOptions", "LinearSolver", "available_methods", "node_block_permutation"]

#: the options' ``method`` and the :class:`~fipy_rafts.sparse_direct.DirectSolver` backend of each
METHODS = {"splu": "superlu", "pypardiso": "pardiso", "auto": "auto"}


def available_methods():
    """Direct solvers importable here (``splu`` always, ``pypardiso`` with the optional PARDISO)."""
    return ["splu"] + (["pypardiso"] if pardiso_available() else [])


def node_block_permutation(triangles, dofs, n_extra, row_pairing=None, pair_rows=True, couplings=()):
    """Row and column permutations of the bordered system for a block node ordering.

    Parameters
    ----------
    triangles : (n_triangles, 3) node indices
    couplings : iterable of (test_nodes (n, a), trial_nodes (n, b)) further node couplings
        (e.g. the rim's recovered-gradient patches), added to the node graph
    dofs : (n_nodes, n_fields) global dof of each (node, field)
    n_extra : number of trailing unknowns (multipliers), kept last
    row_pairing : field order of the rows within a node block (default: identity)

    Returns ``(row_perm, col_perm)`` such that ``A[row_perm][:, col_perm]`` is factorised.
    """
    triangles = np.asarray(triangles)
    n_nodes, n_fields = dofs.shape
    rows = [np.repeat(triangles, 3, axis=1).ravel()]
    cols = [np.tile(triangles, (1, 3)).ravel()]
    for test, trial in couplings:
        test, trial = np.asarray(test), np.asarray(trial)
        r = np.broadcast_to(test[:, :, None], test.shape + trial.shape[1:2]).ravel()
        c = np.broadcast_to(trial[:, None, :], test.shape + trial.shape[1:2]).ravel()
        rows += [r, c]
        cols += [c, r]
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    graph = sp.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_nodes, n_nodes))
    graph = (graph + 10.0 * sp.eye(n_nodes)).tocsc()   # diagonally dominant: no pivoting
    perm_c = spla.splu(graph, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True}).perm_c
    node_order = np.argsort(perm_c)
    extra = np.arange(dofs.size, dofs.size + n_extra)
    col_perm = np.concatenate([dofs[node_order].ravel(), extra])
    order = list(range(n_fields)) if (row_pairing is None or not pair_rows) else list(row_pairing)
    row_perm = np.concatenate([dofs[node_order][:, order].ravel(), extra])
    return row_perm, col_perm


@dataclasses.dataclass(frozen=True)
class LinearSolverOptions:
    """Options of the Newton linear solve.

    Parameters
    ----------
    method : {"splu", "pypardiso", "auto"}
        SuperLU, or PARDISO (optional); ``auto`` takes PARDISO when installed, else SuperLU.
    ordering : {"node-mmd", "superlu"}
        Block node ordering computed once from the mesh (default), or SuperLU's ``permc_spec``.
    permc_spec : SuperLU column ordering (one of :data:`~fipy_rafts.sparse_direct.PERMC_SPECS`) for
        ``ordering="superlu"``.
    diag_pivot_thresh : SuperLU threshold for preferring the diagonal pivot.
    symmetric_mode : SuperLU ``SymmetricMode`` (pairs with ``MMD_AT_PLUS_A`` and a low threshold).
    equilibrate : scale rows then columns to unit max-norm before factorising.
    pair_rows : with ``node-mmd``, put each species' μ-equation on the species column (see above).
    """
    method: str = "splu"
    ordering: str = "node-mmd"
    permc_spec: str = "COLAMD"
    diag_pivot_thresh: float = 1e-3
    symmetric_mode: bool = True
    equilibrate: bool = False
    pair_rows: bool = True

    def __post_init__(self):
        if self.ordering not in ("node-mmd", "superlu"):
            raise ValueError(f"ordering {self.ordering!r}: expected 'node-mmd' or 'superlu'")
        if self.method not in METHODS:
            raise ValueError(f"linear solver method {self.method!r}: expected splu, pypardiso or auto")
        if self.permc_spec not in PERMC_SPECS:
            raise ValueError(f"permc_spec {self.permc_spec!r}: expected one of {', '.join(PERMC_SPECS)}")
        if not 0.0 <= self.diag_pivot_thresh <= 1.0:
            raise ValueError("diag_pivot_thresh must lie in [0, 1]")


class LinearSolver:
    """Solve ``A x = b`` for the Newton Jacobian; keeps timing statistics.

    The rows and columns are permuted by the node block order (``structure``, the arguments of
    :func:`node_block_permutation`, with ``ordering="node-mmd"``) and optionally equilibrated; the
    result is factorised by a :class:`~fipy_rafts.sparse_direct.DirectSolver` (:attr:`direct`).

    Attributes
    ----------
    method : str   the solver actually used ("splu" or "pypardiso")
    seconds, calls, factorizations : accumulated factorise+solve wall time, number of solves
        and of factorisations
    last_fill : nnz(L + U)/nnz(A) of the last factorisation (SuperLU only)
    """

    def __init__(self, options: LinearSolverOptions | None = None, structure: dict | None = None):
        self.options = o = options or LinearSolverOptions()
        self.row_perm = self.col_perm = None
        if structure is not None and o.ordering == "node-mmd":
            self.row_perm, self.col_perm = node_block_permutation(**structure, pair_rows=o.pair_rows)
        if o.method == "pypardiso" and not pardiso_available():
            raise ImportError(f"linear solver {o.method!r} is not installed (optional); use 'splu'")
        # the node order is applied here (rows and columns differ), so the solver sees the natural order
        ordering = "natural" if self.row_perm is not None else f"superlu:{o.permc_spec}"
        self.direct = DirectSolver(ordering, backend=METHODS[o.method], diag_pivot_thresh=o.diag_pivot_thresh,
                                   symmetric_mode=o.symmetric_mode, refine=0)
        self.method = {"superlu": "splu", "pardiso": "pypardiso"}[self.direct.backend]
        self.seconds = 0.0
        self.calls = 0
        self.factorizations = 0

    def factorize(self, A):
        """Factorise ``A`` once; returns ``solve(b)`` (reused by the Newton monotonicity test), valid
        until the next factorisation."""
        t0 = time.perf_counter()
        A = sp.csc_matrix(A)
        rp, cp = self.row_perm, self.col_perm
        natural = rp is not None
        if natural:
            A = A[rp][:, cp].tocsc()
        r = c = None
        if self.options.equilibrate:
            r = np.asarray(abs(A).max(axis=1).toarray()).ravel()
            r[r == 0] = 1.0
            A = sp.diags(1.0 / r) @ A
            c = np.asarray(abs(A).max(axis=0).toarray()).ravel()
            c[c == 0] = 1.0
            A = (A @ sp.diags(1.0 / c)).tocsc()
        direct = self.direct.factorize(A)
        if direct.backend == "superlu":
            self.last_fill = direct.fill / max(A.nnz, 1)
        count = direct.stats["factorizations"]
        self.seconds += time.perf_counter() - t0
        self.factorizations += 1

        def solve(b):
            if direct.stats["factorizations"] != count:
                raise RuntimeError("LinearSolver: solve of a replaced factorisation")
            t1 = time.perf_counter()
            b = np.asarray(b, dtype=float)
            if natural:
                b = b[rp]
            x = direct.solve(b / r if r is not None else b)
            if c is not None:
                x = x / c
            if natural:
                y = np.empty_like(x)
                y[cp] = x
                x = y
            self.seconds += time.perf_counter() - t1
            self.calls += 1
            return x
        return solve

    def solve(self, A, b):
        """Factorise and solve once."""
        return self.factorize(A)(b)

    def release(self):
        """Drop the factorisation (PARDISO's memory included)."""
        self.direct.release()
