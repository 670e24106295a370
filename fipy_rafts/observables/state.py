"""Observables of one state from cell arrays: the raft selector, raft area and viscosity, the matrix
and membrane viscosity, fractions, ranges, the GPCR-/MRP-rich domains and the total free energy
(model guide §7; definitions there).

Plain numpy on cell arrays with the reference cell areas (the midpoint rule on cells over the
reference disk), so the FiPy solver and the finite-element baseline report the same numbers.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from ..energy import free_energy
from .pattern import component_count

__all__ = ["raft_selector", "snapshot_observables", "state_observables", "free_energy", "SNAPSHOT_COLUMNS",
           "TIME_SERIES_COLUMNS", "RICH_LEVEL"]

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

#: a cell is GPCR-rich where ξ > this, MRP-rich where ζ > this (the middle of the double well's two
#: minima 0 and 1); used by the domain columns of :func:`snapshot_observables`
RICH_LEVEL = 0.5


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
        out[f"{name}_rich_domains"] = (float(component_count(adjacency, np.flatnonzero(rich)))
                                       if adjacency is not None else math.nan)
    out["trC_max"] = float(trC.max())
    out["Kr_min"] = float(Kr.min())
    out["free_energy"] = math.nan if free_energy is None else float(free_energy)
    return {k: out[k] for k in SNAPSHOT_COLUMNS}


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
