r"""Adaptive step control, separate from the solvers it drives (model guide §11).

A solver provides one trial step and its commit/undo (the protocol in :class:`StepController`); the
controller decides the step sizes, accepts or rejects, and keeps the accepted history.  The same
controller drives the staggered stepper (:mod:`fipy_rafts.staggered`), the monolithic baseline
(:mod:`fipy_rafts.baseline`) and the generic Cahn–Hilliard solver (:class:`fipy_rafts.cahn_hilliard.CahnHilliard`):

    controller = StepController.from_scene(scene, weights=areas)
    controller.start(solver.state_vector())
    controller.advance_to(solver, t_end, stop_times=outputs, callback=observe)

The estimate (BDF1 from the linear predictor, BDF2 by Milne's device, step doubling for the first
step), the accept/reject rule, the retry factors, output times hit without slivers, the dt_min stop,
the growth-rate limit and the species-range check are stated in the model guide, §11.
"""
from __future__ import annotations

import dataclasses
import logging

import numpy as np

from .bdf import MAX_STEP_RATIO, ORDERS, BDFStep, bdf_step, local_error_factor, predict

log = logging.getLogger(__name__)

__all__ = ["StepFailure", "StepStop", "StepController", "StepInfo", "StepOutcome", "ERROR_NORMS",
           "TIME_SCHEMES"]

#: norms of the local error estimate: "max" over cells, or "rms" (area-weighted root mean square)
ERROR_NORMS = ("max", "rms")

#: time schemes of the scene key ``time.scheme`` and their BDF orders (one per order of :mod:`fipy_rafts.bdf`)
TIME_SCHEMES = {f"bdf{p}": p for p in ORDERS}


class StepFailure(RuntimeError):
    """A time step that could not be completed (the message carries the diagnosis)."""

    def __init__(self, message, block="coupling", history=None):
        super().__init__(message)
        self.block = block
        self.history = history or []


class StepStop(RuntimeError):
    """The controller cannot go on (dt_min reached, a species out of range): the run stops."""


@dataclasses.dataclass
class StepInfo:
    """What one time step of either solver did (the staggered stepper's and the monolithic baseline's).

    Attributes
    ----------
    dt : float
        The step.
    converged : bool
        The step's nonlinear iteration met its tolerance.
    residuals : list of float
        Staggered: the coupling-sweep residuals; monolithic: the scaled residual merit at every
        Newton iterate (the last entry at the accepted state).
    order : int
        BDF order of the step.
    sweeps : int
        Coupling sweeps (staggered; 0 for the monolithic baseline).
    mechanics_iterations : int
        Mechanics Newton corrections over the sweeps (staggered).
    mechanics_mode : str
        "viscous", "quasi-static", "local-linear" or "none" (staggered).
    t : float
        Time at the end of the step (monolithic).
    iterations : int
        Newton iterations (monolithic).
    raw_residuals, updates, damping : list of float
        Plain 2-norms of the residual vector, scaled update norms and line-search factors (monolithic).
    multipliers : array or None
        Lagrange multipliers of the rigid-mode constraints (monolithic).
    seconds, linear_seconds, assembly_seconds : float
        Wall time of the step, of which in factorisations/solves and in assembly (monolithic).
    message : str
        Why the step failed ("" if it converged).
    """
    dt: float
    converged: bool
    residuals: list = dataclasses.field(default_factory=list)
    order: int = 1
    sweeps: int = 0
    mechanics_iterations: int = 0
    mechanics_mode: str = ""
    t: float = float("nan")
    iterations: int = 0
    raw_residuals: list = dataclasses.field(default_factory=list)
    updates: list = dataclasses.field(default_factory=list)
    damping: list = dataclasses.field(default_factory=list)
    multipliers: object = None
    seconds: float = 0.0
    linear_seconds: float = 0.0
    assembly_seconds: float = 0.0
    message: str = ""


@dataclasses.dataclass
class StepOutcome:
    """One accepted step of :meth:`StepController.advance`: the solver's info, the step taken, its
    error estimate (in units of the tolerance), the rejected/failed attempts before it and whether the
    growth-rate limit cut the next step."""
    info: object
    dt: float
    error: float
    rejected: int
    growth_limited: bool


