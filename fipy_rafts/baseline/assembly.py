"""P1 assembly: element residuals and exact Jacobians from pointwise coefficients.

For a pointwise residual ``Res[i, m](Z)`` (field ``i``; ``m = 0`` the
coefficient of the test value, ``m = 1, 2`` of its gradient) and the
augmented P1 test functions ``T[a, m] = (φ_a, ∂_1φ_a, ∂_2φ_a)`` at each
quadrature point, the element residual and Jacobian are

.. math::

    R_{a i} = \\sum_q w_q\\, T_{q,a m}\\, \\mathrm{Res}_{q, i m},\\qquad
    K_{a i, b j} = \\sum_q w_q\\, T_{q,a m}\\, M_{q, i m, j n}\\, T_{q, b n},\\qquad
    M_{q, i m, j n} = \\frac{\\partial \\mathrm{Res}_{i m}}{\\partial Z_{j n}}(Z_q)

where ``Z[j, n] = Σ_b T[b, n] U_{b j}``.  :func:`linearize` gets ``M`` from
complex steps, ``M[:, :, j, n] = Im Res(Z + i h e_{jn}) / h`` (no subtractive
cancellation, so exact to round-off for ``h = 1e-30``): the solver uses it for
the rim (facet) terms, and the bulk's blockwise Jacobian
(:mod:`fipy_rafts.baseline.jacobian`) is tested against it.  Bulk and rim use
skfem's :class:`~skfem.Basis` and :class:`~skfem.FacetBasis` (the facet basis
carries the adjacent triangle's full gradient, which the follower traction
needs for det F0).  The geometric factor of ``K`` (:func:`basis_products`)
is fixed for a mesh; :func:`patch_gradient_weights` gives second-order
recovered gradients (the rim's det F0, the cell φ).

The global matrix has a fixed pattern: :class:`SparsePattern` maps every
local entry to its slot in the CSC data array once, so each Newton iteration
is one ``np.bincount``.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp

__all__ = ["QuadratureData", "element_data", "facet_data", "linearize", "element_residuals", "element_matrices",
           "basis_products",
           "patch_gradient_weights", "recovered_rim_gradient", "SparsePattern", "dof_map"]

COMPLEX_STEP = 1e-30


@dataclasses.dataclass
class QuadratureData:
    """Augmented P1 test functions at quadrature points of elements or rim facets.

    Attributes
    ----------
    T : (n, q, 3, 3)   T[e, q, a, m]: value (m = 0) and gradient (m = 1, 2) of local hat a
    dx : (n, q)        quadrature weights times Jacobians (area or length)
    nodes : (n, 3)     global node of local hat a
    X : (n, q, 2)      reference coordinates of the points
    N : (n, q, 2) or None   outward facet normals (facets only)
    element : (n,)     the triangle each row belongs to
    T_trial, nodes_trial : (n, q, P, 3), (n, P) or None
        Trial functions when they differ from the test hats (the rim's recovered gradient:
        values from the P1 trace, gradients from a patch fit over P nodes).
    """
    T: np.ndarray
    dx: np.ndarray
    nodes: np.ndarray
    X: np.ndarray
    N: np.ndarray | None
    element: np.ndarray
    T_trial: np.ndarray | None = None
    nodes_trial: np.ndarray | None = None

    @property
    def n(self) -> int:
        return self.T.shape[0]

    @property
    def trial(self):
        """(T, nodes) of the trial side."""
        return (self.T, self.nodes) if self.T_trial is None else (self.T_trial, self.nodes_trial)

    def interpolate(self, U):
        """Z[e, q, i, m] from nodal values U (n_nodes, n_fields) (trial side)."""
        T, nodes = self.trial
        return np.einsum("eqam,eai->eqim", T, U[nodes], optimize=True)


def _from_basis(basis, normals=None, element=None):
    vals = np.stack([np.asarray(basis.basis[a][0]) for a in range(3)], axis=-1)          # (n, q, a)
    grads = np.stack([basis.basis[a][0].grad for a in range(3)], axis=-1)          # (2, n, q, a)
    T = np.concatenate([vals[..., None], np.moveaxis(grads, 0, -1)], axis=-1)      # (n, q, a, 3)
    X = np.moveaxis(np.asarray(basis.global_coordinates()), 0, -1)
    return QuadratureData(T=np.ascontiguousarray(T), dx=np.asarray(basis.dx), nodes=basis.element_dofs.T.copy(),
                          X=X, N=normals, element=element)


def element_data(skmesh, intorder=4) -> QuadratureData:
    """Bulk quadrature data on a :class:`skfem.MeshTri` (P1)."""
    from skfem import Basis, ElementTriP1
    basis = Basis(skmesh, ElementTriP1(), intorder=intorder)
    return _from_basis(basis, element=np.arange(skmesh.t.shape[1]))


def facet_data(skmesh, intorder=4) -> QuadratureData:
    """Rim quadrature data: boundary facets, with the adjacent triangle's hats and gradients."""
    from skfem import ElementTriP1, FacetBasis
    facets = skmesh.boundary_facets()
    fb = FacetBasis(skmesh, ElementTriP1(), facets=facets, intorder=intorder)
    normals = np.moveaxis(np.asarray(fb.normals), 0, -1)
    element = skmesh.f2t[0, facets]
    return _from_basis(fb, normals=normals, element=element)


