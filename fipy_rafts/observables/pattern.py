"""The pattern of one state: rafts as connected components of cells, and the dominant wavelength of
ξ from the radially averaged structure factor (model guide §7)."""
from __future__ import annotations

import math

import numpy as np

from .series import peak_time

__all__ = ["cell_adjacency", "raft_components", "component_count", "StructureFactor", "pattern_observables",
           "PATTERN_COLUMNS"]

#: keys of the pattern observables of one snapshot (:func:`raft_components`, :class:`StructureFactor`)
PATTERN_COLUMNS = ("raft_count", "raft_mean_area", "pattern_wavelength")


def cell_adjacency(cell_faces):
    """The cells' face adjacency: a symmetric sparse boolean matrix, ``A[c, d]`` when cells c ≠ d
    share a face (``cell_faces`` (n_cells, k) face indices, e.g. ``MembraneMesh.cell_faces``)."""
    import scipy.sparse as sp

    cell_faces = np.asarray(cell_faces)
    n, k = cell_faces.shape
    cells = np.repeat(np.arange(n), k)
    faces = cell_faces.ravel()
    incidence = sp.csr_matrix((np.ones(n * k), (cells, faces)), shape=(n, int(faces.max()) + 1))
    A = (incidence @ incidence.T).tocsr()
    A.setdiag(0)
    A.eliminate_zeros()
    return A.astype(bool)


def raft_components(cell_areas, phi, adjacency, threshold: float = 1.1, min_area: float = 0.0) -> dict:
    """Rafts of one snapshot: the connected components of the raft cells.

    A cell belongs to a raft where f(φ) > 1 (:func:`raft_selector`), i.e. φ > φ̄ = ``threshold``;
    two raft cells are in one raft when they share a face (``adjacency`` from :func:`cell_adjacency`).
    Components of area below ``min_area`` are not counted.

    Returns
    -------
    dict
        ``raft_count``, ``raft_mean_area`` (µm², NaN without rafts) and ``raft_areas`` (the
        components' areas, largest first).
    """
    from scipy.sparse.csgraph import connected_components

    areas = np.asarray(cell_areas, dtype=float)
    inside = np.flatnonzero(np.asarray(phi, dtype=float) > threshold)
    if inside.size == 0:
        return {"raft_count": 0, "raft_mean_area": math.nan, "raft_areas": np.zeros(0)}
    sub = adjacency[inside][:, inside]
    _, labels = connected_components(sub, directed=False)
    component_areas = np.bincount(labels, weights=areas[inside])
    component_areas = np.sort(component_areas[component_areas >= min_area])[::-1]
    count = int(component_areas.size)
    return {"raft_count": count, "raft_mean_area": float(component_areas.mean()) if count else math.nan,
            "raft_areas": component_areas}


