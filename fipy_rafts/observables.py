"""Observables of a run: raft selector, raft area and viscosity, fractions, times (MODEL.md §7).

Everything here is plain numpy on cell arrays (one value per cell, with the
cell areas ``|T_c|`` of the reference mesh), so the FiPy solver and the
finite-element baseline report the same numbers.  Integrals are the midpoint
rule on cells, ``∫ g dA ≈ Σ_c g_c |T_c|``, over the reference disk Ω
(total-Lagrangian, MODEL.md §1); its error is the cell-average error of the
solver's fields, second order on smooth fields.

Per snapshot (:func:`snapshot_observables`)
    raft selector    f(φ) = 1 + tanh(χ (φ − φ̄)) ∈ (0, 2)
    raft area        A_raft = ∫ f dA
    raft viscosity   η̄_raft = (1/A_raft) ∫ f η0 K_r [1 + τ (tr C − 3)] dA,
                     reported as η̄_raft/η0 (τ = 0 for a Newtonian law)
    fractions        φ_Lo = A_raft / (2 |Ω|),  φ_Ld = 1 − φ_Lo          [C]
    ranges           min/max/mean of ξ, ζ, φ (means are area averages)
    amounts          ∫ ξ dA, ∫ ζ dA
    free energy      optional (:func:`free_energy`)

Over the time series (:class:`TimeSeriesSummary`)
    GPCR activation time     time of the peak of mean ξ (and of max ξ), with a
                             parabola through the three samples around the
                             largest sample                                 [C]
    raft lifespan            total time with φ_Lo above a threshold, with
                             linear interpolation at the crossings          [C]
    peaks                    of η̄_raft/η0, φ_Lo and max φ
"""
from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

import numpy as np

__all__ = ["raft_selector", "snapshot_observables", "free_energy", "SNAPSHOT_COLUMNS",
           "TIME_SERIES_COLUMNS", "peak_time", "time_above", "intervals_above", "TimeSeriesSummary"]

#: keys of :func:`snapshot_observables`, in CSV order
SNAPSHOT_COLUMNS = (
    "raft_area", "raft_viscosity", "raft_viscosity_ratio", "phi_Lo", "phi_Ld",
    "phi_min", "phi_max", "phi_mean",
    "xi_min", "xi_max", "xi_mean", "xi_total",
    "zeta_min", "zeta_max", "zeta_mean", "zeta_total",
    "trC_max", "Kr_min", "free_energy",
)

