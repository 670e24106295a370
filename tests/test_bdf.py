"""fipy_rafts.bdf against hand-derived values, at step ratios ω ≠ 1 (the ratios the controller takes), and
the variable-step order of the coupled step.

Hand derivation (nodes t_{n+1} = 0, t_n = −h, t_{n−1} = −h − h/ω): the BDF2 rate
(a0 y_{n+1} + a1 y_n + a2 y_{n−1})/h is exact for 1, t, t², which gives three linear equations in
(a0, a1, a2); ω = 2: (5/3, −3, 4/3); ω = 1/2: (4/3, −3/2, 1/6); ω = 1: (3/2, −2, 1/2).
"""
import math

import numpy as np
import pytest

from fipy_rafts.bdf import BDFStep, bdf_step, local_error_factor, predict

RATIOS = (0.5, 0.8, 1.0, 1.7, 2.0)


@pytest.mark.parametrize("w, expected", [(2.0, (5 / 3, -3.0, 4 / 3)), (0.5, (4 / 3, -1.5, 1 / 6)),
                                         (1.0, (1.5, -2.0, 0.5))])
def test_bdf2_coefficients_by_hand(w, expected):
    s = bdf_step(2, 0.3 * w, 0.3)
    assert (s.a0, s.a1, s.a2) == pytest.approx(expected, rel=1e-14)
    assert s.ratio == pytest.approx(w)


def _solve_coefficients(w):
    """The coefficients from the exactness conditions (independent of the formula in bdf.py)."""
    h = 1.0
    nodes = np.array([0.0, -h, -h - h / w])
    A = np.array([nodes ** 0, nodes ** 1, nodes ** 2])                 # rows: y = 1, t, t²
    rhs = h * np.array([0.0, 1.0, 2 * 0.0])                            # h y'(0)
    return np.linalg.solve(A, rhs)


@pytest.mark.parametrize("w", RATIOS)
def test_bdf2_is_exact_for_quadratics_at_any_ratio(w):
    s = bdf_step(2, 1.0, 1.0 / w)
    np.testing.assert_allclose((s.a0, s.a1, s.a2), _solve_coefficients(w), rtol=1e-12)
    h, hp = s.dt, 1.0 / w
    for y, dy in ((lambda t: 3 + 0 * t, 0.0), (lambda t: 2 * t - 1, 2.0), (lambda t: t * t - t, -1.0)):
        assert s.rate(y(0.0), y(-h), y(-h - hp)) == pytest.approx(dy, abs=1e-12)


@pytest.mark.parametrize("w", RATIOS)
def test_corrector_error_constant_on_a_cubic(w):
    """y' = f(t) with y = t³/6 (y''' = 1): the BDF2 step from exact history misses y(t_{n+1}) by exactly
    C_c = Δt³ (1+ω)²/(6ω(1+2ω)) (2Δt³/9 at ω = 1), the constant Milne's device divides."""
    from fipy_rafts.bdf import _corrector_constant
    dt = 0.4
    s = bdf_step(2, dt, dt / w)
    t1, t0, tm = 1.0, 1.0 - dt, 1.0 - dt - dt / w
    y = lambda t: t ** 3 / 6                                               # noqa: E731
    y_bdf = (dt * t1 ** 2 / 2 - s.a1 * y(t0) - s.a2 * y(tm)) / s.a0
    error = y(t1) - y_bdf
    assert abs(error) == pytest.approx(_corrector_constant(s), rel=1e-10)
    assert _corrector_constant(bdf_step(2, dt, dt)) == pytest.approx(2 * dt ** 3 / 9, rel=1e-14)


