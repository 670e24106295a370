"""The membrane's constitutive law: the nominal stress P0, its tangent and the follower traction.

Model (model guide §2; internal units µm, s, MPa)::

    P0 = G (F0 − φ² F0⁻ᵀ) + W φ F0⁻ᵀ + 2 η(tr C) (D0 − (φ̇/φ) I) F0⁻ᵀ
    F0 = I + ∇u,  J0 = det F0,  φ = 1/J0,  L = Ḟ0 F0⁻¹,  D0 = sym L,  φ̇/φ = −tr L,
    tr C = |F0|² + φ²,   T_R = p_o (1 + u_R/R) / J0   (the follower traction on the rim)

Two implementations of P0 are kept on purpose, one per solver, and the tests
check that they agree (values and tangent):

* :func:`nominal_stress_and_tangent` — arrays of matrices (..., 2, 2), with the
  analytic tangent ∂P0/∂F0 the finite-volume Newton solver
  (:mod:`fipy_rafts.mechanics`) assembles;
* :func:`nominal_stress_components` (and its parts :func:`stress_parts`) — nested
  tuples of components in the layout ``grad_u[a, b, ...]``, complex-analytic, so
  that the monolithic baseline (:mod:`fipy_rafts.baseline`) differentiates it by
  complex step.  :func:`nominal_stress` is the same function on arrays of matrices.

:func:`follower_traction` is the one rim traction of both solvers, and
:func:`eta_of_trC` evaluates a viscosity law complex-step safe.
"""
from __future__ import annotations

import numpy as np

__all__ = ["nominal_stress", "nominal_stress_and_tangent", "nominal_stress_components", "stress_parts",
           "kinematics", "eta_of_trC", "follower_traction", "cofactor", "determinant"]


def cofactor(F):
    """Cofactor J F⁻ᵀ of 2×2 matrices (..., 2, 2)."""
    c = np.empty_like(F)
    c[..., 0, 0] = F[..., 1, 1]
    c[..., 0, 1] = -F[..., 1, 0]
    c[..., 1, 0] = -F[..., 0, 1]
    c[..., 1, 1] = F[..., 0, 0]
    return c


def determinant(F):
    """det F of 2×2 matrices (..., 2, 2)."""
    return F[..., 0, 0] * F[..., 1, 1] - F[..., 0, 1] * F[..., 1, 0]


_E = np.zeros((2, 2, 2, 2))          # unit matrices E_kl
for _k in range(2):
    for _l in range(2):
        _E[_k, _l, _k, _l] = 1.0
_DCOF = np.zeros((2, 2, 2, 2))       # ∂cof_ij/∂F_kl
_DCOF[0, 0, 1, 1] = 1.0
_DCOF[0, 1, 1, 0] = -1.0
_DCOF[1, 0, 0, 1] = -1.0
_DCOF[1, 1, 0, 0] = 1.0


def nominal_stress_and_tangent(F, G, W, law=None, F_old=None, dt=None, *, tangent=True):
    """P0(F), A = ∂P0_ij/∂F_kl (shape (..., 2, 2, 2, 2); None unless ``tangent``), η and tr C.

    Elastic part (c = cof F = J F⁻ᵀ)::

        P_e = G F − G J⁻³ c + W J⁻² c
        A_e = G δ_ik δ_jl + (3G J⁻⁴ − 2W J⁻³) c_ij c_kl + (W J⁻² − G J⁻³) ∂c_ij/∂F_kl

    Viscous part, P_v = 2η M F⁻ᵀ with L = Ḟ F⁻¹, M = sym L + (tr L) I,
    Ḟ = (F − F_old)/dt::

        ∂L/∂F_kl = (E_kl/dt − L E_kl) F⁻¹,   ∂F⁻ᵀ/∂F_kl = −F⁻ᵀ E_lk F⁻ᵀ
        ∂η/∂F_kl = η′(tr C) (2 F_kl − 2 J⁻³ c_kl)

    η is evaluated when a ``law`` is given, the viscous part when ``dt`` is given.
    """
    J = determinant(F)
    c = cofactor(F)
    Jb = J[..., None, None]
    Wb = np.asarray(W, dtype=float)[..., None, None]
    P = G * F + (-G * Jb ** -3 + Wb * Jb ** -2) * c
    A = None
    if tangent:
        a1 = (3 * G * Jb ** -4 - 2 * Wb * Jb ** -3)[..., None, None]
        a2 = (Wb * Jb ** -2 - G * Jb ** -3)[..., None, None]
        A = G * _E + a1 * c[..., :, :, None, None] * c[..., None, None, :, :] + a2 * _DCOF
    trC = np.einsum("...ij,...ij->...", F, F) + J ** -2
    eta = None
    if law is not None:
        eta = np.asarray(law.value(trC), dtype=float) * np.ones_like(J)
    if dt is not None:
        Finv = np.swapaxes(c, -1, -2) / Jb
        FinvT = c / Jb
        L = np.matmul((F - F_old) / dt, Finv)
        I2 = np.eye(2)
        M = 0.5 * (L + np.swapaxes(L, -1, -2)) + np.trace(L, axis1=-2, axis2=-1)[..., None, None] * I2
        MFt = np.matmul(M, FinvT)
        etab = eta[..., None, None]
        P = P + 2.0 * etab * MFt
        if tangent:
            A += _viscous_tangent(L, M, MFt, Finv, FinvT, eta, law.derivative(trC), 2.0 * F - 2.0 * Jb ** -3 * c,
                                  dt)
    return P, A, eta, trC


