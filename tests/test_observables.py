"""Observables (model guide §7) on analytic fields, and the time-series summaries."""
import math

import numpy as np
import pytest

from fipy_rafts.double_well import double_well_derivative, double_well_energy
from fipy_rafts.mesh import MeshSpec, build_mesh
from fipy_rafts.observables import (PATTERN_COLUMNS, SNAPSHOT_COLUMNS, TIME_SERIES_COLUMNS, StructureFactor,
                                    TimeSeriesSummary, cell_adjacency, equivalent_duration, free_energy,
                                    full_width_half_maximum, intervals_above, mean_confidence_interval,
                                    pattern_observables, peak_time, raft_components, raft_selector,
                                    snapshot_observables, time_above)

PHI_BAR, CHI = 1.1, 50.0
ETA0, TAU = 1e-4, 17.35


@pytest.fixture(scope="module")
def mesh():
    return build_mesh(MeshSpec(cell_size=0.5))


@pytest.fixture(scope="module")
def fine_mesh():
    return build_mesh(MeshSpec(cell_size=0.25))


def observe(mesh, phi, trC=3.0, Kr=1.0, xi=0.1, zeta=0.01, tau=TAU, **kw):
    return snapshot_observables(mesh.cell_areas, xi, zeta, phi, trC, Kr, eta0=ETA0, tau=tau,
                                raft_threshold=PHI_BAR, raft_sharpness=CHI, **kw)


# ------------------------------------------------------------------ selector
def test_raft_selector_values_and_tails():
    assert raft_selector(PHI_BAR, PHI_BAR, CHI) == pytest.approx(1.0, abs=1e-15)
    phi = np.array([0.9, 1.0, 1.05, 1.1, 1.15, 1.3])
    np.testing.assert_allclose(raft_selector(phi, PHI_BAR, CHI), 1 + np.tanh(CHI * (phi - PHI_BAR)),
                               rtol=1e-13, atol=1e-15)
    # far below the threshold 1 + tanh cancels to 0; the logistic form keeps 2 exp(-2x) exactly
    assert raft_selector(0.0, PHI_BAR, CHI) == pytest.approx(2 * math.exp(-2 * CHI * PHI_BAR), rel=1e-12)
    assert raft_selector(10.0, PHI_BAR, CHI) == 2.0


def test_uniform_thick_membrane_is_all_raft(mesh):
    obs = observe(mesh, phi=np.full(mesh.n_cells, 1.6))      # chi (phi - phi_bar) = 25: f = 2 - 4e-22
    assert set(obs) == set(SNAPSHOT_COLUMNS)
    assert obs["raft_area"] == pytest.approx(2 * mesh.area, rel=1e-14)
    assert obs["phi_Lo"] == pytest.approx(1.0, abs=1e-14)
    assert obs["phi_Ld"] == pytest.approx(0.0, abs=1e-14)
    assert obs["phi_max"] == obs["phi_min"] == pytest.approx(1.6)
    assert obs["xi_mean"] == pytest.approx(0.1, rel=1e-14)
    assert obs["xi_total"] == pytest.approx(0.1 * mesh.area, rel=1e-14)
    assert obs["zeta_total"] == pytest.approx(0.01 * mesh.area, rel=1e-14)
    assert math.isnan(obs["free_energy"])


def test_step_on_half_disk_gives_half_ordered(mesh):
    x = mesh.cell_centers[:, 0]
    phi = np.where(x > 0, 1.5, 1.0)
    obs = observe(mesh, phi)
    # mesh error: the cells cut by x = 0 (a band h wide along a diameter 2R): <= h / (pi R)
    h, R = 0.5, 5.0
    assert abs(obs["phi_Lo"] - 0.5) < h / (math.pi * R) / 3
    # discrete identity: f = 2 - 2e-40 on the right, f(1.0) = 2 / (1 + e^10) on the left
    right = mesh.cell_areas[x > 0].sum() / mesh.area
    f_left = 2 / (1 + math.exp(2 * CHI * 0.1))
    assert obs["phi_Lo"] == pytest.approx(right + (1 - right) * f_left / 2, rel=1e-13)


