"""Sparse direct solves behind one interface: ``DirectSolver.factorize(A)`` then ``solve(b)``.

A solver is meant for a sequence of matrices with one sparsity pattern and
changing values (Newton Jacobians, the species blocks of successive sweeps).
Everything that depends on the pattern only is computed at the first
factorisation of a pattern and reused while the pattern stays the same:

* the fill-reducing ordering and the index map that writes ``A.data`` into
  the permuted matrix (a gather, no sparse re-indexing per factorisation);
* with PARDISO, the symbolic analysis (phase 11); later factorisations run the
  numerical phase 22 only.

Backends
--------
``"superlu"`` (scipy, always available)
    ``scipy.sparse.linalg.splu`` of the permuted matrix with
    ``permc_spec="NATURAL"``.  The ordering is one of

    * ``"mmd"``: minimum degree on Aᵀ + A, symmetric permutation, SuperLU's
      symmetric mode (diagonal pivots preferred, threshold
      ``diag_pivot_thresh``);
    * ``"colamd"``: COLAMD column ordering, partial pivoting (threshold 1);
    * ``"natural"``: no permutation, symmetric mode;
    * an integer array ``order`` (new → old) or a callable ``order(A)``
      returning one: the symmetric permutation A[order][:, order] (for example
      a geometric nested dissection), symmetric mode;
    * ``"superlu:SPEC"``, SPEC one of :data:`PERMC_SPECS`: SuperLU's own column
      ordering ``permc_spec=SPEC``, computed by SuperLU at every factorisation
      (no fixed permutation).

    "mmd" and "colamd" are computed by SuperLU at the first factorisation of a
    pattern (its ``perm_c``, at the price of one extra factorisation) and then
    applied as a fixed permutation.  The diagonal threshold matters with the
    ordering: on an interleaved Cahn–Hilliard (n, ψ) block, "mmd" with
    threshold 0.1 pivots off the diagonal and fills in ~50× more, while a
    nested-dissection order keeps its fill with 0.1 and reaches ~1e-12
    residuals where threshold 0 leaves ~1e-9 (``runs/bench_direct.py``).
    ``symmetric_mode`` (True or False) overrides the mode these orderings
    imply; SuperLU then pivots with threshold ``diag_pivot_thresh`` in either mode.
``"pardiso"`` (optional: ``pip install .[pardiso]``, Intel MKL through pypardiso)
    Real nonsymmetric PARDISO (mtype 11) with its own METIS nested-dissection
    ordering computed in the analysis phase once per pattern, without the
    value-dependent weighted matching and scaling (``pardiso_matching``);
    ``ordering`` and ``diag_pivot_thresh`` do not apply.  PARDISO replaces tiny pivots by ±1e-13·‖A‖ instead of
    pivoting across supernodes; after such a perturbation its solves apply two
    steps of iterative refinement (iparm 8 = 0), otherwise none.
``"auto"``
    PARDISO when pypardiso imports, else SuperLU.  Measured on one core
    (``runs/bench_direct.py``): PARDISO's numerical factorisation is 1.6–3.4×
    faster than SuperLU's best ordering on the mechanics Jacobians and the
    species blocks at 3k–47k cells, and its solves are no slower.

Accuracy
--------
``solve`` applies ``refine`` steps of iterative refinement with the matrix
that was factorised, x ← x + LU⁻¹(b − A x), and raises
:class:`DirectSolverError` when the solution is not finite (a singular or
overflowing factorisation is never returned as a solution).

One live factorisation per solver: ``factorize`` replaces the previous one
(hold two solvers to keep two factors).

It is the one sparse factorisation of the package: the species pair blocks
(:mod:`fipy_rafts.pair_system`), the mechanics' bordered LU
(:mod:`fipy_rafts.mechanics.bordered`) and the baseline's Newton solves
(:class:`fipy_rafts.baseline.linear.LinearSolver`, which adds its node block
permutation and equilibration) all go through :class:`DirectSolver`.
"""
from __future__ import annotations

import logging
import os
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

log = logging.getLogger(__name__)

__all__ = ["DirectSolver", "DirectSolverError", "pardiso_available", "BACKENDS", "PERMC_SPECS"]

BACKENDS = ("auto", "superlu", "pardiso")

