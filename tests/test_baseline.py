"""Checks of the monolithic P1 baseline (fipy_rafts.baseline) against exact solutions.

model guide §9: homogeneous follower-traction state, Kelvin–Voigt creep, well-mixed
species ODEs, manufactured solution of the mechanics block, plus the exactness of
the complex-step Jacobian and Newton's quadratic convergence.
"""
import numpy as np
import pytest

from fipy_rafts import kinetics
from fipy_rafts.bdf import bdf_step
from fipy_rafts.baseline.verification import mms_errors, time_series_errors
from fipy_rafts.homogeneous import homogeneous_J0
from fipy_rafts.baseline import LinearSolverOptions, MonolithicSolver, homogeneous_curve
from fipy_rafts.compare import run_monolithic
from fipy_rafts.mesh import MeshSpec, build_mesh
from fipy_rafts.scene import scene_from_dict
from fipy_rafts.step_control import StepFailure, StepStop


@pytest.fixture(scope="module")
def coarse_mesh():
    return build_mesh(MeshSpec(cell_size=1.5))


@pytest.fixture(scope="module")
def mms_meshes():
    return [build_mesh(MeshSpec(cell_size=c)) for c in (1.0, 0.5, 0.25)]


def observed_rates(hs, errors):
    hs, errors = np.asarray(hs), np.asarray(errors)
    return np.log(errors[:-1] / errors[1:]) / np.log(hs[:-1] / hs[1:])


def convergence_orders(r):
    """p_k = log(r_{k+1}/r_k) / log(r_k/r_{k-1}) for a sequence of errors/residuals."""
    r = np.asarray(r, dtype=float)
    return np.log(r[2:] / r[1:-1]) / np.log(r[1:-1] / r[:-2])


# ------------------------------------------------------------------ homogeneous state
@pytest.mark.parametrize("po, xi", [(0.8, 0.1), (0.8, 0.3), (0.3, 0.45)])
def test_homogeneous_follower_state(coarse_mesh, po, xi):
    """G(J0 − J0⁻²) + W/J0 = p_o/K_r, φ = 1/J0, uniform, to round-off (species held at ξ)."""
    sc = scene_from_dict({"scene": {"model": "mechanics"}, "parameters": {"outer_pressure": po},
                          "viscosity": {"law": "newtonian", "eta0": 0.0}})
    s = MonolithicSolver(coarse_mesh, sc)
    s.set_fields(xi=xi)
    info = s.step(1.0)
    assert info.converged
    p = sc.parameters
    w_xi, w_zeta = p.couplings
    W = w_xi * (xi - sc.initial.xi)
    Kr = kinetics.remodelling_jacobian(xi, sc.initial.zeta, p.density_ratio, sc.initial.xi, sc.initial.zeta)
    J = homogeneous_J0(p.shear_modulus, po, W, Kr)
    cells = s.cell_fields()
    assert np.max(np.abs(cells["J0"] - J)) < 1e-12
    assert np.max(np.abs(cells["phi"] - 1 / J)) < 1e-12
    assert np.max(np.abs(cells["trC"] - (2 * J + J ** -2))) < 1e-11
    assert np.max(np.abs(s.lam)) < 1e-10          # balanced load: no constraint reaction
    if xi == 0.1 and po == 0.8:
        assert abs(1 / J - 0.8416) < 5e-4          # model guide §9: E = 5 MPa, p_o = 0.8 MPa -> phi ~ 0.84