def test_smooth_antisymmetric_profile_converges_to_half(mesh, fine_mesh):
    """phi = phi_bar + 0.2 x / R: f - 1 is odd in x, so phi_Lo = 1/2 exactly on the disk."""
    errors = []
    for m in (mesh, fine_mesh):
        phi = PHI_BAR + 0.2 * m.cell_centers[:, 0] / 5.0
        errors.append(abs(observe(m, phi)["phi_Lo"] - 0.5))
    rate = 2.0    # midpoint rule on cells
    observed = math.log(errors[0] / errors[1]) / math.log(2.0)
    assert errors[0] < 1e-4
    assert observed > rate - 0.2, (errors, observed)


def test_raft_viscosity_uniform_trC_equals_the_law(mesh):
    rng = np.random.default_rng(3)
    phi = 1.0 + 0.3 * rng.random(mesh.n_cells)               # any raft pattern
    obs = observe(mesh, phi, trC=3.2, Kr=0.9)
    expected = 0.9 * (1 + TAU * (3.2 - 3.0))
    assert obs["raft_viscosity_ratio"] == pytest.approx(expected, rel=1e-13)
    assert obs["raft_viscosity"] == pytest.approx(ETA0 * expected, rel=1e-13)


def test_newtonian_raft_viscosity_is_Kr_weighted_mean_over_rafts(mesh):
    x = mesh.cell_centers[:, 0]
    phi = np.where(x > 0, 1.6, 0.8)                          # f(0.8) = 2 e^-30: no raft on the left
    Kr = np.where(x > 0, 0.8, 1.0)
    obs = observe(mesh, phi, trC=3.5, Kr=Kr, tau=0.0)
    assert obs["raft_viscosity_ratio"] == pytest.approx(0.8, rel=1e-12)
    # any law through the eta argument: eta = eta0 (1 + tau (trC - 3)) reproduces the formula
    trC = 3.0 + 0.1 * np.abs(x) / 5
    a = observe(mesh, phi, trC=trC, Kr=Kr)
    b = observe(mesh, phi, trC=trC, Kr=Kr, eta=ETA0 * (1 + TAU * (trC - 3)))
    assert b["raft_viscosity_ratio"] == pytest.approx(a["raft_viscosity_ratio"], rel=1e-13)


def test_species_ranges_and_rejection_of_nan(mesh):
    x, y = mesh.cell_centers.T
    xi = 0.1 + 0.02 * x
    obs = observe(mesh, phi=1.0, xi=xi, zeta=-0.01 + 0 * x)
    assert obs["xi_min"] == xi.min() and obs["xi_max"] == xi.max()
    assert obs["zeta_min"] == pytest.approx(-0.01)               # negative values reported, not clamped
    bad = xi.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="xi"):
        observe(mesh, phi=1.0, xi=bad)


def test_free_energy_parts_and_chemical_potential():
    areas = np.array([2.0])
    G, eps, w, n0 = 5 / 3, 0.05, (5.25, 2.25), (0.1, 0.01)
    rest = free_energy(areas, 0.1, 0.01, 1.0, 3.0, shear_modulus=G, epsilon=eps, couplings=w, initial=n0)
    wells = 2.0 * (double_well_energy(0.1, eps) + double_well_energy(0.01, eps))
    assert rest["total"] == pytest.approx(wells, rel=1e-14)
    assert rest["elastic"] == 0.0 and rest["coupling"] == 0.0 and not rest["gradient_included"]
    # d psi / d xi = -w_xi (phi - 1) + f'(xi): the model's mu_xi without the gradient term
    xi, phi, d = 0.3, 1.2, 1e-6
    e = [free_energy(np.array([1.0]), xi + s, 0.01, phi, 3.3, shear_modulus=G, epsilon=eps, couplings=w,
                     initial=n0)["total"] for s in (-d, d)]
    mu = -w[0] * (phi - 1) + double_well_derivative(xi, eps)
    assert (e[1] - e[0]) / (2 * d) == pytest.approx(mu, rel=1e-7)
    g = free_energy(areas, 0.1, 0.01, 1.0, 3.0, shear_modulus=G, epsilon=eps, couplings=w, initial=n0,
                    gamma=0.1, grad_xi_sq=np.array([4.0]))
    assert g["gradient"] == pytest.approx(2.0 * 0.5 * 0.1 * 4.0) and g["gradient_included"]


