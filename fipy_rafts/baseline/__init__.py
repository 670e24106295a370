"""Monolithic P1 finite-element baseline (scikit-fem data, one Newton solve per step).

Solves the same model as the staggered FiPy solver (MODEL.md) on the same Gmsh
triangles, all six fields (u1, u2, ξ, μ_ξ, ζ, μ_ζ) at once with an exact
Jacobian (complex-step linearisation of pointwise residuals written once).

>>> from fipy_rafts import build_mesh, scene_from_dict
>>> from fipy_rafts.baseline import run_monolithic
>>> scene = scene_from_dict({"mesh": {"cell_size": "2 um"}, "time": {"adaptive": False, "dt_initial": "5 s"}})
>>> run = run_monolithic(scene, build_mesh(scene.mesh_spec(), cache=False), times=[10.0])
>>> run.times.tolist(), run.fields[-1]["phi"].shape     # cell (triangle) values, FiPy cell order
([0.0, 10.0], (58,))
"""
from .linear import LinearSolver, LinearSolverOptions, available_methods
from .pointwise import FIELD_NAMES, PointParameters
from .reference import homogeneous_curve, homogeneous_J0
from .solver import MonolithicRun, MonolithicSolver, StepInfo, run_monolithic

__all__ = ["MonolithicSolver", "MonolithicRun", "StepInfo", "run_monolithic", "LinearSolver",
           "LinearSolverOptions", "available_methods", "FIELD_NAMES", "PointParameters",
           "homogeneous_J0", "homogeneous_curve"]
