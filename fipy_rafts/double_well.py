"""The double-well free energy of the species (model guide §3).

The paper's well, for arrays and FiPy variables alike::

    f(n) = n² (1 − n)² / (4 ε),   f′(n) = n (1 − n)(1 − 2n) / (2 ε),   f″(n) = (1 − 6n + 6n²) / (2 ε)

(:func:`double_well_energy`, :func:`double_well_derivative`,
:func:`double_well_curvature`: the monolithic baseline, the observables and the
linear stability analysis), and :class:`DoubleWell`, the quartic
h (n − a)² (b − n)² with general minima a < b and its convex/concave split (the
staggered species solver's time schemes); ``DoubleWell.from_epsilon(ε)`` is the
paper's well (the tests check that the two agree).
"""
from __future__ import annotations

import dataclasses

__all__ = ["DoubleWell", "double_well_energy", "double_well_derivative", "double_well_curvature"]


def double_well_energy(n, epsilon):
    """f(n) = n² (1 − n)² / (4 ε), so that f′ is the paper's (1/(2ε)) n(1 − n)(1 − 2n)."""
    return n ** 2 * (1 - n) ** 2 / (4.0 * epsilon)


def double_well_derivative(n, epsilon):
    """f′(n) = (1/(2ε)) n (1 − n)(1 − 2n)."""
    return n * (1 - n) * (1 - 2 * n) / (2.0 * epsilon)


def double_well_curvature(n, epsilon):
    """f″(n) = (1 − 6n + 6n²) / (2ε); negative in the spinodal (3 ∓ √3)/6."""
    return (1 - 6 * n + 6 * n ** 2) / (2.0 * epsilon)


@dataclasses.dataclass(frozen=True)
class DoubleWell:
    r"""The quartic double well :math:`f(n) = h (n-a)^2 (b-n)^2` and its convex/concave split.

    Parameters
    ----------
    height : float
        h (energy density).  The paper's well is :meth:`from_epsilon`: h = 1/(4ε).
    low, high : float
        The minima a < b.
    """

    height: float
    low: float = 0.0
    high: float = 1.0

    @classmethod
    def from_epsilon(cls, epsilon: float) -> "DoubleWell":
        """The paper's f = n²(1 − n)²/(4ε), f′ = n(1 − n)(1 − 2n)/(2ε)."""
        return cls(1.0 / (4.0 * epsilon), 0.0, 1.0)

    @property
    def centre(self) -> float:
        return 0.5 * (self.low + self.high)

    @property
    def half_width(self) -> float:
        return 0.5 * (self.high - self.low)

    @property
    def max_concave_curvature(self) -> float:
        """|min f″| = 4 h d², at the centre of the well."""
        return 4.0 * self.height * self.half_width ** 2

    def energy(self, n):
        return self.height * (n - self.low) ** 2 * (self.high - n) ** 2

    def derivative(self, n):
        m = n - self.centre
        return 4.0 * self.height * m * (m * m - self.half_width ** 2)

    def curvature(self, n):
        m = n - self.centre
        return 4.0 * self.height * (3.0 * m * m - self.half_width ** 2)

    def convex_derivative(self, n):
        m = n - self.centre
        return 4.0 * self.height * m * m * m

    def convex_curvature(self, n):
        m = n - self.centre
        return 12.0 * self.height * m * m

    def concave_derivative(self, n):
        return -4.0 * self.height * self.half_width ** 2 * (n - self.centre)
