"""Profile of one coupled step of the staggered stepper, per part, in time windows of the run.

Runs ``runs/convergence.toml`` (or SCENE) with low-overhead timers (``time.perf_counter`` and
``time.process_time`` accumulators) wrapped around the parts of a step by this script alone (the
package is not changed, the results are the same); each timer counts its own time only (its
children's are subtracted).  Parts:

* species: ``assembly`` (coefficients and the fixed-pattern matrix, ``_Pair.update`` and the rest of
  ``SpeciesSolver.solve_step``), ``factor`` (LU factorisations of the (n, psi) blocks), ``solve``
  (triangular solves, refinement and the residual check);
* mechanics: ``assembly`` (residual and tangent, ``_evaluate``; the pinned Jacobian's data),
  ``factor`` (LU of the pinned Jacobian), ``solve`` (bordered solves, the 6x6 Schur step), ``other``
  (Newton bookkeeping, line search, cell outputs);
* ``acceleration`` (Anderson update), ``error estimate`` (``StepController.estimate``), ``growth
  limit`` (the step bound of the growth-rate limit: FiPy cell gradients), ``observables``
  (``Simulation.observe``), ``output`` (``Simulation.write``: row, snapshots, checkpoint capture);
* ``rest``: everything else of the step (the coupling loop, accept/reject, BDF history).

Counts per step: sweeps, mechanics Newton iterations and factorisations, species factorisations.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python runs/profile_step.py --set mesh.cell_size=0.25
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python runs/profile_step.py --windows 0 300 600 3600

Cost: one run of the scene to the last window edge (the 1-hour reference scene: about a minute of
CPU at 2946 cells, 2.5 minutes at 8144 cells).
"""
import argparse
import functools
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
import matplotlib  # noqa: E402

matplotlib.use("Agg")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fipy_rafts import coupling, mechanics, pair_system, simulation, sparse_direct, species, stepper  # noqa: E402
from fipy_rafts.mesh import build_mesh  # noqa: E402
from fipy_rafts.output import RunDirectory  # noqa: E402
from fipy_rafts.scene import load_scene  # noqa: E402

PARTS = ["species assembly", "species factor", "species solve", "mechanics assembly", "mechanics factor",
         "mechanics solve", "mechanics other", "acceleration", "error estimate", "growth limit", "observables",
         "output", "rest"]
COUNTS = ["sweeps", "newton", "mech factorizations", "species factorizations"]


class Profiler:
    """Exclusive wall and CPU time per label (a stack: a timer's children are subtracted)."""

    def __init__(self):
        self.wall = {p: 0.0 for p in PARTS}
        self.cpu = {p: 0.0 for p in PARTS}
        self.counts = {c: 0 for c in COUNTS}
        self.stack = []          # [label, child wall, child cpu]

    def context(self):
        """The innermost species/mechanics block the current call runs in."""
        for label, _, _ in reversed(self.stack):
            if label.startswith("species"):
                return "species"
            if label.startswith("mechanics"):
                return "mechanics"
        return None

    def wrap(self, owner, name, label):
        original = getattr(owner, name)

        @functools.wraps(original)
        def timed(*args, **kwargs):
            lab = label(self) if callable(label) else label
            frame = [lab, 0.0, 0.0]
            self.stack.append(frame)
            w0, c0 = time.perf_counter(), time.process_time()
            try:
                return original(*args, **kwargs)
            finally:
                dw, dc = time.perf_counter() - w0, time.process_time() - c0
                self.stack.pop()
                self.wall[lab] += dw - frame[1]
                self.cpu[lab] += dc - frame[2]
                if self.stack:
                    self.stack[-1][1] += dw
                    self.stack[-1][2] += dc

        setattr(owner, name, timed)

    def snapshot(self):
        return dict(self.wall), dict(self.cpu), dict(self.counts)


