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
# # Linear stability: the dispersion relation against the growth of one mode
#
# **Physics.** Perturb a uniform state (ξ, ζ) by δn exp(s t + i k·x).  The membrane answers a
# slow, long-wave composition change locally: δφ ≈ Σ_j w_j δn_j / (4G) (the P-wave-like modulus
# 4G of the linearised incompressible sheet).  The chemical potentials then change by
# δμ_i = Σ_j (A_ij + γ k² δ_ij) δn_j with A = diag f''(n_i) − w wᵀ/(4G): the coupling is a
# *negative* diffusivity that only the gradient energy γ stops.  The flux ∇·(L ∇(K_r μ)) adds
# the remodelling term μ⁰_i K_r′ (δξ + δζ), because K_r depends on the fractions and the base
# chemical potential μ⁰ is not zero.  So s is an eigenvalue of
#
#     M(k) = −k² L [ K_r (A + γ k² I) + μ⁰ K_r′ 1ᵀ ].
#
# `fipy-rafts analyze` tabulates the largest root over k (`fipy_rafts.stability`), and the
# adaptive stepper uses it to limit its steps.  This demo (1) evaluates M(k) by hand against the
# package's `growth_rate`, (2) measures the growth of one Bessel mode J0(k r) in the
# finite-volume species solver and compares it with s(k), (3) shows why the "literal" parameter
# set is ill-posed: its fastest wavelength is nanometres, far below any mesh.
#
# **Cost.** About 5 s of CPU at the default size (one mode, 40 steps on 953 cells).
#
# **Run.** `OMP_NUM_THREADS=1 python runs/demos/linear_stability.py`.  It prints tables and a check
# line, writes `results/demos/linear_stability.png`, and exits with status 1 if the check fails.

# %%
# Parameters (internal units: µm, s, MPa)
BASE_XI, BASE_ZETA = 0.3, 0.01    # the uniform state, inside the spinodal of ξ (0.21 < ξ < 0.79)
DISK_RADIUS = 0.9                 # µm
BESSEL_ROOT = 3.831705970207512   # first zero of J1: J0(k r) has no flux at r = R for k = root/R
                                  # (k = 4.26 /µm, near the fastest k* = 4.43 /µm of the base state)
CELL_SIZE = 0.08                  # µm (18 cells per wavelength of the mode)
AMPLITUDE = 1e-6                  # initial amplitude of the mode (linear regime)
STEPS = 40                        # time steps of 0.02 growth times (BDF2)
CHECK_TOLERANCE = 0.02            # allowed relative difference of measured and predicted growth rate
FIGURE = "results/demos/linear_stability.png"

# %%
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
from scipy.special import jv

from fipy_rafts import MeshSpec, analyze_scene, build_mesh, growth_rate, load_scene
from fipy_rafts.bdf import bdf_step
from fipy_rafts.species import SpeciesSolver
from fipy_rafts.stability import fastest_mode

#: the runs/ folder (as a script: beside this file; in Jupyter: the parent of the working folder runs/demos)
RUNS = Path(__file__).resolve().parents[1] if "__file__" in globals() else Path.cwd().resolve().parent
#: in Jupyter (no __file__) figures are shown as well as saved
IN_NOTEBOOK = "__file__" not in globals()

# %% [markdown]
# ## 1. The growth matrix by hand
#
# The parameters are those of the demo scene (`runs/demo.toml`: E = 5 MPa, couplings at a
# 10 MPa reference) with the outer pressure set to zero, so that the base state is the
# undeformed membrane (φ⁰ = 1) and the mechanics is the plain local response δφ = W/(4G).
# The reference fractions of W and K_r are the base state itself: W⁰ = 0, K_r = 1, but
# K_r′ = −(r − 1)/(1 + (r − 1)(ξ + ζ)) ≠ 0.

# %%
def hand_growth_rate(P, xi, zeta, k):
    """Largest real eigenvalue of M(k) (above), written out for this demo (K_r = 1 at the base)."""
    n = np.array([xi, zeta])
    w = np.array(P.couplings)
    L = np.array([P.mobility_xi, P.mobility_zeta])
    eps, gam, G = P.epsilon, P.gamma, P.shear_modulus
    curvature = (1 - 6 * n + 6 * n ** 2) / (2 * eps)            # f''
    mu0 = n * (1 - n) * (1 - 2 * n) / (2 * eps)                  # f' (φ⁰ = 1)
    dkr = -(P.density_ratio - 1) / (1 + (P.density_ratio - 1) * (xi + zeta))
    A = np.diag(curvature) - np.outer(w, w) / (4 * G)
    out = []
    for kk in np.atleast_1d(k):
        M = -kk ** 2 * L[:, None] * (A + gam * kk ** 2 * np.eye(2) + np.outer(mu0 * dkr, [1.0, 1.0]))
        values, vectors = np.linalg.eig(M)
        i = int(np.argmax(values.real))
        out.append((values[i].real, vectors[:, i].real))
    return out


