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
import zipfile
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["MeshSpec", "MembraneMesh", "build_mesh", "geometry_dir", "mesh_from_triangles", "MeshError",
           "check_mesh", "check_memory", "MAX_CELLS", "MAX_EDGE_FACTOR", "MAX_AREA_FACTOR"]

#: largest expected cell count (:meth:`MeshSpec.expected_cell_count`) a scene may ask for: gmsh
#: takes minutes beyond it (1.8 million cells: 150 s) and a run days
MAX_CELLS = 1_000_000
#: largest edge of a mesh / largest edge length of its spec (generated meshes: at most 2.3, measured
#: by runs/check_meshes.py)
MAX_EDGE_FACTOR = 3.0
#: largest triangle / equilateral triangle of the spec's largest edge length (measured: at most 3.2)
MAX_AREA_FACTOR = 9.0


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

    @property
    def largest_size(self) -> float:
        """The largest edge length the spec asks for anywhere (bulk or rim)."""
        return max(self.cell_size, self.rim_size or self.cell_size)

    def expected_cell_count(self) -> float:
        """∫ dA / (√3/4 h(x)²): the domain tiled by equilateral triangles of the local target
        edge h(x), with the rim grading (h linear in the distance to the rim from ``rim_size``
        to ``cell_size`` over ``rim_width``) and the refined region (disk only)."""
        if self.shape == "square" or self.rim_size is None:
            count = self.area / _triangle_area(self.cell_size)
        else:
            r = np.linspace(0.0, self.radius, 2001)
            d = self.radius - r
            h = self.rim_size + (self.cell_size - self.rim_size) * np.minimum(d / self.rim_width, 1.0)
            f = 2 * np.pi * r / _triangle_area(h)
            count = float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(r)))
        if self.region is not None and self.shape == "disk" and self.region[3] < self.cell_size:
            count += np.pi * self.region[2] ** 2 * (1 / _triangle_area(self.region[3])
                                                    - 1 / _triangle_area(self.cell_size))
        return float(count)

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


#: memory a spatial run needs per cell (bytes; measured: 0.0136 um on the 5 um disk, 981k cells, 8.5 GB)
MEMORY_PER_CELL = 9e3


