"""Ensemble statistics: the mean of a quantity over seeds with its Student-t confidence interval."""
from __future__ import annotations

import math

import numpy as np

__all__ = ["mean_confidence_interval"]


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