# %% [markdown]
# ## 2. One mode in the finite-volume species solver
#
# Start from (ξ, ζ) = base + ε v J0(k r), v the eigenvector of the fastest eigenvalue at k, and
# let it grow with the local mechanics φ = 1 + W/(4G) (two coupling iterations per step).  The
# amplitude is the projection of the fields on the mode; its growth rate is measured over the
# last three quarters of the steps (the first steps shed the other, decaying eigenvector).

# %%
def measured_growth(P, base, k, radius, cell_size, amplitude, steps):
    s_hand, v = hand_growth_rate(P, *base, k)[0]
    mesh = build_mesh(MeshSpec(radius=radius, cell_size=cell_size))
    mode = jv(0, k * np.hypot(*mesh.cell_centers.T))
    areas = mesh.cell_areas
    solver = SpeciesSolver(mesh, P, xi0=base[0] + amplitude * v[0] * mode, zeta0=base[1] + amplitude * v[1] * mode,
                           reference=base, reactions=False)

    def projection():
        d = np.stack([np.asarray(solver.xi.value) - base[0], np.asarray(solver.zeta.value) - base[1]])
        return float(v @ (d @ (areas * mode)) / (areas @ mode ** 2))

    dt = 0.02 / s_hand
    amplitudes = [projection()]
    for i in range(steps):
        step = bdf_step(1, dt) if i == 0 else bdf_step(2, dt, dt)
        for _ in range(2):
            phi = 1.0 + solver.thickening_source() / (4 * P.shear_modulus)
            solver.solve_step(dt, 0.0, phi, bdf=step)
        solver.accept()
        amplitudes.append(projection())
    first = steps // 4
    rate = math.log(amplitudes[-1] / amplitudes[first]) / (dt * (steps - first))
    return {"cells": mesh.n_cells, "dt": dt, "rate": rate, "amplitudes": np.array(amplitudes),
            "growth": amplitudes[-1] / amplitudes[0]}


# %% [markdown]
# ## 3. The two parameter sets
#
# `analyze_scene` scans uniform states; the fastest wavelength is compared with the mesh.  With
# the "consistent" set (ε = 0.05 MPa⁻¹, γ = 0.1 MPa·µm²) the rest state ξ = 0.1 is stable and the
# spinodal patterns are about a micrometre long.  Reading the paper's table in Pa ("literal":
# ε = 0.05 Pa⁻¹, γ = 0.1 Pa·µm²) makes the well and the gradient energy a million times weaker
# than the coupling: the rest state is unstable, s grows like k² up to k ~ 10³ /µm, and every mode
# a mesh can carry grows — the pattern, and any result, would be set by the mesh.

# %%
def parameter_sets():
    rows = {}
    for name in ("demo", "literal"):
        scene = load_scene(RUNS / f"{name}.toml")
        report = analyze_scene(scene)
        P = scene.parameters
        kstar, sstar = fastest_mode(P, scene.initial.xi, scene.initial.zeta, xi0=scene.initial.xi,
                                    zeta0=scene.initial.zeta, viscosity=scene.viscosity.eta0)
        k_mesh = math.pi / scene.mesh.cell_size                    # the shortest wave of the mesh
        s_mesh = float(growth_rate(P, scene.initial.xi, scene.initial.zeta, [k_mesh], xi0=scene.initial.xi,
                                   zeta0=scene.initial.zeta, viscosity=scene.viscosity.eta0)[0])
        rows[name] = {"set": P.set, "rest_stable": report["rest"]["stable"], "unstable_range": report["unstable_xi_range"],
                      "fastest_wavelength_rest": 2 * math.pi / kstar if sstar > 0 else None,
                      "growth_rate_rest": sstar, "cell_size": scene.mesh.cell_size, "rate_at_mesh_scale": s_mesh}
    return rows


# %% [markdown]
# ## 4. Run everything and check

