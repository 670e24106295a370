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
# # Pure Cahn–Hilliard on a square: energy decay, coarsening, first- against second-order steps
#
# **Physics.** One conserved field n with the double well f(n) = h n² (1 − n)² and gradient
# energy κ/2 |∇n|², no flux at the walls:
#
#     ∂n/∂t = ∇·(M ∇μ),     μ = f′(n) − κ ∇²n,     F[n] = ∫ f(n) + κ/2 |∇n|² dA.
#
# F can only decrease (dF/dt = −∫ M |∇μ|² dA ≤ 0) and ∫ n dA is conserved.  A mixture at
# n = 1/2 is inside the spinodal (f″ < 0): modes grow at up to s* = M f″²/(4κ), separate into
# n ≈ 0 and n ≈ 1 domains, and the domains then coarsen.  Once the interfaces are sharp,
# F ≈ σ × (interface length) with the line tension σ = √(2κh)/6, so ℓ(t) = σ|Ω|/F(t) is a domain
# size; diffusion-limited coarsening gives ℓ ∝ t^(1/3) (Lifshitz–Slyozov; Huse).
#
# The package's generic solver `CahnHilliard` is the species solver of the model with K_r ≡ 1,
# no reactions and no mechanics: a finite-volume (n, μ) pair, Eyre's convex split of f (the
# convex part implicit and Newton-linearised, the concave part extrapolated) and BDF1 or
# variable-step BDF2 in time.  This demo shows (1) the energy decay and the coarsening law with
# adaptive BDF2 steps, and (2) the accuracy of BDF1 against BDF2 at fixed steps, measured by
# self-convergence on a fixed mesh (differences of runs at Δt, Δt/2, Δt/4).
#
# **Cost.** About 25 s of CPU at the default size (5404 cells to t = 2000, then 2 × 420 fixed
# steps on 600 cells).
#
# **Run.** `OMP_NUM_THREADS=1 python runs/demos/cahn_hilliard.py`.  It prints tables and a check
# line, writes `results/demos/cahn_hilliard.png`, and exits with status 1 if the check fails.

# %%
# Parameters (non-dimensional)
MOBILITY = 1.0            # M
WELL_HEIGHT = 1.0         # h
GRADIENT = 2.0            # κ: interface width 2√(κ/(2h)) = 2, fastest wavelength 4π√(κ/h)/√2 ≈ 12.6
HALF_SIDE = 24.0          # the square [−24, 24]²
CELL_SIZE = 1.0
NOISE = 0.01              # n0 = 1/2 + NOISE × standard normal (seeded)
SEED = 1
TOLERANCE = 1e-3          # local error tolerance of the adaptive BDF2 run
REPORT_TIMES = (10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0)
FIT_FROM = 200.0          # fit ℓ ∝ t^a over REPORT_TIMES ≥ this
ORDER_HALF_SIDE = 8.0     # the fixed-step study: a smooth perturbation on a smaller square
ORDER_END = 30.0
ORDER_STEPS = (0.5, 0.25, 0.125)
CHECK_ORDER = 0.15        # allowed |observed − declared order| (BDF1 is pre-asymptotic here: 0.90)
FIGURE = "results/demos/cahn_hilliard.png"

# %%
import math
import sys
import time
from pathlib import Path

import numpy as np

from fipy_rafts import CahnHilliard, MeshSpec, build_mesh
from fipy_rafts.step_control import StepController

#: in Jupyter (no __file__) figures are shown as well as saved
IN_NOTEBOOK = "__file__" not in globals()

# %% [markdown]
# ## 1. Spinodal decomposition and coarsening (adaptive BDF2)
#
# `advance(t)` takes adaptive steps to exactly t under the solver's step controller (the project's
# `StepController`, here with the local error of n in the area-weighted rms norm).  `history` holds
# (t, F) after every step.

