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

from .baseline import MonolithicSolver
from .mesh import build_mesh
from .observables import TimeSeriesSummary, cell_adjacency, state_observables
from .statistics import mean_confidence_interval
from .output import atomic_path
from .simulation import RunStopped, Simulation, series_summary
from .step_control import StepStop

log = logging.getLogger(__name__)

__all__ = ["SolverRun", "run_staggered", "run_monolithic", "transfer", "field_difference", "ladder_scene",
           "compare_scene", "format_table", "format_timing", "plot_work_precision", "DEFAULT_LADDER",
           "ENSEMBLE_OBSERVABLES", "DEFAULT_ENSEMBLE_REFERENCE", "seed_scene", "run_summary", "relative_error",
           "compare_ensemble", "check_support", "aggregate_ensemble", "wall_at_error", "verdict", "format_ensemble_table",
           "plot_ensemble_work_precision"]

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
    #: CPU seconds of the run (this process, ``time.process_time``): the cost on a loaded machine
    cpu_time: float = float("nan")

    def observable(self, name):
        """A :class:`~fipy_rafts.observables.TimeSeriesSummary` value over the rows with t > 0."""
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

    sc = scene.replace(output={"snapshot_times": list(times), "figures": False, "vtu": False})
    sim = Simulation(sc, None, mesh=mesh)
    sim.capture = True
    t0, c0 = time.perf_counter(), time.process_time()
    status = "ok"
    try:
        sim.initialise()
        sim.evolve()
    except RunStopped as exc:
        status = f"stopped: {exc}"
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    timing = {}
    if sim.stepper is not None:
        timing.update(sim.stepper.timing)
        timing["step other"] = sim.timing["species+mechanics"] - sum(sim.stepper.timing.values())
    timing.update(observe=sim.timing["observe"], write=sim.timing["write"])
    return SolverRun("staggered", sc.mesh.cell_size, sc.time.tolerance, mesh, sim.captured,
                     _series_dict(sim.series), wall, sim.accepted, sim.sweeps_total, status,
                     dt=sc.time.dt_initial, timing=timing, cpu_time=cpu)


def run_monolithic(scene, mesh, times) -> SolverRun:
    """Run the monolithic FE baseline in memory: its cell-averaged fields at ``times`` and the
    observables after every accepted step (same columns as the staggered solver, η from the
    scene's viscosity law; no free energy)."""

    rows, fields = [], {}
    observe_seconds = [0.0]
    adjacency = cell_adjacency(mesh.cell_faces)

    def observe(solver, info):
        t_obs = time.perf_counter()
        f = solver.cell_fields()
        row = state_observables(scene.observables, solver.prm.law, f["area"], f, adjacency=adjacency)
        row["t"] = solver.t
        rows.append(row)
        for t in times:
            if abs(solver.t - t) <= 1e-9 * max(1.0, t):
                fields[float(t)] = {k: np.array(v) for k, v in f.items()}
        observe_seconds[0] += time.perf_counter() - t_obs

    t0, c0 = time.perf_counter(), time.process_time()
    solver = MonolithicSolver(mesh, scene)
    observe(solver, None)
    status = "ok"
    try:
        for t in sorted(set(float(x) for x in times if x > 0)):
            solver.advance(t, stop_times=times, callback=observe)
    except StepStop as exc:
        status = f"stopped: {exc}"
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    timing = dict(solver.timing, observe=observe_seconds[0])
    return SolverRun("monolithic", scene.mesh.cell_size, scene.time.tolerance, mesh, fields, _series_dict(rows),
                     wall, solver.controller.accepted, solver.newton_iterations, status,
                     dt=scene.time.dt_initial, timing=timing, cpu_time=cpu)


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


def check_support(scene, solvers, ladder=(), extra_rungs=()):
    """Refuse (:class:`~fipy_rafts.scene.SceneError`, before anything runs) a comparison the solvers cannot
    make: a well-mixed scene (no spatial solver), the monolithic baseline on a scene it does not solve
    (``species``), or a rung whose scene is invalid (e.g. more cells than the limit)."""
    from .baseline.pointwise import PointParameters
    from .scene import SceneError

    model = scene.scene.model
    if model == "well-mixed":
        raise SceneError("scene.model = 'well-mixed': compare runs the spatial solvers; a well-mixed scene has "
                         "none (run it with `fipy-rafts run`)")
    if "monolithic" in solvers:
        try:
            PointParameters.from_scene(scene)
        except ValueError as exc:
            raise SceneError(f"{exc}; compare it with --solvers staggered") from None
    for hf, tf in list(ladder) + list(extra_rungs):
        try:
            ladder_scene(scene, hf, tf)
        except SceneError as exc:
            raise SceneError(f"--ladder {hf:g}:{tf:g}: {exc}") from None