# ------------------------------------------------------------------ time series
def test_peak_time_is_exact_on_a_sampled_parabola():
    rng = np.random.default_rng(7)
    t = np.sort(np.concatenate([[0.0, 800.0], rng.uniform(0, 800, 40)]))   # irregular steps
    t_star, y_star = 431.37, 0.62
    y = y_star - 3e-6 * (t - t_star) ** 2
    tp, yp = peak_time(t, y)
    assert tp == pytest.approx(t_star, abs=1e-9)
    assert yp == pytest.approx(y_star, abs=1e-13)
    # the plain sample would be off by up to half a step
    assert abs(t[np.argmax(y)] - t_star) > 1e-3


def test_peak_time_edges_and_nan():
    t = np.arange(5.0)
    assert peak_time(t, [5, 4, 3, 2, 1]) == (0.0, 5.0)
    assert peak_time(t, [1, 2, 3, 4, 5]) == (4.0, 5.0)
    assert peak_time(t, [np.nan, 1, 3, 1, np.nan]) == pytest.approx((2.0, 3.0))
    assert all(math.isnan(v) for v in peak_time(t, np.full(5, np.nan)))


def test_lifespan_is_exact_on_a_piecewise_linear_signal():
    t = np.array([0.0, 1.0, 2.0, 3.0, 5.0, 6.0, 8.0, 10.0])
    y = np.array([0.0, 0.1, 0.1, 0.0, 0.2, 0.2, 0.0, 0.0])
    # crossings of 0.05: 0.5, 2.5, 3.5, 7.5 -> intervals (0.5, 2.5), (3.5, 7.5)
    assert np.allclose(intervals_above(t, y, 0.05), [(0.5, 2.5), (3.5, 7.5)], rtol=0, atol=1e-14)
    assert time_above(t, y, 0.05) == pytest.approx(6.0, abs=1e-13)
    # the same function sampled densely (breakpoints included) gives the same lifespan
    dense = np.union1d(t, np.linspace(0, 10, 997))
    assert time_above(dense, np.interp(dense, t, y), 0.05) == pytest.approx(6.0, abs=1e-12)
    # intervals open at the ends are cut at the first and last samples
    assert np.allclose(intervals_above([0.0, 1.0, 2.0], [0.3, 0.0, 0.3], 0.1), [(0.0, 2 / 3), (4 / 3, 2.0)],
                       rtol=0, atol=1e-15)
    assert time_above([0.0, 1.0], [0.0, 0.01], 0.05) == 0.0


def test_time_series_summary():
    t = np.concatenate([np.arange(0.0, 400.0, 20.0), np.arange(400.0, 460.0, 3.0), np.arange(460.0, 900, 20)])
    series = {c: np.full(t.shape, np.nan) for c in TIME_SERIES_COLUMNS}
    series["t"] = t
    series["xi_mean"] = 0.4 - 1e-5 * (t - 432.5) ** 2
    series["xi_max"] = 0.9 - 2e-5 * (t - 428.0) ** 2
    # breakpoints 421, 430, 457 are sample times: the sampled interpolant is the signal itself
    series["phi_Lo"] = np.interp(t, [0, 421, 430, 457, 900], [0.0, 0.0, 0.3, 0.0, 0.0])
    series["raft_viscosity_ratio"] = 1 + 5 * series["phi_Lo"]
    series["phi_max"] = 1 + series["phi_Lo"]
    s = TimeSeriesSummary.from_series(series, lifespan_threshold=0.1)
    assert s.activation_time == pytest.approx(432.5, abs=1e-9)
    assert s.activation_value == pytest.approx(0.4, abs=1e-12)
    assert s.activation_time_max_xi == pytest.approx(428.0, abs=1e-9)
    # phi_Lo > 0.1 from 421 + 9/3 = 424 to 430 + 27 * 2/3 = 448
    assert np.allclose(s.raft_intervals, [(424.0, 448.0)], rtol=0, atol=1e-12)
    assert s.raft_lifespan == pytest.approx(24.0, abs=1e-12)
    assert s.peak_phi_Lo == pytest.approx(series["phi_Lo"].max())
    assert s.peak_raft_viscosity_ratio == pytest.approx(1 + 5 * s.peak_phi_Lo)
    assert s.max_phi == pytest.approx(1 + s.peak_phi_Lo)
    assert s.t_end == t[-1]
    d = s.to_dict()
    assert d["raft_intervals"] and d["lifespan_threshold"] == 0.1


