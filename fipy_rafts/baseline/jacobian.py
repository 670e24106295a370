r"""Pointwise Jacobian of the bulk residual, block by block (the fast path of the assembly).

:func:`fipy_rafts.baseline.pointwise.bulk_residual` gives the coefficients ``Res[i, m](Z)`` at the
quadrature points; the Newton matrix needs ``D[i, m, j, l] = ∂Res[i, m]/∂Z[j, l]``.  A complex step
in every input component (:func:`fipy_rafts.baseline.assembly.linearize`, 16 of them) evaluates the
whole residual 16 times in complex arithmetic.  Here each block is differentiated with what it
depends on:

* momentum rows, :math:`K_r(\xi,\zeta)\,(A + W B)` with :math:`P_0 = A + W B`
  (:func:`~fipy_rafts.constitutive.stress_parts`): the derivatives in the four components of
  ∇u by complex step of A and B alone (the viscous term's rate :math:`a_0\nabla u + h` moves with
  ∇u); in ξ and ζ analytically, :math:`\partial_\xi (K_r P_0) = K_r' P_0 + K_r w_\xi B` (same for ζ).
* species rows, :math:`r = a_0 n + h - \Gamma(\xi, \zeta)`,
  :math:`s = M(n)\,Q`, :math:`Q = K_r\nabla\mu + \mu K_r' \nabla(\xi + \zeta)`:
  :math:`\partial_n r = a_0 - \partial_n\Gamma`, :math:`\partial_n s = M'(n) Q + M \partial_s Q`
  with :math:`\partial_s Q = K_r'\nabla\mu + \mu K_r''\nabla(\xi + \zeta)` (the same in ξ and ζ, as
  K_r depends on ξ + ζ), :math:`\partial_\mu s = M K_r'\nabla(\xi+\zeta)`,
  :math:`\partial_{\nabla\mu} s = M K_r`, :math:`\partial_{\nabla\xi} s = \partial_{\nabla\zeta} s = M\mu K_r'`.
* μ rows, :math:`r = \mu + w(\varphi - 1) - f'(n)`, :math:`s = -\gamma\nabla n`:
  :math:`\partial_\mu r = 1`, :math:`\partial_n r = -f''(n)`, :math:`\partial_{\nabla u} r = w\,\partial\varphi/\partial\nabla u`
  (from the same complex step), :math:`\partial_{\nabla n} s = -\gamma`.

For given species (the mechanics-only system) on P1 elements, :func:`integrated_stress` integrates
the momentum coefficients per element first (∇u is constant there, K_r and W are not), so the
stress and its complex step are evaluated once per element.

The scalar model functions' own derivatives (Γ in ξ and ζ, M′, K_r″) come from complex steps of
the model functions themselves (:mod:`fipy_rafts.kinetics`), so no formula of the model is written
twice; ``tests/test_baseline.py`` checks the whole D against the complex step of
:func:`~fipy_rafts.baseline.pointwise.bulk_residual` in all inputs.
"""
from __future__ import annotations

import numpy as np

from .. import kinetics
from ..double_well import double_well_curvature
from ..constitutive import eta_of_trC, stress_parts
from .pointwise import MU_XI, MU_ZETA, N_FIELDS, XI, ZETA, bulk_residual, mobility

__all__ = ["bulk_jacobian", "integrated_stress", "COMPLEX_STEP", "GRADIENT_COMPONENTS"]

COMPLEX_STEP = 1e-30

#: the four components (j, l) of ∇u, in the order of the complex steps
GRADIENT_COMPONENTS = ((0, 1), (0, 2), (1, 1), (1, 2))


def _derivative(func, x, h=COMPLEX_STEP):
    """d func/dx at real x by one complex step (func complex-analytic)."""
    return np.asarray(func(x + 1j * h)).imag / h