def available_memory() -> float | None:
    """Bytes of memory available to a new process (Linux: MemAvailable), or None when unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check_memory(spec: "MeshSpec"):
    """Refuse (:class:`MeshError`) a spec whose run would need more memory than is available
    (:data:`MEMORY_PER_CELL` per expected cell), before meshing; warn above half of it."""
    need = spec.expected_cell_count() * MEMORY_PER_CELL
    have = available_memory()
    if have is None:
        return
    if need > have:
        raise MeshError(f"mesh: about {spec.expected_cell_count():.3g} cells need about {need / 1e9:.3g} GB, "
                        f"more than the {have / 1e9:.3g} GB available; choose a larger mesh.cell_size")
    if need > 0.5 * have:
        log.warning("mesh: about %.3g cells need about %.3g GB of the %.3g GB available",
                    spec.expected_cell_count(), need / 1e9, have / 1e9)


def _triangle_area(h):
    """Area of the equilateral triangle of edge ``h``."""
    return np.sqrt(3) / 4 * np.asarray(h, dtype=float) ** 2


class MeshError(ValueError):
    """gmsh gave a mesh that does not match its spec (see :func:`check_mesh`)."""


def check_mesh(vertices, triangles, spec: MeshSpec):
    """Refuse a mesh whose largest edge exceeds :data:`MAX_EDGE_FACTOR` times the largest size the
    spec asks for, or whose largest triangle exceeds :data:`MAX_AREA_FACTOR` times the equilateral
    triangle of that size (gmsh can give up in the interior and leave a few huge triangles).

    Raises
    ------
    MeshError
    """
    v = np.asarray(vertices, dtype=float)
    t = np.asarray(triangles)
    if t.ndim != 2 or t.shape[1] != 3 or len(t) == 0:
        raise MeshError(f"mesh: gmsh gave no triangles for {spec}")
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    edge = max(float(np.max(np.linalg.norm(q - p, axis=1))) for p, q in ((a, b), (b, c), (c, a)))
    area = float(np.max(0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                                     - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))))
    h = spec.largest_size
    if edge > MAX_EDGE_FACTOR * h or area > MAX_AREA_FACTOR * _triangle_area(h):
        raise MeshError(
            f"mesh: gmsh gave {len(t)} triangles with a largest edge of {edge:.3g} um and a largest triangle "
            f"of {area:.3g} um^2 for a requested size of {h:g} um (allowed: {MAX_EDGE_FACTOR:g} x the size, "
            f"{MAX_AREA_FACTOR:g} x its triangle); gmsh could not mesh this spec, choose another mesh.cell_size")


def geometry_dir() -> Path:
    """The folder with the ``.geo`` files (``$FIPY_RAFTS_GEOMETRY`` or ``<repo>/geometry``)."""
    env = os.environ.get("FIPY_RAFTS_GEOMETRY")
    path = Path(env) if env else Path(__file__).resolve().parents[1] / "geometry"
    if not (path / "disk.geo").is_file():
        raise FileNotFoundError(
            f"geometry folder not found at {path}: install fipy_rafts from its repository "
            "(pip install -e .) or set FIPY_RAFTS_GEOMETRY")
    return path


def _cache_dir() -> Path | None:
    """The mesh cache folder, or None when there is none (no home folder)."""
    env = os.environ.get("FIPY_RAFTS_CACHE")
    if env:
        return Path(env)
    try:
        return Path.home() / ".cache" / "fipy_rafts" / "meshes"
    except (RuntimeError, KeyError, OSError):
        return None


def _generate(spec: MeshSpec, geo_file: Path):
    import gmsh

    initialized_here = not gmsh.isInitialized()
    if initialized_here:
        # not interruptible: gmsh would set SIGINT to its default action, so that a Ctrl-C while it
        # meshes killed the process at once, without a word or an exit status of 130 (and gmsh may set
        # handlers only in the main thread; a dask worker runs its tasks in other threads); Python's
        # KeyboardInterrupt comes when gmsh returns instead
        gmsh.initialize(readConfigFiles=False, interruptible=False)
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


def _spec_json(spec: MeshSpec) -> str:
    return json.dumps(dataclasses.asdict(spec), sort_keys=True, default=str)


def mesh_measures(vertices, triangles) -> dict:
    """Cell count, area (µm²) and boundary length (µm) of a triangulation."""
    v, t = np.asarray(vertices, dtype=float), np.asarray(triangles)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    signed = 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = unique[counts == 1]
    length = float(np.sum(np.linalg.norm(v[boundary[:, 1]] - v[boundary[:, 0]], axis=1)))
    return {"cells": int(len(t)), "area": float(np.sum(signed)), "min_signed_area": float(np.min(signed)),
            "boundary_length": length, "boundary_vertices": np.unique(boundary), "max_edge_use": int(counts.max())}


def check_cached_mesh(vertices, triangles, spec: MeshSpec, stored: dict | None = None):
    """Refuse (ValueError) triangles that do not tile the spec's domain: a folded or inverted triangle, an
    edge shared by more than two triangles, a boundary vertex off the domain's boundary (half a disk, a
    stretched disk), an area or boundary length off the domain's polygon, or (``stored``: what the cache
    file recorded when it was written) another spec, cell count, area or boundary length."""
    m = mesh_measures(vertices, triangles)
    if m["min_signed_area"] <= 0 or m["max_edge_use"] > 2:
        raise ValueError("folded or overlapping triangles")
    v = np.asarray(vertices, dtype=float)[m["boundary_vertices"]]
    R = spec.radius
    off = np.hypot(v[:, 0], v[:, 1]) - R if spec.shape == "disk" else np.max(np.abs(v), axis=1) - R
    if np.max(np.abs(off)) > 1e-6 * R:
        raise ValueError(f"a boundary vertex lies {np.max(np.abs(off)):.3g} um off the {spec.shape}'s boundary")
    perimeter = 2 * np.pi * R if spec.shape == "disk" else 8 * R
    h = spec.largest_size
    # a polygon inscribed in the circle with edges <= MAX_EDGE_FACTOR h: its area and perimeter fall short by
    # at most ~ (edge/R)^2 / 6 and (edge/R)^2 / 24
    slack = min((MAX_EDGE_FACTOR * h / R) ** 2 / 4, 0.5) if spec.shape == "disk" else 1e-9
    if not (1 - slack) * spec.area <= m["area"] <= spec.area * (1 + 1e-9):
        raise ValueError(f"area {m['area']:.6g} um^2, the {spec.shape} has {spec.area:.6g}")
    if not (1 - slack) * perimeter <= m["boundary_length"] <= perimeter * (1 + 1e-9):
        raise ValueError(f"boundary length {m['boundary_length']:.6g} um, the {spec.shape} has {perimeter:.6g}")
    if stored is not None:
        if stored.get("spec") != _spec_json(spec):
            raise ValueError(f"made for another spec ({stored.get('spec')})")
        for key in ("cells", "area", "boundary_length"):
            if key in stored and not np.isclose(float(stored[key]), m[key], rtol=1e-12, atol=0):
                raise ValueError(f"{key} {m[key]:.12g}, the file recorded {float(stored[key]):.12g}")


def _read_cache(path: Path, spec: MeshSpec):
    """(vertices, triangles) of a cache file, or None (with a warning) when it is damaged or does not
    match the spec (:func:`check_cached_mesh`)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            vertices, triangles = np.array(data["vertices"], dtype=float), np.array(data["triangles"])
            stored = json.loads(str(data["measures"])) if "measures" in data.files else None
        if (vertices.ndim != 2 or vertices.shape[1] != 2 or triangles.ndim != 2 or triangles.shape[1] != 3
                or triangles.dtype.kind not in "iu" or triangles.min() < 0 or triangles.max() >= len(vertices)
                or not np.all(np.isfinite(vertices))):
            raise ValueError("inconsistent arrays")
        check_mesh(vertices, triangles, spec)
        check_cached_mesh(vertices, triangles, spec, stored)
    except (OSError, ValueError, KeyError, EOFError, TypeError, zipfile.BadZipFile) as exc:
        log.warning("mesh cache %s is damaged (%s); meshing again", path, exc)
        return None
    return vertices, triangles


