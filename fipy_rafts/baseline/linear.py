"""Sparse direct solves of the bordered Newton Jacobian.

scipy's SuperLU (:func:`scipy.sparse.linalg.splu`) is the default and the
only required solver.  Its speed on these coupled, unsymmetric Jacobians
depends strongly on the column ordering and the pivot threshold; the
defaults below are the fastest combination measured by
``runs/bench_baseline.py`` (see the table in its docstring).  Optional
solvers are used only when asked for (or with ``method="auto"``) and when
importable: ``pypardiso`` (MKL PARDISO) and ``umfpack`` (scikit-umfpack).

Row/column equilibration (``equilibrate=True``) divides each row and then
each column by its largest magnitude before factorising: the mechanics rows
scale like G ~ 1 MPa, the species mass rows like h²/dt, so unscaled
threshold pivoting compares unlike quantities.
"""
from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

log = logging.getLogger(__name__)

__all__ = ["LinearSolverOptions", "LinearSolver", "available_methods"]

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


@dataclasses.dataclass(frozen=True)
class LinearSolverOptions:
    """Options of the Newton linear solve.

    Parameters
    ----------
    method : {"splu", "pypardiso", "umfpack", "auto"}
        ``auto`` takes pypardiso, then umfpack, when installed, else splu.
    permc_spec : SuperLU column ordering (one of :data:`PERMC_SPECS`).
    diag_pivot_thresh : SuperLU threshold for preferring the diagonal pivot.
    symmetric_mode : SuperLU ``SymmetricMode`` (pairs with ``MMD_AT_PLUS_A`` and a low threshold).
    equilibrate : scale rows then columns to unit max-norm before factorising.
    """
    method: str = "splu"
    permc_spec: str = "MMD_AT_PLUS_A"
    diag_pivot_thresh: float = 0.1
    symmetric_mode: bool = True
    equilibrate: bool = True

    def __post_init__(self):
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

    def __init__(self, options: LinearSolverOptions | None = None):
        self.options = options or LinearSolverOptions()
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
            lu = spla.splu(A, permc_spec=o.permc_spec, diag_pivot_thresh=o.diag_pivot_thresh,
                           options={"SymmetricMode": o.symmetric_mode})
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
            x = inner(b / r if r is not None else b)
            if c is not None:
                x = x / c
            self.seconds += time.perf_counter() - t1
            self.calls += 1
            if not np.all(np.isfinite(x)):
                raise np.linalg.LinAlgError("linear solve produced non-finite values")
            return x
        return solve

    def solve(self, A, b):
        """Factorise and solve once."""
        return self.factorize(A)(b)
