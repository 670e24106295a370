"""Work–precision comparison of the staggered FiPy solver and the monolithic FE baseline.

``fipy-rafts compare SCENE`` runs both solvers, in one process, over a ladder
of resolutions (cell size × time tolerance).  It takes the finest run of the
chosen reference solver as the reference and measures, for every run:

- the L2 errors of ξ and φ at the stated times, after transferring the run's
  cell fields to the reference mesh's cell centres (piecewise-linear
  interpolation through the source cell centres, nearest value outside their
  hull), relative to the reference field's L2 norm of the deviation from its
  initial value for ξ and from 1 for φ;
- the error of max φ over the cells at the last stated time;
- the errors of the observables over the run's time series after t = 0 (the
  t = 0 row is the unloaded rest state, φ = 1): activation time (peak of
  mean ξ), max φ, and peak η̄_raft/η0;
- wall time, steps, and nonlinear iterations (sweeps of the accepted steps
  for the staggered solver, every Newton iteration for the baseline, rejected
  attempts included), and where the wall time went
  (:attr:`SolverRun.timing`).

Ladder: each rung (HF, TF) multiplies the scene's cell size by HF and, for an
adaptive scene, its time tolerance by TF; for a fixed-step scene
(``time.adaptive = false``) TF multiplies the fixed step (``dt_initial`` and
``dt_max``), so both solvers take the same backward-Euler steps.

It prints a table and saves a work–precision plot (error against wall time,
one curve per solver).  :func:`field_difference` compares two runs' fields on
one mesh (used by the staggered–monolithic agreement test).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["SolverRun", "run_staggered", "run_monolithic", "transfer", "field_difference", "ladder_scene",
           "compare_scene", "format_table", "format_timing", "plot_work_precision", "DEFAULT_LADDER"]

#: (cell size factor relative to the scene's, time tolerance factor relative to the scene's)
DEFAULT_LADDER = ((2.0, 4.0), (1.4, 2.0), (1.0, 1.0))


@dataclasses.dataclass
class SolverRun:
    """One run of a ladder: cell fields at the stated times, the observables' time series and costs.

    ``timing`` maps parts to wall seconds: staggered ``species``, ``mechanics`` (from the stepper),
    ``step other`` (the rest of the step loop: error control, rejected-step bookkeeping),
    ``observe``, ``write``; monolithic ``assembly``, ``linear``, ``other`` (from the solver) and
    ``observe`` (the observables after each step, computed here).
    """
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
    dt: float = float("nan")
    timing: dict = dataclasses.field(default_factory=dict)

    def observable(self, name):
        """A :class:`~fipy_rafts.observables.TimeSeriesSummary` value over the rows with t > 0."""
        from .observables import TimeSeriesSummary
        keep = np.asarray(self.series["t"]) > 0
        s = TimeSeriesSummary.from_series({k: np.asarray(v)[keep] for k, v in self.series.items()})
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
    wall = time.perf_counter() - t0
    timing = {}
    if sim.stepper is not None:
        timing.update(sim.stepper.timing)
        timing["step other"] = sim.timing["species+mechanics"] - sum(sim.stepper.timing.values())
    timing.update(observe=sim.timing["observe"], write=sim.timing["write"])
    return SolverRun("staggered", sc.mesh.cell_size, sc.time.tolerance, mesh, sim.captured,
                     _series_dict(sim.series), wall, sim.accepted, sim.sweeps_total, status,
                     dt=sc.time.dt_initial, timing=timing)


def run_monolithic(scene, mesh, times) -> SolverRun:
    """Run the monolithic FE baseline in memory: its cell-averaged fields at ``times`` and the
    observables after every accepted step (same columns as the staggered solver, η from the
    scene's viscosity law; no free energy)."""
    from .baseline import MonolithicSolver
    from .observables import state_observables
    from .stepper import StepStop

    rows, fields = [], {}
    observe_seconds = [0.0]

    def observe(solver, info):
        t_obs = time.perf_counter()
        f = solver.cell_fields()
        row = state_observables(scene.observables, solver.prm.law, f["area"], f)
        row["t"] = solver.t
        rows.append(row)
        for t in times:
            if abs(solver.t - t) <= 1e-9 * max(1.0, t):
                fields[float(t)] = {k: np.array(v) for k, v in f.items()}
        observe_seconds[0] += time.perf_counter() - t_obs

    t0 = time.perf_counter()
    solver = MonolithicSolver(mesh, scene)
    observe(solver, None)
    status = "ok"
    try:
        for t in sorted(set(float(x) for x in times if x > 0)):
            solver.advance(t, stop_times=times, callback=observe)
    except StepStop as exc:
        status = f"stopped: {exc}"
    wall = time.perf_counter() - t0
    timing = dict(solver.timing, observe=observe_seconds[0])
    return SolverRun("monolithic", scene.mesh.cell_size, scene.time.tolerance, mesh, fields, _series_dict(rows),
                     wall, solver.controller.accepted, solver.newton_iterations, status,
                     dt=scene.time.dt_initial, timing=timing)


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


def field_on(run, t, name, target_mesh):
    """Field ``name`` of ``run`` at time ``t`` at the cells of ``target_mesh`` (:func:`transfer`)."""
    v = np.asarray(run.fields[t][name], dtype=float)
    return v if run.mesh is target_mesh else transfer(run.mesh, v, target_mesh.cell_centers)


def field_difference(run_a, run_b, t, name, target_mesh):
    """Difference of two runs' fields at time ``t`` on ``target_mesh`` (area-weighted norms).

    Returns a dict: ``rms`` = ‖a − b‖₂/√|Ω|; ``mean`` = mean of a − b; ``fluctuation`` = RMS of the
    difference of the mean-free parts (a − ā) − (b − b̄), the error of the spatial pattern;
    ``signal`` = RMS of b − b̄ (the pattern's size); ``amplitude`` = the least-squares factor c of
    a − ā ≈ c (b − b̄); ``shape`` = RMS of (a − ā) − c (b − b̄) relative to ``signal`` (0: same
    pattern up to its amplitude); ``max_a``, ``max_b``: the largest cell values on the target.
    """
    a, b = field_on(run_a, t, name, target_mesh), field_on(run_b, t, name, target_mesh)
    w = np.asarray(target_mesh.cell_areas, dtype=float)
    area = float(w.sum())

    def rms(x):
        return math.sqrt(float(np.sum(w * x ** 2)) / area)

    fa, fb = a - np.sum(w * a) / area, b - np.sum(w * b) / area
    signal = rms(fb)
    c = float(np.sum(w * fa * fb) / np.sum(w * fb * fb)) if signal > 0 else float("nan")
    return {"rms": rms(a - b), "mean": float(np.sum(w * (a - b)) / area), "fluctuation": rms(fa - fb),
            "signal": signal, "amplitude": c, "shape": rms(fa - c * fb) / signal if signal > 0 else float("nan"),
            "max_a": float(a.max()), "max_b": float(b.max())}


def ladder_scene(scene, cell_factor, time_factor):
    """The scene of one ladder rung: cell size × ``cell_factor``; time tolerance × ``time_factor``,
    or, for a fixed-step scene (``time.adaptive = false``), the fixed step × ``time_factor``."""
    T = scene.time
    time_keys = {"tolerance": T.tolerance * time_factor} if T.adaptive else \
        {"dt_initial": T.dt_initial * time_factor, "dt_max": T.dt_max * time_factor}
    return scene.replace(mesh={"cell_size": scene.mesh.cell_size * cell_factor}, time=time_keys)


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
        for hf, tf in ladder:
            sc = ladder_scene(scene, hf, tf)
            mesh = build_mesh(sc.mesh_spec())
            log.info("compare: %s, cell size %.3g um (%d cells), tolerance %.2g, dt_initial %.3g s", solver,
                     sc.mesh.cell_size, mesh.n_cells, sc.time.tolerance, sc.time.dt_initial)
            runs.append(runners[solver](sc, mesh, times))
    ref_candidates = [r for r in runs if r.solver == reference]
    if reference_refinement is not None:
        sc = ladder_scene(scene, *reference_refinement)
        ref = runners[reference](sc, build_mesh(sc.mesh_spec()), times)
    else:
        ref = min(ref_candidates, key=lambda r: (r.cell_size, r.tolerance, r.dt))
    rows = []
    x0 = scene.initial.xi
    for r in runs + ([ref] if ref not in runs else []):
        row = {"solver": r.solver, "cells": r.mesh.n_cells, "cell_size": r.cell_size, "tolerance": r.tolerance,
               "wall": r.wall_time, "steps": r.steps, "iterations": r.iterations, "status": r.status,
               "reference": r is ref}
        row["timing"] = dict(r.timing)
        row["dt"] = r.dt
        row["max_phi_field_err"] = float("nan")
        for t in times:
            if t not in r.fields or t not in ref.fields:
                row[f"xi_err@{t:g}"] = row[f"phi_err@{t:g}"] = float("nan")
                continue
            for name, base in (("xi", x0), ("phi", 1.0)):
                rv = ref.fields[t][name]
                v = field_on(r, t, name, ref.mesh)
                scale = _l2(ref.mesh, rv - base) or 1.0
                row[f"{name}_err@{t:g}"] = _l2(ref.mesh, v - rv) / scale
            if t == times[-1]:
                mr = float(np.max(ref.fields[t]["phi"]))
                row["max_phi_field_err"] = abs(float(np.max(r.fields[t]["phi"])) - mr) / abs(mr)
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
    """The ladder table: costs, field errors at ``times``, max φ at the last time (``e_maxphi_t``),
    and the time-series observables (``e_maxphi``: max φ over t > 0)."""
    head = (f"{'solver':11s} {'cells':>6s} {'h[um]':>6s} {'tol':>8s} {'dt0[s]':>7s} {'wall[s]':>8s} {'steps':>6s} "
            f"{'iters':>6s} "
            + " ".join(f"{'xi@' + format(t, 'g'):>9s} {'phi@' + format(t, 'g'):>9s}" for t in times)
            + f" {'e_maxphi_t':>10s} {'t_act':>8s} {'e_tact':>8s} {'e_maxphi':>8s} {'e_visc':>8s}")
    lines = [head]
    for r in rows:
        errs = " ".join(f"{r[f'xi_err@{t:g}']:9.2e} {r[f'phi_err@{t:g}']:9.2e}" for t in times)
        lines.append(f"{r['solver']:11s} {r['cells']:6d} {r['cell_size']:6.3f} {r['tolerance']:8.1e} "
                     f"{r.get('dt', float('nan')):7.3g} {r['wall']:8.1f} {r['steps']:6d} {r['iterations']:6d} {errs} "
                     f"{r.get('max_phi_field_err', float('nan')):10.2e} "
                     f"{r.get('activation_time', float('nan')):8.1f} {r['activation_time_err']:8.1e} "
                     f"{r['max_phi_err']:8.1e} {r['peak_raft_viscosity_ratio_err']:8.1e}"
                     + ("  (reference)" if r["reference"] else "") + ("" if r["status"] == "ok" else f"  {r['status']}"))
    return "\n".join(lines)


def format_timing(rows) -> str:
    """Where the wall time went, per run: seconds and share of the run's wall time per part."""
    lines = [f"{'solver':11s} {'cells':>6s} {'wall[s]':>8s}  parts: seconds (share of wall)"]
    for r in rows:
        wall = r["wall"] or float("nan")
        parts = "  ".join(f"{k} {v:.2f} ({v / wall:.0%})" for k, v in r.get("timing", {}).items())
        lines.append(f"{r['solver']:11s} {r['cells']:6d} {r['wall']:8.1f}  {parts}")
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
