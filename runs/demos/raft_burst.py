# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # The raft burst: why large steps hide it, and what the growth limit does
#
# **Physics.** Ligand binding raises ξ slowly (by about 1e-3 per second here), and diffusion keeps
# it nearly uniform.  Once mean ξ crosses the spinodal edge ξ_s of the coupled model
# (where the fastest growth rate s_max(ξ) of the dispersion relation turns positive), the small
# non-uniformities left by the ligand spots grow like exp(∫ s_max dt), with s_max rising from 0 to
# ~10³ /s within ~0.08 in ξ: a burst of phase separation that forms the GPCR-rich, thick rafts in
# milliseconds.
#
# **Numerics.** The adaptive step is chosen by the local error estimate, which sees the fields,
# not the amplitude-1e-5 modes about to explode; so the step stays large (seconds) through the
# spinodal entry.  An implicit step with s Δt ≫ 1 damps such a mode (backward Euler multiplies it
# by 1/(1 − sΔt) per step, less than 1 in magnitude once sΔt > 2, instead of e^(sΔt)), and the
# burst comes late, by as much as the step lets it.
# `time.growth_limit = c` (`fipy_rafts.stability.GrowthRateLimit`) caps the step at
# Δt ≤ c / s_max, with s_max from the dispersion relation of every cell still in the linear
# regime.  It costs a few hundred small steps around the entry and none after the rafts form.
#
# This demo runs the demo scene on a small disk through the spinodal entry with the limit at 0.5
# and switched off, and stops each run at its burst (spread of ξ over the cells > 0.2).  Measured
# (full mechanics): the burst at 198.06 s with the limit 0.5, at 197.53 s with 0.25, and at
# 252.16 s without it, against the entry at 191.62 s.
# The independent number is the entry time: the time at which the **well-mixed ODE** (the 0D
# model, no mesh) reaches the spinodal edge ξ_s of the **dispersion relation**.
#
# **Cost.** About 9 s of CPU at the default size (302 cells, two runs to t ≈ 200 and 250 s).
#
# **Run.** `OMP_NUM_THREADS=1 python runs/demos/raft_burst.py`.  It prints a table and a check line,
# writes `results/demos/raft_burst.png`, and exits with status 1 if the check fails.

# %%
# Parameters (internal units: µm, s, MPa)
BASE_SCENE = "demo.toml"      # in runs/: ligand at six spots, Q_L/Q = 0.6, Gamma k = 2, θ = 200 s
RADIUS = 2.5                  # µm: about one fastest wavelength at the entry (2.7 µm)
CELL_SIZE = 0.4               # µm
MECHANICS = "auto"            # solver.mechanics; "local-linear" (φ = 1 + W/(4G)) is 3x cheaper
SCHEME = "bdf2"
TOLERANCE = 1e-3
DT_MAX = 5.0                  # s: accurate well-mixed kinetics before the burst
GROWTH_LIMITS = (0.5, 0.0)   # main(growth_limits=(0.5, 0.25, 0.0)) adds the halved limit (+5 s)
END = 300.0                   # s: a run without a burst by then reports none
BURST_SPREAD = 0.2            # the burst: max ξ − min ξ above this
CHECK_DELAY = 15.0            # s: the limited burst must come within this after the entry ...
CHECK_LATE = 30.0             # s: ... and the unlimited one at least this later than the limited one
FIGURE = "results/demos/raft_burst.png"

# %%
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from fipy_rafts import Simulation, load_scene, solve_well_mixed
from fipy_rafts.stability import GrowthRateLimit, fastest_mode

#: the runs/ folder (as a script: beside this file; in Jupyter: the parent of the working folder runs/demos)
RUNS = Path(__file__).resolve().parents[1] if "__file__" in globals() else Path.cwd().resolve().parent
#: in Jupyter (no __file__) figures are shown as well as saved
IN_NOTEBOOK = "__file__" not in globals()

