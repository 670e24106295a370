"""The shared model core against hand-computed or exact values, and its two kept implementations
(analytic tangent / complex step; paper well / general well) against each other."""
import math

import numpy as np
import pytest

from fipy_rafts import kinetics
from fipy_rafts.constitutive import (eta_of_trC, follower_traction, nominal_stress, nominal_stress_and_tangent,
                                     nominal_stress_components)
from fipy_rafts.double_well import DoubleWell, double_well_curvature, double_well_derivative, double_well_energy
from fipy_rafts.homogeneous import creep_rate, homogeneous_J0, homogeneous_residual
from fipy_rafts.mesh import MeshSpec, build_mesh
from fipy_rafts.output import scene_hash
from fipy_rafts.scene import SceneError, scene_from_dict
from fipy_rafts.simulation import Simulation
from fipy_rafts.viscosity import Newtonian, StrainSensitive, ViscosityLaw

EPS = 0.05


def test_double_well_hand_values():
    assert double_well_energy(0.5, EPS) == pytest.approx(1 / (64 * EPS), rel=1e-15)
    assert double_well_derivative(0.25, EPS) == pytest.approx(0.25 * 0.75 * 0.5 / (2 * EPS), rel=1e-15)
    assert double_well_curvature(0.0, EPS) == pytest.approx(1 / (2 * EPS), rel=1e-15)
    spinodal = (3 - math.sqrt(3)) / 6
    assert double_well_curvature(spinodal, EPS) == pytest.approx(0.0, abs=1e-13)


