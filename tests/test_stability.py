"""Dispersion relation against hand-computed eigenvalues; literal flagged, consistent rest state."""
import numpy as np
import pytest
from scipy.optimize import brentq, minimize_scalar

from fipy_rafts.scene import scene_from_dict
from fipy_rafts.stability import analyze_scene, growth_rate


def hand_growth_rate(k, *, xi, zeta=0.01, E=5.0, p_o=0.8, eta=1e-4, morphotaxis=True):
    """The fastest growth rate at wavenumber k, written out for the default parameters (w = 5.25, 2.25 MPa,
    eps = 0.05 /MPa, gamma = 0.1 MPa um^2, L = 70, rho_P/rho_L = 1.35, reference fractions 0.1, 0.01):
    s = lambda_max(M(s, k)) with G -> G + eta s, solved by brentq; the thinning by p_o enters mu0."""
    G, w, n, r1 = E / 3, np.array([5.25, 2.25]), np.array([xi, zeta]), 0.35
    J = max(r.real for r in np.roots([G, -p_o, 0.0, -G]) if abs(r.imag) < 1e-12 and r.real > 0)
    mu0 = n * (1 - n) * (1 - 2 * n) / 0.1 - w * (1 / J - 1)
    kr = (1 + r1 * 0.11) / (1 + r1 * (xi + zeta))
    dkr = -r1 * (1 + r1 * 0.11) / (1 + r1 * (xi + zeta)) ** 2 if morphotaxis else 0.0

    def lam(s):
        A = np.diag((1 - 6 * n + 6 * n ** 2) / 0.1) - np.outer(w, w) / (4 * (G + eta * s))
        return np.max(np.linalg.eigvals(-k ** 2 * 70.0 * (kr * (A + 0.1 * k ** 2 * np.eye(2))
                                                             + mu0[:, None] * dkr)).real)

    return lam(0.0) if lam(0.0) <= 0 else brentq(lambda s: lam(s) - s, 1e-12, lam(0.0), xtol=1e-14, rtol=1e-14)


def hand_fastest(k_range, **kw):
    """(k*, s*) maximising :func:`hand_growth_rate` over ``k_range`` (bounded scalar search)."""
    res = minimize_scalar(lambda k: -hand_growth_rate(k, **kw), bounds=k_range, method="bounded",
                          options={"xatol": 1e-12})
    return res.x, -res.fun


def hand_matrix(E, w, eps, gam, L, n, k, kr=1.0):
    G = E / 3
    fpp = (1 - 6 * n + 6 * n ** 2) / (2 * eps)
    A = np.diag(fpp) - np.outer(w, w) / (4 * G)
    return -k ** 2 * L * kr * (A + gam * k ** 2 * np.eye(2))


@pytest.mark.parametrize("E, xi, k", [(5.0, 0.1, 1.0), (5.0, 0.4, 6.0), (13.0, 0.3, 3.0)])
def test_model_relation_matches_hand_eigenvalues(E, xi, k):
    # model guide §6 relation (no grad K_r flux), no viscosity, K_r = 1 (density ratio 1)
    s = scene_from_dict({"parameters": {"young_modulus": E, "coupling_scaling": "fixed", "density_ratio": 1.0}})
    M = hand_matrix(E, np.array([5.25, 2.25]), 0.05, 0.1, 70.0, np.array([xi, 0.01]), k)
    ref = np.max(np.linalg.eigvals(M).real)
    got = growth_rate(s.parameters, xi, 0.01, [k], xi0=0.1, zeta0=0.01, morphotaxis=False)[0]
    assert got == pytest.approx(ref, rel=1e-12)


def test_full_relation_hand_value_with_remodelling_flux():
    # second parameter set: E = 5 MPa, p_o = 0, with K_r(xi, zeta) and the grad K_r flux
    s = scene_from_dict({"parameters": {"outer_pressure": 0.0, "coupling_scaling": "fixed"}})
    P = s.parameters
    xi, zeta, k = 0.3, 0.01, 2.0
    r1 = 0.35
    kr = (1 + r1 * 0.11) / (1 + r1 * (xi + zeta))
    dkr = -r1 * (1 + r1 * 0.11) / (1 + r1 * (xi + zeta)) ** 2
    G = 5 / 3
    W = 5.25 * (xi - 0.1)
    # homogeneous J0 with p_o = 0: G (J^3 - 1) + W J = 0
    J = np.real([r for r in np.roots([G, 0, W, -G]) if abs(r.imag) < 1e-12 and r.real > 0][0])
    n = np.array([xi, zeta])
    w = np.array([5.25, 2.25])
    mu0 = n * (1 - n) * (1 - 2 * n) / 0.1 - w * (1 / J - 1)
    A = np.diag((1 - 6 * n + 6 * n ** 2) / 0.1) - np.outer(w, w) / (4 * G)
    M = -k ** 2 * 70.0 * (kr * (A + 0.1 * k ** 2 * np.eye(2)) + mu0[:, None] * dkr)
    ref = np.max(np.linalg.eigvals(M).real)
    got = growth_rate(P, xi, zeta, [k], xi0=0.1, zeta0=0.01)[0]
    assert got == pytest.approx(ref, rel=1e-10)


def test_viscosity_slows_growth_consistently():
    s = scene_from_dict({})
    P = s.parameters
    k = 6.0
    s_el = growth_rate(P, 0.4, 0.01, [k], xi0=0.1, zeta0=0.01)[0]
    eta = 1.0  # MPa s: eta s >> G
    s_v = growth_rate(P, 0.4, 0.01, [k], xi0=0.1, zeta0=0.01, viscosity=eta)[0]
    assert 0 < s_v < s_el
    # self-consistency: s_v is the elastic rate with G -> G + eta s_v
    from fipy_rafts.stability import _lambda_max, growth_matrix
    M = growth_matrix(P, 0.4, 0.01, np.array([k]), xi0=0.1, zeta0=0.01, effective_shear=P.shear_modulus + eta * s_v)
    assert _lambda_max(M)[0] == pytest.approx(s_v, rel=1e-9)