def install(prof):
    """Wrap the parts of a step (class attributes: every instance is timed)."""
    S, M, D = species.SpeciesSolver, mechanics.MechanicsSolver, sparse_direct.DirectSolver
    prof.wrap(S, "solve_step", "species assembly")
    prof.wrap(pair_system.PairSystem, "solve", "species solve")
    if hasattr(pair_system.PairSystem, "solve_from"):
        prof.wrap(pair_system.PairSystem, "solve_from", "species solve")
    prof.wrap(D, "factorize", lambda p: f"{p.context() or 'species'} factor")
    prof.wrap(D, "solve", lambda p: f"{p.context() or 'species'} solve")
    prof.wrap(M, "solve", "mechanics other")
    prof.wrap(M, "_evaluate", "mechanics assembly")
    prof.wrap(M, "_bordered", "mechanics assembly")       # pattern data; its factorize/solve are children
    prof.wrap(mechanics._BorderedLU, "solve", "mechanics solve")
    prof.wrap(mechanics._BorderedLU, "_combine", "mechanics solve")
    for cls in (coupling.Anderson, coupling.Aitken, coupling.GaussSeidel):
        prof.wrap(cls, "update", "acceleration")
    prof.wrap(stepper.StepController, "estimate", "error estimate")
    prof.wrap(simulation.Simulation, "_growth_dt_limit", "growth limit")
    prof.wrap(simulation.Simulation, "observe", "observables")
    prof.wrap(simulation.Simulation, "write", "output")
    prof.wrap(simulation.Simulation, "step", "rest")


#: the speed levers of issue 19, each switched off by ``--off NAME`` (A/B runs in one code)
LEVERS = ("species-kept-factor", "mechanics-kept-factor")


def switch_off(levers):
    """Run with the named levers off (the code before each change)."""
    def without(cls, **off):
        def make(*args, **kwargs):
            return cls(*args, **{**kwargs, **off})
        return make

    if "species-kept-factor" in levers:
        simulation.SpeciesSolver = without(species.SpeciesSolver, factor_reuse=False)
    if "mechanics-kept-factor" in levers:
        simulation.MechanicsSolver = without(mechanics.MechanicsSolver, factor_across_steps=False)


def run(scene_path, overrides, windows, verbose=False):
    scene = load_scene(scene_path, overrides)
    end = windows[-1]
    kept = [t for t in scene.output.snapshot_times if t <= end]
    scene = load_scene(scene_path, list(overrides) + [f"time.end={end}", f"output.snapshot_times={kept}",
                                                     "output.figures=false", "output.vtu=false"])
    prof = Profiler()
    install(prof)
    marks = []
    with tempfile.TemporaryDirectory() as tmp:
        sim = simulation.Simulation(scene, RunDirectory(tmp))
        sim.capture = True
        sim.mesh = build_mesh(scene.mesh_spec())
        sim.run.write_provenance(scene.to_toml(), mesh_quality=sim.mesh.quality())
        sim.initialise()
        mech_direct = sim.stepper.mechanics._direct_solver("full") if sim.stepper.mechanics else None
        pair_direct = sim.species._xi_pair.system
        prof_counts = prof.counts

        def sync_counts():
            prof_counts["mech factorizations"] = mech_direct.stats["factorizations"] if mech_direct else 0
            prof_counts["species factorizations"] = (
                pair_direct.direct.stats["factorizations"] + pair_direct._pivoting.stats["factorizations"]
                + sum(entry[0].stats["factorizations"] for entry in getattr(pair_direct, "_kept", {}).values()))

        k = 1
        marks.append((0.0, sim.accepted, time.perf_counter(), time.process_time(), prof.snapshot()))
        w_start, c_start = time.perf_counter(), time.process_time()
        while not sim.done:
            info = sim.step()
            prof_counts["sweeps"] += info.sweeps
            prof_counts["newton"] += info.mechanics_iterations
            sim.observe(sim.dt_prev, info)
            sim.write()
            if k < len(windows) and sim.t >= windows[k] - 1e-9:
                sync_counts()
                marks.append((sim.t, sim.accepted, time.perf_counter(), time.process_time(), prof.snapshot()))
                k += 1
        sync_counts()
        if k < len(windows):
            marks.append((sim.t, sim.accepted, time.perf_counter(), time.process_time(), prof.snapshot()))
        total = (time.perf_counter() - w_start, time.process_time() - c_start)
        summary = sim.finish()
    return sim, marks, total, summary


