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
# # The homogeneous membrane: follower pressure and Kelvin–Voigt creep
#
# **Physics.** An incompressible neo-Hookean membrane (shear modulus G = E/3) on a disk of radius
# R, loaded at its rim by the outer pressure p_o as a *follower* traction T_R = p_o (1 + u_R/R)/J0.
# With uniform species loads (W = Σ w_i Δn_i, K_r) the state is a uniform stretch F0 = λ I, with
# J0 = λ² (area stretch) and thickness stretch φ = 1/J0.  The rim balance reduces to
#
#     G (J0 − J0⁻²) + W/J0 = p_o / K_r,
#
# a cubic in J0 (G J0³ − (p_o/K_r) J0² + W J0 − G = 0) with one stable root near 1.  With a
# Kelvin–Voigt viscosity η the same balance gains the rate term 3 η dJ0/dt / J0, an ODE that
# relaxes J0 from 1 (u = 0) to that root in about 3η/(3G) ≈ η/G.
#
# This demo solves both with the package's finite-volume mechanics (`MechanicsSolver`) on a
# Gmsh disk: the elastic states against the root of the cubic (numpy), and the creep against the
# ODE (scipy), with backward Euler and with BDF2 steps, showing their orders.
#
# **Cost.** About 5 s of CPU at the default size (755 cells, 4 elastic solves, 112 creep steps).
#
# **Run.** `OMP_NUM_THREADS=1 python runs/demos/membrane.py`.  It prints two tables and a check
# line, writes `results/demos/membrane.png`, and exits with status 1 if the check fails.

# %%
# Parameters (internal units: µm, s, MPa)
RADIUS = 5.0                  # µm
CELL_SIZE = 0.5               # µm
YOUNG_MODULUS = 5.0           # MPa (G = E/3)
CASES = ((0.8, 0.0, 1.0),     # (p_o [MPa], W [MPa], K_r): the paper's load, no species
         (1.2, 0.0, 1.0),
         (0.8, 1.0, 1.0),     # GPCR-rich: W > 0 thickens
         (0.8, 0.5, 0.8))     # ... and the remodelling Jacobian K_r < 1 (denser membrane)
CREEP_PRESSURE = 0.8          # MPa, applied at t = 0 to the membrane at rest
CREEP_VISCOSITY = 1e3         # MPa s (1e9 Pa s, a "tough" membrane): creep time ~ eta/G ~ 600 s
CREEP_END = 600.0             # s
CREEP_STEPS = (8, 16, 32)     # steps over [0, CREEP_END]
NEWTON_TOLERANCE = 1e-11
CHECK_ROOT = 1e-8             # allowed max |J0 - root| of the elastic states
CHECK_ORDER = 0.15            # allowed |observed order - declared order| of the creep
FIGURE = "results/demos/membrane.png"

# %%
import sys
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from fipy_rafts import MeshSpec, build_mesh
from fipy_rafts.bdf import bdf_step
from fipy_rafts.mechanics import MechanicsSolver
from fipy_rafts.viscosity import Newtonian

#: in Jupyter (no __file__) figures are shown as well as saved
IN_NOTEBOOK = "__file__" not in globals()

# %% [markdown]
# ## 1. The exact root, by hand
#
# Of the positive real roots of the cubic keep the one where the area stiffness
# dT/dJ0 = G (1 + 2 J0⁻³) − W/J0² is positive (a stable equilibrium) and closest to the rest
# state J0 = 1.

# %%
def homogeneous_root(G, p_o, W, Kr):
    roots = np.roots([G, -p_o / Kr, W, -G])
    real = roots[(np.abs(roots.imag) < 1e-10) & (roots.real > 0)].real
    stable = [J for J in real if G * (1 + 2 / J ** 3) - W / J ** 2 > 0]
    return float(min(stable, key=lambda J: abs(J - 1.0)))