def _viscous_tangent(L, M, MFt, Finv, FinvT, eta, deta, dtrC, dt):
    """∂(2η M F⁻ᵀ)/∂F_kl, shape (..., 2, 2, 2, 2), for the formulas of :func:`nominal_stress_and_tangent`.

    With E_kl the unit matrices (last two axes k, l)::

        ∂L = (E_kl/dt − L E_kl) F⁻¹,   ∂M = sym ∂L + tr(∂L) I,   ∂F⁻ᵀ = −F⁻ᵀ E_lk F⁻ᵀ
        ∂P_v = 2η (∂M F⁻ᵀ + M ∂F⁻ᵀ) + 2 η′ (∂tr C/∂F_kl) M F⁻ᵀ
    """
    # products written out as broadcasts over the axes (..., i, j, k, l)
    # dL_ijkl = (δ_ik/dt − L_ik) Finv_lj
    dL = (np.eye(2) / dt - L)[..., :, None, :, None] * FinvT[..., None, :, None, :]
    dM = 0.5 * (dL + np.swapaxes(dL, -4, -3))
    tr = dL[..., 0, 0, :, :] + dL[..., 1, 1, :, :]
    dM[..., 0, 0, :, :] += tr
    dM[..., 1, 1, :, :] += tr
    # Σ_m dM_imkl FinvT_mj  −  (M F⁻ᵀ)_il FinvT_kj     (∂F⁻ᵀ_mj/∂F_kl = −FinvT_ml FinvT_kj)
    term = (dM[..., :, 0, None, :, :] * FinvT[..., 0, None, :, None, None]
            + dM[..., :, 1, None, :, :] * FinvT[..., 1, None, :, None, None]
            - MFt[..., :, None, None, :] * Finv[..., None, :, :, None])
    etab = np.asarray(eta)[..., None, None, None, None]
    return 2.0 * etab * term + 2.0 * np.asarray(deta)[..., None, None, None, None] * (
        MFt[..., :, :, None, None] * dtrC[..., None, None, :, :])


def eta_of_trC(law, trC):
    """η(tr C) of a viscosity law, complex-step safe.

    The laws work on real arrays; for a complex argument ``x + i h`` this
    returns ``η(x) + i h η'(x)``, which is all a complex-step derivative
    reads (exact to first order in ``h``)."""
    if np.iscomplexobj(trC):
        re = trC.real
        return np.asarray(law.value(re), dtype=float) + 1j * trC.imag * np.asarray(law.derivative(re))
    return np.asarray(law.value(trC), dtype=float)