# %% [markdown]
# ## 1. The entry time, without a mesh
#
# The 0D model with a uniform source gives mean ξ(t) and ζ(t); the spinodal edge ξ_s is the root
# of s_max(ξ, ζ) = 0 (with the Kelvin–Voigt viscosity), found by bisection.

# %%
def spinodal_entry(scene, end):
    zero_d = solve_well_mixed(scene.replace(scene={"model": "well-mixed"}, ligand={"pattern": "uniform"},
                                            time={"end": end}))
    P, ic = scene.parameters, scene.initial

    def s_max(xi, zeta):
        return fastest_mode(P, xi, zeta, xi0=ic.xi, zeta0=ic.zeta, viscosity=scene.viscosity.eta0)[1]

    rising = np.flatnonzero(np.diff(zero_d.xi) > 0)
    t, xi, zeta = zero_d.t[rising], zero_d.xi[rising], zero_d.zeta[rising]
    zeta_guess = float(np.interp(0.5 * (ic.xi + xi.max()), xi, zeta))
    xi_s = brentq(lambda x: s_max(x, zeta_guess), ic.xi, float(xi.max()), xtol=1e-7)
    zeta_s = float(np.interp(xi_s, xi, zeta))                      # one refinement with ζ at the edge
    xi_s = brentq(lambda x: s_max(x, zeta_s), ic.xi, float(xi.max()), xtol=1e-7)
    return {"xi_s": xi_s, "t_entry": float(np.interp(xi_s, xi, t)), "zero_d": zero_d, "s_max": s_max}


# %% [markdown]
# ## 2. Spatial runs up to the burst
#
# The run is driven step by step (`Simulation.step/observe/write`), so it can stop at the burst.
# A separate `GrowthRateLimit` (factor 1) reports s_max Δt of every accepted step, also for the
# run without the limit; the table counts the steps with s_max Δt > 1 (a growing mode not
# resolved).  With the limit there is one: the step that crosses the edge was chosen while the
# state was still stable, and the limit acts from the next step on.

# %%
def run_to_burst(scene, limit, burst_spread):
    scene = scene.replace(time={"growth_limit": limit})
    sim = Simulation(scene, None)
    sim.initialise()
    P, ic = scene.parameters, scene.initial
    probe = GrowthRateLimit(P, xi0=ic.xi, zeta0=ic.zeta, viscosity=scene.viscosity.eta0, factor=1.0,
                            centers=sim.mesh.cell_centers)
    rows, burst = [], None
    cpu = time.process_time()
    while not sim.done:
        info = sim.step()
        row = sim.observe(sim.dt_prev, info)
        sim.write()
        f = sim.stepper.species_fields()
        s = probe.max_rate(f["xi"], f["zeta"], sim.species.gradient_norm())
        rows.append((sim.t, row["xi_mean"], row["xi_max"] - row["xi_min"], sim.dt_prev, s * sim.dt_prev))
        if row["xi_max"] - row["xi_min"] > burst_spread:
            burst = (sim.t, row["xi_mean"])
            break
    return {"limit": limit, "burst_time": burst[0] if burst else None, "burst_xi": burst[1] if burst else None,
            "steps": sim.accepted, "rejected": sim.rejected, "limited": sim.limited_steps, "rows": np.array(rows),
            "cpu": time.process_time() - cpu, "cells": sim.mesh.n_cells}


# %% [markdown]
# ## 3. Run everything and check

