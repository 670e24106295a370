"""Summaries of a run's time series: peaks and their times, intervals above a threshold, widths and
durations, and :class:`TimeSeriesSummary`, the numbers of a run summary (model guide §7)."""
from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

import numpy as np

__all__ = ["peak_time", "time_above", "intervals_above", "first_crossing", "full_width_half_maximum",
           "equivalent_duration", "TimeSeriesSummary", "MIN_RAFT_FRACTION", "BURST_THRESHOLD"]

#: default smallest raft fraction φ_Lo at which η̄_raft/η0 is reported in the summary
MIN_RAFT_FRACTION = 0.01

#: max ξ above which GPCR-rich domains have formed (the summary's ``burst_time``)
BURST_THRESHOLD = 0.6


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