# ------------------------------------------------------------------ creep
@pytest.mark.parametrize("viscosity, scheme, rate", [
    ({"law": "newtonian", "eta0": 2.0}, "bdf1", 1.0),
    ({"law": "newtonian", "eta0": 2.0}, "bdf2", 2.0),
    ({"law": "strain-sensitive", "eta0": 2.0, "tau": 5.0}, "bdf2", 2.0),
])
def test_homogeneous_creep(coarse_mesh, viscosity, scheme, rate):
    """3η(tr C) J̇0/J0 = p_o/K_r − G(J0 − J0⁻²) − W/J0 from J0 = 1 (sudden load): the FE J0(t)
    converges to the Radau solution at the scheme's order in Δt."""
    sc = scene_from_dict({"ligand": {"kernel": "none", "pattern": "uniform"}, "time": {"adaptive": False},
                          "viscosity": viscosity, "parameters": {"decay_xi": 0.0, "decay_zeta": 0.0}})
    samples = [0.4, 1.0, 2.0]
    ref = homogeneous_curve(sc, samples)["J0"]
    assert ref[-1] > 1.12                          # a real creep, far from J0 = 1
    dts = [0.2, 0.1, 0.05]
    errors, spread = time_series_errors(coarse_mesh, sc, scheme, dts, samples, ["J0"])
    errors = errors[:, 0]
    assert spread[0] < 1e-12                       # stays homogeneous
    orders = observed_rates(dts, errors)
    assert np.all(orders > rate - 0.2), (errors, orders)
    assert errors[-1] < (2e-3 if rate == 1.0 else 2e-4)


# ------------------------------------------------------------------ well-mixed limit
@pytest.mark.parametrize("scheme, rate", [("bdf2", 2.0)])
def test_well_mixed_species(coarse_mesh, scheme, rate):
    """Uniform source and state: the mean ξ, ζ follow ξ̇ = ξ(α − δ_ξ − β_ξζ ζ), ζ̇ = ζ(−δ_ζ + β_ζξ ξ)
    and J0 the homogeneous balance with W(t), K_r(t); error ∝ Δt^2 against Radau (rtol 1e-11)."""
    sc = scene_from_dict({"ligand": {"pattern": "uniform", "kernel_scale": 100.0, "amount_ratio": 0.3},
                          "time": {"adaptive": False}})
    samples = [100.0, 200.0]
    ref = homogeneous_curve(sc, samples)
    assert ref["xi"][-1] > 0.18 and ref["zeta"][-1] > 0.013   # the kinetics actually move
    dts = [10.0, 5.0, 2.5]
    errors, spread = time_series_errors(coarse_mesh, sc, scheme, dts, samples, ["xi", "zeta", "J0"])
    assert spread[0] < 1e-10 and spread[2] < 1e-10   # stays homogeneous
    for k in range(3):
        orders = observed_rates(dts, errors[:, k])
        assert np.all(orders > rate - 0.2), (k, errors, orders)
    assert np.max(errors[-1]) < 2e-4


# ------------------------------------------------------------------ manufactured mechanics
def test_manufactured_mechanics_dead_rim_load(mms_meshes):
    """Finite strain (|∇u| ~ 0.13), K_r and W from a wavy ξ, rigid modes removed, manufactured
    body force and rim traction (p_o = 0): P1 orders 2 (L2) and 1 (H1)."""
    rate_l2, rate_h1 = 2.0, 1.0
    r = mms_errors(mms_meshes, outer_pressure=0.0)
    hs, l2, h1 = r["h"], r["l2"], r["h1"]
    assert np.all(observed_rates(hs, l2) > rate_l2 - 0.2), (l2, observed_rates(hs, l2))
    assert np.all(observed_rates(hs, h1) > rate_h1 - 0.1), (h1, observed_rates(hs, h1))
    assert l2[-1] / l2[0] < 0.1


def test_manufactured_mechanics_follower_rim_load(mms_meshes):
    """Same with the follower traction p_o (1 + u_R/R)/J0 (p_o = 0.5 MPa), det F0 on the rim from
    the patch-recovered gradient: orders 2 (L2, and at the nodes) and 1 (H1)."""
    rate_l2, rate_h1 = 2.0, 1.0
    r = mms_errors(mms_meshes, outer_pressure=0.5)
    hs, l2, h1, nodal = r["h"], r["l2"], r["h1"], r["nodal"]
    assert np.all(observed_rates(hs, l2) > rate_l2 - 0.2), (l2, observed_rates(hs, l2))
    assert np.all(observed_rates(hs, nodal) > rate_l2 - 0.2), (nodal, observed_rates(hs, nodal))
    assert np.all(observed_rates(hs, h1) > rate_h1 - 0.1)
    # the cell phi of the observables (recovered gradient) is second order in the max norm, rim included
    # (measured 1.9, 2.0; the per-triangle P1 phi: 1.0, 0.7)
    assert np.all(observed_rates(hs, r["phi"]) > 1.8), (r["phi"], observed_rates(hs, r["phi"]))
    assert np.all(observed_rates(hs, r["phi_element"]) < 1.3), observed_rates(hs, r["phi_element"])


