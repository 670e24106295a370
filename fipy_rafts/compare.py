"""Work–precision comparison of the staggered FiPy solver and the monolithic FE baseline.

``fipy-rafts compare SCENE`` runs both solvers, in one process, over a ladder
of resolutions (cell size × time tolerance).  It takes the finest run of the
chosen reference solver as the reference and measures, for every run:

- the L2 errors of ξ and φ at the stated times, after transferring the run's
  cell fields to the reference mesh's cell centres (piecewise-linear
  interpolation through the source cell centres, nearest value outside their
  hull), relative to the reference field's L2 norm of the deviation from its
  initial value for ξ and from 1 for φ;
- the errors of the observables: activation time (peak of mean ξ), max φ, and
  peak η̄_raft/η0;
- wall time, steps, and nonlinear iterations (sweeps for the staggered
  solver, Newton iterations for the baseline).

It prints a table and saves a work–precision plot (error against wall time,
one curve per solver).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["SolverRun", "run_staggered", "run_monolithic", "transfer", "compare_scene", "format_table",
           "plot_work_precision", "DEFAULT_LADDER"]

#: (cell size factor relative to the scene's, time tolerance factor relative to the scene's)
DEFAULT_LADDER = ((2.0, 4.0), (1.4, 2.0), (1.0, 1.0))


@dataclasses.dataclass
class SolverRun:
    solver: str
    cell_size: float
    tolerance: float
    mesh: object
    fields: dict          # time -> {name: cell array}
    series: dict          # column -> array
    wall_time: float
    steps: int
    iterations: int
    status: str = "ok"

    def observable(self, name):
        from .observables import TimeSeriesSummary
        s = TimeSeriesSummary.from_series(self.series)
        return {"activation_time": s.activation_time, "max_phi": s.max_phi,
                "peak_raft_viscosity_ratio": s.peak_raft_viscosity_ratio}[name]


def _series_dict(rows):
    if not rows:
        return {}
    keys = rows[0].keys()
    return {k: np.array([r.get(k, np.nan) for r in rows], dtype=float) for k in keys}


def run_staggered(scene, mesh, times) -> SolverRun:
    """Run the staggered solver in memory, keeping the fields at ``times``."""
    from .simulation import RunStopped, Simulation

    sc = scene.replace(output={"snapshot_times": list(times), "figures": False, "vtu": False})
    sim = Simulation(sc, None, mesh=mesh)
    sim.capture = True
    t0 = time.perf_counter()
    status = "ok"
    try:
        sim.initialise()
        sim.evolve()
    except RunStopped as exc:
        status = f"stopped: {exc}"
    return SolverRun("staggered", sc.mesh.cell_size, sc.time.tolerance, mesh, sim.captured,
                     _series_dict(sim.series), time.perf_counter() - t0, sim.accepted, sim.sweeps_total, status)


def run_monolithic(scene, mesh, times) -> SolverRun:
    """Run the monolithic FE baseline in memory: its cell-averaged fields at ``times`` and the
    observables after every accepted step (same columns as the staggered solver)."""
    from .baseline import MonolithicSolver
    from .observables import snapshot_observables

    eta0 = scene.viscosity.eta0
    tau = scene.viscosity.tau if scene.viscosity.law == "strain-sensitive" else 0.0
    obs = scene.observables
    rows, fields = [], {}

    def observe(solver, info):
        f = solver.cell_fields()
        row = snapshot_observables(f["area"], f["xi"], f["zeta"], f["phi"], f["trC"], f["Kr"], eta0=eta0,
                                   tau=tau, raft_threshold=obs.raft_threshold, raft_sharpness=obs.raft_sharpness)
        row["t"] = solver.t
        rows.append(row)
        for t in times:
            if abs(solver.t - t) <= 1e-9 * max(1.0, t):
                fields[float(t)] = {k: np.array(v) for k, v in f.items()}

    t0 = time.perf_counter()
    solver = MonolithicSolver(mesh, scene)
    observe(solver, None)
    steps, status = [], "ok"
    try:
        for t in sorted(set(float(x) for x in times if x > 0)):
            steps += solver.advance(t, stop_times=times, callback=observe)
    except RuntimeError as exc:
        status = f"stopped: {exc}"
    return SolverRun("monolithic", scene.mesh.cell_size, scene.time.tolerance, mesh, fields, _series_dict(rows),
                     time.perf_counter() - t0, len(steps), int(sum(s.iterations for s in steps)), status)


def transfer(source_mesh, values, target_points):
    """Piecewise-linear interpolation of cell values to points (nearest outside the hull)."""
    from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

    pts = source_mesh.cell_centers
    lin = LinearNDInterpolator(pts, values)(target_points)
    bad = ~np.isfinite(lin)
    if bad.any():
        lin[bad] = NearestNDInterpolator(pts, values)(target_points[bad])
    return lin


def _l2(mesh, a):
    return math.sqrt(float(np.sum(mesh.cell_areas * a ** 2)))


def compare_scene(scene, ladder=DEFAULT_LADDER, solvers=("staggered", "monolithic"), reference="monolithic",
                  times=None, reference_refinement=None):
    """Run the ladder and compute errors against the finest run of ``reference``.

    Returns (runs, reference_run, rows) where rows are dicts for :func:`format_table`.
    ``reference_refinement`` = (cell factor, tolerance factor) adds one finer run of the
    reference solver beyond the ladder.
    """
    from .mesh import build_mesh

    if times is None:
        times = tuple(scene.output.snapshot_times) or (scene.time.end,)
    runners = {"staggered": run_staggered, "monolithic": run_monolithic}
    runs = []
    ladder = list(ladder)
    for solver in solvers:
        for i, (hf, tf) in enumerate(ladder):
            sc = scene.replace(mesh={"cell_size": scene.mesh.cell_size * hf},
                               time={"tolerance": scene.time.tolerance * tf})
            mesh = build_mesh(sc.mesh_spec())
            log.info("compare: %s, cell size %.3g um (%d cells), tolerance %.2g", solver, sc.mesh.cell_size,
                     mesh.n_cells, sc.time.tolerance)
            runs.append(runners[solver](sc, mesh, times))
    ref_candidates = [r for r in runs if r.solver == reference]
    if reference_refinement is not None:
        hf, tf = reference_refinement
        sc = scene.replace(mesh={"cell_size": scene.mesh.cell_size * hf},
                           time={"tolerance": scene.time.tolerance * tf})
        ref = runners[reference](sc, build_mesh(sc.mesh_spec()), times)
    else:
        ref = min(ref_candidates, key=lambda r: (r.cell_size, r.tolerance))
    rows = []
    x0 = scene.initial.xi
    for r in runs + ([ref] if ref not in runs else []):
        row = {"solver": r.solver, "cells": r.mesh.n_cells, "cell_size": r.cell_size, "tolerance": r.tolerance,
               "wall": r.wall_time, "steps": r.steps, "iterations": r.iterations, "status": r.status,
               "reference": r is ref}
        for t in times:
            if t not in r.fields or t not in ref.fields:
                row[f"xi_err@{t:g}"] = row[f"phi_err@{t:g}"] = float("nan")
                continue
            for name, base in (("xi", x0), ("phi", 1.0)):
                rv = ref.fields[t][name]
                v = transfer(r.mesh, r.fields[t][name], ref.mesh.cell_centers) if r is not ref else rv
                scale = _l2(ref.mesh, rv - base) or 1.0
                row[f"{name}_err@{t:g}"] = _l2(ref.mesh, v - rv) / scale
        for obs in ("activation_time", "max_phi", "peak_raft_viscosity_ratio"):
            try:
                a, b = r.observable(obs), ref.observable(obs)
                row[f"{obs}_err"] = abs(a - b) / (abs(b) or 1.0)
                row[obs] = a
            except (KeyError, ValueError):
                row[f"{obs}_err"] = float("nan")
        rows.append(row)
    return runs, ref, rows


def format_table(rows, times) -> str:
    head = (f"{'solver':11s} {'cells':>6s} {'h[um]':>6s} {'tol':>8s} {'wall[s]':>8s} {'steps':>6s} {'iters':>6s} "
            + " ".join(f"{'xi@' + format(t, 'g'):>9s} {'phi@' + format(t, 'g'):>9s}" for t in times)
            + f" {'t_act':>8s} {'e_tact':>8s} {'e_maxphi':>8s} {'e_visc':>8s}")
    lines = [head]
    for r in rows:
        errs = " ".join(f"{r[f'xi_err@{t:g}']:9.2e} {r[f'phi_err@{t:g}']:9.2e}" for t in times)
        lines.append(f"{r['solver']:11s} {r['cells']:6d} {r['cell_size']:6.3f} {r['tolerance']:8.1e} "
                     f"{r['wall']:8.1f} {r['steps']:6d} {r['iterations']:6d} {errs} "
                     f"{r.get('activation_time', float('nan')):8.1f} {r['activation_time_err']:8.1e} "
                     f"{r['max_phi_err']:8.1e} {r['peak_raft_viscosity_ratio_err']:8.1e}"
                     + ("  (reference)" if r["reference"] else "") + ("" if r["status"] == "ok" else f"  {r['status']}"))
    return "\n".join(lines)


def plot_work_precision(rows, times, path):
    """Error in ξ at the last stated time against wall time, one curve per solver."""
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    t = times[-1]
    fig = Figure(figsize=(6, 4.5))
    ax = fig.add_subplot()
    for solver, marker in (("staggered", "o-"), ("monolithic", "s--")):
        pts = sorted((r["wall"], r[f"xi_err@{t:g}"]) for r in rows
                     if r["solver"] == solver and not r["reference"] and np.isfinite(r[f"xi_err@{t:g}"]))
        if pts:
            ax.loglog(*zip(*pts), marker, label=solver)
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel(f"relative L2 error of xi at t = {t:g} s")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    from .output import atomic_path
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    return path