# %%
def coarsening(half_side, cell_size, noise, seed, tolerance, times):
    mesh = build_mesh(MeshSpec(shape="square", radius=half_side, cell_size=cell_size))
    n0 = 0.5 + noise * np.random.default_rng(seed).standard_normal(mesh.n_cells)
    ch = CahnHilliard(mesh, mobility=MOBILITY, well_height=WELL_HEIGHT, gradient_coefficient=GRADIENT, n0=n0,
                      time_scheme="bdf2")
    ch.attach(StepController(tolerance, 1e-8, np.inf, norm="rms", weights=ch.cell_areas, scheme="bdf2",
                             dt_initial=0.1))
    sigma = math.sqrt(2 * GRADIENT * WELL_HEIGHT) / 6
    area = float(mesh.cell_areas.sum())
    mass0 = ch.mass()
    rows = []
    cpu = time.process_time()
    steps = 0
    for t in times:
        steps += len(ch.advance(t))
        F = ch.free_energy()["total"]
        rows.append({"t": ch.time, "F": F, "length": sigma * area / F, "steps": steps,
                     "cpu": time.process_time() - cpu})
    energies = np.array([F for _, F in ch.history])
    return {"mesh": mesh, "solver": ch, "rows": rows, "largest_energy_rise": float(np.max(np.diff(energies))),
            "F0": float(energies[0]), "mass_change": abs(ch.mass() - mass0) / abs(mass0)}


# %% [markdown]
# ## 2. BDF1 against BDF2 at fixed steps (self-convergence)
#
# A smooth perturbation of n = 1/2 grows through the nonlinear regime to saturation within
# [0, 30].  Without an exact solution, the differences d₁ = |n_Δt − n_Δt/2| and
# d₂ = |n_Δt/2 − n_Δt/4| (max over cells, same mesh) estimate the time error; their ratio gives
# the observed order, log₂(d₁/d₂).

# %%
def fixed_steps(half_side, cell_size, end, dts, scheme):
    mesh = build_mesh(MeshSpec(shape="square", radius=half_side, cell_size=cell_size))
    x, y = mesh.cell_centers.T
    n0 = 0.5 + 0.05 * np.cos(np.pi * x / 10) * np.cos(np.pi * y / 20) + 0.03 * np.sin(np.pi * (x + y) / 20)
    fields = []
    cpu = time.process_time()
    for dt in dts:
        ch = CahnHilliard(mesh, mobility=MOBILITY, well_height=WELL_HEIGHT, gradient_coefficient=GRADIENT, n0=n0,
                          time_scheme=scheme, sweep_tolerance=1e-12)
        for _ in range(int(round(end / dt))):
            ch.step(dt)
        fields.append(np.array(ch.n.value))
    differences = [float(np.max(np.abs(fields[i] - fields[i + 1]))) for i in range(len(fields) - 1)]
    orders = [math.log2(differences[i] / differences[i + 1]) for i in range(len(differences) - 1)]
    return {"differences": differences, "orders": orders, "cells": mesh.n_cells, "cpu": time.process_time() - cpu,
            "range": (float(fields[-1].min()), float(fields[-1].max()))}


# %% [markdown]
# ## 3. Run everything and check

