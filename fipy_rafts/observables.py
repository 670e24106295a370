"""Observables of a run: raft selector, raft area and viscosity, fractions, times (model guide §7).

Everything here is plain numpy on cell arrays (one value per cell, with the
cell areas ``|T_c|`` of the reference mesh), so the FiPy solver and the
finite-element baseline report the same numbers.  Integrals are the midpoint
rule on cells, ``∫ g dA ≈ Σ_c g_c |T_c|``, over the reference disk Ω
(total-Lagrangian, model guide §1); its error is the cell-average error of the
solver's fields, second order on smooth fields.

Per snapshot (:func:`snapshot_observables`)
    raft selector    f(φ) = 1 + tanh(χ (φ − φ̄)) ∈ (0, 2)
    raft area        A_raft = ∫ f dA
    raft viscosity   η̄_raft = (1/A_raft) ∫ f K_r η(tr C) dA with the run's viscosity law
                     (:func:`state_observables`; any registered law), reported as
                     η̄_raft/η0 with η0 = η at rest; :func:`snapshot_observables` alone
                     also takes η0, τ of the strain-sensitive law η0 [1 + τ (tr C − 3)]
    fractions        φ_Lo = A_raft / (2 |Ω|),  φ_Ld = 1 − φ_Lo          [C]
    ranges           min/max/mean of ξ, ζ, φ (means are area averages)
    amounts          ∫ ξ dA, ∫ ζ dA
    free energy      the total ∫ ψ dA: elastic + coupling + double well + gradient
                     (:func:`free_energy`); NaN for a solver that does not report it

Pattern of one snapshot (:func:`raft_components`, :class:`StructureFactor`)
    raft count, mean area    connected components (shared faces) of the cells
                             with f(φ) > 1, i.e. φ > φ̄
    pattern wavelength       2π/k* at the peak k* of the radially averaged
                             structure factor of ξ − mean ξ

Over the time series (:class:`TimeSeriesSummary`)
    GPCR activation time     time of the peak of mean ξ (and of max ξ), with a
                             parabola through the three samples around the
                             largest sample                                 [C]
    raft lifespan            total time with φ_Lo above a threshold, with
                             linear interpolation at the crossings          [C]
    raft duration            the full width at half maximum of φ_Lo(t), and
                             the equivalent duration ∫ φ_Lo dt / max φ_Lo: no
                             threshold near the peak, so they vary smoothly
                             with the resolution
    peaks                    of η̄_raft/η0 (also restricted to the samples with
                             φ_Lo ≥ a minimum raft fraction, where the ratio of
                             two raft integrals is not 0/0), φ_Lo and max φ
    thickening               max of max φ/φ_rest − 1 over the samples after the
                             initial creep (t > t_creep), φ_rest the stretch of
                             the rest state under the outer pressure (a
                             membrane that thins has max φ = 1 at t = 0, so max
                             φ over all t does not see the rafts)

Ensembles: :func:`mean_confidence_interval` (mean ± Student-t half width).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

import numpy as np

from .double_well import double_well_energy
from .kinetics import thickening

__all__ = ["raft_selector", "snapshot_observables", "state_observables", "free_energy", "SNAPSHOT_COLUMNS",
           "TIME_SERIES_COLUMNS", "peak_time", "time_above", "intervals_above", "TimeSeriesSummary",
           "full_width_half_maximum", "equivalent_duration", "cell_adjacency", "raft_components",
           "StructureFactor", "pattern_observables", "PATTERN_COLUMNS", "MIN_RAFT_FRACTION", "BURST_THRESHOLD",
           "first_crossing", "RICH_LEVEL",
           "mean_confidence_interval"]

#: keys of :func:`snapshot_observables`, in CSV order
SNAPSHOT_COLUMNS = (
    "raft_area", "raft_viscosity", "raft_viscosity_ratio", "phi_Lo", "phi_Ld",
    "phi_min", "phi_max", "phi_mean",
    "xi_min", "xi_max", "xi_mean", "xi_total",
    "zeta_min", "zeta_max", "zeta_mean", "zeta_total",
    "trC_max", "Kr_min", "free_energy",
    "matrix_viscosity_ratio", "membrane_viscosity_ratio",
    "xi_rich_area_fraction", "zeta_rich_area_fraction", "raft_xi_rich_fraction", "raft_zeta_rich_fraction",
    "xi_rich_domains", "zeta_rich_domains",
)

#: a complete time-series row: time, step, then the snapshot observables
TIME_SERIES_COLUMNS = ("t", "dt") + SNAPSHOT_COLUMNS

#: keys of the pattern observables of one snapshot (:func:`raft_components`, :class:`StructureFactor`)
PATTERN_COLUMNS = ("raft_count", "raft_mean_area", "pattern_wavelength")

#: default smallest raft fraction φ_Lo at which η̄_raft/η0 is reported in the summary
MIN_RAFT_FRACTION = 0.01

#: max ξ above which GPCR-rich domains have formed (the summary's ``burst_time``)
BURST_THRESHOLD = 0.6

#: a cell is GPCR-rich where ξ > this, MRP-rich where ζ > this (the middle of the double well's two
#: minima 0 and 1); used by the domain columns of :func:`snapshot_observables`
RICH_LEVEL = 0.5


def first_crossing(t, y, level) -> float:
    """The first time y(t) rises through ``level``, linear between samples (NaN if it never does;
    t[0] if it starts above)."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    above = np.flatnonzero(np.isfinite(y) & (y > level))
    if above.size == 0:
        return math.nan
    k = int(above[0])
    if k == 0:
        return float(t[0])
    return float(t[k - 1] + (level - y[k - 1]) * (t[k] - t[k - 1]) / (y[k] - y[k - 1]))