#: a complete time-series row: time, step, then the snapshot observables
TIME_SERIES_COLUMNS = ("t", "dt") + SNAPSHOT_COLUMNS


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
                         eta=None, free_energy: float | None = None) -> dict:
    """Scalar observables of one state, from cell arrays (MODEL.md §7).

    With f_c = f(φ_c) (:func:`raft_selector`) and cell areas |T_c|::

        A_raft        = Σ f_c |T_c|
        η̄_raft/η0     = Σ f_c K_r,c [1 + τ (tr C_c − 3)] |T_c| / A_raft
        φ_Lo          = A_raft / (2 |Ω|),   |Ω| = Σ |T_c|,   φ_Ld = 1 − φ_Lo
        ξ_mean        = Σ ξ_c |T_c| / |Ω|,  ξ_total = Σ ξ_c |T_c|   (same for ζ, φ)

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
        Cell viscosities of any other law (MPa·s); when given,
        η̄_raft = Σ f K_r η |T| / A_raft replaces the strain-sensitive formula
        and the ratio is η̄_raft/η0 (NaN if η0 = 0).
    free_energy : float, optional
        Total free energy computed by the caller (e.g. with :func:`free_energy`);
        NaN when not given.

    Returns
    -------
    dict
        Floats under the keys of :data:`SNAPSHOT_COLUMNS`.  ``raft_viscosity``
        is η̄_raft in MPa·s; ``raft_viscosity_ratio`` is η̄_raft/η0.  If the
        selector underflows to 0 on every cell (A_raft = 0) both are NaN.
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
        weight = Kr * (1.0 + tau * (trC - 3.0))
        ratio = float(np.dot(f * weight, areas)) / raft_area if raft_area > 0 else math.nan
        out["raft_viscosity"] = eta0 * ratio
        out["raft_viscosity_ratio"] = ratio
    else:
        eta = cells(eta, "eta")
        mean_eta = float(np.dot(f * Kr * eta, areas)) / raft_area if raft_area > 0 else math.nan
        out["raft_viscosity"] = mean_eta
        out["raft_viscosity_ratio"] = mean_eta / eta0 if eta0 > 0 else math.nan
    out["phi_Lo"] = raft_area / (2.0 * total_area)
    out["phi_Ld"] = 1.0 - out["phi_Lo"]
    _area_stats("phi", phi, areas, total_area, out, with_total=False)
    _area_stats("xi", xi, areas, total_area, out)
    _area_stats("zeta", zeta, areas, total_area, out)
    out["trC_max"] = float(trC.max())
    out["Kr_min"] = float(Kr.min())
    out["free_energy"] = math.nan if free_energy is None else float(free_energy)
    return {k: out[k] for k in SNAPSHOT_COLUMNS}


def free_energy(cell_areas, xi, zeta, phi, trC, *, shear_modulus: float, epsilon: float,
                couplings: tuple[float, float], initial: tuple[float, float],
                gamma: float = 0.0, grad_xi_sq=None, grad_zeta_sq=None) -> dict:
    """Total free energy ∫ ψ dA of a state and its parts (MPa·µm² = pJ).

    The energy density whose variations give the model's chemical potentials
    and stress (MODEL.md §2–§3) [C]::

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

    Returns
    -------
    dict
        ``total``, ``elastic``, ``coupling``, ``double_well``, ``gradient``
        (floats) and ``gradient_included`` (bool).
    """
    areas = np.asarray(cell_areas, dtype=float)
    xi, zeta, phi, trC = (np.asarray(a, dtype=float) for a in (xi, zeta, phi, trC))
    w_xi, w_zeta = couplings
    W = w_xi * (xi - initial[0]) + w_zeta * (zeta - initial[1])

    def integral(density):
        return float(np.dot(np.broadcast_to(density, areas.shape), areas))

    parts = {
        "elastic": integral(0.5 * shear_modulus * (trC - 3.0)),
        "coupling": integral(-W * (phi - 1.0)),
        "double_well": integral((xi ** 2 * (1 - xi) ** 2 + zeta ** 2 * (1 - zeta) ** 2) / (4.0 * epsilon)),
    }
    included = grad_xi_sq is not None or grad_zeta_sq is not None
    grad = 0.0
    for g in (grad_xi_sq, grad_zeta_sq):
        if g is not None:
            grad += integral(0.5 * gamma * np.asarray(g, dtype=float))
    parts["gradient"] = grad
    parts["total"] = sum(parts.values())
    parts["gradient_included"] = included
    return parts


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


@dataclasses.dataclass(frozen=True)
class TimeSeriesSummary:
    """Summary numbers of a run's time series (MODEL.md §7, §8).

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

    @classmethod
    def from_series(cls, series: Mapping[str, Sequence[float]],
                    lifespan_threshold: float = 0.05) -> "TimeSeriesSummary":
        """Build from columns (e.g. :func:`fipy_rafts.output.read_timeseries`).

        Needs ``t``, ``xi_mean``, ``xi_max``, ``phi_Lo``, ``raft_viscosity_ratio``
        and ``phi_max``; a missing column gives NaN entries.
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
        return cls(activation_time=act_t, activation_value=act_v, activation_time_max_xi=actm_t,
                   max_xi_peak=actm_v, raft_lifespan=float(sum(b - a for a, b in intervals)),
                   raft_intervals=intervals, lifespan_threshold=float(lifespan_threshold),
                   peak_raft_viscosity_ratio=visc_v, peak_raft_viscosity_time=visc_t,
                   peak_phi_Lo=lo_v, peak_phi_Lo_time=lo_t, max_phi=ph_v, max_phi_time=ph_t,
                   t_end=float(t[-1]) if t.size else math.nan)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["raft_intervals"] = [list(iv) for iv in self.raft_intervals]
        return d
