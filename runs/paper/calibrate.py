"""Joint calibration of the closures the paper leaves open for its Figs 3-5 (issue 18, item 2).

    OMP_NUM_THREADS=1 python runs/paper/calibrate.py            # both stages; writes base.toml, calibration.json
    OMP_NUM_THREADS=1 python runs/paper/calibrate.py --check    # the same, writes nothing; exit 1 if base.toml differs
    OMP_NUM_THREADS=1 python runs/paper/calibrate.py --cheap    # stage 1 only (about 2 min, no spatial run)

Cost: stage 1 about 2 min on one core; stage 2 six coarse spatial runs per round (about 4 min wall on
2 workers; the runs go to results/paper-calibration/ and a rerun skips those already completed).

What the paper states for Figs 3-4 and what it leaves open (runs/paper/README.md, per figure): it states
the Newtonian law (eta = 100 Pa s for Fig. 3B and Fig. 4), E in 2-13 MPa with w_i proportional to E, and
the table values. It leaves open, and this script fits jointly:

    E_ref     parameters.coupling_reference_modulus   w_i = w_i^table E / E_ref
    p_o       parameters.outer_pressure               the outer pressure of Figs 3-5 (Fig. 7 states 0.8 MPa)
    Q         ligand.amount_ratio                     Q_L/Q, the amount of ligand
    theta     ligand.kernel_scale                     scale of the Gamma kernel (shape k = 2 kept)

Kept, not fitted: the K_r density ratio r = 1 (K_r = 1: the remodelling term off; the previous joint
calibration chose r = 1 over 1.15-1.5 because K_r < 1 lowers the raft viscosity by K_r and thins the
cores through p_o/K_r), the spot pattern (6 spots of 0.8 um, background 0.2: the cheap models do not see
it), the mobilities (table value 7e-17 m^2/(Pa s)).

Targets, each read with its figure's closures (Newtonian eta = 100 Pa s):

    Fig. 3A   max phi - 1 = 0.20 at E = 2 MPa and 0.50 at E = 13 MPa   (phi - 1 of 20-50 %, growing with E)
    Fig. 3B   GPCR activation (peak of mean xi) at 430 s on the soft membrane (E = 2 MPa)
    Fig. 4    the soft membrane's ordered domains nearly gone by 800 s: phi_Lo below the lifespan
              threshold (0.05) from 800 s on, at E = 2 MPa

Stage 1 (cheap models, fipy_rafts.wellmixed and fipy_rafts.stability):
  - the raft core at E = 2 and 13 MPa: the richest of the phases that coexist at the composition of the
    peak of the well-mixed mean xi, from the lower convex hull of the bulk free energy
    g(xi, zeta) = f(xi) + f(zeta) + min over J0 of [G/2 (tr C - 3) - W (phi - 1) - (p_o/K_r) ln J0]
    (its gradient is the model's mu_i = f'(n_i) - w_i (phi - 1); each phase carries the homogeneous
    membrane balance of the model guide §9); its phi stands for max phi;
  - linear stability: the rest state stable and the state at the peak unstable (rafts form) at every E
    of the studies; no snap-through of the cores; the core phi grows with E;
  - a grid over (E_ref, p_o) minimises the squared misfits of the Fig. 3A targets (scale 0.02) plus
    penalties for the constraints. (Q, theta) start from their earlier fit (activation 430 s in the
    well-mixed model).
Stage 2 (coarse spatial runs in the loop): the scene at the current closures on 0.6 um (533 cells), seeds
1-3, E = 2 and 13 MPa, Newtonian 100 Pa s, 0-1200 s, run with fipy_rafts.sweep on dask. Residuals: the
Fig. 3A misfits of max phi (after the initial creep), the activation time at E = 2 MPa, and how far after
800 s phi_Lo last exceeds 0.05 at E = 2 MPa. If one is outside its tolerance (TOLERANCES), the closures move
by one space-mapping step x <- x - J^+ r, with J the Jacobian of the cheap models (the core phi for E_ref
and p_o; the well-mixed activation time and the time the well-mixed xi returns to xi0 for Q and theta),
at most three rounds. The cheap models are biased (the well-mixed kinetics have no <xi zeta> term and no
spot correlation; the lever rule knows no coarsening), which is why the spatial runs decide.
The coarse mesh is enough for these observables: the convergence study found max phi and the activation
time within 1-2 % between 0.6 um and the converged 0.15 um (README).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

import fipy_rafts as fr
from fipy_rafts.stability import fastest_mode

HERE = Path(__file__).resolve().parent
REFERENCE = HERE.parent / "convergence.toml"
BASE = HERE / "base.toml"
CALIBRATION = HERE / "calibration.json"
STUDY_MODULI = (2.0, 5.0, 8.0, 13.0)      # MPa, the E of Figs 3A and 3B
CORE_MODULI = (2.0, 13.0)                 # E of the Fig. 3A targets

#: the paper's numbers (model guide §8) the closures are fitted to
TARGETS = {
    "thickening_E2": 0.20,      # max phi - 1 at E = 2 MPa (Fig. 3A: 20-50 %, growing with E)
    "thickening_E13": 0.50,     # max phi - 1 at E = 13 MPa
    "activation_E2": 430.0,     # s, peak of mean xi on the soft membrane (Fig. 3B)
    "gone_E2": 800.0,           # s, soft ordered domains nearly gone by then (Fig. 4, text)
}
#: a spatial residual inside its tolerance ends stage 2 (gone: only later than 800 s counts)
TOLERANCES = {"thickening_E2": 0.03, "thickening_E13": 0.03, "activation_E2": 15.0, "gone_E2": 30.0}
GRID_EREF = tuple(float(e) for e in range(14, 27))
GRID_PO = tuple(round(0.05 * k, 2) for k in range(0, 17))
DENSITY_RATIO = 1.0
LAW = {"law": "newtonian", "eta0": 1e-4}          # 100 Pa s, in MPa s
SPATIAL = {"cell_size": 0.6, "seeds": (1, 2, 3), "end": 1200.0, "moduli": (2.0, 13.0)}


#: the package's homogeneous elastic state J0(G, p_o, W, K_r) (model guide §9): fipy_rafts.homogeneous_J0, named
#: homogeneous_stretch in earlier versions of the package (the one place this script names it)
homogeneous_J0 = getattr(fr, "homogeneous_J0", None) or fr.homogeneous_stretch


# ------------------------------------------------------------------ the scene with given closures
@dataclasses.dataclass(frozen=True)
class Closures:
    E_ref: float        # MPa
    p_o: float          # MPa
    Q: float            # Q_L / Q
    theta: float        # s

    def overrides(self) -> dict:
        return {"parameters": {"coupling_reference_modulus": self.E_ref, "outer_pressure": self.p_o,
                               "density_ratio": DENSITY_RATIO},
                "ligand": {"amount_ratio": self.Q, "kernel_scale": self.theta},
                "viscosity": dict(LAW)}


def scene_with(closures: Closures, young_modulus: float | None = None, base=None):
    scene = base if base is not None else fr.load_scene(REFERENCE)
    over = closures.overrides()
    if young_modulus is not None:
        over["parameters"]["young_modulus"] = young_modulus
    return scene.replace(**over)


def remodelling_jacobian(xi, zeta, r, xi0, zeta0):
    """K_r of the mixture rule (model guide §4); the one place this script restates a package formula."""
    return (1.0 + (r - 1.0) * (xi0 + zeta0)) / (1.0 + (r - 1.0) * (xi + zeta))


# ------------------------------------------------------------------ 1. kinetics
def kinetics(scene, end=1800.0):
    """Well-mixed mean xi(t), zeta(t) (quasi-static mechanics is irrelevant to the kinetics)."""
    s = scene.replace(scene={"model": "well-mixed"}, ligand={"pattern": "uniform"}, time={"end": end})
    res = fr.solve_well_mixed(s, np.linspace(0.0, end, int(end) + 1), rtol=1e-8, atol=1e-11,
                              mechanics="quasi-static")
    i = int(np.argmax(res.xi))
    if 0 < i < len(res.t) - 1:      # parabola through the three samples around the peak
        y0, y1, y2 = res.xi[i - 1:i + 2]
        d = y0 - 2 * y1 + y2
        t_peak = res.t[i] + (0.5 * (y0 - y2) / d if d != 0 else 0.0) * (res.t[1] - res.t[0])
    else:
        t_peak = res.t[i]
    return {"t": res.t, "xi": res.xi, "zeta": res.zeta, "activation_time": float(t_peak),
            "peak_xi": float(res.xi[i]), "zeta_at_peak": float(res.zeta[i])}


# ------------------------------------------------------------------ 2. raft cores

#: composition grid of the two-phase construction (xi and zeta)
_GRID = np.round(np.arange(-0.2, 1.6001, 0.02), 6)


def homogeneous_stretch_many(G, p_o, W, Kr):
    """The package's homogeneous J0 (:data:`homogeneous_J0`) over arrays W, K_r (NaN where it has no stable root).

    The same rule, vectorised: the positive real roots of G J^3 - (p_o/K_r) J^2 + W J - G = 0 (eigenvalues
    of the companion matrices), the stable ones (G (1 + 2/J^3) - W/J^2 > 0), the one closest to 1, three
    Newton steps. tests/test_paper.py checks it against the package function.
    """
    W, Kr = np.broadcast_arrays(np.asarray(W, dtype=float), np.asarray(Kr, dtype=float))
    shape = W.shape
    w, kr = W.ravel(), Kr.ravel()
    C = np.zeros((w.size, 3, 3))
    C[:, 0, 0], C[:, 0, 1], C[:, 0, 2] = p_o / kr / G, -w / G, 1.0
    C[:, 1, 0] = C[:, 2, 1] = 1.0
    roots = np.linalg.eigvals(C)
    real = (np.abs(roots.imag) < 1e-12 * np.abs(roots)) & (roots.real > 0)
    r = np.where(real, roots.real, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        stable = G * (1 + 2 * r ** -3) - w[:, None] / r ** 2 > 0
        dist = np.where(real & stable, np.abs(r - 1.0), np.inf)
    k = np.argmin(dist, axis=1)
    J = np.where(np.isfinite(dist[np.arange(w.size), k]), r[np.arange(w.size), k], np.nan)
    for _ in range(3):
        h = G * (J - J ** -2) + w / J - p_o / kr
        J = J - h / (G * (1 + 2 * J ** -3) - w / J ** 2)
    return J.reshape(shape)


def bulk_phase(scene, xi, zeta):
    """Homogeneous phases at compositions (xi, zeta) (arrays): W, K_r, J0, phi, the bulk free energy g and
    the area-stiffness margin G (1 + 2/J0^3) - W/J0^2 (snap-through at 0)."""
    P, ic = scene.parameters, scene.initial
    w_xi, w_zeta = P.couplings
    G, p_o = P.shear_modulus, P.outer_pressure
    xi, zeta = np.broadcast_arrays(np.asarray(xi, dtype=float), np.asarray(zeta, dtype=float))
    W = w_xi * (xi - ic.xi) + w_zeta * (zeta - ic.zeta)
    Kr = remodelling_jacobian(xi, zeta, P.density_ratio, ic.xi, ic.zeta)
    J = homogeneous_stretch_many(G, p_o, W, Kr)
    phi = 1.0 / J
    # min over J0 of G/2 (tr C - 3) - W (phi - 1) - (p_o/K_r) ln J0: its derivative in n_i is -w_i (phi - 1)
    e_mech = 0.5 * G * (2 * J + J ** -2 - 3) - W * (phi - 1) - p_o / Kr * np.log(J)
    f = (xi ** 2 * (1 - xi) ** 2 + zeta ** 2 * (1 - zeta) ** 2) / (4 * P.epsilon)
    return {"xi": xi, "zeta": zeta, "W": W, "Kr": Kr, "J0": J, "phi": phi, "energy": f + e_mech,
            "margin": G * (1 + 2 / J ** 3) - W / J ** 2}


class Coexistence:
    """The phases of a scene at any mean composition: the lower convex hull of g(xi, zeta).

    g = f(xi) + f(zeta) + min_J0 [elastic energy - W (phi - 1) - (p_o/K_r) ln J0] is the potential of the
    bulk chemical potentials mu_i = f'(n_i) - w_i (phi - 1) (exact for K_r = 1; with K_r != 1 the
    stationary state has K_r mu uniform instead, which this construction approximates). Its lower convex
    hull is the common tangent plane: the hull facet above a mean composition gives the coexisting phases
    (its vertices) and their area fractions (the barycentric weights: the lever rule).
    """

    def __init__(self, scene, grid=None):
        from scipy.spatial import ConvexHull
        self.scene = scene
        grid = _GRID if grid is None else grid
        X, Z = np.meshgrid(grid, grid, indexing="ij")
        g = bulk_phase(scene, X, Z)["energy"]
        ok = np.isfinite(g)
        self.points = np.column_stack([X[ok], Z[ok], g[ok]])
        hull = ConvexHull(self.points)
        self.lower = hull.simplices[hull.equations[:, 2] < 0]
        v = self.points[self.lower, :2]                       # (facets, 3, 2)
        self._origin = v[:, 2]
        T = np.stack([v[:, 0] - v[:, 2], v[:, 1] - v[:, 2]], axis=-1)
        det = np.linalg.det(T)
        self._keep = np.abs(det) > 1e-14
        self._inv = np.zeros_like(T)
        self._inv[self._keep] = np.linalg.inv(T[self._keep])

    def phases(self, xi_mean, zeta_mean):
        """[(xi, zeta, area fraction)] of the coexisting phases, the richest (largest W) last."""
        target = np.array([xi_mean, zeta_mean])
        lam = np.einsum("fij,fj->fi", self._inv, target - self._origin)
        w = np.column_stack([lam, 1 - lam.sum(axis=1)])
        inside = np.where(self._keep & np.all(w >= -1e-9, axis=1))[0]
        if not inside.size:
            return [(float(xi_mean), float(zeta_mean), 1.0)]
        f = inside[0]
        groups = []                     # hull vertices closer than 0.1 in both fractions are one phase
        for idx, wk in zip(self.lower[f], w[f]):
            x, z = self.points[idx, :2]
            for members in groups:
                if abs(members[0][0] - x) < 0.1 and abs(members[0][1] - z) < 0.1:
                    members.append((x, z, wk))
                    break
            else:
                groups.append([(x, z, wk)])
        out = []
        for members in groups:
            wk = sum(m[2] for m in members)
            if wk <= 1e-12:
                continue
            out.append((float(sum(m[0] * m[2] for m in members) / wk),
                        float(sum(m[1] * m[2] for m in members) / wk), float(wk)))
        w_xi, w_zeta = self.scene.parameters.couplings
        out.sort(key=lambda p: w_xi * p[0] + w_zeta * p[1])
        return out


def raft_core(scene, xi_mean, zeta_mean, coexistence=None):
    """The raft core (the richest coexisting phase) at the mean composition, None with one phase."""
    phases = (coexistence or Coexistence(scene)).phases(xi_mean, zeta_mean)
    if len(phases) < 2:
        return None
    vis, obs = scene.viscosity, scene.observables
    (xm, zm, _), (xc, zc, frac) = phases[0], phases[-1]
    core = {k: float(v) for k, v in bulk_phase(scene, xc, zc).items()}
    matrix = {k: float(v) for k, v in bulk_phase(scene, xm, zm).items()}
    J = core["J0"]
    trC = 2 * J + J ** -2

    def selector(phi):
        return 0.5 * (1 + math.tanh(obs.raft_sharpness * (phi - obs.raft_threshold)))

    # the near-1 branch from the matrix to the core: a jump of phi is a snap-through
    s = np.linspace(0, 1, 101)
    path = bulk_phase(scene, xm + s * (xc - xm), zm + s * (zc - zm))
    jump = (not np.all(np.isfinite(path["phi"]))) or float(np.max(np.abs(np.diff(path["phi"])))) > 0.05
    phi_lo = sum(p[2] * selector(float(bulk_phase(scene, p[0], p[1])["phi"])) for p in phases)
    return {"xi_matrix": xm, "zeta_matrix": zm, "xi_core": xc, "zeta_core": zc, "phases": len(phases),
            "phi_core": core["phi"], "phi_matrix": matrix["phi"], "J0_core": J, "trC_core": trC,
            "Kr_core": core["Kr"], "W_core": core["W"], "eta_core": core["Kr"] * (1 + vis.tau * (trC - 3)),
            "eta_matrix": matrix["Kr"] * (1 + vis.tau * (2 * matrix["J0"] + matrix["J0"] ** -2 - 3)),
            "margin_core": core["margin"], "snap": bool(jump or core["margin"] <= 0),
            "at_edge": bool(max(xc, zc) >= _GRID[-1] - 1e-9),
            "fraction": frac, "phi_Lo": float(phi_lo)}


def rest_growth(scene, xi):
    P, ic = scene.parameters, scene.initial
    _, s = fastest_mode(P, xi, ic.zeta, xi0=ic.xi, zeta0=ic.zeta, viscosity=fr.make_law(scene.viscosity).reference)
    return float(s)


def law_needs(tau, ratio, Kr=1.0):
    """The homogeneous J0, phi and tr C at which K_r (1 + tau (tr C - 3)) = ratio (J0 < 1)."""
    trC = 3 + (ratio / Kr - 1) / tau
    J = brentq(lambda j: 2 * j + j ** -2 - trC, 0.2, 1.0)
    return {"ratio": ratio, "Kr": Kr, "trC": trC, "J0": J, "phi": 1 / J}


# ------------------------------------------------------------------ stage 1: cheap models
_HULLS: dict = {}
_KINETICS: dict = {}


def coexistence_of(scene) -> "Coexistence":
    """Coexistence of a scene, cached by the values it depends on (not the ligand)."""
    P = scene.parameters
    key = (P.young_modulus, P.coupling_reference_modulus, P.density_ratio, P.outer_pressure)
    if key not in _HULLS:
        _HULLS[key] = Coexistence(scene)
    return _HULLS[key]


def kinetics_of(closures: Closures, base=None) -> dict:
    """:func:`kinetics` cached by (Q, theta), the only closures it depends on; with the time at which the
    well-mixed xi falls back below xi0 after its peak (``return_time``, NaN if it does not by 1800 s)."""
    key = (closures.Q, closures.theta)
    if key not in _KINETICS:
        scene = scene_with(closures, base=base)
        kin = kinetics(scene)
        t, xi = kin["t"], kin["xi"]
        i = int(np.argmax(xi))
        below = np.flatnonzero(xi[i:] < scene.initial.xi)
        kin["return_time"] = float(t[i + below[0]]) if below.size else math.nan
        _KINETICS[key] = kin
    return _KINETICS[key]


def evaluate(closures: Closures, base=None) -> dict:
    """The cheap-model observables of one closure set: per E of CORE_MODULI the raft core (phi, its
    thickening phi - 1, snap-through margin), per E of STUDY_MODULI the growth rates of the rest state and
    of the peak state, and the well-mixed activation and return times."""
    kin = kinetics_of(closures, base)
    out = {"closures": closures, "activation_time": kin["activation_time"], "peak_xi": kin["peak_xi"],
           "return_time": kin["return_time"]}
    per_E = {}
    for E in STUDY_MODULI:
        s = scene_with(closures, E, base=base)
        d = {"rest_growth": rest_growth(s, s.initial.xi), "peak_growth": rest_growth(s, kin["peak_xi"]),
             "phi_rest": 1.0 / homogeneous_J0(s.parameters.shear_modulus, s.parameters.outer_pressure)}
        if E in CORE_MODULI:
            core = raft_core(s, kin["peak_xi"], kin["zeta_at_peak"], coexistence_of(s))
            d.update(core=core, thickening=(core["phi_core"] - 1.0) if core else math.nan)
        per_E[E] = d
    out["per_E"] = per_E
    return out


def cheap_residuals(ev) -> dict:
    """Scaled misfits of the Fig. 3A targets in the cheap model, and the constraint penalty."""
    e2, e13 = (ev["per_E"][E] for E in CORE_MODULI)

    def misfit(x, target):
        return (x - target) / 0.02 if math.isfinite(x) else 10.0

    r = {"thickening_E2": misfit(e2["thickening"], TARGETS["thickening_E2"]),
         "thickening_E13": misfit(e13["thickening"], TARGETS["thickening_E13"])}
    pen = 0.0
    for d in ev["per_E"].values():
        pen += 10.0 * (d["rest_growth"] > 0)           # the rest state must be stable
        pen += 10.0 * (d["peak_growth"] <= 0)          # rafts must form at the peak
    for d in (e2, e13):
        pen += 10.0 * bool(d["core"] is None or d["core"]["snap"] or d["core"]["at_edge"])
    pen += 10.0 * (not e13["thickening"] > e2["thickening"])     # thickening grows with E
    r["constraints"] = pen
    return r


def cost(ev) -> float:
    return float(sum(v * v for v in cheap_residuals(ev).values()))


def grid_search(base, closures: Closures):
    """Every (E_ref, p_o) of the grid at the ligand of ``closures``: [(cost, closures, evaluation)], best first."""
    rows = []
    for E_ref in GRID_EREF:
        for p_o in GRID_PO:
            c = dataclasses.replace(closures, E_ref=E_ref, p_o=p_o)
            ev = evaluate(c, base=base)
            rows.append((cost(ev), c, ev))
    rows.sort(key=lambda x: x[0])
    return rows


def earlier_closures() -> Closures:
    """The starting point: the previous calibration's E_ref and ligand (calibration.json's ``start``), p_o of
    the reference scene."""
    ref = fr.load_scene(REFERENCE)
    start = {"E_ref": 20.0, "Q": 0.401, "theta": 113.3}
    return Closures(E_ref=start["E_ref"], p_o=ref.parameters.outer_pressure, Q=start["Q"], theta=start["theta"])


def cheap_stage(log=print):
    base = fr.load_scene(REFERENCE)
    rows = grid_search(base, earlier_closures())
    best = rows[0][1]
    log(f"stage 1 (cheap): E_ref = {best.E_ref:g} MPa, p_o = {best.p_o:g} MPa, cost {rows[0][0]:.3g}")
    return best, rows


# ------------------------------------------------------------------ stage 2: coarse spatial runs
def spatial_study_text(closures: Closures, scene_file: str) -> str:
    moduli = ", ".join(f'"{E:g} MPa"' for E in SPATIAL["moduli"])
    return (f'[study]\nname = "paper-calibration"\nbase = "{scene_file}"\n'
            f'seeds = [{", ".join(str(s) for s in SPATIAL["seeds"])}]\nseed_keys = ["ligand.seed"]\n\n'
            f'[set]\nmesh.cell_size = "{SPATIAL["cell_size"]:g} um"\ntime.end = "{SPATIAL["end"]:g} s"\n'
            'output.snapshot_times = []\noutput.figures = false\noutput.vtu = false\n\n'
            f'[grid]\nparameters.young_modulus = [{moduli}]\n')


def spatial_stage_round(closures: Closures, folder: Path, workers: int = 2) -> dict:
    """Run the coarse spatial check of ``closures`` into ``folder`` (resumable) and reduce it: per E the
    mean and 95 % CI over the seeds of max phi - 1 (after the creep), the activation time and the end of
    the last interval with phi_Lo above the lifespan threshold."""
    from fipy_rafts.study import load_study
    from fipy_rafts.sweep import read_summary, run_study

    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scene.toml").write_text(scene_with(closures).to_toml())
    (folder / "calibration-study.toml").write_text(spatial_study_text(closures, "scene.toml"))
    study = load_study(folder / "calibration-study.toml")
    run_study(study, folder / "sweep", workers=workers, figure=False)
    rows = [r for r in read_summary(folder / "sweep" / "summary.csv") if r.get("status") == "completed"]
    out = {}
    for E in SPATIAL["moduli"]:
        sel = [r for r in rows if abs(r["parameters.young_modulus"] - E) < 1e-9]

        def stat(key, shift=0.0):
            return fr_mean_ci([r[key] - shift for r in sel if isinstance(r.get(key), float)])

        out[E] = {"n": len(sel), "thickening": stat("max_phi_after_creep", 1.0),
                  "activation": stat("activation_time"), "gone": stat("raft_lifespan_end")}
    return out


def fr_mean_ci(values):
    from fipy_rafts.statistics import mean_confidence_interval
    return mean_confidence_interval(values)


def spatial_residuals(spatial: dict) -> dict:
    e2, e13 = spatial[2.0], spatial[13.0]
    gone = e2["gone"][0]
    return {"thickening_E2": e2["thickening"][0] - TARGETS["thickening_E2"],
            "thickening_E13": e13["thickening"][0] - TARGETS["thickening_E13"],
            "activation_E2": e2["activation"][0] - TARGETS["activation_E2"],
            # nearly gone by 800 s: only a later end counts (no rafts at all: NaN, not a fit)
            "gone_E2": max(0.0, gone - TARGETS["gone_E2"]) if math.isfinite(gone) else math.nan}


def within_tolerance(res: dict) -> bool:
    return all(math.isfinite(v) and abs(v) <= TOLERANCES[k] for k, v in res.items())


def cheap_jacobian(closures: Closures, base=None) -> np.ndarray:
    """d(thickening E2, thickening E13, activation, return time)/d(E_ref, p_o, Q, theta) of the cheap models
    (forward differences), block diagonal: the mechanics block from the raft cores, the kinetics block
    from the well-mixed model (the return time of xi to xi0 stands for the end of the soft rafts)."""
    steps = {"E_ref": 0.5, "p_o": 0.02, "Q": 0.01, "theta": 2.0}

    def values(c):
        ev = evaluate(c, base=base)
        return np.array([ev["per_E"][2.0]["thickening"], ev["per_E"][13.0]["thickening"],
                         ev["activation_time"], ev["return_time"]])

    v0 = values(closures)
    J = np.zeros((4, 4))
    for j, (name, h) in enumerate(steps.items()):
        J[:, j] = (values(dataclasses.replace(closures, **{name: getattr(closures, name) + h})) - v0) / h
    J[:2, 2:] = 0.0
    J[2:, :2] = 0.0
    return J


def space_mapping_step(closures: Closures, res: dict) -> Closures:
    r = np.array([res["thickening_E2"], res["thickening_E13"], res["activation_E2"],
                  res["gone_E2"] if math.isfinite(res["gone_E2"]) else 0.0])
    dx = -np.linalg.lstsq(cheap_jacobian(closures), r, rcond=None)[0]
    return Closures(E_ref=round(closures.E_ref + dx[0], 1), p_o=round(max(closures.p_o + dx[1], 0.0), 3),
                    Q=round(closures.Q + dx[2], 3), theta=round(closures.theta + dx[3], 1))


def spatial_stage(start: Closures, output: Path, workers: int = 2, rounds: int = 3, log=print):
    history = []
    closures = start
    for k in range(rounds):
        spatial = spatial_stage_round(closures, output / f"round-{k + 1}", workers)
        res = spatial_residuals(spatial)
        history.append({"closures": dataclasses.asdict(closures), "spatial": _jsonable(spatial), "residuals": res})
        log(f"stage 2, round {k + 1}: {closures}: " + ", ".join(f"{n} {v:+.3g}" for n, v in res.items()))
        if within_tolerance(res):
            return closures, history
        closures = space_mapping_step(closures, res)
    return closures, history


def _jsonable(spatial):
    return {f"{E:g}": {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()} for E, d in spatial.items()}


# ------------------------------------------------------------------ report
def achieved(ev) -> dict:
    """The cheap-model numbers of the table (plain floats, JSON-ready)."""
    per = ev["per_E"]

    def core(E, key):
        c = per[E].get("core")
        return float(c[key]) if c else math.nan

    return {
        "activation_time": ev["activation_time"], "peak_mean_xi": ev["peak_xi"], "return_time": ev["return_time"],
        "core_phi_E2": core(2.0, "phi_core"), "core_phi_E13": core(13.0, "phi_core"),
        "rest_phi_E2": per[2.0]["phi_rest"], "rest_phi_E13": per[13.0]["phi_rest"],
        "snap_margin_E13": core(13.0, "margin_core"),
        "rest_stable": all(d["rest_growth"] <= 0 for d in per.values()),
        "rafts_form": all(d["peak_growth"] > 0 for d in per.values()),
    }


def table(cheap: dict, spatial: dict) -> str:
    """Targets against the cheap models and the coarse spatial runs (mean ± 95 % CI over the seeds)."""
    def pm(stat, fmt):
        m, h = stat
        return fmt.format(m) + (f" ± {fmt.format(h)}" if math.isfinite(h) else "")

    s2, s13 = spatial["2"], spatial["13"]
    rows = [
        ("max φ − 1, E = 2 MPa (Fig. 3A)", "≈ 0.20 (20–50 %)", f"{cheap['core_phi_E2'] - 1:.3f} (core)",
         pm(s2["thickening"], "{:.3f}")),
        ("max φ − 1, E = 13 MPa (Fig. 3A)", "≈ 0.50, > E = 2", f"{cheap['core_phi_E13'] - 1:.3f} (core)",
         pm(s13["thickening"], "{:.3f}")),
        ("GPCR activation, E = 2 MPa [s] (Fig. 3B)", "≈ 430", f"{cheap['activation_time']:.0f} (well-mixed)",
         pm(s2["activation"], "{:.0f}")),
        ("φ_Lo last above 0.05, E = 2 MPa [s] (Fig. 4)", "≤ 800 (nearly gone by 800 s)",
         f"ξ back to ξ⁰ at {cheap['return_time']:.0f} (well-mixed)", pm(s2["gone"], "{:.0f}")),
        ("GPCR activation, E = 13 MPa [s]", "later than soft (not fitted)", "—", pm(s13["activation"], "{:.0f}")),
        ("rest φ, E = 2 / 13 MPa", "areal stretch ≈ 5 % (not fitted)",
         f"{cheap['rest_phi_E2']:.3f} / {cheap['rest_phi_E13']:.3f}", "—"),
        ("rest state stable, rafts form at the peak (E = 2–13 MPa)", "yes",
         "yes" if cheap["rest_stable"] and cheap["rafts_form"] else "NO", "—"),
    ]
    lines = ["| quantity | paper | cheap models | coarse spatial runs (3 seeds) |", "|---|---|---|---|"]
    lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    return "\n".join(lines)


def write_base(closures: Closures, path: Path = BASE):
    text = REFERENCE.read_text()
    data = tomllib.loads(text)
    header = (
        "# Calibrated base scene of the paper studies (runs/paper/*.toml), written by runs/paper/calibrate.py\n"
        "# (issue 18): runs/convergence.toml with the closures of Figs 3-5 fitted jointly (cheap models, then coarse\n"
        "# spatial runs in the loop; runs/paper/README.md has the table) and the law of Figs 3-4 as the paper\n"
        "# states it (Newtonian, 100 Pa s). Do not edit by hand: rerun\n"
        "#   python runs/paper/calibrate.py\n"
        f"#   coupling_reference_modulus = {closures.E_ref:g} MPa\n"
        f"#   outer_pressure             = {closures.p_o:g} MPa  (Figs 3-5; Fig. 7 sets the paper's 0.8 MPa)\n"
        f"#   ligand.amount_ratio        = {closures.Q:g}\n"
        f"#   ligand.kernel_scale        = {closures.theta:g} s\n"
        f"#   density_ratio              = {DENSITY_RATIO:g} (kept: K_r = 1)\n\n")
    parameters = {**data["parameters"], "coupling_reference_modulus": f"{closures.E_ref:g} MPa",
                  "outer_pressure": f"{closures.p_o:g} MPa", "density_ratio": DENSITY_RATIO}
    viscosity = {"law": LAW["law"], "eta0": f"{LAW['eta0'] * 1e6:g} Pa*s", "tau": data["viscosity"]["tau"]}
    body = (
        "[scene]\n"
        "name = \"paper-base\"\n"
        "model = \"full\"\n"
        "description = \"calibrated base scene of the paper studies (runs/paper/calibrate.py)\"\n\n"
        f"[mesh]\n{_table(data['mesh'])}\n"
        f"[parameters]\n{_table(parameters)}\n"
        f"[viscosity]\n{_table(viscosity)}\n"
        f"[ligand]\n{_table({**data['ligand'], 'amount_ratio': closures.Q, 'kernel_scale': f'{closures.theta:g} s'})}\n"
        f"[initial]\n{_table(data['initial'])}\n"
        f"[time]\n{_table(data['time'])}\n"
        f"[solver]\n{_table(data['solver'])}\n"
        f"[output]\n{_table(data['output'])}")
    path.write_text(header + body)
    return path


def _table(d: dict) -> str:
    def val(v):
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)
    return "".join(f"{k} = {val(v)}\n" for k, v in d.items())


def stored_closures(path: Path = BASE) -> Closures:
    scene = fr.load_scene(path)
    return Closures(E_ref=scene.parameters.coupling_reference_modulus, p_o=scene.parameters.outer_pressure,
                    Q=scene.ligand.amount_ratio, theta=scene.ligand.kernel_scale)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true",
                    help="rerun both stages and compare with base.toml (writes nothing; exit 1 if it differs)")
    ap.add_argument("--cheap", action="store_true", help="stage 1 only: print its optimum, write nothing")
    ap.add_argument("--workers", type=int, default=2, help="dask workers of the spatial stage (default 2)")
    ap.add_argument("--output", default="results/paper-calibration",
                    help="folder of the spatial runs (resumable; default results/paper-calibration)")
    args = ap.parse_args(argv)
    t0, c0 = time.perf_counter(), time.process_time()
    start, rows = cheap_stage()
    print("the five best (E_ref, p_o) of stage 1: " + "; ".join(
        f"{c.E_ref:g} MPa, {c.p_o:g} MPa: cost {k:.3g}" for k, c, _ in rows[:5]))
    print(f"(stage 1: {time.perf_counter() - t0:.0f} s wall, {time.process_time() - c0:.0f} s CPU)")
    if args.cheap:
        return 0
    best, history = spatial_stage(start, Path(args.output), workers=args.workers)
    ev = evaluate(best)
    cheap = achieved(ev)
    print(f"\ncalibrated: E_ref = {best.E_ref:g} MPa, p_o = {best.p_o:g} MPa, Q_L/Q = {best.Q:g}, "
          f"theta = {best.theta:g} s ({len(history)} spatial round(s))")
    print(table(cheap, history[-1]["spatial"]))
    print(f"\n({time.perf_counter() - t0:.0f} s wall, {time.process_time() - c0:.0f} s CPU in this process; "
          "the spatial runs' CPU is in their provenance)")
    record = {"closures": dataclasses.asdict(best), "stage1": dataclasses.asdict(start),
              "cheap": cheap, "cheap_residuals": cheap_residuals(ev), "spatial_rounds": history,
              "targets": TARGETS, "tolerances": TOLERANCES, "spatial_settings": {**SPATIAL, "seeds": list(SPATIAL["seeds"])}}
    if args.check:
        stored = stored_closures()
        same = dataclasses.astuple(stored) == dataclasses.astuple(best)
        print(f"stored in {BASE.name}: {stored}; recomputed {'equal' if same else 'DIFFERENT'}")
        return 0 if same else 1
    write_base(best)
    CALIBRATION.write_text(json.dumps(record, indent=1, default=float) + "\n")
    print(f"wrote {BASE.name} and {CALIBRATION.name} in {HERE.name}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
