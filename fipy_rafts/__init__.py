"""fipy_rafts: chemo-mechanics of lipid rafts with FiPy.

GPCR (ξ) and MRP (ζ) fractions phase-separate by Cahn–Hilliard dynamics with
Lotka–Volterra kinetics and a ligand source, coupled to a finite-strain,
incompressible, neo-Hookean, Kelvin–Voigt membrane on a disk.  The model, its
closures and its verification are in ``fipy_rafts/model_guide.md``; the public
API is flat (``homogeneous_stretch`` is a deprecated name of :func:`homogeneous_J0`):

>>> import fipy_rafts as fr
>>> scene = fr.scene_from_dict({"mesh": {"cell_size": "1 um"}, "viscosity": {"eta0": "100 Pa*s"}})
>>> scene.mesh.cell_size, f"{scene.viscosity.eta0:.3g} MPa s", scene.parameters.couplings
(1.0, '0.0001 MPa s', (2.625, 1.125))
>>> round(1 / fr.homogeneous_J0(scene.parameters.shear_modulus, scene.parameters.outer_pressure), 4)
0.8416
"""
import importlib
import warnings

from .mesh import MeshSpec, MembraneMesh, build_mesh
from .output import RunFolderError, TimeSeriesError, read_snapshot, read_timeseries
from .scene import Scene, SceneError, load_scene, scene_from_dict
from .stability import analyze_scene, growth_rate
from .units import UnitError, to_internal
from .viscosity import LAWS, make_law
from .homogeneous import homogeneous_J0
from .wellmixed import solve_well_mixed

__version__ = "0.1.0"


def __getattr__(name):
    # the FiPy-based solvers load on first use (importing FiPy takes a second)
    lazy = {"SpeciesSolver": "species", "CahnHilliard": "species", "MechanicsSolver": "mechanics",
            "Simulation": "simulation", "run_scene": "simulation", "MonolithicSolver": "baseline",
            "RunStopped": "simulation", "SimulationStateError": "simulation"}
    if name in lazy:
        return getattr(importlib.import_module(f".{lazy[name]}", __name__), name)
    if name == "homogeneous_stretch":
        warnings.warn("fipy_rafts.homogeneous_stretch is deprecated: it returns the area stretch J0; use "
                      "fipy_rafts.homogeneous_J0", DeprecationWarning, stacklevel=2)
        return homogeneous_J0
    raise AttributeError(f"module 'fipy_rafts' has no attribute {name!r}")


__all__ = ["MeshSpec", "MembraneMesh", "build_mesh", "Scene", "SceneError", "load_scene",
           "scene_from_dict", "UnitError", "to_internal", "analyze_scene", "growth_rate", "LAWS", "make_law",
           "homogeneous_J0", "solve_well_mixed", "SpeciesSolver", "CahnHilliard", "MechanicsSolver",
           "Simulation", "run_scene", "MonolithicSolver", "read_timeseries", "read_snapshot", "RunFolderError",
           "RunStopped", "SimulationStateError", "TimeSeriesError", "__version__"]
