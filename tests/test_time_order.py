"""Second-order time stepping (time.scheme = "bdf2"): observed orders, error control, energy, mass.

Each order test runs three fixed step sizes (Δt, Δt/2, Δt/4) and declares the expected order; the
observed order is the least-squares slope of log(error) against log(Δt).  References: the
well-mixed ODEs (scipy), the homogeneous Kelvin–Voigt creep ODE, the exact exponential of the
discrete linear operator (a single mode in the linear regime), and self-convergence on a fixed mesh
(a nonlinear Cahn–Hilliard window).
"""
import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.linalg import expm
from scipy.sparse.linalg import spsolve

from fipy_rafts import MeshSpec, build_mesh
from fipy_rafts.bdf import bdf_step
from fipy_rafts.scene import Physics, scene_from_dict
from fipy_rafts.simulation import Simulation
from fipy_rafts.double_well import DoubleWell
from fipy_rafts.species import CahnHilliard, SpeciesSolver, _TwoPointOperator
from fipy_rafts.wellmixed import solve_well_mixed

rate = 2.0            # the declared order of BDF2


def observed_order(dts, errors):
    return float(np.polyfit(np.log(dts), np.log(errors), 1)[0])


def small_scene(**sections):
    base = {"scene": {"name": "small", "model": "full"}, "mesh": {"cell_size": "1.5 um"},
            "output": {"figures": False, "vtu": False, "log_interval": 1e9}}
    for k, v in sections.items():
        base.setdefault(k, {}).update(v)
    return scene_from_dict(base)


def run(scene, mesh):
    sim = Simulation(scene, None, mesh=mesh)
    sim.initialise()
    sim.evolve()
    return sim


@pytest.fixture(scope="module")
def coarse_disk():
    return build_mesh(MeshSpec(cell_size=1.5))


# ------------------------------------------------------------------ the coupled step
def _homogeneous_errors(common, dts, end, coarse_disk):
    ref = solve_well_mixed(small_scene(**common).replace(scene={"model": "well-mixed"}), t_eval=[0.0, end])
    exact = np.array([ref.xi[-1], ref.zeta[-1], ref.J0[-1]])
    errors = []
    for dt in dts:
        scene = small_scene(**dict(common, time={"end": end, "adaptive": False, "dt_initial": dt, "scheme": "bdf2"}))
        f = run(scene, coarse_disk).fields()
        assert np.ptp(f["xi"]) < 1e-10 and np.ptp(f["J0"]) < 1e-8        # stays uniform
        errors.append(np.abs(np.array([f["xi"].mean(), f["zeta"].mean(), f["J0"].mean()]) - exact))
    return np.array(errors), exact


def test_coupled_well_mixed_limit_is_second_order(coarse_disk):
    # uniform ligand, uniform state: the coupled PDE is the 0D model (species ODEs + homogeneous
    # Kelvin-Voigt balance); a tough membrane keeps the creep resolved at these steps
    common = dict(ligand={"pattern": "uniform", "amount_ratio": 0.1, "kernel_scale": "60 s"},
                  viscosity={"law": "newtonian", "eta0": "1e9 Pa*s"},
                  solver={"mechanics": "viscous", "coupling_tolerance": 1e-10})
    dts = [4.0, 2.0, 1.0]
    errors, exact = _homogeneous_errors(common, dts, 120.0, coarse_disk)
    for i, name in enumerate(("xi", "zeta", "J0")):
        order = observed_order(dts, errors[:, i])
        assert order >= rate - 0.1, (name, order, errors[:, i])
    assert np.all(errors[-1] < 1e-4 * np.abs(exact))            # measured: xi 6e-6 of 0.1


def test_coupled_kelvin_voigt_creep_is_second_order(coarse_disk):
    # no ligand: the membrane creeps from rest to its equilibrium under the follower pressure,
    # J0(t) from 3 eta dJ0/dt / J0 = p_o/K_r - G (J0 - 1/J0^2) - W/J0 (strain-sensitive eta)
    common = dict(ligand={"kernel": "none"}, viscosity={"law": "strain-sensitive", "eta0": "3e8 Pa*s"},
                  solver={"mechanics": "viscous", "coupling_tolerance": 1e-11})
    dts = [20.0, 10.0, 5.0]
    errors, exact = _homogeneous_errors(common, dts, 200.0, coarse_disk)
    assert abs(exact[2] - 1.0) > 0.05                                      # it did creep
    order = observed_order(dts, errors[:, 2])
    assert order >= rate - 0.1, (order, errors[:, 2])


