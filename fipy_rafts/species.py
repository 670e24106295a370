r"""FiPy finite-volume Cahn–Hilliard equations of the two species ξ, ζ (model guide §3–§4).

Continuous problem
------------------
For each species :math:`n_i \in \{\xi, \zeta\}` on the (reference) domain Ω with no flux at the rim

.. math::

    \partial_t n_i = \nabla\cdot\big(L_i \nabla (K_r \mu_i)\big) + \Gamma_i, \qquad
    \mu_i = -w_i(\varphi - 1) + f'(n_i) - \gamma \nabla^2 n_i,

with the double well :math:`f(n) = h (n-a)^2 (b-n)^2` (the paper: :math:`h = 1/(4\varepsilon)`,
:math:`a = 0`, :math:`b = 1`, so :math:`f' = n(1-n)(1-2n)/(2\varepsilon)`), the Lotka–Volterra terms
:math:`\Gamma_\xi = \xi(\alpha - \delta_\xi - \beta_{\xi\zeta}\zeta)`,
:math:`\Gamma_\zeta = \zeta(-\delta_\zeta + \beta_{\zeta\xi}\xi)` and the remodelling Jacobian of the
mixture rule :math:`K_r = (1 + (r-1)s^0)/(1 + (r-1)(\xi+\zeta))` (:mod:`fipy_rafts.kinetics`).
The thickness stretch φ is *given* (a cell array per call): φ ≡ 1, a prescribed φ(x, t), or the
mechanics' latest iterate inside the stepper's coupling loop.

Unknowns and equations
----------------------
Each species is solved as a coupled pair :math:`(n_i, \psi_i)` with :math:`\psi_i = K_r \mu_i`
(two second-order equations; FiPy cannot couple a fourth-order term).  With the BDF formula of the
step (:mod:`fipy_rafts.bdf`: :math:`\dot n \approx (a_0 n + a_1 n^{old} + a_2 n^{older})/\Delta t`,
backward Euler :math:`a_0 = 1, a_1 = -1, a_2 = 0`, or variable-step BDF2):

.. math::

    \frac{a_0 (n_i - n_i^{old})}{\Delta t} - \frac{a_2 (n_i^{old} - n_i^{older})}{\Delta t}
        = \nabla\cdot(M_i \nabla \psi_i) + r_i\, n_i + S_i,
    \qquad
    \frac{\psi_i}{K_r} = -w_i(\varphi-1) + [f']_{\Delta t}(n_i) - \gamma \nabla^2 n_i

(the left side is the BDF rate, since :math:`a_0 + a_1 + a_2 = 0`).  Because the flux is written on
ψ, the "morphotaxis" part :math:`L\mu\nabla K_r` of :math:`L\nabla(K_r\mu)` is included exactly, and
no-flux (zero normal gradient of n and ψ, FiPy's default on exterior faces) is the paper's
condition: with :math:`\partial_\nu n_i = 0` also :math:`\partial_\nu K_r = 0`, so
:math:`\partial_\nu\psi = K_r \partial_\nu\mu`.  :math:`1/K_r = (1 + (r-1)(\xi+\zeta))/(1 + (r-1)s^0)`
is linear in the fractions and enters as an ``ImplicitSourceTerm`` on ψ with a positive coefficient
(FiPy keeps it implicit).  :math:`M_i = L_i` (default) or the degenerate option
:math:`M_i = L_i \max(n(1-n), 0)` evaluated at the arithmetic face mean of the latest iterate
(``mobility_law="degenerate"``; not the paper's model).

Reactions: :math:`\Gamma_i = r_i n_i` with :math:`r_\xi = \alpha - \delta_\xi - \beta_{\xi\zeta}\zeta`,
:math:`r_\zeta = -\delta_\zeta + \beta_{\zeta\xi}\xi` as an ``ImplicitSourceTerm(r_i)``: implicit in
the cells where :math:`r_i < 0` (decay, where that stabilises) and on the right-hand side, evaluated
at the latest iterate, where :math:`r_i > 0` (FiPy's rule).  The other species enters through its
latest iterate (block Gauss–Seidel, ξ then ζ), and α at the new time.  Once the sweeps have converged
the reactions and the ligand source are fully implicit, so they have the order of the BDF formula.

Assembly (``assembly``)
-----------------------
The terms above are written once as FiPy terms (``TransientTerm``, ``DiffusionTerm``,
``ImplicitSourceTerm``) driven through coefficient variables: they are the definition of the
discretisation.  The default ``assembly="fast"`` computes the same coefficients in numpy and writes
them into the fixed sparsity pattern of :class:`fipy_rafts.pair_system.PairSystem` (nested-dissection
order, SuperLU with diagonal pivots); ``assembly="fipy"`` sweeps the FiPy terms.  Both give the same
matrix and right-hand side to round-off (tests/test_pair_system.py).

Time levels of the transport and reactions (``theta``, backward Euler only)
-------------------------------------------------------------------------
With θ < 1 the n-equation is a θ-scheme,
:math:`(n - n^{old})/\Delta t = \theta F(n, \psi) + (1-\theta) F(n^{old}, \psi^{old}) + S_i` with
:math:`F = \nabla\cdot(M\nabla\psi) + r n`: θ = 1 (default) is backward Euler; θ = 1/2 is the
trapezoidal rule for the kinetics (the old part uses α at the old time, stored at
:meth:`SpeciesSolver.accept`).  The ψ-equation always holds at the new time.  θ = 1/2 is *not*
L-stable and the concave part of f′ stays first order, so it is meant for accuracy studies of the
kinetics; second order in time for everything is BDF2.

Time discretisation of the double well (``scheme``)
---------------------------------------------------
Write :math:`m = n - c`, :math:`c = (a+b)/2`, :math:`d = (b-a)/2`, so
:math:`f = h(m^2 - d^2)^2 = f_c + f_e` with the convex part :math:`f_c = h(m^4 + d^4)` and the
concave part :math:`f_e = -2 h d^2 m^2`.  :math:`\tilde n` is the explicit value at the new time of
the step's order: :math:`n^{old}` (BDF1), :math:`n^{old} + \omega (n^{old} - n^{older})` (BDF2,
ω the step ratio).

``"convex-split"`` (default)
    :math:`[f'] = f_c'(n^{new}) + f_e'(\tilde n)`, :math:`f_c' = 4hm^3`, :math:`f_e' = -4hd^2 m`.
    The implicit cubic is linearised by Newton about the latest iterate :math:`n^*`:
    :math:`f_c'(n) \approx f_c'(n^*) + f_c''(n^*)(n - n^*)`, :math:`f_c'' = 12hm^2 \ge 0`, a source
    whose sign strengthens the diagonal.  With BDF1 this is Eyre's scheme: for constant mobility,
    :math:`K_r \equiv 1` and fixed φ the free energy below never increases, for any Δt.  With BDF2
    it is the second-order convex splitting of Yan, Chen, Wang & Wise (Commun. Comput. Phys. 23,
    2018, 572–602) without their Douglas–Dupont term; its energy law is for the modified energy
    :math:`\tilde E = E(n^{k+1}) + \|n^{k+1}-n^k\|^2_{H^{-1}}/(4\Delta t) + (4hd^2/2)\|n^{k+1}-n^k\|^2`:
    measured non-increasing at Δt = 1–1000× the fastest growth time, while E itself rose by at
    most 1e-4 E_0 (100×) and 2e-3 E_0 (10×) within a step (tests/test_time_order.py).
``"stabilized"``
    :math:`[f'] = f'(\tilde n) + S (n - \tilde n)` with :math:`S \ge 0`: linear in n.  Default
    :math:`S = 4hd^2` (the largest concave curvature) for BDF1 steps and :math:`S = 8hd^2`
    (:math:`\max f''` over [a, b]) for BDF2 steps, where 4hd² diverged at Δt = 100× the fastest
    growth time.  Energy stability is measured, not proved (f″ is unbounded for the quartic): the
    BDF2 modified energy above (with S in place of 4hd²) is non-increasing at 100× in the tests.
``"explicit"``
    :math:`[f'] = f'(\tilde n)`: only for comparisons (it blows up for Δt above the growth time).

Discrete free energy and diagnostics
------------------------------------
The energy for which the two-point FiPy Laplacian is an exact discrete gradient is

.. math::

    E = \sum_c A_c \sum_i f(n_{i,c})
      + \frac{\gamma}{2}\sum_i \sum_{f\,\mathrm{interior}} \frac{|f|}{d_f}(n_{i,L} - n_{i,R})^2
      - \sum_c A_c (\varphi_c - 1) \sum_i w_i (n_{i,c} - n_i^0),

(chemical + gradient + coupling; :math:`|f|` face length, :math:`d_f` distance between the two cell
centres).  The coupling term has :math:`-w_i(\varphi-1)` as its variation in :math:`n_i` at fixed φ (the
μ above), and is zero at the reference fractions :math:`n_i^0`.

Linear solver
-------------
The fast assembly solves with :class:`fipy_rafts.pair_system.PairSystem`.  The FiPy path
(``assembly="fipy"``) uses ``linear_solver="lu"``: scipy sparse LU through a subclass of
``fipy.solvers.scipy.LinearLUSolver`` that factorises and solves on *every* call (FiPy's own
``_solve_`` returns the initial guess unsolved when its residual is below 1e-5 of a scale, which
inside sweeps left errors of ~1e-6 relative), plus one refinement step; or ``"gmres"``: scipy GMRES
with a Jacobi preconditioner, ``criterion="RHS"``, tolerance 1e-13 and a convergence check that raises
:class:`SolverFailure` (FiPy's default tolerance accepts wrong answers on these systems); tested
against LU.  ``linear_solver="gmres"`` implies the FiPy path.

Generic mode
------------
:class:`CahnHilliard` runs a plain single-species problem (user mobility, well height and minima,
gradient coefficient; no reactions, no K_r, no coupling) on any mesh with the same schemes, fixed or
adaptive steps, and the free energy after every step, for validation against community benchmarks.
"""
from __future__ import annotations

