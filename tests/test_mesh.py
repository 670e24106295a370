"""Mesh builder: cell counts, boundary on the circle, cache, quality figures, square."""
import numpy as np
import pytest

from fipy_rafts.mesh import MeshSpec, build_mesh


@pytest.mark.parametrize("h", [0.5, 0.3])
def test_disk_cell_count_near_estimate_and_rim_on_circle(h):
    spec = MeshSpec(radius=5.0, cell_size=h)
    mesh = build_mesh(spec)
    assert abs(mesh.n_cells / spec.expected_cell_count() - 1) < 0.2
    r = np.linalg.norm(mesh.vertices[mesh.boundary_vertices()], axis=1)
    np.testing.assert_allclose(r, 5.0, rtol=1e-12)
    # boundary faces: the polygon's perimeter approaches 2 pi R
    fv = mesh.face_vertices[mesh.boundary_faces]
    perim = np.linalg.norm(mesh.vertices[fv[:, 0]] - mesh.vertices[fv[:, 1]], axis=1).sum()
    assert perim == pytest.approx(2 * np.pi * 5.0, rel=h ** 2 / 25)
    assert mesh.area == pytest.approx(np.pi * 25, rel=h ** 2 / 10)
    assert mesh.n_cells == mesh.fipy.numberOfCells
    np.testing.assert_allclose(mesh.cell_areas.sum(), np.asarray(mesh.fipy.cellVolumes).sum())


def test_quality_figures_and_cache(tmp_path):
    m1 = build_mesh(MeshSpec(cell_size=0.5))
    q = m1.quality()
    assert q["cells"] == m1.n_cells
    assert 20 < q["min_angle_deg"] < 60
    assert 0 < q["max_non_orthogonality"] < 0.5
    m2 = build_mesh(MeshSpec(cell_size=0.5))
    np.testing.assert_array_equal(m1.triangles, m2.triangles)


def test_rim_refinement_adds_cells_at_the_rim():
    plain = build_mesh(MeshSpec(cell_size=0.5))
    fine = build_mesh(MeshSpec(cell_size=0.5, rim_size=0.15, rim_width=1.0))
    assert fine.boundary_faces.sum() > 2.5 * plain.boundary_faces.sum()
    r = np.linalg.norm(fine.cell_centers, axis=1)
    assert np.mean(fine.cell_areas[r > 4.8]) < 0.3 * np.mean(fine.cell_areas[r < 3])


def test_square_mesh():
    spec = MeshSpec(shape="square", radius=1.0, cell_size=0.1)
    mesh = build_mesh(spec)
    assert mesh.area == pytest.approx(4.0, rel=1e-12)
    assert abs(mesh.n_cells / spec.expected_cell_count() - 1) < 0.2
    xb = mesh.vertices[mesh.boundary_vertices()]
    assert np.all(np.isclose(np.abs(xb).max(axis=1), 1.0))


def test_invalid_specs():
    with pytest.raises(ValueError, match="cell_size"):
        MeshSpec(radius=1.0, cell_size=2.0)
    with pytest.raises(ValueError, match="shape"):
        MeshSpec(shape="hexagon")


def test_meshing_works_outside_the_main_thread(tmp_path, monkeypatch):
    # a dask worker runs each run in a worker thread: gmsh must not try to install its SIGINT handler
    import threading
    monkeypatch.setenv("FIPY_RAFTS_CACHE", str(tmp_path))
    result = {}

    def mesh():
        try:
            result["mesh"] = build_mesh(MeshSpec(radius=2.0, cell_size=0.7), cache=False)
        except Exception as exc:  # noqa: BLE001 - reported below
            result["error"] = exc

    worker = threading.Thread(target=mesh)
    worker.start()
    worker.join()
    assert "error" not in result, result.get("error")
    assert result["mesh"].n_cells > 10