def raft_selector(phi, threshold: float = 1.1, sharpness: float = 50.0) -> np.ndarray:
    """The smooth raft indicator f(φ) = 1 + tanh(χ (φ − φ̄)).

    f ≈ 0 in the disordered membrane (φ < φ̄), f = 1 at φ = φ̄ and f ≈ 2 inside
    rafts, so ∫ f dA counts raft area twice (hence φ_Lo = A_raft/(2|Ω|)).

    Evaluated as the logistic 1 + tanh(x) = 2 / (1 + e^(−2x)), which keeps its
    relative accuracy where f is tiny (no cancellation of 1 and tanh ≈ −1).

    Parameters
    ----------
    phi : array_like
        Thickness stretch φ per cell.
    threshold : float
        φ̄, the stretch at which f = 1 (scene ``observables.raft_threshold``).
    sharpness : float
        χ, the inverse width of the transition (``observables.raft_sharpness``).
    """
    x = 2.0 * sharpness * (np.asarray(phi, dtype=float) - threshold)
    # 2 * logistic(x), stable for both signs
    e = np.exp(-np.abs(x))
    return np.where(x >= 0, 2.0 / (1.0 + e), 2.0 * e / (1.0 + e))


def _area_stats(prefix: str, values: np.ndarray, areas: np.ndarray, total_area: float, out: dict,
                with_total: bool = True):
    out[f"{prefix}_min"] = float(values.min())
    out[f"{prefix}_max"] = float(values.max())
    integral = float(np.dot(values, areas))
    out[f"{prefix}_mean"] = integral / total_area
    if with_total:
        out[f"{prefix}_total"] = integral