#: SuperLU's column orderings (``permc_spec``) for the ordering ``"superlu:SPEC"``
PERMC_SPECS = ("COLAMD", "MMD_AT_PLUS_A", "MMD_ATA", "NATURAL")

try:  # optional extra: pip install .[pardiso]
    import pypardiso as _pypardiso
except ImportError:  # pragma: no cover - depends on the environment
    _pypardiso = None
else:
    # pypardiso looks for MKL's runtime library by a recursive search of the environment's library folders
    # every time a solver is made (0.1 s idle, 0.6 s on a loaded machine: four solvers a run) unless the
    # variable PYPARDISO_MKL_RT names it; its import has found it once, so name it for the solvers made here
    _mkl_rt = getattr(getattr(getattr(_pypardiso, "ps", None), "libmkl", None), "_name", None)
    if _mkl_rt and os.path.isfile(_mkl_rt):
        os.environ.setdefault("PYPARDISO_MKL_RT", _mkl_rt)


def pardiso_available() -> bool:
    """True when the optional PARDISO backend (pypardiso + MKL) can be used."""
    return _pypardiso is not None


class DirectSolverError(RuntimeError):
    """A factorisation or solve failed (singular matrix, PARDISO error, non-finite solution)."""


class _Pattern:
    """Pattern-dependent data of one sparsity pattern (ordering, permutation gather)."""

    def __init__(self, A, fmt):
        self.fmt = fmt
        self.shape = A.shape
        self.indptr = A.indptr.copy()
        self.indices = A.indices.copy()
        self.order = None          # new -> old (symmetric) or column order, None: identity
        self.gather = None         # A.data[gather] = data of the permuted CSC matrix
        self.p_indptr = self.p_indices = None
        self.symmetric_mode = True
        self.permc_spec = "NATURAL"   # SuperLU's column ordering of the permuted matrix
        self.pardiso = None        # analysed pypardiso solver

    def matches(self, A, fmt):
        if fmt != self.fmt or A.shape != self.shape:
            return False
        if A.indptr is self.indptr and A.indices is self.indices:
            return True
        return np.array_equal(A.indptr, self.indptr) and np.array_equal(A.indices, self.indices)

    def set_permutation(self, order, symmetric):
        """Fix the permutation (new → old indices; rows and columns, or columns only) and its gather."""
        n = self.shape[0]
        self.order = None if order is None else np.asarray(order, dtype=np.int64)
        self.symmetric_mode = symmetric
        nnz = len(self.indices)
        cls = sp.csc_matrix if self.fmt == "csc" else sp.csr_matrix
        marker = cls((np.arange(1, nnz + 1, dtype=np.float64), self.indices, self.indptr), shape=self.shape)
        if self.order is not None:
            if len(self.order) != n or not np.array_equal(np.sort(self.order), np.arange(n)):
                raise ValueError("ordering is not a permutation of the unknowns")
            marker = marker[self.order][:, self.order] if symmetric else marker[:, self.order]
        marker = marker.tocsc()
        marker.sort_indices()
        self.gather = marker.data.astype(np.int64) - 1
        self.p_indptr, self.p_indices = marker.indptr, marker.indices


