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

__version__ = "0.1.0"

#: the public names and the modules they come from: each module loads on first use, so that
#: ``import fipy_rafts`` costs no numpy, SciPy, FiPy or gmsh import (the ``fipy-rafts`` command,
#: :mod:`fipy_rafts.launcher`, then catches a Ctrl-C during those imports)
_HOMES = {"MeshSpec": "mesh", "MembraneMesh": "mesh", "build_mesh": "mesh",
          "RunFolderError": "output", "TimeSeriesError": "output", "read_snapshot": "output",
          "read_timeseries": "output", "Scene": "scene", "SceneError": "scene", "load_scene": "scene",
          "scene_from_dict": "scene", "analyze_scene": "stability", "growth_rate": "stability",
          "UnitError": "units", "to_internal": "units", "LAWS": "viscosity", "make_law": "viscosity",
          "homogeneous_J0": "homogeneous", "solve_well_mixed": "wellmixed",
          "SpeciesSolver": "species", "CahnHilliard": "species", "MechanicsSolver": "mechanics",
          "Simulation": "simulation", "run_scene": "simulation", "MonolithicSolver": "baseline",
          "RunStopped": "simulation", "SimulationStateError": "simulation"}


def __getattr__(name):
    if name in _HOMES:
        value = getattr(importlib.import_module(f".{_HOMES[name]}", __name__), name)
        globals()[name] = value
        return value
    if name == "homogeneous_stretch":
        warnings.warn("fipy_rafts.homogeneous_stretch is deprecated: it returns the area stretch J0; use "
                      "fipy_rafts.homogeneous_J0", DeprecationWarning, stacklevel=2)
        return __getattr__("homogeneous_J0")
    raise AttributeError(f"module 'fipy_rafts' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))


__all__ = ["MeshSpec", "MembraneMesh", "build_mesh", "Scene", "SceneError", "load_scene",
           "scene_from_dict", "UnitError", "to_internal", "analyze_scene", "growth_rate", "LAWS", "make_law",
           "homogeneous_J0", "solve_well_mixed", "SpeciesSolver", "CahnHilliard", "MechanicsSolver",
           "Simulation", "run_scene", "MonolithicSolver", "read_timeseries", "read_snapshot", "RunFolderError",
           "RunStopped", "SimulationStateError", "TimeSeriesError", "__version__"]
