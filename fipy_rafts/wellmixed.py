"""The well-mixed (0D) model: the spatially uniform limit of the full model.

With uniform fractions, a uniform ligand source (ι ≡ 1) and u = 0 initially,
every flux vanishes and the membrane stays homogeneous, F0 = λ I.  Then
(model guide §9)

    ξ̇ = ξ (α(t) − δ_ξ − β_ξζ ζ),   α(t) = k_b (Q_L/Q) g(t)
    ζ̇ = ζ (−δ_ζ + β_ζξ ξ)

and, from ∇0·(K_r P0) = 0 with the follower traction T_R = p_o λ / J0 on the
rim (J0 = λ², φ = 1/J0, D0 − (φ̇/φ) I = 3 (λ̇/λ) I = (3/2) (J̇0/J0) I):

    G (J0 − J0⁻²) + W/J0 + 3 η J̇0/J0 = p_o / K_r,      W = Σ_i w_i (n_i − n_i⁰)

with η = η(tr C), tr C = 2 J0 + J0⁻².  Without viscosity (or when the
relaxation time η/(3G) is negligible) this is the algebraic balance solved by
:func:`~fipy_rafts.homogeneous.homogeneous_J0`; otherwise an ODE in J0 with J0(0) = 1 (u = 0).

The ODE system is integrated with scipy's ``Radau`` (stiff: the mechanical
relaxation time ranges from 1e-10 s to > 100 s) at tight tolerances, with the
kernel's breakpoints as integration boundaries.
"""
from __future__ import annotations

import dataclasses
import logging
import time as _time

import numpy as np
from scipy.integrate import solve_ivp

from .homogeneous import creep_rate, homogeneous_J0
from .kinetics import reaction_xi, reaction_zeta, remodelling_jacobian, thickening
from .ligand import make_ligand
from .viscosity import make_law

log = logging.getLogger(__name__)

__all__ = ["WellMixedResult", "solve_well_mixed"]


@dataclasses.dataclass
class WellMixedResult:
    """Time series of the 0D model (arrays over ``t``)."""
    t: np.ndarray
    xi: np.ndarray
    zeta: np.ndarray
    J0: np.ndarray
    phi: np.ndarray
    trC: np.ndarray
    eta: np.ndarray
    Kr: np.ndarray
    alpha: np.ndarray
    viscous: bool
    wall_time: float

    def columns(self) -> dict:
        return {k: getattr(self, k) for k in ("t", "xi", "zeta", "J0", "phi", "trC", "eta", "Kr", "alpha")}


def solve_well_mixed(scene, t_eval=None, *, rtol=1e-10, atol=1e-13, mechanics=None, law=None,
                     J_initial: float = 1.0) -> WellMixedResult:
    """Integrate the 0D model of ``scene`` over [0, scene.time.end] (or to the last of ``t_eval``).

    Parameters
    ----------
    scene : Scene
        ``scene.model = "mechanics"`` holds the species at their initial values (the membrane alone).
    t_eval : array, optional
        Output times (default: 1 s spacing, at most 20001 points); the integration ends at the last.
    mechanics : {"quasi-static", "viscous", None}
        None follows ``scene.solver.mechanics`` ("auto": viscous unless the
        relaxation time η/(3G) is below 1e-9 of the time span).
    law : ViscosityLaw, optional
        η(tr C) instead of the scene's law.
    J_initial : float
        J0 at t = 0 of the viscous creep (1: u = 0).
    """
    wall = _time.perf_counter()
    P = scene.parameters
    ic = scene.initial
    G, p_o = P.shear_modulus, P.outer_pressure
    law = law or make_law(scene.viscosity)
    source = make_ligand(scene.ligand, P)
    if t_eval is None:
        end = scene.time.end
        t_eval = np.linspace(0.0, end, int(min(end, 20000)) + 1)
    t_eval = np.asarray(t_eval, dtype=float)
    end = float(t_eval[-1])
    frozen = scene.scene.model == "mechanics"
    mode = mechanics or scene.solver.mechanics
    if mode == "auto":
        relax = law.reference / (3 * G)
        mode = "viscous" if relax > 1e-9 * end else "quasi-static"
        log.info("well-mixed: relaxation time %.3g s vs span %.3g s -> %s mechanics", relax, end, mode)
    viscous = mode == "viscous"
    if viscous and law.reference <= 0:
        raise ValueError("viscous mechanics needs a positive viscosity")
    zeta_on = P.include_zeta and not frozen

    def kr(xi, zeta):
        return remodelling_jacobian(xi, zeta, P.density_ratio, ic.xi, ic.zeta)

    def rhs(t, y):
        xi, zeta = y[0], y[1]
        a = source.amplitude(t)
        dxi = 0.0 if frozen else reaction_xi(xi, zeta, a, P.decay_xi, P.inhibition_xi)
        dzeta = reaction_zeta(xi, zeta, P.decay_zeta, P.activation_zeta) if zeta_on else 0.0
        if not viscous:
            return [dxi, dzeta]
        J = y[2]
        W = thickening(xi, zeta, *P.couplings, ic.xi, ic.zeta)
        eta = float(law.value(2 * J + J ** -2))
        return [dxi, dzeta, creep_rate(J, G, p_o, W, kr(xi, zeta), eta)]

    y0 = [ic.xi, ic.zeta] + ([J_initial] if viscous else [])
    # integrate piecewise between kernel breakpoints so the integrator never steps across a kink
    cuts = sorted({0.0, end, *[b for b in source.kernel.breakpoints() if 0 < b < end]})
    ts, ys = [], []
    y = np.array(y0, dtype=float)
    for a, b in zip(cuts[:-1], cuts[1:]):
        mask = (t_eval >= a) & ((t_eval < b) | ((b == end) & (t_eval <= b)))
        sol = solve_ivp(rhs, (a, b), y, method="Radau", t_eval=t_eval[mask], rtol=rtol,
                        atol=atol, dense_output=False)
        if not sol.success:
            raise RuntimeError(f"well-mixed integration failed at t in [{a}, {b}]: {sol.message}")
        ts.append(sol.t)
        ys.append(sol.y)
        y = sol.y[:, -1] if sol.y.shape[1] and sol.t[-1] == b else \
            solve_ivp(rhs, (a, b), y, method="Radau", rtol=rtol, atol=atol).y[:, -1]
    t = np.concatenate(ts)
    Y = np.concatenate(ys, axis=1)
    xi, zeta = Y[0], Y[1]
    Kr = kr(xi, zeta)
    W = thickening(xi, zeta, *P.couplings, ic.xi, ic.zeta)
    if viscous:
        J0 = Y[2]
    else:
        J0 = np.array([homogeneous_J0(G, p_o, w, k) for w, k in zip(W, Kr)])
    trC = 2 * J0 + J0 ** -2
    return WellMixedResult(t=t, xi=xi, zeta=zeta, J0=J0, phi=1 / J0, trC=trC, eta=law.value(trC), Kr=Kr,
                           alpha=source.amplitude(t), viscous=viscous,
                           wall_time=_time.perf_counter() - wall)
