"""Benchmark of the staggered stepper on the reference scene.

Runs ``runs/convergence.toml`` (or SCENE) once per coupling method and prints wall and CPU time,
steps (accepted / rejected / cut by the growth limit), sweeps per step, mechanics Newton iterations
per sweep, and the share of wall time in the species, the mechanics, observables and output.

Cost: the full 1-hour reference scene, once per method (about a minute each at 2946 cells, a few
minutes at the resolved 0.15 µm mesh).

    OMP_NUM_THREADS=1 python runs/bench_stepper.py --methods anderson                  # the scene as it is
    OMP_NUM_THREADS=1 python runs/bench_stepper.py --methods anderson --set mesh.cell_size=0.25
    OMP_NUM_THREADS=1 python runs/bench_stepper.py --end 600 --methods gauss-seidel anderson

The numbers of the code before the fast species assembly, BDF2 and the modified mechanics Newton
come from the same script at that commit (``git worktree add ../before fd1edeb``, then run it
there with ``--methods anderson``).
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
import matplotlib  # noqa: E402

matplotlib.use("Agg")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fipy_rafts.output import RunDirectory  # noqa: E402
from fipy_rafts.scene import load_scene  # noqa: E402
from fipy_rafts.simulation import RunStopped, Simulation  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scene", nargs="?", default=str(Path(__file__).with_name("convergence.toml")))
    p.add_argument("--end", type=float, help="end time in s (default: the scene's)")
    p.add_argument("--methods", nargs="+", default=["gauss-seidel", "aitken", "anderson", "anderson-reuse"])
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("-v", "--verbose", action="store_true", help="progress lines of each run")
    args = p.parse_args()
    if args.verbose:
        import logging
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    rows = []
    for method in args.methods:
        overrides = list(args.overrides) + [f"solver.coupling='{method}'", "output.figures=false",
                                            "output.vtu=false"]
        if args.end:
            kept = [t for t in load_scene(args.scene).output.snapshot_times if t <= args.end]
            overrides += [f"time.end={args.end}", f"output.snapshot_times={kept}"]
        scene = load_scene(args.scene, overrides)
        with tempfile.TemporaryDirectory() as tmp:
            sim = Simulation(scene, RunDirectory(tmp))
            t0 = time.perf_counter()
            c0 = time.process_time()
            status = "ok"
            try:
                from fipy_rafts.mesh import build_mesh
                sim.mesh = build_mesh(scene.mesh_spec())
                sim.run.write_provenance(scene.to_toml(), mesh_quality=sim.mesh.quality())
                sim.initialise()
                sim.evolve()
                summary = sim.finish()
            except RunStopped as exc:
                status = f"stopped: {exc}"[:60]
                summary = {}
            wall = time.perf_counter() - t0
            cpu = time.process_time() - c0
            newton = 0
            if (Path(tmp) / "timeseries.csv").is_file():
                from fipy_rafts.output import read_timeseries
                newton = float(read_timeseries(Path(tmp) / "timeseries.csv")["mechanics_iterations"].sum())
        tm = sim.timing
        st = sim.stepper.timing if sim.stepper else {"species": 0.0, "mechanics": 0.0}
        rows.append((method, sim.mesh.n_cells, wall, cpu, sim.accepted, sim.rejected, sim.limited_steps,
                     sim.sweeps_total / max(sim.accepted, 1), newton / max(sim.sweeps_total, 1),
                     100 * st["species"] / wall,
                     100 * st["mechanics"] / wall, 100 * tm["observe"] / wall, 100 * tm["write"] / wall,
                     summary.get("activation_time", float("nan")), summary.get("max_phi", float("nan")), status))
    print(f"\nscene {args.scene}, end {scene.time.end:g} s")
    print(f"{'coupling':14s} {'cells':>6s} {'wall[s]':>8s} {'cpu[s]':>7s} {'steps':>6s} {'rej':>5s} {'limited':>7s} "
          f"{'sweeps/step':>11s} {'newton/sweep':>12s} {'spec%':>6s} {'mech%':>6s} {'obs%':>5s} {'out%':>5s} "
          f"{'t_act[s]':>9s} {'max phi':>8s}  status")
    for r in rows:
        print(f"{r[0]:14s} {r[1]:6d} {r[2]:8.1f} {r[3]:7.1f} {r[4]:6d} {r[5]:5d} {r[6]:7d} {r[7]:11.2f} {r[8]:12.2f} "
              f"{r[9]:6.1f} {r[10]:6.1f} {r[11]:5.1f} {r[12]:5.1f} {r[13]:9.1f} {r[14]:8.3f}  {r[15]}")
    print("limited: steps cut by the growth-rate limit (time.growth_limit); spec/mech/obs/out: share of wall time")


if __name__ == "__main__":
    main()
