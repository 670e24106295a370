"""Newton's method for the discrete membrane balance (model guide §10, "Mechanics").

:class:`MechanicsSolver` solves the residual of
:class:`~fipy_rafts.mechanics.discretisation.MembraneDiscretisation`: damped Newton with the exact
Jacobian, each step a bordered sparse LU (:mod:`fipy_rafts.mechanics.bordered`) or GMRES
preconditioned by the LU of the compact Jacobian; modified Newton with a kept factor, within and
across time steps (and its checkpoint); a Newton homotopy in the loads when the direct iteration
fails.
"""
from __future__ import annotations

import logging
import time

import numpy as np
import scipy.sparse.linalg as spla

from ..sparse_direct import BACKENDS
from .bordered import ORDERINGS, BorderedLU, direct_solver, pinned_matrix
from .discretisation import Loads, MembraneDiscretisation
from .result import MechanicsResult

log = logging.getLogger(__name__)

__all__ = ["MechanicsSolver", "MechanicsError", "REUSE_MAX_REMAINING"]



#: a kept factor is dropped when more reused steps than this would still be needed (one reused step,
#: a triangular solve and a residual, costs about a quarter of a factorisation with assembly at
#: 3k–12k cells, runs/bench_mechanics.py)
REUSE_MAX_REMAINING = 4


class MechanicsError(RuntimeError):
    """Newton failed; ``residual_history`` holds the relative residuals."""

    def __init__(self, message, residual_history=(), fatal=False):
        self.residual_history = list(residual_history)
        self.fatal = fatal
        hist = ", ".join(f"{r:.3e}" for r in self.residual_history)
        super().__init__(f"{message}; relative residual history: [{hist}]")

