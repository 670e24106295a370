"""Staggered stepper: well-mixed limit, restart, acceleration, reductions, hard cases."""
import csv

import numpy as np
import pytest

from fipy_rafts.kinetics import remodelling_jacobian
from fipy_rafts.mesh import MeshSpec, build_mesh
from fipy_rafts.output import RunDirectory
from fipy_rafts.scene import scene_from_dict
from fipy_rafts.simulation import RunStopped, Simulation, run_scene
from fipy_rafts.homogeneous import homogeneous_J0
from fipy_rafts.wellmixed import solve_well_mixed


def small_scene(**sections):
    base = {
        "scene": {"name": "small", "model": "full"},
        "mesh": {"cell_size": "1.0 um"},
        "output": {"figures": False, "vtu": False, "log_interval": 1e9},
    }
    for k, v in sections.items():
        base.setdefault(k, {}).update(v)
    return scene_from_dict(base)


def run_fixed(scene, mesh=None):
    sim = Simulation(scene, None, mesh=mesh)
    sim.initialise()
    sim.evolve()
    return sim


def test_coupled_homogeneous_matches_well_mixed():
    # Uniform source and state: the coupled PDE reduces to the 0D model (species ODEs + homogeneous
    # Kelvin-Voigt balance). Backward Euler at dt = 8, 4, 2 s, Richardson-extrapolated twice (third
    # order), against the well-mixed ODE (Radau, rtol 1e-10). Moderate ligand and a tough membrane keep
    # lambda*dt small enough for the extrapolation to reach 1e-6.
    end = 120.0
    common = dict(ligand={"pattern": "uniform", "amount_ratio": 0.1, "kernel_scale": "60 s"},
                  viscosity={"law": "newtonian", "eta0": "1e9 Pa*s"},
                  solver={"mechanics": "viscous", "coupling_tolerance": 1e-9})
    mesh = build_mesh(MeshSpec(cell_size=1.5))
    runs = []
    for dt in (8.0, 4.0, 2.0):
        sim = run_fixed(small_scene(**dict(common, time={"end": end, "adaptive": False, "dt_initial": dt,
                                                         "scheme": "bdf1"})), mesh)
        f = sim.fields()
        assert np.ptp(f["xi"]) < 1e-10 and np.ptp(f["J0"]) < 1e-8  # stays uniform
        runs.append(np.array([f["xi"].mean(), f["zeta"].mean(), f["J0"].mean()]))
    ref = solve_well_mixed(small_scene(**common).replace(scene={"model": "well-mixed"}), t_eval=[0.0, end])
    exact = np.array([ref.xi[-1], ref.zeta[-1], ref.J0[-1]])
    y1, y2, y4 = runs
    rich = (4 * (2 * y4 - y2) - (2 * y2 - y1)) / 3
    np.testing.assert_array_less(np.abs(rich - exact), 1e-5 * np.abs(exact))
    # backward Euler itself is first order in dt (xi, J0): the error halves with dt
    ratio = np.abs(y2 - exact) / np.abs(y4 - exact)
    assert np.all((ratio[[0, 2]] > 1.7) & (ratio[[0, 2]] < 2.3)), ratio


