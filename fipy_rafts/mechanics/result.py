"""The result of a mechanics solve: the state, its cell outputs and the solve's diagnostics
(model guide §10, "Mechanics")."""
from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["MechanicsResult"]


@dataclasses.dataclass
class MechanicsResult:
    """Converged mechanics state.

    Attributes
    ----------
    u : (n_cells, 2)       cell-centred displacement (µm)
    u_boundary : (n_b, 2)  displacement at the rim face centres
    rim_u_R : (n_b,)  radial displacement u_R = u · N at the rim face centres (µm)
    rim_phi : (n_b,)  thickness stretch φ = 1/J0 of the rim faces' F0
    rim_points : (n_b, 2)  the rim face centres (reference positions, µm)
    J0, phi, trC, eta : (n_cells,)   cell values (mean of the cell's face F0)
    mean_stress, shear_stress : (n_cells,)  ½ tr σ and |dev σ|/√2 of σ = J0⁻¹ P0 F0ᵀ (MPa)
    face_F : (n_faces, 2, 2)  face deformation gradients (the state for the next viscous step)
    iterations : int   Newton corrections (reused-factor steps included)
    residual_history : list of float   relative residuals ‖R‖/S, one per Newton iterate
    converged : bool   ‖R‖/S ≤ the solver's tolerance (False only after a partial solve)
    multipliers : (3,)  Lagrange multipliers (force/area, force/area, torque/area scale)
    state : (2 n_points + 3,)  the full Newton vector (cells, rim faces, multipliers)
    seconds : float  wall time of the solve
    continuation_steps : int  homotopy stages used (0: the direct Newton converged)
    loads : (W, Kr) cell arrays this state was solved with (the start of a continuation)
    timings : dict  seconds spent in residual/Jacobian assembly ("assembly"), factorisations with their
        border columns ("factor") and further solves ("solve"); counts of factorisations
        ("factorizations"), reused-factor steps tried ("reused_steps") and rejected
        ("rejected_reuse"), GMRES iterations ("krylov")
    """
    u: np.ndarray
    u_boundary: np.ndarray
    rim_u_R: np.ndarray
    rim_phi: np.ndarray
    rim_points: np.ndarray
    J0: np.ndarray
    phi: np.ndarray
    trC: np.ndarray
    eta: np.ndarray
    mean_stress: np.ndarray
    shear_stress: np.ndarray
    face_F: np.ndarray
    iterations: int
    residual_history: list
    converged: bool
    multipliers: np.ndarray
    state: np.ndarray
    seconds: float = 0.0
    continuation_steps: int = 0
    loads: tuple = None
    timings: dict = dataclasses.field(default_factory=dict)