def test_follower_rim_load_with_element_gradient_is_first_order(mms_meshes):
    """Why the recovered gradient is the default: with the adjacent triangle's P1 gradient in
    det F0 the nodal error of u falls only like h (observed ≈ 1.15 on the finest pair)."""
    r = mms_errors(mms_meshes, rim_gradient="element", outer_pressure=0.5)
    assert observed_rates(r["h"], r["nodal"])[-1] < 1.5, (r["nodal"], observed_rates(r["h"], r["nodal"]))


# ------------------------------------------------------------------ Jacobian and Newton
@pytest.mark.parametrize("model", ["full", "mechanics"])
def test_assembled_jacobian_matches_finite_differences(coarse_mesh, model):
    """The assembled Jacobian (incl. degenerate mobility, strain-sensitive η, follower rim and
    the bordered rigid-mode rows; for given species the element-integrated mechanics-only system)
    against central differences of the residual."""
    sc = scene_from_dict({"scene": {"model": model}, "parameters": {"mobility_law": "degenerate"},
                          "viscosity": {"eta0": 0.5}})
    s = MonolithicSolver(coarse_mesh, sc)
    assert s.mechanics_only == (model == "mechanics")
    rng = np.random.default_rng(3)
    U = s.U.copy()
    U[:, :2] = 0.05 * rng.standard_normal((s.n_nodes, 2))
    U[:, 2:] *= 1 + 0.1 * rng.standard_normal((s.n_nodes, 4))
    lam = rng.standard_normal(3)
    a0, a1, a2 = s.rate_coefficients(bdf_step(1, 2.0))
    hist = s._history((a0, a1, a2))
    alpha = s.alpha(300.0)
    R, J = s.assemble(U, lam, a0, hist, alpha)
    x0 = np.concatenate([s._flatten(U), lam])
    v = rng.standard_normal(s.size)
    eps = 1e-6
    res = []
    for sign in (1, -1):
        x = x0 + sign * eps * v
        res.append(s.assemble(s._unflatten(x[:s.n_field_dofs], U), x[s.n_field_dofs:], a0, hist, alpha,
                              want_jacobian=False)[0])
    fd = (res[0] - res[1]) / (2 * eps)
    assert np.max(np.abs(fd - J @ v)) < 1e-8 * np.max(np.abs(J @ v))


