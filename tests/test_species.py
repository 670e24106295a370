"""Checks of fipy_rafts.species (model guide §3, §6, §9).

Exact references: the well-mixed ODE (scipy), a manufactured steady solution with Bessel
eigenmodes, the linear dispersion relation (2×2 eigenvalues), conservation and the discrete energy
law of the convex-split / stabilised schemes.  Sizes are small; the full-span well-mixed check is
marked slow.
"""
from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import jv, jvp

from fipy_rafts import MeshSpec, build_mesh
from fipy_rafts.kinetics import remodelling_jacobian
from fipy_rafts.ligand import make_ligand
from fipy_rafts.scene import LigandConfig, Physics
from fipy_rafts.double_well import DoubleWell
from fipy_rafts.linear_solvers import SolverFailure
from fipy_rafts.species import CahnHilliard, ConvergenceError, SpeciesSolver

J1_ZERO_1 = 3.831705970207512      # first zero of J1 = first nonzero zero of J0'
J1_ZERO_2 = 7.015586669815619      # second zero of J1
J1P_ZERO_1 = 1.841183781340659     # first zero of J1'


# ---------------------------------------------------------------- well-mixed ODE
def _well_mixed(T, dts, mesh):
    """θ = 1/2 PDE runs at the step sizes ``dts`` (dts[1] = dts[0]/2) versus solve_ivp.

    Returns the relative sup-norm errors (over the coarse time grid, scaled by max |n| over
    [0, T]) of each run and of the Richardson extrapolation (4 y_{h/2} − y_h)/3.
    """
    p = Physics()
    lig = make_ligand(LigandConfig(pattern="uniform"), p)

    def rhs(t, y):
        x, z = y
        return [x * (lig.alpha(t) - p.decay_xi - p.inhibition_xi * z),
                z * (-p.decay_zeta + p.activation_zeta * x)]

    ref = solve_ivp(rhs, (0.0, T), [0.1, 0.01], method="DOP853", rtol=1e-10, atol=1e-14,
                    dense_output=True)
    runs = []
    for dt in dts:
        sol = SpeciesSolver(mesh, p, xi0=0.1, zeta0=0.01, theta=0.5, alpha0=lig.alpha(0.0))
        n = int(round(T / dt))
        ys = [(0.1, 0.01)]
        spread = 0.0
        for k in range(1, n + 1):
            info = sol.solve_step(dt, lig.alpha(k * dt), 1.0, sweeps=30, tolerance=1e-10)
            assert info["converged"]
            sol.accept()
            spread = max(spread, np.ptp(sol.xi.value), np.ptp(sol.zeta.value))
            ys.append((np.mean(sol.xi.value), np.mean(sol.zeta.value)))
        assert spread < 1e-9, "the uniform state must stay uniform"
        runs.append(np.array(ys))
    times = np.arange(len(runs[0])) * dts[0]
    exact = ref.sol(times).T
    scale = np.abs(ref.sol(np.linspace(0.0, T, 4001))).max(axis=1)
    coarse, fine = runs[0], runs[1][::2]
    err = [np.abs(coarse - exact).max(0) / scale, np.abs(fine - exact).max(0) / scale]
    extrapolated = (4.0 * fine - coarse) / 3.0
    return err, np.abs(extrapolated - exact).max(0) / scale


@pytest.fixture(scope="module")
def tiny_disk():
    # R = 0.2 um: the smallest nonzero Laplacian eigenvalue (J1' zero, ~85 um^-2) times gamma
    # exceeds |f''| everywhere, so the uniform state is linearly stable and round-off cannot grow
    # into rafts (on larger disks it does once xi enters the spinodal: that is the physics).
    return build_mesh(MeshSpec(radius=0.2, cell_size=0.08))


def test_well_mixed_matches_ode(tiny_disk):
    rate = 2.0                                   # trapezoidal rule (theta = 1/2)
    err, err_extrapolated = _well_mixed(300.0, (20.0, 10.0), tiny_disk)
    observed = np.log2(err[0] / err[1])
    assert np.all(np.abs(observed - rate) < 0.15), observed
    assert np.all(err_extrapolated <= 1e-6), err_extrapolated


