"""Staggered stepper: well-mixed limit, restart, acceleration, reductions, hard cases."""
import numpy as np
import pytest

from fipy_rafts.mesh import MeshSpec, build_mesh
from fipy_rafts.output import RunDirectory
from fipy_rafts.scene import scene_from_dict
from fipy_rafts.simulation import RunStopped, Simulation, run_scene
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
    # uniform source, uniform state: the coupled PDE reduces to the 0D model. Backward Euler at dt and
    # dt/2, Richardson-extrapolated (second order), against the well-mixed ODE (Radau, rtol 1e-10).
    common = dict(ligand={"pattern": "uniform", "amount_ratio": 0.3}, time={"end": "240 s", "adaptive": False},
                  viscosity={"law": "newtonian", "eta0": "1e8 Pa*s"}, solver={"mechanics": "viscous"})
    mesh = build_mesh(MeshSpec(cell_size=1.0))
    runs = []
    for dt in (2.0, 1.0):
        sc = small_scene(**common, **{"time": {"end": "240 s", "adaptive": False, "dt_initial": dt}})
        sim = run_fixed(sc, mesh)
        f = sim.fields()
        runs.append((f["xi"].mean(), f["zeta"].mean(), f["J0"].mean(), np.ptp(f["xi"]), np.ptp(f["J0"])))
    ref = solve_well_mixed(small_scene(**common).replace(scene={"model": "well-mixed"}), t_eval=[0.0, 240.0])
    (x1, z1, j1, px, pj), (x2, z2, j2, _, _) = runs
    assert px < 1e-10 and pj < 1e-8  # stays uniform
    for coarse, fine, exact in ((x1, x2, ref.xi[-1]), (z1, z2, ref.zeta[-1]), (j1, j2, ref.J0[-1])):
        rich = 2 * fine - coarse
        assert abs(rich - exact) <= 1e-5 * abs(exact), (coarse, fine, rich, exact)
        # and backward Euler itself is first order: halving dt halves the error
        assert 1.6 < abs(coarse - exact) / abs(fine - exact) < 2.4


def test_restart_equals_uninterrupted(tmp_path):
    sc = small_scene(time={"end": "40 s", "dt_initial": "0.5 s"}, output={"checkpoint_interval": "15 s"})
    full = run_scene(sc, tmp_path / "full")
    # interrupted: run to 20 s (checkpoint at ~15 s), then resume with the original end time
    short = sc.replace(time={"end": 20.0})
    run_scene(short, tmp_path / "cut")
    resumed = run_scene(sc, tmp_path / "cut", restart=True)
    a = np.load(sorted((tmp_path / "full" / "snapshots").glob("*.npz"))[-1])
    b = np.load(sorted((tmp_path / "cut" / "snapshots").glob("*.npz"))[-1])
    assert float(a["t"]) == float(b["t"]) == 40.0
    for name in ("field_xi", "field_zeta", "field_phi"):
        np.testing.assert_allclose(a[name], b[name], rtol=0, atol=1e-12)
    assert resumed["steps"] == full["steps"]


def test_accelerated_sweeps_converge_to_the_same_answer():
    # a strongly coupled window: spots pattern, active ligand, soft membrane
    results = {}
    for coupling in ("gauss-seidel", "aitken", "anderson"):
        sc = small_scene(solver={"coupling": coupling, "coupling_tolerance": 1e-9, "max_sweeps": 80},
                         time={"end": "30 s", "dt_initial": "5 s", "adaptive": False},
                         ligand={"amount_ratio": 2.0, "kernel": "step", "kernel_scale": "100 s"},
                         parameters={"young_modulus": "2 MPa", "coupling_scaling": "fixed"})
        sim = run_fixed(sc)
        results[coupling] = (sim.fields(), sim.sweeps_total)
    ref = results["gauss-seidel"][0]
    for name in ("aitken", "anderson"):
        for f in ("xi", "phi"):
            np.testing.assert_allclose(results[name][0][f], ref[f], atol=1e-7)
    assert results["anderson"][1] <= results["gauss-seidel"][1]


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


@pytest.mark.parametrize("overrides", [
    {"viscosity": {"law": "newtonian", "eta0": "1e9 Pa*s"}},
    {"parameters": {"young_modulus": "2 MPa"}},
    {"parameters": {"young_modulus": "13 MPa"}},
    {"parameters": {"outer_pressure": "1.2 MPa"}},
    {"time": {"dt_initial": "100 s", "end": "200 s"}},
])
def test_hard_cases_run_or_stop_with_diagnosis(overrides):
    sections = {"time": {"end": "60 s"}}
    for k, v in overrides.items():
        sections.setdefault(k, {}).update(v)
    sim = Simulation(small_scene(**sections), None)
    sim.initialise()
    try:
        sim.evolve()
    except RunStopped as exc:
        assert str(exc)
        return
    f = sim.fields()
    assert all(np.all(np.isfinite(f[k])) for k in ("xi", "zeta", "phi"))


def test_literal_set_stops_or_runs_without_nan():
    sim = Simulation(small_scene(parameters={"set": "literal"}, time={"end": "1 s", "dt_initial": "1e-3 s"}), None)
    sim.initialise()
    try:
        sim.evolve()
    except RunStopped as exc:
        assert "range" in str(exc) or "dt_min" in str(exc) or "non-finite" in str(exc)
        return
    assert np.all(np.isfinite(sim.fields()["xi"]))
