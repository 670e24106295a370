"""PNG figures of a run (matplotlib, Agg backend, headless).

- :func:`plot_fields`: maps of cell fields (e.g. ξ, φ, η) side by side, one
  ``tripcolor`` per field with flat shading (one colour per triangle, the
  finite-volume cell value) and a colour bar with units.
- :func:`plot_timeseries`: the observables of ``timeseries.csv`` against time.
- :func:`plot_mesh_quality`: the triangulation and its angle histogram.
- :func:`animate_snapshots`: an animated GIF of fields over a run's snapshots.
- :func:`plot_study`: summary observables of a study against a varied key,
  one line per value of the other keys (mean over seeds, seeds as dots).

Figures are built on :class:`matplotlib.figure.Figure` (no pyplot state, no GUI)
and written atomically (:func:`fipy_rafts.output.atomic_path`).
Field arrays are in internal units (µm, s, MPa); :data:`FIELD_LABELS` maps
known names to labels and display units (η is shown in Pa·s).
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from .output import atomic_path, read_timeseries
from .study import key_unit

__all__ = ["plot_fields", "plot_timeseries", "plot_mesh_quality", "plot_study", "animate_snapshots", "FIELD_LABELS"]

#: name -> (label, display unit, factor from internal to display unit, colormap)
FIELD_LABELS = {
    "xi": ("GPCR fraction ξ", "", 1.0, "viridis"),
    "zeta": ("MRP fraction ζ", "", 1.0, "viridis"),
    "phi": ("thickness stretch φ", "", 1.0, "magma"),
    "eta": ("viscosity η", "Pa·s", 1e6, "cividis"),
    "trC": ("tr C", "", 1.0, "plasma"),
    "Kr": ("K_r", "", 1.0, "plasma"),
    "J0": ("area stretch J0", "", 1.0, "magma"),
    "raft": ("raft selector f(φ)", "", 1.0, "Greys"),
    "alpha": ("ligand source α_ξ", "1/s", 1.0, "inferno"),
    "mu_xi": ("chemical potential μ_ξ", "MPa", 1.0, "coolwarm"),
    "mu_zeta": ("chemical potential μ_ζ", "MPa", 1.0, "coolwarm"),
    "u_norm": ("displacement |u|", "µm", 1.0, "viridis"),
}


def _figure(**kwargs):
    """A figure outside pyplot (no global state, no GUI): it renders with Agg."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def _save(fig, path):
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=fig.dpi)
    return path


def plot_fields(mesh, fields: Mapping[str, np.ndarray], path, title: str = "",
                units: Mapping[str, str] | None = None, ncols: int | None = None, dpi: int = 110):
    """Maps of cell fields on the reference mesh, side by side, each with a colour bar.

    Parameters
    ----------
    mesh : MembraneMesh
        ``vertices`` (µm) and ``triangles``; field values are per triangle.
    fields : dict name -> (n_cells,) array
        Known names (:data:`FIELD_LABELS`: ``xi``, ``phi``, ``eta``, ...) get
        labels and display units; others are shown as they are.
    path : path-like
        PNG file.
    title : str
        Figure title (e.g. ``"t = 430 s"``).
    units : dict name -> unit string, optional
        Units of fields not in :data:`FIELD_LABELS` (values shown unscaled).
    """
    import matplotlib.tri as mtri

    names = list(fields)
    if not names:
        raise ValueError("plot_fields: no fields")
    ncols = ncols or min(len(names), 3)
    nrows = math.ceil(len(names) / ncols)
    fig = _figure(figsize=(4.3 * ncols, 3.8 * nrows), dpi=dpi)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    tri = mtri.Triangulation(mesh.vertices[:, 0], mesh.vertices[:, 1], mesh.triangles)
    units = dict(units or {})
    for ax, name in zip(axes.flat, names):
        label, unit, factor, cmap = FIELD_LABELS.get(name, (name, units.get(name, ""), 1.0, "viridis"))
        values = np.asarray(fields[name], dtype=float) * factor
        if values.shape != (len(mesh.triangles),):
            raise ValueError(f"plot_fields: {name!r} has shape {values.shape}, expected "
                             f"({len(mesh.triangles)},) cell values")
        pc = ax.tripcolor(tri, facecolors=values, cmap=cmap, shading="flat")
        cb = fig.colorbar(pc, ax=ax, shrink=0.85)
        cb.set_label(f"{label} ({unit})" if unit else label)
        ax.set_title(f"{label}\nmin {values.min():.4g}, max {values.max():.4g}", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x (µm)")
        ax.set_ylabel("y (µm)")
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_timeseries(csv_path, png_path, title: str = "", dpi: int = 110):
    """Panels of a time-series CSV against t (s).

    Panels: mean/max ξ and ζ; max/mean φ; φ_Lo; η̄_raft/η0; dt (log scale).
    Columns that are absent or all NaN are skipped.
    """
    data = read_timeseries(csv_path)
    t = data["t"]

    def has(c):
        return c in data and np.isfinite(data[c]).any()

    panels = [
        ("species", [("xi_mean", "mean ξ", "C0", "-"), ("xi_max", "max ξ", "C0", "--"),
                     ("zeta_mean", "mean ζ", "C1", "-"), ("zeta_max", "max ζ", "C1", "--")], "fraction",
         False),
        ("thickness stretch", [("phi_max", "max φ", "C3", "--"), ("phi_mean", "mean φ", "C3", "-")], "φ",
         False),
        ("ordered fraction", [("phi_Lo", "φ_Lo", "C2", "-")], "φ_Lo", False),
        ("raft viscosity", [("raft_viscosity_ratio", "η̄_raft/η0", "C4", "-")], "η̄_raft/η0", False),
        ("time step", [("dt", "dt", "k", "-")], "dt (s)", True),
    ]
    panels = [p for p in panels if any(has(c) for c, *_ in p[1])]
    if not panels:
        raise ValueError(f"plot_timeseries: {csv_path} has none of the plotted columns")
    fig = _figure(figsize=(7, 2.0 * len(panels) + 0.6), dpi=dpi)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)
    for ax, (name, curves, ylabel, logy) in zip(axes[:, 0], panels):
        for col, label, color, style in curves:
            if has(col):
                ax.plot(t, data[col], style, color=color, label=label, lw=1.3)
        ax.set_ylabel(ylabel)
        if logy:
            ax.set_yscale("log")
        if len([c for c, *_ in curves if has(c)]) > 1:
            ax.legend(fontsize=8, loc="best")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t (s)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, png_path)