@pytest.mark.slow
def test_well_mixed_matches_ode_full_span(tiny_disk):
    rate = 2.0
    err, err_extrapolated = _well_mixed(3600.0, (10.0, 5.0), tiny_disk)
    observed = np.log2(err[0] / err[1])
    assert np.all(np.abs(observed - rate) < 0.15), observed
    assert np.all(err_extrapolated <= 1e-6), err_extrapolated


# ---------------------------------------------------------------- conservation and energy
def _noisy(mesh, mean, amplitude, seed):
    return mean + amplitude * np.random.default_rng(seed).standard_normal(mesh.n_cells)


def test_conservation_and_energy_decrease_pure_ch():
    """No source, no reactions, phi = 1, K_r = 1: amounts conserved, energy non-increasing."""
    mesh = build_mesh(MeshSpec(radius=0.6, cell_size=0.1))
    p = dataclasses.replace(Physics(), density_ratio=1.0)
    sol = SpeciesSolver(mesh, p, xi0=_noisy(mesh, 0.5, 0.02, 1), zeta0=_noisy(mesh, 0.4, 0.02, 2),
                        reactions=False, scheme="stabilized")
    d0 = sol.diagnostics()
    energies = [d0["free_energy_total"]]
    dt = 2e-4                                    # ~ the fastest growth time 1/4375 s
    for _ in range(200):
        sol.solve_step(dt, 0.0, 1.0, sweeps=1)
        sol.accept()
        energies.append(sol.diagnostics()["free_energy_total"])
    d = sol.diagnostics()
    for name in ("total_xi", "total_zeta"):
        assert abs(d[name] - d0[name]) <= 1e-10 * abs(d0[name]), name
    increments = np.diff(energies)
    assert np.all(increments <= 1e-12 * abs(energies[0])), increments.max()
    assert energies[-1] < 0.9 * energies[0]                 # it did phase-separate
    assert d["max_xi"] - d["min_xi"] > 0.3


def test_conservation_with_kr_and_convex_split():
    mesh = build_mesh(MeshSpec(radius=1.0, cell_size=0.25))
    sol = SpeciesSolver(mesh, Physics(), xi0=_noisy(mesh, 0.45, 0.02, 3),
                        zeta0=_noisy(mesh, 0.1, 0.01, 4), reactions=False)
    d0 = sol.diagnostics()
    phi = 1.0 + 0.01 * np.cos(mesh.cell_centers[:, 0])
    for _ in range(60):
        sol.solve_step(5e-4, 0.0, phi, sweeps=1)
        sol.accept()
    d = sol.diagnostics(phi)
    for name in ("total_xi", "total_zeta"):
        assert abs(d[name] - d0[name]) <= 1e-10 * abs(d0[name]), name
    assert np.isfinite(d["free_energy_total"])


def test_degenerate_mobility_conserves():
    mesh = build_mesh(MeshSpec(radius=1.0, cell_size=0.25))
    sol = SpeciesSolver(mesh, Physics(), xi0=_noisy(mesh, 0.45, 0.02, 5), zeta0=0.05,
                        reactions=False, mobility_law="degenerate")
    d0 = sol.diagnostics()
    for _ in range(5):
        sol.solve_step(1e-3, 0.0, 1.0, sweeps=3)
        sol.accept()
    d = sol.diagnostics()
    assert abs(d["total_xi"] - d0["total_xi"]) <= 1e-10 * d0["total_xi"]
    assert d["max_xi"] - d["min_xi"] > d0["max_xi"] - d0["min_xi"]     # it evolves (spinodal)


