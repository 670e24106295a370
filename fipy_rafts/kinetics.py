"""Reaction kinetics Γ_i, the thickening load W and the remodelling Jacobian K_r (model guide §3–§4).

Lotka–Volterra terms (rates in 1/s)::

    Γ_ξ = ξ (α_ξ − δ_ξ − β_ξζ ζ),    Γ_ζ = ζ (−δ_ζ + β_ζξ ξ)

Thickening load on the membrane (MPa)::

    W = Σ_i w_i (n_i − n_i⁰)

Remodelling Jacobian, from the mixture rule ρ(ξ, ζ) = ρ_L (1 − s) + ρ_P s with
s = ξ + ζ and r = ρ_P/ρ_L::

    K_r = ρ⁰/ρ = (1 + (r − 1) s⁰) / (1 + (r − 1) s),   s⁰ = ξ⁰ + ζ⁰

so K_r = 1 at the initial fractions and K_r ≈ 0.77 at s = 1 for r = 1.35.
Functions work on numpy arrays and on FiPy variables alike.
"""
from __future__ import annotations

__all__ = ["reaction_xi", "reaction_zeta", "thickening", "remodelling_jacobian", "remodelling_jacobian_derivative", "inverse_remodelling_jacobian", "local_stretch_coefficient"]


def reaction_xi(xi, zeta, alpha, decay_xi, inhibition_xi):
    """Γ_ξ = ξ (α − δ_ξ − β_ξζ ζ)."""
    return xi * (alpha - decay_xi - inhibition_xi * zeta)


def reaction_zeta(xi, zeta, decay_zeta, activation_zeta):
    """Γ_ζ = ζ (−δ_ζ + β_ζξ ξ)."""
    return zeta * (-decay_zeta + activation_zeta * xi)


def thickening(xi, zeta, w_xi, w_zeta, xi0, zeta0):
    """W = w_ξ (ξ − ξ⁰) + w_ζ (ζ − ζ⁰) (MPa): the species' load on the membrane (``Physics.couplings``)."""
    return w_xi * (xi - xi0) + w_zeta * (zeta - zeta0)


def remodelling_jacobian(xi, zeta, density_ratio, xi0, zeta0):
    """K_r(ξ, ζ) = (1 + (r − 1)(ξ⁰ + ζ⁰)) / (1 + (r − 1)(ξ + ζ))."""
    r1 = density_ratio - 1.0
    return (1.0 + r1 * (xi0 + zeta0)) / (1.0 + r1 * (xi + zeta))


def inverse_remodelling_jacobian(xi, zeta, density_ratio, xi0, zeta0):
    """1/K_r = (1 + (r − 1)(ξ + ζ)) / (1 + (r − 1)(ξ⁰ + ζ⁰)), written directly (it also takes FiPy
    variables, for the species' implicit terms)."""
    r1 = density_ratio - 1.0
    return (1.0 + r1 * (xi + zeta)) / (1.0 + r1 * (xi0 + zeta0))


def local_stretch_coefficient(coupling, shear_modulus):
    """c = w²/(4G): the local mechanical answer δφ = w δn/(4G) fed back into μ = −w(φ − 1) + …
    (the fixed-stress split's coefficient, and the slope of the local-linear closure φ = 1 + W/(4G))."""
    return coupling ** 2 / (4 * shear_modulus)


def remodelling_jacobian_derivative(xi, zeta, density_ratio, xi0, zeta0):
    """∂K_r/∂ξ = ∂K_r/∂ζ = −(r − 1) K_r / (1 + (r − 1)(ξ + ζ))."""
    r1 = density_ratio - 1.0
    return -r1 * (1.0 + r1 * (xi0 + zeta0)) / (1.0 + r1 * (xi + zeta)) ** 2
