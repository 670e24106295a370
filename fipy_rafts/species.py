r"""The two species ξ (GPCR) and ζ (MRP) as FiPy finite-volume (n, ψ = K_r μ) pairs with the
Lotka–Volterra kinetics, the remodelling Jacobian K_r and a given thickness stretch φ (a cell array per
call: φ ≡ 1, a prescribed φ(x, t), or the mechanics' latest iterate inside the stepper's sweeps).

The equations, their time discretisation (BDF, the convex split of the double well, the θ-scheme) and
the discrete free energy are in the model guide, §3 and §10–§11; the pair machinery is
:mod:`fipy_rafts.fv_pair`, the generic single-species solver :mod:`fipy_rafts.cahn_hilliard`.
"""
from __future__ import annotations

import time

import numpy as np
from fipy import CellVariable

from .bdf import BDFStep, bdf_step
from .cahn_hilliard import CahnHilliard, ConvergenceError
from .double_well import DoubleWell
from .energy import free_energy
from .fv_pair import (ASSEMBLIES, SCHEMES, SpeciesPair, TwoPointOperator, cell_array, discrete_gradient_energy,
                      fipy_mesh)
from .initial import initial_cell_xi
from .kinetics import inverse_remodelling_jacobian, remodelling_jacobian, thickening
from .linear_solvers import make_linear_solver
from .pair_system import PairSystem

#: the names tests and scripts imported from here before the split
_TwoPointOperator = TwoPointOperator

__all__ = ["SpeciesSolver", "initial_cell_xi", "CahnHilliard", "SCHEMES", "ASSEMBLIES", "discrete_gradient_energy",
           "ConvergenceError"]