# ---------------------------------------------------------------- manufactured solution
def _modes(points, radius):
    """Neumann eigenmodes J0(k0 r) and J1(k1 r) cos(theta) with values, gradients, k."""
    k0, k1 = J1_ZERO_1 / radius, J1P_ZERO_1 / radius
    x, y = points[:, 0], points[:, 1]
    r = np.maximum(np.hypot(x, y), 1e-300)
    c, s = x / r, y / r
    rhat, that = np.stack([c, s], 1), np.stack([-s, c], 1)
    m0 = jv(0, k0 * r)
    g0 = (-k0 * jv(1, k0 * r))[:, None] * rhat
    j1 = jv(1, k1 * r)
    j1_over_r = np.where(r > 1e-12, j1 / r, k1 / 2)
    m1 = j1 * c
    g1 = (k1 * jvp(1, k1 * r) * c)[:, None] * rhat - (j1_over_r * s)[:, None] * that
    return [(m0, g0, k0), (m1, g1, k1)]


class _Field:
    """mean + Σ a_j M_j with value, gradient, Laplacian, grad-Laplacian, bi-Laplacian."""

    def __init__(self, mean, amplitudes, modes):
        self.v = mean + sum(a * m for a, (m, g, k) in zip(amplitudes, modes))
        self.g = sum(a * g for a, (m, g, k) in zip(amplitudes, modes))
        self.lap = sum(-a * k ** 2 * m for a, (m, g, k) in zip(amplitudes, modes))
        self.glap = sum(-a * k ** 2 * g for a, (m, g, k) in zip(amplitudes, modes))
        self.bilap = sum(a * k ** 4 * m for a, (m, g, k) in zip(amplitudes, modes))


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def _manufactured_sources(p, mesh, radius, fields, reference):
    """S_i = −∇·(L ∇(K_r μ_i)) − r_i n_i for the steady exact fields (analytic derivatives).

    The transport part has zero exact mean (no flux); its discrete mean is removed so the weak
    kinetics do not have to absorb the O(h²) quadrature error of a large source (standard for
    pure-Neumann manufactured problems).
    """
    modes = _modes(mesh.cell_centers, radius)
    xi, ze, ph, al = (_Field(mean, amp, modes) for mean, amp in fields)
    well = DoubleWell.from_epsilon(p.epsilon)
    r1 = p.density_ratio - 1.0
    c0 = 1.0 + r1 * (reference[0] + reference[1])
    s, gs, ls = xi.v + ze.v, xi.g + ze.g, xi.lap + ze.lap
    kr = c0 / (1 + r1 * s)
    dkr = -r1 * c0 / (1 + r1 * s) ** 2
    d2kr = 2 * r1 ** 2 * c0 / (1 + r1 * s) ** 3
    grad_kr = dkr[:, None] * gs
    lap_kr = d2kr * _dot(gs, gs) + dkr * ls
    rates = (al.v - p.decay_xi - p.inhibition_xi * ze.v, -p.decay_zeta + p.activation_zeta * xi.v)
    mobility, w, g = (p.mobility_xi, p.mobility_zeta), p.couplings, p.gamma
    a = mesh.cell_areas
    sources = []
    for i, n in enumerate((xi, ze)):
        f1, f2 = well.derivative(n.v), well.curvature(n.v)
        f3 = 24.0 * well.height * (n.v - well.centre)
        mu = f1 - g * n.lap - w[i] * (ph.v - 1)
        grad_mu = f2[:, None] * n.g - g * n.glap - w[i] * ph.g
        lap_mu = f3 * _dot(n.g, n.g) + f2 * n.lap - g * n.bilap - w[i] * ph.lap
        transport = -mobility[i] * (kr * lap_mu + 2 * _dot(grad_kr, grad_mu) + mu * lap_kr)
        transport -= a @ transport / a.sum()
        sources.append(transport - rates[i] * n.v)
    return sources, xi.v, ze.v, ph.v, al.v


