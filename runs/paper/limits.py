"""What the model cannot do (issue 18, item 5): the paper's claims no closure reaches, each with the
mechanism that prevents it, a bound, and the runs that show it.

    OMP_NUM_THREADS=1 python runs/paper/limits.py --workers 2 [--fig3B results/paper-fig3B]

Cost: 18 coarse runs (0.6 um, 533 cells, 0-1200 s, about 60 s of one core each) into
results/paper-limits/ (resumable), plus reading the Fig. 3B sweep if given. Prints the tables that
runs/paper/README.md quotes; tests/test_paper.py checks each bound on the cheap models.

1. Raft duration of ~10 s (soft) to ~100 s (stiff), read as the time rafts exist (max phi > phi_bar).
   Where rafts form at the burst (E >= 5 MPa), they form ~240 s before the activation peak and the mean xi
   keeps rising until then (the ligand pulse feeds the GPCR-rich domains): the raft interval that starts
   at the burst contains the activation time, so its length is at least t_activation - t_burst. Inside a
   domain whose MRP has reached zeta ~ 1 the GPCR fraction can fall no faster than its reaction allows,
   xi'/xi >= -(delta_xi + beta_xi_zeta zeta) = -0.0136 /s once the ligand has passed: halving xi takes at
   least ln 2 / 0.0136 = 51 s. Neither bound depends on a closure of the mechanics.
2. Later activation on stiffer membranes. The stiffer membrane separates more (w^2/G grows with E when
   w is proportional to E), MRP collects in the GPCR-rich domains, and the inhibition term of the mean,
   beta <xi zeta>, exceeds beta mean(xi) mean(zeta): GPCR peaks earlier. With w_zeta = 0 the MRP no longer
   gathers in the domains and the activation stops moving earlier with E; with w fixed (not proportional
   to E) the soft membrane is coupled as strongly as the stiff one.
3. Soft xi islands gone by 800 s: reported by figures.py from the Fig. 3B runs (area xi > 0.5 at 800 s).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

import fipy_rafts as fr

HERE = Path(__file__).resolve().parent
BASE = HERE / "base.toml"
#: the variants of the activation study: label -> overrides (w_zeta = 0; w fixed at the table values
#: scaled to E = 5 MPa, i.e. the base's w at E = 5 for every E)
VARIANTS = {
    "default": {},
    "w_zeta-0": {"parameters.coupling_zeta": '"0 MPa"'},
    "w-fixed": {"parameters.coupling_scaling": '"fixed"', "parameters.coupling_xi": '"1.3125 MPa"',
                "parameters.coupling_zeta": '"0.5625 MPa"'},
}
COARSE = {"cell_size": "0.6 um", "end": "1200 s", "seeds": (1, 2, 3), "moduli": ("2 MPa", "13 MPa")}


def decay_bound(scene, zeta: float = 1.0) -> dict:
    """The fastest reaction decay of xi in a domain with MRP fraction ``zeta`` (~1 in the cores) once the
    ligand has passed: rate delta_xi + beta_xi_zeta zeta and the least time to halve xi."""
    P = scene.parameters
    rate = P.decay_xi + P.inhibition_xi * zeta
    return {"rate": rate, "halving_time": math.log(2.0) / rate}


def feeding_bound(scene) -> dict:
    """The well-mixed kinetics of the scene: the spinodal entry of the mean xi (the burst) and the peak
    (activation); between them the mean keeps rising, so rafts formed at the burst exist at least
    t_activation - t_entry (mean xi: fipy_rafts.solve_well_mixed; spinodal: fipy_rafts.stability)."""
    from fipy_rafts.stability import fastest_mode

    end = 1800.0
    s = scene.replace(scene={"model": "well-mixed"}, ligand={"pattern": "uniform"}, time={"end": end})
    res = fr.solve_well_mixed(s, np.linspace(0.0, end, 1801), rtol=1e-8, atol=1e-11, mechanics="quasi-static")
    k = int(np.argmax(res.xi))
    law = fr.make_law(scene.viscosity)
    P, ic = scene.parameters, scene.initial
    unstable = [fastest_mode(P, x, z, xi0=ic.xi, zeta0=ic.zeta, viscosity=law.reference)[1] > 0
                for x, z in zip(res.xi[:k + 1], res.zeta[:k + 1])]
    entry = next((float(res.t[i]) for i, u in enumerate(unstable) if u), math.nan)
    i0 = int(np.searchsorted(res.t, entry)) if math.isfinite(entry) else k
    rising = bool(np.all(np.diff(res.xi[i0:k + 1]) >= 0))
    return {"entry": entry, "activation": float(res.t[k]), "feeding": float(res.t[k]) - entry, "rising": rising}


def study_text(variant: str) -> str:
    over = "".join(f"{k} = {v}\n" for k, v in VARIANTS[variant].items())
    moduli = ", ".join(f'"{m}"' for m in COARSE["moduli"])
    return (f'[study]\nname = "paper-limits-{variant}"\nbase = "{BASE.as_posix()}"\n'
            f'seeds = [{", ".join(map(str, COARSE["seeds"]))}]\nseed_keys = ["ligand.seed"]\n\n'
            f'[set]\nmesh.cell_size = "{COARSE["cell_size"]}"\ntime.end = "{COARSE["end"]}"\n'
            'output.snapshot_times = ["300 s", "400 s"]\noutput.figures = false\noutput.vtu = false\n'
            f'{over}\n[grid]\nparameters.young_modulus = [{moduli}]\n')


def correlation(folder: Path, row, t: float) -> float:
    """<xi zeta> / (mean xi mean zeta) of a run's snapshot at time t (area weights; NaN without it)."""
    for path in sorted((folder / row["folder"] / "snapshots").glob("t*.npz")):
        s = fr.read_snapshot(path)
        if abs(s["t"] - t) < 1e-6:
            a = s["cell_areas"] / s["cell_areas"].sum()
            xi, zeta = s["fields"]["xi"], s["fields"]["zeta"]
            return float(np.dot(a, xi * zeta) / (np.dot(a, xi) * np.dot(a, zeta)))
    return math.nan