# ---------------------------------------------------------------- the two species
class SpeciesSolver:
    r"""ξ and ζ as FiPy (n, ψ = K_r μ) pairs with kinetics, K_r and a given thickness stretch φ.

    Parameters
    ----------
    mesh : MembraneMesh or fipy mesh
    physics : fipy_rafts.scene.Physics
        Uses ``couplings`` (w_ξ, w_ζ), ``epsilon``, ``gamma``, ``mobility_xi/zeta``,
        ``mobility_law``, ``decay_xi/zeta``, ``inhibition_xi``, ``activation_zeta``, ``density_ratio``.
    xi0, zeta0 : float or cell array
        Initial fractions.
    include_zeta : bool or None
        Solve ζ (default ``physics.include_zeta``); if false ζ stays at ``zeta0``.
    linear_solver : {"lu", "gmres"}
    scheme : {"convex-split", "stabilized", "explicit"}
        Time discretisation of f′ (module docstring).
    stabilization : float or None
        S of the stabilised scheme.
    reference : (float, float) or None
        n_i⁰ of Δn_i = n_i − n_i⁰ in W and in the coupling energy; default the means of (xi0, zeta0).
    kr_reference : (float, float) or None
        The fractions at which K_r = 1 (s⁰ = ξ⁰ + ζ⁰); default ``reference``.
    reactions : bool
        False drops Γ_i (pure Cahn–Hilliard with K_r).
    mobility_law : {"constant", "degenerate"} or None
        Default ``physics.mobility_law``.
    solver_tolerance : float
        Relative tolerance of the GMRES option (LU ignores it).
    theta : float in [1/2, 1]
        θ of the transport/kinetics time levels (1: backward Euler, default; 1/2: trapezoidal).
    alpha0, phi0 : float or cell array
        α_ξ and φ at the initial time (α0 enters only the θ < 1 old-time part; φ0 the initial ψ).
    factor_reuse : bool
        Fast assembly: the sweeps of a step after the first solve from the kept factor of the
        species' last factorisation (:meth:`fipy_rafts.pair_system.PairSystem.solve_from`, to a
        residual 1e-3 of the current iterate's, else a new factorisation); kept within a step only,
        so a checkpoint (always between steps) needs nothing of it.

    Notes
    -----
    :meth:`solve_step` always works from the stored old state and may be called repeatedly within a
    step (the stepper's coupling iterations); :meth:`accept` makes the new state the old one,
    :meth:`reject` restores it.
    """

    def __init__(self, mesh, physics, *, xi0, zeta0, include_zeta=None, linear_solver="lu",
                 scheme="convex-split", stabilization=None, reference=None, kr_reference=None,
                 reactions=True, mobility_law=None, solver_tolerance=1e-12, theta=1.0, alpha0=0.0,
                 phi0=1.0, assembly="fast", factor_reuse=True):
        self.mesh = mesh
        self.fmesh = fm = fipy_mesh(mesh)
        self.physics = p = physics
        self.n_cells = nc = fm.numberOfCells
        self.cell_areas = np.asarray(fm.cellVolumes)
        self.include_zeta = p.include_zeta if include_zeta is None else bool(include_zeta)
        self.scheme = scheme
        self.linear_solver = linear_solver
        self.reactions = bool(reactions)
        xi0 = cell_array(xi0, nc, "xi0")
        zeta0 = cell_array(zeta0, nc, "zeta0")
        area = self.cell_areas.sum()
        if reference is None:
            reference = (float(xi0 @ self.cell_areas / area), float(zeta0 @ self.cell_areas / area))
        self.reference = tuple(float(x) for x in reference)
        self.kr_reference = self.reference if kr_reference is None else tuple(float(x) for x in kr_reference)
        self.couplings = tuple(float(w) for w in p.couplings)
        self.well = DoubleWell.from_epsilon(p.epsilon)
        self.gradient = float(p.gamma)
        law = p.mobility_law if mobility_law is None else mobility_law
        if not 0.5 <= float(theta) <= 1.0:
            raise ValueError(f"theta: must lie in [0.5, 1], got {theta}")
        self.theta = float(theta)
        self._operator = TwoPointOperator(fm)

        self.phi = cell_array(phi0, nc, "phi0")
        self.alpha = cell_array(alpha0, nc, "alpha0")
        self._alpha_old = np.array(self.alpha)
        xi = CellVariable(mesh=fm, name="xi", value=xi0, hasOld=True)
        zeta = CellVariable(mesh=fm, name="zeta", value=zeta0, hasOld=self.include_zeta)
        if linear_solver == "gmres":
            assembly = "fipy"          # the Krylov option exists for FiPy's own sweep only
        self.assembly = assembly
        system = PairSystem(fm) if assembly == "fast" else None
        self._xi_pair = SpeciesPair(xi, self.well, self.gradient, p.mobility_xi, law, scheme, stabilization,
                              make_linear_solver(linear_solver, solver_tolerance), self.theta, system, assembly,
                              kept_factor=factor_reuse)
        self._zeta_pair = None
        self._zeta_fixed = zeta
        if self.include_zeta:
            self._zeta_pair = SpeciesPair(zeta, self.well, self.gradient, p.mobility_zeta, law, scheme,
                                    stabilization, make_linear_solver(linear_solver, solver_tolerance),
                                    self.theta, system, assembly, kept_factor=factor_reuse)
        self._initialise_psi()
        self._update_explicit()

    def _rates(self, xi, zeta, alpha):
        """Reaction rates r_i (Γ_i = r_i n_i)."""
        p = self.physics
        if not self.reactions:
            return 0.0, 0.0
        return alpha - p.decay_xi - p.inhibition_xi * zeta, -p.decay_zeta + p.activation_zeta * xi

    def _inverse_kr(self, xi, zeta):
        return inverse_remodelling_jacobian(xi, zeta, self.physics.density_ratio, *self.kr_reference)

    def _initialise_psi(self):
        """ψ_i = K_r μ_i of the current state (consistent start for the θ-scheme, good first guess)."""
        kr = self.kr()
        phi = self.phi
        for pair, w in zip(self._pairs(), self.couplings):
            n = np.asarray(pair.n.value)
            mu = -w * (phi - 1.0) + self.well.derivative(n) - self.gradient * self._operator.divergence(n)
            pair.psi.setValue(kr * mu)
            pair.psi_accepted = np.array(pair.psi.value)

    def _update_explicit(self):
        """(1 − θ)[∇·(M∇ψ) + r n] of the old (= current, just accepted) state."""
        if self.theta == 1.0:
            return
        xi, zeta = np.asarray(self.xi.value), np.asarray(self.zeta.value)
        rates = self._rates(xi, zeta, self._alpha_old)
        for pair, rate in zip(self._pairs(), rates):
            transport = self._operator.divergence(pair.psi.value, pair.face_mobility())
            pair.explicit = (1.0 - self.theta) * (transport + rate * np.asarray(pair.n.value))

    @classmethod
    def from_scene(cls, mesh, scene, **kwargs) -> "SpeciesSolver":
        """Solver for a :class:`fipy_rafts.scene.Scene`: its parameters, initial fractions (plus the
        seeded uniform noise of ``initial.noise`` on ξ) and linear solver; ``kwargs`` override."""
        init = scene.initial
        n_cells = fipy_mesh(mesh).numberOfCells
        xi0 = initial_cell_xi(init, n_cells) if init.noise > 0 else np.full(n_cells, init.xi)
        options = {"xi0": xi0, "zeta0": init.zeta, "reference": (init.xi, init.zeta),
                   "linear_solver": scene.solver.linear_solver, "assembly": scene.solver.species_assembly}
        options.update(kwargs)
        return cls(mesh, scene.parameters, **options)

    # ------------------------------------------------------------ state
    @property
    def xi(self) -> CellVariable:
        return self._xi_pair.n

    @property
    def zeta(self) -> CellVariable:
        return self._zeta_pair.n if self._zeta_pair is not None else self._zeta_fixed

    def _pairs(self):
        return [self._xi_pair] + ([self._zeta_pair] if self._zeta_pair is not None else [])

    def state(self) -> dict:
        """Copies of the current fields: xi, zeta, psi_xi (, psi_zeta), alpha, and the BDF2 history
        xi_previous (, zeta_previous) once a step has been accepted."""
        out = {"xi": np.array(self.xi.value), "zeta": np.array(self.zeta.value),
               "psi_xi": np.array(self._xi_pair.psi.value), "alpha": np.array(self._alpha_old)}
        if self._xi_pair.older is not None:
            out["xi_previous"] = np.array(self._xi_pair.older)
        if self._zeta_pair is not None:
            out["psi_zeta"] = np.array(self._zeta_pair.psi.value)
            if self._zeta_pair.older is not None:
                out["zeta_previous"] = np.array(self._zeta_pair.older)
        return out

    def set_state(self, state: dict):
        """Set current and old state (e.g. from a checkpoint); ψ and the history are optional."""
        self._xi_pair.set_value(cell_array(state["xi"], self.n_cells, "xi"), state.get("psi_xi"),
                                state.get("xi_previous"))
        zeta = cell_array(state["zeta"], self.n_cells, "zeta")
        if self._zeta_pair is not None:
            self._zeta_pair.set_value(zeta, state.get("psi_zeta"), state.get("zeta_previous"))
        else:
            self._zeta_fixed.setValue(zeta)
        if state.get("psi_xi") is None:
            self._initialise_psi()
        if "alpha" in state:
            self._alpha_old = cell_array(state["alpha"], self.n_cells, "alpha")
        self._update_explicit()

    def set_fixed_stress(self, xi=0.0, zeta=0.0):
        """Stiffnesses c_i of the fixed-stress split of the species ⇄ mechanics coupling.

        With c_i = w_i²/(4G) the species solve includes the local linear mechanical response
        δφ ≈ w_i δn_i/(4G) implicitly: μ_i gets −c_i (n_i − n_i^k), n^k the previous coupling
        iterate.  The term vanishes at convergence; it turns the staggered iteration from one whose
        gain exceeds 1 in the spinodal (every unstable mode) into one that only sees the mismatch
        between the true mechanics and its local estimate (cf. the fixed-stress split of Biot
        poromechanics, Kim, Tchelepi & Juanes 2011).
        """
        self._xi_pair.fixed_stress = float(xi)
        if self._zeta_pair is not None:
            self._zeta_pair.fixed_stress = float(zeta)

    def accept(self):
        """The new state becomes the old state."""
        for pair in self._pairs():
            pair.accept()
        self._alpha_old = np.array(self.alpha)
        self._update_explicit()

    def reject(self):
        """Restore the old state (discard the iterates of this step)."""
        for pair in self._pairs():
            pair.reject()

    # ------------------------------------------------------------ stepping
    def set_sources(self, xi=None, zeta=None):
        """Extra source terms S_i (cell arrays, 1/s) added to ∂n_i/∂t (manufactured solutions)."""
        if xi is not None:
            self._xi_pair.source = cell_array(xi, self.n_cells, "source xi")
        if zeta is not None and self._zeta_pair is not None:
            self._zeta_pair.source = cell_array(zeta, self.n_cells, "source zeta")

    def solve_step(self, dt, alpha_new=0.0, phi=1.0, sweeps=1, tolerance=None, bdf: BDFStep | None = None) -> dict:
        r"""Advance from the stored old state to t_old + dt (without accepting).

        Parameters
        ----------
        dt : float
        alpha_new : float or cell array
            α_ξ at the new time.
        phi : float or cell array
            Thickness stretch at the new time.
        sweeps : int
            Maximum number of block Gauss–Seidel sweeps (each: one coupled (n, ψ) solve per species).
        tolerance : float or None
            Stop early when max |Δn| between two sweeps ≤ tolerance (None: exactly ``sweeps`` sweeps).
        bdf : BDFStep or None
            The time formula (:mod:`fipy_rafts.bdf`); None is backward Euler at ``dt`` (the θ-scheme
            when θ < 1).  BDF2 needs θ = 1 and an accepted step behind the current state.

        Returns
        -------
        dict
            ``sweeps``, ``change`` (max |Δn| of the last sweep), ``update_seconds`` (numpy
            coefficients), ``prepare_seconds`` (matrix assembly), ``solve_seconds`` (factorisation +
            solve), ``converged``.
        """
        bdf = self._check_bdf(dt, bdf)
        self.alpha = cell_array(alpha_new, self.n_cells, "alpha")
        self.phi = cell_array(phi, self.n_cells, "phi")
        prep = solve = update = 0.0
        change = np.inf
        done = 0
        for done in range(1, int(sweeps) + 1):
            change = 0.0
            for index, pair in enumerate(self._pairs()):
                t0 = time.perf_counter()
                xi, zeta = np.asarray(self.xi.value), np.asarray(self.zeta.value)
                pair.update(self._inverse_kr(xi, zeta), -self.couplings[index] * (self.phi - 1.0),
                            self._rates(xi, zeta, self.alpha)[index], bdf)
                update += time.perf_counter() - t0
                c, tp, ts = pair.sweep()
                change = max(change, c)
                prep += tp
                solve += ts
            if tolerance is not None and change <= tolerance:
                break
        converged = tolerance is None or change <= tolerance
        return {"sweeps": done, "change": change, "update_seconds": update, "prepare_seconds": prep,
                "solve_seconds": solve, "converged": bool(converged)}

    def _check_bdf(self, dt, bdf):
        if bdf is None:
            return bdf_step(1, dt)
        if abs(bdf.dt - dt) > 1e-12 * dt:
            raise ValueError(f"solve_step: dt = {dt} but the BDF step has dt = {bdf.dt}")
        if bdf.order == 2:
            if self.theta != 1.0:
                raise ValueError("BDF2 needs theta = 1 (the theta-scheme is a one-step alternative)")
            if self._xi_pair.older is None:
                raise ValueError("BDF2 needs an accepted step behind the current state (start with BDF1)")
        return bdf

    def predict(self, bdf: BDFStep):
        """Set the iterate to the extrapolation of ``bdf``'s order (a first guess for the sweeps)."""
        for pair in self._pairs():
            pair.predict(bdf)

    def fipy_systems(self, dt, alpha_new=0.0, phi=1.0, bdf: BDFStep | None = None):
        """The (fast, FiPy) assembled systems of each species for the current iterates (tests).

        Returns a list, per species, of ((A_fast, b_fast), (A_fipy, b_fipy)) in FiPy's blocked order."""
        bdf = self._check_bdf(dt, bdf)
        self.alpha = cell_array(alpha_new, self.n_cells, "alpha")
        self.phi = cell_array(phi, self.n_cells, "phi")
        out = []
        for index, pair in enumerate(self._pairs()):
            xi, zeta = np.asarray(self.xi.value), np.asarray(self.zeta.value)
            pair.update(self._inverse_kr(xi, zeta), -self.couplings[index] * (self.phi - 1.0),
                        self._rates(xi, zeta, self.alpha)[index], bdf)
            system = pair.system if pair.system is not None else PairSystem(self.fmesh)
            fast = system.to_fipy_order(*system.assemble(pair.pair_coefficients()))
            out.append((fast, pair.fipy_system()))
        return out

    # ------------------------------------------------------------ coupling outputs
    def kr(self) -> np.ndarray:
        """K_r(ξ, ζ) at the cells (current iterate)."""
        return remodelling_jacobian(np.asarray(self.xi.value), np.asarray(self.zeta.value),
                                    self.physics.density_ratio, *self.kr_reference)

    def gradient_norm(self) -> np.ndarray:
        """max(|∇ξ|, |∇ζ|) at the cells (FiPy's cell gradient, first order; current iterate), 1/µm."""
        norm = np.asarray(self.xi.grad.mag)
        if self._zeta_pair is not None:
            norm = np.maximum(norm, np.asarray(self.zeta.grad.mag))
        return norm

    def thickening_source(self) -> np.ndarray:
        """W = Σ_i w_i (n_i − n_i⁰) at the cells (for the mechanics)."""
        return thickening(np.asarray(self.xi.value), np.asarray(self.zeta.value), *self.couplings, *self.reference)

    def gradient_energy(self) -> float:
        """∫ γ/2 (|∇ξ|² + |∇ζ|²) dA in the discrete two-point form (:func:`discrete_gradient_energy`), MPa·µm²."""
        return sum(discrete_gradient_energy(self.fmesh, np.asarray(v.value), self.gradient) for v in (self.xi, self.zeta))

    def free_energy(self, phi=1.0) -> dict:
        """Chemical, gradient, coupling and total free energy at the stretch ``phi``
        (:func:`fipy_rafts.energy.free_energy` without its elastic part; the gradient part in this
        solver's discrete form), MPa·µm²."""
        phi = cell_array(phi, self.n_cells, "phi")
        parts = free_energy(self.cell_areas, np.asarray(self.xi.value), np.asarray(self.zeta.value), phi, 3.0,
                            shear_modulus=0.0, epsilon=self.physics.epsilon, couplings=self.couplings,
                            initial=self.reference, gradient_energy=self.gradient_energy())
        chem, grad, coup = parts["double_well"], parts["gradient"], parts["coupling"]
        return {"free_energy_chemical": chem, "free_energy_gradient": grad,
                "free_energy_coupling": coup, "free_energy_total": chem + grad + coup}

    def diagnostics(self, phi=1.0) -> dict:
        """Totals (∫ n dA), min/max of each species and the free energy, as a flat dict."""
        a = self.cell_areas
        xi, zeta = np.asarray(self.xi.value), np.asarray(self.zeta.value)
        out = {"total_xi": float(a @ xi), "total_zeta": float(a @ zeta),
               "min_xi": float(xi.min()), "max_xi": float(xi.max()),
               "min_zeta": float(zeta.min()), "max_zeta": float(zeta.max())}
        out.update(self.free_energy(phi))
        return out