@pytest.mark.parametrize("settings", [
    {},
    {"parameters": {"mobility_law": "degenerate"}, "viscosity": {"law": "strain-sensitive", "eta0": 0.5, "tau": 5.0}},
    {"parameters": {"include_zeta": False}},
    {"scene": {"model": "mechanics"}},
])
def test_blockwise_jacobian_equals_the_complex_step_of_the_residual(settings):
    """bulk_jacobian (analytic species/mu rows, complex step of the stress in grad u only) against the
    complex step of bulk_residual in every input, at random states: the same D to round-off."""
    from fipy_rafts.baseline.assembly import linearize
    from fipy_rafts.baseline.jacobian import bulk_jacobian
    from fipy_rafts.baseline.pointwise import BULK_INPUTS, PointParameters, bulk_residual
    prm = PointParameters.from_scene(scene_from_dict(settings))
    rng = np.random.default_rng(1)
    n, q = 5, 6
    Z = rng.standard_normal((n, q, 6, 3))
    Z[..., 0:2, 1:3] *= 0.1
    Z[..., 2, 0] = 0.1 + 0.3 * rng.random((n, q))
    Z[..., 4, 0] = 0.01 + 0.3 * rng.random((n, q))
    hist, alpha, body, a0 = rng.standard_normal((6, 3, n, q)), rng.random((n, q)), rng.standard_normal((2, n, q)), 3.0
    Res, D = bulk_jacobian(np.ascontiguousarray(np.moveaxis(Z, (2, 3), (0, 1))), a0, hist, alpha, prm, body)
    Rc, M = linearize(lambda Zc: bulk_residual(Zc, a0, hist[:, :, None], alpha[None], prm, body[:, None]), Z, True,
                      BULK_INPUTS)
    np.testing.assert_allclose(np.transpose(D, (4, 5, 1, 3, 0, 2)), M, rtol=0, atol=1e-14 * np.abs(M).max())
    np.testing.assert_allclose(np.moveaxis(Res, (0, 1), (2, 3)), Rc, rtol=0, atol=1e-13 * np.abs(Rc).max())
    # P1 elements: grad u the same at an element's points, A and B evaluated once per element
    Zu, hu = Z.copy(), hist.copy()
    Zu[..., 0:2, 1:3] = Z[:, :1, 0:2, 1:3]
    hu[0:2, 1:3] = hist[0:2, 1:3, :, :1]
    Zu = np.ascontiguousarray(np.moveaxis(Zu, (2, 3), (0, 1)))
    np.testing.assert_allclose(bulk_jacobian(Zu, a0, hu, alpha, prm, body, uniform_gradient=True)[1],
                               bulk_jacobian(Zu, a0, hu, alpha, prm, body)[1], rtol=1e-13, atol=1e-15)
    Rm, Dm = bulk_jacobian(np.ascontiguousarray(np.moveaxis(Z, (2, 3), (0, 1))), a0, hist, alpha, prm, body,
                           mechanics_only=True)
    assert Dm.shape[:4] == (2, 3, 2, 3)
    np.testing.assert_array_equal(Dm, D[:2, :, :2])


def test_mechanics_model_solves_only_the_mechanics_fields(mms_meshes):
    """scene.model = "mechanics": u1, u2 and the multipliers are the only unknowns (a third of the
    coupled system), and its u equals the six-field step's with frozen species rows (which also
    solves the chemical potentials the mechanics does not read)."""
    from fipy_rafts.baseline.manufactured import ManufacturedMechanics
    sc = scene_from_dict({"parameters": {"outer_pressure": 0.5}, "viscosity": {"eta0": 0.3}})
    mms = ManufacturedMechanics()
    fast, full = mms.solver(mms_meshes[0], sc), mms.solver(mms_meshes[0], sc, unknowns="all")
    assert fast.mechanics_only and not full.mechanics_only
    assert fast.size == 2 * fast.n_nodes + 3 and full.size == 6 * full.n_nodes + 3
    for dt in (0.5, 0.5):
        assert fast.step(dt).converged and full.step(dt).converged
    np.testing.assert_allclose(fast.U[:, [0, 1, 2, 4]], full.U[:, [0, 1, 2, 4]], rtol=0, atol=1e-11)   # u, xi, zeta
    assert np.abs(fast.U[:, :2]).max() > 0.1


def test_recovered_gradient_is_exact_for_linear_fields(coarse_mesh):
    """The patch fit reproduces linear u: the cell phi of a homogeneous deformation is exact."""
    s = MonolithicSolver(coarse_mesh, scene_from_dict({}))
    X = np.asarray(s.skmesh.p)
    G = np.array([[0.05, 0.02], [-0.01, 0.08]])
    s.U[:, 0:2] = (G @ X).T + 0.3
    grad = s.recovered_gradient()
    np.testing.assert_allclose(grad, np.broadcast_to(G[:, :, None], grad.shape), atol=1e-13)
    c = s.cell_fields()
    np.testing.assert_allclose(c["phi"], 1 / np.linalg.det(np.eye(2) + G), rtol=1e-13)
    np.testing.assert_allclose(c["phi"], c["phi_element"], rtol=1e-13)


