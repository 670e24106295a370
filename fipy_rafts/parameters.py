"""Named parameter sets (model guide §6).

The paper's table gives ε = 0.05 "Pa⁻¹" and γ = 0.1 "Pa·µm²".  Read in Pa,
the double well (≈ 5 Pa) and the gradient term are ~10⁶ times weaker than the
mechanical coupling w(φ − 1) (~MPa): every mesh-resolvable mode grows at
~10⁹ s⁻¹ and the pattern scale (~1 nm) is set by the mesh.  Read in MPa, the
model is coherent: the resting membrane is linearly stable and ligand binding
drives it into the spinodal region with a fastest wavelength ≈ 1 µm.

``"consistent"`` (default)
    ε = 0.05 MPa⁻¹, γ = 0.1 MPa·µm².
``"literal"``
    ε = 0.05 Pa⁻¹ = 5·10⁴ MPa⁻¹, γ = 0.1 Pa·µm² = 10⁻⁷ MPa·µm².  A hard case
    that ``fipy-rafts analyze`` flags as unresolvable on any practical mesh.

All other values are the paper's table (model guide §6), in internal units
(µm, s, MPa): L = 7·10⁻¹⁷ m²/(Pa·s) = 70 µm²/(MPa·s).
"""
from __future__ import annotations

__all__ = ["PARAMETER_SETS", "SET_NOTES"]

#: values that differ between the named sets (internal units)
PARAMETER_SETS = {
    "consistent": {"well_compliance": 0.05, "gradient_coefficient": 0.1},
    "literal": {"well_compliance": 0.05e6, "gradient_coefficient": 0.1e-6},
}

SET_NOTES = {
    "consistent": "epsilon = 0.05 1/MPa, gamma = 0.1 MPa*um^2 (paper's table read in MPa)",
    "literal": "epsilon = 0.05 1/Pa, gamma = 0.1 Pa*um^2 (paper's table read in Pa): mesh-dependent",
}