def bulk_jacobian(Z, a0, hist, alpha, prm, body_force=None, mechanics_only=False, uniform_gradient=False,
                  h=COMPLEX_STEP):
    """Bulk coefficients and their exact pointwise Jacobian (module docstring).

    Parameters
    ----------
    Z, hist : real arrays (6, 3, ...)
        Values/gradients of the fields at the points and the BDF history part of the rates.
    alpha : array broadcastable to ``Z[0, 0]``
    prm : PointParameters
    body_force : array (2, ...) or None
    mechanics_only : bool
        Only the momentum rows and their ∇u columns (the species are given).
    uniform_gradient : bool
        ∇u and its history are the same at every point of an element (P1: the last axis holds an
        element's points): A, B and φ are then evaluated once per element.

    Returns
    -------
    Res : (nf, 3, ...) with nf = 6 (2 with ``mechanics_only``), :func:`bulk_residual`'s values
    D : (nf, 3, nf, 3, ...), ``D[i, m, j, l] = ∂Res[i, m]/∂Z[j, l]``; a transposed view of a
        C-contiguous array of shape (..., 3, 3, nf, nf) (indices ``[..., m, l, i, j]``)
    """
    nf = 2 if mechanics_only else N_FIELDS
    shape = Z.shape[2:]
    Res = bulk_residual(Z, a0, hist, alpha, prm, body_force)[:nf]
    # D is a view of an array laid out (..., m, l, i, j), the layout element_matrices contracts
    s = len(shape)
    D = np.zeros(shape + (3, 3, nf, nf)).transpose((s + 2, s, s + 3, s + 1) + tuple(range(s)))
    xi, zeta = Z[XI, 0], Z[ZETA, 0]
    ratio, xi0, zeta0 = prm.density_ratio, prm.xi0, prm.zeta0
    Kr = kinetics.remodelling_jacobian(xi, zeta, ratio, xi0, zeta0)
    dKr = kinetics.remodelling_jacobian_derivative(xi, zeta, ratio, xi0, zeta0)
    W = kinetics.thickening(xi, zeta, prm.w_xi, prm.w_zeta, xi0, zeta0)
    # A, B and φ with a complex step in each component of ∇u (axis 2 of g)
    points = slice(0, 1) if uniform_gradient else slice(None)
    grad_u, grad_hist = Z[0:2, 1:3, ..., points], hist[0:2, 1:3, ..., points]
    g = np.empty((2, 2, len(GRADIENT_COMPONENTS)) + grad_u.shape[2:], dtype=complex)
    g[...] = grad_u[:, :, None]
    for k, (j, l) in enumerate(GRADIENT_COMPONENTS):
        g[j, l - 1, k] += 1j * h
    A, B, kin = stress_parts(g, a0 * g + grad_hist[:, :, None], lambda trC: eta_of_trC(prm.law, trC),
                             prm.shear_modulus)
    for a in range(2):
        for b in range(2):
            for k, (j, l) in enumerate(GRADIENT_COMPONENTS):
                D[a, 1 + b, j, l] = Kr * (A[a][b][k].imag + W * B[a][b][k].imag) / h
    if mechanics_only:
        return Res, D
    for a in range(2):
        for b in range(2):
            P, Bab = A[a][b][0].real + W * B[a][b][0].real, B[a][b][0].real
            D[a, 1 + b, XI, 0] = dKr * P + Kr * prm.w_xi * Bab
            D[a, 1 + b, ZETA, 0] = dKr * P + Kr * prm.w_zeta * Bab
    dphi = [kin["phi"][k].imag / h for k in range(len(GRADIENT_COMPONENTS))]
    # species rows
    if prm.frozen_species:
        D[XI, 0, XI, 0] = a0
        D[ZETA, 0, ZETA, 0] = a0
    else:
        d2Kr = _derivative(lambda x: kinetics.remodelling_jacobian_derivative(x, zeta, ratio, xi0, zeta0), xi, h)
        grad_s = Z[XI, 1:3] + Z[ZETA, 1:3]
        species = [(XI, MU_XI, prm.mobility_xi,
                    lambda x, z: kinetics.reaction_xi(x, z, alpha, prm.decay_xi, prm.inhibition_xi))]
        if prm.include_zeta:
            species.append((ZETA, MU_ZETA, prm.mobility_zeta,
                            lambda x, z: kinetics.reaction_zeta(x, z, prm.decay_zeta, prm.activation_zeta)))
        else:
            D[ZETA, 0, ZETA, 0] = a0
        for n_i, mu_i, coefficient, reaction in species:
            n, mu, grad_mu = Z[n_i, 0], Z[mu_i, 0], Z[mu_i, 1:3]
            D[n_i, 0, XI, 0] = -_derivative(lambda x: reaction(x, zeta), xi, h)
            D[n_i, 0, ZETA, 0] = -_derivative(lambda z: reaction(xi, z), zeta, h)
            D[n_i, 0, n_i, 0] += a0
            mob = mobility(n, coefficient, prm.degenerate_mobility)
            dmob = _derivative(lambda x: mobility(x, coefficient, prm.degenerate_mobility), n, h)
            Q = Kr * grad_mu + mu * dKr * grad_s
            dQ = dKr * grad_mu + mu * d2Kr * grad_s
            D[n_i, 1:3, XI, 0] = mob * dQ
            D[n_i, 1:3, ZETA, 0] = mob * dQ
            D[n_i, 1:3, n_i, 0] += dmob * Q
            D[n_i, 1:3, mu_i, 0] = mob * dKr * grad_s
            for c in (1, 2):
                D[n_i, c, mu_i, c] = mob * Kr
                D[n_i, c, XI, c] = mob * mu * dKr
                D[n_i, c, ZETA, c] = mob * mu * dKr
    # chemical-potential rows
    for mu_i, n_i, w in ((MU_XI, XI, prm.w_xi), (MU_ZETA, ZETA, prm.w_zeta)):
        D[mu_i, 0, mu_i, 0] = 1.0
        D[mu_i, 0, n_i, 0] = -double_well_curvature(Z[n_i, 0], prm.epsilon)
        for k, (j, l) in enumerate(GRADIENT_COMPONENTS):
            D[mu_i, 0, j, l] = w * dphi[k]
        for c in (1, 2):
            D[mu_i, c, n_i, c] = -prm.gamma
    return Res, D


