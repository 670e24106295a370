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
# # One staggered step, written out by hand
#
# **Physics and numerics.** A time step of the coupled model couples two blocks:
#
# * the **species** (ξ, ζ): two Cahn–Hilliard (n, ψ = K_r μ) pairs whose chemical potential
#   contains −w_i (φ − 1), so they need the thickness stretch φ;
# * the **mechanics** (u): the visco-hyperelastic membrane loaded by W = Σ w_i (n_i − n_i⁰) and
#   scaled by K_r(ξ, ζ), whose solution gives φ = 1/J0.
#
# The staggered solver treats the step as a fixed point on φ,
#
#     φ ↦ n = Species(φ) ↦ (W(n), K_r(n)) ↦ φ′ = Mechanics(W, K_r),
#
# swept until both the change of φ and the change of n between sweeps are below the coupling
# tolerance.  Two devices make the sweeps converge inside the spinodal, where the plain
# iteration amplifies every growing mode:
#
# * the **fixed-stress split**: the species solve includes the local mechanical answer
#   δφ ≈ w_i δn_i/(4G) implicitly, adding −c_i (n_i − n_i^k) with c_i = w_i²/(4G) to μ_i (n^k the
#   previous sweep); the term vanishes at convergence;
# * **acceleration** of the φ iteration (Aitken relaxation, Anderson mixing).
#
# Both blocks use the same time formula.  For variable-step BDF2 the Kelvin–Voigt rate
# (a0 F0 + a1 F_n + a2 F_{n−1})/Δt is a backward-Euler rate with the step Δt/a0 from the history
# state x* = −(a1 x_n + a2 x_{n−1})/a0 (`fipy_rafts.bdf.BDFStep.history`).
#
# This demo builds a run of the demo scene in the spinodal (ξ⁰ = 0.3 plus noise), takes two
# steps with the package, and then writes the next BDF2 step out by hand with
# `SpeciesSolver.solve_step` and `MechanicsSolver.solve`: with and without the fixed-stress
# split, with Gauss–Seidel, Aitken and Anderson sweeps.  The check compares the hand-made step
# with the packaged `StaggeredStepper.solve_step(bdf)` from the same state.
#
# **Cost.** About 2 s of CPU at the default size (302 cells, four hand-made steps and the packaged one).
#
# **Run.** `OMP_NUM_THREADS=1 python runs/demos/staggered_step.py`.  It prints the sweep
# residuals and a check line, writes `results/demos/staggered_step.png`, and exits with status 1
# if the check fails.

# %%
# Parameters (internal units: µm, s, MPa)
BASE_SCENE = "demo.toml"      # in runs/
RADIUS = 2.5                  # µm
CELL_SIZE = 0.4               # µm
INITIAL_XI = 0.3              # inside the spinodal (0.17 < ξ < 0.8 at these couplings)
NOISE = 1e-3                  # seeded noise on ξ⁰
WARM_UP_STEPS = 2             # accepted steps before the hand-made one (BDF2 needs a history)
DT = 1e-2                     # s: the hand-made step (about 25 growth times of the fastest mode)
COUPLING_TOLERANCE = 1e-8     # max change of φ and of n between sweeps
NEWTON_TOLERANCE = 1e-11      # the mechanics' relative residual (well below the coupling tolerance)
MAX_SWEEPS = 40
VARIANTS = (("gauss-seidel", False), ("gauss-seidel", True), ("aitken", True), ("anderson", True))
CHECK_FACTOR = 10.0           # allowed max |hand - packaged| in units of the coupling tolerance
FIGURE = "results/demos/staggered_step.png"

# %%
import sys
import time
from pathlib import Path

import numpy as np

from fipy_rafts import Simulation, load_scene
from fipy_rafts.bdf import bdf_step
from fipy_rafts.coupling import make_accelerator

