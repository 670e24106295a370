r"""Variable-step backward differentiation formulas (BDF1, BDF2) and their local-error constants.

Both solvers (the staggered species ⇄ mechanics stepper and the monolithic baseline) and every
field they integrate in time (the species fractions, the Kelvin–Voigt rate of F0) use the same
formula, written once here.

Formula
-------
With the step :math:`\Delta t = t_{n+1} - t_n` and the previous step :math:`\Delta t' = t_n - t_{n-1}`,
:math:`\omega = \Delta t/\Delta t'`,

.. math::

    \dot y(t_{n+1}) \approx \frac{a_0 y_{n+1} + a_1 y_n + a_2 y_{n-1}}{\Delta t},

BDF1 (backward Euler): :math:`a_0 = 1, a_1 = -1, a_2 = 0`.  BDF2 (variable step):
:math:`a_0 = \frac{1+2\omega}{1+\omega}`, :math:`a_1 = -(1+\omega)`,
:math:`a_2 = \frac{\omega^2}{1+\omega}`.  BDF2 is A-stable, L-stable and zero-stable for step
ratios :math:`\omega < 1 + \sqrt 2`; :data:`MAX_STEP_RATIO` keeps ω below 2.

A BDF step is a backward-Euler step with the effective step :math:`\Delta t/a_0` from the history
value :math:`y^* = -(a_1 y_n + a_2 y_{n-1})/a_0` (:meth:`BDFStep.history`): solvers written for
backward Euler take a BDF2 step unchanged.

Local error (Milne's device)
----------------------------
Inserting the exact solution, the local error of the corrector is
:math:`e_c = C_c\, y'''` (BDF2) or :math:`C_c\, y''` (BDF1) with
:math:`C_c = (-1)^p (a_1 \Delta t^{p+1} + a_2 (\Delta t + \Delta t')^{p+1}) / ((p+1)!\, a_0) > 0`
(:math:`\Delta t^2/2` for BDF1, :math:`\tfrac{2}{9}\Delta t^3` for BDF2 at constant steps).  The polynomial predictor :math:`y^P` through the
last p + 1 accepted values has the error :math:`\Pi\, y^{(p+1)}/(p+1)!` with
:math:`\Pi = \prod_i (t_{n+1} - t_{n-i})`, so

.. math::

    e_c \approx \frac{C_c}{C_c + \Pi/(p+1)!}\,(y_{n+1} - y^P)

(:func:`local_error_factor`; 2/11 for BDF2 at constant steps).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["BDFStep", "bdf_step", "local_error_factor", "predict", "MAX_STEP_RATIO", "ORDERS"]

#: the orders implemented
ORDERS = (1, 2)

#: largest ratio Δt_{n+1}/Δt_n used by the step controller (zero stability of BDF2: ω < 1 + √2)
MAX_STEP_RATIO = 2.0


@dataclasses.dataclass(frozen=True)
class BDFStep:
    """One step of a BDF formula: ``order``, ``dt``, ``ratio`` ω = Δt/Δt' (0 for BDF1) and the
    coefficients (a0, a1, a2) of (a0 y_{n+1} + a1 y_n + a2 y_{n−1})/Δt."""

    order: int
    dt: float
    ratio: float
    a0: float
    a1: float
    a2: float

    @property
    def effective_dt(self) -> float:
        """Δt/a0: the step of the equivalent backward-Euler step."""
        return self.dt / self.a0

    def history(self, y_n, y_prev=None):
        """y* = −(a1 y_n + a2 y_{n−1})/a0, the start value of the equivalent backward-Euler step."""
        if self.order == 1:
            return y_n
        return -(self.a1 * y_n + self.a2 * y_prev) / self.a0

    def rate(self, y_new, y_n, y_prev=None):
        """(a0 y_{n+1} + a1 y_n + a2 y_{n−1})/Δt."""
        out = self.a0 * y_new + self.a1 * y_n
        if self.order == 2:
            out = out + self.a2 * y_prev
        return out / self.dt

    def extrapolate(self, y_n, y_prev=None):
        """The explicit value at t_{n+1} of the same order: y_n (BDF1), y_n + ω(y_n − y_{n−1}) (BDF2)."""
        if self.order == 1:
            return y_n
        return y_n + self.ratio * (y_n - y_prev)


def bdf_step(order: int, dt: float, dt_prev: float | None = None) -> BDFStep:
    """The BDF step of ``order`` (1 or 2) at ``dt`` after a step ``dt_prev`` (needed for order 2)."""
    if order not in ORDERS:
        raise ValueError(f"BDF order must be one of {ORDERS}, got {order!r}")
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if order == 1:
        return BDFStep(1, float(dt), 0.0, 1.0, -1.0, 0.0)
    if dt_prev is None or not dt_prev > 0:
        raise ValueError("BDF2 needs the previous step dt_prev > 0")
    w = dt / dt_prev
    return BDFStep(2, float(dt), float(w), (1 + 2 * w) / (1 + w), -(1 + w), w * w / (1 + w))


def _corrector_constant(step: BDFStep) -> float:
    """C_c > 0 of e_c = C_c y^(p+1): Δt²/2 (BDF1), Δt³ (1+ω)²/(6ω(1+2ω)) (BDF2; 2Δt³/9 at ω = 1)."""
    h, w = step.dt, step.ratio
    if step.order == 1:
        return h * h / 2.0
    return h ** 3 * (1 + w) ** 2 / (6.0 * w * (1 + 2 * w))


def local_error_factor(step: BDFStep, dts) -> float:
    """C_c/(C_c + Π/(p+1)!): the factor that turns y_{n+1} − y^P into the local error estimate.

    ``dts`` are the previous accepted steps, newest first (p of them: Δt_n, Δt_{n−1}, …), which place
    the predictor's nodes t_n, t_{n−1}, … behind t_{n+1}."""
    p = step.order
    if len(dts) < p:
        raise ValueError(f"the order-{p} predictor needs {p} previous steps, got {len(dts)}")
    h = step.dt
    distances = h + np.concatenate([[0.0], np.cumsum(dts[:p])])     # t_{n+1} − t_{n−i}, i = 0..p
    product = float(np.prod(distances))
    c = _corrector_constant(step)
    return c / (c + product / math.factorial(p + 1))


def predict(values, dts, order: int, dt: float):
    """The polynomial extrapolation to t_{n+1} = t_n + dt through the last order + 1 values.

    ``values`` newest first (y_n, y_{n−1}, …), ``dts`` the steps between them, newest first
    (Δt_n = t_n − t_{n−1}, …).  Order 1: linear; order 2: quadratic (Newton form)."""
    y0 = values[0]
    if order == 0:
        return y0
    t = [0.0]
    for h in dts[:order]:
        t.append(t[-1] - h)
    target = dt
    # divided differences on nodes t_0 = 0 > t_1 > t_2
    d1 = (values[0] - values[1]) / (t[0] - t[1])
    out = y0 + (target - t[0]) * d1
    if order >= 2:
        d1b = (values[1] - values[2]) / (t[1] - t[2])
        d2 = (d1 - d1b) / (t[0] - t[2])
        out = out + (target - t[0]) * (target - t[1]) * d2
    return out
