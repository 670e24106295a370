"""Generic Cahn–Hilliard example: PFHub benchmark 1b (spinodal decomposition, no-flux square).

Physics (PFHub benchmark 1, variant b: the square with no-flux walls), in its own non-dimensional
units::

    ∂c/∂t = ∇·(M ∇μ),   μ = f′(c) − κ ∇²c,   f = ρ (c − c_α)² (c_β − c)²
    ρ = 5, c_α = 0.3, c_β = 0.7, κ = 2, M = 5, domain [0, 200]², c0 = 0.5 + 0.01 (cosines, below).

Discretisation: the project's Gmsh square (Frontal-Delaunay triangles, centred at the origin:
x = X + 100), :class:`fipy_rafts.species.CahnHilliard` (finite-volume (c, μ) pair, Eyre's convex
split of f with the concave part extrapolated, Newton sweeps, variable-step BDF2), adaptive steps
from the project's step controller (local error of c per step ≤ ``--tolerance`` in the area-weighted
rms norm).

Cost and accuracy (measured, ``python runs/bench_time_order.py ch``): at the default cell size 2.8
(12,026 triangles) and tolerance 3e-6 the run to t = 1000 takes 719 steps, 84 s of CPU on one core.
Against a run at tolerance 3e-7 its free energies are within 0.042 % (F(100) = 128.968 against
128.914) and 0.085 % (F(1000) = 74.050 against 73.988); halving the tolerance moves F(100) by
0.026 % and F(1000) by 0.04 %.  The largest error is early, in the fastest growth of the spinodal
pattern: against a ten-times tighter run F(10) differs by 0.16 % (F(1) by 5e-7, F(100) and F(200) by
0.042 % and 0.049 %).  Looser tolerances reach the same F(100) to 0.2 % from 3e-4 (117
steps) but not F(1000): at 1e-5 … 3e-4 the late coarsening takes another path and F(1000) is 1–2.5 %
higher (the table of that benchmark).  The spatial error at this cell size is not included
(PFHub's own meshes are finer); backward Euler (``--scheme bdf1``) needs about 20 times the steps
for the same F(100).

Run::

    OMP_NUM_THREADS=1 python runs/example_cahn_hilliard.py [--cell-size 2.8] [--tolerance 3e-6] [--end 1000] [--scheme bdf1]

It prints a table of t, F, accepted steps and wall time.  ``tests/test_species.py`` imports
:func:`run`: on a coarse mesh it checks F(0) against a quadrature of the initial condition, the
output times and the mass; a slow test runs the default mesh and tolerance to t = 200 against a
ten-times tighter run (within 0.25 % at t = 10, 0.1 % at the other times).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from fipy_rafts import MeshSpec, build_mesh
from fipy_rafts.species import CahnHilliard
from fipy_rafts.step_control import StepController

# ------------------------------------------------------------------ parameters
HALF_SIDE = 100.0
PARAMETERS = {"well_height": 5.0, "wells": (0.3, 0.7), "gradient_coefficient": 2.0, "mobility": 5.0}
CELL_SIZE = 2.8
TOLERANCE = 3e-6
END = 1000.0
REPORT_TIMES = (1.0, 10.0, 100.0, 200.0, 500.0, 1000.0)
DT_INITIAL = 0.1


def initial_condition(points):
    """PFHub benchmark 1 initial composition at points (n, 2) in the centred square."""
    x = points[:, 0] + HALF_SIDE
    y = points[:, 1] + HALF_SIDE
    return 0.5 + 0.01 * (np.cos(0.105 * x) * np.cos(0.11 * y)
                         + (np.cos(0.13 * x) * np.cos(0.087 * y)) ** 2
                         + np.cos(0.025 * x - 0.15 * y) * np.cos(0.07 * x - 0.02 * y))


def run(cell_size=CELL_SIZE, tolerance=TOLERANCE, end=END, times=REPORT_TIMES, time_scheme="bdf2"):
    """Run the benchmark; returns (mesh, solver, rows) with rows (t, F, accepted steps, wall seconds)."""
    mesh = build_mesh(MeshSpec(shape="square", radius=HALF_SIDE, cell_size=cell_size))
    ch = CahnHilliard(mesh, n0=initial_condition(mesh.cell_centers), time_scheme=time_scheme, **PARAMETERS)
    ch.attach(StepController(tolerance, 1e-8, np.inf, norm="rms", weights=ch.cell_areas, scheme=time_scheme,
                             dt_initial=DT_INITIAL))
    rows = [(0.0, ch.free_energy()["total"], 0, 0.0)]
    t0 = time.perf_counter()
    steps = 0
    for t in [t for t in times if t <= end]:
        steps += len(ch.advance(t))
        rows.append((ch.time, ch.free_energy()["total"], ch.controller.accepted, time.perf_counter() - t0))
    return mesh, ch, rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cell-size", type=float, default=CELL_SIZE)
    ap.add_argument("--tolerance", type=float, default=TOLERANCE)
    ap.add_argument("--end", type=float, default=END)
    ap.add_argument("--scheme", choices=("bdf2", "bdf1"), default="bdf2")
    args = ap.parse_args(argv)
    mesh, ch, rows = run(args.cell_size, args.tolerance, args.end, time_scheme=args.scheme)
    print(f"# PFHub BM1b on a Gmsh square, {mesh.n_cells} triangles, {args.scheme}, tolerance {args.tolerance:g}")
    print(f"{'t':>8s} {'F':>14s} {'steps':>6s} {'wall[s]':>8s}")
    for t, f, s, sec in rows:
        print(f"{t:8.1f} {f:14.6f} {s:6d} {sec:8.1f}")
    c = np.asarray(ch.n.value)
    print(f"# c in [{c.min():.4f}, {c.max():.4f}], mean {np.average(c, weights=mesh.cell_areas):.10f}")


if __name__ == "__main__":
    main()
