"""The whole coupled step (FiPy species ⇄ finite-volume mechanics, staggered sweeps) against the
dispersion relation of the model guide: one Bessel mode on a disk grows at s(k).

The homogeneous coupled tests (well-mixed limit, Kelvin–Voigt creep) cannot see the sign of the
coupling in the species, μ_i = f′(n_i) − w_i (φ − 1): on a uniform state φ − 1 is uniform and drives no
flux.  A mode can: the coupling lowers the species' curvature by w wᵀ/(4G) (model guide §6), so with the
sign flipped the mode that grows at s(k) here would decay.
"""
import numpy as np
import pytest
from scipy.special import jv

from fipy_rafts import MeshSpec, build_mesh
from fipy_rafts.scene import scene_from_dict
from fipy_rafts.simulation import Simulation
from fipy_rafts.stability import growth_matrix, growth_rate

J1_ZERO_2 = 7.015586669815619      # second zero of J1: J0(k r) has no radial flux at r = R
BASE = (0.5, 0.0)                  # xi, zeta of the uniform state (f'(1/2) = 0)


def mode_scene(radius):
    """No reactions, no ligand, no outer pressure, K_r = 1: the base state is an exact steady state."""
    return scene_from_dict({
        "scene": {"name": "mode", "model": "full"},
        "mesh": {"radius": radius, "cell_size": 0.08},
        "parameters": {"outer_pressure": 0.0, "density_ratio": 1.0, "decay_xi": 0.0, "decay_zeta": 0.0,
                       "inhibition_xi": 0.0, "activation_zeta": 0.0, "young_modulus": "5 MPa"},
        "ligand": {"kernel": "none"},
        "initial": {"xi": BASE[0], "zeta": BASE[1]},
        "time": {"adaptive": False, "growth_limit": 0.0, "end": 1.0},
        "solver": {"coupling_tolerance": 1e-9, "max_sweeps": 40},
        "output": {"figures": False, "vtu": False, "log_interval": 1e9},
    })


def test_coupled_mode_grows_at_the_dispersion_relation():
    radius = 1.0
    k = J1_ZERO_2 / radius
    scene = mode_scene(radius)
    P = scene.parameters
    eta = scene.viscosity.eta0
    s_ref = float(growth_rate(P, *BASE, [k], xi0=BASE[0], zeta0=BASE[1], viscosity=eta)[0])
    values, vectors = np.linalg.eig(growth_matrix(P, *BASE, np.array([k]), xi0=BASE[0], zeta0=BASE[1])[0])
    v = vectors[:, int(np.argmax(values.real))].real
    # without the coupling the same mode grows twelve times slower (and with its sign flipped it decays):
    # the test measures the coupling, not the well
    w = np.array(P.couplings)
    curvature = growth_matrix(P, *BASE, np.array([k]), xi0=BASE[0], zeta0=BASE[1])[0] / (-P.mobility_xi * k ** 2)
    uncoupled = curvature + np.outer(w, w) / (4 * P.shear_modulus)
    assert s_ref > 0 and np.max(np.linalg.eigvals(-P.mobility_xi * k ** 2 * uncoupled).real) < 0.1 * s_ref
    flipped = uncoupled + np.outer(w, w) / (4 * P.shear_modulus)
    assert np.max(np.linalg.eigvals(-P.mobility_xi * k ** 2 * flipped).real) < 0

    mesh = build_mesh(MeshSpec(radius=radius, cell_size=0.08))
    mode = jv(0, k * np.hypot(*mesh.cell_centers.T))
    areas = mesh.cell_areas
    dt = 0.02 / s_ref
    sim = Simulation(scene.replace(time={"dt_initial": dt, "end": 40 * dt}), None, mesh=mesh)
    sim.initialise()
    eps = 1e-4
    state = sim.species.state()
    state["xi"] = BASE[0] + eps * v[0] * mode
    state["zeta"] = BASE[1] + eps * v[1] * mode
    state.pop("psi_xi", None)
    state.pop("psi_zeta", None)
    sim.species.set_state(state)

    def amplitude():
        f = sim.fields()
        d = np.stack([f["xi"] - BASE[0], f["zeta"] - BASE[1]])
        return float(v @ (d @ (areas * mode)) / (areas @ mode ** 2))

    amps = [amplitude()]
    while not sim.done:
        sim.step()
        amps.append(amplitude())
    first = len(amps) // 4                       # the other (decaying) eigenvector is shed first
    measured = np.log(amps[-1] / amps[first]) / (dt * (len(amps) - 1 - first))
    assert measured == pytest.approx(s_ref, rel=0.05), (measured, s_ref)
