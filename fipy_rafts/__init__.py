"""fipy_rafts: chemo-mechanics of lipid rafts with FiPy.

GPCR (ξ) and MRP (ζ) fractions phase-separate by Cahn–Hilliard dynamics with
Lotka–Volterra kinetics and a ligand source, coupled to a finite-strain,
incompressible, neo-Hookean, Kelvin–Voigt membrane on a disk.  The physics is
in the repository's MODEL notes; the public API is flat:

>>> import fipy_rafts as fr                                    # doctest: +SKIP
>>> scene = fr.load_scene("runs/reference.toml")               # doctest: +SKIP
"""
from .mesh import MeshSpec, MembraneMesh, build_mesh
from .scene import Scene, SceneError, load_scene, scene_from_dict
from .units import UnitError, to_internal

__version__ = "0.1.0"

__all__ = ["MeshSpec", "MembraneMesh", "build_mesh", "Scene", "SceneError", "load_scene",
           "scene_from_dict", "UnitError", "to_internal", "__version__"]