def test_manufactured_solution_second_order():
    rate = 2.0
    radius = 1.0
    p = dataclasses.replace(Physics(), decay_xi=0.5, decay_zeta=0.5, inhibition_xi=0.2,
                            activation_zeta=0.2)
    reference = (0.1, 0.01)
    fields = [(0.1, (0.03, 0.02)), (0.05, (0.02, -0.01)), (1.0, (0.02, 0.01)), (0.1, (0.05, 0.0))]
    sizes, errors = [], []
    for cell_size in (0.2, 0.1, 0.05):
        mesh = build_mesh(MeshSpec(radius=radius, cell_size=cell_size))
        (s_xi, s_zeta), xi_e, zeta_e, phi_e, alpha_e = _manufactured_sources(p, mesh, radius, fields,
                                                                             reference)
        # start at the exact fields (the discrete steady state is unique; fewer sweeps)
        sol = SpeciesSolver(mesh, p, xi0=xi_e, zeta0=zeta_e, reference=reference)
        sol.set_sources(s_xi, s_zeta)
        for _ in range(80):                      # backward Euler with dt -> steady state
            info = sol.solve_step(1e6, alpha_e, phi_e, sweeps=1)
            sol.accept()
            if info["change"] < 1e-11:
                break
        assert info["change"] < 1e-10
        a = mesh.cell_areas
        errors.append([np.sqrt(a @ (sol.xi.value - xi_e) ** 2 / a.sum()),
                       np.sqrt(a @ (sol.zeta.value - zeta_e) ** 2 / a.sum())])
        sizes.append(np.sqrt(a.sum() / mesh.n_cells))
    errors, sizes = np.array(errors), np.array(sizes)
    # least-squares slope over the three (non-nested) Gmsh meshes
    slopes = [np.polyfit(np.log(sizes), np.log(errors[:, i]), 1)[0] for i in range(2)]
    assert min(slopes) >= rate - 0.2, (slopes, errors)
    assert errors[-1].max() < 5e-5, errors


# ---------------------------------------------------------------- dispersion relation
def _reference_growth_rate(p, base, kr_reference, k):
    """Largest eigenvalue of −L K_r k² (A + γ k² I), A = diag f''(n_i) − w wᵀ/(4G) (model guide §6)."""
    well = DoubleWell.from_epsilon(p.epsilon)
    w = np.array(p.couplings)
    a = np.diag([well.curvature(base[0]), well.curvature(base[1])]) - np.outer(w, w) / (4 * p.shear_modulus)
    kr = remodelling_jacobian(base[0], base[1], p.density_ratio, *kr_reference)
    m = -p.mobility_xi * kr * k ** 2 * (a + p.gamma * k ** 2 * np.eye(2))
    values, vectors = np.linalg.eig(m)
    i = int(np.argmax(values.real))
    return float(values[i].real), vectors[:, i].real


def test_growth_rate_matches_dispersion_relation():
    """Single J0(k r) mode (J0'(kR) = 0) at xi = 0.5, zeta = 0 with phi − 1 = W/(4G).

    Both base fractions have f'(n) = 0, so the linearisation of K_r μ is K_r δμ exactly as in the
    dispersion relation; K_r = 0.884 (reference fractions 0.1, 0.01).
    """
    p = Physics()
    radius = 1.0
    k = J1_ZERO_2 / radius                      # near the fastest wavenumber (k² ≈ 46.5)
    base, kr_reference = (0.5, 0.0), (0.1, 0.01)
    s_ref, v = _reference_growth_rate(p, base, kr_reference, k)
    mesh = build_mesh(MeshSpec(radius=radius, cell_size=0.08))
    mode = jv(0, k * np.hypot(*mesh.cell_centers.T))
    a = mesh.cell_areas
    eps = 1e-6
    sol = SpeciesSolver(mesh, p, xi0=base[0] + eps * v[0] * mode, zeta0=base[1] + eps * v[1] * mode,
                        reference=base, kr_reference=kr_reference, reactions=False)

    def amplitude():
        d = np.stack([sol.xi.value - base[0], sol.zeta.value - base[1]])
        return v @ (d @ (a * mode)) / (a @ mode ** 2)

    dt = 0.01 / s_ref
    amps = [amplitude()]
    for _ in range(16):
        for _ in range(2):                      # coupling iterations with the local mechanics
            phi = 1.0 + sol.thickening_source() / (4 * p.shear_modulus)
            info = sol.solve_step(dt, 0.0, phi, sweeps=1)
        assert info["change"] < 1e-3 * eps      # coupling iterations converged
        sol.accept()
        amps.append(amplitude())
    measured = np.log(amps[-1] / amps[5]) / (dt * (len(amps) - 6))
    assert abs(measured / s_ref - 1) < 0.05, (measured, s_ref)
    assert abs(measured / s_ref - 1) < 0.02      # measured: 0.6 % low


