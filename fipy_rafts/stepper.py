r"""Time stepping: the staggered species ⇄ mechanics step and the adaptive step controller.

One staggered step
------------------
A step t_n → t_{n+1} = t_n + Δt of the BDF formula of order p (:mod:`fipy_rafts.bdf`: backward
Euler, or variable-step BDF2 once an accepted step lies behind t_n) in both blocks is the fixed
point φ = H(φ) of the map

    φ ↦ n = Species(n_n, n_{n−1}; φ, α(t_{n+1}))  ↦  (W(n), K_r(n))  ↦  φ' = Mechanics(F_n, F_{n−1}; W, K_r)

iterated by :mod:`fipy_rafts.coupling` (Gauss–Seidel, Aitken or Anderson) until both block
changes, in the max norm, are below ``solver.coupling_tolerance``:
|φ_{k+1} − φ_k|∞ ≤ tol and |n_{k+1} − n_k|∞ ≤ tol.  The species use the same BDF formula as the
Kelvin–Voigt rate of the mechanics, Ḟ0 = (a0 F0 + a1 F_n + a2 F_{n−1})/Δt, which the mechanics
solves as a backward-Euler rate from the history state x* = −(a1 x_n + a2 x_{n−1})/a0 with the
step Δt/a0 (the face F0 is affine in the Newton vector x, so x* carries F*).  The converged sweeps
are therefore one BDF step of the coupled system, of order p.

The first sweep starts from the extrapolation of the last accepted steps (φ, n and the mechanics
state; :meth:`fipy_rafts.bdf.BDFStep.extrapolate`), which is also the linearisation point of the
convex part of f′.  A step whose sweeps do not converge within ``solver.max_sweeps`` (or stall: no
halving of the φ residual in :data:`STALL_SWEEPS` sweeps), whose mechanics fails, or that produces a
non-finite value raises :class:`StepFailure`.

Scene reductions (each logged once): ``scene.model = "species"`` has no mechanics (φ ≡ 1);
``solver.mechanics = "local-linear"`` replaces the mechanics by φ = 1 + W/(4G); ``"auto"`` drops the
viscous term of a step when η/(4G) < 1e-4 Δt (quasi-static elastic); a frozen ζ
(``parameters.include_zeta = false``) is not solved.

Step control (:class:`StepController`)
--------------------------------------
The controller owns the accept/reject loop of both solvers: the local error estimate, the
tolerance's meaning, accept/reject, retry factors, the dt_min stop, the growth-rate limit and the
species-range check.  The estimated local error of y = (ξ, ζ, φ) at the cells (absolute: the fields
are O(1)) is, for a step of order p taken after the accepted values y_n, y_{n−1}, …,

* BDF1: LTE ≈ Δt/(Δt + Δt_n) · (y_{n+1} − y^P) with the linear predictor y^P through y_n, y_{n−1}
  (at constant steps this is 1.5× the Milne value Δt/(2Δt + Δt_n): a conservative estimate); the
  first step of a run, with no history, uses ½ (y_{n+1} − y_n);
* BDF2: Milne's device with the quadratic predictor through y_n, y_{n−1}, y_{n−2},
  LTE ≈ C_c/(C_c + Π/3!) · (y_{n+1} − y^P) (:func:`fipy_rafts.bdf.local_error_factor`; 2/11 at
  constant steps); until three values exist, the BDF1 estimate (conservative).

err = ‖LTE‖/tolerance in the max norm or (``time.error_norm = "rms"``) the area-weighted root mean
square ‖e‖ = (Σ_c A_c e_c² / Σ_c A_c)^½ over the three fields.  A step with err > 1 is rejected and
retried at Δt · clip(0.9 err^(−1/(q+1)), 0.2, 2) (q the order of the estimate); a failed step is
retried at Δt/4; an accepted step proposes the next Δt by the same rule (without growth right
after a rejection), capped by the step-ratio limit 2 (:data:`fipy_rafts.bdf.MAX_STEP_RATIO`: BDF2
is zero-stable for ratios below 1 + √2), ``dt_max`` and the growth-rate limit (:class:`fipy_rafts.stability.GrowthRateLimit`).  A rejected or
failed step is retried with the same history (variable-step BDF2 stays valid for any smaller ratio),
so only the first step of a run (or of a restart without history) is first order.  Output times
are hit exactly; a step that would leave less than itself before an output time is halved instead
of leaving a sliver.  Reaching dt_min stops the run (:class:`StepStop`).
"""
from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from .bdf import MAX_STEP_RATIO, BDFStep, bdf_step, local_error_factor, predict
from .coupling import make_accelerator

log = logging.getLogger(__name__)