def linearize(func, Z, want_jacobian=True, inputs=None, h=COMPLEX_STEP):
    """Residual coefficients and their exact derivatives by complex step.

    Parameters
    ----------
    func : callable Zf -> Res on field-first arrays (nf, 3, ...); complex-analytic in Zf
    Z : real array (n, q, nf, 3)
    inputs : list of (j, l) or None
        The components of Z the residual depends on (others get zero derivatives).

    Returns
    -------
    Res : (n, q, nf, 3)
    M : (n, q, 3, 3, nf, nf) or None, ``M[e, q, m, l, i, j] = ∂Res[i, m]/∂Z[j, l]``
        (the layout :func:`element_matrices` contracts with one batched matmul).
    """
    Zf = np.ascontiguousarray(np.moveaxis(Z, (2, 3), (0, 1)))  # (nf, 3, n, q)
    if not want_jacobian:
        return np.moveaxis(np.asarray(func(Zf)).real, (0, 1), (2, 3)), None
    nf = Z.shape[-2]
    if inputs is None:
        inputs = [(j, m) for j in range(nf) for m in range(3)]
    k = len(inputs)
    Zb = np.empty(Zf.shape[:2] + (k,) + Zf.shape[2:], dtype=complex)  # (nf, 3, k, n, q)
    Zb[...] = Zf[:, :, None]
    for kk, (j, m) in enumerate(inputs):
        Zb[j, m, kk] += 1j * h
    out = func(Zb)  # (nf, 3, k, n, q)
    Res = np.moveaxis(out[:, :, 0].real, (0, 1), (2, 3))
    n, q = Zf.shape[2:]
    M = np.zeros((n, q, 3, 3, nf, nf))
    dim = np.moveaxis(out.imag, (3, 4, 1, 0), (0, 1, 2, 3)) / h   # (n, q, m, i, k)
    for kk, (j, l) in enumerate(inputs):
        M[:, :, :, l, :, j] = dim[..., kk]
    return Res, M


def element_residuals(T, dx, Res):
    """R[e, a, i] = Σ_q dx T[e, q, a, m] Res[e, q, i, m]."""
    return np.einsum("eqam,eq,eqim->eai", T, dx, Res, optimize=True)


def basis_products(T, dx, T_trial=None):
    """C[e, a·b, q·m·l] = dx T[e,q,a,m] T'[e,q,b,l] (T' = ``T_trial`` or T): the geometric factor of
    :func:`element_matrices`, fixed for a mesh (solvers keep it)."""
    T_trial = T if T_trial is None else T_trial
    n, q, na = T.shape[:3]
    Tw = T * dx[:, :, None, None]
    return np.einsum("eqam,eqbl->eabqml", Tw, T_trial).reshape(n, na * T_trial.shape[2], q * 9)


def element_matrices(T, dx, M, T_trial=None, products=None):
    """K[e, a, i, b, j] = Σ_q dx T[e,q,a,m] M[e,q,m,l,i,j] T'[e,q,b,l], as one batched matmul
    (T' = ``T_trial`` or T; ``products`` the precomputed :func:`basis_products`)."""
    T_trial = T if T_trial is None else T_trial
    n, q, na = T.shape[:3]
    nb = T_trial.shape[2]
    nf = M.shape[-1]
    C = basis_products(T, dx, T_trial) if products is None else products
    K = np.matmul(C, M.reshape(n, q * 9, nf * nf)).reshape(n, na, nb, nf, nf)
    return K.transpose(0, 1, 3, 2, 4)