def table(sim, marks, total, scene_path, overrides):
    n = sim.mesh.n_cells
    lines = [f"scene {scene_path} {' '.join(overrides)}: {n} cells, {sim.accepted} steps, "
             f"wall {total[0]:.1f} s, CPU {total[1]:.1f} s (whole run, timers on)"]
    heads = []
    cols = []
    for (t0, s0, w0, c0, (pw0, pc0, k0)), (t1, s1, w1, c1, (pw1, pc1, k1)) in zip(marks[:-1], marks[1:]):
        steps = max(s1 - s0, 1)
        cpu = {p: 1e3 * (pc1[p] - pc0[p]) / steps for p in PARTS}
        wall = {p: 1e3 * (pw1[p] - pw0[p]) / steps for p in PARTS}
        cnt = {c: (k1[c] - k0[c]) / steps for c in COUNTS}
        heads.append(f"{t0:g}-{t1:g} s ({s1 - s0} steps)")
        cols.append((cpu, wall, cnt, 1e3 * (c1 - c0) / steps, 1e3 * (w1 - w0) / steps))
    width = 30
    lines.append(f"{'per accepted step':22s}" + "".join(f"{h:>{width}s}" for h in heads))
    lines.append(f"{'':22s}" + "".join(f"{'CPU ms (%)   wall ms':>{width}s}" for _ in heads))
    for p in PARTS:
        row = f"{p:22s}"
        for cpu, wall, _, ctot, _ in cols:
            row += f"{cpu[p]:12.1f} ({100 * cpu[p] / max(ctot, 1e-12):4.1f}%) {wall[p]:10.1f}"
        lines.append(row)
    row = f"{'total':22s}"
    for cpu, wall, _, ctot, wtot in cols:
        row += f"{ctot:12.1f} (100%)  {wtot:10.1f}"
    lines.append(row)
    for c in COUNTS:
        lines.append(f"{c + ' /step':22s}" + "".join(f"{col[2][c]:{width}.2f}" for col in cols))
    return "\n".join(lines)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scene", nargs="?", default=str(Path(__file__).with_name("convergence.toml")))
    p.add_argument("--windows", nargs="+", type=float, default=[0.0, 300.0, 600.0, 3600.0],
                   help="window edges in s (the run ends at the last)")
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--off", nargs="+", default=[], choices=LEVERS, help="speed levers to switch off")
    p.add_argument("--save", help="store the fields at the snapshot times (npz) for --against")
    p.add_argument("--against", help="compare the fields at the snapshot times with a --save file")
    p.add_argument("-v", "--verbose", action="store_true")
    args = p.parse_args()
    switch_off(args.off)
    if args.verbose:
        import logging
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    sim, marks, total, summary = run(args.scene, args.overrides, args.windows, args.verbose)
    print(table(sim, marks, total, args.scene, args.overrides) + (f"\nlevers off: {' '.join(args.off)}" if args.off else ""))
    fields = {f"{name}@{t:g}": np.asarray(f[name]) for t, f in sim.captured.items() for name in ("xi", "zeta", "phi")}
    if args.save:
        np.savez(args.save, **fields)
    if args.against:
        ref = np.load(args.against)
        worst = 0.0
        for key in ref.files:
            if key in fields:
                d = np.abs(fields[key] - ref[key])
                rms = float(np.sqrt(np.sum(sim.mesh.cell_areas * d ** 2) / np.sum(sim.mesh.cell_areas)))
                worst = max(worst, rms)
                print(f"{key:12s} max |diff| {d.max():.3e}  rms {rms:.3e}")
        print(f"largest rms difference {worst:.3e} against the step tolerance {sim.scene.time.tolerance:g} "
              f"({'within' if worst <= sim.scene.time.tolerance else 'BEYOND'})")
    print(f"activation_time {summary.get('activation_time', float('nan')):.2f} s, "
          f"max_thickening {summary.get('max_thickening', float('nan')):.5f}, "
          f"burst_time {summary.get('burst_time', float('nan')):.3f} s")


if __name__ == "__main__":
    main()