def activation_study(output: Path, workers: int) -> list[list]:
    from fipy_rafts.statistics import mean_confidence_interval
    from fipy_rafts.study import load_study
    from fipy_rafts.sweep import read_summary, run_study

    table = []
    for variant in VARIANTS:
        folder = output / variant
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "study.toml").write_text(study_text(variant))
        run_study(load_study(folder / "study.toml"), folder / "sweep", workers=workers, figure=False)
        rows = [r for r in read_summary(folder / "sweep" / "summary.csv") if r.get("status") == "completed"]
        for E in sorted({r["parameters.young_modulus"] for r in rows}):
            sel = [r for r in rows if r["parameters.young_modulus"] == E]
            act = mean_confidence_interval([r["activation_time"] for r in sel])
            phi = mean_confidence_interval([r["max_phi_after_creep"] for r in sel])
            corr = np.nanmean([correlation(folder / "sweep", r, 400.0) for r in sel])
            table.append([variant, E, len(sel), act, phi, corr])
    return table


def duration_table(fig3B: Path) -> list[list]:
    from fipy_rafts.statistics import mean_confidence_interval
    from fipy_rafts.sweep import read_summary

    rows = [r for r in read_summary(fig3B / "summary.csv") if r.get("status") == "completed"]
    out = []
    for E in sorted({r["parameters.young_modulus"] for r in rows}):
        sel = [r for r in rows if r["parameters.young_modulus"] == E]

        def ci(key, sel=sel):
            return mean_confidence_interval([r[key] for r in sel])

        covered = [r for r in sel if math.isfinite(r["raft_first_time"]) and r["raft_first_time"] <= r["burst_time"] + 30]
        bound = [r["activation_time"] - r["raft_first_time"] for r in covered]
        out.append([E, len(sel), ci("burst_time"), ci("raft_first_time"), ci("activation_time"),
                    ci("raft_duration_longest"), len(covered),
                    mean_confidence_interval(bound) if bound else (math.nan, math.nan)])
    return out


def _pm(stat, fmt="{:.0f}"):
    m, h = stat
    if not math.isfinite(m):
        return "—"
    return fmt.format(m) + (f" ± {fmt.format(h)}" if math.isfinite(h) else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--output", default="results/paper-limits")
    ap.add_argument("--fig3B", help="the Fig. 3B sweep folder (durations against the bound)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    base = fr.load_scene(BASE)
    d, f = decay_bound(base), feeding_bound(base)
    print(f"decay bound: xi'/xi >= -{d['rate']:.4f} /s in a zeta ~ 1 domain: halving xi takes >= "
          f"{d['halving_time']:.0f} s")
    print(f"feeding bound (well-mixed): spinodal entry {f['entry']:.0f} s, activation {f['activation']:.0f} s, "
          f"mean xi rising in between: {f['rising']}; rafts formed at the burst last >= {f['feeding']:.0f} s")
    if args.fig3B:
        print("\nFig. 3B runs: rafts formed at the burst contain the activation time")
        print("| E [MPa] | seeds | burst [s] | rafts first [s] | activation [s] | longest raft interval [s] | "
              "seeds with rafts at the burst | their t_act − t_first [s] |\n|---|---|---|---|---|---|---|---|")
        for E, n, b, first, act, dur, covered, bound in duration_table(Path(args.fig3B)):
            print(f"| {E:g} | {n} | {_pm(b)} | {_pm(first)} | {_pm(act)} | {_pm(dur)} | {covered} | {_pm(bound)} |")
    print("\nActivation against E, coarse runs (0.6 um, 3 seeds):")
    print("| variant | E [MPa] | seeds | activation [s] | max φ | ⟨ξζ⟩/(ξ̄ζ̄) at 400 s |\n|---|---|---|---|---|---|")
    for variant, E, n, act, phi, corr in activation_study(Path(args.output), args.workers):
        print(f"| {variant} | {E:g} | {n} | {_pm(act)} | {_pm(phi, '{:.3f}')} | {corr:.2f} |")
    print(f"\n({time.perf_counter() - t0:.0f} s wall)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