# ---------------------------------------------------------------- large steps
@pytest.mark.parametrize("scheme", ["convex-split", "stabilized"])
def test_time_step_100x_growth_time_stays_bounded(scheme):
    p = dataclasses.replace(Physics(), density_ratio=1.0)
    well = DoubleWell.from_epsilon(p.epsilon)
    s_max = p.mobility_xi * well.max_concave_curvature ** 2 / (4 * p.gamma)   # 4375 /s at xi = 1/2
    dt = 100.0 / s_max
    mesh = build_mesh(MeshSpec(radius=1.0, cell_size=0.12))
    sol = SpeciesSolver(mesh, p, xi0=_noisy(mesh, 0.5, 0.05, 7), zeta0=_noisy(mesh, 0.3, 0.05, 8),
                        reactions=False, scheme=scheme)
    e0 = sol.diagnostics()["free_energy_total"]
    for _ in range(8):
        sol.solve_step(dt, 0.0, 1.0, sweeps=30, tolerance=1e-9)
        sol.accept()
        d = sol.diagnostics()
        assert np.isfinite(d["free_energy_total"])
        assert d["free_energy_total"] <= e0 * (1 + 1e-12)
        # the wells are at 0 and 1; measured extremes over the 8 steps: [-0.0017, 0.9954] (convex-split),
        # [-0.017, 0.908] (stabilized); an unbounded scheme leaves the wells by far (next test)
        assert -0.05 < d["min_xi"] and d["max_xi"] < 1.05


def test_explicit_well_blows_up_at_large_step():
    """Negative control: the same step with f'(n_old) explicit does not stay bounded."""
    p = dataclasses.replace(Physics(), density_ratio=1.0)
    dt = 100.0 / 4375.0
    mesh = build_mesh(MeshSpec(radius=1.0, cell_size=0.12))
    sol = SpeciesSolver(mesh, p, xi0=_noisy(mesh, 0.5, 0.05, 7), zeta0=0.3, include_zeta=False,
                        reactions=False, scheme="explicit")
    blown = False
    for _ in range(15):
        try:
            sol.solve_step(dt, 0.0, 1.0, sweeps=1)
        except SolverFailure:
            blown = True
            break
        sol.accept()
        if not np.all(np.abs(sol.xi.value) < 10):
            blown = True
            break
    assert blown


# ---------------------------------------------------------------- linear solvers, API
def test_gmres_matches_lu_or_raises():
    mesh = build_mesh(MeshSpec(radius=1.0, cell_size=0.1))
    x0 = _noisy(mesh, 0.3, 0.01, 3)
    states = {}
    for solver in ("lu", "gmres"):
        sol = SpeciesSolver(mesh, Physics(), xi0=x0, zeta0=0.05, linear_solver=solver)
        for _ in range(2):
            sol.solve_step(1e-6, 0.002, 1.0, sweeps=5, tolerance=1e-11)
            sol.accept()
        states[solver] = sol.state()
    for name in ("xi", "zeta"):
        assert np.abs(states["lu"][name] - states["gmres"][name]).max() < 1e-8
    sol = SpeciesSolver(mesh, Physics(), xi0=x0, zeta0=0.05, linear_solver="gmres")
    with pytest.warns(Warning), pytest.raises(SolverFailure):
        sol.solve_step(1e-3, 0.002, 1.0, sweeps=2)


