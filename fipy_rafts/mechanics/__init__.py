"""Finite-strain visco-hyperelastic membrane: cell-centred finite volumes and Newton.

The model is stated in the model guide (§2, the viscosity laws §5, the homogeneous solutions §9)
and its discretisation and solver in §10, "Mechanics: cell-centred finite volumes and Newton".

* :mod:`~fipy_rafts.mechanics.discretisation`: the finite-volume operators, the residual of the
  cell and rim equations, its exact Jacobian in a fixed sparsity pattern, the force scale of the
  stopping test and the cell outputs;
* :mod:`~fipy_rafts.mechanics.bordered`: the bordered linear solve of the rigid-mode constraints
  (the pinned Jacobian's sparse LU and a 6 × 6 Schur step);
* :mod:`~fipy_rafts.mechanics.newton`: :class:`MechanicsSolver`, damped Newton with the exact
  Jacobian or GMRES, modified Newton with a kept factor, the load homotopy;
* :mod:`~fipy_rafts.mechanics.result`: :class:`MechanicsResult`, what a solve returns.
"""
from .bordered import BorderedLU, pinned
from .newton import MechanicsError, MechanicsSolver
from .result import MechanicsResult

#: the name tests and runs/profile_step.py use for :class:`~fipy_rafts.mechanics.bordered.BorderedLU`
_BorderedLU = BorderedLU

__all__ = ["MechanicsSolver", "MechanicsResult", "MechanicsError"]