# ------------------------------------------------------------------ observables that converge
def _gaussian_pulse(seed=0, n=300, t0=40.0, sigma=5.0, height=0.1):
    t = np.concatenate([[0.0], np.sort(np.random.default_rng(seed).uniform(0.0, 100.0, n))])
    return t, height * np.exp(-0.5 * ((t - t0) / sigma) ** 2)


def test_fwhm_and_equivalent_duration_of_a_gaussian_pulse():
    """φ_Lo(t) = A exp(−(t − t0)²/(2σ²)), irregular samples: FWHM = 2√(2 ln 2) σ and
    ∫φ dt / max φ = σ√(2π), whatever the height A (no threshold near the peak)."""
    sigma = 5.0
    for height in (0.06, 0.13):
        t, y = _gaussian_pulse(sigma=sigma, height=height)
        width, start, end = full_width_half_maximum(t, y)
        assert width == pytest.approx(2 * math.sqrt(2 * math.log(2)) * sigma, rel=2e-3)
        assert 0.5 * (start + end) == pytest.approx(40.0, abs=0.05)
        assert equivalent_duration(t, y) == pytest.approx(sigma * math.sqrt(2 * math.pi), rel=2e-3)
    # not determined: the pulse is cut before it falls to half, or there is no pulse
    t, y = _gaussian_pulse()
    assert math.isnan(full_width_half_maximum(t[t < 43.0], y[t < 43.0])[0])
    assert math.isnan(full_width_half_maximum(t, 0 * y)[0]) and math.isnan(equivalent_duration(t, 0 * y))


def test_summary_reports_converging_raft_observables():
    t, lo = _gaussian_pulse(height=0.1)
    visc = np.where(t < 20.0, 40.0, 3.0)          # a huge ratio of two near-zero integrals before any raft
    phi_max = 0.84 * (1 + 0.1 * lo / 0.1)          # thins to phi_rest = 0.84, then thickens 10 % above it
    series = {"t": t, "phi_Lo": lo, "raft_viscosity_ratio": visc, "phi_max": np.where(t == 0, 1.0, phi_max),
              "xi_mean": lo, "xi_max": lo}
    s = TimeSeriesSummary.from_series(series, min_raft_fraction=0.01, rest_phi=0.84)
    assert s.max_phi_time == 0.0
    assert s.raft_fwhm == pytest.approx(2 * math.sqrt(2 * math.log(2)) * 5.0, rel=2e-3)
    assert s.raft_equivalent_duration == pytest.approx(5.0 * math.sqrt(2 * math.pi), rel=2e-3)
    assert s.peak_raft_viscosity_ratio == 40.0                     # today's peak: before any raft
    assert s.raft_viscosity_ratio_resolved == 3.0
    assert lo[t == s.raft_viscosity_ratio_resolved_time][0] >= 0.01
    assert s.max_phi == 1.0                                        # the unloaded state at t = 0
    assert s.max_thickening == pytest.approx(0.1, rel=5e-3)       # the largest sample of the peak
    assert s.max_thickening_time == pytest.approx(40.0, abs=0.5)
    d = s.to_dict()
    assert {"raft_fwhm", "raft_equivalent_duration", "raft_viscosity_ratio_resolved", "max_thickening"} <= set(d)
    assert math.isnan(TimeSeriesSummary.from_series(series).max_thickening)   # no rest state given