def compare_scene(scene, ladder=DEFAULT_LADDER, solvers=("staggered", "monolithic"), reference="monolithic",
                  times=None, reference_refinement=None):
    """Run the ladder and compute errors against the finest run of ``reference``.

    Returns (runs, reference_run, rows) where rows are dicts for :func:`format_table`.
    ``reference_refinement`` = (cell factor, tolerance factor) adds one finer run of the
    reference solver beyond the ladder.
    """

    if times is None:
        times = tuple(scene.output.snapshot_times) or (scene.time.end,)
    runners = {"staggered": run_staggered, "monolithic": run_monolithic}
    runs = []
    ladder = list(ladder)
    check_support(scene, solvers, ladder, [reference_refinement] if reference_refinement else [])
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
               "reference": r is ref, "cpu": r.cpu_time}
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
    head = (f"{'solver':11s} {'cells':>6s} {'h[um]':>6s} {'tol':>8s} {'dt0[s]':>7s} {'wall[s]':>8s} {'cpu[s]':>8s} {'steps':>6s} "
            f"{'iters':>6s} "
            + " ".join(f"{'xi@' + format(t, 'g'):>9s} {'phi@' + format(t, 'g'):>9s}" for t in times)
            + f" {'e_maxphi_t':>10s} {'t_act':>8s} {'e_tact':>8s} {'e_maxphi':>8s} {'e_visc':>8s}")
    lines = [head]
    for r in rows:
        errs = " ".join(f"{r[f'xi_err@{t:g}']:9.2e} {r[f'phi_err@{t:g}']:9.2e}" for t in times)
        lines.append(f"{r['solver']:11s} {r['cells']:6d} {r['cell_size']:6.3f} {r['tolerance']:8.1e} "
                     f"{r.get('dt', float('nan')):7.3g} {r['wall']:8.1f} {r.get('cpu', float('nan')):8.1f} {r['steps']:6d} {r['iterations']:6d} {errs} "
                     f"{r.get('max_phi_field_err', float('nan')):10.2e} "
                     f"{r.get('activation_time', float('nan')):8.1f} {r['activation_time_err']:8.1e} "
                     f"{r['max_phi_err']:8.1e} {r['peak_raft_viscosity_ratio_err']:8.1e}"
                     + ("  (reference)" if r["reference"] else "") + ("" if r["status"] == "ok" else f"  {r['status']}"))
    return "\n".join(lines)


def format_timing(rows) -> str:
    """Where the wall time went, per run: seconds and share of the run's wall time per part."""
    lines = [f"{'solver':11s} {'cells':>6s} {'wall[s]':>8s} {'cpu[s]':>8s}  parts: seconds (share of wall)"]
    for r in rows:
        wall = r["wall"] or float("nan")
        parts = "  ".join(f"{k} {v:.2f} ({v / wall:.0%})" for k, v in r.get("timing", {}).items())
        lines.append(f"{r['solver']:11s} {r['cells']:6d} {r['wall']:8.1f} {r.get('cpu', float('nan')):8.1f}  {parts}")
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
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    else:                           # a ladder of one rung, or every run stopped: nothing to compare
        ax.text(0.5, 0.5, "no rung with a finite error", ha="center", va="center", transform=ax.transAxes)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    return path


# ------------------------------------------------------------------ ensembles of seeds, on observables
#: summary observables of the ensemble comparison (:class:`~fipy_rafts.observables.TimeSeriesSummary`)
ENSEMBLE_OBSERVABLES = ("activation_time", "max_thickening", "burst_time", "peak_phi_Lo", "raft_fwhm")
#: default reference of the ensemble comparison: cell size and tolerance factors relative to the scene
DEFAULT_ENSEMBLE_REFERENCE = (0.7, 0.25)
#: speed-up at equal error that the verdict calls a clear win
CLEAR_SPEEDUP = 2.0


def seed_scene(scene, seed: int):
    """The scene with its ligand spot pattern and initial noise drawn from ``seed``."""
    return scene.replace(ligand={"seed": int(seed)}, initial={"noise_seed": int(seed)})


def run_summary(run: SolverRun, scene) -> dict:
    """The run summary's observables of one in-memory run (the same numbers ``fipy-rafts run`` reports)."""
    return series_summary(run.series, scene)


