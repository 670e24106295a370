"""The bordered linear solve of a mechanics Newton step (model guide §10, "Mechanics").

The rigid modes are removed by three constraint rows C, so a Newton step solves
[[J, Cᵀ], [C, 0]] [dx; dλ] = [b1; b2].  :class:`BorderedLU` does it with one sparse LU of J
with three pinned degrees of freedom (:func:`rigid_mode_pins`, :func:`pinned`,
:func:`pinned_matrix`) and a 6 × 6 Schur step; :func:`direct_solver` makes the
:class:`~fipy_rafts.sparse_direct.DirectSolver` that factorises it.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..sparse_direct import DirectSolver

__all__ = ["BorderedLU", "ORDERINGS", "direct_solver", "pinned", "pinned_matrix", "rigid_mode_pins"]

#: fill-reducing orderings of the pinned Jacobian (:func:`direct_solver`)
ORDERINGS = ("nd", "symmetric", "colamd")


def rigid_mode_pins(cell_centers, length_scale, n_points):
    """The three pinned degrees of freedom: u_x and u_y of the cell nearest the centre and u_y of
    the cell nearest (R/2, 0), R = ``length_scale`` (indices into [u_x points, u_y points])."""
    X = cell_centers
    a = int(np.argmin(np.linalg.norm(X, axis=1)))
    b = int(np.argmin(np.linalg.norm(X - np.array([0.5 * length_scale, 0.0]), axis=1)))
    return np.array([a, n_points + a, n_points + b])


def pinned(J, pins):
    """A = J + σ E Eᵀ and σ = mean |diag J| (E selects the ``pins``), as used by :class:`BorderedLU`."""
    sigma = float(np.abs(J.diagonal()).mean())
    E = sp.csc_matrix((np.ones(len(pins)), (pins, np.arange(len(pins)))), shape=(J.shape[0], len(pins)))
    return (J + sigma * (E @ E.T)).tocsc(), sigma


class BorderedLU:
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


def pinned_matrix(pattern, coefficients, pins):
    """(A, σ) of :func:`pinned` for the Jacobian of a
    :class:`~fipy_rafts.fv_operators.BlockProductPattern` with the given ``coefficients``, written
    straight into the pattern's data."""
    data = pattern.data(coefficients)
    sigma = float(np.abs(data[pattern.diagonal]).mean())
    data[pattern.diagonal[pins]] += sigma
    return pattern.matrix(None, data=data), sigma


def direct_solver(ordering, backend, nd_order):
    """The DirectSolver of a pinned Jacobian.

    ``ordering`` is one of :data:`ORDERINGS`: "nd", the nested-dissection permutation
    ``nd_order()`` (a callable, called here); "symmetric", minimum degree on Aᵀ + A, both in
    SuperLU's symmetric mode with diagonal pivots preferred (threshold 0.1); "colamd", COLAMD with
    partial pivoting.  PARDISO (``backend``) orders by itself.  No iterative refinement."""
    spec = {"nd": nd_order, "symmetric": "mmd", "colamd": "colamd"}[ordering]
    return DirectSolver(spec() if callable(spec) else spec, backend=backend, diag_pivot_thresh=0.1, refine=0)