import logging
import time

import numpy as np
from fipy import CellVariable, DiffusionTerm, FaceVariable, ImplicitSourceTerm, TransientTerm, Variable
from fipy.tools import numerix

from .bdf import BDFStep, bdf_step
from .double_well import DoubleWell
from .energy import free_energy
from .initial import initial_cell_xi
from .kinetics import inverse_remodelling_jacobian, remodelling_jacobian, thickening
from .linear_solvers import SolverFailure, make_linear_solver
from .pair_system import PairCoefficients, PairSolveError, PairSystem

log = logging.getLogger(__name__)

__all__ = ["SpeciesSolver", "initial_cell_xi", "CahnHilliard", "SCHEMES", "ASSEMBLIES", "discrete_gradient_energy",
           "ConvergenceError"]

SCHEMES = ("convex-split", "stabilized", "explicit")
#: "fast": fixed-pattern assembly and nested-dissection LU (pair_system); "fipy": FiPy's own sweep
ASSEMBLIES = ("fast", "fipy")


# ---------------------------------------------------------------- discrete energy helpers
def _fipy_mesh(mesh):
    return getattr(mesh, "fipy", mesh)


class _TwoPointOperator:
    r"""FiPy's two-point diffusion operator in numpy: :math:`(\nabla_h\cdot M\nabla_h v)_c =
    \frac{1}{A_c}\sum_{f \in c} M_f \frac{|f|}{d_f}(v_{nb} - v_c)`, zero flux on exterior faces."""

    def __init__(self, fmesh):
        interior = np.asarray(fmesh.interiorFaces)
        self.interior = interior
        ids = np.asarray(fmesh.faceCellIDs.filled(0))[:, interior]
        self.left, self.right = ids[0], ids[1]
        self.weights = np.asarray(fmesh._faceAreas)[interior] / np.asarray(fmesh._cellDistances)[interior]
        self.volumes = np.asarray(fmesh.cellVolumes)

    def divergence(self, values, face_coeff=1.0):
        v = np.asarray(values)
        c = face_coeff if np.ndim(face_coeff) == 0 else np.asarray(face_coeff)[self.interior]
        flux = c * self.weights * (v[self.right] - v[self.left])
        out = np.zeros_like(self.volumes)
        np.add.at(out, self.left, flux)
        np.add.at(out, self.right, -flux)
        return out / self.volumes