def test_raft_count_and_mean_area_of_known_discs(mesh, fine_mesh):
    """Three discs of radius 0.8 µm with φ = 1.2 > φ̄: three rafts of area π 0.8² (error of the cell
    selection falls with h); a single thick cell is one more raft unless min_area excludes it."""
    exact = math.pi * 0.8 ** 2
    errors = []
    for m in (mesh, fine_mesh):
        c = m.cell_centers
        phi = np.full(m.n_cells, 1.0)
        for p in ((0.0, 0.0), (2.5, 1.0), (-2.0, -2.5)):
            phi[np.hypot(c[:, 0] - p[0], c[:, 1] - p[1]) < 0.8] = 1.2
        A = cell_adjacency(m.cell_faces)
        r = raft_components(m.cell_areas, phi, A, threshold=PHI_BAR)
        assert r["raft_count"] == 3
        errors.append(abs(r["raft_mean_area"] / exact - 1))
        lonely = np.argmin(np.hypot(c[:, 0] - 3.5, c[:, 1] + 2.5))
        phi[lonely] = 1.2
        assert raft_components(m.cell_areas, phi, A, threshold=PHI_BAR)["raft_count"] == 4
        assert raft_components(m.cell_areas, phi, A, threshold=PHI_BAR, min_area=0.5)["raft_count"] == 3
    assert errors[1] < errors[0] < 0.05, errors
    r = raft_components(mesh.cell_areas, np.ones(mesh.n_cells), cell_adjacency(mesh.cell_faces))
    assert r["raft_count"] == 0 and math.isnan(r["raft_mean_area"])


@pytest.mark.parametrize("wavelength", [0.8, 1.25, 2.0])
def test_pattern_wavelength_of_stripes_and_hexagonal_spots(fine_mesh, wavelength):
    """ξ = 0.1 + 0.05 cos(k·x) (stripes) and the sum of three waves at 120° (hexagonal spots), |k| =
    2π/λ: the peak of the radially averaged structure factor gives λ within 1.5 %."""
    m = fine_mesh
    sf = StructureFactor(m.vertices, m.triangles, 5.0, m.cell_areas)
    c = m.cell_centers
    k = 2 * np.pi / wavelength
    stripes = 0.1 + 0.05 * np.cos(k * c[:, 0])
    spots = sum(np.cos(k * (math.cos(a) * c[:, 0] + math.sin(a) * c[:, 1])) for a in (0.3, 0.3 + 2.094, 0.3 + 4.189))
    assert sf.wavelength(stripes) == pytest.approx(wavelength, rel=0.015)
    assert sf.wavelength(spots) == pytest.approx(wavelength, rel=0.015)
    assert math.isnan(sf.wavelength(np.full(m.n_cells, 0.1)))
    obs = pattern_observables(m.cell_areas, stripes, np.ones(m.n_cells), cell_adjacency(m.cell_faces), sf)
    assert set(obs) == set(PATTERN_COLUMNS) and obs["raft_count"] == 0


def test_mean_confidence_interval_is_the_student_t_interval():
    """[1, 2, 3, 4, 5]: mean 3, s = √2.5, t_0.975,4 = 2.776445 -> half width 2.776445 √2.5/√5 = 1.963243;
    on normal samples of 8 the 95 % interval covers the true mean in 95 % of 4000 draws (± 1 %)."""
    mean, half = mean_confidence_interval([1, 2, 3, 4, 5])
    assert mean == 3.0 and half == pytest.approx(2.7764451051977987 * math.sqrt(2.5) / math.sqrt(5), rel=1e-12)
    assert mean_confidence_interval([1, 2, 3, 4, 5], level=0.9)[1] == pytest.approx(
        2.1318467863266495 * math.sqrt(0.5), rel=1e-12)
    assert mean_confidence_interval([2.0, np.nan]) == (2.0, pytest.approx(math.nan, nan_ok=True))
    draws = np.random.default_rng(5).normal(1.0, 2.0, size=(4000, 8))
    covered = [abs(m - 1.0) <= h for m, h in (mean_confidence_interval(d) for d in draws)]
    assert np.mean(covered) == pytest.approx(0.95, abs=0.01)


def test_fwhm_of_the_largest_of_two_pulses_with_an_earlier_tail():
    """A signal that starts above half of a later, larger peak's half level still has that peak's
    FWHM (only the peak's own interval must close within the samples)."""
    t = np.linspace(0.0, 100.0, 2001)
    y = 0.06 * np.exp(-t / 3.0) + 0.1 * np.exp(-0.5 * ((t - 60.0) / 4.0) ** 2)
    assert y[0] > 0.05
    assert full_width_half_maximum(t, y)[0] == pytest.approx(2 * math.sqrt(2 * math.log(2)) * 4.0, rel=1e-3)