# ------------------------------------------------------------------ step control
class StepController:
    """Adaptive BDF1/BDF2 step control shared by the solvers (module docstring).

    Parameters
    ----------
    tolerance : float
        Local error tolerance (absolute, per step, in the chosen norm).
    dt_min, dt_max : float
    adaptive : bool
        False: fixed steps (the initial step, cut only to hit output times).
    norm : {"max", "rms"}
    weights : array or None
        Area weights of the entries of y (the rms norm); None: equal weights.
    scheme : {"bdf1", "bdf2"}
    dt_initial : float
    growth_limit : callable or None
        ``growth_limit(solver) -> dt`` bound on the next step (the growth-rate limit).
    species_range : (float, float) or None
        Allowed range of every species value (``solver.species_fields()``); leaving it stops the run.

    The solver driven by :meth:`advance` provides ``t``, ``solve_step(bdf) -> info`` (a trial step,
    raising :class:`StepFailure`), ``trial_vector()`` (y of the trial), ``state_vector()`` (y of the
    committed state), ``accept(dt, t_new)``, ``reject()``, ``snapshot()``/``restore(snapshot)`` (the
    committed state, for the first step) and, for the range check, ``species_fields()``.
    """

    def __init__(self, tolerance, dt_min, dt_max, adaptive=True, safety=0.9, grow=MAX_STEP_RATIO, shrink=0.2,
                 norm="max", weights=None, *, scheme="bdf1", dt_initial=None, failure_shrink=0.25,
                 growth_limit=None, species_range=None):
        if norm not in ERROR_NORMS:
            raise ValueError(f"norm: {norm!r} is not one of {', '.join(ERROR_NORMS)}")
        if scheme not in TIME_SCHEMES:
            raise ValueError(f"scheme: {scheme!r} is not one of {', '.join(TIME_SCHEMES)}")
        if grow > 1 + np.sqrt(2):
            raise ValueError(f"grow: {grow} exceeds the zero-stability bound 1 + sqrt(2) of BDF2")
        self.tolerance = tolerance
        self.dt_min = dt_min
        self.dt_max = dt_max
        self.adaptive = adaptive
        self.safety, self.grow, self.shrink = safety, grow, shrink
        self.failure_shrink = failure_shrink
        self.norm = norm
        self.weights = None if weights is None else np.asarray(weights, dtype=float) / np.sum(weights)
        self.scheme = scheme
        self.max_order = TIME_SCHEMES[scheme]
        self.growth_limit = growth_limit
        self.species_range = species_range
        self.dt = dt_initial
        #: accepted values of y, newest first, and the steps that led to them (None before the first)
        self.values = []
        self.steps = []
        self.accepted = 0
        self.rejected = 0
        self.growth_limited = 0

    @classmethod
    def from_scene(cls, scene, *, weights=None, growth_limit=None, scheme=None) -> "StepController":
        """The scene's step control: ``time.tolerance``, ``error_norm``, ``scheme`` (or the ``scheme`` argument),
        ``dt_initial``, ``dt_min``, ``dt_max``, ``adaptive`` and the species range
        ``solver.species_min/max``; ``weights`` are the area weights of y's entries (the rms norm) and
        ``growth_limit(solver) -> dt`` the growth-rate bound, used only when the steps are adaptive."""
        T, S = scene.time, scene.solver
        return cls(T.tolerance, T.dt_min, T.dt_max, adaptive=T.adaptive, norm=T.error_norm, weights=weights,
                   scheme=T.scheme if scheme is None else scheme, dt_initial=T.dt_initial,
                   growth_limit=growth_limit, species_range=(S.species_min, S.species_max))

    # ------------------------------------------------------------ estimates
    def _norm(self, e) -> float:
        if self.norm == "max":
            return float(np.max(np.abs(e))) / self.tolerance
        w = self.weights if self.weights is not None else np.full(e.shape, 1.0 / e.size)
        return float(np.sqrt(w @ e ** 2)) / self.tolerance

    def error(self, y_new, y_n, y_prev, dt, dt_prev) -> float:
        """The BDF1 estimate (module docstring) from y_n, y_{n−1} and the step before (tests, baseline)."""
        if y_prev is None or dt_prev is None:
            lte = 0.5 * (y_new - y_n)
        else:
            pred = y_n + dt * (y_n - y_prev) / dt_prev
            lte = dt / (dt + dt_prev) * (y_new - pred)
        return self._norm(lte)

    def estimate(self, y_new, bdf: BDFStep) -> tuple[float, int]:
        """(err, q): the error estimate of a trial y_new of step ``bdf`` from the recorded history,
        and the order q of the estimate (1: LTE = O(Δt²), 2: O(Δt³))."""
        vals, dts = self.values, self.steps
        if bdf.order == 2 and len(vals) >= 3:
            pred = predict(vals[:3], dts[:2], 2, bdf.dt)
            return self._norm(local_error_factor(bdf, dts[:2]) * (y_new - pred)), 2
        y_prev = vals[1] if len(vals) >= 2 else None
        return self.error(y_new, vals[0], y_prev, bdf.dt, dts[0] if len(vals) >= 2 else None), 1

    def next_dt(self, dt, err, order=1) -> float:
        if not self.adaptive:
            return dt
        factor = self.grow if err <= 0 else float(np.clip(self.safety * err ** (-1.0 / (order + 1)),
                                                          self.shrink, self.grow))
        return float(np.clip(dt * factor, self.dt_min, self.dt_max))

    # ------------------------------------------------------------ history
    def start(self, y0):
        """Begin a run at the state y0 (no history)."""
        self.values = [np.array(y0, dtype=float)]
        self.steps = [None]

    def order(self) -> int:
        """The order of the next step: the scheme's, limited by the accepted history."""
        return min(self.max_order, len(self.values))

    def seed(self, values, steps):
        """Begin with an accepted history: ``values`` newest first (y_n, y_{n−1}, …) and ``steps``
        the steps between them (``steps[i]`` led from ``values[i+1]`` to ``values[i]``), for a solver
        whose state was set from outside (a restart, fixed steps taken before)."""
        values = [np.array(v, dtype=float) for v in values][:3]
        steps = [float(s) for s in steps][:len(values) - 1]
        if not values or len(steps) != len(values) - 1:
            raise ValueError(f"seed: {len(values)} values need {max(len(values) - 1, 0)} steps, got {len(steps)}")
        self.values = values
        self.steps = steps + [None]

    def _record(self, y, dt):
        self.values = ([np.array(y, dtype=float)] + self.values)[:3]
        self.steps = ([float(dt)] + self.steps)[:3]

    def get_state(self) -> dict:
        """Everything the next steps depend on (checkpoints)."""
        out = {"dt": self.dt, "accepted": self.accepted, "rejected": self.rejected,
               "growth_limited": self.growth_limited, "history_length": len(self.values),
               "history_steps": [s for s in self.steps if s is not None]}
        for i, v in enumerate(self.values):
            out[f"history_{i}"] = v
        return out

    def set_state(self, state: dict):
        self.dt = float(state["dt"])
        self.accepted, self.rejected = int(state["accepted"]), int(state["rejected"])
        self.growth_limited = int(state.get("growth_limited", 0))
        n = int(state["history_length"])
        self.values = [np.array(state[f"history_{i}"], dtype=float) for i in range(n)]
        steps = [float(s) for s in state["history_steps"]]
        self.steps = (steps + [None])[:n]

    # ------------------------------------------------------------ the loop
    def _step_size(self, t, target) -> float:
        dt = self.dt
        remaining = target - t
        if remaining <= dt * (1 + 1e-9):
            return remaining
        if self.adaptive and remaining < 2 * dt:
            return 0.5 * remaining           # two even steps instead of a step and a sliver
        return dt

    @staticmethod
    def _landing(solver, dt, target):
        """The new time: exactly ``target`` when the step was sized to reach it."""
        return target if solver.t + dt >= target - 1e-12 * max(1.0, abs(target)) else None

    def _failed(self, solver, dt, exc):
        solver.reject()
        self.rejected += 1
        log.warning("step t = %.6g s, dt = %.3g s failed (%s block): %s", solver.t, dt, exc.block, exc)
        self.dt = dt * self.failure_shrink
        if self.dt < self.dt_min:
            raise StepStop(f"time step fell below dt_min = {self.dt_min:g} s at t = {solver.t:.6g} s "
                           f"after a failed step in the {exc.block} block: {exc}") from None

    def _rejected_by_error(self, solver, dt, err, q):
        """Count a step rejected by its error estimate and shrink Δt, or stop at dt_min."""
        self.rejected += 1
        if dt <= self.dt_min * (1 + 1e-9):
            raise StepStop(f"time step reached dt_min = {self.dt_min:g} s at t = {solver.t:.6g} s with the "
                           f"error estimate still {err:.3g} x the tolerance {self.tolerance:g}: the dynamics "
                           "is faster than dt_min (check `fipy-rafts analyze` for the growth time)")
        self.dt = max(self.next_dt(dt, err if np.isfinite(err) else 1e6, q), self.dt_min)

    def _first_step(self, solver, target) -> StepOutcome:
        """The first step of a run, by step doubling: a step Δt and two steps Δt/2 (backward Euler)
        from the same state; each half step's local error is ≈ (y_Δt − y_Δt/2,Δt/2)/2.  Accepted:
        the two half steps.  (With no history there is no predictor; step doubling also sees that a
        step over a stiff transient, such as the initial Kelvin–Voigt creep, is accurate.)"""
        rejected = 0
        while True:
            dt = self._step_size(solver.t, target)
            half = bdf_step(1, 0.5 * dt)
            start = solver.snapshot()
            try:
                solver.solve_step(bdf_step(1, dt))
                y_full = solver.trial_vector()
                solver.reject()
                solver.solve_step(half)
                solver.accept(half.dt)
                y_half = solver.state_vector()
                info = solver.solve_step(half)
            except StepFailure as exc:
                solver.restore(start)
                rejected += 1
                self._failed(solver, dt, exc)
                continue
            y_new = solver.trial_vector()
            err = self._norm(0.5 * (y_full - y_new)) if np.all(np.isfinite(y_full)) else np.inf
            if err > 1.0 or not np.all(np.isfinite(y_new)):
                solver.reject()
                solver.restore(start)
                rejected += 1
                self._rejected_by_error(solver, dt, err, 1)
                continue
            solver.accept(half.dt, self._landing(solver, half.dt, target))
            self.accepted += 2
            self._record(y_half, half.dt)
            self._record(solver.state_vector(), half.dt)
            self.dt = self.next_dt(half.dt, err, 1)
            return self._after_accept(solver, info, dt, err, rejected)

    def _after_accept(self, solver, info, dt, err, rejected) -> StepOutcome:
        limited = False
        if self.growth_limit is not None and self.adaptive:
            limit = self.growth_limit(solver)
            if limit < self.dt:
                self.dt = max(limit, self.dt_min)
                self.growth_limited += 1
                limited = True
        self._check_ranges(solver)
        return StepOutcome(info, dt, err, rejected, limited)

    def advance(self, solver, target) -> StepOutcome:
        """Take one accepted step of ``solver`` towards ``target`` (an output or end time), retrying
        rejected and failed attempts; raises :class:`StepStop` when it cannot.

        The first step of a run (no history) is taken by step doubling (:meth:`_first_step`): the
        outcome then covers two accepted half steps."""
        if self.adaptive and len(self.values) == 1:
            return self._first_step(solver, target)
        rejected = 0
        while True:
            dt = self._step_size(solver.t, target)
            bdf = bdf_step(self.order(), dt, self.steps[0] if self.order() == 2 else None)
            try:
                info = solver.solve_step(bdf)
            except StepFailure as exc:
                rejected += 1
                self._failed(solver, dt, exc)
                continue
            y_new = solver.trial_vector()
            if not np.all(np.isfinite(y_new)):
                solver.reject()
                rejected += 1
                self.rejected += 1
                self.dt = dt * self.failure_shrink
                if self.dt < self.dt_min:
                    raise StepStop(f"non-finite values at t = {solver.t:.6g} s with dt at its minimum")
                continue
            err, q = self.estimate(y_new, bdf) if self.adaptive else (0.0, bdf.order)
            if self.adaptive and err > 1.0:
                solver.reject()
                rejected += 1
                self._rejected_by_error(solver, dt, err, q)
                continue
            solver.accept(dt, self._landing(solver, dt, target))
            self.accepted += 1
            self._record(solver.state_vector(), dt)
            if self.adaptive:
                # no growth right after a rejection (Hairer, Norsett & Wanner, Solving ODEs I, II.4)
                self.dt = min(self.next_dt(dt, err, q), dt) if rejected else self.next_dt(dt, err, q)
            return self._after_accept(solver, info, dt, err, rejected)

    def advance_to(self, solver, t_end, *, stop_times=(), callback=None, step=None) -> list:
        """Accepted steps of ``solver`` up to ``t_end`` (exactly), hitting every ``stop_times`` entry
        inside (t, t_end) exactly; ``callback(solver, outcome)`` runs after every accepted step.
        Returns the list of :class:`StepOutcome`; calling it again continues with the step size and
        history it left off with.  ``step(solver, target)`` replaces :meth:`advance` for one step
        (a solver that times its steps)."""
        step = self.advance if step is None else step
        marks = sorted({float(s) for s in stop_times if solver.t < s < t_end} | {float(t_end)})
        out = []
        for mark in marks:
            while solver.t < mark - 1e-12 * max(1.0, abs(mark)):
                outcome = step(solver, mark)
                out.append(outcome)
                if callback is not None:
                    callback(solver, outcome)
        return out

    def _check_ranges(self, solver):
        if self.species_range is None:
            return
        lo, hi = self.species_range
        for name, a in solver.species_fields().items():
            if a.min() < lo or a.max() > hi:
                raise StepStop(f"{name} left the allowed range [{lo:g}, {hi:g}] at t = {solver.t:.6g} s "
                               f"(min {a.min():.4g}, max {a.max():.4g}); set solver.species_min/max to allow it")
