"""The staggered time stepper: species ⇄ mechanics sweeps and adaptive steps.

One time step t → t + Δt (backward Euler in both blocks) is the fixed point
φ = H(φ) of the map

    φ ↦ n = Species(n_old; φ, α(t + Δt))  ↦  (W(n), K_r(n))  ↦  φ' = Mechanics(u_old; W, K_r, Δt)

iterated by :mod:`fipy_rafts.coupling` (Gauss–Seidel, Aitken or Anderson)
until both block changes, measured in the max norm,

    |φ_k+1 − φ_k|∞ ≤ tol   and   |n_k+1 − n_k|∞ ≤ tol          (tol = solver.coupling_tolerance)

A step whose sweeps do not converge within ``solver.max_sweeps`` (or stall:
no halving of the φ residual in :data:`STALL_SWEEPS` sweeps), whose
mechanics fails, or that produces a non-finite value is retried with Δt/4.

Adaptive steps (:class:`StepController`): the local error of backward Euler
is estimated from the linear predictor y_p = y_n + Δt (y_n − y_n−1)/Δt_prev,

    LTE ≈ Δt/(Δt + Δt_prev) · (y_n+1 − y_p),     err = ‖LTE‖ / tol

over y = (ξ, ζ, φ) at the cells (absolute: the fields are O(1)), in the
max norm or (``time.error_norm = "rms"``) the area-weighted root mean
square ‖e‖ = (Σ_c A_c e_c² / Σ_c A_c)^(1/2) over the three fields (the
norm of Hairer–Wanner's step control: the max norm makes the moving raft
interfaces, a few cells, set the step of the whole membrane).  The first
step, with no history, uses the constant predictor (conservative).  Steps
with err > 1 are rejected; the next step is Δt · clip(0.9 err^(−1/2), 0.2, 2),
bounded by [dt_min, dt_max].  Reaching dt_min stops the run.

Scene reductions (each logged once): ``scene.model = "species"`` has no
mechanics (φ ≡ 1); ``solver.mechanics = "local-linear"`` replaces the
mechanics by φ = 1 + W/(4G); ``"auto"`` drops the viscous term of a step
when η/(4G) < 1e-4 Δt (quasi-static elastic); a frozen ζ
(``parameters.include_zeta = false``) is not solved.

The stepper calls the physics modules only through their public methods.
"""
from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from .coupling import make_accelerator

log = logging.getLogger(__name__)

__all__ = ["StepFailure", "StepController", "StaggeredStepper", "StepInfo"]

#: norms of the local error estimate: "max" over cells, or "rms" (area-weighted root mean square)
ERROR_NORMS = ("max", "rms")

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


@dataclasses.dataclass
class StepInfo:
    dt: float
    sweeps: int
    residuals: list
    mechanics_iterations: int
    mechanics_mode: str
    converged: bool


class StepController:
    """Backward-Euler error estimate and step-size choice (see module docstring)."""

    def __init__(self, tolerance, dt_min, dt_max, adaptive=True, safety=0.9, grow=2.0, shrink=0.2,
                 norm="max", weights=None):
        if norm not in ERROR_NORMS:
            raise ValueError(f"norm: {norm!r} is not one of {', '.join(ERROR_NORMS)}")
        self.tolerance = tolerance
        self.dt_min = dt_min
        self.dt_max = dt_max
        self.adaptive = adaptive
        self.safety, self.grow, self.shrink = safety, grow, shrink
        self.norm = norm
        self.weights = None if weights is None else np.asarray(weights, dtype=float) / np.sum(weights)

    def error(self, y_new, y_n, y_prev, dt, dt_prev) -> float:
        if y_prev is None or dt_prev is None:
            lte = 0.5 * (y_new - y_n)
        else:
            pred = y_n + dt * (y_n - y_prev) / dt_prev
            lte = dt / (dt + dt_prev) * (y_new - pred)
        if self.norm == "max":
            return float(np.max(np.abs(lte))) / self.tolerance
        w = self.weights if self.weights is not None else np.full(lte.shape, 1.0 / lte.size)
        return float(np.sqrt(w @ lte ** 2)) / self.tolerance

    def next_dt(self, dt, err) -> float:
        if not self.adaptive:
            return dt
        factor = self.grow if err <= 0 else float(np.clip(self.safety * err ** -0.5, self.shrink, self.grow))
        return float(np.clip(dt * factor, self.dt_min, self.dt_max))


