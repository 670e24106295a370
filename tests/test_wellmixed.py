"""Well-mixed model: homogeneous balance against an independent root, creep ODE against solve_ivp."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from fipy_rafts.scene import scene_from_dict
from fipy_rafts.homogeneous import homogeneous_J0
from fipy_rafts.wellmixed import solve_well_mixed


def test_homogeneous_balance_reference_value():
    # model guide §9: E = 5 MPa, p_o = 0.8 MPa, W = 0 -> phi ~ 0.84
    J0 = homogeneous_J0(5 / 3, 0.8)
    assert 1 / J0 == pytest.approx(0.8416, abs=5e-4)


@pytest.mark.parametrize("E, p_o, W, Kr", [(5, 0.8, 0, 1), (2, 1.2, 1.0, 0.9), (13, 0.0, 3.0, 0.8),
                                           (2, 0.0, 3.0, 1.0)])
def test_homogeneous_balance_against_bracketed_root(E, p_o, W, Kr):
    G = E / 3
    h = lambda J: G * (J - J ** -2) + W / J - p_o / Kr
    ref = brentq(h, 0.05, 3.0, xtol=1e-15, rtol=1e-15)
    assert homogeneous_J0(G, p_o, W, Kr) == pytest.approx(ref, rel=1e-12)


def test_creep_matches_independent_ode():
    # step in p_o at t = 0 on a tough membrane (eta = 1e9 Pa s), no ligand
    scene = scene_from_dict({
        "scene": {"model": "well-mixed"},
        "parameters": {"coupling_scaling": "fixed"},
        "viscosity": {"law": "strain-sensitive", "eta0": "1e9 Pa*s", "tau": 2.0},
        "ligand": {"kernel": "none"},
        "time": {"end": "3000 s"},
    })
    t = np.linspace(0, 3000, 61)
    r = solve_well_mixed(scene, t)
    assert r.viscous
    G, p, eta0, tau = 5 / 3, 0.8, 1e3, 2.0
    P = scene.parameters

    def rhs(t, y):
        xi, zeta, J = y
        Kr = (1 + 0.35 * 0.11) / (1 + 0.35 * (xi + zeta))
        W = 5.25 * (xi - 0.1) + 2.25 * (zeta - 0.01)
        eta = eta0 * (1 + tau * (2 * J + J ** -2 - 3))
        return [xi * (-P.decay_xi - P.inhibition_xi * zeta), zeta * (-P.decay_zeta + P.activation_zeta * xi),
                J * (p / Kr - G * (J - J ** -2) - W / J) / (3 * eta)]

    ref = solve_ivp(rhs, (0, 3000), [0.1, 0.01, 1.0], method="LSODA", t_eval=t, rtol=1e-11, atol=1e-14)
    np.testing.assert_allclose(r.J0, ref.y[2], rtol=1e-8)
    np.testing.assert_allclose(r.xi, ref.y[0], rtol=1e-8)
    # creep: J0 rises monotonically from 1 towards the elastic state
    W_end = 5.25 * (r.xi[-1] - 0.1) + 2.25 * (r.zeta[-1] - 0.01)
    assert np.all(np.diff(r.J0) > 0) and r.J0[-1] < homogeneous_J0(G, p, W_end, r.Kr[-1])


def test_well_mixed_species_and_quasistatic_mechanics():
    scene = scene_from_dict({"scene": {"model": "well-mixed"}, "viscosity": {"law": "newtonian", "eta0": 0.0},
                             "parameters": {"coupling_scaling": "fixed"},
                             "time": {"end": "1200 s"}})
    r = solve_well_mixed(scene)
    assert not r.viscous
    # activation: xi peaks where its growth rate alpha(t) - delta_xi - beta zeta(t) changes sign; the
    # reference is an independent integration of the species ODEs (LSODA) and a root of that rate
    P = scene.parameters
    k_b = P.binding_rate * scene.ligand.amount_ratio

    def alpha(t):                                # Gamma kernel, shape 2, scale 200 s
        return k_b * t * np.exp(-t / 200.0) / 200.0 ** 2

    def rhs(t, y):
        xi, zeta = y
        return [xi * (alpha(t) - P.decay_xi - P.inhibition_xi * zeta),
                zeta * (-P.decay_zeta + P.activation_zeta * xi)]

    ref = solve_ivp(rhs, (0, 1200), [0.1, 0.01], method="LSODA", dense_output=True, rtol=1e-11, atol=1e-14)
    t_ref = brentq(lambda t: rhs(t, ref.sol(t))[0], 250.0, 1200.0, xtol=1e-9)
    t_peak = r.t[np.argmax(r.xi)]
    assert abs(t_peak - t_ref) <= 0.5 * (r.t[1] - r.t[0]), (t_peak, t_ref)     # on the 1 s output grid
    # quasi-static mechanics satisfies the balance pointwise
    P = scene.parameters
    W = 5.25 * (r.xi - 0.1) + 2.25 * (r.zeta - 0.01)
    res = P.shear_modulus * (r.J0 - r.J0 ** -2) + W / r.J0 - P.outer_pressure / r.Kr
    assert np.max(np.abs(res)) < 1e-12