def discrete_gradient_energy(fmesh, values, coefficient=1.0) -> float:
    r""":math:`\frac{\gamma}{2}\sum_{interior} (|f|/d_f)(n_L - n_R)^2`, the energy of FiPy's two-point
    Laplacian (:math:`-\sum_c n_c (\nabla^2_h n)_c A_c` equals twice this over γ)."""
    interior = np.asarray(fmesh.interiorFaces)
    ids = np.asarray(fmesh.faceCellIDs.filled(0))[:, interior]
    v = np.asarray(values)
    w = np.asarray(fmesh._faceAreas)[interior] / np.asarray(fmesh._cellDistances)[interior]
    return 0.5 * coefficient * float(np.sum(w * (v[ids[0]] - v[ids[1]]) ** 2))


# ---------------------------------------------------------------- one (n, psi) pair
class _MatrixSourceTerm(ImplicitSourceTerm):
    """An ImplicitSourceTerm that stays in the matrix whatever the sign of its coefficient.

    FiPy moves an implicit source to the right-hand side (evaluated at the current iterate) in the
    cells where its sign would weaken the diagonal.  In the ψ row of the coupled (n, ψ) pair the
    term's coefficient multiplies n, not ψ, so that rule does not protect any diagonal; keeping it
    implicit is what the fixed-stress split (a negative coefficient) needs.
    """

    def _getWeight(self, var, transientGeomCoeff=None, diffusionGeomCoeff=None):
        weight = super()._getWeight(var, transientGeomCoeff, diffusionGeomCoeff)
        diagonal = numerix.asarray(weight["diagonal"])
        weight["diagonal"] = numerix.ones(diagonal.shape, dtype=bool)
        weight["b vector"] = numerix.zeros(var.shape, "d")
        return weight