def snapshot_observables(cell_areas, xi, zeta, phi, trC, Kr, *, eta0: float, tau: float,
                         raft_threshold: float = 1.1, raft_sharpness: float = 50.0,
                         eta=None, free_energy: float | None = None, adjacency=None) -> dict:
    """Scalar observables of one state, from cell arrays (model guide §7).

    With f_c = f(φ_c) (:func:`raft_selector`), g_c = 2 − f_c (the disordered-membrane weight),
    e_c = K_r,c η_c (η_c = η0 [1 + τ (tr C_c − 3)] unless ``eta`` is given) and cell areas |T_c|::

        A_raft        = Σ f_c |T_c|
        η̄_raft/η0     = Σ f_c e_c |T_c| / (η0 A_raft)            raft viscosity
        η̄_Ld/η0       = Σ g_c e_c |T_c| / (η0 Σ g_c |T_c|)       matrix (disordered) viscosity
        ⟨η⟩/η0        = Σ e_c |T_c| / (η0 |Ω|)                   membrane mean viscosity
        φ_Lo          = A_raft / (2 |Ω|),   |Ω| = Σ |T_c|,   φ_Ld = 1 − φ_Lo
        ξ_mean        = Σ ξ_c |T_c| / |Ω|,  ξ_total = Σ ξ_c |T_c|   (same for ζ, φ)

    and the GPCR- and MRP-rich domains (ξ > :data:`RICH_LEVEL`, ζ > :data:`RICH_LEVEL`)::

        xi_rich_area_fraction    = Σ_{ξ_c > 1/2} |T_c| / |Ω|               (same for ζ)
        raft_xi_rich_fraction    = Σ_{ξ_c > 1/2} f_c |T_c| / A_raft        share of the raft area
        xi_rich_domains          number of connected (face-sharing) components of the
                                 GPCR-rich cells (needs ``adjacency``; NaN without it)

    Parameters
    ----------
    cell_areas : array_like (n,)
        Reference cell areas |T_c| (µm²).
    xi, zeta, phi, trC, Kr : array_like (n,)
        GPCR and MRP fractions, thickness stretch φ = 1/J0, tr C = |F0|² + φ²
        and the remodelling Jacobian K_r per cell.  Scalars broadcast.
    eta0 : float
        η0 of the viscosity law (MPa·s); only scales ``raft_viscosity``.
    tau : float
        Strain sensitivity τ (0 for a Newtonian law).
    raft_threshold, raft_sharpness : float
        φ̄ and χ of the raft selector.
    eta : array_like (n,), optional
        Cell viscosities of any other law (MPa·s); when given, e_c = K_r,c η_c replaces the
        strain-sensitive formula and the ratios are against η0 (NaN if η0 = 0).
    free_energy : float, optional
        Total free energy computed by the caller (e.g. with :func:`free_energy`);
        NaN when not given.
    adjacency : sparse matrix (n, n), optional
        The cells' face adjacency (:func:`cell_adjacency`) for the domain counts.

    Returns
    -------
    dict
        Floats under the keys of :data:`SNAPSHOT_COLUMNS`.  ``raft_viscosity``
        is η̄_raft in MPa·s; ``raft_viscosity_ratio`` is η̄_raft/η0.  If the
        selector underflows to 0 on every cell (A_raft = 0) both are NaN, and so
        are the raft shares of the rich cells.
    """
    areas = np.asarray(cell_areas, dtype=float)
    n = areas.shape[0]

    def cells(a, name):
        a = np.broadcast_to(np.asarray(a, dtype=float), (n,))
        if not np.all(np.isfinite(a)):
            raise ValueError(f"snapshot_observables: {name} has non-finite values")
        return a

    xi, zeta, phi, trC, Kr = (cells(a, k) for a, k in
                              ((xi, "xi"), (zeta, "zeta"), (phi, "phi"), (trC, "trC"), (Kr, "Kr")))
    total_area = float(areas.sum())
    f = raft_selector(phi, raft_threshold, raft_sharpness)
    raft_area = float(np.dot(f, areas))
    out = {"raft_area": raft_area}
    if eta is None:
        scale = 1.0                                    # ratios of K_r [1 + τ (tr C − 3)] directly
        weighted = Kr * (1.0 + tau * (trC - 3.0))
    else:
        scale = 1.0 / eta0 if eta0 > 0 else math.nan
        weighted = Kr * cells(eta, "eta")
    raft_mean = float(np.dot(f * weighted, areas)) / raft_area if raft_area > 0 else math.nan
    out["raft_viscosity_ratio"] = raft_mean * scale
    out["raft_viscosity"] = raft_mean * eta0 if eta is None else raft_mean
    disordered = 2.0 - f
    disordered_area = float(np.dot(disordered, areas))
    out["matrix_viscosity_ratio"] = (float(np.dot(disordered * weighted, areas)) / disordered_area * scale
                                     if disordered_area > 0 else math.nan)
    out["membrane_viscosity_ratio"] = float(np.dot(weighted, areas)) / total_area * scale
    out["phi_Lo"] = raft_area / (2.0 * total_area)
    out["phi_Ld"] = 1.0 - out["phi_Lo"]
    _area_stats("phi", phi, areas, total_area, out, with_total=False)
    _area_stats("xi", xi, areas, total_area, out)
    _area_stats("zeta", zeta, areas, total_area, out)
    for name, values in (("xi", xi), ("zeta", zeta)):
        rich = values > RICH_LEVEL
        out[f"{name}_rich_area_fraction"] = float(areas[rich].sum()) / total_area
        out[f"raft_{name}_rich_fraction"] = (float(np.dot(f[rich], areas[rich])) / raft_area
                                             if raft_area > 0 else math.nan)
        out[f"{name}_rich_domains"] = (float(_component_count(adjacency, np.flatnonzero(rich)))
                                       if adjacency is not None else math.nan)
    out["trC_max"] = float(trC.max())
    out["Kr_min"] = float(Kr.min())
    out["free_energy"] = math.nan if free_energy is None else float(free_energy)
    return {k: out[k] for k in SNAPSHOT_COLUMNS}


