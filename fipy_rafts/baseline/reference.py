"""Exact reference solutions of homogeneous states (model guide §9), for checking the baseline.

Homogeneous deformation F0 = λI (J0 = λ², φ = 1/J0, tr C = 2J0 + J0⁻²).  From
P0 = G(F0 − φ²F0⁻ᵀ) + Wφ F0⁻ᵀ + 2η(D0 − (φ̇/φ)I)F0⁻ᵀ with F0⁻ᵀ = I/λ, D0 = (λ̇/λ) I and
φ̇/φ = −2λ̇/λ:

    P0 = [G(λ − λ⁻⁵) + W λ⁻³ + 6η λ̇/λ² ] I.

The follower traction on the rim, (K_r P0)N = p_o(1 + u_R/R)/J0 N = (p_o/λ) N, and
6η λ̇/λ = 3η J̇0/J0 give, after multiplying by λ/K_r,

    G(J0 − J0⁻²) + W/J0 + 3η J̇0/J0 = p_o/K_r,

i.e. the equilibrium G(J0 − J0⁻²) + W/J0 = p_o/K_r and the Kelvin–Voigt creep law
3η J̇0/J0 = p_o/K_r − G(J0 − J0⁻²) − W/J0.  With a uniform source the species obey the
well-mixed ODEs ξ̇ = ξ(α(t) − δ_ξ − β_ξζ ζ), ζ̇ = ζ(−δ_ζ + β_ζξ ξ), and W, K_r follow them.
"""
from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from .. import kinetics
from ..homogeneous import creep_rate, homogeneous_J0

__all__ = ["homogeneous_curve"]


def homogeneous_curve(scene, t_eval, law=None, J_initial=1.0, rtol=1e-11, atol=1e-13):
    """ξ(t), ζ(t), J0(t) of the homogeneous (well-mixed) problem of a scene.

    Uses the scene's physics, uniform source amplitude α(t) = k_b (Q_L/Q) g(t) and its
    viscosity law η(tr C) (or ``law``); J0 from the creep ODE, or from the equilibrium when
    η ≡ 0.  ``scene.scene.model == "mechanics"`` holds the species fixed.  Radau, tight
    tolerances; the kernel's breakpoints are integrated across exactly.
    """
    from ..ligand import make_ligand
    from ..viscosity import make_law
    p = scene.parameters
    law = law or make_law(scene.viscosity)
    src = make_ligand(scene.ligand, p)
    G, po = p.shear_modulus, p.outer_pressure
    w_xi, w_zeta = p.couplings
    xi0, zeta0 = scene.initial.xi, scene.initial.zeta
    frozen = scene.scene.model == "mechanics"
    viscous = float(np.asarray(law.value(3.0))) > 0 or float(np.asarray(law.derivative(3.0))) > 0

    def species_rhs(t, xi, zeta):
        if frozen:
            return 0.0, 0.0
        dxi = kinetics.reaction_xi(xi, zeta, src.amplitude(t), p.decay_xi, p.inhibition_xi)
        dzeta = kinetics.reaction_zeta(xi, zeta, p.decay_zeta, p.activation_zeta) if p.include_zeta else 0.0
        return dxi, dzeta

    def rhs(t, y):
        xi, zeta, J = y
        dxi, dzeta = species_rhs(t, xi, zeta)
        if not viscous:
            return [dxi, dzeta, 0.0]
        Kr = kinetics.remodelling_jacobian(xi, zeta, p.density_ratio, xi0, zeta0)
        W = kinetics.thickening(xi, zeta, w_xi, w_zeta, xi0, zeta0)
        eta = float(np.asarray(law.value(2 * J + J ** -2)))
        return [dxi, dzeta, creep_rate(J, G, po, W, Kr, eta)]

    t_eval = np.asarray(t_eval, dtype=float)
    t_end = float(t_eval[-1])
    edges = sorted({0.0, t_end} | {b for b in src.kernel.breakpoints() if 0 < b < t_end})
    y = [xi0, zeta0, J_initial]
    out = np.empty((3, len(t_eval)))
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (t_eval >= a) & (t_eval <= b)
        res = solve_ivp(rhs, (a, b), y, method="Radau", rtol=rtol, atol=atol, t_eval=t_eval[sel],
                        dense_output=False)
        if not res.success:
            raise RuntimeError(res.message)
        out[:, sel] = res.y
        y = solve_ivp(rhs, (a, b), y, method="Radau", rtol=rtol, atol=atol).y[:, -1]
    if not viscous:
        for k in range(len(t_eval)):
            xi, zeta = out[0, k], out[1, k]
            Kr = kinetics.remodelling_jacobian(xi, zeta, p.density_ratio, xi0, zeta0)
            W = kinetics.thickening(xi, zeta, w_xi, w_zeta, xi0, zeta0)
            out[2, k] = homogeneous_J0(G, po, W, Kr)
    return {"t": t_eval, "xi": out[0], "zeta": out[1], "J0": out[2]}
