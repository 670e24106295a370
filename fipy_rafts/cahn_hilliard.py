"""A generic single-species Cahn–Hilliard solver on any mesh (user mobility, well height and minima,
gradient coefficient; no reactions, no K_r, no coupling), with the species' time schemes, fixed or
adaptive steps and the free energy after every step: for validation against community benchmarks
(model guide §10 and §11; runs/example_cahn_hilliard.py, runs/demos/cahn_hilliard.py).
"""
from __future__ import annotations

import logging
import time

import numpy as np
from fipy import CellVariable

from .bdf import bdf_step
from .double_well import DoubleWell
from .fv_pair import SpeciesPair, TwoPointOperator, cell_array, discrete_gradient_energy, fipy_mesh
from .linear_solvers import make_linear_solver

log = logging.getLogger(__name__)

__all__ = ["CahnHilliard", "ConvergenceError"]


class ConvergenceError(RuntimeError):
    """The sweeps of a step did not reach their tolerance (the step is not accepted)."""


class CahnHilliard:
    r"""Plain Cahn–Hilliard :math:`\partial_t n = \nabla\cdot(M\nabla\mu)`,
    :math:`\mu = f'(n) - \kappa\nabla^2 n`, :math:`f = h(n-a)^2(b-n)^2`, no flux, on any mesh.

    The same (n, μ) pair as :class:`SpeciesSolver` with K_r ≡ 1, no reactions and no coupling, the
    same double-well splittings and the same time formulas: ``time_scheme="bdf2"`` (default;
    variable-step BDF2, the first step BDF1) or ``"bdf1"`` (backward Euler).  Free energy
    :math:`F = \sum_c A_c f(n_c) + \frac{\kappa}{2}\sum_{f} \frac{|f|}{d_f}(n_L - n_R)^2` is recorded
    after every accepted step in :attr:`history` (time, F) and logged at DEBUG level.

    Two drivers: :meth:`step` (a fixed step, accepted, or :class:`ConvergenceError`) and
    :meth:`advance` (adaptive steps to a time under :attr:`controller`, the project's step
    controller :class:`fipy_rafts.step_control.StepController`, as for the other solvers: built
    with ``StepController.from_scene(scene, weights=ch.cell_areas, scheme=ch.time_scheme)`` or
    directly, and passed as ``controller`` or to :meth:`attach`; the local error is that of n).
    :attr:`time` is t_old + Δt of the accepted steps, and exactly the target time after
    :meth:`advance`.  :meth:`state`/:meth:`set_state` restart a run exactly.

    Parameters
    ----------
    mesh : MembraneMesh or fipy mesh
    mobility : float
        M (or its prefactor for ``mobility_law="degenerate"``: M n(1 − n)).
    well_height : float
        h.
    gradient_coefficient : float
        κ.
    n0 : float or cell array
        Initial field.
    wells : (float, float)
        The minima (a, b) of f.
    scheme, stabilization, linear_solver, mobility_law, assembly
        As for :class:`SpeciesSolver`.
    time_scheme : {"bdf2", "bdf1"}
    sweeps, sweep_tolerance : int, float
        Newton sweeps of the convex part per step, and their convergence tolerance on max |Δn|.
    controller : StepController or None
        The step control of :meth:`advance` (:meth:`attach`).

    Examples
    --------
    PFHub benchmark 1 (h = 5, a = 0.3, b = 0.7, κ = 2, M = 5) on a coarse square, one step:

    >>> from fipy_rafts import build_mesh, MeshSpec
    >>> mesh = build_mesh(MeshSpec(shape="square", radius=100.0, cell_size=20.0), cache=False)
    >>> ch = CahnHilliard(mesh, mobility=5.0, well_height=5.0, gradient_coefficient=2.0,
    ...                   n0=0.5, wells=(0.3, 0.7))
    >>> info = ch.step(1.0)
    >>> ch.time, info["sweeps"] <= 2
    (1.0, True)

    Adaptive steps under a step controller (local error 1e-3 of n in the area-weighted rms norm):

    >>> from fipy_rafts.step_control import StepController
    >>> ch.attach(StepController(1e-3, 1e-8, 10.0, norm="rms", weights=ch.cell_areas,
    ...                                scheme=ch.time_scheme, dt_initial=0.5))
    >>> outcomes = ch.advance(3.0)
    >>> ch.time, len(outcomes) >= 1
    (3.0, True)
    """

    def __init__(self, mesh, *, mobility, well_height, gradient_coefficient, n0, wells=(0.0, 1.0),
                 scheme="convex-split", stabilization=None, linear_solver="lu",
                 mobility_law="constant", solver_tolerance=1e-12, time_scheme="bdf2", assembly="fast",
                 sweeps=20, sweep_tolerance=1e-10, controller=None):
        from .step_control import TIME_SCHEMES
        if time_scheme not in TIME_SCHEMES:
            raise ValueError(f"time_scheme: {time_scheme!r} is not one of {', '.join(TIME_SCHEMES)}")
        self.fmesh = fm = fipy_mesh(mesh)
        self.well = DoubleWell(float(well_height), float(wells[0]), float(wells[1]))
        self.gradient = float(gradient_coefficient)
        self.cell_areas = np.asarray(fm.cellVolumes)
        self.time_scheme = time_scheme
        self.max_order = TIME_SCHEMES[time_scheme]
        self.sweeps = int(sweeps)
        self.sweep_tolerance = float(sweep_tolerance)
        if linear_solver == "gmres":
            assembly = "fipy"
        n = CellVariable(mesh=fm, name="n", value=cell_array(n0, fm.numberOfCells, "n0"), hasOld=True)
        self._pair = SpeciesPair(n, self.well, self.gradient, mobility, mobility_law, scheme, stabilization,
                           make_linear_solver(linear_solver, solver_tolerance), assembly=assembly)
        self._operator = TwoPointOperator(fm)
        v = np.asarray(n.value)
        self._pair.psi.setValue(self.well.derivative(v) - self.gradient * self._operator.divergence(v))
        self._pair.psi_accepted = np.array(self._pair.psi.value)
        self.t = 0.0
        self.dt_prev = None
        self.steps = 0
        self._trial = None
        self.history = [(0.0, self.free_energy()["total"])]
        #: the step control that :meth:`advance` uses (:class:`~fipy_rafts.step_control.StepController`)
        self.controller = None
        self._controller_stale = True   # the state changed behind the controller's back
        if controller is not None:
            self.attach(controller)

    # ------------------------------------------------------------ fields
    @property
    def n(self) -> CellVariable:
        return self._pair.n

    @property
    def mu(self) -> CellVariable:
        return self._pair.psi

    @property
    def time(self) -> float:
        return self.t

    def free_energy(self) -> dict:
        """``chemical``, ``gradient`` and ``total`` discrete free energy of the current field."""
        v = np.asarray(self.n.value)
        chem = float(self.cell_areas @ self.well.energy(v))
        grad = discrete_gradient_energy(self.fmesh, v, self.gradient)
        return {"chemical": chem, "gradient": grad, "total": chem + grad}

    def mass(self) -> float:
        """∫ n dA."""
        return float(self.cell_areas @ np.asarray(self.n.value))

    # ------------------------------------------------------------ state
    def state(self) -> dict:
        """Everything the next steps depend on: t, n, μ, the BDF2 history and the energy history."""
        out = {"t": self.t, "n": np.array(self.n.value), "mu": np.array(self.mu.value), "steps": self.steps,
               "history": np.array(self.history)}
        if self._pair.older is not None:
            out["n_previous"] = np.array(self._pair.older)
            out["dt_previous"] = self.dt_prev
        return out

    def set_state(self, state: dict):
        self._pair.set_value(cell_array(state["n"], self.fmesh.numberOfCells, "n"), state["mu"],
                             state.get("n_previous"))
        self.t = float(state["t"])
        self.dt_prev = None if state.get("dt_previous") is None else float(state["dt_previous"])
        self.steps = int(state.get("steps", 0))
        self.history = [tuple(row) for row in np.asarray(state["history"])]
        self._trial = None
        self._controller_stale = True

    # ------------------------------------------------------------ the controller's protocol
    def order(self) -> int:
        """Order of the next step: the scheme's, limited by the accepted history."""
        return 2 if self.max_order == 2 and self._pair.older is not None and self.dt_prev else 1

    def solve_step(self, bdf) -> dict:
        """A trial step (not accepted); raises :class:`ConvergenceError` when the sweeps do not
        converge and :class:`SolverFailure` for a failed linear solve."""
        if bdf.order == 2:
            self._pair.predict(bdf)
        prep = solve = 0.0
        change = np.inf
        done = 0
        for done in range(1, self.sweeps + 1):
            t0 = time.perf_counter()
            self._pair.update(1.0, 0.0, 0.0, bdf)
            prep += time.perf_counter() - t0
            change, tp, ts = self._pair.sweep()
            prep += tp
            solve += ts
            if change <= self.sweep_tolerance:
                break
        if change > self.sweep_tolerance:
            self._pair.reject()
            raise ConvergenceError(f"Cahn-Hilliard sweeps did not converge at t = {self.t:.6g}, dt = {bdf.dt:.3g} "
                                   f"(max |dn| = {change:.3g} > {self.sweep_tolerance:g} after {done} sweeps)")
        self._trial = {"sweeps": done, "change": change, "prepare_seconds": prep, "solve_seconds": solve,
                       "converged": True, "order": bdf.order}
        return self._trial

    def trial_vector(self):
        return np.array(self.n.value)

    def state_vector(self):
        return np.array(self.n.value)

    def species_fields(self) -> dict:
        return {"n": np.array(self.n.value)}

    def accept(self, dt, t_new=None):
        self._pair.accept()
        self.t = self.t + dt if t_new is None else float(t_new)
        self.dt_prev = float(dt)
        self.steps += 1
        energy = self.free_energy()["total"]
        self.history.append((self.t, energy))
        log.debug("CH t=%g F=%.10g", self.t, energy)
        self._trial = None

    def reject(self):
        self._pair.reject()
        self._trial = None

    def snapshot(self):
        return self.state()

    def restore(self, snapshot):
        stale = self._controller_stale      # the controller's own undo: its history stays valid
        self.set_state(snapshot)
        self._controller_stale = stale

    # ------------------------------------------------------------ drivers
    def step(self, dt, sweeps=None, tolerance=None) -> dict:
        """One fixed step of order :meth:`order`, accepted; returns sweeps, change, timings,
        ``free_energy`` and ``time``.  ``sweeps``/``tolerance`` override the solver's settings for
        this step.  Raises :class:`ConvergenceError` when the sweeps do not converge."""
        keep = self.sweeps, self.sweep_tolerance
        if sweeps is not None:
            self.sweeps = int(sweeps)
        if tolerance is not None:
            self.sweep_tolerance = float(tolerance)
        try:
            info = self.solve_step(bdf_step(self.order(), dt, self.dt_prev if self.order() == 2 else None))
        finally:
            self.sweeps, self.sweep_tolerance = keep
        self.accept(dt)
        self._controller_stale = True
        return dict(info, free_energy=self.history[-1][1], time=self.t)

    def attach(self, controller):
        """Use ``controller`` (a :class:`~fipy_rafts.step_control.StepController`) for :meth:`advance`.
        Its history is taken from the solver's state at the next :meth:`advance` unless it has one."""
        self.controller = controller
        self._controller_stale = not controller.values

    def _seed_controller(self):
        """Hand the controller the accepted history: n and the step before it when there is one."""
        ctl = self.controller
        if self._pair.older is not None and self.dt_prev:
            ctl.seed([self.state_vector(), self._pair.older], [self.dt_prev])
        else:
            ctl.start(self.state_vector())
        self._controller_stale = False

    def advance(self, t_end, tolerance=None, *, controller=None, dt_initial=None, dt_min=1e-8, dt_max=np.inf,
                norm="rms", stop_times=(), callback=None) -> list:
        """Adaptive steps to ``t_end`` (exactly) under :attr:`controller` (or ``controller``, attached).

        ``stop_times`` are hit exactly; ``callback(self, outcome)`` runs after every accepted step.
        Returns the list of :class:`~fipy_rafts.step_control.StepOutcome`.  Calling it again continues
        with the step size and history it left off with; after :meth:`step` or :meth:`set_state` the
        controller's history restarts from the solver's state.

        ``tolerance`` (with ``dt_initial``, ``dt_min``, ``dt_max`` and ``norm``) is the older form: it
        builds the controller, StepController(tolerance, dt_min, dt_max, norm=norm, weights=cell
        areas, scheme=time_scheme, dt_initial=dt_initial or the last step or 1e-3 of the interval),
        unless the attached one already has that tolerance."""
        from .step_control import StepController
        if controller is not None:
            self.attach(controller)
        ctl = self.controller
        if tolerance is not None and (ctl is None or ctl.tolerance != tolerance):
            dt0 = dt_initial if dt_initial is not None else (ctl.dt if ctl is not None else 1e-3 * max(t_end - self.t, 1e-9))
            self.attach(StepController(tolerance, dt_min, dt_max, norm=norm, weights=self.cell_areas,
                                       scheme=self.time_scheme, dt_initial=dt0))
        if self.controller is None:
            raise RuntimeError("CahnHilliard.advance needs a step controller: pass controller= (e.g. "
                               "StepController.from_scene(scene, weights=ch.cell_areas, scheme=ch.time_scheme)) "
                               "or a tolerance")
        if self._controller_stale or not self.controller.values:
            self._seed_controller()
        return self.controller.advance_to(self, t_end, stop_times=stop_times, callback=callback)