class DirectSolver:
    """LU factorisation and solves for a sequence of same-pattern sparse matrices.

    Parameters
    ----------
    ordering : {"mmd", "colamd", "natural", "superlu:SPEC"}, array or callable
        Fill-reducing ordering of the SuperLU backend (module docstring); computed once per pattern
        (except "superlu:SPEC", SuperLU's own at every factorisation).
    backend : {"auto", "superlu", "pardiso"}
    diag_pivot_thresh : float
        SuperLU's threshold for keeping a diagonal pivot in symmetric mode (0: always the
        diagonal, the fill of the symbolic ordering; raise it for matrices with weak diagonals).
    symmetric_mode : bool or None
        SuperLU's symmetric mode, overriding the ordering's (None: "colamd" and "superlu:COLAMD"
        pivot partially with threshold 1, the others are symmetric).  Given, the pivoting
        threshold is ``diag_pivot_thresh`` in either mode.
    refine : int
        Iterative-refinement steps per solve.
    pardiso_matching : bool
        PARDISO's weighted matching and scaling (MKL's default for nonsymmetric matrices).  They
        are computed from the values of the first matrix of a pattern and kept for the later
        ones, so a factorisation would depend on the history of the solver; off (default), the
        analysis depends on the pattern only and equal matrices give bitwise equal solutions.

    Attributes
    ----------
    backend : str
        The backend in use ("superlu" or "pardiso").
    stats : dict
        Counts (analyses, factorizations, solves) and seconds (analysis, factor, solve).
    """

    def __init__(self, ordering="mmd", *, backend="auto", diag_pivot_thresh=0.0, refine=1,
                 pardiso_matching=False, symmetric_mode=None):
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if backend == "auto":
            backend = "pardiso" if pardiso_available() else "superlu"
        if backend == "pardiso" and not pardiso_available():
            raise ValueError("backend 'pardiso' needs pypardiso (pip install .[pardiso])")
        if isinstance(ordering, str) and ordering not in ("mmd", "colamd", "natural") and not (
                ordering.startswith("superlu:") and ordering[len("superlu:"):] in PERMC_SPECS):
            raise ValueError(f"ordering must be 'mmd', 'colamd', 'natural', 'superlu:SPEC' (SPEC one of "
                             f"{', '.join(PERMC_SPECS)}), an array or a callable, got {ordering!r}")
        self.backend = backend
        self.ordering = ordering
        self.diag_pivot_thresh = float(diag_pivot_thresh)
        self.refine = int(refine)
        self.pardiso_matching = bool(pardiso_matching)
        self.symmetric_mode = None if symmetric_mode is None else bool(symmetric_mode)
        self._pattern = None
        self._A = None
        self._lu = None
        self.stats = {"analyses": 0, "factorizations": 0, "solves": 0,
                      "analysis_seconds": 0.0, "factor_seconds": 0.0, "solve_seconds": 0.0}

    # ------------------------------------------------------------------ factorisation
    @property
    def factorized(self) -> bool:
        return self._A is not None

    @property
    def matrix(self):
        """The matrix of the live factorisation (the one :meth:`solve` inverts), or None."""
        return self._A

    @property
    def fill(self) -> int:
        """Non-zeros of the factors (L + U), or −1 when the backend does not report it."""
        if self._lu is None:
            return -1
        if self.backend == "superlu":
            return int(self._lu.L.nnz + self._lu.U.nnz)
        return int(self._pattern.pardiso.get_iparm(18))

    def factorize(self, A) -> "DirectSolver":
        """Factorise the square sparse matrix A (CSR or CSC; other formats are converted)."""
        if not sp.issparse(A) or A.format not in ("csr", "csc"):
            A = sp.csc_matrix(A)
        if A.shape[0] != A.shape[1]:
            raise ValueError(f"matrix must be square, got {A.shape}")
        if not A.has_sorted_indices:
            A = A.copy()
            A.sort_indices()
        A = A.astype(np.float64, copy=False)
        tic = time.perf_counter()
        if self._pattern is None or not self._pattern.matches(A, A.format):
            self.release()
            self._pattern = _Pattern(A, A.format)
            try:
                self._analyse(A)
            except RuntimeError as exc:
                self._pattern = None
                raise DirectSolverError(f"{self.backend} analysis failed: {exc}") from exc
            self.stats["analyses"] += 1
            self.stats["analysis_seconds"] += time.perf_counter() - tic
            tic = time.perf_counter()
        self._lu = None
        self._A = None
        try:
            if self.backend == "superlu":
                self._lu = self._superlu(A)
            else:
                self._lu = self._pardiso_factor(A)
        except RuntimeError as exc:
            raise DirectSolverError(f"{self.backend} factorisation failed: {exc}") from exc
        self._A = A
        self.stats["factorizations"] += 1
        self.stats["factor_seconds"] += time.perf_counter() - tic
        return self

    def _analyse(self, A):
        pat = self._pattern
        if self.backend == "pardiso":
            pat.pardiso = solver = _pypardiso.PyPardisoSolver(mtype=11)
            for index, value in self._pardiso_iparm().items():
                solver.set_iparm(index, value)
            self._pardiso_call(solver, A, np.zeros((A.shape[0], 1)), 11)
            return
        ordering = self.ordering
        if isinstance(ordering, str) and ordering in ("mmd", "colamd"):
            symmetric = ordering == "mmd" if self.symmetric_mode is None else self.symmetric_mode
            lu = spla.splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A" if ordering == "mmd" else "COLAMD",
                           diag_pivot_thresh=self._threshold(symmetric), options=dict(SymmetricMode=symmetric))
            pat.set_permutation(np.argsort(lu.perm_c), symmetric)
        elif isinstance(ordering, str) and ordering.startswith("superlu:"):
            pat.permc_spec = ordering[len("superlu:"):]
            pat.set_permutation(None, pat.permc_spec != "COLAMD" if self.symmetric_mode is None
                                else self.symmetric_mode)
        elif isinstance(ordering, str):      # natural
            pat.set_permutation(None, True if self.symmetric_mode is None else self.symmetric_mode)
        else:
            order = ordering(A) if callable(ordering) else ordering
            pat.set_permutation(order, True if self.symmetric_mode is None else self.symmetric_mode)

    def _threshold(self, symmetric):
        """SuperLU's pivoting threshold: ``diag_pivot_thresh``, or 1 (partial pivoting) in the
        nonsymmetric mode an ordering implies."""
        return self.diag_pivot_thresh if symmetric or self.symmetric_mode is not None else 1.0

    def _superlu(self, A):
        pat = self._pattern
        B = sp.csc_matrix((A.data[pat.gather], pat.p_indices, pat.p_indptr), shape=A.shape)
        return spla.splu(B, permc_spec=pat.permc_spec, diag_pivot_thresh=self._threshold(pat.symmetric_mode),
                         options=dict(SymmetricMode=pat.symmetric_mode))

    def _pardiso_iparm(self):
        """PARDISO controls (1-based iparm): MKL's nonsymmetric defaults except where noted."""
        iparm = {1: 1,           # the values below, not MKL's defaults
                 2: 2,           # METIS nested dissection
                 8: 0,           # refinement only after perturbed pivots (default: two steps every solve)
                 10: 13,         # perturb pivots below 1e-13 ‖A‖
                 18: -1}         # report the factor's non-zeros
        # weighted matching and scaling (iparm 13, 11) are computed from the values seen by the
        # analysis and then kept: results would depend on which matrix came first
        iparm[11] = iparm[13] = 1 if self.pardiso_matching else 0
        return iparm

    @staticmethod
    def _pardiso_call(solver, A, b, phase):
        solver._check_A(A)          # CSR, or CSC as the transposed CSR (PARDISO solves Aᵀ then)
        solver.set_phase(phase)
        try:
            return solver._call_pardiso(A, np.asfortranarray(b))   # PARDISO reads b column-major
        except _pypardiso.pardiso_wrapper.PyPardisoError as exc:
            raise DirectSolverError(f"PARDISO phase {phase} failed: {exc}") from exc

    def _pardiso_factor(self, A):
        solver = self._pattern.pardiso
        self._pardiso_call(solver, A, np.zeros((A.shape[0], 1)), 22)
        perturbed = int(solver.get_iparm(14))
        if perturbed:
            log.debug("PARDISO perturbed %d pivots", perturbed)
        return solver

    def release(self):
        """Drop the factorisation and the pattern data (PARDISO's memory included)."""
        if self._pattern is not None and self._pattern.pardiso is not None:
            self._pattern.pardiso.free_memory(everything=True)
        self._pattern = self._lu = self._A = None

    # ------------------------------------------------------------------ solves
    def _apply(self, b):
        """One application of the factors (no refinement)."""
        pat = self._pattern
        if self.backend == "pardiso":
            return self._pardiso_call(self._lu, self._A, np.asarray(b, dtype=np.float64), 33)
        if pat.order is None:
            return self._lu.solve(b)
        if pat.symmetric_mode:
            y = self._lu.solve(b[pat.order])
        else:
            y = self._lu.solve(b)
        x = np.empty_like(y)
        x[pat.order] = y
        return x

    def solve(self, b):
        """x = A⁻¹ b for the last factorised A; b of shape (n,) or (n, k)."""
        if not self.factorized:
            raise DirectSolverError("solve called before factorize")
        tic = time.perf_counter()
        b = np.asarray(b, dtype=np.float64)
        x = self._apply(b)
        for _ in range(self.refine):
            x = x + self._apply(b - self._A @ x)
        if not np.all(np.isfinite(x)):
            raise DirectSolverError(f"non-finite solution ({self.backend}): singular or ill-conditioned matrix")
        self.stats["solves"] += 1
        self.stats["solve_seconds"] += time.perf_counter() - tic
        return x
