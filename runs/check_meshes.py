"""Generated meshes against their specs: cell counts and the largest edge and triangle.

For each spec: gmsh's cell count against MeshSpec.expected_cell_count(), and the largest edge and the
largest triangle relative to the largest size the spec asks for (h) and to the equilateral triangle of
edge h.  fipy_rafts.mesh.check_mesh refuses a mesh beyond MAX_EDGE_FACTOR / MAX_AREA_FACTOR.

Run::

    OMP_NUM_THREADS=1 python runs/check_meshes.py
"""
from __future__ import annotations

import time

import numpy as np

from fipy_rafts.mesh import MAX_AREA_FACTOR, MAX_EDGE_FACTOR, MeshSpec, build_mesh

SPECS = [MeshSpec(cell_size=c) for c in (2.0, 1.5, 1.0, 0.5, 0.4, 0.25, 0.125)] + [
    MeshSpec(cell_size=0.5, rim_size=0.15, rim_width=1.0), MeshSpec(cell_size=0.25, rim_size=0.1, rim_width=0.5),
    MeshSpec(cell_size=0.5, region=(1.0, 1.0, 1.0, 0.1)),
    MeshSpec(radius=0.2, cell_size=0.08), MeshSpec(radius=0.6, cell_size=0.1), MeshSpec(radius=1.0, cell_size=0.12),
    MeshSpec(shape="square", radius=1.0, cell_size=0.1), MeshSpec(shape="square", radius=100.0, cell_size=4.0)]


def main():
    print(f"limits: largest edge <= {MAX_EDGE_FACTOR:g} h, largest triangle <= {MAX_AREA_FACTOR:g} x equilateral(h)")
    print(f"{'shape':7s} {'R':>6s} {'h':>6s} {'rim':>6s} {'region':>18s} {'cells':>7s} {'expected':>9s} "
          f"{'ratio':>6s} {'edge/h':>7s} {'area/a(h)':>9s} {'s':>5s}")
    for s in SPECS:
        t0 = time.perf_counter()
        m = build_mesh(s, cache=False)
        h = s.largest_size
        edge = m.quality()["edge_max_um"] / h
        area = m.cell_areas.max() / (np.sqrt(3) / 4 * h ** 2)
        print(f"{s.shape:7s} {s.radius:6g} {s.cell_size:6g} {s.rim_size or s.cell_size:6g} {str(s.region or '-'):>18s} "
              f"{m.n_cells:7d} {s.expected_cell_count():9.0f} {m.n_cells / s.expected_cell_count():6.3f} "
              f"{edge:7.3f} {area:9.3f} {time.perf_counter() - t0:5.2f}")


if __name__ == "__main__":
    main()