def relative_error(value, reference) -> float:
    """|value − reference| / |reference| (NaN when either is missing or the reference is 0)."""
    if not (math.isfinite(value) and math.isfinite(reference)) or reference == 0:
        return math.nan
    return abs(value - reference) / abs(reference)


def compare_ensemble(scene, ladder=DEFAULT_LADDER, solvers=("staggered", "monolithic"), seeds=range(1, 9),
                     reference="staggered", reference_refinement=DEFAULT_ENSEMBLE_REFERENCE,
                     observables=ENSEMBLE_OBSERVABLES):
    """Both solvers over a ladder, each rung on an ensemble of seeds, errors of observables.

    For every seed (:func:`seed_scene`) each solver runs every rung (:func:`ladder_scene`), and one
    run of ``reference`` at ``reference_refinement`` (cell size and tolerance factors) gives that
    seed's reference values.  The reference must be finer than every rung of either ladder (both
    factors smaller than the smallest rung's), so no rung is its own reference.  The error of an
    observable in a run is :func:`relative_error` against the same seed's reference (a paired
    difference: the pattern a seed draws is the same at every resolution, up to its discretisation).

    Returns ``records``: one dict per run (solver, rung factors, cells, seed, wall, steps,
    iterations, status, each observable and its error, ``reference`` true for the reference runs).
    :func:`aggregate_ensemble` turns them into means ± 95 % confidence intervals.
    """

    ladder = [tuple(map(float, r)) for r in ladder]
    hf_ref, tf_ref = map(float, reference_refinement)
    if not (hf_ref < min(h for h, _ in ladder) and tf_ref < min(t for _, t in ladder)):
        raise ValueError(f"compare ensemble: the reference ({hf_ref:g}:{tf_ref:g}) must be finer than every rung "
                         f"of the ladder {' '.join(f'{h:g}:{t:g}' for h, t in ladder)} in both cell size and tolerance")
    if reference not in ("staggered", "monolithic"):
        raise ValueError(f"compare ensemble: unknown reference solver {reference!r}")
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("compare ensemble: no seeds")
    check_support(scene, set(solvers) | {reference}, ladder, [(hf_ref, tf_ref)])
    runners = {"staggered": run_staggered, "monolithic": run_monolithic}
    times = (scene.time.end,)
    meshes = {}

    def mesh_of(sc):
        key = sc.mesh.cell_size
        if key not in meshes:
            meshes[key] = build_mesh(sc.mesh_spec())
        return meshes[key]

    jobs = [(seed, reference, (hf_ref, tf_ref), True) for seed in seeds]
    jobs += [(seed, solver, rung, False) for seed in seeds for solver in solvers for rung in ladder]
    records, refs = [], {}
    t_start = time.perf_counter()
    for k, (seed, solver, (hf, tf), is_ref) in enumerate(jobs, 1):
        sc = ladder_scene(seed_scene(scene, seed), hf, tf)
        mesh = mesh_of(sc)
        run = runners[solver](sc, mesh, times)
        run.fields = {}
        summary = run_summary(run, sc)
        rec = {"solver": solver, "cell_factor": hf, "tolerance_factor": tf, "cells": mesh.n_cells,
               "cell_size": sc.mesh.cell_size, "tolerance": sc.time.tolerance, "seed": seed,
               "reference": is_ref, "wall": run.wall_time, "steps": run.steps, "iterations": run.iterations,
               "status": run.status, "cpu": run.cpu_time}
        if is_ref:
            refs[seed] = summary
        for name in observables:
            rec[name] = float(summary.get(name, math.nan))
            rec[f"{name}_err"] = relative_error(rec[name], float(refs[seed].get(name, math.nan)))
        records.append(rec)
        elapsed = time.perf_counter() - t_start
        log.info("compare ensemble: %d/%d %s%s seed %d, %d cells, tol %.2g: %.1f s (%s) | ETA %.0f s", k, len(jobs),
                 solver, " (reference)" if is_ref else "", seed, mesh.n_cells, sc.time.tolerance, run.wall_time,
                 run.status, elapsed / k * (len(jobs) - k))
    return records


def rereference(records, reference_records, observables=ENSEMBLE_OBSERVABLES):
    """The ``records`` of :func:`compare_ensemble` with their errors taken against other reference
    runs: the records of ``reference_records`` marked ``reference`` (one per seed, e.g. a monolithic
    reference where ``records`` had a staggered one), which replace the old reference records.  So
    one set of rungs is judged against either reference without running the rungs twice."""
    refs = {}
    for r in reference_records:
        if r["reference"]:
            if r["seed"] in refs:
                raise ValueError(f"rereference: two reference runs for seed {r['seed']}")
            refs[r["seed"]] = r
    out = [dict(r) for r in refs.values()]
    for r in records:
        if r["reference"]:
            continue
        if r["seed"] not in refs:
            raise ValueError(f"rereference: no reference run for seed {r['seed']}")
        r = dict(r)
        for name in observables:
            r[f"{name}_err"] = relative_error(float(r.get(name, math.nan)), float(refs[r["seed"]].get(name, math.nan)))
        out.append(r)
    return out