def test_state_accept_reject_and_outputs():
    mesh = build_mesh(MeshSpec(radius=1.0, cell_size=0.25))
    p = Physics()
    sol = SpeciesSolver(mesh, p, xi0=0.2, zeta0=0.05)
    start = sol.state()
    assert np.allclose(sol.kr(), 1.0) and np.allclose(sol.thickening_source(), 0.0)
    sol.solve_step(1.0, 0.01, 1.0, sweeps=30, tolerance=1e-12)
    first = sol.state()
    sol.solve_step(1.0, 0.01, 1.0, sweeps=30, tolerance=1e-12)   # repeated call: not advanced
    assert np.allclose(sol.state()["xi"], first["xi"], rtol=0, atol=1e-10)
    sol.reject()
    assert np.array_equal(sol.state()["xi"], start["xi"])
    sol.solve_step(1.0, 0.01, 1.0, sweeps=3)
    sol.accept()
    xi = sol.state()["xi"]
    expected = 0.2 * 1 / (1 - (0.01 - p.decay_xi - p.inhibition_xi * 0.05))   # BE, zeta lagged ~
    assert abs(xi.mean() - expected) < 1e-4
    w_xi, w_zeta = p.couplings
    assert np.allclose(sol.thickening_source(),
                       w_xi * (xi - 0.2) + w_zeta * (sol.state()["zeta"] - 0.05))
    d = sol.diagnostics(phi=1.1)
    for key in ("total_xi", "total_zeta", "min_xi", "max_xi", "min_zeta", "max_zeta",
                "free_energy_chemical", "free_energy_gradient", "free_energy_coupling",
                "free_energy_total"):
        assert np.isfinite(d[key]), key
    assert d["free_energy_coupling"] == pytest.approx(
        -0.1 * float(mesh.cell_areas @ sol.thickening_source()))
    other = SpeciesSolver(mesh, p, xi0=0.2, zeta0=0.05)
    other.set_state(sol.state())
    assert np.array_equal(other.state()["xi"], xi)


# ---------------------------------------------------------------- generic Cahn-Hilliard
def test_generic_ch_square_energy_decreases_and_conserves():
    mesh = build_mesh(MeshSpec(shape="square", radius=1.0, cell_size=0.1))
    x, y = mesh.cell_centers.T
    # backward Euler with Eyre's split: the free energy itself never increases (the BDF2 law is
    # for a modified energy: tests/test_time_order.py)
    ch = CahnHilliard(mesh, mobility=1.0, well_height=1.0, gradient_coefficient=0.01,
                      n0=0.5 + 0.05 * np.cos(np.pi * x) * np.cos(2 * np.pi * y), wells=(0.0, 1.0),
                      time_scheme="bdf1")
    mass0 = mesh.cell_areas @ ch.n.value
    for _ in range(10):
        info = ch.step(0.05, sweeps=10, tolerance=1e-10)
        assert info["converged"]
    energies = [e for _, e in ch.history]
    assert np.all(np.diff(energies) <= 1e-13)
    assert abs(mesh.cell_areas @ ch.n.value - mass0) < 1e-12 * mass0


def test_generic_ch_step_raises_when_sweeps_do_not_converge_and_restarts_exactly():
    mesh = build_mesh(MeshSpec(shape="square", radius=1.0, cell_size=0.2))
    x, y = mesh.cell_centers.T
    n0 = 0.5 + 0.05 * np.cos(np.pi * x) * np.cos(2 * np.pi * y)

    def make():
        return CahnHilliard(mesh, mobility=1.0, well_height=1.0, gradient_coefficient=0.01, n0=n0)

    ch = make()
    with pytest.raises(ConvergenceError, match="did not converge"):
        ch.step(0.5, sweeps=1, tolerance=1e-14)
    assert ch.time == 0.0 and np.array_equal(ch.n.value, n0)        # nothing was accepted
    ch.advance(0.3, 1e-4, dt_initial=0.01)
    assert ch.time == 0.3                                            # exactly the target
    saved = ch.state()
    resumed = make()
    resumed.set_state(saved)
    for solver in (ch, resumed):                                     # BDF2 steps from the history
        for _ in range(3):
            solver.step(0.05)
    np.testing.assert_array_equal(resumed.n.value, ch.n.value)
    assert resumed.time == ch.time and resumed.history == ch.history


