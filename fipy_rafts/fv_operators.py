"""Sparse finite-volume gradient operators on a FiPy triangle mesh (private helper of :mod:`mechanics`).

Also the fixed-pattern assembly of flux Jacobians built from these operators
(:class:`BlockProductPattern`) and a geometric nested-dissection ordering.

All operators act on a *scalar* field sampled at the "points" of the mesh::

    v = [v_cells (n_cells), v_rim (n_boundary_faces)]

i.e. the cell-centred values followed by one value per boundary face (at the
face centre).  The displacement solver applies them to each component of u.
Geometry comes from FiPy's mesh: ``cellCenters`` (the centroids, checked),
``faceCenters``, ``faceNormals`` (oriented from ``faceCellIDs[0]`` to
``faceCellIDs[1]``, outward on the boundary), ``_faceAreas`` and
``faceCellIDs``.

Cell gradient (least squares, weights 1/|d|²)
    For cell P with neighbour points Q_j (the adjacent cell centre across an
    interior face, the face centre across a boundary face), d_j = x_Q − x_P::

        g_P = M⁻¹ Σ_j w_j d_j (v_Qj − v_P),   M = Σ_j w_j d_j d_jᵀ,   w_j = |d_j|⁻²

    exact for linear v; first-order accurate on irregular triangles.  Boundary
    values enter, so the gradient of a boundary cell is consistent with the
    boundary unknowns.

Face gradient (second order on interior faces; "over-relaxed" correction)
    With P = faceCellIDs[0], Q the other point, d = x_Q − x_P, n̂ the unit face
    normal, ḡ = (1 − α) g_P + α g_Q the gradient interpolated to the face along
    d (α = (x_f − x_P)·d/|d|², α = 0 on boundary faces)::

        ∇v_f = ḡ + [(v_Q − v_P) − ḡ·d] n̂/(n̂·d)

    The component along d is the exact two-point difference, ∇v_f·d = v_Q − v_P;
    the tangential part (along n̂⊥) is ḡ.  On a boundary face the same formula
    with Q = the face point gives a one-sided normal derivative whose
    truncation error is absorbed by the boundary unknown (the traction
    equation is imposed on ∇v_f itself).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp

__all__ = ["FVGeometry", "fv_geometry", "cell_gradient_operators", "face_gradient_operators",
           "face_normal_difference_operators", "rim_tangential_derivative", "nested_dissection_order",
           "BlockProductPattern"]


@dataclasses.dataclass
class FVGeometry:
    """Plain-array geometry of a FiPy 2D mesh, as used by the operators.

    Attributes
    ----------
    cell_centers : (n_cells, 2)
    cell_areas : (n_cells,)
    face_centers, face_normals : (n_faces, 2)   unit normals, P → Q / outward
    face_areas : (n_faces,)                      edge lengths
    face_cells : (2, n_faces)                    P, Q cell ids (Q = −1 on the boundary)
    boundary_face_ids : (n_b,) int               face ids of the boundary faces (a mask is MembraneMesh.boundary_faces)
    boundary_index : (n_faces,) int              position of a face in boundary_face_ids, −1 inside
    point_of_face_neighbour : (n_faces,) int     Q as a point index (cell id or n_cells + rim index)
    """
    cell_centers: np.ndarray
    cell_areas: np.ndarray
    face_centers: np.ndarray
    face_normals: np.ndarray
    face_areas: np.ndarray
    face_cells: np.ndarray
    boundary_face_ids: np.ndarray
    boundary_index: np.ndarray
    point_of_face_neighbour: np.ndarray
    cell_faces: np.ndarray
    face_vertices: np.ndarray

    @property
    def n_cells(self) -> int:
        return len(self.cell_areas)

    @property
    def n_faces(self) -> int:
        return len(self.face_areas)

    @property
    def n_boundary(self) -> int:
        return len(self.boundary_face_ids)

    @property
    def n_points(self) -> int:
        return self.n_cells + self.n_boundary

    @property
    def point_coordinates(self) -> np.ndarray:
        return np.concatenate([self.cell_centers, self.face_centers[self.boundary_face_ids]])


def fv_geometry(fipy_mesh) -> FVGeometry:
    """Extract the geometry of a FiPy ``Mesh2D`` as plain arrays (see :class:`FVGeometry`)."""
    m = fipy_mesh
    face_cells = np.asarray(m.faceCellIDs.filled(-1)).astype(np.int64)
    cell_centers = np.asarray(m.cellCenters).T.copy()
    face_centers = np.asarray(m.faceCenters).T.copy()
    normals = np.asarray(m.faceNormals).T.copy()
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    face_areas = np.asarray(m._faceAreas).copy()
    n_cells = cell_centers.shape[0]
    boundary = np.flatnonzero(face_cells[1] < 0)
    # orient normals P -> Q (FiPy already does; enforce it, it costs nothing)
    other = np.where(face_cells[1] >= 0, face_cells[1], 0)
    d = np.where((face_cells[1] >= 0)[:, None], cell_centers[other], face_centers) - cell_centers[face_cells[0]]
    flip = np.einsum("ij,ij->i", d, normals) < 0
    normals[flip] *= -1
    boundary_index = -np.ones(len(face_areas), dtype=np.int64)
    boundary_index[boundary] = np.arange(len(boundary))
    q = face_cells[1].copy()
    q[boundary] = n_cells + np.arange(len(boundary))
    cell_faces = np.asarray(m.cellFaceIDs).T.astype(np.int64)
    face_vertices = np.asarray(m.faceVertexIDs).T.astype(np.int64)
    return FVGeometry(cell_centers, np.asarray(m.cellVolumes).copy(), face_centers, normals, face_areas,
                      face_cells, boundary, boundary_index, q, cell_faces, face_vertices)


def rim_tangential_derivative(geo: FVGeometry, max_turn_deg: float = 30.0):
    """Derivative along the boundary at each boundary-face centre, from the boundary values.

    Returns (D, t, ok): D a sparse (n_b × n_points) matrix with D v ≈ ∂v/∂t at
    the face centres, t the unit tangents (n_b, 2), ok a mask of the faces where
    the stencil applies.  Three-point differentiation through the neighbouring
    face centres, with weights exact for linear fields::

        ∂v/∂t ≈ w₋ v₋ + w₀ v₀ + w₊ v₊,   w₋ d₋ + w₊ d₊ = t,   w₀ = −w₋ − w₊

    (d± the vectors to the neighbours).  On a circular arc these are the weights
    of quadratic differentiation along the arc, −b/(a(a+b)), (b−a)/(ab),
    a/(b(a+b)) for neighbours at arclengths −a, +b: second order.  On a
    straight rim the quadratic weights are used directly.  Where the rim turns by more than ``max_turn_deg`` between
    neighbouring faces (corners), ``ok`` is False and the caller keeps the cell
    gradient.
    """
    bf = geo.boundary_face_ids
    nb = len(bf)
    verts = geo.face_vertices[bf]                      # (n_b, 2)
    # vertex -> the two boundary faces using it
    flat = verts.ravel()
    order = np.argsort(flat, kind="stable")
    sorted_v = flat[order]
    if np.any(sorted_v[0::2] != sorted_v[1::2]):
        raise ValueError("boundary is not a set of closed curves (a vertex is not shared by two rim faces)")
    pair_faces = (order // 2).reshape(-1, 2)           # rim indices sharing vertex sorted_v[0::2]
    n = geo.face_normals[bf]
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)           # counter-clockwise tangent for outward n
    xc = geo.face_centers[bf]
    nbr = -np.ones((nb, 2), dtype=np.int64)
    for a_, b_ in pair_faces:
        for me, other in ((a_, b_), (b_, a_)):
            side = 1 if np.dot(xc[other] - xc[me], t[me]) > 0 else 0
            nbr[me, side] = other
    ok = np.all(nbr >= 0, axis=1)
    minus, plus = nbr[:, 0], nbr[:, 1]
    minus = np.where(ok, minus, 0)
    plus = np.where(ok, plus, 0)
    dm = xc[minus] - xc
    dp = xc[plus] - xc
    a = np.linalg.norm(dm, axis=1)
    b = np.linalg.norm(dp, axis=1)
    cos_turn = np.minimum(np.einsum("ij,ij->i", t, t[minus]), np.einsum("ij,ij->i", t, t[plus]))
    ok &= cos_turn > np.cos(np.radians(max_turn_deg))
    a = np.where(ok, a, 1.0)
    b = np.where(ok, b, 1.0)
    # exact for linear fields: w₋ d₋ + w₊ d₊ = t, w₀ = −w₋ − w₊ (equals the quadratic weights on an arc)
    cross = dm[:, 0] * dp[:, 1] - dm[:, 1] * dp[:, 0]
    curved = np.abs(cross) > 1e-8 * a * b
    safe = np.where(curved, cross, 1.0)
    wm_c = (t[:, 0] * dp[:, 1] - t[:, 1] * dp[:, 0]) / safe
    wp_c = (dm[:, 0] * t[:, 1] - dm[:, 1] * t[:, 0]) / safe
    # straight rim: quadratic differentiation along the line
    wm_s, wp_s = -b / (a * (a + b)), a / (b * (a + b))
    wm = np.where(curved, wm_c, wm_s)
    wp = np.where(curved, wp_c, wp_s)
    w0 = -wm - wp
    nc = geo.n_cells
    rows = np.repeat(np.arange(nb), 3)
    cols = nc + np.stack([minus, np.arange(nb), plus], axis=1).ravel()
    vals = (np.stack([wm, w0, wp], axis=1) * ok[:, None]).ravel()
    D = sp.csr_matrix((vals, (rows, cols)), shape=(nb, geo.n_points))
    return D, t, ok


def cell_gradient_operators(geo: FVGeometry):
    """Least-squares cell gradient, as two sparse (n_cells × n_points) matrices (∂/∂x, ∂/∂y)."""
    nc = geo.n_cells
    P = geo.face_cells[0]
    Q = geo.point_of_face_neighbour
    xp = geo.point_coordinates
    # each face contributes a neighbour to P, and (if interior) P as a neighbour to Q
    interior = geo.face_cells[1] >= 0
    owner = np.concatenate([P, geo.face_cells[1][interior]])
    nbr = np.concatenate([Q, P[interior]])
    d = xp[nbr] - xp[owner]
    w = 1.0 / np.einsum("ij,ij->i", d, d)
    M = np.zeros((nc, 2, 2))
    np.add.at(M, owner, w[:, None, None] * d[:, :, None] * d[:, None, :])
    Minv = np.linalg.inv(M)
    coef = np.einsum("nij,nj->ni", Minv[owner], w[:, None] * d)     # (n_pairs, 2)
    ops = []
    for axis in range(2):
        rows = np.concatenate([owner, owner])
        cols = np.concatenate([nbr, owner])
        vals = np.concatenate([coef[:, axis], -coef[:, axis]])
        ops.append(sp.csr_matrix((vals, (rows, cols)), shape=(nc, geo.n_points)))
    return ops[0], ops[1]


def face_gradient_operators(geo: FVGeometry, cell_grad=None, rim_tangential=True):
    """Face gradient ∇v_f on every face, as two sparse (n_faces × n_points) matrices.

    See the module docstring for the formula.  ``cell_grad`` defaults to
    :func:`cell_gradient_operators`.  With ``rim_tangential`` the tangential
    part on boundary faces is the derivative along the rim from the boundary
    values (:func:`rim_tangential_derivative`) instead of the owner cell's
    first-order gradient, ḡ_b = (∂v/∂t) t (only ḡ·t matters on a boundary face).
    """
    gx, gy = cell_gradient_operators(geo) if cell_grad is None else cell_grad
    nf = geo.n_faces
    P = geo.face_cells[0]
    Qp = geo.point_of_face_neighbour
    interior = geo.face_cells[1] >= 0
    Qc = np.where(interior, geo.face_cells[1], P)
    xq = geo.point_coordinates[Qp]
    d = xq - geo.cell_centers[P]
    alpha = np.where(interior, np.einsum("ij,ij->i", geo.face_centers - geo.cell_centers[P], d)
                     / np.einsum("ij,ij->i", d, d), 0.0)
    n = geo.face_normals
    k = n / np.einsum("ij,ij->i", n, d)[:, None]
    sel_P = sp.csr_matrix((np.ones(nf), (np.arange(nf), P)), shape=(nf, geo.n_cells))
    sel_Q = sp.csr_matrix((np.ones(nf), (np.arange(nf), Qc)), shape=(nf, geo.n_cells))
    interp = sp.diags(1.0 - alpha) @ sel_P + sp.diags(alpha) @ sel_Q
    gbar = [interp @ gx, interp @ gy]
    if rim_tangential:
        D, t, ok = rim_tangential_derivative(geo)
        rows = geo.boundary_face_ids[ok]
        keep = np.ones(nf)
        keep[rows] = 0.0
        place = sp.csr_matrix((np.ones(ok.sum()), (rows, np.flatnonzero(ok))), shape=(nf, geo.n_boundary))
        gbar = [sp.diags(keep) @ gbar[a] + place @ (sp.diags(t[:, a]) @ D) for a in range(2)]
    diff = sp.csr_matrix((np.concatenate([np.ones(nf), -np.ones(nf)]),
                          (np.concatenate([np.arange(nf)] * 2), np.concatenate([Qp, P]))),
                         shape=(nf, geo.n_points))
    ops = []
    for a in range(2):
        op = gbar[a] - sp.diags(k[:, a] * d[:, 0]) @ gbar[0] - sp.diags(k[:, a] * d[:, 1]) @ gbar[1] \
            + sp.diags(k[:, a]) @ diff
        ops.append(op.tocsr())
    return ops[0], ops[1]


def face_normal_difference_operators(geo: FVGeometry):
    """Compact face gradient (v_Q − v_P) n̂/(n̂·d): the two-point part of :func:`face_gradient_operators`.

    Couples face neighbours only; used to build the compact preconditioning
    Jacobian (the tangential, least-squares part is left to the Krylov solver).
    """
    nf = geo.n_faces
    P = geo.face_cells[0]
    Qp = geo.point_of_face_neighbour
    d = geo.point_coordinates[Qp] - geo.cell_centers[P]
    n = geo.face_normals
    k = n / np.einsum("ij,ij->i", n, d)[:, None]
    diff = sp.csr_matrix((np.concatenate([np.ones(nf), -np.ones(nf)]),
                          (np.concatenate([np.arange(nf)] * 2), np.concatenate([Qp, P]))),
                         shape=(nf, geo.n_points))
    return (sp.diags(k[:, 0]) @ diff).tocsr(), (sp.diags(k[:, 1]) @ diff).tocsr()


def nested_dissection_order(coords, graph, leaf_size=64):
    """Geometric nested-dissection ordering of the points of a sparse graph.

    Recursively split the point set at the median of its longer coordinate
    extent; the points of the lower half that touch the upper half form the
    separator, ordered after both halves.  For 2D meshes this gives the
    O(n log n) fill of nested dissection without METIS.

    Parameters
    ----------
    coords : (n, 2)
    graph : sparse (n, n), symmetric pattern of the coupling between points
    """
    n = len(coords)
    graph = sp.csr_matrix(graph)
    pieces = []
    stack = [(np.arange(n), None)]
    # explicit stack emulating post-order: a (None, separator) entry emits the separator
    while stack:
        idx, sep = stack.pop()
        if idx is None:
            pieces.append(sep)
            continue
        if len(idx) <= leaf_size:
            pieces.append(idx)
            continue
        c = coords[idx]
        axis = int(np.argmax(np.ptp(c, axis=0)))
        lower = c[:, axis] <= np.median(c[:, axis])
        left, right = idx[lower], idx[~lower]
        if len(left) == 0 or len(right) == 0:
            pieces.append(idx)
            continue
        in_right = np.zeros(n)
        in_right[right] = 1.0
        touch = (graph[left] @ in_right) > 0
        # post-order: left, right, then separator (stack is LIFO)
        stack.append((None, left[touch]))
        stack.append((right, None))
        stack.append((left[~touch], None))
    order = np.concatenate(pieces)
    assert len(order) == n
    return order


def face_interpolation_operator(geo: FVGeometry, cell_grad=None):
    """Second-order face values of a cell field, as a sparse (n_faces × n_cells) matrix.

    Linear reconstruction at the face centre from the point x_m = x_P + α d on
    the line of centres::

        v_f = (1 − α) v_P + α v_Q + ḡ · (x_f − x_m),   ḡ = (1 − α) g_P + α g_Q

    with least-squares cell gradients g in which each boundary point takes the
    value of its owner cell (zero normal gradient, as for the species under the
    no-flux condition).  On a boundary face, v_b = v_P + g_P · (x_b − x_P).
    """
    gx, gy = cell_gradient_operators(geo) if cell_grad is None else cell_grad
    nc, nf = geo.n_cells, geo.n_faces
    owner = geo.face_cells[0, geo.boundary_face_ids]
    ext = sp.vstack([sp.identity(nc, format="csr"),
                     sp.csr_matrix((np.ones(len(owner)), (np.arange(len(owner)), owner)),
                                   shape=(len(owner), nc))]).tocsr()
    gcx, gcy = gx @ ext, gy @ ext
    P = geo.face_cells[0]
    interior = geo.face_cells[1] >= 0
    Q = np.where(interior, geo.face_cells[1], P)
    d = np.where(interior[:, None], geo.cell_centers[Q], geo.face_centers) - geo.cell_centers[P]
    alpha = np.where(interior, np.einsum("ij,ij->i", geo.face_centers - geo.cell_centers[P], d)
                     / np.einsum("ij,ij->i", d, d), 0.0)
    xm = geo.cell_centers[P] + alpha[:, None] * d
    off = geo.face_centers - xm
    rows = np.arange(nf)
    sel_P = sp.csr_matrix((np.ones(nf), (rows, P)), shape=(nf, nc))
    sel_Q = sp.csr_matrix((np.ones(nf), (rows, Q)), shape=(nf, nc))
    interp = sp.diags(1.0 - alpha) @ sel_P + sp.diags(alpha) @ sel_Q
    return (interp + sp.diags(off[:, 0]) @ (interp @ gcx) + sp.diags(off[:, 1]) @ (interp @ gcy)).tocsr()


class BlockProductPattern:
    r"""Fixed-pattern assembly of a block matrix of weighted operator products.

    For a left operator L (m × n_e), right operators R_0 … R_{s−1} (each n_e × n) and
    coefficients c (n_e, k, k, s), the matrix A (k m × k n) has the blocks::

        A_ij = Σ_l L diag(c[:, i, j, l]) R_l          (rows i m + r, columns j n + q)

    (the flux Jacobian of a finite-volume balance: L the signed face–cell incidence, R_l the
    face-gradient operators, c the tangent of the face flux).  The sparsity pattern, the union
    of the patterns of L R_l, is the same in every block and is computed once, with a sparse
    map S from the coefficients to the data of the pattern::

        block data (nnz_b, k²) = S @ c′,   S[p, l n_e + e] = L[r_p, e] R_l[e, q_p]

    (c′ the coefficients stacked as (s n_e, k²)).  :meth:`matrix` then costs one sparse–dense
    product and one gather into the CSC data of A; the index arrays are the same at every call,
    so that a direct solver reuses its analysis of the pattern.

    Attributes
    ----------
    shape : (k m, k n)
    indptr, indices : the CSC pattern of A (sorted)
    diagonal : (k m,) positions of the diagonal entries in the data array (m = n only; −1 where the
        diagonal is not in the pattern)
    block_pattern : (m, n) CSR matrix of ones, the pattern of each block
    """

    def __init__(self, L, R_list, n_blocks=2):
        L = sp.csc_matrix(L)
        L.sum_duplicates()
        m, ne = L.shape
        n = R_list[0].shape[1]
        k = int(n_blocks)
        keys, vals, cols = [], [], []
        nL = np.diff(L.indptr)
        for l, R in enumerate(R_list):
            R = sp.csr_matrix(R)
            R.sum_duplicates()
            if R.shape != (ne, n):
                raise ValueError(f"right operator {l} has shape {R.shape}, expected {(ne, n)}")
            nR = np.diff(R.indptr)
            count = nL * nR
            e = np.repeat(np.arange(ne), count)
            local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
            iL = L.indptr[e] + local // np.maximum(nR[e], 1)
            iR = R.indptr[e] + local % np.maximum(nR[e], 1)
            keys.append(L.indices[iL].astype(np.int64) * n + R.indices[iR])
            vals.append(L.data[iL] * R.data[iR])
            cols.append(l * ne + e)
        keys = np.concatenate(keys)
        pattern = np.unique(keys)
        self._S = sp.csr_matrix((np.concatenate(vals), (np.searchsorted(pattern, keys), np.concatenate(cols))),
                                shape=(len(pattern), len(R_list) * ne))
        self._n_e, self._n_terms, self._k = ne, len(R_list), k
        r, q = pattern // n, pattern % n
        nb = len(pattern)
        self.block_pattern = sp.csr_matrix((np.ones(nb), (r, q)), shape=(m, n))
        # entries of the full matrix: block b = i k + j, entry p -> (i m + r_p, j n + q_p)
        bi, bj = np.divmod(np.arange(k * k), k)
        rows = (bi[None, :] * m + r[:, None]).ravel()        # layout (p, b): index p k² + b
        colsf = (bj[None, :] * n + q[:, None]).ravel()
        perm = np.lexsort((rows, colsf))                      # CSC order: by column, then row
        self._gather = perm
        self.shape = (k * m, k * n)
        self.indices = rows[perm].astype(np.int32)
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(colsf, minlength=k * n))]).astype(np.int32)
        self.diagonal = -np.ones(min(self.shape), dtype=np.int64)
        if m == n:
            on_diag = np.flatnonzero(rows[perm] == colsf[perm])
            self.diagonal[colsf[perm][on_diag]] = on_diag

    @property
    def nnz(self) -> int:
        return len(self.indices)

    def data(self, coefficients):
        """The CSC data array of A for coefficients of shape (n_e, k, k, s)."""
        c = np.asarray(coefficients, dtype=float)
        ne, k, s = self._n_e, self._k, self._n_terms
        if c.shape != (ne, k, k, s):
            raise ValueError(f"coefficients have shape {c.shape}, expected {(ne, k, k, s)}")
        stacked = np.moveaxis(c, 3, 0).reshape(s * ne, k * k)
        return (self._S @ stacked).ravel()[self._gather]

    def matrix(self, coefficients, data=None):
        """A as a CSC matrix sharing this pattern's index arrays (``data`` overrides the values)."""
        values = self.data(coefficients) if data is None else data
        return sp.csc_matrix((values, self.indices, self.indptr), shape=self.shape, copy=False)