def test_newton_converges_quadratically(mms_meshes):
    """A large-load step (u = 0 -> |∇u| ~ 0.13 with follower load; the mechanics-only system): the
    convergence order log(d_{k+1}/d_k)/log(d_k/d_{k-1}) of the scaled Newton corrections d_k (the
    error of the iterates) is ≈ 2 over the last iterations, d_{k+1} ≤ C d_k² with one C, and the
    residual's last order is ≈ 2."""
    info = mms_errors(mms_meshes[1:2], outer_pressure=0.5)["infos"][0]
    d = np.array(info.updates)
    assert len(d) >= 4, d
    p = convergence_orders(d)
    assert np.all(p[-2:] > 1.7), (d, p)
    q = d[1:] / d[:-1] ** 2
    assert np.max(q[-2:]) < 0.1, (d, q)
    r = np.array(info.residuals)
    r = r[r > 1e-12]                       # above the round-off floor
    assert convergence_orders(r)[-1] > 1.7, r


def test_coupled_step_newton_quadratic(coarse_mesh):
    """A full coupled step (spots source, noisy ξ, follower load, strain-sensitive η)."""
    sc = scene_from_dict({"initial": {"noise": 0.02}})
    s = MonolithicSolver(coarse_mesh, sc)
    info = s.step(1e-3)
    assert info.converged
    r = np.array(info.residuals)
    r = r[r > 1e-12]
    p = convergence_orders(r)
    assert p[-1] > 1.7, (r, p)


# ------------------------------------------------------------------ API and conservation
def test_conservation_without_reactions(coarse_mesh):
    """No source, no reactions: ∫ξ, ∫ζ conserved to round-off through coupled nonuniform steps."""
    sc = scene_from_dict({"initial": {"noise": 0.01}, "ligand": {"kernel": "none"},
                          "parameters": {"decay_xi": 0.0, "decay_zeta": 0.0, "inhibition_xi": 0.0,
                                         "activation_zeta": 0.0}})
    s = MonolithicSolver(coarse_mesh, sc, time_scheme="bdf2")
    before = s.integrals()
    for _ in range(3):
        assert s.step(2e-3).converged
    after = s.integrals()
    assert abs(after["xi"] - before["xi"]) < 1e-12 * before["xi"] * 1e3
    assert abs(after["zeta"] - before["zeta"]) < 1e-12 * before["zeta"] * 1e3
    assert np.ptp(s.cell_fields()["phi"]) > 1e-4       # the state is genuinely nonuniform


def test_run_monolithic_and_cell_fields(coarse_mesh):
    """run_monolithic with adaptive steps returns cell fields in FiPy cell order and the observables;
    state round trip; linear-solver variants agree."""
    sc = scene_from_dict({"ligand": {"pattern": "uniform"}, "time": {"dt_initial": 5.0, "tolerance": 1e-2}})
    run = run_monolithic(sc, coarse_mesh, [0.0, 20.0, 40.0])
    assert sorted(run.fields) == [0.0, 20.0, 40.0] and run.status == "ok"
    c = run.fields[40.0]
    assert set(c) >= {"xi", "zeta", "phi", "J0", "trC", "eta", "Kr", "area"}
    assert all(len(v) == coarse_mesh.n_cells for v in c.values())
    assert np.allclose(c["phi"] * c["J0"], 1.0)
    assert np.allclose(c["area"], coarse_mesh.cell_areas)
    ref = homogeneous_curve(sc, [40.0])
    assert run.series["t"][-1] == pytest.approx(40.0) and abs(run.series["xi_mean"][-1] - ref["xi"][0]) < 5e-3
    s = MonolithicSolver(coarse_mesh, sc)
    s.advance(20.0)
    st = s.state()
    a = s.step(1.0)
    s.set_state(st)
    other = MonolithicSolver(coarse_mesh, sc, linear_solver=LinearSolverOptions(
        permc_spec="COLAMD", diag_pivot_thresh=1.0, symmetric_mode=False, equilibrate=False))
    other.set_state(st)
    b = other.step(1.0)
    assert a.converged and b.converged
    assert s.step(1.0).converged                       # again from the restored state
    assert np.allclose(s.U, other.U, atol=1e-10)


