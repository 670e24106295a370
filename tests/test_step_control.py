"""Step control pieces: error norms, the growth-rate step limit, Anderson with reuse, stall detection."""
import numpy as np
import pytest

from fipy_rafts.coupling import Anderson, GaussSeidel, make_accelerator
from fipy_rafts.scene import Physics
from fipy_rafts.stability import LINEAR_GRADIENT_LIMIT, GrowthRateLimit, fastest_mode
from fipy_rafts.staggered import STALL_SWEEPS, StaggeredStepper
from fipy_rafts.step_control import StepController, StepFailure


def test_rms_error_norm_is_area_weighted():
    ctl = StepController(0.1, 1e-9, 10.0, norm="rms", weights=[3.0, 1.0])
    # first step: LTE = (y_new - y_n)/2 = (0.2, 0.4) -> sqrt((3*0.04 + 0.16)/4) = sqrt(0.07)
    err = ctl.error(np.array([0.4, 0.8]), np.zeros(2), None, 1.0, None)
    assert err == pytest.approx(np.sqrt(0.07) / 0.1, rel=1e-12)
    ctl_max = StepController(0.1, 1e-9, 10.0)
    assert ctl_max.error(np.array([0.4, 0.8]), np.zeros(2), None, 1.0, None) == pytest.approx(4.0)
    with pytest.raises(ValueError, match="norm"):
        StepController(0.1, 1e-9, 10.0, norm="l1")


def test_growth_limit_matches_the_dispersion_relation_and_ignores_saturated_cells():
    P = Physics()
    lim = GrowthRateLimit(P, xi0=0.1, zeta0=0.01, viscosity=1e-4, factor=0.5)
    # a uniform spinodal state on a table node: the tabulated rate is the fastest growth rate
    # (a 241-point k grid against the refined maximum: within 1 %)
    _, s_star = fastest_mode(P, 0.5, 0.02, xi0=0.1, zeta0=0.01, viscosity=1e-4)
    s = lim.max_rate(np.full(4, 0.5), np.full(4, 0.02), np.zeros(4))
    assert s == pytest.approx(s_star, rel=1e-2)
    assert lim.dt_limit(np.full(4, 0.5), np.full(4, 0.02), np.zeros(4)) == pytest.approx(0.5 / s)
    # the rest state is stable: no limit
    assert lim.dt_limit(np.full(4, 0.1), np.full(4, 0.01), np.zeros(4)) == np.inf
    # cells on a raft interface (steep gradient) do not limit the step
    assert lim.dt_limit(np.full(4, 0.5), np.full(4, 0.02), np.full(4, 2 * LINEAR_GRADIENT_LIMIT)) == np.inf
    assert GrowthRateLimit(P, xi0=0.1, zeta0=0.01, factor=0).dt_limit([0.5], [0.02], [0.0]) == np.inf


def _iterate(acc, A, b, x0, tol=1e-10, max_iter=1000):
    x = x0.copy()
    for k in range(1, max_iter + 1):
        hx = A @ x + b
        if np.max(np.abs(hx - x)) < tol:
            return hx, k
        x = acc.update(x, hx)
    raise AssertionError("no convergence")


def test_anderson_reuse_needs_fewer_sweeps_over_a_sequence_of_steps():
    # a sequence of "time steps": the same linear map x = A x + b_n with a slowly changing b_n
    rng = np.random.default_rng(3)
    n = 40
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A = Q @ np.diag(np.linspace(-0.9, 0.9, n)) @ Q.T
    counts = {}
    for name in ("gauss-seidel", "anderson", "anderson-reuse"):
        acc = make_accelerator(name)
        x = np.zeros(n)
        total = 0
        for step in range(8):
            acc.reset()
            b = np.sin(np.arange(n) + 0.1 * step)
            x, k = _iterate(acc, A, b, x)
            np.testing.assert_allclose(x, np.linalg.solve(np.eye(n) - A, b), atol=1e-8)
            total += k
        counts[name] = total
    assert counts["anderson"] < counts["gauss-seidel"]
    assert counts["anderson-reuse"] < counts["anderson"], counts


class _FakeSpecies:
    """A species block whose coupled map oscillates without converging (gain -1)."""

    def __init__(self, n):
        self.xi = type("V", (), {"value": np.full(n, 0.1)})()
        self.zeta = type("V", (), {"value": np.full(n, 0.01)})()

    def solve_step(self, dt, alpha, phi, bdf=None):
        self.xi.value = 0.1 - (np.asarray(phi) - 1.0)

    def thickening_source(self):
        return np.asarray(self.xi.value) - 0.1

    def kr(self):
        return np.ones_like(self.xi.value)


def test_a_stalled_coupling_is_abandoned_early():
    species = _FakeSpecies(3)
    ligand = type("L", (), {"alpha": lambda self, t: 0.0})()
    stepper = StaggeredStepper(species, None, ligand, n_cells=3, shear_modulus=0.25, viscosity_reference=0.0,
                               mechanics_mode="local-linear", coupling="gauss-seidel", coupling_tolerance=1e-8,
                               max_sweeps=30)
    stepper.phi = np.full(3, 1.1)
    with pytest.raises(StepFailure, match="stalled") as exc:
        stepper.solve_step(1.0)
    assert len(exc.value.history) == 2 * STALL_SWEEPS


