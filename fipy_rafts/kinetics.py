"""Reaction kinetics Γ_i and the remodelling Jacobian K_r (model guide §3–§4).

Lotka–Volterra terms (rates in 1/s)::

    Γ_ξ = ξ (α_ξ − δ_ξ − β_ξζ ζ),    Γ_ζ = ζ (−δ_ζ + β_ζξ ξ)

Remodelling Jacobian, from the mixture rule ρ(ξ, ζ) = ρ_L (1 − s) + ρ_P s with
s = ξ + ζ and r = ρ_P/ρ_L::

    K_r = ρ⁰/ρ = (1 + (r − 1) s⁰) / (1 + (r − 1) s),   s⁰ = ξ⁰ + ζ⁰

so K_r = 1 at the initial fractions and K_r ≈ 0.77 at s = 1 for r = 1.35.
Functions work on numpy arrays and on FiPy variables alike.
"""
from __future__ import annotations

__all__ = ["reaction_xi", "reaction_zeta", "remodelling_jacobian", "remodelling_jacobian_derivative",
           "double_well_derivative", "double_well_curvature", "double_well_energy"]


def reaction_xi(xi, zeta, alpha, decay_xi, inhibition_xi):
    """Γ_ξ = ξ (α − δ_ξ − β_ξζ ζ)."""
    return xi * (alpha - decay_xi - inhibition_xi * zeta)


def reaction_zeta(xi, zeta, decay_zeta, activation_zeta):
    """Γ_ζ = ζ (−δ_ζ + β_ζξ ξ)."""
    return zeta * (-decay_zeta + activation_zeta * xi)


def remodelling_jacobian(xi, zeta, density_ratio, xi0, zeta0):
    """K_r(ξ, ζ) = (1 + (r − 1)(ξ⁰ + ζ⁰)) / (1 + (r − 1)(ξ + ζ))."""
    r1 = density_ratio - 1.0
    return (1.0 + r1 * (xi0 + zeta0)) / (1.0 + r1 * (xi + zeta))


def remodelling_jacobian_derivative(xi, zeta, density_ratio, xi0, zeta0):
    """∂K_r/∂ξ = ∂K_r/∂ζ = −(r − 1) K_r / (1 + (r − 1)(ξ + ζ))."""
    r1 = density_ratio - 1.0
    return -r1 * (1.0 + r1 * (xi0 + zeta0)) / (1.0 + r1 * (xi + zeta)) ** 2


def double_well_energy(n, epsilon):
    """f(n) = n² (1 − n)² / (4 ε), so that f′ is the paper's (1/(2ε)) n(1 − n)(1 − 2n)."""
    return n ** 2 * (1 - n) ** 2 / (4.0 * epsilon)


def double_well_derivative(n, epsilon):
    """f′(n) = (1/(2ε)) n (1 − n)(1 − 2n)."""
    return n * (1 - n) * (1 - 2 * n) / (2.0 * epsilon)


def double_well_curvature(n, epsilon):
    """f″(n) = (1 − 6n + 6n²) / (2ε); negative in the spinodal (3 ∓ √3)/6."""
    return (1 - 6 * n + 6 * n ** 2) / (2.0 * epsilon)