# %%
def main(*, radius=RADIUS, cell_size=CELL_SIZE, mechanics=MECHANICS, scheme=SCHEME, tolerance=TOLERANCE,
         dt_max=DT_MAX, growth_limits=GROWTH_LIMITS, end=END, burst_spread=BURST_SPREAD, check_delay=CHECK_DELAY,
         check_late=CHECK_LATE, figure=FIGURE):
    """Run the demo; returns the numbers and ``passed``."""
    scene = load_scene(RUNS / BASE_SCENE).replace(
        mesh={"radius": radius, "cell_size": cell_size},
        time={"end": end, "scheme": scheme, "tolerance": tolerance, "dt_max": dt_max},
        solver={"mechanics": mechanics}, output={"figures": False, "vtu": False, "snapshot_times": []})
    entry = spinodal_entry(scene, end)
    print(f"spinodal edge of the dispersion relation xi_s = {entry['xi_s']:.4f}; the well-mixed ODE reaches it at "
          f"t = {entry['t_entry']:.2f} s")
    runs = [run_to_burst(scene, limit, burst_spread) for limit in growth_limits]
    print(f"\n{runs[0]['cells']} cells, {scheme}, tolerance {tolerance:g}, dt_max {dt_max:g} s, mechanics {mechanics}")
    print(f"{'growth limit':>12s} {'burst at [s]':>13s} {'after entry':>12s} {'mean xi':>8s} {'steps':>6s} "
          f"{'limited':>8s} {'rejected':>9s} {'s_max dt > 1':>13s} {'cpu [s]':>8s}")
    for r in runs:
        r["unresolved_steps"] = int(np.sum(r["rows"][:, 4] > 1.0))
        r["delay"] = None if r["burst_time"] is None else r["burst_time"] - entry["t_entry"]
        when = "none" if r["burst_time"] is None else f"{r['burst_time']:.2f}"
        delay = "-" if r["delay"] is None else f"{r['delay']:+.2f}"
        xi = "-" if r["burst_xi"] is None else f"{r['burst_xi']:.4f}"
        print(f"{r['limit']:12g} {when:>13s} {delay:>12s} {xi:>8s} {r['steps']:6d} {r['limited']:8d} "
              f"{r['rejected']:9d} {r['unresolved_steps']:13d} {r['cpu']:8.1f}")

    limited = [r for r in runs if r["limit"] > 0]
    free = [r for r in runs if r["limit"] == 0]
    first = limited[0]
    ok_limited = first["delay"] is not None and 0.0 <= first["delay"] <= check_delay
    ok_free = all(r["burst_time"] is None or r["burst_time"] - first["burst_time"] >= check_late for r in free) \
        if first["burst_time"] is not None else False
    passed = ok_limited and ok_free
    late = ", ".join("no burst by the end" if r["burst_time"] is None else f"{r['burst_time'] - first['burst_time']:.1f} s later"
                     for r in free) if first["burst_time"] is not None else "-"
    print(f"\nCHECK with growth limit {first['limit']:g} the burst comes {first['delay'] if first['delay'] is not None else float('nan'):.2f} s "
          f"after the entry of the well-mixed ODE into the spinodal (0 <= . <= {check_delay:g} s); without the limit "
          f"it comes {late} (>= {check_late:g} s): {'PASS' if passed else 'FAIL'}")

    if figure:
        import matplotlib.pyplot as plt
        fig, (a, b) = plt.subplots(2, 1, figsize=(6, 5), sharex=True)
        a.plot(entry["zero_d"].t, entry["zero_d"].xi, "k-", lw=1, label="well-mixed ODE")
        a.axhline(entry["xi_s"], color="grey", ls=":", label="spinodal edge")
        for r in runs:
            rows = r["rows"]
            a.plot(rows[:, 0], rows[:, 1], ".-", ms=3, label=f"mean xi, limit {r['limit']:g}")
            b.semilogy(rows[:, 0], rows[:, 3], ".-", ms=3, label=f"dt, limit {r['limit']:g}")
        a.set(ylabel="mean xi", xlim=(100, end), ylim=(0.1, 0.3))
        a.legend(fontsize=7)
        b.set(xlabel="t [s]", ylabel="dt [s]")
        b.legend(fontsize=7)
        Path(figure).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(figure, dpi=120, bbox_inches="tight")
        plt.show() if IN_NOTEBOOK else plt.close(fig)
    return {"xi_s": entry["xi_s"], "t_entry": entry["t_entry"],
            "runs": [{k: v for k, v in r.items() if k != "rows"} for r in runs], "passed": passed}


if __name__ == "__main__":
    results = main()
    if not results["passed"]:
        sys.exit(1)                  # a failed check is a non-zero exit status