def integrated_stress(grad_u, grad_hist, a0, xi, zeta, dx, prm, h=COMPLEX_STEP):
    """Element integrals of the momentum coefficients and of their ∇u derivatives, for elements on
    which ∇u is constant (P1) and only K_r and W vary between the points.

    With P0 = A + W B (:func:`~fipy_rafts.constitutive.stress_parts`, per element),
    ∫ K_r P0 dA = k1 A + kW B and ∫ K_r ∂P0/∂∇u dA = k1 ∂A/∂∇u + kW ∂B/∂∇u with the moments
    k1 = Σ_q dx K_r, kW = Σ_q dx K_r W: the momentum residual and Jacobian of the given-species
    (mechanics-only) system are these times the constant test and trial gradients.

    Parameters
    ----------
    grad_u, grad_hist : (n, 2, 2) ∇u of the elements and the history part of its BDF rate
    xi, zeta, dx : (n, q) species values and quadrature weights at the points

    Returns
    -------
    S : (n, 2, 2), ``S[e, a, b] = ∫_e K_r P0[a][b] dA``
    dS : (n, 2, 2, 2, 2), ``dS[e, a, b, j, l] = ∂S[e, a, b]/∂(∇u)[j, l]``
    """
    Kr = kinetics.remodelling_jacobian(xi, zeta, prm.density_ratio, prm.xi0, prm.zeta0)
    W = kinetics.thickening(xi, zeta, prm.w_xi, prm.w_zeta, prm.xi0, prm.zeta0)
    k1, kW = np.sum(dx * Kr, axis=1), np.sum(dx * Kr * W, axis=1)
    n = grad_u.shape[0]
    g = np.empty((2, 2, len(GRADIENT_COMPONENTS), n), dtype=complex)
    g[...] = np.moveaxis(grad_u, 0, -1)[:, :, None]
    for k, (j, l) in enumerate(GRADIENT_COMPONENTS):
        g[j, l - 1, k] += 1j * h
    A, B, _ = stress_parts(g, a0 * g + np.moveaxis(grad_hist, 0, -1)[:, :, None],
                           lambda trC: eta_of_trC(prm.law, trC), prm.shear_modulus)
    A, B = np.array(A), np.array(B)                                # (2, 2, 4, n)
    S = np.moveaxis(k1 * A[:, :, 0].real + kW * B[:, :, 0].real, -1, 0)
    dS = np.moveaxis((k1 * A.imag + kW * B.imag) / h, -1, 0)   # (n, 2, 2, 4): the steps (j, l) in order
    return S, dS.reshape(n, 2, 2, 2, 2)