@pytest.mark.parametrize("w", RATIOS)
def test_milne_estimate_is_exact_on_a_cubic_at_any_ratio(w):
    """With y''' constant, the corrector error and the predictor error are both exact multiples of y''':
    factor × (y_BDF − y_P) equals the true local error y(t_{n+1}) − y_BDF (up to sign) at any ratio."""
    dt, dt_n = 0.4, 0.4 / w
    dt_nm1 = 0.3                                           # the step before: the predictor's third node
    t1 = 1.0
    t0, tm, tmm = t1 - dt, t1 - dt - dt_n, t1 - dt - dt_n - dt_nm1
    y = lambda t: t ** 3 / 6 - t ** 2 + 0.5                                # noqa: E731
    dy = lambda t: t ** 2 / 2 - 2 * t                                      # noqa: E731
    s = bdf_step(2, dt, dt_n)
    y_bdf = (dt * dy(t1) - s.a1 * y(t0) - s.a2 * y(tm)) / s.a0
    y_pred = predict([y(t0), y(tm), y(tmm)], [dt_n, dt_nm1], 2, dt)
    factor = local_error_factor(s, [dt_n, dt_nm1])
    assert abs(factor * (y_bdf - y_pred)) == pytest.approx(abs(y(t1) - y_bdf), rel=1e-9)
    assert local_error_factor(bdf_step(2, 1.0, 1.0), [1.0, 1.0]) == pytest.approx(2 / 11, rel=1e-14)


def test_predictor_is_exact_for_quadratics_with_variable_steps():
    y = lambda t: 2 * t * t - 3 * t + 1                                    # noqa: E731
    t0, dts = 1.0, [0.3, 0.7]
    values = [y(t0), y(t0 - dts[0]), y(t0 - dts[0] - dts[1])]
    assert predict(values, dts, 2, 0.45) == pytest.approx(y(t0 + 0.45), abs=1e-12)
    assert predict(values, dts, 1, 0.45) == pytest.approx(y(t0) + 0.45 * (y(t0) - values[1]) / 0.3, abs=1e-12)


@pytest.mark.parametrize("w", RATIOS)
def test_history_step_equals_the_bdf2_step(w):
    """A backward-Euler step of Δt/a0 from y* = −(a1 y_n + a2 y_{n−1})/a0 is the BDF2 step (the form both
    solvers use), and ``extrapolate`` is the linear extrapolation at the ratio."""
    s = bdf_step(2, 0.5, 0.5 / w)
    yn, yp, lam = 1.3, 1.1, -2.0
    y_be = s.history(yn, yp) / (1 - lam * s.effective_dt)                 # y' = λ y by backward Euler
    y_bdf = -(s.a1 * yn + s.a2 * yp) / (s.a0 - lam * s.dt)
    assert y_be == pytest.approx(y_bdf, rel=1e-14)
    assert s.extrapolate(yn, yp) == pytest.approx(yn + w * (yn - yp), rel=1e-14)


def test_variable_step_bdf2_is_second_order_on_an_ode():
    """y' = −y + sin t to t = 3 on a step sequence that cycles the ratios 2, 1/2, 1/2, 2 (the controller's
    limit), refined twice: order 2 (constant-step coefficients on these steps are not even consistent)."""
    rate = 2.0
    f = lambda t, y: -y + math.sin(t)                                       # noqa: E731
    exact = lambda t: 1.5 * math.exp(-t) + 0.5 * (math.sin(t) - math.cos(t))   # noqa: E731
    errors, hs = [], []
    for h in (0.1, 0.05, 0.025):
        pattern = [h, 2 * h, h, 0.5 * h]
        t, y, y_prev, dt_prev, k = 0.0, exact(0.0), None, None, 0
        while t < 3.0 - 1e-12:
            dt = min(pattern[k % 4], 3.0 - t)
            s = bdf_step(1, dt) if dt_prev is None else bdf_step(2, dt, dt_prev)
            # s.a0 y + s.a1 y_n + s.a2 y_prev = dt (−y + sin t1): linear in y
            rhs = dt * math.sin(t + dt) - s.a1 * y - (s.a2 * y_prev if s.order == 2 else 0.0)
            y, y_prev, dt_prev = rhs / (s.a0 + dt), y, dt
            t += dt
            k += 1
        errors.append(abs(y - exact(3.0)))
        hs.append(h)
    order = float(np.polyfit(np.log(hs), np.log(errors), 1)[0])
    assert order == pytest.approx(rate, abs=0.15), (order, errors)


def test_bdf_step_refuses_what_it_cannot_do():
    with pytest.raises(ValueError):
        bdf_step(3, 1.0, 1.0)
    with pytest.raises(ValueError):
        bdf_step(2, 1.0)
    with pytest.raises(ValueError):
        bdf_step(1, 0.0)
    assert isinstance(bdf_step(1, 1.0), BDFStep)