def test_general_double_well_is_the_paper_well_and_splits_exactly():
    n = np.linspace(-0.2, 1.2, 57)
    well = DoubleWell.from_epsilon(EPS)
    np.testing.assert_allclose(well.energy(n), double_well_energy(n, EPS), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(well.derivative(n), double_well_derivative(n, EPS), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(well.curvature(n), double_well_curvature(n, EPS), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(well.convex_derivative(n) + well.concave_derivative(n), well.derivative(n),
                               rtol=1e-13, atol=1e-13)
    assert well.max_concave_curvature == pytest.approx(-double_well_curvature(0.5, EPS), rel=1e-15)


def test_kinetics_thickening_and_remodelling_hand_values():
    assert kinetics.reaction_xi(0.2, 0.1, 1.0, 0.3, 2.0) == pytest.approx(0.2 * (1.0 - 0.3 - 0.2), rel=1e-15)
    assert kinetics.reaction_zeta(0.2, 0.1, 0.5, 4.0) == pytest.approx(0.1 * (-0.5 + 0.8), rel=1e-15)
    assert kinetics.thickening(0.3, 0.05, 5.25, 2.25, 0.1, 0.01) == pytest.approx(5.25 * 0.2 + 2.25 * 0.04,
                                                                                  rel=1e-15)
    assert kinetics.remodelling_jacobian(0.1, 0.01, 1.35, 0.1, 0.01) == 1.0
    assert kinetics.remodelling_jacobian(0.6, 0.4, 1.35, 0.1, 0.01) == pytest.approx(1.0385 / 1.35, rel=1e-15)
    h = 1e-7
    fd = (kinetics.remodelling_jacobian(0.3 + h, 0.1, 1.35, 0.1, 0.01)
          - kinetics.remodelling_jacobian(0.3 - h, 0.1, 1.35, 0.1, 0.01)) / (2 * h)
    assert kinetics.remodelling_jacobian_derivative(0.3, 0.1, 1.35, 0.1, 0.01) == pytest.approx(fd, rel=1e-8)


def homogeneous_stress(lam, G, W, eta=0.0, lam_rate=0.0):
    """P0 of F0 = λ I by hand: [G(λ − λ⁻⁵) + W λ⁻³ + 6 η λ̇/λ²] I."""
    return G * (lam - lam ** -5) + W * lam ** -3 + 6 * eta * lam_rate / lam ** 2


@pytest.mark.parametrize("viscous", [False, True])
def test_both_stress_implementations_on_a_homogeneous_stretch(viscous):
    G, W, eta, lam, lam_old, dt = 5 / 3, 0.7, 0.3, 1.2, 1.15, 0.1
    F = lam * np.eye(2)
    F_old = lam_old * np.eye(2) if viscous else None
    step = dt if viscous else None
    expected = homogeneous_stress(lam, G, W, eta if viscous else 0.0, (lam - lam_old) / dt) * np.eye(2)
    law = Newtonian(eta)
    P, _, eta_out, trC = nominal_stress_and_tangent(F, G, W, law, F_old, step)
    np.testing.assert_allclose(P, expected, rtol=1e-13, atol=1e-13)
    assert trC == pytest.approx(2 * lam ** 2 + lam ** -4, rel=1e-15) and eta_out == pytest.approx(eta)
    np.testing.assert_allclose(nominal_stress(F, G, W, eta, F_old, step), expected, rtol=1e-13, atol=1e-13)


def test_complex_step_stress_and_analytic_tangent_agree():
    """The component form differentiated by complex step is the analytic tangent (viscous, η(tr C))."""
    rng = np.random.default_rng(3)
    F = np.eye(2) + 0.2 * rng.standard_normal((2, 2))
    F_old = np.eye(2) + 0.2 * rng.standard_normal((2, 2))
    G, W, dt, law = 1.3, 0.4, 0.05, StrainSensitive(0.2, 3.0)
    P, A, _, _ = nominal_stress_and_tangent(F, G, W, law, F_old, dt)
    h = 1e-30

    def components(Fc):
        grad_u = Fc - np.eye(2)
        rate = (Fc - F_old) / dt
        Pc, _ = nominal_stress_components(grad_u, rate, W, lambda trC: eta_of_trC(law, trC), G)
        return np.array(Pc)

    np.testing.assert_allclose(components(F.astype(complex)).real, P, rtol=1e-13, atol=1e-14)
    for k in range(2):
        for l in range(2):
            dF = np.zeros((2, 2), dtype=complex)
            dF[k, l] = 1j * h
            np.testing.assert_allclose(components(F + dF).imag / h, A[:, :, k, l], rtol=1e-12, atol=1e-13)


def test_eta_of_trC_complex_step_reads_the_derivative():
    law = StrainSensitive(2.0, 17.35)
    value = eta_of_trC(law, 3.2 + 1e-30j)
    assert value.real == pytest.approx(2.0 * (1 + 17.35 * 0.2), rel=1e-15)
    assert value.imag / 1e-30 == pytest.approx(2.0 * 17.35, rel=1e-15)


def test_follower_traction_hand_value():
    assert follower_traction(0.8, 0.1, 1.21) == pytest.approx(0.8 * 1.1 / 1.21, rel=1e-15)
    # homogeneous F0 = λ I: u_R/R = λ − 1, J0 = λ²: T_R = p_o/λ
    assert follower_traction(0.8, 0.2, 1.44) == pytest.approx(0.8 / 1.2, rel=1e-15)


def test_homogeneous_J0_exact_root_and_creep_rate():
    G, W, Kr, J = 5 / 3, 0.3, 0.9, 1.5
    p_o = Kr * (G * (J - J ** -2) + W / J)                 # built so that J0 = 1.5 is the root
    assert homogeneous_J0(G, p_o, W, Kr) == pytest.approx(J, rel=1e-14)
    assert homogeneous_residual(J, G, p_o, W, Kr) == pytest.approx(0.0, abs=1e-14)
    assert creep_rate(J, G, p_o, W, Kr, eta=0.2) == pytest.approx(0.0, abs=1e-13)
    # off equilibrium: J̇0 = J0 (p_o/K_r − G(J0 − J0⁻²) − W/J0)/(3η), η a number or a law of tr C
    J1, eta = 1.2, 0.25
    by_hand = J1 * (p_o / Kr - G * (J1 - J1 ** -2) - W / J1) / (3 * eta)
    assert creep_rate(J1, G, p_o, W, Kr, eta) == pytest.approx(by_hand, rel=1e-15)
    assert creep_rate(J1, G, p_o, W, Kr, lambda trC: eta + 0 * trC) == pytest.approx(by_hand, rel=1e-15)


def test_the_retired_solver_key():
    """[scene] solver: "staggered" (written in earlier resolved scenes) is accepted and hashes as absent;
    another value is refused with a message naming the way to run the baseline."""
    old = scene_from_dict({"scene": {"name": "x", "solver": "staggered"}})
    assert old == scene_from_dict({"scene": {"name": "x"}})
    text = old.to_toml()
    assert scene_hash(text.replace("[scene]\n", '[scene]\nsolver = "staggered"\n', 1)) == scene_hash(text)
    with pytest.raises(SceneError, match="scene.solver.*fipy-rafts compare"):
        scene_from_dict({"scene": {"solver": "monolithic"}})


class _CubicLaw(ViscosityLaw):
    """η = η0 (tr C)³: neither Newtonian nor strain-sensitive."""
    name = "cubic-test"
    strain_dependent = True

    def __init__(self, eta0):
        self.eta0 = eta0

    def value(self, trC):
        return self.eta0 * np.asarray(trC, dtype=float) ** 3

    def derivative(self, trC):
        return 3 * self.eta0 * np.asarray(trC, dtype=float) ** 2


def test_observe_reports_the_viscosity_law_of_the_run():
    scene = scene_from_dict({"scene": {"name": "law"}, "mesh": {"cell_size": "2 um"},
                             "ligand": {"pattern": "uniform"}, "time": {"end": "2 s", "dt_initial": "1 s", "adaptive": False},
                             "output": {"figures": False, "vtu": False, "log_interval": 1e9}})
    sim = Simulation(scene, None, mesh=build_mesh(MeshSpec(cell_size=2.0), cache=False))
    sim.initialise()
    sim.evolve()
    sim.law = _CubicLaw(1e-4)
    row = sim.observe(0.0, None)
    f = sim.fields()
    weights = np.asarray(sim.mesh.cell_areas) * (1 + np.tanh(50.0 * (f["phi"] - 1.1)))
    mean_eta = float(np.sum(weights * f["Kr"] * 1e-4 * f["trC"] ** 3) / np.sum(weights))
    assert row["raft_viscosity"] == pytest.approx(mean_eta, rel=1e-12)
    assert row["raft_viscosity_ratio"] == pytest.approx(mean_eta / (1e-4 * 27.0), rel=1e-12)
    # the free energy column is the total, elastic part included
    elastic = float(np.sum(sim.mesh.cell_areas * 0.5 * scene.parameters.shear_modulus * (f["trC"] - 3.0)))
    others = sim.species.free_energy(f["phi"])["free_energy_total"]
    assert elastic > 0 and row["free_energy"] == pytest.approx(elastic + others, rel=1e-12)


def test_a_registered_law_is_chosen_by_name_in_a_scene(monkeypatch):
    """A law a script registers (fipy_rafts.viscosity.register) is a valid ``viscosity.law`` and
    make_law builds it from the scene; an unknown name is still one line with the allowed names."""
    from fipy_rafts import viscosity

    monkeypatch.setattr(viscosity, "LAWS", dict(viscosity.LAWS))

    @viscosity.register("cubic")
    class Cubic(_CubicLaw):
        def __init__(self, config):
            super().__init__(config.eta0)

    scene = scene_from_dict({"scene": {"name": "law"}, "viscosity": {"law": "cubic", "eta0": "100 Pa*s"}})
    law = viscosity.make_law(scene.viscosity)
    assert isinstance(law, Cubic) and law.value(np.array(2.0)) == pytest.approx(1e-4 * 8, rel=1e-15)
    with pytest.raises(SceneError, match="'quartic' is not one of newtonian, strain-sensitive, cubic"):
        scene_from_dict({"scene": {"name": "law"}, "viscosity": {"law": "quartic"}})
