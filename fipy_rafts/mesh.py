"""Gmsh geometry to FiPy mesh, without the ``gmsh`` executable.

The geometry lives in the repository's ``geometry/`` folder as ``.geo`` files
(``disk.geo``, ``square.geo``).  :func:`build_mesh` sets the file's constants
through the gmsh parser, merges the file with the gmsh Python API, meshes it
with Frontal-Delaunay triangles and builds a :class:`fipy.meshes.mesh2D.Mesh2D`
straight from the triangles (FiPy's own ``Gmsh2D`` shells out to a ``gmsh``
executable and reads only ASCII MSH 2.2).

Triangles are cached as ``.npz`` files keyed by the mesh parameters, the
geometry file's contents and the gmsh version, in ``$FIPY_RAFTS_CACHE`` or
``~/.cache/fipy_rafts/meshes``.

The same triangles serve the finite-volume solvers (FiPy cells = triangles, in
the same order) and the finite-element baseline (:attr:`MembraneMesh.vertices`,
:attr:`MembraneMesh.triangles`).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import tempfile
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["MeshSpec", "MembraneMesh", "build_mesh", "geometry_dir", "mesh_from_triangles"]


@dataclasses.dataclass(frozen=True)
class MeshSpec:
    """Parameters of a generated mesh (lengths in µm).

    Parameters
    ----------
    shape : {"disk", "square"}
        Disk of radius ``radius`` centred at the origin, or the square
        ``[-radius, radius]^2`` (side ``2 * radius``).
    radius : float
        Disk radius, or half the side of the square.
    cell_size : float
        Target triangle edge length in the bulk.
    rim_size : float or None
        Target edge length at the rim (disk only); ``None`` means ``cell_size``.
    rim_width : float
        Width of the band over which the size grades from ``rim_size`` to ``cell_size``.
    region : tuple (x, y, r, size) or None
        A refined disk inside the domain (disk only).
    """

    shape: str = "disk"
    radius: float = 5.0
    cell_size: float = 0.25
    rim_size: float | None = None
    rim_width: float = 1.0
    region: tuple | None = None

    def __post_init__(self):
        if self.shape not in ("disk", "square"):
            raise ValueError(f"mesh.shape: {self.shape!r} is not one of 'disk', 'square'")
        if not self.radius > 0:
            raise ValueError(f"mesh.radius: must be > 0 µm, got {self.radius}")
        if not (0 < self.cell_size < self.radius):
            raise ValueError(f"mesh.cell_size: must lie in (0, radius = {self.radius}) µm, got {self.cell_size}")
        if self.rim_size is not None and not (0 < self.rim_size < self.radius):
            raise ValueError(f"mesh.rim_size: must lie in (0, radius) µm, got {self.rim_size}")
        if self.region is not None:
            if len(self.region) != 4 or not (self.region[2] > 0 and 0 < self.region[3] < self.radius):
                raise ValueError("mesh.region: expected (x, y, r > 0, 0 < size < radius) in µm, got "
                                 f"{self.region}")

    @property
    def area(self) -> float:
        return np.pi * self.radius ** 2 if self.shape == "disk" else (2 * self.radius) ** 2

    def expected_cell_count(self) -> float:
        """Area over the area of an equilateral triangle of edge ``cell_size``
        (uniform meshes only; refinement adds cells)."""
        return self.area / (np.sqrt(3) / 4 * self.cell_size ** 2)

    def geo_constants(self) -> dict:
        if self.shape == "square":
            return {"L": 2.0 * self.radius, "cell_size": self.cell_size}
        rim = self.cell_size if self.rim_size is None else self.rim_size
        consts = {"R": self.radius, "cell_size": self.cell_size, "rim_size": rim,
                  "rim_width": self.rim_width, "region_r": 0.0}
        if self.region is not None:
            x, y, r, size = self.region
            consts.update(region_x=x, region_y=y, region_r=r, region_size=size)
        return {k: float(v) for k, v in consts.items()}


def geometry_dir() -> Path:
    """The folder with the ``.geo`` files (``$FIPY_RAFTS_GEOMETRY`` or ``<repo>/geometry``)."""
    env = os.environ.get("FIPY_RAFTS_GEOMETRY")
    path = Path(env) if env else Path(__file__).resolve().parents[1] / "geometry"
    if not (path / "disk.geo").is_file():
        raise FileNotFoundError(
            f"geometry folder not found at {path}: install fipy_rafts from its repository "
            "(pip install -e .) or set FIPY_RAFTS_GEOMETRY")
    return path


def _cache_dir() -> Path:
    env = os.environ.get("FIPY_RAFTS_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "fipy_rafts" / "meshes"


def _generate(spec: MeshSpec, geo_file: Path):
    import gmsh

    initialized_here = not gmsh.isInitialized()
    if initialized_here:
        gmsh.initialize(readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.clear()
        for name, value in spec.geo_constants().items():
            gmsh.parser.setNumber(name, [value])
        # merge (not open): open would reset the parser constants set above
        gmsh.merge(str(geo_file))
        gmsh.model.mesh.generate(2)
        node_tags, coords, _ = gmsh.model.mesh.getNodes()
        tri_tags, tri_nodes = gmsh.model.mesh.getElementsByType(2)
    finally:
        gmsh.clear()
        if initialized_here:
            gmsh.finalize()
    coords = coords.reshape(-1, 3)[:, :2]
    # keep only nodes used by triangles, renumbered 0..n-1
    used, inverse = np.unique(tri_nodes, return_inverse=True)
    lookup = {int(t): i for i, t in enumerate(node_tags)}
    vertices = coords[[lookup[int(t)] for t in used]]
    triangles = inverse.reshape(-1, 3).astype(np.int64)
    # counter-clockwise orientation
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    signed = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    flip = signed < 0
    triangles[flip] = triangles[flip][:, [0, 2, 1]]
    return vertices, triangles, gmsh.__version__


class MembraneMesh:
    """A triangulated domain: the FiPy mesh plus what the solvers need of it.

    Attributes
    ----------
    fipy : fipy.meshes.mesh2D.Mesh2D
        Cells in the order of :attr:`triangles`.
    vertices : ndarray (n_vertices, 2)
    triangles : ndarray (n_cells, 3)
        Counter-clockwise vertex indices.
    face_vertices : ndarray (n_faces, 2)
    cell_faces : ndarray (n_cells, 3)
    boundary_faces : ndarray of bool (n_faces,)
    cell_areas, cell_centers : ndarray
    spec : MeshSpec or None
    """

    def __init__(self, vertices, triangles, spec: MeshSpec | None = None):
        from fipy.meshes.mesh2D import Mesh2D

        self.spec = spec
        self.vertices = np.ascontiguousarray(vertices, dtype=float)
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        edges = np.concatenate([self.triangles[:, [0, 1]], self.triangles[:, [1, 2]],
                                self.triangles[:, [2, 0]]])
        edges_sorted = np.sort(edges, axis=1)
        self.face_vertices, inverse = np.unique(edges_sorted, axis=0, return_inverse=True)
        n = len(self.triangles)
        inverse = inverse.ravel()
        self.cell_faces = np.stack([inverse[:n], inverse[n:2 * n], inverse[2 * n:]], axis=1)
        self.fipy = Mesh2D(self.vertices.T.copy(), self.face_vertices.T.copy(), self.cell_faces.T.copy())
        counts = np.bincount(inverse, minlength=len(self.face_vertices))
        self.boundary_faces = counts == 1
        self.cell_areas = np.asarray(self.fipy.cellVolumes)
        self.cell_centers = np.asarray(self.fipy.cellCenters).T

    @property
    def n_cells(self) -> int:
        return len(self.triangles)

    @property
    def area(self) -> float:
        return float(self.cell_areas.sum())

    def boundary_vertices(self) -> np.ndarray:
        return np.unique(self.face_vertices[self.boundary_faces])

    def triangle_angles(self) -> np.ndarray:
        """The three interior angles of every triangle, degrees, shape (n_cells, 3)."""
        v, t = self.vertices, self.triangles
        angles = []
        for i in range(3):
            p, q, r = v[t[:, i]], v[t[:, (i + 1) % 3]], v[t[:, (i + 2) % 3]]
            e1, e2 = q - p, r - p
            cosang = np.einsum("ij,ij->i", e1, e2) / (np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1))
            angles.append(np.degrees(np.arccos(np.clip(cosang, -1, 1))))
        return np.stack(angles, axis=1)

    def quality(self) -> dict:
        """Mesh-quality figures: counts, edge lengths, minimum angle, non-orthogonality.

        ``max_non_orthogonality`` is FiPy's cell measure (face-area-weighted
        ``|sin|`` of the angle between face normal and the line joining the
        cell centres); ``max_face_angle_deg`` the worst interior face angle.
        """
        v = self.vertices
        angles = self.triangle_angles()
        edge = np.linalg.norm(v[self.face_vertices[:, 1]] - v[self.face_vertices[:, 0]], axis=1)
        m = self.fipy
        interior = ~self.boundary_faces
        fc = np.asarray(m.faceCellIDs.filled(0))
        d = self.cell_centers[fc[1, interior]] - self.cell_centers[fc[0, interior]]
        nrm = np.asarray(m.faceNormals)[:, interior].T
        cos = np.abs(np.einsum("ij,ij->i", d, nrm)) / np.linalg.norm(d, axis=1)
        return {
            "cells": int(self.n_cells),
            "vertices": int(len(v)),
            "faces": int(len(self.face_vertices)),
            "boundary_faces": int(self.boundary_faces.sum()),
            "area_um2": float(self.area),
            "edge_min_um": float(edge.min()),
            "edge_mean_um": float(edge.mean()),
            "edge_max_um": float(edge.max()),
            "min_angle_deg": float(np.min(angles)),
            "max_non_orthogonality": float(np.max(np.asarray(m._nonOrthogonality))),
            "max_face_angle_deg": float(np.degrees(np.arccos(np.clip(cos.min(), 0, 1)))),
        }

    def __repr__(self):
        return f"MembraneMesh({self.n_cells} cells, spec={self.spec})"


def mesh_from_triangles(vertices, triangles) -> MembraneMesh:
    """Wrap user triangles (e.g. from another mesher) as a :class:`MembraneMesh`."""
    return MembraneMesh(vertices, triangles)


def build_mesh(spec: MeshSpec | None = None, *, cache: bool = True, **kwargs) -> MembraneMesh:
    """Mesh the disk (or square) described by ``spec`` (or by keyword arguments).

    Examples
    --------
    >>> mesh = build_mesh(MeshSpec(radius=5.0, cell_size=1.0), cache=False)
    >>> mesh.n_cells, round(float(mesh.cell_areas.sum()), 3)      # the polygon inside the circle (78.540)
    (206, 78.036)
    """
    if spec is None:
        spec = MeshSpec(**kwargs)
    elif kwargs:
        spec = dataclasses.replace(spec, **kwargs)
    geo_file = geometry_dir() / f"{spec.shape}.geo"
    import gmsh

    key_src = json.dumps({"spec": dataclasses.asdict(spec), "geo": geo_file.read_text(),
                          "gmsh": gmsh.__version__}, sort_keys=True, default=str)
    key = hashlib.sha256(key_src.encode()).hexdigest()[:16]
    path = _cache_dir() / f"{spec.shape}-{key}.npz"
    if cache and path.is_file():
        with np.load(path) as data:
            vertices, triangles = data["vertices"], data["triangles"]
        log.debug("mesh from cache %s", path)
    else:
        vertices, triangles, _ = _generate(spec, geo_file)
        if cache:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz")
            os.close(fd)
            np.savez(tmp, vertices=vertices, triangles=triangles)
            os.replace(tmp, path)
        log.info("meshed %s: %d triangles", spec.shape, len(triangles))
    return MembraneMesh(vertices, triangles, spec)
