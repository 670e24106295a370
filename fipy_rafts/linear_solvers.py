"""Linear solvers of the species' (n, ψ) pairs: FiPy solver classes that always solve and time it.

:func:`make_linear_solver` returns one for FiPy's own assembly
(``assembly = "fipy"`` in :mod:`fipy_rafts.species`); the fixed-pattern
assembly solves with :mod:`fipy_rafts.pair_system` and the mechanics with
:mod:`fipy_rafts.sparse_direct`.
"""
from __future__ import annotations

import time

import numpy as np
from fipy.solvers.scipy import LinearGMRESSolver, LinearLUSolver
from fipy.solvers.scipy.preconditioners import JacobiPreconditioner
from scipy.sparse.linalg import splu

__all__ = ["LINEAR_SOLVERS", "SolverFailure", "TimedLU", "TimedGMRES", "make_linear_solver"]

LINEAR_SOLVERS = ("lu", "gmres")


class SolverFailure(RuntimeError):
    """A linear solve did not converge (Krylov) or produced non-finite values."""


class TimedLU(LinearLUSolver):
    """scipy sparse LU that always solves, with one step of iterative refinement, and times it.

    FiPy's own ``LinearLUSolver._solve_`` first checks the residual of the initial guess against
    ``tolerance`` (default 1e-5) times a scale and returns the guess *unsolved* when it passes; inside
    Newton/coupling sweeps the guess is the previous iterate, so the default LU silently leaves
    relative errors ~1e-6 (measured here: 1.6e-7 in ξ after one step).  This override factorises
    and solves every time.
    """

    solve_seconds = 0.0

    def _solve_(self, L, x, b):
        t0 = time.perf_counter()
        try:
            maxdiag = float(np.max(np.abs(L.diagonal())))
            A = (L * (1.0 / maxdiag)).asformat("csc")
            rhs = b * (1.0 / maxdiag)
            lu = splu(A, diag_pivot_thresh=1.0, relax=1, panel_size=10, permc_spec=3)
            x = lu.solve(rhs)
            x = x + lu.solve(rhs - A @ x)
            if not np.all(np.isfinite(x)):
                raise SolverFailure("LU produced non-finite values")
            return x
        finally:
            self.solve_seconds += time.perf_counter() - t0


class TimedGMRES(LinearGMRESSolver):
    """scipy GMRES (criterion "initial"); raises :class:`SolverFailure` when it does not converge."""

    solve_seconds = 0.0

    def _solve_(self, L, x, b):
        t0 = time.perf_counter()
        try:
            x = super()._solve_(L, x, b)
        finally:
            self.solve_seconds += time.perf_counter() - t0
        conv = getattr(self, "convergence", None)
        if conv is not None and getattr(conv, "status_code", 0) != 0:
            raise SolverFailure(f"GMRES did not converge: {conv}")
        return x


def make_linear_solver(kind: str = "lu", tolerance: float = 1e-13, iterations: int = 500):
    """The linear solver of one (n, ψ) pair.

    Parameters
    ----------
    kind : {"lu", "gmres"}
        ``"lu"``: scipy sparse LU, solved every time (default; :class:`TimedLU`).
        ``"gmres"``: scipy GMRES with a Jacobi preconditioner, ``criterion="RHS"`` (residual ≤
        ``tolerance`` ‖b‖; the "initial" criterion cannot be met once the sweeps have converged) and
        a convergence check that raises :class:`SolverFailure`.  Measured: it agrees with LU to
        2e-10 for Δt = 1e-6 s and fails (raises) for Δt = 1e-3 s on a 400-cell disk; it is not
        competitive on these saddle-point systems and is offered for experiments only.
    """
    if kind == "lu":
        return TimedLU()
    if kind == "gmres":
        return TimedGMRES(tolerance=tolerance, criterion="RHS", iterations=iterations,
                           precon=JacobiPreconditioner())
    raise ValueError(f"linear_solver: {kind!r} is not one of {', '.join(LINEAR_SOLVERS)}")
