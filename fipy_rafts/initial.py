"""Initial conditions of a scene (the scene's ``[initial]`` table; model guide §4), shared by both solvers."""
from __future__ import annotations

import numpy as np

__all__ = ["initial_cell_xi"]


def initial_cell_xi(initial, n_cells):
    """ξ⁰ plus the scene's seeded cell noise, ``ξ⁰ + a (2 U[0,1) − 1)`` per cell (PCG64 with
    ``initial.noise_seed``); the one realisation used by both solvers."""
    rng = np.random.Generator(np.random.PCG64(initial.noise_seed))
    return initial.xi + initial.noise * (2.0 * rng.random(n_cells) - 1.0)