def test_generic_ch_advance_takes_its_step_control_from_a_controller():
    """advance under a StepController (passed in, or from a scene) is the older tolerance form with
    the same settings, step for step; without either it refuses; after a fixed step the controller
    restarts from the solver's state."""
    from fipy_rafts.scene import scene_from_dict
    from fipy_rafts.step_control import StepController

    mesh = build_mesh(MeshSpec(shape="square", radius=1.0, cell_size=0.2))
    x, y = mesh.cell_centers.T
    n0 = 0.5 + 0.05 * np.cos(np.pi * x) * np.cos(2 * np.pi * y)

    def make(**kw):
        return CahnHilliard(mesh, mobility=1.0, well_height=1.0, gradient_coefficient=0.01, n0=n0, **kw)

    old = make()
    old.advance(0.2, 1e-4, dt_initial=0.01, dt_max=0.05)
    old.advance(0.3, 1e-4)
    ctl = StepController(1e-4, 1e-8, 0.05, norm="rms", weights=mesh.cell_areas, scheme="bdf2", dt_initial=0.01)
    new = make(controller=ctl)
    new.advance(0.2)
    new.advance(0.3)
    np.testing.assert_array_equal(new.n.value, old.n.value)
    assert new.history == old.history and ctl.accepted == old.controller.accepted
    with pytest.raises(RuntimeError, match="needs a step controller"):
        make().advance(0.1)
    scene = scene_from_dict({"time": {"tolerance": 1e-4, "dt_initial": 0.01, "dt_max": 0.05, "error_norm": "rms"}})
    ch = make()
    outcomes = ch.advance(0.2, controller=StepController.from_scene(scene, weights=ch.cell_areas,
                                                                    scheme=ch.time_scheme))
    assert ch.time == 0.2 and len(outcomes) + 1 == ch.controller.accepted   # the first covers two half steps
    ch.step(0.05)                                   # behind the controller's back: it restarts from here
    assert ch._controller_stale
    ch.advance(0.4)
    assert ch.time == 0.4 and not ch._controller_stale
    np.testing.assert_array_equal(ch.controller.values[0], ch.state_vector())