def _write_cache(path: Path, spec: MeshSpec, vertices, triangles):
    """Store the triangles with their spec and measures (mode 0666 minus the umask, atomically); a cache
    that cannot be written is a warning (the run uses the mesh in memory)."""
    from .output.atomic import atomic_path

    m = mesh_measures(vertices, triangles)
    measures = json.dumps({"spec": _spec_json(spec), "cells": m["cells"], "area": m["area"],
                           "boundary_length": m["boundary_length"]})
    try:
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, vertices=vertices, triangles=triangles, measures=np.array(measures))
    except OSError as exc:
        log.warning("mesh cache %s cannot be written (%s); meshing in memory", path.parent,
                    exc.strerror or exc)


def build_mesh(spec: MeshSpec | None = None, *, cache: bool = True, **kwargs) -> MembraneMesh:
    """Mesh the disk (or square) described by ``spec`` (or by keyword arguments).

    Raises
    ------
    MeshError
        The spec expects more than :data:`MAX_CELLS` cells, or gmsh's mesh fails
        :func:`check_mesh` (such a mesh is never cached; a damaged cache file is meshed again).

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
    folder = _cache_dir() if cache else None
    if cache and folder is None:
        log.warning("no home folder for the mesh cache (set FIPY_RAFTS_CACHE); meshing in memory")
    path = folder / f"{spec.shape}-{key}.npz" if folder is not None else None
    cells = spec.expected_cell_count()
    if cells > MAX_CELLS:
        raise MeshError(f"mesh: {spec} gives about {cells:.3g} cells, more than the limit of {MAX_CELLS:,}")
    try:
        present = path is not None and path.is_file()
    except OSError:
        present = False
    cached = _read_cache(path, spec) if present else None
    if cached is not None:
        vertices, triangles = cached
        log.debug("mesh from cache %s", path)
    else:
        vertices, triangles, _ = _generate(spec, geo_file)
        check_mesh(vertices, triangles, spec)
        if path is not None:
            _write_cache(path, spec, vertices, triangles)
        log.info("meshed %s: %d triangles", spec.shape, len(triangles))
    return MembraneMesh(vertices, triangles, spec)