#: the runs/ folder (as a script: beside this file; in Jupyter: the parent of the working folder runs/demos)
RUNS = Path(__file__).resolve().parents[1] if "__file__" in globals() else Path.cwd().resolve().parent
#: in Jupyter (no __file__) figures are shown as well as saved
IN_NOTEBOOK = "__file__" not in globals()

# %% [markdown]
# ## 1. A run to start from
#
# `Simulation.initialise()` builds the mesh, the ligand, the species solver (with the
# fixed-stress stiffnesses of the scene), the mechanics solver and the stepper; `step()` takes
# accepted steps.  Here the steps are fixed (`time.adaptive = false`, no growth-rate limit), so the
# hand-made step is a constant-step BDF2 step after a backward-Euler and a BDF2 step.

# %%
def start(radius, cell_size, initial_xi, noise, dt, coupling_tolerance, newton_tolerance, max_sweeps, warm_up):
    scene = load_scene(RUNS / BASE_SCENE).replace(
        mesh={"radius": radius, "cell_size": cell_size}, initial={"xi": initial_xi, "noise": noise},
        time={"scheme": "bdf2", "adaptive": False, "dt_initial": dt},
        solver={"coupling": "anderson", "coupling_tolerance": coupling_tolerance, "newton_tolerance": newton_tolerance,
                "max_sweeps": max_sweeps, "mechanics": "viscous"},
        output={"figures": False, "vtu": False, "snapshot_times": []})
    sim = Simulation(scene, None)
    sim.initialise()
    while sim.accepted < warm_up:
        sim.step()
    return sim


# %% [markdown]
# ## 2. The step by hand
#
# Everything starts from the committed state of the stepper: φ_n, the mechanics Newton vectors
# x_n and x_{n−1}, and the species' stored old states.  `SpeciesSolver.solve_step` always works
# from the stored old state, so it can be called once per sweep; `reject()` discards the
# iterates afterwards.

# %%
def hand_step(sim, step, accelerator_name, fixed_stress, tolerance, max_sweeps):
    stepper, species = sim.stepper, sim.species
    mechanics = stepper.mechanics
    P = sim.scene.parameters
    stiffness = [w * w / (4 * P.shear_modulus) for w in P.couplings] if fixed_stress else [0.0, 0.0]
    species.set_fixed_stress(*stiffness)
    accelerator = make_accelerator(accelerator_name)
    alpha = sim.ligand.alpha(stepper.t + step.dt)                       # the source at t_{n+1}
    x_star = step.history(stepper.mech_state, stepper.mech_state_prev)  # BDF2 history of the rate
    phi = stepper.phi.copy()                                            # first sweep: φ_n
    guess = stepper.mech_state
    n_previous, history = None, []
    for sweep in range(1, max_sweeps + 1):
        species.solve_step(step.dt, alpha, phi, bdf=step)               # species with the given φ
        n = np.concatenate([species.xi.value, species.zeta.value])
        W, Kr = species.thickening_source(), species.kr()               # loads of the mechanics
        result = mechanics.solve(W, Kr, dt=step.effective_dt, u_old=x_star, u_guess=guess)
        guess = result.state
        r_phi = float(np.max(np.abs(result.phi - phi)))
        r_n = float(np.max(np.abs(n - n_previous))) if n_previous is not None else np.inf
        history.append((r_phi, r_n))
        n_previous = n
        if r_phi <= tolerance and r_n <= tolerance:
            break
        phi = accelerator.update(phi, result.phi)                       # the next φ to try
    y = np.concatenate([n, result.phi])
    species.reject()
    return {"y": y, "history": history, "converged": r_phi <= tolerance and r_n <= tolerance}


# %% [markdown]
# ## 3. Run everything and check

