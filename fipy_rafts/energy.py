"""The model's free energy ∫ ψ dA of a state and its parts (model guide §2–§3): one definition, used by
the run's observables, the species solver's diagnostics and the well-mixed runs."""
from __future__ import annotations

import numpy as np

from .double_well import double_well_energy
from .kinetics import thickening

__all__ = ["free_energy"]


def free_energy(cell_areas, xi, zeta, phi, trC, *, shear_modulus: float, epsilon: float,
                couplings: tuple[float, float], initial: tuple[float, float],
                gamma: float = 0.0, grad_xi_sq=None, grad_zeta_sq=None,
                gradient_energy: float | None = None) -> dict:
    """Total free energy ∫ ψ dA of a state and its parts (MPa·µm² = pJ).

    The energy density whose variations give the model's chemical potentials
    and stress (model guide §2–§3) [C]::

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
    gradient_energy : float, optional
        The gradient part ∫ γ/2 Σ_i |∇n_i|² dA computed by the caller (e.g. a solver's discrete
        form, :meth:`fipy_rafts.species.SpeciesSolver.gradient_energy`); it replaces
        ``grad_xi_sq``/``grad_zeta_sq``.

    Returns
    -------
    dict
        ``total``, ``elastic``, ``coupling``, ``double_well``, ``gradient``
        (floats) and ``gradient_included`` (bool).
    """
    areas = np.asarray(cell_areas, dtype=float)
    xi, zeta, phi, trC = (np.asarray(a, dtype=float) for a in (xi, zeta, phi, trC))
    W = thickening(xi, zeta, *couplings, *initial)

    def integral(density):
        return float(np.dot(np.broadcast_to(density, areas.shape), areas))

    parts = {
        "elastic": integral(0.5 * shear_modulus * (trC - 3.0)),
        "coupling": integral(-W * (phi - 1.0)),
        "double_well": integral(double_well_energy(xi, epsilon) + double_well_energy(zeta, epsilon)),
    }
    included = grad_xi_sq is not None or grad_zeta_sq is not None or gradient_energy is not None
    grad = 0.0 if gradient_energy is None else float(gradient_energy)
    for g in (grad_xi_sq, grad_zeta_sq):
        if g is not None and gradient_energy is None:
            grad += integral(0.5 * gamma * np.asarray(g, dtype=float))
    parts["gradient"] = grad
    parts["total"] = sum(parts.values())
    parts["gradient_included"] = included
    return parts
