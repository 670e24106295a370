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
SuperLU's own ``permc_spec`` on the unpermuted matrix instead.  Optional solvers are used
only when asked for (or with ``method="auto"``) and when importable: ``pypardiso`` (MKL
PARDISO; ``make setup`` installs it with the ``pardiso`` extra where PyPI has a wheel) and ``umfpack``
(scikit-umfpack, not a dependency).

Row/column equilibration (``equilibrate=True``) divides each row and then each column by its
largest magnitude before factorising (off by default: with the default ordering it raised
the fill from 5.6 to 9.9).
"""
from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

log = logging.getLogger(__name__)

__all__ = ["LinearSolverOptions", "LinearSolver", "available_methods", "node_block_permutation"]

PERMC_SPECS = ("COLAMD", "MMD_AT_PLUS_A", "MMD_ATA", "NATURAL")


def available_methods():
    """Direct solvers importable here (``splu`` always)."""
    out = ["splu"]
    try:
        import pypardiso  # noqa: F401
        out.append("pypardiso")
    except ImportError:
        pass
    try:
        import scikits.umfpack  # noqa: F401
        out.append("umfpack")
    except ImportError:
        pass
    return out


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
    method : {"splu", "pypardiso", "umfpack", "auto"}
        ``auto`` takes pypardiso, then umfpack, when installed, else splu.
    ordering : {"node-mmd", "superlu"}
        Block node ordering computed once from the mesh (default), or SuperLU's ``permc_spec``.
    permc_spec : SuperLU column ordering (one of :data:`PERMC_SPECS`) for ``ordering="superlu"``.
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
        if self.method not in ("splu", "pypardiso", "umfpack", "auto"):
            raise ValueError(f"linear solver method {self.method!r}: expected splu, pypardiso, umfpack or auto")
        if self.permc_spec not in PERMC_SPECS:
            raise ValueError(f"permc_spec {self.permc_spec!r}: expected one of {', '.join(PERMC_SPECS)}")
        if not 0.0 <= self.diag_pivot_thresh <= 1.0:
            raise ValueError("diag_pivot_thresh must lie in [0, 1]")


class LinearSolver:
    """Solve ``A x = b`` for the Newton Jacobian; keeps timing statistics.

    Attributes
    ----------
    method : str   the solver actually used
    seconds, calls, factorizations : accumulated factorise+solve wall time, number of solves
        and of factorisations
    """

    def __init__(self, options: LinearSolverOptions | None = None, structure: dict | None = None):
        self.options = options or LinearSolverOptions()
        self.row_perm = self.col_perm = None
        if structure is not None and self.options.ordering == "node-mmd":
            self.row_perm, self.col_perm = node_block_permutation(**structure, pair_rows=self.options.pair_rows)
        method = self.options.method
        if method == "auto":
            avail = available_methods()
            method = next(m for m in ("pypardiso", "umfpack", "splu") if m in avail)
        elif method != "splu" and method not in available_methods():
            raise ImportError(f"linear solver {method!r} is not installed (optional); use 'splu'")
        self.method = method
        self.seconds = 0.0
        self.calls = 0
        self.factorizations = 0

    def factorize(self, A):
        """Factorise ``A`` once; returns ``solve(b)`` (reused by the Newton monotonicity test)."""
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
        if self.method == "splu":
            o = self.options
            lu = spla.splu(A, permc_spec="NATURAL" if natural else o.permc_spec,
                           diag_pivot_thresh=o.diag_pivot_thresh, options={"SymmetricMode": o.symmetric_mode})
            self.last_fill = (lu.L.nnz + lu.U.nnz) / max(A.nnz, 1)
            inner = lu.solve
        elif self.method == "pypardiso":
            import pypardiso
            solver = pypardiso.PyPardisoSolver()
            Ar = A.tocsr()
            solver.factorize(Ar)
            inner = lambda b: solver.solve(Ar, b)  # noqa: E731
        else:
            import scikits.umfpack as um
            lu = um.splu(A)
            inner = lu.solve
        self.seconds += time.perf_counter() - t0
        self.factorizations += 1

        def solve(b):
            t1 = time.perf_counter()
            b = np.asarray(b, dtype=float)
            if natural:
                b = b[rp]
            x = inner(b / r if r is not None else b)
            if c is not None:
                x = x / c
            if natural:
                y = np.empty_like(x)
                y[cp] = x
                x = y
            self.seconds += time.perf_counter() - t1
            self.calls += 1
            if not np.all(np.isfinite(x)):
                raise np.linalg.LinAlgError("linear solve produced non-finite values")
            return x
        return solve

    def solve(self, A, b):
        """Factorise and solve once."""
        return self.factorize(A)(b)