def test_consistent_rest_state_stable_by_model_relation_and_literal_flagged():
    cons = analyze_scene(scene_from_dict({"parameters": {"coupling_reference_modulus": "5 MPa"}}),
                         xi_values=[0.1, 0.5], morphotaxis=False)
    assert cons["rest"]["stable"]
    assert not cons["scan"][1]["stable"]
    # xi = 0.5 inside the spinodal: the wavelength of the self-consistent viscous relation written out here
    # (1.0101 um; without viscosity the closed form 2 pi (2 gamma / -a_min)^(1/2) gives 0.92 um)
    k_star, _ = hand_fastest((0.5, 20.0), xi=0.5, morphotaxis=False)
    assert cons["scan"][1]["fastest_wavelength_um"] == pytest.approx(2 * np.pi / k_star, rel=1e-6)
    lit = analyze_scene(scene_from_dict({"parameters": {"set": "literal"}}), xi_values=[0.1])
    assert not lit["rest"]["stable"]
    assert not lit["rest"]["resolved"]
    assert any("MESH CANNOT RESOLVE" in w for w in lit["warnings"])
    assert lit["rest"]["fastest_wavelength_um"] < 0.01


def test_full_relation_rest_state_finding():
    # With the grad K_r flux and the outer pressure's thinning in mu0, the paper's table
    # (couplings at E = 5 MPa) makes the rest state long-wave unstable; weaker coupling
    # (table values at E = 7 MPa) restores stability. The growth rate against the relation written out here.
    base = analyze_scene(scene_from_dict({"parameters": {"coupling_reference_modulus": "5 MPa"}}), xi_values=[0.1])
    assert not base["rest"]["stable"]
    k_star, s_star = hand_fastest((0.01, 10.0), xi=0.1)           # 49.5106 /s at k = 1.6308 /um
    assert base["rest"]["growth_rate_per_s"] == pytest.approx(s_star, rel=1e-9)
    assert base["rest"]["fastest_wavenumber_per_um"] == pytest.approx(k_star, rel=1e-6)
    weak = analyze_scene(scene_from_dict({"parameters": {"coupling_reference_modulus": "7 MPa"}}), xi_values=[0.1])
    assert weak["rest"]["stable"]
    # the default reference modulus (10 MPa) keeps the rest state stable over the paper's E range
    for E in (2, 5, 13):
        r = analyze_scene(scene_from_dict({"parameters": {"young_modulus": E}}), xi_values=[0.1])
        assert r["rest"]["stable"], E
    stiff = analyze_scene(scene_from_dict({"parameters": {"young_modulus": 13, "coupling_reference_modulus": 8.4}}),
                          xi_values=[0.1])
    assert not stiff["rest"]["stable"]  # the margin: 8.43 MPa is the smallest stable reference at E = 13


def test_closed_form_largest_real_part_matches_lapack():
    """The 2×2 closed form of the growth rate's eigenvalue against numpy's eigvals, real and complex
    pairs, of either sign, including the scales of the growth matrix (1e-8 .. 1e2 /s)."""
    from fipy_rafts.stability import _lambda_max
    rng = np.random.default_rng(3)
    M = rng.normal(size=(4000, 2, 2)) * 10.0 ** rng.uniform(-8, 2, size=(4000, 1, 1))
    expected = np.max(np.real(np.linalg.eigvals(M)), axis=-1)
    scale = np.max(np.abs(M), axis=(-1, -2))
    assert np.any(np.iscomplex(np.linalg.eigvals(M)))
    np.testing.assert_allclose(_lambda_max(M) / scale, expected / scale, rtol=0, atol=1e-12)


def test_linear_cells_match_the_brute_force_rule():
    """A cell is linear when its own gradient is small and no steep cell lies within its fastest
    wavelength: the bounded tree search gives the same mask as all pairwise distances."""
    from fipy_rafts.stability import GrowthRateLimit, LINEAR_GRADIENT_LIMIT
    scene = scene_from_dict({"scene": {"name": "t"}})
    rng = np.random.default_rng(7)
    centers = rng.uniform(-6, 6, size=(1500, 2))
    xi = rng.uniform(0.2, 0.5, size=1500)          # unstable states: fastest wavelengths 1.2-2.7 um
    zeta = rng.uniform(0.3, 0.5, size=1500)
    grad = np.where(np.hypot(*centers.T) < 2.0, 3.0, 0.1) * rng.uniform(0.5, 1.5, size=1500)
    limit = GrowthRateLimit.from_scene(scene, viscosity=1e-4, centers=centers)
    mask = limit.linear_cells(xi, zeta, grad)
    steep = grad >= LINEAR_GRADIENT_LIMIT
    wavelength = np.array([limit._node(i, j)[1] for i, j in zip(np.rint(xi / 0.01), np.rint(zeta / 0.01))])
    nearest = np.min(np.hypot(*(centers[:, None, :] - centers[None, steep, :]).transpose(2, 0, 1)), axis=1)
    brute = ~steep & (nearest > wavelength)
    near = ~steep & (nearest < 1.5 * wavelength)
    assert 0 < np.sum(near & mask) and 0 < np.sum(near & ~mask)   # cells on both sides of their wavelength
    np.testing.assert_array_equal(mask, brute)