class _Pair:
    """One species: its state, its FiPy equations (the definition) and the fast assembly.

    Every coefficient is computed in numpy from the latest iterates (:meth:`update`).  The default
    ``assembly="fast"`` writes them into the fixed pattern of :class:`~fipy_rafts.pair_system.PairSystem`
    and solves it there; ``assembly="fipy"`` sets them into the FiPy coefficient variables and sweeps
    the FiPy equations (built once).  Both give the same matrix and right-hand side
    (tests/test_pair_system.py).

    State: the iterate (``n``, ``psi``), the accepted state (``n.old``, ``psi_accepted``) and, for
    BDF2, the state before it (``older``).
    """

    def __init__(self, n, well: DoubleWell, gradient, mobility, mobility_law, scheme, stabilization,
                 solver, theta=1.0, system=None, assembly="fast", kept_factor=False):
        if scheme not in SCHEMES:
            raise ValueError(f"scheme: {scheme!r} is not one of {', '.join(SCHEMES)}")
        if mobility_law not in ("constant", "degenerate"):
            raise ValueError(f"mobility_law: {mobility_law!r} is not one of constant, degenerate")
        if assembly not in ASSEMBLIES:
            raise ValueError(f"assembly: {assembly!r} is not one of {', '.join(ASSEMBLIES)}")
        fmesh = n.mesh
        self.name = name = n.name
        self.well = well
        self.scheme = scheme
        self.gradient = float(gradient)
        self.n = n
        self.psi = CellVariable(mesh=fmesh, name=f"psi_{name}", value=0.0)
        self.psi_accepted = np.array(self.psi.value)
        #: n at the accepted state before the last one (BDF2), None until a step has been accepted
        self.older = None
        #: user source S_i (manufactured solutions)
        self.source = np.zeros(fmesh.numberOfCells)
        #: (1 − θ) [∇·(M∇ψ) + r n] at the old state (θ-scheme), set by the owner after each accept
        self.explicit = np.zeros(fmesh.numberOfCells)
        self.theta = th = float(theta)
        self.solver = solver
        self.assembly = assembly
        self.system = system if system is not None or assembly == "fipy" else PairSystem(fmesh)
        #: c_fs = w_i²/(4G) of the fixed-stress split (0: plain staggering), set by the stepper
        self.fixed_stress = 0.0
        self.mobility_law = mobility_law
        self.mobility_constant = float(mobility)
        if scheme == "stabilized":
            #: S of BDF1 steps (default the largest concave curvature 4hd²) and of BDF2 steps (default
            #: max f″ over [a, b] = 8hd²: with 4hd² the BDF2 steps diverged at Δt = 100× the growth time)
            self.stabilization = well.max_concave_curvature if stabilization is None else float(stabilization)
            self.stabilization_bdf2 = 2 * well.max_concave_curvature if stabilization is None else float(stabilization)
            if self.stabilization < 0:
                raise ValueError("stabilization: must be >= 0")
        self.coefficients = None
        #: solve the sweeps of a step from the kept factor of the previous sweep
        #: (:meth:`PairSystem.solve_from`); dropped at accept, reject, a new state and a new step size
        self.kept_factor = bool(kept_factor) and assembly == "fast"
        self._kept_key = None
        self._build_fipy_equation(fmesh, th)

    def _build_fipy_equation(self, fmesh, th):
        """The FiPy terms of the pair (module docstring), driven through coefficient variables."""
        n = self.n
        self.transient = Variable(value=1.0)                      # a0 of the BDF formula
        self.rate = CellVariable(mesh=fmesh, value=0.0)          # θ r_i
        self.rhs_n = CellVariable(mesh=fmesh, value=0.0)         # S_i + explicit part + BDF history
        self.inv_kr = CellVariable(mesh=fmesh, value=1.0)        # 1/K_r
        self.curvature = CellVariable(mesh=fmesh, value=0.0)     # implicit part of f'
        self.rhs_mu = CellVariable(mesh=fmesh, value=0.0)        # −w(φ−1) + explicit part of f'
        if self.mobility_law == "constant":
            self.mobility = th * self.mobility_constant
        else:
            self.mobility = FaceVariable(mesh=fmesh, value=th * self.mobility_constant)
        eq_n = (TransientTerm(coeff=self.transient, var=n) == DiffusionTerm(coeff=self.mobility, var=self.psi)
                + ImplicitSourceTerm(coeff=self.rate, var=n) + self.rhs_n)
        rhs_mu = self.rhs_mu - DiffusionTerm(coeff=self.gradient, var=n)
        if self.scheme != "explicit":
            rhs_mu = rhs_mu + _MatrixSourceTerm(coeff=self.curvature, var=n)
        eq_psi = ImplicitSourceTerm(coeff=self.inv_kr, var=self.psi) == rhs_mu
        self.equation = eq_n & eq_psi

    def face_mobility(self):
        """M_f = L (constant) or L max(n̄(1 − n̄), 0) at the arithmetic face mean of the iterate."""
        if self.mobility_law == "constant":
            return self.mobility_constant
        nf = np.asarray(self.n.arithmeticFaceValue.value)
        return self.mobility_constant * np.maximum(nf * (1.0 - nf), 0.0)

    def well_terms(self, n, old, bdf):
        """(c, e): the double well of the scheme as [f′] ≈ c n^{new} + e, linearised about the iterate n.

        ñ is the explicit value at the new time of the step's order (old for BDF1, the linear
        extrapolation old + ω(old − older) for BDF2)."""
        w = self.well
        extrapolated = old if bdf.order == 1 else bdf.extrapolate(old, self.older)
        if self.scheme == "convex-split":
            c = w.convex_curvature(n)
            return c, w.convex_derivative(n) - c * n + w.concave_derivative(extrapolated)
        if self.scheme == "stabilized":
            c = self.stabilization if bdf.order == 1 else self.stabilization_bdf2
            return c, w.derivative(extrapolated) - c * extrapolated
        return 0.0, w.derivative(extrapolated)

    def update(self, inv_kr, coupling, rate, bdf):
        """Compute the coefficients from the latest iterates (numpy) for a step ``bdf``."""
        n = np.asarray(self.n.value)
        old = np.asarray(self.n.old.value)
        c, explicit = self.well_terms(n, old, bdf)
        # fixed-stress split: the local mechanical response −c_fs (n − n_k) of μ is implicit,
        # consistent at convergence of the coupling iterations (n = n_k)
        fs = self.fixed_stress
        nc = n.shape[0]
        if self.kept_factor and self._kept_key != (bdf.order, bdf.a0, bdf.dt):
            self.system.drop_kept(self.name)
            self._kept_key = (bdf.order, bdf.a0, bdf.dt)
        rhs_n = self.source + self.explicit
        if bdf.order == 2:
            # a0 (n − n_old)/Δt − a2 (n_old − n_older)/Δt = (a0 n + a1 n_old + a2 n_older)/Δt
            rhs_n = rhs_n + bdf.a2 * (old - self.older) / bdf.dt
        mobility = self.theta * self.face_mobility()
        self.coefficients = {
            "transient": bdf.a0, "dt": bdf.dt, "rate": np.broadcast_to(self.theta * rate, (nc,)),
            "rhs_n": rhs_n, "inv_kr": np.broadcast_to(inv_kr, (nc,)),
            "curvature": np.broadcast_to(c - fs, (nc,)), "rhs_mu": np.broadcast_to(coupling + explicit + fs * n, (nc,)),
            "mobility": mobility}

    def pair_coefficients(self):
        """The coefficients as :class:`~fipy_rafts.pair_system.PairCoefficients` (FiPy's sign rule:
        the reaction rate is implicit where it decays, explicit at the iterate where it grows)."""
        k = self.coefficients
        n = np.asarray(self.n.value)
        old = np.asarray(self.n.old.value)
        a0_dt = k["transient"] / k["dt"]
        rate = k["rate"]
        return PairCoefficients(
            n_diagonal=a0_dt - np.minimum(rate, 0.0), face_mobility=k["mobility"], psi_diagonal=k["inv_kr"],
            n_coefficient=k["curvature"], gradient=self.gradient,
            rhs_n=a0_dt * old + k["rhs_n"] + np.maximum(rate, 0.0) * n, rhs_psi=k["rhs_mu"])

    def _set_fipy_coefficients(self):
        k = self.coefficients
        self.transient.setValue(k["transient"])
        self.rate.setValue(k["rate"])
        self.rhs_n.setValue(k["rhs_n"])
        self.inv_kr.setValue(k["inv_kr"])
        self.curvature.setValue(k["curvature"])
        self.rhs_mu.setValue(k["rhs_mu"])
        if self.mobility_law != "constant":
            self.mobility.setValue(k["mobility"])

    def fipy_system(self):
        """FiPy's assembled (matrix, right-hand side) for the current coefficients (blocked order,
        n rows then ψ rows), without changing the state (comparisons with the fast path)."""
        self._set_fipy_coefficients()
        keep_n, keep_psi = np.array(self.n.value), np.array(self.psi.value)
        self.equation.cacheMatrix()
        self.equation.cacheRHSvector()
        self.equation.sweep(dt=self.coefficients["dt"], solver=self.solver)
        A = self.equation.matrix.matrix.tocsr()
        b = np.array(self.equation.RHSvector)
        self.n.setValue(keep_n)
        self.psi.setValue(keep_psi)
        return A, b

    def sweep(self):
        """One coupled (n, ψ) solve with the coefficients of the last :meth:`update`.

        Returns (max |Δn|, assembly seconds, factor + solve seconds)."""
        before = np.array(self.n.value)
        t0 = time.perf_counter()
        if self.assembly == "fast":
            A, b = self.system.assemble(self.pair_coefficients())
            t1 = time.perf_counter()
            try:
                if self.kept_factor:
                    n_new, psi_new = self.system.solve_from(A, b, before, np.asarray(self.psi.value), self.name)
                else:
                    n_new, psi_new = self.system.solve(A, b)
            except PairSolveError as exc:
                raise SolverFailure(f"species {self.name}: {exc}") from None
            solve = time.perf_counter() - t1
            self.n.setValue(n_new)
            self.psi.setValue(psi_new)
            total = time.perf_counter() - t0
        else:
            self._set_fipy_coefficients()
            s0 = self.solver.solve_seconds
            self.equation.sweep(dt=self.coefficients["dt"], solver=self.solver)
            total = time.perf_counter() - t0
            solve = self.solver.solve_seconds - s0
        after = np.asarray(self.n.value)
        if not (np.all(np.isfinite(after)) and np.all(np.isfinite(self.psi.value))):
            raise SolverFailure(f"non-finite values in species {self.name}")
        return float(np.max(np.abs(after - before))), total - solve, solve

    def predict(self, bdf):
        """Start the iterate at the extrapolation of the step's order (first-sweep predictor)."""
        if bdf.order == 2 and self.older is not None:
            self.n.setValue(bdf.extrapolate(np.asarray(self.n.old.value), self.older))

    def drop_kept_factor(self):
        if self.kept_factor:
            self.system.drop_kept(self.name)
            self._kept_key = None

    def accept(self):
        self.drop_kept_factor()
        self.older = np.array(self.n.old.value)
        self.n.updateOld()
        self.psi_accepted = np.array(self.psi.value)

    def reject(self):
        self.drop_kept_factor()
        self.n.setValue(self.n.old.value)
        self.psi.setValue(self.psi_accepted)

    def set_value(self, value, psi=None, older=None):
        self.drop_kept_factor()
        self.n.setValue(value)
        self.n.updateOld()
        if psi is not None:
            self.psi.setValue(psi)
        self.psi_accepted = np.array(self.psi.value)
        self.older = None if older is None else np.array(older, dtype=float)