def kinematics(grad_u, grad_u_rate=None):
    """F0, J0, F0⁻ᵀ, φ, tr C (and L = Ḟ0 F0⁻¹) from ``grad_u[a, b, ...] = ∂u_a/∂X_b``."""
    F11 = 1.0 + grad_u[0, 0]
    F12 = grad_u[0, 1]
    F21 = grad_u[1, 0]
    F22 = 1.0 + grad_u[1, 1]
    J = F11 * F22 - F12 * F21
    phi = 1.0 / J
    # F^{-1} = [[F22, -F12], [-F21, F11]] / J ; F^{-T}[a, b] = F^{-1}[b, a]
    Fi11, Fi12, Fi21, Fi22 = F22 * phi, -F12 * phi, -F21 * phi, F11 * phi
    trC = F11 ** 2 + F12 ** 2 + F21 ** 2 + F22 ** 2 + phi ** 2
    out = {"F": ((F11, F12), (F21, F22)), "J": J, "phi": phi, "trC": trC,
           "FinvT": ((Fi11, Fi21), (Fi12, Fi22))}
    if grad_u_rate is not None:
        d = grad_u_rate
        # L = Fdot F^{-1}
        L11 = d[0, 0] * Fi11 + d[0, 1] * Fi21
        L12 = d[0, 0] * Fi12 + d[0, 1] * Fi22
        L21 = d[1, 0] * Fi11 + d[1, 1] * Fi21
        L22 = d[1, 0] * Fi12 + d[1, 1] * Fi22
        out["L"] = ((L11, L12), (L21, L22))
    return out


def stress_parts(grad_u, grad_u_rate, eta, G):
    """The parts of P0 = A + W B: A = G(F0 − φ²F0⁻ᵀ) + 2η(D0 − (φ̇/φ) I) F0⁻ᵀ and B = φ F0⁻ᵀ
    (nested tuples [a][b]), and the kinematics.  ``eta`` is a callable of tr C (or None: no viscosity)."""
    k = kinematics(grad_u, grad_u_rate if eta is not None else None)
    F, FiT, phi = k["F"], k["FinvT"], k["phi"]
    A = [[G * (F[a][b] - phi ** 2 * FiT[a][b]) for b in range(2)] for a in range(2)]
    B = [[phi * FiT[a][b] for b in range(2)] for a in range(2)]
    if eta is not None:
        L = k["L"]
        e = eta(k["trC"])
        dil = -(L[0][0] + L[1][1])  # φ̇/φ
        V = [[0.5 * (L[a][b] + L[b][a]) - (dil if a == b else 0.0) for b in range(2)] for a in range(2)]
        for a in range(2):
            for b in range(2):
                A[a][b] = A[a][b] + 2.0 * e * (V[a][0] * FiT[0][b] + V[a][1] * FiT[1][b])
    return A, B, k


def nominal_stress_components(grad_u, grad_u_rate, W, eta, G):
    """P0 = G(F0 − φ²F0⁻ᵀ) + Wφ F0⁻ᵀ + 2η(D0 − (φ̇/φ) I) F0⁻ᵀ, as nested tuples P[a][b].

    ``eta`` is a callable of tr C (or None for no viscosity)."""
    A, B, k = stress_parts(grad_u, grad_u_rate, eta, G)
    return [[A[a][b] + W * B[a][b] for b in range(2)] for a in range(2)], k


def nominal_stress(F, G, W, eta=None, F_old=None, dt=None):
    """P0(F) on arrays of matrices (..., 2, 2): :func:`nominal_stress_components` in that layout.

    ``W`` and ``eta`` broadcast over ``...``; the viscous term, with the
    backward-Euler rate Ḟ = (F − F_old)/dt and ``eta`` already evaluated, is
    included when ``dt`` is not None."""
    F = np.asarray(F)
    grad_u = np.moveaxis(F - np.eye(2), (-2, -1), (0, 1))
    if dt is None:
        rate, eta_of = None, None
    else:
        rate = np.moveaxis((F - F_old) / dt, (-2, -1), (0, 1))
        eta_of = (lambda trC: eta)
    P, _ = nominal_stress_components(grad_u, rate, np.asarray(W), eta_of, G)
    return np.moveaxis(np.array([[P[0][0], P[0][1]], [P[1][0], P[1][1]]]) * np.ones(F.shape[:-2]),
                       (0, 1), (-2, -1))


def follower_traction(outer_pressure, radial_strain, J0):
    """T_R = p_o (1 + u_R/R) / J0: the outer pressure's nominal traction on the rim (``radial_strain`` = u_R/R)."""
    return outer_pressure * (1.0 + radial_strain) / J0
