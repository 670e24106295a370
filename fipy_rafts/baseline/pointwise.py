"""Pointwise residuals of the monolithic baseline (written once, differentiated by complex step).

Every weak form of the baseline has the shape

.. math::

    R_{a,i} = \\int_\\Omega \\big( r_i(Z)\\,\\phi_a + s_{i,k}(Z)\\,\\partial_k \\phi_a \\big)\\,dA
              + \\oint_{\\partial\\Omega} r^{\\Gamma}_i(Z)\\,\\phi_a\\,ds

with test function :math:`\\phi_a` (P1 hat of node *a*) in the row of field *i*,
and :math:`Z` the values and reference gradients of the six fields at a
quadrature point.  The functions here return, for arrays ``Z[i, m, ...]``
(``i`` the field, ``m = 0`` the value, ``m = 1, 2`` the gradient
components), the coefficients ``Res[i, 0] = r_i`` and
``Res[i, 1:3] = s_i``.  They use only complex-analytic arithmetic, so
that :func:`fipy_rafts.baseline.assembly.linearize` gets the exact pointwise
Jacobian from one complex-step evaluation per input component.

Fields (index ``i``)::

    0, 1   u1, u2        displacement (µm)
    2, 3   ξ, μ_ξ        GPCR fraction and its chemical potential (MPa)
    4, 5   ζ, μ_ζ        MRP fraction and its chemical potential (MPa)

Bulk equations (total Lagrangian, reference disk; rates from BDF, ``Ż = a0 Z + hist``)

* momentum, rows u_a:  :math:`s_{a,b} = K_r P_{0,ab}`,  :math:`r_a = -b_a` (manufactured body force only),
  with :math:`F_0 = I + \\nabla u`, :math:`J_0 = \\det F_0`, :math:`\\varphi = 1/J_0`,
  :math:`\\operatorname{tr} C = |F_0|^2 + \\varphi^2`, :math:`L = \\dot F_0 F_0^{-1}`,
  :math:`D_0 = \\operatorname{sym} L`, :math:`\\dot\\varphi/\\varphi = -\\operatorname{tr} L`,

  .. math::

      P_0 = G(F_0 - \\varphi^2 F_0^{-T}) + W\\varphi F_0^{-T}
            + 2\\eta(\\operatorname{tr} C)\\,(D_0 - (\\dot\\varphi/\\varphi) I) F_0^{-T},
      \\qquad W = \\textstyle\\sum_i w_i (n_i - n_i^0).

* species *n* (rows ξ, ζ), mixed P1–P1 with :math:`\\mu` (not :math:`K_r\\mu`) as unknown:
  :math:`r = \\dot n - \\Gamma`,  :math:`s = M(n)\\,\\nabla(K_r\\mu) = M (K_r\\nabla\\mu + \\mu K_r'(\\nabla\\xi + \\nabla\\zeta))`
  (the no-flux rim condition is natural);  :math:`M = L` or :math:`L n(1-n)`.
* chemical potential (rows μ): :math:`r = \\mu + w(\\varphi - 1) - f'(n)`, :math:`s = -\\gamma\\nabla n`
  (weak form of :math:`\\mu = -w(\\varphi-1) + f'(n) - \\gamma\\nabla^2 n` with :math:`\\nabla n\\cdot N = 0`).

Rim (follower traction, rows u_a):  :math:`r^{\\Gamma}_a = -T_R N_a - g_a`,
:math:`T_R = p_o (1 + u\\cdot X/|X|^2)/J_0`, where :math:`u\\cdot X/|X|^2` is
:math:`u_R/R` on the exact circle and stays exact for homogeneous states on the
polygonal Gmsh rim; :math:`N` is the facet normal and :math:`J_0` the
determinant of the full :math:`F_0` at the rim point, from the gradient the
solver supplies in ``Z`` (a patch-recovered, second-order gradient by default,
or the adjacent triangle's constant P1 gradient);
:math:`g` a manufactured extra traction (verification only).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .. import kinetics
from ..constitutive import eta_of_trC, follower_traction, nominal_stress_components
from ..double_well import double_well_derivative

__all__ = ["U1", "U2", "XI", "MU_XI", "ZETA", "MU_ZETA", "N_FIELDS", "FIELD_NAMES", "PointParameters",
           "bulk_residual", "rim_residual", "BULK_INPUTS",
           "RIM_INPUTS"]

U1, U2, XI, MU_XI, ZETA, MU_ZETA = range(6)
N_FIELDS = 6
FIELD_NAMES = ("u1", "u2", "xi", "mu_xi", "zeta", "mu_zeta")


@dataclasses.dataclass(frozen=True)
class PointParameters:
    """Physical parameters the pointwise residuals need (internal units µm, s, MPa).

    Build with :meth:`from_scene`; ``law`` is a :class:`fipy_rafts.viscosity.ViscosityLaw`.
    ``frozen_species`` replaces the species rows by ``ṅ = 0`` (the scene model
    ``"mechanics"``: given species, mechanics solved).
    """
    shear_modulus: float
    w_xi: float
    w_zeta: float
    epsilon: float
    gamma: float
    mobility_xi: float
    mobility_zeta: float
    degenerate_mobility: bool
    decay_xi: float
    decay_zeta: float
    inhibition_xi: float
    activation_zeta: float
    density_ratio: float
    xi0: float
    zeta0: float
    outer_pressure: float
    law: object
    include_zeta: bool = True
    frozen_species: bool = False

    @classmethod
    def from_scene(cls, scene, law=None):
        from ..viscosity import make_law
        p = scene.parameters
        w_xi, w_zeta = p.couplings
        model = scene.scene.model
        if model not in ("full", "mechanics"):
            raise ValueError(f"scene.model = {model!r}: the monolithic baseline solves 'full' or "
                             "'mechanics' (given species)")
        return cls(shear_modulus=p.shear_modulus, w_xi=w_xi, w_zeta=w_zeta, epsilon=p.epsilon,
                   gamma=p.gamma, mobility_xi=p.mobility_xi, mobility_zeta=p.mobility_zeta,
                   degenerate_mobility=p.mobility_law == "degenerate", decay_xi=p.decay_xi,
                   decay_zeta=p.decay_zeta, inhibition_xi=p.inhibition_xi,
                   activation_zeta=p.activation_zeta, density_ratio=p.density_ratio,
                   xi0=scene.initial.xi, zeta0=scene.initial.zeta, outer_pressure=p.outer_pressure,
                   law=law if law is not None else make_law(scene.viscosity),
                   include_zeta=p.include_zeta, frozen_species=model == "mechanics")


def mobility(n, coefficient, degenerate):
    """M(n) = L (constant) or L n (1 − n) (degenerate)."""
    return coefficient * (n * (1 - n) if degenerate else 1.0)


#: the components of Z the bulk residual depends on (u enters through its gradient only)
BULK_INPUTS = [(j, m) for j in range(N_FIELDS) for m in range(3) if not (j in (0, 1) and m == 0)]
#: the rim residual depends on u and its gradient only
RIM_INPUTS = [(j, m) for j in (0, 1) for m in range(3)]


def bulk_residual(Z, a0, hist, alpha, prm: PointParameters, body_force=None):
    """Bulk coefficients ``Res[i, m]`` (see the module docstring).

    Parameters
    ----------
    Z, rate : complex or real arrays (..., 6, 3)
        Values/gradients of the fields and of their BDF time derivatives.
    alpha : array broadcastable to ``Z[0, 0]``
        Ligand source α_ξ at the points.
    prm : PointParameters
    body_force : array (2, ...) or None
        Manufactured body force b (verification).
    """
    dtype = np.result_type(Z, float)
    Res = np.zeros(Z.shape, dtype=dtype)
    xi, zeta = Z[XI, 0], Z[ZETA, 0]
    mu_xi, mu_zeta = Z[MU_XI, 0], Z[MU_ZETA, 0]
    Kr = kinetics.remodelling_jacobian(xi, zeta, prm.density_ratio, prm.xi0, prm.zeta0)
    W = kinetics.thickening(xi, zeta, prm.w_xi, prm.w_zeta, prm.xi0, prm.zeta0)
    grad_u = Z[0:2, 1:3]
    grad_u_rate = a0 * grad_u + hist[0:2, 1:3]
    xi_rate = a0 * xi + hist[XI, 0]
    zeta_rate = a0 * zeta + hist[ZETA, 0]
    eta = (lambda trC: eta_of_trC(prm.law, trC))
    P, k = nominal_stress_components(grad_u, grad_u_rate, W, eta, prm.shear_modulus)
    for a in range(2):
        for b in range(2):
            Res[a, 1 + b] = Kr * P[a][b]
    if body_force is not None:
        Res[0, 0] = -body_force[0]
        Res[1, 0] = -body_force[1]
    phi = k["phi"]
    if prm.frozen_species:
        Res[XI, 0] = xi_rate
        Res[ZETA, 0] = zeta_rate
    else:
        dKr = kinetics.remodelling_jacobian_derivative(xi, zeta, prm.density_ratio, prm.xi0, prm.zeta0)
        grad_Kr = dKr * (Z[XI, 1:3] + Z[ZETA, 1:3])
        mob_xi = mobility(xi, prm.mobility_xi, prm.degenerate_mobility)
        Res[XI, 0] = xi_rate - kinetics.reaction_xi(xi, zeta, alpha, prm.decay_xi,
                                                                   prm.inhibition_xi)
        Res[XI, 1:3] = mob_xi * (Kr * Z[MU_XI, 1:3] + mu_xi * grad_Kr)
        if prm.include_zeta:
            mob_zeta = mobility(zeta, prm.mobility_zeta, prm.degenerate_mobility)
            Res[ZETA, 0] = zeta_rate - kinetics.reaction_zeta(xi, zeta, prm.decay_zeta,
                                                                             prm.activation_zeta)
            Res[ZETA, 1:3] = mob_zeta * (Kr * Z[MU_ZETA, 1:3] + mu_zeta * grad_Kr)
        else:
            Res[ZETA, 0] = zeta_rate
    Res[MU_XI, 0] = mu_xi + prm.w_xi * (phi - 1.0) - double_well_derivative(xi, prm.epsilon)
    Res[MU_XI, 1:3] = -prm.gamma * Z[XI, 1:3]
    Res[MU_ZETA, 0] = mu_zeta + prm.w_zeta * (phi - 1.0) - double_well_derivative(zeta,
                                                                                                 prm.epsilon)
    Res[MU_ZETA, 1:3] = -prm.gamma * Z[ZETA, 1:3]
    return Res


def rim_residual(Z, X, N, outer_pressure, extra_traction=None):
    """Rim coefficients: ``Res[a, 0] = −T_R N_a − g_a`` for a = u1, u2, zero elsewhere.

    ``X`` (2, ...) reference points, ``N`` (2, ...) facet normals;
    ``T_R = p_o (1 + u·X/|X|²) / J0``."""
    dtype = np.result_type(Z, float)
    Res = np.zeros(Z.shape, dtype=dtype)
    u1, u2 = Z[U1, 0], Z[U2, 0]
    g = Z[0:2, 1:3]
    J = (1.0 + g[0, 0]) * (1.0 + g[1, 1]) - g[0, 1] * g[1, 0]
    r2 = X[0] ** 2 + X[1] ** 2
    TR = follower_traction(outer_pressure, (u1 * X[0] + u2 * X[1]) / r2, J)
    Res[U1, 0] = -TR * N[0]
    Res[U2, 0] = -TR * N[1]
    if extra_traction is not None:
        Res[U1, 0] -= extra_traction[0]
        Res[U2, 0] -= extra_traction[1]
    return Res