def test_restart_equals_uninterrupted(tmp_path, monkeypatch):
    # spots and a weak ligand pulse: heterogeneous, but xi stays below the spinodal (no raft burst)
    sc = small_scene(time={"end": "16 s", "dt_initial": "1 s"}, output={"checkpoint_interval": "5 s"},
                     ligand={"kernel_scale": "8 s", "amount_ratio": 0.05})
    full = run_scene(sc, tmp_path / "full")
    # a crash after t = 11 s (the last checkpoint is the one at ~10 s), then --restart
    original = Simulation.write

    def crashing_write(self):
        original(self)
        if self.t > 11.0:
            raise RuntimeError("simulated crash")

    monkeypatch.setattr(Simulation, "write", crashing_write)
    with pytest.raises(RuntimeError, match="simulated crash"):
        run_scene(sc, tmp_path / "cut")
    monkeypatch.setattr(Simulation, "write", original)
    resumed = run_scene(sc, tmp_path / "cut", restart=True)
    a = np.load(sorted((tmp_path / "full" / "snapshots").glob("*.npz"))[-1])
    b = np.load(sorted((tmp_path / "cut" / "snapshots").glob("*.npz"))[-1])
    assert float(a["t"]) == float(b["t"]) == 16.0
    for name in ("field_xi", "field_zeta", "field_phi", "field_ux"):
        np.testing.assert_array_equal(a[name], b[name])
    assert resumed["steps"] == full["steps"]
    # the time series of the resumed run equals the uninterrupted one row by row, value by value (all but
    # the wall clock)
    rows = []
    for folder in ("full", "cut"):
        with open(tmp_path / folder / "timeseries.csv", newline="") as fh:
            rows.append([{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)])
    assert len(rows[0]) == len(rows[1]) > 5
    for k, (a_row, b_row) in enumerate(zip(*rows)):
        assert a_row == b_row, k


def test_accelerated_sweeps_converge_to_the_same_answer():
    # a strongly coupled window: spots pattern, active ligand, soft membrane
    results = {}
    for coupling in ("gauss-seidel", "aitken", "anderson"):
        sc = small_scene(solver={"coupling": coupling, "coupling_tolerance": 1e-9, "max_sweeps": 80},
                         time={"end": "15 s", "dt_initial": "5 s", "adaptive": False},
                         ligand={"amount_ratio": 0.3, "kernel": "step", "kernel_scale": "100 s"},
                         parameters={"young_modulus": "2 MPa", "coupling_reference_modulus": "5 MPa"})
        sim = run_fixed(sc)
        results[coupling] = (sim.fields(), sim.sweeps_total)
    ref = results["gauss-seidel"][0]
    for name in ("aitken", "anderson"):
        for f in ("xi", "phi"):
            np.testing.assert_allclose(results[name][0][f], ref[f], atol=1e-7)
    # (which method needs fewer sweeps is measured by runs/bench_stepper.py, not asserted here)
    assert all(results[name][1] >= 3 for name in results)


def test_quasi_static_reduction_agrees_with_viscous_mechanics():
    out = {}
    for mode in ("viscous", "quasi-static"):
        sc = small_scene(solver={"mechanics": mode}, time={"end": "20 s", "dt_initial": "1 s", "adaptive": False},
                         viscosity={"law": "newtonian", "eta0": "100 Pa*s"})
        out[mode] = run_fixed(sc).fields()
    # eta/(4G) = 1.5e-5 s << dt = 1 s: the viscous correction is O(eta/(G dt)) ~ 1e-5
    np.testing.assert_allclose(out["viscous"]["phi"], out["quasi-static"]["phi"], atol=1e-4)
    np.testing.assert_allclose(out["viscous"]["xi"], out["quasi-static"]["xi"], atol=1e-6)


def test_species_only_scene_has_no_mechanics():
    sc = small_scene(scene={"model": "species"}, time={"end": "10 s", "dt_initial": "1 s"})
    sim = run_fixed(sc)
    assert sim.stepper.mechanics is None
    assert np.all(sim.fields()["phi"] == 1.0)


