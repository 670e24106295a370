"""Field snapshots: npz (mesh, time and cell fields; read back with :func:`read_snapshot`) and VTU."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Mapping

import numpy as np

from .atomic import atomic_path

log = logging.getLogger(__name__)

__all__ = ["write_snapshot", "read_snapshot", "write_collection", "COLLECTION_NAME"]

#: the ParaView time series of a run's VTU snapshots, in the snapshots folder
COLLECTION_NAME = "fields.pvd"

_RESERVED = ("vertices", "triangles", "cell_areas", "t", "field_names")


def write_snapshot(path_stem, mesh, t: float, fields: Mapping[str, np.ndarray], vtu: bool = True) -> dict:
    """Write the cell fields at time ``t`` as ``<stem>.npz`` and (optionally) ``<stem>.vtu``.

    The npz holds ``vertices`` (n_v, 2), ``triangles`` (n_c, 3), ``cell_areas``,
    ``t`` and one array ``field_<name>`` per field (cells first: shape (n_c,)
    or (n_c, k)), plus ``field_names``.  The VTU (meshio, ParaView) has the
    points with z = 0, one ``triangle`` block and the fields as cell data;
    2-component vectors are padded to 3 so ParaView shows them as vectors.
    Both files are written atomically.

    Parameters
    ----------
    path_stem : path-like
        Target without extension, e.g. ``RunDirectory.snapshot_stem(t)``.
    mesh : MembraneMesh
        Anything with ``vertices``, ``triangles``, ``cell_areas``.
    fields : dict name -> array
        Names of letters, digits and ``_``.

    Returns
    -------
    dict
        ``{"npz": Path, "vtu": Path or None}``.
    """
    stem = Path(path_stem)
    n_cells = len(mesh.triangles)
    arrays = {}
    for name, value in fields.items():
        if not name.replace("_", "").isalnum() or not name.isascii():
            raise ValueError(f"write_snapshot: field name {name!r} must be ASCII letters, digits, _")
        a = np.asarray(value)
        if a.ndim == 0:
            a = np.full(n_cells, a, dtype=float)
        if a.shape[0] != n_cells:
            raise ValueError(f"write_snapshot: field {name!r} has {a.shape[0]} values for {n_cells} cells")
        arrays[name] = a
    npz = stem.with_name(stem.name + ".npz")
    with atomic_path(npz) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, vertices=np.asarray(mesh.vertices), triangles=np.asarray(mesh.triangles),
                     cell_areas=np.asarray(mesh.cell_areas), t=np.float64(t),
                     field_names=np.array(list(arrays), dtype=str),
                     **{f"field_{k}": v for k, v in arrays.items()})
    out = {"npz": npz, "vtu": None}
    if vtu:
        import meshio

        pts = np.zeros((len(mesh.vertices), 3))
        pts[:, :2] = mesh.vertices
        cell_data = {}
        for k, v in arrays.items():
            v = np.asarray(v, dtype=float)
            if v.ndim == 2 and v.shape[1] == 2:
                v = np.column_stack([v, np.zeros(n_cells)])
            cell_data[k] = [v]
        m = meshio.Mesh(pts, [("triangle", np.asarray(mesh.triangles))], cell_data=cell_data,
                        field_data={}, )
        vtu_path = stem.with_name(stem.name + ".vtu")
        with atomic_path(vtu_path) as tmp:
            meshio.write(tmp, m, file_format="vtu")
        out["vtu"] = vtu_path
    log.debug("snapshot t = %g s -> %s", t, npz)
    return out


def read_snapshot(path) -> dict:
    """Read a snapshot npz: ``{"t", "vertices", "triangles", "cell_areas", "fields": {name: array}}``."""
    with np.load(path, allow_pickle=False) as data:
        names = [str(x) for x in data["field_names"]]
        return {"t": float(data["t"]), "vertices": data["vertices"], "triangles": data["triangles"],
                "cell_areas": data["cell_areas"], "fields": {k: data[f"field_{k}"] for k in names}}


def snapshot_time(path) -> float:
    """The time of a snapshot file from its name ``t<seconds>s.<ext>`` (see ``RunDirectory.snapshot_stem``)."""
    name = Path(path).name
    return float(name[1:name.index("s.")])


def write_collection(folder) -> Path:
    """Write ``<folder>/fields.pvd``: the VTU snapshots in ``folder`` as one ParaView time series.

    The collection lists every ``t*.vtu`` of the folder (also those of earlier sessions of a restarted
    run) with its time, sorted; ParaView opens it as one data set with a time slider.  Written
    atomically, after each snapshot.
    """
    folder = Path(folder)
    entries = sorted((snapshot_time(p), p.name) for p in folder.glob("t*.vtu"))
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "  <Collection>"]
    lines += [f'    <DataSet timestep="{t:.17g}" group="" part="0" file="{name}"/>' for t, name in entries]
    lines += ["  </Collection>", "</VTKFile>", ""]
    path = folder / COLLECTION_NAME
    with atomic_path(path) as tmp:
        Path(tmp).write_text("\n".join(lines))
    return path