def _component_count(adjacency, inside) -> int:
    """Connected components of the cells ``inside`` under the face ``adjacency``."""
    if inside.size == 0:
        return 0
    from scipy.sparse.csgraph import connected_components
    count, _ = connected_components(adjacency[inside][:, inside], directed=False)
    return int(count)


def state_observables(settings, law, cell_areas, fields: Mapping[str, np.ndarray],
                      free_energy: float | None = None, adjacency=None) -> dict:
    """:func:`snapshot_observables` of one state of either solver, with the viscosity law's η.

    Parameters
    ----------
    settings : the scene's ``[observables]`` section (``raft_threshold``, ``raft_sharpness``)
    law : :class:`~fipy_rafts.viscosity.ViscosityLaw`
        Its ``reference`` (η at rest) is the η0 of ``raft_viscosity_ratio``.
    cell_areas : array_like (n,)
    fields : mapping with the cell arrays ``xi``, ``zeta``, ``phi``, ``trC``, ``Kr`` and ``eta``
        (η(tr C) of ``law`` per cell: any registered law is reported as it is)
    free_energy : float, optional
        The total free energy (:func:`free_energy`), NaN when not given.
    adjacency : sparse matrix, optional
        The cells' face adjacency (:func:`cell_adjacency`) for the domain counts (NaN without).
    """
    return snapshot_observables(cell_areas, fields["xi"], fields["zeta"], fields["phi"], fields["trC"],
                                fields["Kr"], eta0=law.reference, tau=0.0, eta=fields["eta"],
                                raft_threshold=settings.raft_threshold, raft_sharpness=settings.raft_sharpness,
                                free_energy=free_energy, adjacency=adjacency)


def free_energy(cell_areas, xi, zeta, phi, trC, *, shear_modulus: float, epsilon: float,
                couplings: tuple[float, float], initial: tuple[float, float],
                gamma: float = 0.0, grad_xi_sq=None, grad_zeta_sq=None,
                gradient_energy: float | None = None) -> dict:
    """Total free energy ∫ ψ dA of a state and its parts (MPa·µm² = pJ).

    The energy density whose variations give the model's chemical potentials
    and stress (model guide §2–§3) [C]::

        ψ = G/2 (tr C − 3)                       elastic (neo-Hookean, incompressible)
          − W (φ − 1),  W = Σ_i w_i (n_i − n_i⁰)  coupling
          + Σ_i n_i² (1 − n_i)² / (4ε)            double well
          + Σ_i γ/2 |∇n_i|²                       gradient

    Indeed ∂ψ/∂n_i − γ∇²n_i = −w_i (φ − 1) + (1/(2ε)) n_i(1 − n_i)(1 − 2n_i) − γ∇²n_i = μ_i,
    and −W ∂φ/∂F0 = W φ F0⁻ᵀ is the coupling stress.  The K_r weights of the
    balance laws are not part of ψ, so with K_r ≠ 1 the total is a diagnostic,
    not a Lyapunov functional.

    Parameters
    ----------
    cell_areas, xi, zeta, phi, trC : array_like (n,)
    shear_modulus : float
        G (MPa).
    epsilon : float
        ε of the double well (1/MPa).
    couplings : (w_xi, w_zeta)
        Effective couplings (MPa), e.g. ``Physics.couplings``.
    initial : (xi0, zeta0)
        Reference fractions n_i⁰ of W.
    gamma : float
        γ (MPa·µm²).
    grad_xi_sq, grad_zeta_sq : array_like (n,), optional
        |∇ξ|² and |∇ζ|² per cell, from the solver's gradients.  Without them
        the gradient part is 0 and ``gradient_included`` is False.
    gradient_energy : float, optional
        The gradient part ∫ γ/2 Σ_i |∇n_i|² dA computed by the caller (e.g. a solver's discrete
        form, :meth:`fipy_rafts.species.SpeciesSolver.gradient_energy`); it replaces
        ``grad_xi_sq``/``grad_zeta_sq``.

    Returns
    -------
    dict
        ``total``, ``elastic``, ``coupling``, ``double_well``, ``gradient``
        (floats) and ``gradient_included`` (bool).
    """
    areas = np.asarray(cell_areas, dtype=float)
    xi, zeta, phi, trC = (np.asarray(a, dtype=float) for a in (xi, zeta, phi, trC))
    W = thickening(xi, zeta, *couplings, *initial)

    def integral(density):
        return float(np.dot(np.broadcast_to(density, areas.shape), areas))

    parts = {
        "elastic": integral(0.5 * shear_modulus * (trC - 3.0)),
        "coupling": integral(-W * (phi - 1.0)),
        "double_well": integral(double_well_energy(xi, epsilon) + double_well_energy(zeta, epsilon)),
    }
    included = grad_xi_sq is not None or grad_zeta_sq is not None or gradient_energy is not None
    grad = 0.0 if gradient_energy is None else float(gradient_energy)
    for g in (grad_xi_sq, grad_zeta_sq):
        if g is not None and gradient_energy is None:
            grad += integral(0.5 * gamma * np.asarray(g, dtype=float))
    parts["gradient"] = grad
    parts["total"] = sum(parts.values())
    parts["gradient_included"] = included
    return parts