@pytest.mark.parametrize("overrides, mechanics", [
    ({"viscosity": {"law": "newtonian", "eta0": "1e9 Pa*s"}}, "creep"),
    ({"parameters": {"young_modulus": "2 MPa"}}, "balance"),
    ({"parameters": {"young_modulus": "13 MPa"}}, "balance"),
    ({"parameters": {"outer_pressure": "1.2 MPa"}}, "balance"),
    ({"time": {"dt_initial": "100 s", "end": "150 s"}}, "balance"),  # before the spinodal entry (~198 s)
])
def test_hard_cases_complete_with_the_right_mechanics(overrides, mechanics):
    """Each case runs to time.end (a RunStopped fails the test with its diagnosis), and its membrane is right.

    "balance": eta = 100 Pa s relaxes in eta/(4G) ~ 1e-5 s, so every cell is in the homogeneous balance
    G (J0 - J0^-2) + W/J0 = p_o/K_r at its own xi, zeta (measured: within 1e-6). "creep": eta = 1e9 Pa s
    creeps for minutes; the mean phi follows the well-mixed Kelvin-Voigt ODE (solve_ivp; measured 2.2e-4,
    the mean xi of the spots run and backward-Euler steps differ from the ODE's).
    """
    sections = {"time": {"end": "60 s"}}
    for k, v in overrides.items():
        sections.setdefault(k, {}).update(v)
    scene = small_scene(**sections)
    sim = Simulation(scene, None)
    sim.initialise()
    sim.evolve()
    assert sim.t == scene.time.end
    f = sim.fields()
    assert all(np.all(np.isfinite(f[k])) for k in ("xi", "zeta", "phi"))
    P, ic = scene.parameters, scene.initial
    if mechanics == "balance":
        w_xi, w_zeta = P.couplings
        W = w_xi * (f["xi"] - ic.xi) + w_zeta * (f["zeta"] - ic.zeta)
        Kr = remodelling_jacobian(f["xi"], f["zeta"], P.density_ratio, ic.xi, ic.zeta)
        phi = [1 / homogeneous_J0(P.shear_modulus, P.outer_pressure, w, k) for w, k in zip(W, Kr)]
        np.testing.assert_allclose(f["phi"], phi, atol=1e-5)
    else:
        ode = solve_well_mixed(scene.replace(scene={"model": "well-mixed"}), t_eval=[0.0, scene.time.end])
        assert ode.viscous
        mean_phi = sim.mesh.cell_areas @ f["phi"] / sim.mesh.area
        assert abs(mean_phi - ode.phi[-1]) < 5e-4 and 1 - mean_phi > 0.01     # it has crept by 1.5 %


def test_literal_set_stops_or_runs_without_nan():
    sim = Simulation(small_scene(parameters={"set": "literal"},
                                 time={"end": "1 s", "dt_initial": "1e-3 s", "dt_min": "1e-5 s"}), None)
    sim.initialise()
    try:
        sim.evolve()
    except RunStopped as exc:
        assert "range" in str(exc) or "dt_min" in str(exc) or "non-finite" in str(exc)
        return
    assert np.all(np.isfinite(sim.fields()["xi"]))


def test_fixed_stress_split_converges_to_the_same_answer_in_fewer_sweeps():
    # inside the spinodal (xi = 0.3 with seeded noise, growth time ~0.5 ms): the regime where plain
    # staggering needs many sweeps per step
    out = {}
    for fixed_stress in (False, True):
        sc = small_scene(solver={"fixed_stress": fixed_stress, "coupling": "gauss-seidel",
                                 "coupling_tolerance": 1e-9, "max_sweeps": 200},
                         initial={"xi": 0.3, "noise": 0.01, "noise_seed": 3},
                         mesh={"cell_size": "0.5 um", "radius": "2 um"},
                         time={"end": "2e-2 s", "dt_initial": "5e-3 s", "adaptive": False},
                         ligand={"kernel": "none"})
        sim = run_fixed(sc)
        out[fixed_stress] = (sim.fields(), sim.sweeps_total)
    # same discrete solution: the nonlinear BE system is ill-conditioned in the spinodal, so the two
    # converged iterations (tolerance 1e-9 per sweep) agree to ~5e-7 (measured)
    for f in ("xi", "phi"):
        np.testing.assert_allclose(out[True][0][f], out[False][0][f], atol=2e-6)
    # measured: 41 vs 82 sweeps over 4 steps
    assert out[True][1] <= 0.75 * out[False][1], (out[True][1], out[False][1])