def test_species_bounds_stop_the_run(coarse_mesh):
    """A run whose species leave [species_min, species_max] stops (the controller's range check)."""
    sc = scene_from_dict({"ligand": {"pattern": "uniform", "kernel": "step", "kernel_scale": 10.0,
                                     "amount_ratio": 10.0},
                          "solver": {"species_max": 0.3}, "time": {"dt_initial": 0.05, "adaptive": False}})
    s = MonolithicSolver(coarse_mesh, sc)
    with pytest.raises(StepStop, match="xi left the allowed range"):
        s.advance(10.0)
    assert 0 < s.t < 10.0


# ------------------------------------------------------------------ step control (shared with the stepper)
class ScriptedSolver:
    """The controller's protocol around a known trajectory y(t) = (e^{−t/τ} + 0.1 sin t + 0.2 tanh((t − 1.5)/0.05))
    · w per entry (a fast front at t = 1.5 forces rejections); a step longer than ``fail_above`` fails
    (StepFailure) the first time it is tried."""

    def __init__(self, n, tau=0.5, fail_above=np.inf):
        self.w = np.linspace(0.5, 1.0, n)
        self.tau, self.fail_above = tau, fail_above
        self.t, self._trial, self.failed = 0.0, None, False

    def y(self, t):
        return (np.exp(-t / self.tau) + 0.1 * np.sin(t) + 0.2 * np.tanh((t - 1.5) / 0.05)) * self.w

    def solve_step(self, bdf):
        if bdf.dt > self.fail_above and not self.failed:
            self.failed = True
            raise StepFailure("scripted failure", "newton")
        self._trial = self.y(self.t + bdf.dt) + 1e-3 * bdf.order * bdf.dt ** 2 * self.w   # a smooth "error"
        return bdf

    def trial_vector(self):
        return self._trial

    def state_vector(self):
        return self.y(self.t)

    def accept(self, dt, t_new=None):
        self.t = self.t + dt if t_new is None else t_new

    def reject(self):
        self._trial = None

    def snapshot(self):
        return self.t

    def restore(self, t):
        self.t = t

    def species_fields(self):
        return {"xi": self.y(self.t)}


def _decisions(controller, n, t_end=3.0):
    """(t, dt, error, rejected) of every accepted step of a scripted run, and the controller's counts."""
    solver = ScriptedSolver(n, fail_above=0.3)
    controller.start(solver.state_vector())
    log = []
    while solver.t < t_end - 1e-12:
        out = controller.advance(solver, t_end)
        log.append((solver.t, out.dt, out.error, out.rejected))
    return log, (controller.accepted, controller.rejected)


@pytest.mark.parametrize("norm, scheme", [("rms", "bdf2"), ("max", "bdf1")])
def test_both_solvers_take_the_same_step_decisions(coarse_mesh, norm, scheme):
    """The staggered Simulation's controller and the baseline's, built from one scene, are the same
    rule: same norm and weights, tolerance, factors, limits; driven with the same trial vectors they
    accept, reject and retry (after a failure) identically."""
    from fipy_rafts.simulation import Simulation
    sc = scene_from_dict({"time": {"tolerance": 1e-3, "error_norm": norm, "scheme": scheme, "dt_initial": 0.4,
                                   "dt_max": 2.0, "growth_limit": 0.0}})
    sim = Simulation(sc, None, mesh=coarse_mesh)
    sim.initialise()
    staggered = sim.controller
    baseline = MonolithicSolver(coarse_mesh, sc).controller
    for key in ("tolerance", "dt_min", "dt_max", "adaptive", "safety", "grow", "shrink", "failure_shrink", "norm",
                "scheme", "dt", "species_range"):
        assert getattr(staggered, key) == getattr(baseline, key), key
    np.testing.assert_array_equal(staggered.weights, baseline.weights)
    a, counts_a = _decisions(staggered, 3 * coarse_mesh.n_cells)
    b, counts_b = _decisions(baseline, 3 * coarse_mesh.n_cells)
    assert a == b
    assert counts_a == counts_b and counts_a[1] >= 2          # a failure and at least one rejection
    assert any(r > 0 for *_, r in a)