class MechanicsSolver(MembraneDiscretisation):
    """Newton solver of the discrete membrane balance on a :class:`~fipy_rafts.mesh.MembraneMesh`.

    Parameters
    ----------
    mesh : MembraneMesh (or anything with a ``.fipy`` Mesh2D)
    shear_modulus : float, keyword only
        G = E/3 (MPa) — the shear modulus, not Young's modulus E.  All physical arguments are
        keyword only.
    outer_pressure : float
        p_o (MPa) of the follower traction (default 0: no outer pressure).
    viscosity_law : ViscosityLaw or None
        Used when ``solve`` gets a ``dt``; None means elastic only.
    radius : float or None
        R in T_R = p_o (1 + u_R/R)/J0; None uses each rim face centre's radius.
    tolerance : float
        Relative residual ‖R‖/S required (the force scale S: model guide §10, "Mechanics").
    max_iterations : int
    body_force : (n_cells, 2) or None
        b per reference area (MPa/µm), for manufactured solutions.
    boundary_traction : (n_b, 2) or None
        Extra dead traction t_extra per reference length (MPa) on the rim faces.
    linear_solver : {"auto", "lu", "gmres"}
        "lu": bordered sparse LU of the exact Jacobian each Newton iteration.  "gmres": GMRES on
        the exact Jacobian, preconditioned by the bordered LU of the compact Jacobian (face-neighbour
        stencil: two-point normal part of the face gradients only, cf. Cardiff et al. 2025), forcing
        term min(1e-2, max(‖R‖/S, 0.1 tol S/‖R‖)).  The compact LU is kept across Newton iterations
        and solves (same dt and law) until GMRES needs more than ``krylov_refactor`` iterations; a
        GMRES failure refactors and retries, then falls back to the exact LU.  "auto": LU below
        8000 cells or with ``jacobian_reuse``, GMRES above (per Newton iteration the cheaper of the
        two on single solves, ``runs/bench_mechanics.py``).
    krylov_refactor : int
    coefficient_interpolation : {"linear", "mean"}
        Face values of W and K_r: second-order linear reconstruction (default) or the mean of
        the two cells (the cell value on the rim).
    continuation : bool
        If the direct Newton fails, retry with a Newton homotopy from the initial guess
        (R(x) − (1 − s) R(x0) = 0, s → 1 adaptively); iterations of all stages are counted.
    ordering : {"nd", "symmetric", "colamd"}
        Fill-reducing ordering of the SuperLU backend: "nd" = geometric nested dissection of the
        points (:func:`~fipy_rafts.fv_operators.nested_dissection_order`, both components of a
        point together), "symmetric" = minimum degree on Aᵀ + A, both in SuperLU's symmetric mode
        (diagonal pivots preferred, threshold 0.1); "colamd" = COLAMD with partial pivoting.
        Computed once (the Jacobian's pattern never changes).  PARDISO orders by itself.
    direct_backend : {"auto", "superlu", "pardiso"}
        Sparse LU backend (:class:`~fipy_rafts.sparse_direct.DirectSolver`; "auto": PARDISO when
        the optional pypardiso is installed, else SuperLU).
    jacobian_reuse : bool
        Modified Newton with the last factorised Jacobian (model guide §10, "Mechanics"):
        a step with the kept factor is accepted when it reduces ‖R‖ by ``reuse_contraction``,
        otherwise the Jacobian is refactorised at the current iterate and an exact damped Newton
        step is taken.  The kept factor lives across solves with the same law and the same kind
        of step (elastic or viscous).  LU only.
    reuse_contraction : float
        θ in (0, 1): the residual reduction a reused-factor step must reach.
    factor_across_steps : bool
        With ``jacobian_reuse``: :meth:`drop_kept_factor` (the stepper's end of a step) keeps the
        factor, so the next time step starts with it.  The owner must then checkpoint
        :meth:`kept_state` and restore it with :meth:`set_kept_state` (the factor is rebuilt from
        its linearisation point and loads, bit for bit), or a resumed run would differ.
    """

    def __init__(self, mesh, *, shear_modulus, outer_pressure=0.0, viscosity_law=None, radius=None,
                 tolerance=1e-8, max_iterations=20, body_force=None, boundary_traction=None,
                 linear_solver="auto", ordering="nd", krylov_refactor=12, continuation=True,
                 coefficient_interpolation="linear", direct_backend="auto", jacobian_reuse=False,
                 reuse_contraction=0.5, factor_across_steps=False):
        super().__init__(mesh, shear_modulus=shear_modulus, outer_pressure=outer_pressure,
                         viscosity_law=viscosity_law, radius=radius, body_force=body_force,
                         boundary_traction=boundary_traction, coefficient_interpolation=coefficient_interpolation)
        g = self.geo
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        if ordering not in ORDERINGS:
            raise ValueError(f"ordering must be 'nd', 'symmetric' or 'colamd', got {ordering!r}")
        self.ordering = ordering
        if linear_solver not in ("auto", "lu", "gmres"):
            raise ValueError(f"linear_solver must be 'auto', 'lu' or 'gmres', got {linear_solver!r}")
        if linear_solver == "auto":
            linear_solver = "lu" if g.n_cells < 8000 or jacobian_reuse else "gmres"
        self.linear_solver = linear_solver
        if direct_backend not in BACKENDS:
            raise ValueError(f"direct_backend must be one of {BACKENDS}, got {direct_backend!r}")
        if not 0.0 < reuse_contraction < 1.0:
            raise ValueError(f"reuse_contraction must be in (0, 1), got {reuse_contraction}")
        if jacobian_reuse and linear_solver == "gmres":
            raise ValueError("jacobian_reuse needs linear_solver='lu' (GMRES reuses its own preconditioner)")
        self.jacobian_reuse = bool(jacobian_reuse)
        self.reuse_contraction = float(reuse_contraction)
        self.krylov_refactor = int(krylov_refactor)
        self.continuation = bool(continuation)
        # direct solvers: built at the first Jacobian
        self._backend = direct_backend
        self._direct = {}
        self._kept = None          # (key, BorderedLU) of the last exact Jacobian (jacobian_reuse)
        self._kept_point = None    # (x, Loads) at which that Jacobian was factorised
        self.factor_across_steps = bool(factor_across_steps) and self.jacobian_reuse
        self._pre, self._pre_key, self._pre_stale = None, None, False

    # ------------------------------------------------------------------ bordered LU
    def _direct_solver(self, kind):
        """The DirectSolver of the full or compact Jacobian (one each: both factors may be live)."""
        solver = self._direct.get(kind)
        if solver is None:
            solver = direct_solver(self.ordering, self._backend, self._nd_permutation)
            self._direct[kind] = solver
        return solver

    @property
    def direct_backend(self) -> str:
        """The sparse LU backend in use ("superlu" or "pardiso")."""
        return self._direct_solver("full").backend

    def _bordered(self, info, kind, timings, rhs=None):
        """Bordered LU of the pinned Jacobian (``kind`` "full" or "compact") at the state of ``info``
        (with ``rhs``: its solution in ``.solution``, from the same multi-column solve)."""
        tic = time.perf_counter()
        A, sigma = pinned_matrix(self._pattern(kind), info["coefficients"], self._pins)
        toc = time.perf_counter()
        timings["assembly"] += toc - tic
        lu = BorderedLU(A, sigma, self.C, self._pins, self._direct_solver(kind), rhs=rhs)
        timings["factor"] += time.perf_counter() - toc
        timings["factorizations"] += 1
        return lu

    def drop_kept_factor(self, force=False):
        """Forget the kept Jacobian factor (modified Newton starts from a fresh Jacobian); with
        ``factor_across_steps`` only when ``force``."""
        if force or not self.factor_across_steps:
            self._kept = None

    def kept_state(self) -> dict:
        """What rebuilds the kept factor (:meth:`set_kept_state`): its linearisation point ``x`` and
        loads (face W, K_r |f|, the rate's dt and F_old; ``viscous`` 0/1); empty without a kept factor."""
        if self._kept is None or self._kept_point is None:
            return {}
        x, loads = self._kept_point
        out = {"x": np.array(x), "Wf": np.array(loads.Wf), "scale": np.array(loads.scale),
               "viscous": np.array(float(loads.dt is not None))}
        if loads.dt is not None:
            out.update(dt=np.array(float(loads.dt)), F_old=np.array(loads.F_old))
        return out

    def set_kept_state(self, state: dict):
        """Rebuild the kept factor of :meth:`kept_state` (the same matrix, so the same factor); an
        empty dict drops it."""
        self._kept = self._kept_point = None
        if not state or "x" not in state:
            return
        viscous = bool(float(state["viscous"]))
        loads = Loads(np.array(state["Wf"], dtype=float), np.array(state["scale"], dtype=float),
                       float(state["dt"]) if viscous else None,
                       np.array(state["F_old"], dtype=float) if viscous else None)
        x = np.array(state["x"], dtype=float)
        r, info = self._evaluate(x, loads, True)
        if r is None:
            raise MechanicsError("kept factor: its linearisation point has J0 <= 0 on some face", fatal=True)
        timings = {"assembly": 0.0, "factor": 0.0, "solve": 0.0, "factorizations": 0}
        # the same multi-column solve as in Newton (the Newton step's column, here zero, beside E and Cᵀ)
        lu = self._bordered(info, "full", timings, rhs=np.zeros_like(r))
        self._kept = (self._reuse_key(loads.dt), lu)
        self._kept_point = (x, loads)

    def _reuse_key(self, dt):
        """Kept factors are reused for the same law, moduli and kind of step (elastic or viscous)."""
        return (dt is None, id(self.law), self.G, self.p_o)

    # ------------------------------------------------------------------ linear solves
    def _linear_solve(self, info, r, rel_residual, timings):
        """Newton step: bordered sparse LU, or GMRES on the exact Jacobian preconditioned by the
        bordered LU of the compact (two-point, face-neighbour) Jacobian."""
        if self.linear_solver == "lu":
            lu = self._bordered(info, "full", timings, rhs=r)
            if self.jacobian_reuse:
                self._kept = (self._reuse_key(info["dt"]), lu)
            return -lu.solution
        key = (dt_key := info.get("dt"), id(self.law) if dt_key is not None else None)
        if self._pre is None or self._pre_key != key or self._pre_stale:
            self._pre = self._bordered(info, "compact", timings)
            self._pre_key, self._pre_stale = key, False
            timings["preconditioner_factorisations"] = timings.get("preconditioner_factorisations", 0) + 1
        tic = time.perf_counter()
        Jac = self._pattern("full").matrix(info["coefficients"])
        timings["assembly"] += time.perf_counter() - tic
        n = Jac.shape[0]
        C = self.C

        def matvec(v):
            out = np.empty(n + 3)
            out[:n] = Jac @ v[:n] + C.T @ v[n:]
            out[n:] = C @ v[:n]
            return out

        Aop = spla.LinearOperator((n + 3, n + 3), matvec=matvec)
        # forcing term η_k = min(1e-2, max(‖R‖/S, 0.1 tol S/‖R‖)): quadratic outer convergence, never
        # tighter than the final tolerance needs
        rtol = min(1e-2, max(rel_residual, 0.1 * self.tolerance / max(rel_residual, 1e-300)))
        for attempt in range(2):
            tic = time.perf_counter()
            Mop = spla.LinearOperator((n + 3, n + 3), matvec=self._pre.solve)
            count = [0]

            def cb(_):
                count[0] += 1

            dx, code = spla.gmres(Aop, -r, M=Mop, rtol=rtol, atol=0.0, restart=60, maxiter=2,
                                  callback=cb, callback_type="pr_norm")
            true = np.linalg.norm(matvec(dx) + r) / np.linalg.norm(r)
            timings["solve"] += time.perf_counter() - tic
            timings["krylov"] = timings.get("krylov", 0) + count[0]
            ok = bool(np.isfinite(true) and true <= 10 * rtol)     # true residual; scipy checks a preconditioned one
            if count[0] > self.krylov_refactor or not ok:
                self._pre_stale = True       # refactor the compact Jacobian at the next use
            if ok:
                return dx
            if attempt == 0:
                self._pre = self._bordered(info, "compact", timings)
                self._pre_key, self._pre_stale = key, False
        log.warning("GMRES did not reach rtol %.1e (true %.1e after %d its, code %d): direct LU for this step",
                    rtol, true, count[0], code)
        return -self._bordered(info, "full", timings, rhs=r).solution

    # ------------------------------------------------------------------ Newton
    def _reused_step(self, x, r, loads, evaluate, tolerance, timings):
        """One modified-Newton step with the kept factor: (x, r, info, norm) if it contracts enough, else None.

        A step is accepted when ‖R_new‖ ≤ θ ‖R‖ (θ = ``reuse_contraction``) or R_new meets the
        tolerance.  After an accepted step the kept factor is dropped (the next iteration refactors)
        when the steps still needed at the observed contraction ρ, log(tol S/‖R_new‖)/log ρ, exceed
        :data:`REUSE_MAX_REMAINING` (a count, not a timing, so that the iteration path and the result
        do not depend on the machine's load)."""
        if self._kept is None or self._kept[0] != self._reuse_key(loads.dt):
            return None
        tic = time.perf_counter()
        dx = -self._kept[1].solve(r)
        timings["solve"] += time.perf_counter() - tic
        timings["reused_steps"] += 1
        if np.all(np.isfinite(dx)):
            r_try, info_try = evaluate(x + dx, False)
            if r_try is not None:
                scale = info_try["force_scale"]
                r_new = np.linalg.norm(r_try)
                rho = r_new / np.linalg.norm(r)
                if rho <= self.reuse_contraction or r_new <= tolerance * scale:
                    if r_new > tolerance * scale and rho > 0.0:
                        remaining = np.log(tolerance * scale / r_new) / np.log(rho)
                        if remaining > REUSE_MAX_REMAINING:
                            self._kept = None
                    return x + dx, r_try, info_try, r_new / scale
        timings["rejected_reuse"] += 1
        self._kept = None
        return None

    def _newton(self, x, loads, timings, shift=None, tolerance=None, max_iterations=None,
                require_convergence=True):
        """Damped Newton on R(x) − shift = 0; returns (x, info, iterations, history) or raises.

        With ``require_convergence=False`` reaching ``max_iterations`` returns the last iterate."""
        tolerance = self.tolerance if tolerance is None else tolerance
        max_iterations = self.max_iterations if max_iterations is None else max_iterations
        history = []
        # exact Newton: trial points carry the tangent (the accepted one is the next linearisation);
        # with reuse the tangent is computed only when a factorisation needs it
        trial_tangent = not self.jacobian_reuse

        def evaluate(xv, tangent):
            tic = time.perf_counter()
            rv, iv = self._evaluate(xv, loads, tangent)
            timings["assembly"] += time.perf_counter() - tic
            if rv is not None and shift is not None:
                rv = rv - shift
            return rv, iv

        r, info = evaluate(x, trial_tangent)
        if r is None:
            raise MechanicsError("initial guess has J0 <= 0 on some face", history, fatal=True)
        norm = np.linalg.norm(r) / info["force_scale"]
        history.append(norm)
        it = 0
        while norm > tolerance:
            if it >= max_iterations:
                if not require_convergence:
                    break
                raise MechanicsError(f"no convergence in {max_iterations} Newton iterations"
                                     f"{self._diagnose(info, loads)}", history)
            if self.jacobian_reuse:
                reused = self._reused_step(x, r, loads, evaluate, tolerance, timings)
                if reused is not None:
                    x, r, info, norm = reused
                    it += 1
                    history.append(norm)
                    log.debug("newton %d (kept factor): rel residual %.3e", it, norm)
                    continue
            if "coefficients" not in info:
                _, info = evaluate(x, True)
            try:
                dx = self._linear_solve(info, r, norm, timings)
                if self.jacobian_reuse:
                    self._kept_point = (x.copy(), loads)
            except RuntimeError as exc:
                raise MechanicsError(f"singular Jacobian at iteration {it} ({exc})", history) from exc
            if not np.all(np.isfinite(dx)):
                raise MechanicsError(f"non-finite Newton step at iteration {it}", history)
            step, accepted = 1.0, False
            r_norm = np.linalg.norm(r)
            for _ in range(30):
                x_try = x + step * dx
                r_try, info_try = evaluate(x_try, trial_tangent)
                if r_try is not None:
                    n_try = np.linalg.norm(r_try) / info_try["force_scale"]
                    # Armijo on the unscaled norm (the force scale moves with the viscous part)
                    if np.linalg.norm(r_try) <= (1.0 - 1e-4 * step) * r_norm or n_try <= tolerance:
                        accepted = True
                        break
                step *= 0.5
            it += 1
            if not accepted:
                history.append(float("nan"))
                raise MechanicsError(f"line search failed at iteration {it} (no decrease down to step {step:.1e})"
                                     f"{self._diagnose(info, loads)}", history)
            x, r, info, norm = x_try, r_try, info_try, n_try
            history.append(norm)
            log.debug("newton %d: step %.3g rel residual %.3e", it, step, norm)
        return x, info, it, history

    def _homotopy(self, x_start, direct, prev_loads, W, Kr, dt, F_old, timings):
        """Load continuation with a Newton-homotopy correction, s: 0 → 1 in adaptive steps::

            R(x; W_s, K_s) − (1 − s) R(x_start; W_prev, K_prev) = 0,   W_s = W_prev + s (W − W_prev)

        W_prev, K_prev are the fields the starting state was solved with (stored in its
        MechanicsResult), else the target fields (pure Newton homotopy).  x_start solves the
        s = 0 problem exactly; s = 1 is the true problem.  Used only when the direct Newton fails
        (snap-through of a raft under a large load increment, say).  Every Newton iteration, the
        failed direct ones included, is counted; if the step in s falls below 1/256 the solve
        fails with all residual histories.
        """
        n = self.geo.n_cells
        W1 = np.broadcast_to(np.asarray(W, dtype=float), (n,))
        K1 = np.broadcast_to(np.asarray(Kr, dtype=float), (n,))
        W0, K0 = (W1, K1) if prev_loads is None else prev_loads
        r0, _ = self._evaluate(x_start, self._loads(W0, K0, dt, F_old), tangent=False)
        if r0 is None:
            raise MechanicsError(f"continuation: start state invalid (direct Newton: {direct})",
                                 direct.residual_history)
        history = list(direct.residual_history)
        total = max(len(history) - 1, 0)
        s, ds, x = 0.0, 0.25, x_start
        steps = 0
        info = None
        while s < 1.0:
            s_try = min(1.0, s + ds)
            last = s_try >= 1.0
            loads = self._loads(W0 + s_try * (W1 - W0), K0 + s_try * (K1 - K0), dt, F_old)
            try:
                x_new, info, it, hist = self._newton(x, loads, timings, shift=(1.0 - s_try) * r0,
                                                     tolerance=self.tolerance if last else 1e-6)
            except MechanicsError as exc:
                total += max(len(exc.residual_history) - 1, 0)
                history += exc.residual_history
                ds *= 0.5
                if ds < 1.0 / 256:
                    raise MechanicsError(f"continuation stalled at s = {s:.4f} (direct Newton: {direct})",
                                         history) from exc
                continue
            total += it
            history += hist
            steps += 1
            s, x = s_try, x_new
            ds = min(2.0 * ds, 1.0)
        timings["continuation_steps"] = steps
        return x, info, total, history

    def solve(self, W=0.0, Kr=1.0, dt=None, u_old=None, u_guess=None, continuation=None,
              face_F_old=None, *, tolerance=None, max_iterations=None, require_convergence=True) -> MechanicsResult:
        """Solve for u; ``dt=None`` is elastic, else one implicit step of the Kelvin–Voigt rate
        Ḟ0 = (F0 − F_old)/dt.

        Parameters
        ----------
        W, Kr : cell arrays (n_cells,) or scalars
            The thickening load W (MPa; default 0) and the remodelling Jacobian K_r (default 1: the
            initial fractions).
        dt : float or None
            The effective step of the rate.  Backward Euler: the step itself.  BDF2 (any
            multistep rate Ḟ = (a0 F + a1 F_n + a2 F_n−1)/Δt) is the same formula with
            dt = Δt/a0 and F_old = −(a1 F_n + a2 F_n−1)/a0 (``face_F_old``).
        u_old : MechanicsResult, Newton vector, (n_cells, 2) array, or None (rest state)
            The state the step starts from (its face F0 is F_old unless ``face_F_old`` is given).
        u_guess : same kinds; default ``u_old``.
        continuation : bool or None
            Fall back to load continuation when direct Newton fails (None: the solver's setting).
        face_F_old : (n_faces, 2, 2) array or None
            F_old of the rate, overriding the face F0 of ``u_old``.
        tolerance : float or None
            Relative residual ‖R‖/S at which this call stops (None: the solver's ``tolerance``).
        max_iterations : int or None
            Newton corrections allowed in this call, reused-factor steps included (None: the
            solver's ``max_iterations``).
        require_convergence : bool
            True: not reaching the tolerance within ``max_iterations`` raises
            :class:`MechanicsError` (then continuation, if enabled).  False: the last iterate is
            returned instead (a partial solve, e.g. one correction per coupling sweep).

        Returns
        -------
        MechanicsResult
            ``converged`` is ‖R‖/S ≤ the solver's own ``tolerance`` at the returned state,
            whatever this call's ``tolerance`` and ``max_iterations``: an iteration that stops
            early on a partial solve reports False, and only a converged result is the answer of
            the discrete problem.  ``timings`` counts factorisations and reused-factor steps.
        """
        t0 = time.perf_counter()
        g = self.geo
        if dt is not None:
            if self.law is None:
                raise ValueError("a viscous step (dt given) needs a viscosity law")
            if not dt > 0:
                raise ValueError(f"dt must be > 0, got {dt}")
        if max_iterations is not None and max_iterations < 0:
            raise ValueError(f"max_iterations must be >= 0, got {max_iterations}")
        x_old = self._state_from(u_old)
        if face_F_old is not None:
            F_old = np.asarray(face_F_old, dtype=float).reshape(g.n_faces, 2, 2)
        else:
            F_old = (u_old.face_F if isinstance(u_old, MechanicsResult) else self.face_F(x_old))
        x = self._state_from(u_guess) if u_guess is not None else x_old.copy()
        timings = {"assembly": 0.0, "factor": 0.0, "solve": 0.0, "factorizations": 0, "reused_steps": 0,
                   "rejected_reuse": 0}
        try:
            x, info, it, history = self._newton(x, self._loads(W, Kr, dt, F_old), timings, tolerance=tolerance,
                                                max_iterations=max_iterations,
                                                require_convergence=require_convergence)
        except MechanicsError as direct:
            if not (self.continuation if continuation is None else continuation) or direct.fatal:
                raise
            start = u_guess if u_guess is not None else u_old
            prev = (start.loads if isinstance(start, MechanicsResult) else None)
            log.info("mechanics: direct Newton failed (%s); continuation", direct)
            x0 = self._state_from(u_guess) if u_guess is not None else x_old.copy()
            x, info, it, history = self._homotopy(x0, direct, prev, W, Kr, dt, F_old, timings)
        result = self._result(x, info, it, history, time.perf_counter() - t0)
        result.timings = timings
        result.continuation_steps = timings.pop("continuation_steps", 0)
        n = g.n_cells
        result.loads = (np.array(np.broadcast_to(np.asarray(W, dtype=float), (n,))),
                        np.array(np.broadcast_to(np.asarray(Kr, dtype=float), (n,))))
        log.debug("mechanics: %d Newton iterations (%d factorisations), rel. residual %.2e, %.2f s", it,
                  timings["factorizations"], history[-1], result.seconds)
        return result

    def _result(self, x, info, iterations, history, seconds):
        return MechanicsResult(**self._cell_outputs(x, info), iterations=iterations, residual_history=list(history),
                               converged=bool(history[-1] <= self.tolerance), seconds=seconds)
