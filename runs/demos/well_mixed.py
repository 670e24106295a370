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
# # Well-mixed kinetics: the spatial model against its ODE
#
# **Physics.** Start from a uniform state (ξ = ξ⁰, ζ = ζ⁰, u = 0) and bind the ligand uniformly,
# α_ξ(t) = k_b (Q_L/Q) g(t) with the Gamma density g(t) = t^(k−1) e^(−t/θ) / (Γ(k) θ^k).  Every
# gradient then stays zero, the Cahn–Hilliard fluxes vanish and the two species obey the
# Lotka–Volterra ODEs
#
#     dξ/dt = ξ (α_ξ(t) − δ_ξ − β_ξζ ζ),      dζ/dt = ζ (−δ_ζ + β_ζξ ξ),
#
# while the membrane stretches homogeneously.  The *GPCR activation time* is the time of the
# peak of mean ξ.  This demo runs the full spatial model (species + Kelvin–Voigt mechanics) on a
# disk so small that no pattern can grow, and compares its activation time with the ODE written
# out by hand below (scipy's `solve_ivp`, the kernel from `scipy.stats`), not with the package's
# own 0D model (which is shown too).
#
# **Cost.** About 7 s of CPU on one core at the default size (two spatial runs of one hour of
# simulated time, 58 cells); the test runs a shorter window.
#
# **Run.** `OMP_NUM_THREADS=1 python runs/demos/well_mixed.py` (or open it in Jupyter with
# jupytext: `pip install .[demos]`).  It prints a table and a check line, writes
# `results/demos/well_mixed.png`, and exits with status 1 if the check fails.

# %%
# Parameters (internal units: µm, s, MPa)
BASE_SCENE = "well-mixed.toml"        # in runs/: the 0D calibration scene: Q_L/Q = 0.6, Gamma k = 2, θ = 200 s
RADIUS = 0.2                          # µm: smaller than any unstable wavelength (≥ 1.2 µm)
CELL_SIZE = 0.08                      # µm
END = 3600.0                          # s
DT_MAX = (20.0, 10.0)                 # s: step caps of the spatial runs (BDF2, adaptive)
TOLERANCE = 1e-4                      # local error tolerance of the adaptive step
MECHANICS = "auto"                    # solver.mechanics; "local-linear" (φ = 1 + W/(4G)) skips the Newton solves
CHECK_TOLERANCE = 0.25                # s: allowed |activation time (PDE) − activation time (ODE)|
FIGURE = "results/demos/well_mixed.png"

# %%
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats
from scipy.integrate import quad, solve_ivp
from scipy.optimize import minimize_scalar

from fipy_rafts import load_scene, solve_well_mixed
from fipy_rafts.ligand import GammaKernel
from fipy_rafts.observables import peak_time
from fipy_rafts.simulation import Simulation

#: the runs/ folder (as a script: beside this file; in Jupyter: the parent of the working folder runs/demos)
RUNS = Path(__file__).resolve().parents[1] if "__file__" in globals() else Path.cwd().resolve().parent
#: in Jupyter (no __file__) figures are shown as well as saved
IN_NOTEBOOK = "__file__" not in globals()

# %% [markdown]
# ## 1. The ligand kernel
#
# The package's `GammaKernel` against scipy's Gamma density: same values, unit integral, peak at
# (k − 1) θ.  The source peaks at 200 s, long before ξ does: ξ integrates the source.

# %%
def check_kernel(shape, scale):
    """Max |g − scipy's pdf| on [0, 3600 s], ∫ g dt and the peak time of g."""
    kernel = GammaKernel(shape=shape, scale=scale)
    t = np.linspace(0.0, 3600.0, 3601)
    difference = float(np.max(np.abs(kernel(t) - stats.gamma.pdf(t, a=shape, scale=scale))))
    integral = quad(kernel, 0.0, np.inf, limit=200)[0]
    return {"max_difference": difference, "integral": integral, "peak_time": kernel.peak_time}


# %% [markdown]
# ## 2. The ODE by hand
#
# Parameters are read from the scene (so both sides use the same numbers); the equations and the
# kernel are written here.  The activation time is the exact maximum of the dense solution.

# %%
def ode_activation(scene, end):
    P, lig, ic = scene.parameters, scene.ligand, scene.initial

    def alpha(t):
        return P.binding_rate * lig.amount_ratio * stats.gamma.pdf(t, a=lig.kernel_shape, scale=lig.kernel_scale)

    def rhs(t, y):
        xi, zeta = y
        return [xi * (alpha(t) - P.decay_xi - P.inhibition_xi * zeta),
                zeta * (-P.decay_zeta + P.activation_zeta * xi)]

    sol = solve_ivp(rhs, (0.0, end), [ic.xi, ic.zeta], method="DOP853", rtol=1e-11, atol=1e-14,
                    dense_output=True)
    t = np.linspace(0.0, end, 2001)
    k = int(np.argmax(sol.sol(t)[0]))
    best = minimize_scalar(lambda s: -sol.sol(s)[0], bounds=(t[max(k - 1, 0)], t[min(k + 1, len(t) - 1)]),
                           method="bounded", options={"xatol": 1e-6})
    return float(best.x), float(sol.sol(best.x)[0]), sol