# ------------------------------------------------------------------ species
def _linear_operator(mesh, mobility, curvature, gamma):
    """The semi-discrete linearised CH operator A (dn/dt = A n) of the two-point FV scheme."""
    op = _TwoPointOperator(mesh.fipy)
    n = mesh.n_cells
    L, R, w, V = op.left, op.right, op.weights, op.volumes
    K = sp.coo_matrix((np.concatenate([-w, -w, w, w]), (np.concatenate([L, R, L, R]), np.concatenate([R, L, L, R]))),
                      shape=(n, n)).toarray()                 # stiffness: (K v)_c = sum w (v_c - v_nb)
    Vinv = np.diag(1.0 / V)
    return -mobility * Vinv @ K @ (curvature * np.eye(n) + gamma * Vinv @ K)


def test_single_mode_growth_is_second_order():
    # xi = 1/2 + 1e-6 J0(k r): the linear regime, against the exact exponential of the discrete operator
    p = dataclasses.replace(Physics(), density_ratio=1.0)
    well = DoubleWell.from_epsilon(p.epsilon)
    mesh = build_mesh(MeshSpec(radius=1.0, cell_size=0.12))
    A = _linear_operator(mesh, p.mobility_xi, well.curvature(0.5), p.gamma)
    values, vectors = np.linalg.eig(A)
    top = int(np.argmax(values.real))
    s = float(values[top].real)                  # the fastest discrete mode (close to J0(k r), k ≈ 7)
    x0 = 1e-6 * vectors[:, top].real / np.max(np.abs(vectors[:, top].real))
    T = 2.0 / s
    exact = expm(A * T) @ x0
    np.testing.assert_allclose(exact, np.exp(s * T) * x0, rtol=0, atol=1e-9 * np.max(np.abs(exact)))
    dts = [T / 40, T / 80, T / 160]
    errors = []
    for dt in dts:
        sol = SpeciesSolver(mesh, p, xi0=0.5 + x0, zeta0=0.0, include_zeta=False, reactions=False,
                            reference=(0.5, 0.0))
        for i in range(int(round(T / dt))):
            bdf = bdf_step(1, dt) if i == 0 else bdf_step(2, dt, dt)
            assert sol.solve_step(dt, 0.0, 1.0, sweeps=10, tolerance=1e-16, bdf=bdf)["sweeps"] <= 10
            sol.accept()
        errors.append(np.max(np.abs(np.asarray(sol.xi.value) - 0.5 - exact)))
    assert np.max(np.abs(exact)) > 3 * np.max(np.abs(x0))                 # the mode grew
    order = observed_order(dts, errors)
    assert order >= rate - 0.1, (order, errors)


def _square_ch(mesh, scheme="bdf2"):
    x, y = mesh.cell_centers.T
    n0 = 0.5 + 0.05 * np.cos(np.pi * x / 10) * np.cos(np.pi * y / 20) + 0.03 * np.sin(np.pi * (x + y) / 20)
    # interface width ~ (2 kappa / h)^(1/2) = 2.8: resolved by the 1-unit cells
    return CahnHilliard(mesh, mobility=1.0, well_height=1.0, gradient_coefficient=4.0, n0=n0, time_scheme=scheme,
                        sweep_tolerance=1e-12)


def test_nonlinear_cahn_hilliard_window_is_second_order():
    # self-convergence on a fixed mesh through the nonlinear growth of a smooth perturbation to
    # saturation (range of n from 0.16 to 0.5)
    mesh = build_mesh(MeshSpec(shape="square", radius=10.0, cell_size=1.0))
    T = 30.0
    dts = [0.75, 0.375, 0.1875]
    fields = []
    for dt in dts:
        ch = _square_ch(mesh)
        for _ in range(int(round(T / dt))):
            ch.step(dt)
        fields.append(np.array(ch.n.value))
    assert np.ptp(fields[-1]) > 3 * np.ptp(_square_ch(mesh).n.value)
    differences = [np.max(np.abs(fields[i] - fields[i + 1])) for i in range(2)]
    order = float(np.log2(differences[0] / differences[1]))
    assert order >= rate - 0.1, (order, differences)


# ------------------------------------------------------------------ error control
def test_adaptive_error_decreases_with_the_tolerance_and_stays_near_it(coarse_disk):
    common = dict(ligand={"pattern": "uniform", "amount_ratio": 0.1, "kernel_scale": "60 s"},
                  viscosity={"law": "newtonian", "eta0": "1e9 Pa*s"},
                  solver={"mechanics": "viscous", "coupling_tolerance": 1e-9, "newton_tolerance": 1e-11})
    end = 120.0
    ref = solve_well_mixed(small_scene(**common).replace(scene={"model": "well-mixed"}), t_eval=[0.0, end])
    exact = np.array([ref.xi[-1], ref.zeta[-1], ref.J0[-1]])
    # the tolerance bounds the local error of each step; the global error is the sum of the N
    # local errors (N steps), so it grows like tolerance^(2/3) for BDF2: measured global/tolerance =
    # 2.1, 6.8, 18 at tolerances 1e-3, 1e-4, 1e-5 (43 at 1e-6)
    errors, steps = [], []
    tolerances = [1e-3, 1e-4, 1e-5]
    for tol in tolerances:
        scene = small_scene(**dict(common, time={"end": end, "tolerance": tol, "scheme": "bdf2", "dt_initial": 1.0,
                                                 "dt_max": 60.0}))
        sim = run(scene, coarse_disk)
        f = sim.fields()
        errors.append(np.max(np.abs(np.array([f["xi"].mean(), f["zeta"].mean(), f["J0"].mean()]) - exact)))
        steps.append(sim.accepted)
    assert errors[0] > errors[1] > errors[2], errors
    for tol, err, n in zip(tolerances, errors, steps):
        assert err <= n * tol, (tol, err, n)                   # at most the sum of the local errors
    assert errors[1] <= 10 * tolerances[1]
    assert steps[0] < steps[1] < steps[2]
    # efficiency (regression value): the Milne factor C_c/(C_c + Π/3!) (2/11 at constant steps) makes the
    # estimate the local error itself; 22 accepted steps at 1e-5 (measured), 34 with the raw predictor
    # difference as the estimate (a needlessly cautious controller), so a band of ±3 catches that
    assert 19 <= steps[2] <= 25, steps