def test_growth_limit_ignores_the_membrane_between_formed_rafts():
    # a line of cells: a steep raft edge at x = 0; cells within one fastest wavelength of it (about
    # 2.7 um at xi = 0.2) are part of the formed pattern, cells farther away are still uniform
    P = Physics()
    x = np.linspace(0.0, 10.0, 101)
    centers = np.stack([x, np.zeros_like(x)], axis=1)
    xi = np.full(x.size, 0.2)
    grad = np.zeros(x.size)
    grad[0] = 5.0
    lim = GrowthRateLimit(P, xi0=0.1, zeta0=0.01, centers=centers)
    linear = lim.linear_cells(xi, np.zeros(x.size), grad)
    wavelength = 2 * np.pi / fastest_mode(P, 0.2, 0.0, xi0=0.1, zeta0=0.01)[0]
    assert not linear[0]
    near, far = x < 0.9 * wavelength, x > 1.1 * wavelength
    assert not linear[near].any() and linear[far].all()
    # the far cells still limit the step; with the edge at the middle of a 2-um line nothing does
    assert np.isfinite(lim.dt_limit(xi, np.zeros(x.size), grad))
    short = GrowthRateLimit(P, xi0=0.1, zeta0=0.01, centers=centers[:21])
    g = np.zeros(21)
    g[10] = 5.0
    assert short.dt_limit(xi[:21], np.zeros(21), g) == np.inf


# ------------------------------------------------------------------ the controller and the solver API
def _tiny_scene(**time):
    from fipy_rafts.scene import scene_from_dict

    return scene_from_dict({"scene": {"name": "api"}, "mesh": {"cell_size": "2 um"}, "ligand": {"pattern": "uniform"},
                            "time": {"end": "4 s", "dt_initial": "0.5 s", "tolerance": 1e-3, **time},
                            "output": {"figures": False, "vtu": False, "log_interval": 1e9}})


def test_controller_from_scene_reads_the_scene_and_seed_sets_the_history():
    from fipy_rafts.step_control import StepController as Ctl

    sc = _tiny_scene(error_norm="rms", scheme="bdf1", dt_max="3 s")
    ctl = Ctl.from_scene(sc, weights=[1.0, 3.0])
    assert (ctl.tolerance, ctl.norm, ctl.scheme, ctl.max_order, ctl.dt, ctl.dt_max) == (1e-3, "rms", "bdf1", 1, 0.5, 3.0)
    assert ctl.species_range == (sc.solver.species_min, sc.solver.species_max)
    assert Ctl.from_scene(sc, scheme="bdf2").max_order == 2
    ctl = Ctl.from_scene(_tiny_scene())
    ctl.seed([np.ones(2), np.zeros(2)], [0.25])
    assert ctl.order() == 2 and ctl.steps[:1] == [0.25]
    np.testing.assert_array_equal(ctl.get_state()["history_1"], np.zeros(2))
    with pytest.raises(ValueError, match="2 values need 1 steps"):
        ctl.seed([np.ones(2), np.zeros(2)], [])


def test_staggered_stepper_has_the_solver_api_of_the_baseline():
    """step(dt) takes one fixed accepted step; advance(t) steps under the attached controller and hits
    the stop times exactly; after fixed steps the controller starts afresh from the new state."""
    from fipy_rafts.mesh import MeshSpec, build_mesh
    from fipy_rafts.simulation import Simulation
    from fipy_rafts.step_control import StepController as Ctl

    sc = _tiny_scene()
    sim = Simulation(sc, None, mesh=build_mesh(MeshSpec(cell_size=2.0), cache=False))
    sim.initialise()
    stepper = sim.stepper
    info = stepper.step(0.25)
    assert info.converged and info.order == 1 and stepper.t == 0.25
    assert stepper.step(0.25).order == 2 and stepper.t == 0.5
    seen = []
    outcomes = stepper.advance(2.0, stop_times=[1.3], callback=lambda s, o: seen.append(s.t))
    assert len(outcomes) == len(seen) and 1.3 in seen and seen[-1] == 2.0
    # the controller restarted at t = 0.5 (its history is the state it was handed)
    assert sim.controller.accepted == len(outcomes) + 1       # the first outcome covers two half steps
    bare = StaggeredStepper(sim.species, None, sim.ligand, n_cells=sim.mesh.n_cells, shear_modulus=1.0,
                            viscosity_reference=0.0)
    with pytest.raises(RuntimeError, match="needs a step controller"):
        bare.advance(1.0)
    bare.attach(Ctl.from_scene(sc))
    assert bare.controller.tolerance == 1e-3


def test_the_old_stepper_module_still_hands_on_its_names():
    import fipy_rafts.staggered as staggered
    import fipy_rafts.step_control as step_control
    import fipy_rafts.stepper as stepper

    assert stepper.StaggeredStepper is staggered.StaggeredStepper
    assert stepper.StepController is step_control.StepController and stepper.StepStop is step_control.StepStop