# %% [markdown]
# ## 2. The finite-volume membrane under uniform loads
#
# `MechanicsSolver.solve(W, Kr)` without `dt` is the elastic equilibrium.  Its face deformation
# gradients reproduce a uniform stretch exactly, so the only error left is Newton's tolerance.
# The physical arguments are passed by name: the second positional argument is the *shear*
# modulus G, not Young's modulus E.

# %%
def elastic_states(mesh, G, cases):
    rows = []
    for p_o, W, Kr in cases:
        solver = MechanicsSolver(mesh, shear_modulus=G, outer_pressure=p_o, tolerance=NEWTON_TOLERANCE)
        result = solver.solve(np.full(mesh.n_cells, W), np.full(mesh.n_cells, Kr))
        root = homogeneous_root(G, p_o, W, Kr)
        rows.append({"p_o": p_o, "W": W, "Kr": Kr, "root": root, "J0_min": float(result.J0.min()),
                     "J0_max": float(result.J0.max()), "phi": float(result.phi.mean()),
                     "error": float(np.max(np.abs(result.J0 - root))), "iterations": result.iterations})
    return rows


# %% [markdown]
# ## 3. Creep: backward Euler and BDF2 against the ODE
#
# With `dt` the solver takes one implicit step of the Kelvin–Voigt rate dF0/dt ≈ (F0 − F_old)/dt.
# A BDF2 step, dF0/dt ≈ (a0 F0 + a1 F_n + a2 F_{n−1})/Δt, is the same backward-Euler step with
# the effective step Δt/a0 from the history state x* = −(a1 x_n + a2 x_{n−1})/a0
# (`fipy_rafts.bdf`): F0 is affine in the solver's unknown vector x, so x* carries F*.  The first
# step has no history and is backward Euler.

# %%
def creep(mesh, G, p_o, eta, end, steps, order):
    """J0(t) at the steps' end times (uniform: the mean), backward Euler (order 1) or BDF2 (order 2)."""
    solver = MechanicsSolver(mesh, shear_modulus=G, outer_pressure=p_o, viscosity_law=Newtonian(eta),
                             tolerance=NEWTON_TOLERANCE)
    dt = end / steps
    zeros, ones = np.zeros(mesh.n_cells), np.ones(mesh.n_cells)
    x_n, x_prev = np.zeros(solver.n_unknowns), None          # the rest state u = 0
    J0 = []
    for k in range(steps):
        if order == 1 or x_prev is None:
            step = bdf_step(1, dt)
            x_start = x_n
        else:
            step = bdf_step(2, dt, dt)
            x_start = step.history(x_n, x_prev)
        result = solver.solve(zeros, ones, dt=step.effective_dt, u_old=x_start, u_guess=x_n)
        x_prev, x_n = x_n, result.state
        J0.append(float(result.J0.mean()))
    return dt * np.arange(1, steps + 1), np.array(J0)


def creep_ode(G, p_o, eta, end):
    rhs = lambda t, J: J * (p_o - G * (J - J ** -2)) / (3.0 * eta)      # noqa: E731
    return solve_ivp(rhs, (0.0, end), [1.0], method="Radau", rtol=1e-12, atol=1e-14, dense_output=True)


# %% [markdown]
# ## 4. Run everything and check