# ------------------------------------------------------------------ mass and energy at large steps
def _h_minus_one(mesh, mobility):
    """‖v‖²_{H⁻¹} = (v, K_M⁻¹ v) for zero-mean v, K_M the mobility-weighted FV stiffness."""
    op = _TwoPointOperator(mesh.fipy)
    n = mesh.n_cells
    L, R, w, V = op.left, op.right, mobility * op.weights, op.volumes
    K = sp.coo_matrix((np.concatenate([-w, -w, w, w]), (np.concatenate([L, R, L, R]), np.concatenate([R, L, L, R]))),
                      shape=(n, n))
    bordered = sp.bmat([[K, sp.csr_matrix(V[:, None])], [sp.csr_matrix(V[None, :]), None]]).tocsc()

    def norm2(v):
        x = spsolve(bordered, np.concatenate([V * v, [0.0]]))[:n]
        return float(V @ (v * x))
    return norm2


@pytest.mark.parametrize("scheme", ["convex-split", "stabilized"])
def test_bdf2_at_100x_the_growth_time_conserves_mass_and_its_modified_energy(scheme):
    # the modified energy of BDF2 (Yan, Chen, Wang & Wise 2018):
    #   E~ = E(n_{k+1}) + |n_{k+1} - n_k|^2_{H^-1} / (4 dt) + (S/2) |n_{k+1} - n_k|^2
    # S the concave curvature (convex split) or the stabilisation constant
    p = dataclasses.replace(Physics(), density_ratio=1.0)
    well = DoubleWell.from_epsilon(p.epsilon)
    s_max = p.mobility_xi * well.max_concave_curvature ** 2 / (4 * p.gamma)      # 4375 /s at xi = 1/2
    dt = 100.0 / s_max
    mesh = build_mesh(MeshSpec(radius=1.0, cell_size=0.12))
    rng = np.random.default_rng(7)
    n = mesh.n_cells
    sol = SpeciesSolver(mesh, p, xi0=0.5 + 0.05 * rng.standard_normal(n), zeta0=0.3 + 0.05 * rng.standard_normal(n),
                        reactions=False, scheme=scheme)
    S = well.max_concave_curvature if scheme == "convex-split" else 2 * well.max_concave_curvature
    hm1 = _h_minus_one(mesh, p.mobility_xi)
    V = mesh.cell_areas
    d0 = sol.diagnostics()
    energy, modified = [d0["free_energy_total"]], []
    previous = [np.array(sol.xi.value), np.array(sol.zeta.value)]
    for k in range(30):
        bdf = bdf_step(1, dt) if k == 0 else bdf_step(2, dt, dt)
        assert sol.solve_step(dt, 0.0, 1.0, sweeps=50, tolerance=1e-10, bdf=bdf)["converged"]
        sol.accept()
        new = [np.array(sol.xi.value), np.array(sol.zeta.value)]
        e = sol.diagnostics()["free_energy_total"]
        energy.append(e)
        modified.append(e + sum(hm1(a - b) / (4 * dt) + 0.5 * S * float(V @ (a - b) ** 2)
                                for a, b in zip(new, previous)))
        previous = new
    d = sol.diagnostics()
    for name in ("total_xi", "total_zeta"):
        assert abs(d[name] - d0[name]) <= 1e-12 * abs(d0[name]), name
    assert np.all(np.diff(modified) <= 1e-12 * abs(energy[0])), np.diff(modified).max()
    # the free energy itself may rise within a step: measured at most 1e-4 (convex split) and
    # 7.4e-3 (stabilised) of E0 here
    assert np.max(np.diff(energy)) <= (1e-3 if scheme == "convex-split" else 1e-2) * abs(energy[0])
    assert energy[-1] < 0.5 * energy[0] and -0.05 < d["min_xi"] and d["max_xi"] < 1.05