# ----------------------------------------------------------------- pattern of a snapshot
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


# ----------------------------------------------------------------- time series
def peak_time(t, y) -> tuple[float, float]:
    """Time and value of the maximum of a sampled signal, refined by a parabola.

    With k the index of the largest sample (first one on ties) and 0 < k < N−1,
    the parabola p through (t_{k−1}, y_{k−1}), (t_k, y_k), (t_{k+1}, y_{k+1})
    (non-uniform spacing allowed) is written with divided differences::

        d1 = (y_k − y_{k−1}) / (t_k − t_{k−1}),   d2 = (y_{k+1} − y_k) / (t_{k+1} − t_k)
        a  = (d2 − d1) / (t_{k+1} − t_{k−1})                 (p'' / 2 ≤ 0)
        p(t) = y_{k−1} + d1 (t − t_{k−1}) + a (t − t_{k−1})(t − t_k)   (Newton form)
        t* = (t_{k−1} + t_k)/2 − d1 / (2a)                     (p'(t*) = 0)

    t* lies in [t_{k−1}, t_{k+1}] because y_k is the largest of the three
    samples.  This is exact when y is a parabola.  If the maximum is at either
    end, or the three samples are collinear (a = 0), the sample itself is
    returned.  NaN samples are ignored; all-NaN gives (NaN, NaN).

    Returns
    -------
    (t_peak, y_peak) : floats
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(y) & np.isfinite(t)
    t, y = t[ok], y[ok]
    if t.size == 0:
        return math.nan, math.nan
    k = int(np.argmax(y))
    if k == 0 or k == t.size - 1:
        return float(t[k]), float(y[k])
    t0, t1, t2 = t[k - 1:k + 2]
    y0, y1, y2 = y[k - 1:k + 2]
    d1 = (y1 - y0) / (t1 - t0)
    d2 = (y2 - y1) / (t2 - t1)
    a = (d2 - d1) / (t2 - t0)
    if not a < 0:
        return float(t1), float(y1)
    ts = 0.5 * (t0 + t1) - d1 / (2.0 * a)
    # Newton form p(t) = y0 + d1 (t - t0) + a (t - t0)(t - t1)
    ys = y0 + d1 * (ts - t0) + a * (ts - t0) * (ts - t1)
    return float(ts), float(ys)


def intervals_above(t, y, threshold: float) -> list[tuple[float, float]]:
    """Maximal time intervals on which the piecewise-linear interpolant of y exceeds ``threshold``.

    Crossings inside a step [t_j, t_{j+1}] are placed by linear interpolation,
    t_x = t_j + (θ − y_j)(t_{j+1} − t_j)/(y_{j+1} − y_j), so the intervals are
    exact for signals that are linear between the samples.  An interval still
    open at the last sample ends there.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.size == 0:
        return []
    if np.any(np.diff(t) < 0):
        raise ValueError("intervals_above: times must be non-decreasing")
    above = y > threshold
    out = []
    start = float(t[0]) if above[0] else None
    for j in range(t.size - 1):
        if above[j] == above[j + 1]:
            continue
        tx = float(t[j] + (threshold - y[j]) * (t[j + 1] - t[j]) / (y[j + 1] - y[j]))
        if above[j]:
            out.append((start, tx))
            start = None
        else:
            start = tx
    if start is not None:
        out.append((start, float(t[-1])))
    return out


def time_above(t, y, threshold: float) -> float:
    """Total time the piecewise-linear interpolant of y spends above ``threshold``
    (the sum of :func:`intervals_above`)."""
    return float(sum(b - a for a, b in intervals_above(t, y, threshold)))


