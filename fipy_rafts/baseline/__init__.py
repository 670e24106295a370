"""Monolithic P1 finite-element baseline (scikit-fem data, one Newton solve per step).

Solves the same model as the staggered FiPy solver (MODEL.md) on the same Gmsh
triangles, all six fields (u1, u2, ξ, μ_ξ, ζ, μ_ζ) at once with an exact
Jacobian (complex-step linearisation of pointwise residuals written once).

>>> from fipy_rafts.baseline import MonolithicSolver, run_monolithic   # doctest: +SKIP
>>> run = run_monolithic(scene, times=[10.0, 20.0])                     # doctest: +SKIP
>>> run.fields[-1]["phi"]        # cell (triangle) values, FiPy cell order  # doctest: +SKIP
"""
from .linear import LinearSolver, LinearSolverOptions, available_methods
from .pointwise import FIELD_NAMES, PointParameters
from .reference import homogeneous_curve, homogeneous_J0
from .solver import MonolithicRun, MonolithicSolver, StepInfo, run_monolithic

__all__ = ["MonolithicSolver", "MonolithicRun", "StepInfo", "run_monolithic", "LinearSolver",
           "LinearSolverOptions", "available_methods", "FIELD_NAMES", "PointParameters",
           "homogeneous_J0", "homogeneous_curve"]