def test_first_crossing_and_burst_time():
    from fipy_rafts.observables import first_crossing
    t = np.array([0.0, 1.0, 2.0, 3.0])
    assert first_crossing(t, np.array([0.1, 0.3, 0.9, 1.0]), 0.6) == pytest.approx(1.5)
    assert np.isnan(first_crossing(t, np.full(4, 0.2), 0.6))
    assert first_crossing(t, np.full(4, 0.7), 0.6) == 0.0
    series = {"t": t, "xi_mean": np.array([0.1, 0.2, 0.3, 0.2]), "xi_max": np.array([0.1, 0.3, 0.9, 1.0]),
              "phi_Lo": np.zeros(4), "raft_viscosity_ratio": np.ones(4), "phi_max": np.ones(4)}
    assert TimeSeriesSummary.from_series(series).burst_time == pytest.approx(1.5)


# ------------------------------------------------------------------ matrix viscosity, rich domains, durations
def test_matrix_and_membrane_viscosity_of_a_half_raft_disk(mesh):
    """Rafts (φ = 1.6, f = 2) on x > 0 with tr C − 3 = 0.2, the matrix (φ = 0.6, f = 0) on x < 0 with
    tr C − 3 = 0.05: by hand, raft η/η0 = 1 + 0.2 τ, matrix 1 + 0.05 τ, membrane mean their area
    average (K_r = 1); with K_r = 0.5 in the matrix only the matrix and the mean halve there."""
    x = mesh.cell_centers[:, 0]
    right = x > 0
    phi = np.where(right, 1.6, 0.6)
    trC = np.where(right, 3.2, 3.05)
    share = mesh.cell_areas[right].sum() / mesh.area
    obs = observe(mesh, phi=phi, trC=trC)
    assert obs["raft_viscosity_ratio"] == pytest.approx(1 + 0.2 * TAU, rel=1e-12)
    assert obs["matrix_viscosity_ratio"] == pytest.approx(1 + 0.05 * TAU, rel=1e-12)
    assert obs["membrane_viscosity_ratio"] == pytest.approx(
        share * (1 + 0.2 * TAU) + (1 - share) * (1 + 0.05 * TAU), rel=1e-12)
    kr = np.where(right, 1.0, 0.5)
    obs = observe(mesh, phi=phi, trC=trC, Kr=kr)
    assert obs["matrix_viscosity_ratio"] == pytest.approx(0.5 * (1 + 0.05 * TAU), rel=1e-12)
    # any law through ``eta``: the same weights, against eta0
    eta = ETA0 * np.where(right, 7.0, 2.0)
    obs = observe(mesh, phi=phi, eta=eta)
    assert obs["raft_viscosity_ratio"] == pytest.approx(7.0, rel=1e-12)
    assert obs["matrix_viscosity_ratio"] == pytest.approx(2.0, rel=1e-12)
    assert obs["raft_viscosity"] == pytest.approx(7.0 * ETA0, rel=1e-12)


def test_rich_domains_counted_and_sized(mesh):
    """Two GPCR-rich discs and one MRP-rich disc (radius 0.8 µm, far apart), the MRP disc thick:
    counts 2 and 1, areas 2 π r² and π r² (to the cells' resolution of the disc edges), and the
    rafts entirely MRP-rich; without an adjacency the counts are NaN."""
    c = mesh.cell_centers
    r = 0.8

    def disc(x0, y0):
        return (c[:, 0] - x0) ** 2 + (c[:, 1] - y0) ** 2 < r ** 2

    xi = np.where(disc(-2.5, 0.0) | disc(2.5, 0.0), 1.0, 0.05)
    zeta_disc = disc(0.0, 2.5)
    zeta = np.where(zeta_disc, 0.95, 0.01)
    phi = np.where(zeta_disc, 1.4, 0.9)
    adjacency = cell_adjacency(mesh.cell_faces)
    obs = observe(mesh, phi=phi, xi=xi, zeta=zeta, adjacency=adjacency)
    assert obs["xi_rich_domains"] == 2 and obs["zeta_rich_domains"] == 1
    assert obs["xi_rich_area_fraction"] * mesh.area == pytest.approx(2 * math.pi * r ** 2, rel=0.15)
    assert obs["zeta_rich_area_fraction"] * mesh.area == pytest.approx(math.pi * r ** 2, rel=0.15)
    # the selector's tail in the thin membrane, f(0.9) = 2/(1 + e^20), is the only raft weight elsewhere
    a_disc = mesh.cell_areas[zeta_disc].sum()
    tail = (mesh.area - a_disc) * 2 / (1 + math.exp(20.0))
    assert obs["raft_zeta_rich_fraction"] == pytest.approx(a_disc * 2 / (a_disc * 2 + tail), rel=1e-6)
    assert obs["raft_xi_rich_fraction"] * a_disc * 2 == pytest.approx(
        mesh.cell_areas[xi > 0.5].sum() * 2 / (1 + math.exp(20.0)), rel=1e-6)
    none = observe(mesh, phi=phi, xi=xi, zeta=zeta)
    assert math.isnan(none["xi_rich_domains"]) and none["xi_rich_area_fraction"] == obs["xi_rich_area_fraction"]
    assert observe(mesh, phi=phi, adjacency=adjacency)["xi_rich_domains"] == 0


