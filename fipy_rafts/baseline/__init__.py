"""Monolithic P1 finite-element baseline (scikit-fem data, one Newton solve per step).

Solves the same model as the staggered FiPy solver (fipy_rafts/model_guide.md) on the same Gmsh
triangles, all six fields (u1, u2, ξ, μ_ξ, ζ, μ_ζ) at once with an exact
Jacobian (complex-step linearisation of pointwise residuals written once).

>>> from fipy_rafts import build_mesh, scene_from_dict
>>> from fipy_rafts.baseline import MonolithicSolver
>>> scene = scene_from_dict({"mesh": {"cell_size": "2 um"}, "time": {"adaptive": False, "dt_initial": "5 s"}})
>>> solver = MonolithicSolver(build_mesh(scene.mesh_spec(), cache=False), scene)
>>> steps = solver.advance(10.0)
>>> solver.t, solver.cell_fields()["phi"].shape     # cell (triangle) values, FiPy cell order
(10.0, (58,))

:func:`fipy_rafts.compare.run_monolithic` runs a scene with it in memory and records the
observables after every accepted step, as :class:`~fipy_rafts.simulation.Simulation` does for the
staggered solver.
"""
from .linear import LinearSolver, LinearSolverOptions, available_methods
from .pointwise import FIELD_NAMES, PointParameters
from .reference import homogeneous_curve
from .solver import MonolithicSolver

__all__ = ["MonolithicSolver", "LinearSolver",
           "LinearSolverOptions", "available_methods", "FIELD_NAMES", "PointParameters",
           "homogeneous_curve"]
