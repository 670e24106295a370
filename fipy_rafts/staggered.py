r"""The staggered species ⇄ mechanics step, the coupler of the two solvers (model guide §11); its step control is :mod:`fipy_rafts.step_control`.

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
"""
from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from .bdf import BDFStep, bdf_step
from .coupling import make_accelerator
from .step_control import (ERROR_NORMS, TIME_SCHEMES, StepController, StepFailure, StepInfo, StepOutcome,
                           StepStop)

log = logging.getLogger(__name__)

#: the staggered stepper; the step-control names are re-exported for code that imported them from here
__all__ = ["StaggeredStepper", "StepFailure", "StepStop", "StepController", "StepInfo", "StepOutcome",
           "ERROR_NORMS", "TIME_SCHEMES"]

#: a step whose φ residual has not halved over this many sweeps (against the best of the
#: previous as many) is abandoned early and retried smaller
STALL_SWEEPS = 4

#: η/(4G) below this fraction of Δt makes "auto" mechanics quasi-static for the step
QUASI_STATIC_RATIO = 1e-4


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
        #: the step control that :meth:`advance` uses (:class:`~fipy_rafts.step_control.StepController`)
        self.controller = None
        self._controller_stale = True  # the state changed behind the controller's back

    # -------------------------------------------------------------- the solver API
    def attach(self, controller):
        """Use ``controller`` for :meth:`advance`; its history (``start``/``set_state``) is the
        committed state's."""
        self.controller = controller
        self._controller_stale = False

    def step(self, dt) -> StepInfo:
        """One fixed step of ``dt``, accepted: BDF2 when an accepted step lies behind the committed
        state and the controller's scheme (BDF2 without one) allows it, else backward Euler.  Raises
        :class:`StepFailure` when the sweeps or the mechanics fail."""
        max_order = self.controller.max_order if self.controller is not None else 2
        order = 2 if max_order >= 2 and self.phi_prev is not None and self.dt_prev else 1
        info = self.solve_step(bdf_step(order, float(dt), self.dt_prev if order == 2 else None))
        self.accept(dt)
        self._controller_stale = True
        return info

    def advance(self, t_end, *, stop_times=(), callback=None) -> list:
        """Accepted steps to ``t_end`` under :attr:`controller`, hitting ``stop_times`` exactly;
        ``callback(stepper, outcome)`` after each (:meth:`StepController.advance_to`).  If the state
        was changed since the controller last saw it (fixed :meth:`step` calls, :meth:`set_state`),
        the controller starts afresh from it (first step by step doubling)."""
        if self.controller is None:
            raise RuntimeError("StaggeredStepper.advance needs a step controller: set stepper.controller = "
                               "StepController.from_scene(scene, weights=...)")
        if self._controller_stale or not self.controller.values:
            self.controller.start(self.state_vector())
            self._controller_stale = False
        return self.controller.advance_to(self, t_end, stop_times=stop_times, callback=callback)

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
        stale = self._controller_stale       # a return to the committed state the controller knows
        self.species.set_state(species)
        self.set_state(state)
        self._controller_stale = stale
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
        self._controller_stale = True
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