# %%
def main(*, radius=RADIUS, cell_size=CELL_SIZE, young_modulus=YOUNG_MODULUS, cases=CASES,
         creep_pressure=CREEP_PRESSURE, creep_viscosity=CREEP_VISCOSITY, creep_end=CREEP_END,
         creep_steps=CREEP_STEPS, check_root=CHECK_ROOT, check_order=CHECK_ORDER, figure=FIGURE):
    """Run the demo; returns the numbers and ``passed``."""
    mesh = build_mesh(MeshSpec(radius=radius, cell_size=cell_size))
    G = young_modulus / 3.0
    elastic = elastic_states(mesh, G, cases)
    print(f"Elastic homogeneous states, E = {young_modulus:g} MPa, {mesh.n_cells} cells")
    print(f"{'p_o':>5s} {'W':>5s} {'K_r':>5s} {'root J0':>12s} {'FV J0 (min..max)':>27s} {'phi':>8s} "
          f"{'max error':>10s} {'Newton':>6s}")
    for r in elastic:
        print(f"{r['p_o']:5.2f} {r['W']:5.2f} {r['Kr']:5.2f} {r['root']:12.9f} {r['J0_min']:13.9f}..{r['J0_max']:.9f}"
              f" {r['phi']:8.5f} {r['error']:10.1e} {r['iterations']:6d}")

    ode = creep_ode(G, creep_pressure, creep_viscosity, creep_end)
    creep_rows = {}
    for order in (1, 2):
        errors = []
        for n in creep_steps:
            t, J0 = creep(mesh, G, creep_pressure, creep_viscosity, creep_end, n, order)
            errors.append(abs(J0[-1] - float(ode.sol(creep_end)[0])))
            creep_rows.setdefault(order, {})[n] = (t, J0)
        dts = creep_end / np.array(creep_steps, dtype=float)
        creep_rows[order]["errors"] = errors
        creep_rows[order]["observed"] = float(np.polyfit(np.log(dts), np.log(errors), 1)[0])
    root = homogeneous_root(G, creep_pressure, 0.0, 1.0)
    print(f"\nCreep under p_o = {creep_pressure:g} MPa, eta = {creep_viscosity:g} MPa s: J0 from 1 towards {root:.6f} "
          f"(J0({creep_end:g} s) = {ode.sol(creep_end)[0]:.6f})")
    print(f"{'steps':>6s} {'dt [s]':>8s} {'BE error':>10s} {'BDF2 error':>11s}   (of J0 at {creep_end:g} s)")
    for i, n in enumerate(creep_steps):
        print(f"{n:6d} {creep_end / n:8.2f} {creep_rows[1]['errors'][i]:10.3e} {creep_rows[2]['errors'][i]:11.3e}")
    print(f"observed orders: backward Euler {creep_rows[1]['observed']:.2f}, BDF2 {creep_rows[2]['observed']:.2f}")

    root_error = max(r["error"] for r in elastic)
    order_errors = [abs(creep_rows[1]["observed"] - 1.0), abs(creep_rows[2]["observed"] - 2.0)]
    passed = root_error <= check_root and max(order_errors) <= check_order
    print(f"\nCHECK elastic states: max |J0 - root| = {root_error:.1e} <= {check_root:g}; creep orders "
          f"{creep_rows[1]['observed']:.2f} (declared 1) and {creep_rows[2]['observed']:.2f} (declared 2), "
          f"within {check_order:g}: {'PASS' if passed else 'FAIL'}")

    if figure:
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ts = np.linspace(0.0, creep_end, 400)
        ax.plot(ts, ode.sol(ts)[0], "k-", lw=1, label="ODE")
        n = creep_steps[0]
        ax.plot(*creep_rows[1][n], "o", ms=4, mfc="none", label=f"FV, backward Euler, {n} steps")
        ax.plot(*creep_rows[2][n], "s", ms=3, label=f"FV, BDF2, {n} steps")
        ax.axhline(root, color="grey", ls=":", label="elastic root")
        ax.set(xlabel="t [s]", ylabel="J0 (area stretch)")
        ax.legend(fontsize=8)
        Path(figure).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(figure, dpi=120, bbox_inches="tight")
        plt.show() if IN_NOTEBOOK else plt.close(fig)
    return {"elastic": elastic, "root_error": root_error, "creep_errors": {o: creep_rows[o]["errors"] for o in (1, 2)},
            "observed_orders": {o: creep_rows[o]["observed"] for o in (1, 2)}, "passed": passed}


if __name__ == "__main__":
    results = main()
    if not results["passed"]:
        sys.exit(1)                  # a failed check is a non-zero exit status
