"""Generic Cahn–Hilliard example: PFHub benchmark 1a (spinodal decomposition, no-flux square).

Problem (PFHub benchmark 1, variant a: square with no-flux walls), in its own non-dimensional units::

    ∂c/∂t = ∇·(M ∇μ),   μ = f′(c) − κ ∇²c,   f = ρ (c − c_α)² (c_β − c)²
    ρ = 5, c_α = 0.3, c_β = 0.7, κ = 2, M = 5, domain [0, 200]², c0 below.

The square comes from the project's mesh builder (Gmsh Frontal-Delaunay triangles, centred at the
origin: x = X + 100), the equations from :class:`fipy_rafts.species.CahnHilliard` (FiPy (c, μ) pair,
Eyre's convex splitting, Newton sweeps, scipy LU).  The free energy after every step is the
number to compare with the community results (PFHub publishes F(t) curves); at the full size
(cell_size ≈ 1–2, t up to 1e4–1e6) this takes hours in FiPy, so the defaults here are a small,
coarse run.

Run::

    OMP_NUM_THREADS=1 python runs/example_cahn_hilliard.py [--cell-size 5] [--dt 1] [--steps 50]

It prints a table of t and F.  ``tests/test_species.py`` imports :func:`run` and checks one
number (the free energy after 20 steps on a coarse mesh) against a stored reference.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from fipy_rafts import MeshSpec, build_mesh
from fipy_rafts.species import CahnHilliard

HALF_SIDE = 100.0
PARAMETERS = {"well_height": 5.0, "wells": (0.3, 0.7), "gradient_coefficient": 2.0, "mobility": 5.0}


def initial_condition(points):
    """PFHub benchmark 1 initial composition at points (n, 2) in the centred square."""
    x = points[:, 0] + HALF_SIDE
    y = points[:, 1] + HALF_SIDE
    return 0.5 + 0.01 * (np.cos(0.105 * x) * np.cos(0.11 * y)
                         + (np.cos(0.13 * x) * np.cos(0.087 * y)) ** 2
                         + np.cos(0.025 * x - 0.15 * y) * np.cos(0.07 * x - 0.02 * y))


def run(cell_size=5.0, dt=1.0, steps=50, sweeps=8, tolerance=1e-10):
    """Run the benchmark; returns (mesh, solver, rows) with rows (t, F, sweeps, seconds)."""
    mesh = build_mesh(MeshSpec(shape="square", radius=HALF_SIDE, cell_size=cell_size))
    ch = CahnHilliard(mesh, n0=initial_condition(mesh.cell_centers), **PARAMETERS)
    rows = [(0.0, ch.free_energy()["total"], 0, 0.0)]
    for _ in range(steps):
        t0 = time.perf_counter()
        info = ch.step(dt, sweeps=sweeps, tolerance=tolerance)
        rows.append((info["time"], info["free_energy"], info["sweeps"], time.perf_counter() - t0))
    return mesh, ch, rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cell-size", type=float, default=5.0)
    ap.add_argument("--dt", type=float, default=1.0)
    ap.add_argument("--steps", type=int, default=50)
    args = ap.parse_args(argv)
    mesh, ch, rows = run(args.cell_size, args.dt, args.steps)
    print(f"# PFHub BM1a on a Gmsh square, {mesh.n_cells} triangles, dt = {args.dt}")
    print(f"{'t':>10s} {'F':>16s} {'sweeps':>7s} {'s/step':>8s}")
    for t, f, s, sec in rows:
        print(f"{t:10.3f} {f:16.8f} {s:7d} {sec:8.3f}")
    c = np.asarray(ch.n.value)
    print(f"# c in [{c.min():.4f}, {c.max():.4f}], mean {np.average(c, weights=mesh.cell_areas):.10f}")


if __name__ == "__main__":
    main()