# %% [markdown]
# ## 3. The spatial model on a tiny disk
#
# The scene is the calibration scene with a few keys overridden: the full model on a disk of
# radius 0.2 µm, variable-step BDF2, and no growth-rate step limit.  The limit (`time.growth_limit`)
# uses the growth rate of an *unbounded* membrane; on this disk the smallest non-constant mode
# has k ≈ 3.83/R ≈ 19 /µm, where γk² beats every negative curvature of the well, so nothing can
# grow and the limit would only force tiny steps once mean ξ enters the spinodal (ξ > 0.17).
# The first steps are short: the membrane creeps to its compressed equilibrium with the
# relaxation time η/(4G) ≈ 1.5e-5 s.

# %%
def spatial_run(scene):
    sim = Simulation(scene, None)
    sim.capture = True                       # keep the time series in memory (no run folder)
    sim.initialise()
    sim.evolve()
    t = np.array([row["t"] for row in sim.series])
    xi = np.array([row["xi_mean"] for row in sim.series])
    t_peak, xi_peak = peak_time(t, xi)
    f = sim.fields()
    return {"t": t, "xi": xi, "activation_time": t_peak, "activation_value": xi_peak, "steps": sim.accepted,
            "spread": float(max(np.ptp(f["xi"]), np.ptp(f["zeta"]))), "phi_end": float(f["phi"].mean())}


# %% [markdown]
# ## 4. Run everything and check

# %%
def main(*, radius=RADIUS, cell_size=CELL_SIZE, end=END, dt_max=DT_MAX, tolerance=TOLERANCE, mechanics=MECHANICS,
         check_tolerance=CHECK_TOLERANCE, figure=FIGURE):
    """Run the demo; returns the numbers and ``passed`` (the check of the finest run)."""
    base = load_scene(RUNS / BASE_SCENE)
    kernel = check_kernel(base.ligand.kernel_shape, base.ligand.kernel_scale)
    print(f"Gamma kernel k = {base.ligand.kernel_shape:g}, theta = {base.ligand.kernel_scale:g} s: "
          f"max |g - scipy| = {kernel['max_difference']:.1e} /s, integral = {kernel['integral']:.12f}, "
          f"peak at {kernel['peak_time']:g} s")

    t_ode, xi_ode, _ = ode_activation(base, end)
    zero_d = solve_well_mixed(base.replace(time={"end": end}))
    t_0d, xi_0d = peak_time(zero_d.t, zero_d.xi)
    print(f"ODE by hand:        activation at {t_ode:9.4f} s, mean xi {xi_ode:.5f}")
    print(f"package 0D model:   activation at {t_0d:9.4f} s, mean xi {xi_0d:.5f}")

    runs = []
    for cap in dt_max:
        scene = base.replace(scene={"model": "full"}, mesh={"radius": radius, "cell_size": cell_size},
                             time={"end": end, "scheme": "bdf2", "tolerance": tolerance, "dt_initial": 0.01,
                                   "dt_max": cap, "growth_limit": 0.0},
                             solver={"mechanics": mechanics},
                             output={"figures": False, "vtu": False, "snapshot_times": []})
        cpu = time.process_time()
        run = spatial_run(scene)
        run.update(dt_max=cap, cpu_seconds=time.process_time() - cpu)
        runs.append(run)
    print(f"\n{'dt_max [s]':>10s} {'steps':>6s} {'activation [s]':>15s} {'error [s]':>10s} {'peak xi':>8s} "
          f"{'spread':>8s} {'cpu [s]':>8s}")
    for r in runs:
        print(f"{r['dt_max']:10g} {r['steps']:6d} {r['activation_time']:15.4f} {r['activation_time'] - t_ode:10.4f} "
              f"{r['activation_value']:8.5f} {r['spread']:8.1e} {r['cpu_seconds']:8.1f}")
    if len(runs) >= 2:
        e = [abs(r["activation_value"] - xi_ode) for r in runs]
        orders = [math.log(e[i] / e[i + 1]) / math.log(runs[i]["dt_max"] / runs[i + 1]["dt_max"])
                  for i in range(len(e) - 1)]
        print("observed order of the peak value in dt_max: " + ", ".join(f"{q:.2f}" for q in orders))

    finest = runs[-1]
    error = abs(finest["activation_time"] - t_ode)
    passed = error <= check_tolerance and finest["spread"] < 1e-9
    print(f"\nCHECK activation time: spatial model {finest['activation_time']:.4f} s, ODE {t_ode:.4f} s, "
          f"|difference| {error:.4f} s <= {check_tolerance:g} s, and the state stayed uniform "
          f"(spread {finest['spread']:.1e}): {'PASS' if passed else 'FAIL'}")

    if figure:
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot(zero_d.t, zero_d.xi, "k-", lw=1, label="0D model")
        for r in runs:
            ax.plot(r["t"], r["xi"], ".", ms=3, label=f"spatial, dt_max = {r['dt_max']:g} s")
        ax.axvline(t_ode, color="grey", ls=":", label="activation (ODE)")
        ax.set(xlabel="t [s]", ylabel="mean xi", xlim=(0, end))
        ax.legend(fontsize=8)
        Path(figure).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(figure, dpi=120, bbox_inches="tight")
        plt.show() if IN_NOTEBOOK else plt.close(fig)
    return {"kernel": kernel, "ode_activation_time": t_ode, "ode_activation_value": xi_ode,
            "zero_d_activation_time": t_0d, "runs": runs, "error": error, "passed": passed}


if __name__ == "__main__":
    results = main()
    if not results["passed"]:
        sys.exit(1)                  # a failed check is a non-zero exit status