# %%
def main(*, radius=RADIUS, cell_size=CELL_SIZE, initial_xi=INITIAL_XI, noise=NOISE, dt=DT,
         coupling_tolerance=COUPLING_TOLERANCE, newton_tolerance=NEWTON_TOLERANCE, max_sweeps=MAX_SWEEPS,
         warm_up=WARM_UP_STEPS, variants=VARIANTS, check_factor=CHECK_FACTOR, figure=FIGURE):
    """Run the demo; returns the numbers and ``passed``."""
    sim = start(radius, cell_size, initial_xi, noise, dt, coupling_tolerance, newton_tolerance, max_sweeps, warm_up)
    stepper = sim.stepper
    step = bdf_step(2, dt, stepper.dt_prev)
    print(f"{sim.mesh.n_cells} cells; committed state t = {stepper.t:.4g} s after {sim.accepted} steps; hand-made "
          f"BDF2 step dt = {dt:g} s (ratio {step.ratio:.3g}, a0 = {step.a0:.4f})")
    hand = {}
    for accelerator, fixed in variants:
        cpu = time.process_time()
        out = hand_step(sim, step, accelerator, fixed, coupling_tolerance, max_sweeps)
        out["cpu"] = time.process_time() - cpu
        hand[(accelerator, fixed)] = out
    P = sim.scene.parameters
    sim.species.set_fixed_stress(*[w * w / (4 * P.shear_modulus) for w in P.couplings])   # the scene's setting

    cpu = time.process_time()
    info = stepper.solve_step(step)
    packaged_cpu = time.process_time() - cpu
    packaged = stepper.trial_vector()
    stepper.reject()

    print(f"\n{'sweeps':>22s}  phi residual per sweep (max |phi_k+1 - phi_k|)")
    for (accelerator, fixed), out in hand.items():
        label = f"{accelerator}{' + fixed stress' if fixed else ''}"
        status = "" if out["converged"] else " (not converged)"
        residuals = " ".join(f"{r:.0e}" for r, _ in out["history"][:10]) + (" ..." if len(out["history"]) > 10 else "")
        print(f"{label:>28s} {len(out['history']):3d}{status}: {residuals}   cpu {out['cpu']:.1f} s")
    residuals = " ".join(f"{r:.0e}" for r, _ in info.residuals[:10])
    print(f"{'packaged stepper':>28s} {info.sweeps:3d}: {residuals}   cpu {packaged_cpu:.1f} s "
          "(anderson + fixed stress, first sweep from the extrapolated state)")

    reference = hand[("anderson", True)]["y"]
    difference = float(np.max(np.abs(reference - packaged)))
    passed = difference <= check_factor * coupling_tolerance and all(out["converged"] for key, out in hand.items() if key[1])
    print(f"\nCHECK hand-made step (anderson + fixed stress) against StaggeredStepper.solve_step: max |difference| of "
          f"(xi, zeta, phi) = {difference:.1e} <= {check_factor:g} x {coupling_tolerance:g}, and every fixed-stress "
          f"variant converged: {'PASS' if passed else 'FAIL'}")

    if figure:
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(6, 3.5))
        for (accelerator, fixed), out in hand.items():
            ax.semilogy(range(1, len(out["history"]) + 1), [max(r, 1e-16) for r, _ in out["history"]], "o-", ms=3,
                        label=f"{accelerator}{' + fixed stress' if fixed else ''}")
        ax.semilogy(range(1, info.sweeps + 1), [max(r, 1e-16) for r, _ in info.residuals], "k+--", label="packaged")
        ax.axhline(coupling_tolerance, color="grey", ls=":", label="tolerance")
        ax.set(xlabel="sweep", ylabel="max |phi change|")
        ax.legend(fontsize=8)
        Path(figure).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(figure, dpi=120, bbox_inches="tight")
        plt.show() if IN_NOTEBOOK else plt.close(fig)
    return {"sweeps": {f"{a}{'+fixed-stress' if f else ''}": len(o["history"]) for (a, f), o in hand.items()},
            "packaged_sweeps": info.sweeps, "difference": difference, "passed": passed}


if __name__ == "__main__":
    results = main()
    if not results["passed"]:
        sys.exit(1)                  # a failed check is a non-zero exit status