# %%
def main(*, half_side=HALF_SIDE, cell_size=CELL_SIZE, noise=NOISE, seed=SEED, tolerance=TOLERANCE,
         report_times=REPORT_TIMES, fit_from=FIT_FROM, order_half_side=ORDER_HALF_SIDE, order_end=ORDER_END,
         order_steps=ORDER_STEPS, check_order=CHECK_ORDER, figure=FIGURE):
    """Run the demo; returns the numbers and ``passed``."""
    c = coarsening(half_side, cell_size, noise, seed, tolerance, report_times)
    print(f"Spinodal decomposition of n = 1/2 on {c['mesh'].n_cells} cells, adaptive BDF2, tolerance {tolerance:g}")
    print(f"{'t':>8s} {'F':>10s} {'l = sigma|A|/F':>15s} {'steps':>6s} {'cpu [s]':>8s}")
    for r in c["rows"]:
        print(f"{r['t']:8.0f} {r['F']:10.4f} {r['length']:15.3f} {r['steps']:6d} {r['cpu']:8.1f}")
    late = [r for r in c["rows"] if r["t"] >= fit_from]
    exponent = float(np.polyfit(np.log([r["t"] for r in late]), np.log([r["length"] for r in late]), 1)[0])
    print(f"coarsening exponent (fit over t >= {fit_from:g}): {exponent:.3f} (theory 1/3; one seed and a few domains: "
          f"0.26-0.40 on squares of half side 12-24)")
    print(f"largest change of F over a step {c['largest_energy_rise']:.1e} (F0 = {c['F0']:.2f}); relative mass change "
          f"{c['mass_change']:.1e}")

    study = {s: fixed_steps(order_half_side, cell_size, order_end, order_steps, s) for s in ("bdf1", "bdf2")}
    print(f"\nFixed steps to t = {order_end:g} on {study['bdf1']['cells']} cells: max |n_dt - n_dt/2|")
    print(f"{'dt':>8s} {'BDF1':>10s} {'BDF2':>10s}")
    for i in range(len(order_steps) - 1):
        print(f"{order_steps[i]:8.4g} {study['bdf1']['differences'][i]:10.3e} {study['bdf2']['differences'][i]:10.3e}")
    print("observed orders: BDF1 " + ", ".join(f"{q:.2f}" for q in study["bdf1"]["orders"])
          + "; BDF2 " + ", ".join(f"{q:.2f}" for q in study["bdf2"]["orders"]))

    order_ok = all(abs(q - 1) <= check_order for q in study["bdf1"]["orders"]) and \
        all(abs(q - 2) <= check_order for q in study["bdf2"]["orders"])
    energy_ok = c["largest_energy_rise"] <= 1e-10 * abs(c["F0"]) and c["mass_change"] <= 1e-12
    passed = order_ok and energy_ok
    print(f"\nCHECK observed orders (declared 1 and 2, within {check_order:g}): {'ok' if order_ok else 'no'}; "
          f"energy non-increasing and mass conserved: {'ok' if energy_ok else 'no'}: {'PASS' if passed else 'FAIL'}")

    if figure:
        import matplotlib.pyplot as plt
        from matplotlib.tri import Triangulation
        mesh = c["mesh"]
        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), layout="constrained")
        tri = Triangulation(mesh.vertices[:, 0], mesh.vertices[:, 1], mesh.triangles)
        im = a.tripcolor(tri, facecolors=np.asarray(c["solver"].n.value), cmap="RdBu_r", vmin=0, vmax=1)
        a.set(aspect="equal", title=f"n at t = {c['rows'][-1]['t']:g}")
        fig.colorbar(im, ax=a)
        t = np.array([r["t"] for r in c["rows"]])
        b.loglog(t, [r["length"] for r in c["rows"]], "o-", label="l = sigma |A| / F")
        b.loglog(t[t >= fit_from], 1.05 * late[0]["length"] * (t[t >= fit_from] / fit_from) ** (1 / 3), "k--",
                 label="t^(1/3)")
        b.set(xlabel="t", ylabel="domain size l")
        b.legend(fontsize=8)
        Path(figure).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(figure, dpi=120, bbox_inches="tight")
        plt.show() if IN_NOTEBOOK else plt.close(fig)
    return {"rows": c["rows"], "exponent": exponent, "largest_energy_rise": c["largest_energy_rise"],
            "mass_change": c["mass_change"], "orders": {s: study[s]["orders"] for s in study},
            "differences": {s: study[s]["differences"] for s in study}, "passed": passed}


if __name__ == "__main__":
    results = main()
    if not results["passed"]:
        sys.exit(1)                  # a failed check is a non-zero exit status