def aggregate_ensemble(records, observables=ENSEMBLE_OBSERVABLES):
    """Per (solver, rung): runs, completed runs, wall time, each observable and its error as
    (mean, 95 % CI half width) over the seeds (:func:`~fipy_rafts.observables.mean_confidence_interval`).
    Runs that stopped early count in ``runs`` but not in the means."""

    groups = {}
    for r in records:
        groups.setdefault((r["solver"], r["cell_factor"], r["tolerance_factor"], r["reference"]), []).append(r)
    rows = []
    for (solver, hf, tf, is_ref), group in groups.items():
        ok = [r for r in group if r["status"] == "ok"]
        row = {"solver": solver, "cell_factor": hf, "tolerance_factor": tf, "reference": is_ref,
               "cells": group[0]["cells"], "cell_size": group[0]["cell_size"], "tolerance": group[0]["tolerance"],
               "runs": len(group), "completed": len(ok),
               "wall": mean_confidence_interval([r["wall"] for r in ok]),
               "cpu": mean_confidence_interval([r.get("cpu", math.nan) for r in ok])}
        for name in observables:
            row[name] = mean_confidence_interval([r[name] for r in ok])
            row[f"{name}_err"] = mean_confidence_interval([r[f"{name}_err"] for r in ok])
        rows.append(row)
    rows.sort(key=lambda r: (r["reference"], r["solver"], -r["cell_factor"], -r["tolerance_factor"]))
    return rows


def _envelope(points):
    """The cheapest-first lower envelope of (wall, error) points: each kept point more accurate than
    every cheaper one."""
    out = []
    for w, e in sorted(p for p in points if math.isfinite(p[0]) and math.isfinite(p[1]) and p[1] > 0):
        if not out or e < out[-1][1]:
            out.append((w, e))
    return out


