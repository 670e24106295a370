"""Exact reference solutions of homogeneous states (model guide §9) for checking the baseline: the
package's 0D model (:mod:`fipy_rafts.wellmixed`) in the form the baseline's tests read."""
from __future__ import annotations

import numpy as np

from ..wellmixed import solve_well_mixed

__all__ = ["homogeneous_curve"]


def homogeneous_curve(scene, t_eval, law=None, J_initial=1.0, rtol=1e-11, atol=1e-13):
    """ξ(t), ζ(t), J0(t) of the homogeneous (well-mixed) problem of a scene, as a dict of arrays.

    The 0D model of the package (:func:`fipy_rafts.wellmixed.solve_well_mixed`, the one place it is
    written) with the scene's viscosity law (or ``law``) and the creep ODE from J0(0) = ``J_initial``
    when η > 0, the equilibrium when η ≡ 0; ``scene.scene.model == "mechanics"`` holds the species
    fixed.  Radau at tight tolerances, across the kernel's breakpoints.
    """
    from ..viscosity import make_law
    law = law or make_law(scene.viscosity)
    viscous = float(np.asarray(law.value(3.0))) > 0 or float(np.asarray(law.derivative(3.0))) > 0
    res = solve_well_mixed(scene, t_eval, rtol=rtol, atol=atol, law=law, J_initial=J_initial,
                           mechanics="viscous" if viscous else "quasi-static")
    return {"t": res.t, "xi": res.xi, "zeta": res.zeta, "J0": res.J0}
