"""One Cahn–Hilliard species as a FiPy finite-volume (n, ψ = K_r μ) pair, and the discrete helpers both
species solvers share: the two-point operator, the discrete gradient energy, the time schemes of the
double well and the two assemblies (model guide §10, "Species", and §11).
"""
from __future__ import annotations

import time

import numpy as np
from fipy import CellVariable, DiffusionTerm, FaceVariable, ImplicitSourceTerm, TransientTerm, Variable
from fipy.tools import numerix

from .double_well import DoubleWell
from .linear_solvers import SolverFailure
from .pair_system import PairCoefficients, PairSolveError, PairSystem

__all__ = ["SCHEMES", "ASSEMBLIES", "SpeciesPair", "TwoPointOperator", "discrete_gradient_energy", "fipy_mesh",
           "cell_array", "MatrixSourceTerm"]

SCHEMES = ("convex-split", "stabilized", "explicit")
#: "fast": fixed-pattern assembly and nested-dissection LU (pair_system); "fipy": FiPy's own sweep
ASSEMBLIES = ("fast", "fipy")


# ---------------------------------------------------------------- discrete energy helpers
def fipy_mesh(mesh):
    return getattr(mesh, "fipy", mesh)


class TwoPointOperator:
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
class MatrixSourceTerm(ImplicitSourceTerm):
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


class SpeciesPair:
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
            rhs_mu = rhs_mu + MatrixSourceTerm(coeff=self.curvature, var=n)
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


def cell_array(value, n_cells, what):
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        return np.full(n_cells, float(a))
    if a.shape != (n_cells,):
        raise ValueError(f"{what}: expected a scalar or {n_cells} cell values, got shape {a.shape}")
    return a