class StaggeredStepper:
    """Sweep-coupled species and mechanics for one scene.

    Parameters
    ----------
    species : SpeciesSolver (``solve_step(dt, alpha, phi)``, ``accept()``, ``reject()``,
        ``kr()``, ``thickening_source()``, cell variables ``xi``, ``zeta``)
    mechanics : object with ``solve(W, Kr, dt=None, u_old=None, u_guess=None)`` or None
    ligand : LigandSource (cell pattern)
    shear_modulus, viscosity_reference : float
        For the local-linear closure and the quasi-static test.
    mechanics_mode : {"auto", "quasi-static", "viscous", "local-linear", "none"}
    """

    def __init__(self, species, mechanics, ligand, *, n_cells, shear_modulus, viscosity_reference,
                 mechanics_mode="auto", coupling="anderson", coupling_tolerance=1e-6, max_sweeps=30):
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
        # committed state
        self.t = 0.0
        self.u = np.zeros((n_cells, 2))
        self.phi = np.ones(n_cells)
        self.mech = None          # last accepted mechanics result (or None)
        self.mech_state = None    # its full Newton vector (the state of the next viscous step)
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

    # -------------------------------------------------------------- one step
    def solve_step(self, dt) -> StepInfo:
        """Compute the state at t + dt from the committed state (nothing is committed)."""
        t_new = self.t + dt
        alpha = self.ligand.alpha(t_new)
        mode = self._mode_for(dt)
        self.accelerator.reset()
        phi_x = self.phi.copy()
        u_guess = self.mech_state
        n_prev = None
        residuals = []
        mech_iters = 0
        result = None
        for sweep in range(1, self.max_sweeps + 1):
            t0 = time.perf_counter()
            self.species.solve_step(dt, alpha, phi_x)
            n_now = self._species_vector()
            self.timing["species"] += time.perf_counter() - t0
            if not np.all(np.isfinite(n_now)):
                raise StepFailure(f"species produced non-finite values at sweep {sweep} (dt = {dt:.3g} s)",
                                  "species", residuals)
            if mode == "none":
                self._trial = (n_now, phi_x, self.u, None)
                return StepInfo(dt, 1, [], 0, mode, True)
            t0 = time.perf_counter()
            W = self.species.thickening_source()
            Kr = self.species.kr()
            if mode == "local-linear":
                phi_h = 1.0 + W / (4.0 * self.G)
            else:
                from .mechanics import MechanicsError
                try:
                    result = self.mechanics.solve(W, Kr, dt=dt if mode == "viscous" else None,
                                                  u_old=self.mech if self.mech is not None and
                                                  hasattr(self.mech, "state") else self.mech_state,
                                                  u_guess=u_guess, continuation=sweep == 1)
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
                return StepInfo(dt, sweep, residuals, mech_iters, mode, True)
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

    def accept(self, dt):
        n_now, phi, u, result = self._trial
        self.species.accept()
        self.phi = np.array(phi, dtype=float)
        self.u = np.array(u, dtype=float)
        self.mech = result
        if result is not None:
            self.mech_state = np.array(result.state)
        self.t += dt
        self._trial = None

    def reject(self):
        self.species.reject()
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
        return state

    def set_state(self, state: dict):
        self.t = float(state["t"])
        self.u = np.array(state["u"], dtype=float)
        self.phi = np.array(state["phi"], dtype=float)
        self.mech = None
        self.mech_state = np.array(state["mech_state"], dtype=float) if "mech_state" in state else None
        if "J0" in state:
            self.mech = _MechanicsFields(u=self.u, J0=np.array(state["J0"]), phi=self.phi,
                                         trC=np.array(state["trC"]))


@dataclasses.dataclass
class _MechanicsFields:
    u: np.ndarray
    J0: np.ndarray
    phi: np.ndarray
    trC: np.ndarray