def _cell_array(value, n_cells, what):
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        return np.full(n_cells, float(a))
    if a.shape != (n_cells,):
        raise ValueError(f"{what}: expected a scalar or {n_cells} cell values, got shape {a.shape}")
    return a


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
        self.fmesh = fm = _fipy_mesh(mesh)
        self.physics = p = physics
        self.n_cells = nc = fm.numberOfCells
        self.cell_areas = np.asarray(fm.cellVolumes)
        self.include_zeta = p.include_zeta if include_zeta is None else bool(include_zeta)
        self.scheme = scheme
        self.linear_solver = linear_solver
        self.reactions = bool(reactions)
        xi0 = _cell_array(xi0, nc, "xi0")
        zeta0 = _cell_array(zeta0, nc, "zeta0")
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
        self._operator = _TwoPointOperator(fm)

        self.phi = _cell_array(phi0, nc, "phi0")
        self.alpha = _cell_array(alpha0, nc, "alpha0")
        self._alpha_old = np.array(self.alpha)
        xi = CellVariable(mesh=fm, name="xi", value=xi0, hasOld=True)
        zeta = CellVariable(mesh=fm, name="zeta", value=zeta0, hasOld=self.include_zeta)
        if linear_solver == "gmres":
            assembly = "fipy"          # the Krylov option exists for FiPy's own sweep only
        self.assembly = assembly
        system = PairSystem(fm) if assembly == "fast" else None
        self._xi_pair = _Pair(xi, self.well, self.gradient, p.mobility_xi, law, scheme, stabilization,
                              make_linear_solver(linear_solver, solver_tolerance), self.theta, system, assembly,
                              kept_factor=factor_reuse)
        self._zeta_pair = None
        self._zeta_fixed = zeta
        if self.include_zeta:
            self._zeta_pair = _Pair(zeta, self.well, self.gradient, p.mobility_zeta, law, scheme,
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
        n_cells = _fipy_mesh(mesh).numberOfCells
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
        self._xi_pair.set_value(_cell_array(state["xi"], self.n_cells, "xi"), state.get("psi_xi"),
                                state.get("xi_previous"))
        zeta = _cell_array(state["zeta"], self.n_cells, "zeta")
        if self._zeta_pair is not None:
            self._zeta_pair.set_value(zeta, state.get("psi_zeta"), state.get("zeta_previous"))
        else:
            self._zeta_fixed.setValue(zeta)
        if state.get("psi_xi") is None:
            self._initialise_psi()
        if "alpha" in state:
            self._alpha_old = _cell_array(state["alpha"], self.n_cells, "alpha")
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
            self._xi_pair.source = _cell_array(xi, self.n_cells, "source xi")
        if zeta is not None and self._zeta_pair is not None:
            self._zeta_pair.source = _cell_array(zeta, self.n_cells, "source zeta")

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
        self.alpha = _cell_array(alpha_new, self.n_cells, "alpha")
        self.phi = _cell_array(phi, self.n_cells, "phi")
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
        self.alpha = _cell_array(alpha_new, self.n_cells, "alpha")
        self.phi = _cell_array(phi, self.n_cells, "phi")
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
        phi = _cell_array(phi, self.n_cells, "phi")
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


# ---------------------------------------------------------------- generic single-species mode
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
    :meth:`advance` (adaptive steps to a time, with the project's step controller
    :class:`fipy_rafts.step_control.StepController`: local error of n in the area-weighted rms norm).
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
    """

    def __init__(self, mesh, *, mobility, well_height, gradient_coefficient, n0, wells=(0.0, 1.0),
                 scheme="convex-split", stabilization=None, linear_solver="lu",
                 mobility_law="constant", solver_tolerance=1e-12, time_scheme="bdf2", assembly="fast",
                 sweeps=20, sweep_tolerance=1e-10):
        from .step_control import TIME_SCHEMES
        if time_scheme not in TIME_SCHEMES:
            raise ValueError(f"time_scheme: {time_scheme!r} is not one of {', '.join(TIME_SCHEMES)}")
        self.fmesh = fm = _fipy_mesh(mesh)
        self.well = DoubleWell(float(well_height), float(wells[0]), float(wells[1]))
        self.gradient = float(gradient_coefficient)
        self.cell_areas = np.asarray(fm.cellVolumes)
        self.time_scheme = time_scheme
        self.max_order = TIME_SCHEMES[time_scheme]
        self.sweeps = int(sweeps)
        self.sweep_tolerance = float(sweep_tolerance)
        if linear_solver == "gmres":
            assembly = "fipy"
        n = CellVariable(mesh=fm, name="n", value=_cell_array(n0, fm.numberOfCells, "n0"), hasOld=True)
        self._pair = _Pair(n, self.well, self.gradient, mobility, mobility_law, scheme, stabilization,
                           make_linear_solver(linear_solver, solver_tolerance), assembly=assembly)
        self._operator = _TwoPointOperator(fm)
        v = np.asarray(n.value)
        self._pair.psi.setValue(self.well.derivative(v) - self.gradient * self._operator.divergence(v))
        self._pair.psi_accepted = np.array(self._pair.psi.value)
        self.t = 0.0
        self.dt_prev = None
        self.steps = 0
        self._trial = None
        self.history = [(0.0, self.free_energy()["total"])]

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
        self._pair.set_value(_cell_array(state["n"], self.fmesh.numberOfCells, "n"), state["mu"],
                             state.get("n_previous"))
        self.t = float(state["t"])
        self.dt_prev = None if state.get("dt_previous") is None else float(state["dt_previous"])
        self.steps = int(state.get("steps", 0))
        self.history = [tuple(row) for row in np.asarray(state["history"])]
        self._trial = None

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
        self.set_state(snapshot)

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
        return dict(info, free_energy=self.history[-1][1], time=self.t)

    def advance(self, t_end, tolerance, *, dt_initial=None, dt_min=1e-8, dt_max=np.inf, norm="rms",
                stop_times=(), callback=None) -> list:
        """Adaptive steps to ``t_end`` (exactly), with local error ``tolerance`` on n.

        ``stop_times`` are hit exactly; ``callback(self, outcome)`` runs after every accepted step.
        Returns the list of :class:`~fipy_rafts.step_control.StepOutcome`.  Calling it again continues
        with the step size and history it left off with."""
        from .step_control import StepController
        ctl = getattr(self, "_controller", None)
        if ctl is None or ctl.tolerance != tolerance:
            dt0 = dt_initial if dt_initial is not None else (ctl.dt if ctl is not None else 1e-3 * max(t_end - self.t, 1e-9))
            ctl = StepController(tolerance, dt_min, dt_max, norm=norm, weights=self.cell_areas,
                                 scheme=self.time_scheme, dt_initial=dt0)
            if self._pair.older is not None and self.dt_prev:
                ctl.seed([self.state_vector(), self._pair.older], [self.dt_prev])
            else:
                ctl.start(self.state_vector())
            self._controller = ctl
        return ctl.advance_to(self, t_end, stop_times=stop_times, callback=callback)