#: regression values (this code, 93 triangles, noise 0.02, spots, fixed dt = 0.5 s to 4 s): column
#: sums of the nodal (u1, u2, xi, mu_xi, zeta, mu_zeta) and the mean per-triangle J0, identical to the
#: baseline's own fixed-step loop before it used the shared StepController
FIXED_STEP_REFERENCE = {
    "bdf1": ([0.20237163503923844, -0.18119205360949164, 5.850038525173153, 66.05890978871403,
              0.583008945025397, 15.971072389661616], 1.187780651845726),
    "bdf2": ([0.20237508831417145, -0.1811951442998384, 5.8496734488055, 66.05760625710221,
              0.5830087117603885, 15.971224813176669], 1.187783994950557),
}


@pytest.mark.parametrize("scheme", ["bdf1", "bdf2"])
def test_fixed_steps_through_the_controller_reproduce_the_fixed_step_results(coarse_mesh, scheme):
    """Fixed steps (time.adaptive = false) do not depend on the controller: advance() through the
    StepController gives the stored fixed-step results and the plain step() loop to round-off, and
    time.scheme selects the BDF order of the steps."""
    sc = scene_from_dict({"initial": {"noise": 0.02}, "ligand": {"pattern": "spots"},
                          "time": {"adaptive": False, "dt_initial": 0.5, "dt_max": 0.5, "scheme": scheme}})
    s = MonolithicSolver(coarse_mesh, sc, predictor=False)       # Newton from the committed state, as stored
    assert s.time_scheme == scheme
    outcomes = s.advance(4.0)
    assert s.t == 4.0 and len(outcomes) == 8 and s.controller.accepted == 8 and s.controller.rejected == 0
    assert [o.info.order for o in outcomes] == [1] + [2 if scheme == "bdf2" else 1] * 7
    sums, J0 = FIXED_STEP_REFERENCE[scheme]
    np.testing.assert_allclose(s.U.sum(axis=0), sums, rtol=1e-11, atol=1e-13)
    assert s.cell_fields()["J0_element"].mean() == pytest.approx(J0, rel=1e-12)
    loop = MonolithicSolver(coarse_mesh, sc, predictor=False)
    for _ in range(8):
        assert loop.step(0.5).converged
    np.testing.assert_allclose(loop.U, s.U, rtol=0, atol=1e-12)
    # Newton from the extrapolated state (the default): the same steps within the Newton tolerance, fewer iterations
    fast = MonolithicSolver(coarse_mesh, sc)
    extrapolated = fast.advance(4.0)
    scales = s._field_scales(s.U)
    assert np.max(np.abs(fast.U - s.U) / scales) < 1e-7
    assert sum(o.info.iterations for o in extrapolated) < sum(o.info.iterations for o in outcomes)


def test_a_failed_newton_is_retried_at_a_quarter_step_until_dt_min(coarse_mesh):
    """Newton failures raise StepFailure in solve_step; the controller retries at dt/4 and stops at dt_min."""
    sc = scene_from_dict({"initial": {"noise": 0.02}, "solver": {"newton_max_iterations": 1},
                          "time": {"dt_initial": 1.0, "dt_min": 0.01}})
    s = MonolithicSolver(coarse_mesh, sc)
    with pytest.raises(StepFailure, match="Newton did not converge"):
        s.solve_step(bdf_step(1, 1.0))
    with pytest.raises(StepStop, match="dt_min.*newton block"):
        s.advance(10.0)
    assert s.t == 0.0 and s.controller.rejected == 4          # 1, 1/4, 1/16, 1/64 < dt_min