def patch_gradient_weights(vertices, triangles, elements, points):
    """Weights of the patch-recovered gradient at ``points`` in the triangles ``elements``.

    The patch of a triangle is its own three nodes, then (in increasing order) every other node of
    the triangles that share a vertex with it.  A quadratic ``p(x) = c · (1, ξ, η, ξ², ξη, η²)``
    (ξ, η the coordinates about the patch centre, scaled by the patch size) is fitted to the nodal
    values in least squares; ∇p at the points is linear in the nodal values.  The fit reproduces
    quadratics, so ∇p = ∇u + O(h²) for a smooth u given at the nodes (the P1 gradient is only
    O(h)), and linear fields exactly.

    Parameters
    ----------
    vertices : (n_nodes, 2)
    triangles : (n_triangles, 3)
    elements : (n,) the triangle of each row
    points : (n, q, 2)

    Returns
    -------
    weights : (n, q, P, 2), ∇p(points[e, k]) = Σ_p weights[e, k, p] · U[nodes[e, p]]
    nodes : (n, P), the patch nodes, the triangle's own first; short patches are padded with
        their first node and zero weights
    """
    vertices = np.asarray(vertices, float)
    triangles = np.asarray(triangles)
    elements = np.asarray(elements)
    n_tri, n_nodes = len(triangles), len(vertices)
    incidence = sp.csr_matrix((np.ones(3 * n_tri), (np.repeat(np.arange(n_tri), 3), triangles.ravel())),
                              shape=(n_tri, n_nodes))
    patch = ((incidence[elements] @ incidence.T) @ incidence).tocsr()
    patch.sort_indices()
    row = np.repeat(np.arange(len(elements)), np.diff(patch.indptr))
    own = triangles[elements]
    others = ~np.any(patch.indices[:, None] == own[row], axis=1)
    o_nodes, o_row = patch.indices[others], row[others]
    count = np.bincount(o_row, minlength=len(elements))
    P = 3 + int(count.max())
    nodes = np.repeat(own[:, :1], P, axis=1)
    nodes[:, :3] = own
    position = np.arange(len(o_nodes)) - (np.cumsum(count) - count)[o_row]
    nodes[o_row, 3 + position] = o_nodes
    valid = np.arange(P)[None, :] < (3 + count)[:, None]
    pts = vertices[nodes]                                          # (n, P, 2)
    centre = np.sum(pts * valid[..., None], axis=1) / (3 + count)[:, None]
    size = np.max(np.linalg.norm(pts - centre[:, None], axis=-1) * valid, axis=1)
    x, y = np.moveaxis((pts - centre[:, None]) / size[:, None, None], -1, 0)
    A = np.stack([np.ones_like(x), x, y, x ** 2, x * y, y ** 2], axis=-1) * valid[..., None]
    Ainv = np.linalg.pinv(A)                                       # (n, 6, P); zero rows get zero weights
    xq, yq = np.moveaxis((np.asarray(points, float) - centre[:, None]) / size[:, None, None], -1, 0)   # (n, q)
    c = [Ainv[:, None, i, :] for i in range(6)]                    # (n, 1, P)
    gx = (c[1] + 2 * xq[..., None] * c[3] + yq[..., None] * c[4]) / size[:, None, None]
    gy = (c[2] + xq[..., None] * c[4] + 2 * yq[..., None] * c[5]) / size[:, None, None]
    return np.stack([gx, gy], axis=-1), nodes


def recovered_rim_gradient(data: QuadratureData, vertices, triangles):
    """Trial functions on the rim with a patch-recovered gradient (second-order accurate).

    For each rim facet, ∇u at its quadrature points is the gradient of the quadratic patch fit of
    :func:`patch_gradient_weights` over the facet's triangle, replacing the triangle's constant P1
    gradient; the value stays the P1 trace.  Linear fields stay exact (homogeneous states).

    Returns a copy of ``data`` with ``T_trial`` (n, q, P, 3) and ``nodes_trial`` (n, P).
    """
    weights, nodes_trial = patch_gradient_weights(vertices, triangles, data.element, data.X)
    n, q = data.dx.shape
    T_trial = np.zeros((n, q, nodes_trial.shape[1], 3))
    T_trial[..., 1:3] = weights
    T_trial[:, :, :3, 0] = data.T[..., 0]         # P1 trace values (own nodes first)
    if not np.array_equal(nodes_trial[:, :3], data.nodes):
        raise RuntimeError("rim patch: triangle nodes out of order")
    return dataclasses.replace(data, T_trial=T_trial, nodes_trial=nodes_trial)


def dof_map(nodes, n_nodes, n_fields, ordering="interleaved"):
    """Global dof of (node, field): interleaved ``n_fields*node + i`` or blocked ``i*n_nodes + node``."""
    nodes = np.asarray(nodes)
    i = np.arange(n_fields)
    if ordering == "interleaved":
        return nodes[..., None] * n_fields + i
    if ordering == "blocked":
        return i * n_nodes + nodes[..., None]
    raise ValueError(f"ordering {ordering!r}: expected 'interleaved' or 'blocked'")


class SparsePattern:
    """Fixed CSC pattern of the bordered Jacobian and the slot of every local entry.

    Parameters
    ----------
    groups : list of (rows, cols) integer arrays of equal shape
        Global row/column indices of each group of entries (element blocks,
        facet blocks, constraint borders).
    size : int
    """

    def __init__(self, groups, size):
        self.size = int(size)
        keys = [np.asarray(c, dtype=np.int64).ravel() * size + np.asarray(r, dtype=np.int64).ravel()
                for r, c in groups]
        allkeys = np.concatenate(keys)
        unique, inverse = np.unique(allkeys, return_inverse=True)
        self.nnz = len(unique)
        self.indices = (unique % size).astype(np.int32)
        cols = unique // size
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=size))]).astype(np.int32)
        self.slots = []
        start = 0
        for k in keys:
            self.slots.append(inverse[start:start + len(k)])
            start += len(k)

    def new_data(self):
        return np.zeros(self.nnz)

    def add(self, data, group, values, offset=0):
        """Add ``values`` (entries ``offset ...`` of group ``group``, in its order) into ``data``."""
        values = np.asarray(values).ravel()
        slots = self.slots[group][offset:offset + values.size]
        data += np.bincount(slots, weights=values, minlength=self.nnz)

    def matrix(self, data):
        """The CSC matrix with these data."""
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.size, self.size))