def _interpolate(t, y, at: float) -> float:
    """y at time ``at`` by linear interpolation between the two samples around it (NaN if either is
    NaN, if ``at`` is NaN or outside the samples)."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    if not (t.size and math.isfinite(at)) or at < t[0] or at > t[-1]:
        return math.nan
    return float(np.interp(at, t, y))


def _finite_samples(t, y):
    """The samples (t, y) with finite t and y, as float arrays."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(t) & np.isfinite(y)
    return t[ok], y[ok]


def full_width_half_maximum(t, y) -> tuple[float, float, float]:
    """The full width at half maximum of the largest peak of a sampled signal (baseline 0).

    y_max is the peak value refined by :func:`peak_time`; the width is that of the interval of
    :func:`intervals_above` at the level y_max/2 that contains the peak (crossings by linear
    interpolation).  NaN when the signal is not positive or does not fall below y_max/2 on both
    sides of the peak within the samples (the width is then not determined).

    Returns
    -------
    (width, start, end) : floats
    """
    t, y = _finite_samples(t, y)
    t_peak, y_peak = peak_time(t, y)
    if not y_peak > 0:
        return math.nan, math.nan, math.nan
    half = 0.5 * y_peak
    for a, b in intervals_above(t, y, half):
        if a <= t_peak <= b:
            if (a == t[0] and y[0] > half) or (b == t[-1] and y[-1] > half):
                break                                  # still above half at an end of the samples
            return b - a, a, b
    return math.nan, math.nan, math.nan


def equivalent_duration(t, y) -> float:
    """∫ y dt / max y (trapezoidal rule; max refined by :func:`peak_time`): the duration of a
    rectangular pulse of the same height and integral.  NaN when y is not positive."""
    t, y = _finite_samples(t, y)
    _, y_peak = peak_time(t, y)
    if not y_peak > 0:
        return math.nan
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)) / y_peak)