# %%
def main(*, base=(BASE_XI, BASE_ZETA), radius=DISK_RADIUS, cell_size=CELL_SIZE, amplitude=AMPLITUDE, steps=STEPS,
         check_tolerance=CHECK_TOLERANCE, figure=FIGURE):
    """Run the demo; returns the numbers and ``passed``."""
    scene = load_scene(RUNS / "demo.toml")
    P = dataclasses.replace(scene.parameters, outer_pressure=0.0)
    k = BESSEL_ROOT / radius
    ks = np.array([1.0, 3.0, k, 7.0, 10.0])
    package = growth_rate(P, *base, ks, xi0=base[0], zeta0=base[1])
    without = growth_rate(P, *base, [k], xi0=base[0], zeta0=base[1], morphotaxis=False)[0]
    hand = np.array([s for s, _ in hand_growth_rate(P, *base, ks)])
    print(f"growth rate s(k) at (xi, zeta) = {base}, E = {P.young_modulus:g} MPa, w = {P.couplings[0]:.4g}, "
          f"{P.couplings[1]:.4g} MPa")
    print(f"{'k [1/um]':>9s} {'package [1/s]':>14s} {'by hand [1/s]':>14s}")
    for kk, a, b in zip(ks, package, hand):
        print(f"{kk:9.3f} {a:14.6f} {b:14.6f}")
    agreement = float(np.max(np.abs(package - hand) / np.abs(hand)))
    s_pred = float(package[2])

    m = measured_growth(P, base, k, radius, cell_size, amplitude, steps)
    rel = m["rate"] / s_pred - 1.0
    print(f"\nmode J0(k r), k = {k:.4f} /um on a disk of {m['cells']} cells, dt = {m['dt']:.3g} s: amplitude x "
          f"{m['growth']:.1f}")
    print(f"  measured growth rate {m['rate']:.3f} /s; dispersion relation {s_pred:.3f} /s "
          f"(without the grad K_r flux: {without:.3f} /s)")

    sets = parameter_sets()
    print(f"\n{'scene':>8s} {'set':>11s} {'rest':>9s} {'fastest wavelength':>19s} {'growth [1/s]':>13s} "
          f"{'cell [um]':>9s} {'s at mesh scale':>16s}")
    for name, r in sets.items():
        wl = "-" if r["fastest_wavelength_rest"] is None else f"{r['fastest_wavelength_rest'] * 1e3:.3g} nm"
        print(f"{name:>8s} {r['set']:>11s} {'stable' if r['rest_stable'] else 'UNSTABLE':>9s} {wl:>19s} "
              f"{max(r['growth_rate_rest'], 0):13.3g} {r['cell_size']:9.3g} {r['rate_at_mesh_scale']:16.3g}")

    passed = abs(rel) <= check_tolerance and agreement <= 1e-10
    print(f"\nCHECK growth of one mode: measured {m['rate']:.3f} /s against s(k) = {s_pred:.3f} /s, relative "
          f"difference {rel:+.4f} (|.| <= {check_tolerance:g}); package relation against the hand matrix: "
          f"{agreement:.1e}: {'PASS' if passed else 'FAIL'}")

    if figure:
        import matplotlib.pyplot as plt
        kk = np.logspace(-0.5, 1.6, 300)
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot(kk, growth_rate(P, *base, kk, xi0=base[0], zeta0=base[1]), "k-", label="s(k), full flux")
        ax.plot(kk, growth_rate(P, *base, kk, xi0=base[0], zeta0=base[1], morphotaxis=False), "k--",
                lw=1, label="without the grad K_r flux")
        ax.plot([k], [m["rate"]], "ro", label="measured (one FV mode)")
        ax.axhline(0, color="grey", lw=0.5)
        ax.set(xscale="log", xlabel="k [1/um]", ylabel="s [1/s]", ylim=(-0.5 * s_pred, 1.3 * s_pred))
        ax.legend(fontsize=8)
        Path(figure).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(figure, dpi=120, bbox_inches="tight")
        plt.show() if IN_NOTEBOOK else plt.close(fig)
    return {"predicted": s_pred, "without_remodelling_flux": float(without), "measured": m["rate"],
            "relative_difference": rel, "hand_agreement": agreement, "sets": sets, "passed": passed}


if __name__ == "__main__":
    results = main()
    if not results["passed"]:
        sys.exit(1)                  # a failed check is a non-zero exit status