class StructureFactor:
    """The radially averaged structure factor of a cell field on a disk, and its dominant wavelength.

    The cell values, minus their area-weighted mean, are moved to the mesh nodes (the area-weighted
    mean of each node's cells) and interpolated linearly in the triangles to a uniform grid of
    spacing ``spacing`` on the square [−R, R]² (0 outside the mesh).  The grid is zero-padded to
    ``padding`` × its size (finer k sampling), and

        S(k) = ⟨|ĝ(k)|²⟩ over the wave vectors with |k| in the bin of k,  bins of width 2π/(padding·2R);

    the dominant wavenumber k* is the peak of S over k > 0, refined by a parabola through the bins
    around the largest (:func:`peak_time`), and the wavelength is 2π/k*.  The interpolation is built
    once for a mesh (a sparse matrix), so each evaluation is one product and one FFT.

    Parameters
    ----------
    vertices : (n_nodes, 2), triangles : (n_cells, 3)
        The mesh (``MembraneMesh.vertices``, ``.triangles``; cells in the order of the values).
    radius : float, half the side of the grid's square (the disk radius R; centre at the origin)
    areas : (n_cells,) cell areas
    spacing : float or None, the grid spacing (default: half the mean cell size √(|Ω|/n))
    padding : int
    """

    def __init__(self, vertices, triangles, radius: float, areas, spacing: float | None = None, padding: int = 2):
        import scipy.sparse as sp

        vertices = np.asarray(vertices, dtype=float)
        triangles = np.asarray(triangles)
        self.areas = np.asarray(areas, dtype=float)
        n_cells, n_nodes = len(triangles), len(vertices)
        if spacing is None:
            spacing = 0.5 * math.sqrt(self.areas.sum() / n_cells)
        m = int(math.ceil(2 * radius / spacing))
        self.spacing = h = 2 * radius / m
        # cells -> nodes: area-weighted mean over each node's cells
        weights = sp.csr_matrix((np.repeat(self.areas, 3), (triangles.ravel(), np.repeat(np.arange(n_cells), 3))),
                                shape=(n_nodes, n_cells))
        to_nodes = sp.diags(1.0 / np.asarray(weights.sum(axis=1)).ravel()) @ weights
        # grid points (centres x_i = −R + (i + ½)h) in each triangle's bounding box, kept if inside
        P = vertices[triangles]                                           # (n, 3, 2)
        lo = np.clip(np.ceil((P.min(axis=1) + radius) / h - 0.5), 0, m - 1).astype(int)
        hi = np.clip(np.floor((P.max(axis=1) + radius) / h - 0.5), -1, m - 1).astype(int)
        nx, ny = np.maximum(hi - lo + 1, 0).T
        count = nx * ny
        tri = np.repeat(np.arange(n_cells), count)
        local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        ix = lo[tri, 0] + local % nx[tri]
        iy = lo[tri, 1] + local // nx[tri]
        x = np.stack([-radius + (ix + 0.5) * h, -radius + (iy + 0.5) * h], axis=1)
        a, b, c = P[tri, 0], P[tri, 1], P[tri, 2]
        det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
        l1 = ((x[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (x[:, 1] - a[:, 1])) / det
        l2 = ((b[:, 0] - a[:, 0]) * (x[:, 1] - a[:, 1]) - (x[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
        bary = np.stack([1 - l1 - l2, l1, l2], axis=1)
        inside = np.all(bary >= -1e-12, axis=1)
        point = (ix * m + iy)[inside]
        point, first = np.unique(point, return_index=True)               # a point on an edge: one triangle
        tri, bary = tri[inside][first], bary[inside][first]
        grid_nodes = sp.csr_matrix((bary.ravel(), (np.repeat(point, 3), triangles[tri].ravel())),
                                   shape=(m * m, n_nodes))
        self.shape = (m, m)
        self.interpolation = (grid_nodes @ to_nodes).tocsr()
        self.size = padding * m
        k1 = 2 * np.pi * np.fft.fftfreq(self.size, d=h)
        self.dk = 2 * np.pi / (self.size * h)
        self.bins = np.rint(np.hypot(*np.meshgrid(k1, k1, indexing="ij")) / self.dk).astype(int)

    def spectrum(self, values):
        """(k, S(k)): bin centres k = j·dk (j ≥ 1) and the radially averaged |ĝ|²."""
        v = np.asarray(values, dtype=float)
        g = (self.interpolation @ (v - np.dot(v, self.areas) / self.areas.sum())).reshape(self.shape)
        power = np.abs(np.fft.fft2(g, s=(self.size, self.size))) ** 2
        n_bins = self.size // 2
        keep = (self.bins >= 1) & (self.bins < n_bins)
        total = np.bincount(self.bins[keep], weights=power[keep], minlength=n_bins)
        count = np.bincount(self.bins[keep], minlength=n_bins)
        j = np.arange(1, n_bins)
        return j * self.dk, total[1:] / np.maximum(count[1:], 1)

    def wavelength(self, values) -> float:
        """2π/k* of the peak of S(k) (class docstring); NaN for a constant field."""
        k, S = self.spectrum(values)
        if not np.any(S > 0):
            return math.nan
        k_star, _ = peak_time(k, S)
        return float(2 * np.pi / k_star)


def pattern_observables(cell_areas, xi, phi, adjacency, structure_factor: StructureFactor,
                        raft_threshold: float = 1.1, min_area: float = 0.0) -> dict:
    """The :data:`PATTERN_COLUMNS` of one snapshot: raft count and mean area (:func:`raft_components`)
    and the dominant wavelength of ξ (:meth:`StructureFactor.wavelength`)."""
    rafts = raft_components(cell_areas, phi, adjacency, raft_threshold, min_area)
    return {"raft_count": rafts["raft_count"], "raft_mean_area": rafts["raft_mean_area"],
            "pattern_wavelength": structure_factor.wavelength(xi)}


def component_count(adjacency, inside) -> int:
    """Connected components of the cells ``inside`` under the face ``adjacency``."""
    if inside.size == 0:
        return 0
    from scipy.sparse.csgraph import connected_components
    count, _ = connected_components(adjacency[inside][:, inside], directed=False)
    return int(count)