def _example():
    path = Path(__file__).resolve().parents[1] / "runs" / "example_cahn_hilliard.py"
    spec = importlib.util.spec_from_file_location("example_cahn_hilliard", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    return example


def _pfhub_initial_energy(initial_condition, n=2000, side=200.0):
    """∫ ρ (c − 0.3)² (0.7 − c)² + κ/2 |∇c|² over the square, ∇c by central differences of the
    initial condition (step 1e-4 side)."""
    h = side / n
    x = (np.arange(n) + 0.5) * h - side / 2
    X, Y = (a.ravel() for a in np.meshgrid(x, x, indexing="ij"))
    c = initial_condition(np.stack([X, Y], axis=1))
    d = 1e-4 * side
    cx = (initial_condition(np.stack([X + d, Y], axis=1)) - initial_condition(np.stack([X - d, Y], axis=1))) / (2 * d)
    cy = (initial_condition(np.stack([X, Y + d], axis=1)) - initial_condition(np.stack([X, Y - d], axis=1))) / (2 * d)
    return float(np.sum(5.0 * (c - 0.3) ** 2 * (0.7 - c) ** 2 + 0.5 * 2.0 * (cx ** 2 + cy ** 2)) * h * h)


def test_pfhub_example_runs_and_hits_its_output_times():
    # a coarse mesh, to t = 10: the initial energy (PFHub BM1: F(0) ≈ 319), exact output times, mass
    example = _example()
    mesh, ch, rows = example.run(cell_size=10.0, end=10.0)
    assert mesh.n_cells == 942
    # F(0) against the integral of the initial condition (midpoint rule on a 2000² grid, 319.0432753):
    # the cell-centred discretisation on 942 cells is 1.0e-5 below it
    assert rows[0][1] == pytest.approx(_pfhub_initial_energy(example.initial_condition), rel=2e-5)
    assert [r[0] for r in rows] == [0.0, 1.0, 10.0]
    assert rows[2][1] < rows[1][1] < rows[0][1]
    c0 = example.initial_condition(mesh.cell_centers)
    assert abs(ch.mass() - mesh.cell_areas @ c0) <= 1e-12 * ch.mass()


@pytest.mark.slow
def test_pfhub_example_meets_its_stated_accuracy():
    # the default mesh and tolerance to t = 200 against a ten-times tighter run, at the accuracy the
    # docstring states: 0.25 % at t = 10 (the fastest growth of the pattern; measured 0.155 %), 0.1 %
    # at the other times (measured 5e-7 at t = 1, 0.042 % and 0.049 % at t = 100 and 200)
    example = _example()
    _, _, rows = example.run(end=200.0)
    _, _, tight = example.run(end=200.0, tolerance=0.1 * example.TOLERANCE)
    assert [r[0] for r in rows] == [0.0, 1.0, 10.0, 100.0, 200.0]
    for (t, f, _, _), (_, f_tight, _, _) in zip(rows, tight):
        allowed = 2.5e-3 if t == 10.0 else 1e-3
        assert abs(f / f_tight - 1) < allowed, (t, f, f_tight)


def test_from_scene_uses_initial_state_and_noise():
    from fipy_rafts.scene import scene_from_dict
    scene = scene_from_dict({"initial": {"xi": 0.12, "zeta": 0.02, "noise": 0.01, "noise_seed": 4},
                             "parameters": {"density_ratio": 1.2}})
    mesh = build_mesh(MeshSpec(radius=1.0, cell_size=0.25))
    sol = SpeciesSolver.from_scene(mesh, scene)
    xi = sol.state()["xi"]
    assert np.all(np.abs(xi - 0.12) <= 0.01) and np.ptp(xi) > 0.01
    assert np.array_equal(xi, SpeciesSolver.from_scene(mesh, scene).state()["xi"])
    assert sol.reference == (0.12, 0.02)
    assert np.allclose(sol.kr(), remodelling_jacobian(xi, 0.02, 1.2, 0.12, 0.02))


def test_theta_half_keeps_the_discrete_steady_state():
    """The explicit half of θ = 1/2 (numpy two-point operator) is FiPy's DiffusionTerm: the θ = 1
    discrete steady state of the manufactured problem stays stationary under θ = 1/2 steps."""
    p = dataclasses.replace(Physics(), decay_xi=0.5, decay_zeta=0.5, inhibition_xi=0.2,
                            activation_zeta=0.2)
    reference = (0.1, 0.01)
    fields = [(0.1, (0.03, 0.02)), (0.05, (0.02, -0.01)), (1.0, (0.02, 0.01)), (0.1, (0.05, 0.0))]
    mesh = build_mesh(MeshSpec(radius=1.0, cell_size=0.2))
    (s_xi, s_zeta), xi_e, zeta_e, phi_e, alpha_e = _manufactured_sources(p, mesh, 1.0, fields, reference)
    steady = SpeciesSolver(mesh, p, xi0=xi_e, zeta0=zeta_e, reference=reference)
    steady.set_sources(s_xi, s_zeta)
    for _ in range(80):
        info = steady.solve_step(1e6, alpha_e, phi_e, sweeps=1)
        steady.accept()
        if info["change"] < 1e-12:
            break
    state = dict(steady.state(), alpha=alpha_e)
    half = SpeciesSolver(mesh, p, xi0=xi_e, zeta0=zeta_e, reference=reference, theta=0.5)
    half.set_sources(s_xi, s_zeta)
    half.set_state(state)
    for _ in range(3):
        half.solve_step(0.05, alpha_e, phi_e, sweeps=10, tolerance=1e-12)
        half.accept()
    assert np.abs(half.state()["xi"] - state["xi"]).max() < 1e-10
    assert np.abs(half.state()["zeta"] - state["zeta"]).max() < 1e-10
    assert np.abs(state["xi"] - xi_e).max() > 1e-5          # not trivially the exact field
