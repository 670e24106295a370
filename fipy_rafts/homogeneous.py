"""The homogeneous membrane F0 = λ I under the follower pressure: its equilibrium and its creep.

With uniform fractions and u = 0 initially every flux vanishes and the
membrane stays homogeneous, J0 = λ², φ = 1/J0, tr C = 2 J0 + J0⁻²; the rim
balance of ∇0·(K_r P0) = 0 with T_R = p_o λ / J0 (model guide §9) is::

    G (J0 − J0⁻²) + W/J0 + 3 η J̇0/J0 = p_o / K_r,      W = Σ_i w_i (n_i − n_i⁰)

:func:`homogeneous_J0` solves the elastic balance (J̇0 = 0), :func:`creep_rate`
is J̇0 of the Kelvin–Voigt balance.  Used by the well-mixed model
(:mod:`fipy_rafts.wellmixed`), the rest state and the linear stability
analysis (:mod:`fipy_rafts.stability`), the baseline's homogeneous reference
(:mod:`fipy_rafts.baseline.reference`) and the tests of both solvers.
"""
from __future__ import annotations

import numpy as np

__all__ = ["homogeneous_residual", "homogeneous_J0", "creep_rate"]


def homogeneous_residual(J0, G, p_o, W=0.0, Kr=1.0):
    """h(J0) = G (J0 − J0⁻²) + W/J0 − p_o/K_r (zero at the elastic homogeneous state)."""
    return G * (J0 - J0 ** -2) + W / J0 - p_o / Kr


def homogeneous_J0(G, p_o, W=0.0, Kr=1.0) -> float:
    """Root J0 of G (J0 − J0⁻²) + W/J0 = p_o/K_r (model guide §9).

    Multiplying by J0² gives the cubic G J0³ − (p_o/K_r) J0² + W J0 − G = 0.
    Of its positive real roots the stable one (h′(J0) > 0) closest to the
    rest state J0 = 1 is returned.  E = 5 MPa, p_o = 0.8 MPa, W = 0 gives
    J0 ≈ 1.19, φ ≈ 0.84.
    """
    roots = np.roots([G, -p_o / Kr, W, -G])
    real = roots[(np.abs(roots.imag) < 1e-12 * np.abs(roots)) & (roots.real > 0)].real
    stable = [r for r in real if G * (1 + 2 * r ** -3) - W / r ** 2 > 0]
    if not stable:
        raise ValueError(f"no stable homogeneous state for G={G}, p_o={p_o}, W={W}, K_r={Kr}")
    J = min(stable, key=lambda r: abs(r - 1.0))
    # polish with Newton on h (roots() is accurate to ~1e-15 relative, this keeps it so)
    for _ in range(3):
        h = homogeneous_residual(J, G, p_o, W, Kr)
        J -= h / (G * (1 + 2 * J ** -3) - W / J ** 2)
    return float(J)


def creep_rate(J0, G, p_o, W=0.0, Kr=1.0, eta=1.0):
    """J̇0 of homogeneous Kelvin–Voigt creep, 3 η J̇0/J0 = p_o/K_r − G(J0 − J0⁻²) − W/J0.

    Derivation: F0 = λI ⇒ L = (λ̇/λ) I, D0 = (λ̇/λ) I, φ̇/φ = −2λ̇/λ, so
    P0 = [G(λ − λ⁻⁵) + W λ⁻³ + 6 η λ̇/λ²] I; the rim balance
    K_r P0 = p_o (1 + u_R/R)/J0 = p_o/λ times λ, with J0 = λ², J̇0/J0 = 2λ̇/λ.
    ``eta`` is a number or a callable of tr C = 2 J0 + J0⁻².
    """
    e = eta(2 * J0 + J0 ** -2) if callable(eta) else eta
    return J0 * (p_o / Kr - G * (J0 - J0 ** -2) - W / J0) / (3.0 * e)