def plot_mesh_quality(mesh, path, title: str = "", dpi: int = 110):
    """The triangulation, the histogram of triangle angles (log counts) and ``mesh.quality()``."""
    v, t = mesh.vertices, mesh.triangles
    angles = mesh.triangle_angles().ravel()
    fig = _figure(figsize=(12, 4.4), dpi=dpi)
    a1, a2, a3 = fig.subplots(1, 3, gridspec_kw={"width_ratios": [1.1, 1.0, 0.6]})
    a1.triplot(v[:, 0], v[:, 1], t, lw=0.3, color="k")
    a1.set_aspect("equal")
    a1.set_xlabel("x (µm)")
    a1.set_ylabel("y (µm)")
    a1.set_title(f"{len(t)} triangles, {len(v)} vertices", fontsize=9)
    a2.hist(angles, bins=60, color="C0", log=True)
    a2.set_xlabel("triangle angle (deg)")
    a2.set_ylabel("count")
    q = mesh.quality() if hasattr(mesh, "quality") else {}
    text = "\n".join(f"{k}: {val:.4g}" if isinstance(val, float) else f"{k}: {val}" for k, val in q.items())
    if text:
        a3.text(0.0, 0.98, text, transform=a3.transAxes, va="top", fontsize=8, family="monospace")
    a3.set_axis_off()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def _key_label(key: str) -> str:
    unit = key_unit(key) if "." in key else ""
    return f"{key} ({unit})" if unit else key


def _is_real(v) -> bool:
    return isinstance(v, float) and math.isfinite(v)