def wall_at_error(points, error) -> float:
    """Wall time a solver needs for ``error``: log–log interpolation along :func:`_envelope` of its
    (wall, error) points; its cheapest wall time for errors above all it reached; NaN below them."""
    env = _envelope(points)
    if not env:
        return math.nan
    if error >= env[0][1]:
        return env[0][0]  # the cheapest run is already that accurate (an upper bound of the cost)
    for (w0, e0), (w1, e1) in zip(env, env[1:]):
        if e1 <= error <= e0:
            s = (math.log(error) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return math.exp(math.log(w0) + s * (math.log(w1) - math.log(w0)))
    return math.nan


def verdict(rows, observables=ENSEMBLE_OBSERVABLES, contender="staggered", baseline="monolithic", cost="wall"):
    """Speed-up of ``contender`` over ``baseline`` at equal error, per observable; ``cost`` is the
    time it compares, ``"wall"`` or ``"cpu"`` (CPU time holds on a loaded machine, wall time does not).

    For each of the contender's rungs with error e (ensemble mean), the baseline's wall time at e
    (:func:`wall_at_error`: the cheapest baseline rung at least as accurate, or the log–log
    interpolation between its rungs) over the contender's: kind ``equal``.  Where e lies below
    every error the baseline reached, its most accurate run's time gives a lower bound of the
    speed-up (kind ``at least``); where the baseline reached an error below every contender rung,
    the contender's most accurate run gives an upper bound (kind ``at most``).  The contender wins
    clearly when every ``equal`` and ``at least`` speed-up is ≥ :data:`CLEAR_SPEEDUP` and the
    baseline reached no error the contender did not; the baseline, the other way round.

    Returns {observable: list of (error, contender wall, baseline wall, speed-up, kind)} and the
    lines of text that say it.
    """
    if cost not in ("wall", "cpu"):
        raise ValueError(f"verdict: cost must be 'wall' or 'cpu', not {cost!r}")
    out, lines = {}, []
    for name in observables:
        pts = {s: [(r[cost][0], r[f"{name}_err"][0]) for r in rows if r["solver"] == s and not r["reference"]]
               for s in (contender, baseline)}
        env_c, env_b = _envelope(pts[contender]), _envelope(pts[baseline])
        result = []
        if env_c and env_b:
            for w, e in env_c:
                wb = wall_at_error(pts[baseline], e)
                if math.isfinite(wb):
                    result.append((e, w, wb, wb / w, "equal"))
                else:
                    result.append((e, w, env_b[-1][0], env_b[-1][0] / w, "at least"))
            for wb, e in env_b:
                if e < env_c[-1][1]:
                    result.append((e, env_c[-1][0], wb, wb / env_c[-1][0], "at most"))
        result.sort(key=lambda x: -x[0])
        out[name] = result
        if not result:
            lines.append(f"{name}: no errors to compare")
            continue
        kinds = {k: [x[3] for x in result if x[4] == k] for k in ("equal", "at least", "at most")}
        for_c = kinds["equal"] + kinds["at least"]
        for_b = kinds["equal"] + kinds["at most"]
        if for_c and all(r >= CLEAR_SPEEDUP for r in for_c) and not kinds["at most"]:
            say = f"{contender} >= {CLEAR_SPEEDUP:g}x faster at equal error"
        elif for_b and all(r <= 1 / CLEAR_SPEEDUP for r in for_b) and not kinds["at least"]:
            say = f"{baseline} >= {CLEAR_SPEEDUP:g}x faster at equal error"
        else:
            say = "no clear winner at equal error"
        sign = {"equal": "", "at least": ">= ", "at most": "<= "}
        parts = ", ".join(f"{sign[k]}{r:.2f}x at {e:.2g}" for e, _, _, r, k in result)
        lines.append(f"{name}: {say} (speed-up of {contender}: {parts}; >= / <=: only "
                     f"{contender} / {baseline} reached that error)")
    return out, lines


def _pm(pair, fmt) -> str:
    mean, half = pair
    return f"{mean:{fmt}}±{half:{fmt}}" if math.isfinite(half) else f"{mean:{fmt}}"


def format_ensemble_table(rows, observables=ENSEMBLE_OBSERVABLES) -> str:
    """The ensemble table: per solver and rung the wall time and every observable with its error,
    each as mean ± 95 % CI over the seeds."""
    head = f"{'solver':11s} {'rung':>9s} {'cells':>6s} {'tol':>8s} {'n':>5s} {'wall[s]':>12s} {'cpu[s]':>12s}" + "".join(
        f" {name:>22s} {'err':>16s}" for name in observables)
    lines = [head]
    for r in rows:
        rung = "reference" if r["reference"] else f"{r['cell_factor']:g}:{r['tolerance_factor']:g}"
        lines.append(f"{r['solver']:11s} {rung:>9s} {r['cells']:6d} {r['tolerance']:8.1e} "
                     f"{r['completed']:>2d}/{r['runs']:<2d} {_pm(r['wall'], '.1f'):>12s} "
                     f"{_pm(r.get('cpu', (math.nan, math.nan)), '.1f'):>12s}" + "".join(
                         f" {_pm(r[name], '.4g'):>22s} {_pm(r[f'{name}_err'], '.1e') if not r['reference'] else '':>16s}"
                         for name in observables))
    return "\n".join(lines)


def plot_ensemble_work_precision(rows, path, observables=ENSEMBLE_OBSERVABLES):
    """One panel per observable: its mean relative error against mean wall time, per solver, with
    the 95 % confidence intervals of both as error bars."""
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    n = len(observables)
    cols = min(n, 3)
    fig = Figure(figsize=(4.2 * cols, 3.6 * math.ceil(n / cols)))
    for i, name in enumerate(observables):
        ax = fig.add_subplot(math.ceil(n / cols), cols, i + 1)
        for solver, marker in (("staggered", "o-"), ("monolithic", "s--")):
            pts = sorted((r["wall"], r[f"{name}_err"]) for r in rows
                         if r["solver"] == solver and not r["reference"] and np.isfinite(r[f"{name}_err"][0])
                         and r[f"{name}_err"][0] > 0)
            if not pts:
                continue
            w = np.array([p[0][0] for p in pts])
            e = np.array([p[1][0] for p in pts])
            we = np.nan_to_num(np.array([p[0][1] for p in pts]))
            ee = np.nan_to_num(np.array([p[1][1] for p in pts]))
            # asymmetric bars that stay positive on the log axis
            ax.errorbar(w, e, xerr=we, yerr=[np.minimum(ee, 0.9 * e), ee], fmt=marker, capsize=3, label=solver)
        if not ax.lines:
            ax.text(0.5, 0.5, "no positive errors", ha="center", va="center", transform=ax.transAxes)
            ax.set_title(name, fontsize=9)
            continue
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall time per run (s)")
        ax.set_ylabel(f"relative error of {name}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    return path
