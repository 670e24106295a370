"""Work–precision of the time integrators: bdf1 (backward Euler) against bdf2, one core.

Two problems, each run over a ladder of tolerances with adaptive steps and compared with a tight
bdf2 reference run of the same mesh:

``ch``
    The generic Cahn–Hilliard mode on PFHub benchmark 1b (runs/example_cahn_hilliard.py: no-flux
    square 200², ρ = 5, κ = 2, M = 5) at cell size 2.8 to t = 1000: F(100) and F(1000) and their
    relative errors, steps, wall and CPU time.
``reference``
    The reference scene (runs/convergence.toml, its mesh) from 0 to 600 s, through the raft burst:
    before the burst, the burst time (max ξ first above 0.6) and mean ξ at 150 s; after it, the
    activation time (peak of mean ξ), max φ, and the rms difference of φ_Lo(t) from the reference
    on a 1 s grid; steps, wall and CPU time.

Each run's numbers are cached as JSON in ``results/bench_time_order/`` (delete a file to rerun it);
``--ladder`` chooses tolerance factors of the scene's 1e-2.  Cost (one core): ``ch`` about 40 min
CPU, ``reference`` about 15 min (the tight references dominate).

    OMP_NUM_THREADS=1 python runs/bench_time_order.py ch
    OMP_NUM_THREADS=1 python runs/bench_time_order.py reference [--end 600]
    OMP_NUM_THREADS=1 python runs/bench_time_order.py reference --end 150 --set time.dt_max=150 \
        --ladder 1 0.1 0.01 0.001 --reference-tolerance 1e-6      # before the burst, steps free
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CACHE = ROOT / "results" / "bench_time_order"


def cached(name, compute):
    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / f"{name}.json"
    if path.is_file():
        return json.loads(path.read_text())
    result = compute()
    path.write_text(json.dumps(result, indent=1))
    return result


# ------------------------------------------------------------------ PFHub 1b
def ch_run(scheme, tolerance, cell_size, end):
    import importlib.util
    spec = importlib.util.spec_from_file_location("example", ROOT / "runs" / "example_cahn_hilliard.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    c0, w0 = time.process_time(), time.perf_counter()
    mesh, ch, rows = example.run(cell_size, tolerance, end, time_scheme=scheme)
    return {"scheme": scheme, "tolerance": tolerance, "cells": mesh.n_cells,
            "F": {f"{t:g}": f for t, f, _, _ in rows}, "steps": ch.controller.accepted,
            "rejected": ch.controller.rejected, "wall": time.perf_counter() - w0, "cpu": time.process_time() - c0}


def bench_ch(args):
    ref_tol = 3e-7
    ref = cached(f"ch_{args.cell_size:g}_bdf2_{ref_tol:g}", lambda: ch_run("bdf2", ref_tol, args.cell_size, 1000.0))
    rows = []
    for scheme, ladder in (("bdf1", [1e-3, 3e-4, 1e-4, 3e-5, 1e-5]),
                           ("bdf2", [1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1.5e-6, 1e-6])):
        for tol in ladder:
            r = cached(f"ch_{args.cell_size:g}_{scheme}_{tol:g}", lambda: ch_run(scheme, tol, args.cell_size, 1000.0))
            rows.append(r)
    print(f"# PFHub 1b, {ref['cells']} triangles, reference: bdf2 at tolerance {ref_tol:g} "
          f"({ref['steps']} steps, F(100) = {ref['F']['100']:.6f}, F(1000) = {ref['F']['1000']:.6f})")
    print(f"{'scheme':6s} {'tol':>8s} {'steps':>6s} {'rej':>4s} {'wall[s]':>8s} {'cpu[s]':>8s} "
          f"{'F(100)':>11s} {'err100':>9s} {'F(1000)':>11s} {'err1000':>9s}")
    for r in rows:
        e100 = abs(r["F"]["100"] / ref["F"]["100"] - 1)
        e1000 = abs(r["F"]["1000"] / ref["F"]["1000"] - 1)
        print(f"{r['scheme']:6s} {r['tolerance']:8.1e} {r['steps']:6d} {r['rejected']:4d} {r['wall']:8.1f} "
              f"{r['cpu']:8.1f} {r['F']['100']:11.5f} {e100:9.2e} {r['F']['1000']:11.5f} {e1000:9.2e}")


# ------------------------------------------------------------------ reference scene
def scene_run(scheme, tolerance, end, extra):
    from fipy_rafts.observables import TimeSeriesSummary
    from fipy_rafts.scene import load_scene
    from fipy_rafts.simulation import Simulation
    overrides = [f"time.scheme='{scheme}'", f"time.tolerance={tolerance}", f"time.end={end}",
                 "output.figures=false", "output.vtu=false", "output.snapshot_times=[]"] + list(extra)
    scene = load_scene(ROOT / "runs" / "convergence.toml", overrides)
    sim = Simulation(scene, None)
    sim.capture = True
    c0, w0 = time.process_time(), time.perf_counter()
    sim.initialise()
    sim.evolve()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    series = {k: [row[k] for row in sim.series] for k in ("t", "xi_mean", "xi_max", "phi_max", "phi_Lo")}
    summary = TimeSeriesSummary.from_series(series, scene.observables.lifespan_threshold).to_dict()
    return {"scheme": scheme, "tolerance": tolerance, "cells": sim.mesh.n_cells, "steps": sim.accepted,
            "rejected": sim.rejected, "sweeps": sim.sweeps_total, "wall": wall, "cpu": cpu,
            "activation_time": summary["activation_time"], "max_phi": float(np.max(series["phi_max"])),
            "series": series}


def bench_reference(args):
    ref_tol = args.reference_tolerance
    end = args.end
    tag = "".join(f"_{x}" for x in args.set).replace("'", "").replace("=", "-").replace(" ", "")
    ref = cached(f"ref_{end:g}{tag}_bdf2_{ref_tol:g}", lambda: scene_run("bdf2", ref_tol, end, args.set))
    grid = np.arange(0.0, end + 1e-9, 1.0)

    def lo_on_grid(r):
        return np.interp(grid, r["series"]["t"], r["series"]["phi_Lo"])

    def burst(r):
        """The burst time: the first time max ξ exceeds 0.6 (linear interpolation)."""
        t, x = np.asarray(r["series"]["t"]), np.asarray(r["series"]["xi_max"])
        if not np.any(x > 0.6):
            return float("nan")
        k = int(np.argmax(x > 0.6))
        return float(t[k - 1] + (0.6 - x[k - 1]) * (t[k] - t[k - 1]) / (x[k] - x[k - 1]))

    def mean_xi(r, time):
        return float(np.interp(time, r["series"]["t"], r["series"]["xi_mean"]))

    lo_ref = lo_on_grid(ref)
    before = min(150.0, end)
    print(f"# reference scene 0-{end:g} s, {ref['cells']} cells; reference: bdf2 at tolerance {ref_tol:g} "
          f"({ref['steps']} steps): burst (max xi > 0.6) at {burst(ref):.3f} s, mean xi({before:g} s) "
          f"{mean_xi(ref, before):.6f}, activation {ref['activation_time']:.2f} s, max phi {ref['max_phi']:.4f}, "
          f"peak phi_Lo {lo_ref.max():.4f}")
    print("# before the burst: t_burst and mean xi(150 s); after it: the activation time (peak of mean xi), "
          "max phi and phi_Lo(t)")
    print(f"{'scheme':6s} {'tol':>8s} {'steps':>6s} {'rej':>4s} {'sweeps':>6s} {'wall[s]':>8s} {'cpu[s]':>8s} "
          f"{'t_burst':>8s} {'err':>7s} {'xi(150)':>8s} {'err':>8s} {'t_act':>8s} {'err':>7s} {'max phi':>8s} "
          f"{'err':>8s} {'phi_Lo rms':>10s}")
    for scheme in ("bdf1", "bdf2"):
        for factor in args.ladder:
            tol = 1e-2 * factor
            r = cached(f"ref_{end:g}{tag}_{scheme}_{tol:g}", lambda: scene_run(scheme, tol, end, args.set))
            lo = lo_on_grid(r)
            print(f"{scheme:6s} {tol:8.1e} {r['steps']:6d} {r['rejected']:4d} {r['sweeps']:6d} {r['wall']:8.1f} "
                  f"{r['cpu']:8.1f} {burst(r):8.2f} {abs(burst(r) - burst(ref)):7.2f} {mean_xi(r, before):8.5f} "
                  f"{abs(mean_xi(r, before) - mean_xi(ref, before)):8.1e} "
                  f"{r['activation_time']:8.2f} {abs(r['activation_time'] - ref['activation_time']):7.2f} "
                  f"{r['max_phi']:8.4f} {abs(r['max_phi'] - ref['max_phi']):8.1e} "
                  f"{np.sqrt(np.mean((lo - lo_ref) ** 2)):10.2e}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem", choices=("ch", "reference"))
    ap.add_argument("--cell-size", type=float, default=2.8, help="ch: cell size")
    ap.add_argument("--end", type=float, default=600.0, help="reference: end time (s)")
    ap.add_argument("--ladder", type=float, nargs="+", default=[1.0, 0.5, 0.25],
                    help="reference: tolerance factors of the scene's 1e-2")
    ap.add_argument("--reference-tolerance", type=float, default=1e-4)
    ap.add_argument("--set", action="append", default=[], help="reference: extra scene overrides")
    args = ap.parse_args()
    (bench_ch if args.problem == "ch" else bench_reference)(args)


if __name__ == "__main__":
    main()