__all__ = ["StepFailure", "StepStop", "StepController", "StaggeredStepper", "StepInfo", "StepOutcome",
           "ERROR_NORMS", "TIME_SCHEMES"]

#: norms of the local error estimate: "max" over cells, or "rms" (area-weighted root mean square)
ERROR_NORMS = ("max", "rms")

#: time schemes of the scene key ``time.scheme`` and their BDF orders
TIME_SCHEMES = {"bdf1": 1, "bdf2": 2}

#: a step whose φ residual has not halved over this many sweeps (against the best of the
#: previous as many) is abandoned early and retried smaller
STALL_SWEEPS = 4

#: η/(4G) below this fraction of Δt makes "auto" mechanics quasi-static for the step
QUASI_STATIC_RATIO = 1e-4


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
                self.rejected += 1
                if dt <= self.dt_min * (1 + 1e-9):
                    raise StepStop(f"time step reached dt_min = {self.dt_min:g} s at t = {solver.t:.6g} s with the "
                                   f"error estimate still {err:.3g} x the tolerance {self.tolerance:g}: the dynamics "
                                   "is faster than dt_min (check `fipy-rafts analyze` for the growth time)")
                self.dt = max(self.next_dt(dt, err if np.isfinite(err) else 1e6, 1), self.dt_min)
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
                self.rejected += 1
                if dt <= self.dt_min * (1 + 1e-9):
                    raise StepStop(f"time step reached dt_min = {self.dt_min:g} s at t = {solver.t:.6g} s with the "
                                   f"error estimate still {err:.3g} x the tolerance {self.tolerance:g}: the dynamics "
                                   "is faster than dt_min (check `fipy-rafts analyze` for the growth time)")
                self.dt = max(self.next_dt(dt, err, q), self.dt_min)
                continue
            solver.accept(dt, self._landing(solver, dt, target))
            self.accepted += 1
            self._record(solver.state_vector(), dt)
            if self.adaptive:
                # no growth right after a rejection (Hairer, Norsett & Wanner, Solving ODEs I, II.4)
                self.dt = min(self.next_dt(dt, err, q), dt) if rejected else self.next_dt(dt, err, q)
            return self._after_accept(solver, info, dt, err, rejected)

    def _check_ranges(self, solver):
        if self.species_range is None:
            return
        lo, hi = self.species_range
        for name, a in solver.species_fields().items():
            if a.min() < lo or a.max() > hi:
                raise StepStop(f"{name} left the allowed range [{lo:g}, {hi:g}] at t = {solver.t:.6g} s "
                               f"(min {a.min():.4g}, max {a.max():.4g}); set solver.species_min/max to allow it")