def mean_confidence_interval(samples, level: float = 0.95) -> tuple[float, float]:
    """(mean, half width) of the Student-t confidence interval of the mean of ``samples``.

    half width = t_{(1+level)/2, n−1} s/√n with s the sample standard deviation (n − 1 in the
    denominator); NaN samples are dropped; a half width of NaN for fewer than two samples.
    """
    from scipy.stats import t as student_t

    x = np.asarray(samples, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan
    if x.size == 1:
        return float(x[0]), math.nan
    half = float(student_t.ppf(0.5 * (1 + level), x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return float(x.mean()), half


@dataclasses.dataclass(frozen=True)
class TimeSeriesSummary:
    """Summary numbers of a run's time series (model guide §7, §8).

    Attributes
    ----------
    activation_time, activation_value : float
        t and value of the peak of mean ξ (:func:`peak_time`).
    activation_time_max_xi, max_xi_peak : float
        The same for max ξ.
    raft_lifespan : float
        Total time with φ_Lo > ``lifespan_threshold`` (:func:`time_above`).
    raft_intervals : tuple of (start, end)
        The intervals making up the lifespan.
    lifespan_threshold : float
    peak_raft_viscosity_ratio, peak_raft_viscosity_time : float
        Peak of η̄_raft/η0 and its time.
    peak_phi_Lo, peak_phi_Lo_time : float
    max_phi, max_phi_time : float
        Largest max φ over the run.
    t_end : float
        Last time in the series.
    raft_fwhm, raft_fwhm_start, raft_fwhm_end : float
        Full width at half maximum of φ_Lo(t) and its interval (:func:`full_width_half_maximum`).
    raft_equivalent_duration : float
        ∫ φ_Lo dt / max φ_Lo (:func:`equivalent_duration`).
    min_raft_fraction : float
    raft_viscosity_ratio_resolved, raft_viscosity_ratio_resolved_time : float
        Peak of η̄_raft/η0 over the samples with φ_Lo ≥ ``min_raft_fraction`` (NaN if none).
    rest_phi, creep_time : float
        φ_rest, the stretch of the rest state (species at their initial values) under the outer
        pressure, and t_creep (given).
    max_thickening, max_thickening_time : float
        Largest max φ/φ_rest − 1 over the samples with t > t_creep and its time (NaN without φ_rest).
    burst_time : float
        The first time max ξ exceeds :data:`BURST_THRESHOLD` (GPCR-rich domains have formed),
        interpolated linearly between samples (NaN if it never does).
    max_phi_after_creep, max_phi_after_creep_time : float
        Largest max φ over the samples with t > t_creep (``max_phi`` counts the unloaded φ = 1 at t = 0).
    raft_lifespan_longest, raft_lifespan_end : float
        The longest of the ``raft_intervals`` and the end of the last one (NaN without one): after
        it φ_Lo stays below ``lifespan_threshold``.
    raft_threshold : float
        φ̄ of the raft selector (given).
    raft_duration_longest, raft_duration_total, raft_duration_count : float
        The intervals in which rafts exist, max φ > φ̄ (:func:`intervals_above`): the longest, their
        sum and their number.
    raft_first_time, raft_last_time : float
        Start of the first and end of the last of those intervals (NaN without rafts).
    raft_viscosity_ratio_at_activation, matrix_viscosity_ratio_at_activation : float
        η̄_raft/η0 and η̄_Ld/η0 at the activation time (linear interpolation between samples).
    raft_matrix_viscosity_ratio_at_activation : float
        Their ratio η̄_raft/η̄_Ld: above 1 when the rafts are the more viscous part.
    raft_matrix_viscosity_ratio_resolved, raft_matrix_viscosity_ratio_resolved_time : float
        Peak of η̄_raft/η̄_Ld over the samples with φ_Lo ≥ ``min_raft_fraction``.
    membrane_viscosity_ratio_at_peak_phi_Lo : float
        ⟨η⟩/η0 of the whole membrane at the peak of φ_Lo.
    """
    activation_time: float
    activation_value: float
    activation_time_max_xi: float
    max_xi_peak: float
    raft_lifespan: float
    raft_intervals: tuple
    lifespan_threshold: float
    peak_raft_viscosity_ratio: float
    peak_raft_viscosity_time: float
    peak_phi_Lo: float
    peak_phi_Lo_time: float
    max_phi: float
    max_phi_time: float
    t_end: float
    raft_fwhm: float = math.nan
    raft_fwhm_start: float = math.nan
    raft_fwhm_end: float = math.nan
    raft_equivalent_duration: float = math.nan
    min_raft_fraction: float = MIN_RAFT_FRACTION
    raft_viscosity_ratio_resolved: float = math.nan
    raft_viscosity_ratio_resolved_time: float = math.nan
    rest_phi: float = math.nan
    creep_time: float = 0.0
    max_thickening: float = math.nan
    max_thickening_time: float = math.nan
    burst_time: float = math.nan
    max_phi_after_creep: float = math.nan
    max_phi_after_creep_time: float = math.nan
    raft_lifespan_longest: float = math.nan
    raft_lifespan_end: float = math.nan
    raft_threshold: float = 1.1
    raft_duration_longest: float = math.nan
    raft_duration_total: float = math.nan
    raft_duration_count: float = math.nan
    raft_first_time: float = math.nan
    raft_last_time: float = math.nan
    raft_viscosity_ratio_at_activation: float = math.nan
    matrix_viscosity_ratio_at_activation: float = math.nan
    raft_matrix_viscosity_ratio_at_activation: float = math.nan
    raft_matrix_viscosity_ratio_resolved: float = math.nan
    raft_matrix_viscosity_ratio_resolved_time: float = math.nan
    membrane_viscosity_ratio_at_peak_phi_Lo: float = math.nan

    @classmethod
    def from_series(cls, series: Mapping[str, Sequence[float]], lifespan_threshold: float = 0.05,
                    min_raft_fraction: float = MIN_RAFT_FRACTION, rest_phi: float = math.nan,
                    creep_time: float = 0.0, raft_threshold: float = 1.1) -> "TimeSeriesSummary":
        """Build from columns (e.g. :func:`fipy_rafts.output.read_timeseries`).

        Needs ``t``, ``xi_mean``, ``xi_max``, ``phi_Lo``, ``raft_viscosity_ratio``
        and ``phi_max``; a missing column gives NaN entries.  ``min_raft_fraction``: the smallest
        φ_Lo at which η̄_raft/η0 counts for ``raft_viscosity_ratio_resolved``; ``rest_phi``: φ_rest
        of ``max_thickening`` (e.g. 1/J0 of :func:`fipy_rafts.homogeneous.homogeneous_J0` at
        W = 0, K_r = 1), over the samples with t > ``creep_time`` (default: all but t = 0);
        ``raft_threshold``: φ̄, above which max φ means rafts exist (the raft durations).  The
        viscosity columns ``matrix_viscosity_ratio`` and ``membrane_viscosity_ratio`` are optional
        (NaN entries without them).
        """
        t = np.asarray(series["t"], dtype=float)

        def col(name):
            return np.asarray(series[name], dtype=float) if name in series else np.full(t.shape, np.nan)

        def plain_max(y):
            ok = np.isfinite(y)
            if not ok.any():
                return math.nan, math.nan
            k = int(np.argmax(np.where(ok, y, -np.inf)))
            return float(t[k]), float(y[k])

        act_t, act_v = peak_time(t, col("xi_mean"))
        actm_t, actm_v = peak_time(t, col("xi_max"))
        phi_lo = col("phi_Lo")
        finite = np.isfinite(phi_lo)
        intervals = tuple(intervals_above(t[finite], phi_lo[finite], lifespan_threshold))
        visc_t, visc_v = plain_max(col("raft_viscosity_ratio"))
        lo_t, lo_v = plain_max(phi_lo)
        ph_t, ph_v = plain_max(col("phi_max"))
        width, start, end = full_width_half_maximum(t, phi_lo)
        resolved = np.where(phi_lo >= min_raft_fraction, col("raft_viscosity_ratio"), np.nan)
        res_t, res_v = plain_max(resolved)
        thick_t, thick_v = plain_max(np.where(t > creep_time, col("phi_max") / rest_phi - 1.0, np.nan))
        after_t, after_v = plain_max(np.where(t > creep_time, col("phi_max"), np.nan))
        phi_max = col("phi_max")
        ok = np.isfinite(phi_max)
        rafts = intervals_above(t[ok], phi_max[ok], raft_threshold)
        durations = [b - a for a, b in rafts]
        raft_visc = col("raft_viscosity_ratio")
        with np.errstate(invalid="ignore", divide="ignore"):
            contrast = raft_visc / col("matrix_viscosity_ratio")        # η̄_raft / η̄_Ld
        rm_t, rm_v = plain_max(np.where(phi_lo >= min_raft_fraction, contrast, np.nan))

        def at_act(y):
            return _interpolate(t, y, act_t)

        return cls(activation_time=act_t, activation_value=act_v, activation_time_max_xi=actm_t,
                   max_xi_peak=actm_v, raft_lifespan=float(sum(b - a for a, b in intervals)),
                   raft_intervals=intervals, lifespan_threshold=float(lifespan_threshold),
                   peak_raft_viscosity_ratio=visc_v, peak_raft_viscosity_time=visc_t,
                   peak_phi_Lo=lo_v, peak_phi_Lo_time=lo_t, max_phi=ph_v, max_phi_time=ph_t,
                   t_end=float(t[-1]) if t.size else math.nan,
                   raft_fwhm=width, raft_fwhm_start=start, raft_fwhm_end=end,
                   raft_equivalent_duration=equivalent_duration(t[finite], phi_lo[finite]),
                   min_raft_fraction=float(min_raft_fraction), raft_viscosity_ratio_resolved=res_v,
                   raft_viscosity_ratio_resolved_time=res_t, rest_phi=float(rest_phi),
                   creep_time=float(creep_time), max_thickening=thick_v, burst_time=first_crossing(
                       t, col("xi_max"), BURST_THRESHOLD),
                   max_thickening_time=thick_t,
                   max_phi_after_creep=after_v, max_phi_after_creep_time=after_t,
                   raft_lifespan_longest=max((b - a for a, b in intervals), default=0.0),
                   raft_lifespan_end=intervals[-1][1] if intervals else math.nan,
                   raft_threshold=float(raft_threshold), raft_duration_longest=max(durations, default=0.0),
                   raft_duration_total=float(sum(durations)), raft_duration_count=float(len(durations)),
                   raft_first_time=rafts[0][0] if rafts else math.nan,
                   raft_last_time=rafts[-1][1] if rafts else math.nan,
                   raft_viscosity_ratio_at_activation=at_act(raft_visc),
                   matrix_viscosity_ratio_at_activation=at_act(col("matrix_viscosity_ratio")),
                   raft_matrix_viscosity_ratio_at_activation=at_act(contrast),
                   raft_matrix_viscosity_ratio_resolved=rm_v, raft_matrix_viscosity_ratio_resolved_time=rm_t,
                   membrane_viscosity_ratio_at_peak_phi_Lo=_interpolate(t, col("membrane_viscosity_ratio"), lo_t))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["raft_intervals"] = [list(iv) for iv in self.raft_intervals]
        return d