def plot_study(rows, spec, path, title: str = "", dpi: int = 110):
    """Summary observables of a study against one key: one panel per observable.

    Parameters
    ----------
    rows : list of dict
        The rows of a sweep's ``summary.csv`` (:func:`fipy_rafts.sweep.read_summary`);
        only rows with status ``completed`` are drawn.
    spec : FigureSpec
        ``x`` (a study key, ``seed``, or an observable), ``y`` (observables, one
        panel each; absent ones are skipped), ``lines`` (study keys whose value
        combinations make separate lines), ``log_x`` (None: log when x is
        positive and spans more than a factor 100).
    path : path-like
        PNG file.

    Returns
    -------
    Path or None
        None when there is nothing to draw (no completed run, or none of the
        observables).

    Notes
    -----
    With ``x`` a study key, each line joins the mean over the runs that share
    its x value (the seeds of an ensemble), and each run is a dot.  With ``x``
    an observable, each run is a marker.  Non-numeric x values (choices) are
    placed in order of appearance.
    """
    rows = [r for r in rows if r.get("status") == "completed"]
    ys = [y for y in spec.y if any(_is_real(r.get(y)) for r in rows)]
    if not rows or not ys:
        return None
    xs = [r.get(spec.x) for r in rows]
    numeric = all(_is_real(x) for x in xs)
    categories = list(dict.fromkeys(map(str, xs)))
    position = (lambda v: v) if numeric else (lambda v: float(categories.index(str(v))))
    log_x = spec.log_x
    if log_x is None:
        log_x = numeric and min(xs) > 0 and max(xs) > 100 * min(xs)
    joined = "." in spec.x or spec.x == "seed"

    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(k) for k in spec.lines), []).append(r)

    def group_label(values):
        parts = []
        for k, v in zip(spec.lines, values):
            unit = key_unit(k)
            shown = f"{v:.4g}" if _is_real(v) else str(v)
            parts.append(f"{k.split('.')[-1]} = {shown} {unit}".strip())
        return ", ".join(parts)

    fig = _figure(figsize=(4.6 * len(ys), 3.8), dpi=dpi)
    axes = fig.subplots(1, len(ys), squeeze=False)[0]
    for ax, y in zip(axes, ys):
        for i, (values, members) in enumerate(groups.items()):
            color = f"C{i % 10}"
            px = np.array([position(r.get(spec.x)) for r in members])
            py = np.array([r.get(y) if _is_real(r.get(y)) else math.nan for r in members])
            label = group_label(values) or None
            if joined:
                ux = np.unique(px)
                mean = np.array([np.nanmean(py[px == u]) if np.isfinite(py[px == u]).any() else math.nan
                                 for u in ux])
                ax.plot(ux, mean, "o-", color=color, label=label, lw=1.4, ms=4)
                if len(ux) < len(px):
                    ax.plot(px, py, ".", color=color, alpha=0.45, ms=5)
            else:
                ax.plot(px, py, "o", color=color, label=label, ms=5)
        ax.set_xlabel(_key_label(spec.x))
        ax.set_ylabel(y)
        ax.ticklabel_format(axis="y", useOffset=False)
        if log_x:
            ax.set_xscale("log")
        if not numeric:
            ax.set_xticks(range(len(categories)), categories, rotation=30, fontsize=8)
        ax.grid(alpha=0.3)
        if len(groups) > 1:
            ax.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def animate_snapshots(paths, out_path, fields=("xi", "phi", "eta"), title: str = "", fps: float = 4.0,
                      dpi: int = 80):
    """An animated GIF of cell fields over snapshot files (npz, :func:`fipy_rafts.output.read_snapshot`).

    One frame per snapshot, the fields side by side with one colour scale each, fixed over the frames
    (the range of all snapshots), so a growing raft shows as a changing colour.  Pillow (a matplotlib
    dependency) writes the GIF; written atomically.
    """
    import matplotlib.tri as mtri
    from matplotlib.animation import PillowWriter

    from .output import read_snapshot

    snaps = [read_snapshot(p) for p in paths]
    if not snaps:
        raise ValueError("animate_snapshots: no snapshots")
    fields = [f for f in fields if f in snaps[0]["fields"]]
    first = snaps[0]
    tri = mtri.Triangulation(first["vertices"][:, 0], first["vertices"][:, 1], first["triangles"])
    fig = _figure(figsize=(4.0 * len(fields), 3.6), dpi=dpi)
    axes = fig.subplots(1, len(fields), squeeze=False)[0]
    images = []
    for ax, name in zip(axes, fields):
        label, unit, factor, cmap = FIELD_LABELS.get(name, (name, "", 1.0, "viridis"))
        values = [factor * np.asarray(s["fields"][name], dtype=float) for s in snaps]
        lo, hi = min(float(v.min()) for v in values), max(float(v.max()) for v in values)
        im = ax.tripcolor(tri, facecolors=values[0], cmap=cmap, vmin=lo, vmax=hi if hi > lo else lo + 1e-12)
        ax.set_aspect("equal")
        ax.set_axis_off()
        fig.colorbar(im, ax=ax, shrink=0.8, label=f"{label} [{unit}]" if unit else label)
        images.append((im, values))
    heading = fig.suptitle("")
    writer = PillowWriter(fps=fps)
    with atomic_path(out_path) as tmp:          # the temporary file keeps .gif: Pillow picks the format by it
        with writer.saving(fig, str(tmp), dpi):
            for k, snap in enumerate(snaps):
                for im, values in images:
                    im.set_array(values[k])
                heading.set_text(f"{title}  t = {snap['t']:g} s".strip())
                writer.grab_frame()
    return out_path