# ------------------------------------------------------------------ the staggered step
class StaggeredStepper:
    """Sweep-coupled species and mechanics for one scene.

    Parameters
    ----------
    species : SpeciesSolver (``solve_step(dt, alpha, phi, bdf=)``, ``predict(bdf)``, ``accept()``,
        ``reject()``, ``kr()``, ``thickening_source()``, cell variables ``xi``, ``zeta``)
    mechanics : object with ``solve(W, Kr, dt=None, u_old=None, u_guess=None)`` and ``face_F(x)``, or None
    ligand : LigandSource (cell pattern)
    shear_modulus, viscosity_reference : float
        For the local-linear closure and the quasi-static test.
    mechanics_mode : {"auto", "quasi-static", "viscous", "local-linear", "none"}
    predictor : bool
        Start the sweeps of a step from the extrapolation of the last accepted steps.
    """

    def __init__(self, species, mechanics, ligand, *, n_cells, shear_modulus, viscosity_reference,
                 mechanics_mode="auto", coupling="anderson", coupling_tolerance=1e-6, max_sweeps=30,
                 predictor=True):
        self.species = species
        self.mechanics = mechanics
        self.ligand = ligand
        self.G = shear_modulus
        self.eta_ref = viscosity_reference
        self.mechanics_mode = "none" if mechanics is None and mechanics_mode != "local-linear" else mechanics_mode
        self.accelerator = make_accelerator(coupling)
        self.tol = coupling_tolerance
        self.max_sweeps = max_sweeps
        self.n_cells = n_cells
        self.predictor = bool(predictor)
        # committed state, and the accepted state before it (BDF2 history, predictor)
        self.t = 0.0
        self.u = np.zeros((n_cells, 2))
        self.phi = np.ones(n_cells)
        self.phi_prev = None
        self.dt_prev = None
        self.mech = None              # last accepted mechanics result (or None)
        self.mech_state = None        # its full Newton vector (the state of the next viscous step)
        self.mech_state_prev = None   # the Newton vector of the accepted state before it
        self._trial = None
        self._last_mode = None
        self.timing = {"species": 0.0, "mechanics": 0.0}

    # -------------------------------------------------------------- helpers
    def _mode_for(self, dt) -> str:
        m = self.mechanics_mode
        if m == "auto":
            m = "quasi-static" if self.eta_ref / (4 * self.G) < QUASI_STATIC_RATIO * dt else "viscous"
        if m != self._last_mode:
            log.info("mechanics for dt = %.3g s: %s", dt, m)
            self._last_mode = m
        return m

    def species_fields(self) -> dict:
        """ξ and ζ at the cells (current iterate of the species solver)."""
        return {"xi": np.array(self.species.xi.value), "zeta": np.array(self.species.zeta.value)}

    def _species_vector(self):
        f = self.species_fields()
        return np.concatenate([f["xi"], f["zeta"]])

    def _mechanics_start(self):
        """The committed mechanics state as a Newton vector (or the solver's own input kind)."""
        if self.mech is not None and hasattr(self.mech, "state"):
            return self.mech.state
        return self.mech_state

    # -------------------------------------------------------------- one step
    def solve_step(self, step) -> StepInfo:
        """Compute the state at t + dt from the committed state (nothing is committed).

        ``step`` is a :class:`fipy_rafts.bdf.BDFStep`, or a float (backward Euler at that dt)."""
        bdf = step if isinstance(step, BDFStep) else bdf_step(1, float(step))
        dt = bdf.dt
        if bdf.order == 2 and (self.phi_prev is None or self.dt_prev is None):
            raise ValueError("BDF2 needs an accepted step behind the committed state")
        t_new = self.t + dt
        alpha = self.ligand.alpha(t_new)
        mode = self._mode_for(dt)
        self.accelerator.reset()
        extrapolate = self.predictor and self.phi_prev is not None
        # the predictor: the linear extrapolation of the last two accepted states
        guess = bdf if bdf.order == 2 else (bdf_step(2, dt, self.dt_prev) if extrapolate else None)
        phi_x = guess.extrapolate(self.phi, self.phi_prev) if extrapolate else self.phi.copy()
        if extrapolate:
            self.species.predict(guess)
        x_n = self._mechanics_start()
        u_guess = x_n
        if extrapolate and x_n is not None and self.mech_state_prev is not None:
            u_guess = guess.extrapolate(np.asarray(x_n), self.mech_state_prev)
        # the BDF rate of F0 as a backward-Euler rate from x* with the step dt/a0
        u_old, dt_rate = x_n, dt
        if bdf.order == 2 and x_n is not None and self.mech_state_prev is not None:
            u_old, dt_rate = bdf.history(np.asarray(x_n), self.mech_state_prev), bdf.effective_dt
        n_prev = None
        residuals = []
        mech_iters = 0
        result = None
        for sweep in range(1, self.max_sweeps + 1):
            t0 = time.perf_counter()
            self.species.solve_step(dt, alpha, phi_x, bdf=bdf)
            n_now = self._species_vector()
            self.timing["species"] += time.perf_counter() - t0
            if not np.all(np.isfinite(n_now)):
                raise StepFailure(f"species produced non-finite values at sweep {sweep} (dt = {dt:.3g} s)",
                                  "species", residuals)
            if mode == "none":
                self._trial = (n_now, phi_x, self.u, None)
                return StepInfo(dt=dt, converged=True, sweeps=1, mechanics_mode=mode, order=bdf.order)
            t0 = time.perf_counter()
            W = self.species.thickening_source()
            Kr = self.species.kr()
            if mode == "local-linear":
                phi_h = 1.0 + W / (4.0 * self.G)
            else:
                from .mechanics import MechanicsError
                try:
                    result = self.mechanics.solve(W, Kr, dt=dt_rate if mode == "viscous" else None,
                                                  u_old=u_old, u_guess=u_guess, continuation=sweep == 1)
                except MechanicsError as exc:
                    raise StepFailure(f"mechanics failed at sweep {sweep} (dt = {dt:.3g} s): {exc}",
                                      "mechanics", residuals) from None
                mech_iters += result.iterations
                u_guess = result.state
                phi_h = result.phi
            self.timing["mechanics"] += time.perf_counter() - t0
            r_phi = float(np.max(np.abs(phi_h - phi_x)))
            r_n = float(np.max(np.abs(n_now - n_prev))) if n_prev is not None else np.inf
            residuals.append((r_phi, r_n))
            n_prev = n_now
            if r_phi <= self.tol and (r_n <= self.tol or r_phi <= 1e-3 * self.tol):
                self._trial = (n_now, phi_h, result.u if result is not None else self.u, result)
                return StepInfo(dt=dt, converged=True, residuals=residuals, order=bdf.order, sweeps=sweep,
                                mechanics_iterations=mech_iters, mechanics_mode=mode)
            recent = [r for r, _ in residuals[-2 * STALL_SWEEPS:]]
            if sweep >= 2 * STALL_SWEEPS and min(recent[STALL_SWEEPS:]) > 0.5 * min(recent[:STALL_SWEEPS]):
                hist = ", ".join(f"{a:.2e}" for a, _ in residuals)
                raise StepFailure(f"coupled sweeps stalled (no halving of the phi residual in {STALL_SWEEPS} "
                                  f"sweeps, dt = {dt:.3g} s); phi residual history: {hist}", "coupling", residuals)
            phi_x = self.accelerator.update(phi_x, phi_h)
        hist = ", ".join(f"{a:.2e}" for a, _ in residuals)
        raise StepFailure(f"coupled sweeps did not converge in {self.max_sweeps} sweeps (dt = {dt:.3g} s); "
                          f"phi residual history: {hist}", "coupling", residuals)

    def trial_vector(self):
        n_now, phi, _, _ = self._trial
        return np.concatenate([n_now, phi])

    def state_vector(self):
        return np.concatenate([self._species_vector(), self.phi])

    def accept(self, dt, t_new=None):
        """Commit the trial; the time becomes ``t_new`` (exactly) or t + dt."""
        n_now, phi, u, result = self._trial
        self.species.accept()
        self.phi_prev = self.phi
        self.phi = np.array(phi, dtype=float)
        self.u = np.array(u, dtype=float)
        previous = self._mechanics_start()
        self.mech_state_prev = None if previous is None else np.array(previous, dtype=float)
        self.mech = result
        if result is not None:
            self.mech_state = np.array(result.state)
        if self.mechanics is not None and hasattr(self.mechanics, "drop_kept_factor"):
            # modified Newton keeps its Jacobian factor within a step only, so that every step (and a
            # restart from a checkpoint) begins from the same solver state
            self.mechanics.drop_kept_factor()
        self.dt_prev = float(dt)
        self.t = self.t + dt if t_new is None else float(t_new)
        self._trial = None

    def reject(self):
        self.species.reject()
        self._trial = None

    def snapshot(self):
        """The committed state of both blocks (:meth:`restore` returns to it)."""
        return self.species.state(), self.get_state(), self.mech

    def restore(self, snapshot):
        species, state, mech = snapshot
        self.species.set_state(species)
        self.set_state(state)
        self.mech = mech
        self._trial = None

    # -------------------------------------------------------------- fields
    def mechanics_fields(self) -> dict:
        """J0, φ, tr C (and u) at the cells for the committed state."""
        if self.mech is not None:
            return {"J0": np.asarray(self.mech.J0), "phi": np.asarray(self.mech.phi),
                    "trC": np.asarray(self.mech.trC), "ux": self.u[:, 0], "uy": self.u[:, 1]}
        # no mechanics (or local-linear): homogeneous-in-plane reading with J0 = 1/φ
        J0 = 1.0 / self.phi
        return {"J0": J0, "phi": self.phi, "trC": 2 * J0 + self.phi ** 2, "ux": self.u[:, 0], "uy": self.u[:, 1]}

    def get_state(self) -> dict:
        state = {"t": self.t, "u": self.u.copy(), "phi": self.phi.copy()}
        if self.mech is not None:
            state.update(J0=np.asarray(self.mech.J0).copy(), trC=np.asarray(self.mech.trC).copy())
        if self.mech_state is not None:
            state["mech_state"] = self.mech_state.copy()
        if self.phi_prev is not None:
            state["phi_prev"] = self.phi_prev.copy()
            state["dt_prev"] = self.dt_prev
        if self.mech_state_prev is not None:
            state["mech_state_prev"] = self.mech_state_prev.copy()
        return state

    def set_state(self, state: dict):
        self.t = float(state["t"])
        self.u = np.array(state["u"], dtype=float)
        self.phi = np.array(state["phi"], dtype=float)
        self.mech = None
        self.mech_state = np.array(state["mech_state"], dtype=float) if "mech_state" in state else None
        self.mech_state_prev = (np.array(state["mech_state_prev"], dtype=float) if "mech_state_prev" in state
                                else None)
        self.phi_prev = np.array(state["phi_prev"], dtype=float) if "phi_prev" in state else None
        self.dt_prev = float(state["dt_prev"]) if "dt_prev" in state else None
        if "J0" in state:
            self.mech = _MechanicsFields(u=self.u, J0=np.array(state["J0"]), phi=self.phi,
                                         trC=np.array(state["trC"]))


@dataclasses.dataclass
class _MechanicsFields:
    u: np.ndarray
    J0: np.ndarray
    phi: np.ndarray
    trC: np.ndarray