def test_raft_durations_and_viscosities_at_activation():
    """max φ above φ̄ = 1.1 on [100, 110] and [300, 400] (linear ramps between samples): durations
    10 and 100 s, longest 100, total 110, count 2, first 100, last 400; the raft/matrix viscosities
    read at the activation time t = 250 (linear between samples) and their ratio."""
    t = np.array([0.0, 99.0, 100.0, 110.0, 111.0, 200.0, 250.0, 299.0, 300.0, 400.0, 401.0, 500.0])
    phi_max = np.array([1.0, 1.0, 1.1, 1.1, 1.0, 1.0, 1.0, 1.0, 1.1, 1.1, 1.0, 1.0])
    phi_max = np.where((t >= 100) & (t <= 110) | (t >= 300) & (t <= 400), 1.2, phi_max)
    # crossings at the middle of the ramps 99-100, 110-111, 299-300, 400-401: durations 11 and 101
    series = {"t": t, "phi_max": phi_max, "xi_mean": -(t - 250.0) ** 2, "xi_max": 0 * t,
              "phi_Lo": np.where(phi_max > 1.1, 0.2, 0.0),
              "raft_viscosity_ratio": 1 + t / 100, "matrix_viscosity_ratio": np.full(t.shape, 2.0),
              "membrane_viscosity_ratio": 1 + t / 1000}
    s = TimeSeriesSummary.from_series(series, raft_threshold=1.1)
    assert s.raft_duration_count == 2
    assert s.raft_duration_longest == pytest.approx(101.0, abs=1e-9)
    assert s.raft_duration_total == pytest.approx(112.0, abs=1e-9)
    assert (s.raft_first_time, s.raft_last_time) == pytest.approx((99.5, 400.5), abs=1e-9)
    assert s.activation_time == pytest.approx(250.0, abs=1e-9)
    assert s.raft_viscosity_ratio_at_activation == pytest.approx(3.5, abs=1e-12)
    assert s.matrix_viscosity_ratio_at_activation == pytest.approx(2.0, abs=1e-12)
    assert s.raft_matrix_viscosity_ratio_at_activation == pytest.approx(1.75, abs=1e-12)
    # φ_Lo jumps 0 -> 0.2 over the same ramps: above 0.05 from a quarter into each ramp, 299.25-400.75
    assert s.raft_lifespan_longest == pytest.approx(101.5, abs=1e-9)
    assert s.raft_lifespan_end == pytest.approx(400.75, abs=1e-9)
    assert s.membrane_viscosity_ratio_at_peak_phi_Lo == pytest.approx(1 + s.peak_phi_Lo_time / 1000)
    # the resolved peak of the contrast η̄_raft/η̄_Ld: at the last raft sample, t = 400
    assert s.raft_matrix_viscosity_ratio_resolved == pytest.approx(2.5)
    assert s.raft_matrix_viscosity_ratio_resolved_time == 400.0
    # no raft ever: count 0, longest 0, first/last NaN
    flat = dict(series, phi_max=np.full(t.shape, 1.0))
    s = TimeSeriesSummary.from_series(flat)
    assert s.raft_duration_count == 0 and s.raft_duration_longest == 0.0 and math.isnan(s.raft_first_time)
    assert s.max_phi_after_creep == 1.0
    assert math.isnan(TimeSeriesSummary.from_series(dict(flat, phi_Lo=0 * t)).raft_lifespan_end)
