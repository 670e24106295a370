"""One joint calibration of the open closures (issue 12, item 4), with cheap models only.

    OMP_NUM_THREADS=1 python runs/paper/calibrate.py            # search, table, write runs/paper/base.toml
    OMP_NUM_THREADS=1 python runs/paper/calibrate.py --check    # recompute the stored values, write nothing

Cost: about 2.5 min on one core (some 150 evaluations of the cheap models below, no spatial run).

The closures the paper leaves open (model guide §4), and only these, are fitted:

    E_ref     parameters.coupling_reference_modulus (w_i = w_i^table E / E_ref)
    r         parameters.density_ratio (rho_P/rho_L of the K_r mixture rule)
    Q         ligand.amount_ratio (Q_L/Q)
    theta     ligand.kernel_scale (Gamma kernel, shape k = 2 kept)

The spot pattern (count, radius) is not fitted: the well-mixed and two-phase models below do not see it
(CH diffusion evens xi out before the burst); the phi_Ld study varies it.

Cheap models (fipy_rafts.wellmixed, fipy_rafts.stability):

1. Kinetics: the well-mixed ODEs give mean xi(t), zeta(t); the GPCR activation time is the peak of mean xi.
   The kinetics do not depend on E_ref or r (reactions see no mechanics), so Q and theta set it alone.
2. Raft cores: the phases that coexist at the mean composition. Each phase carries the homogeneous membrane
   balance G (J0 - J0^-2) + W/J0 = p_o/K_r (model guide §9) at its own composition, and
   g(xi, zeta) = f(xi) + f(zeta) + min_J0 [G/2 (tr C - 3) - W (phi - 1) - (p_o/K_r) ln J0] is the bulk free
   energy whose gradient is the model's mu_i = f'(n_i) - w_i (phi - 1). Its lower convex hull (the common
   tangent plane) gives the coexisting phases and, by the lever rule, their area fractions. The richest phase
   is the raft core: its phi, J0, tr C, K_r, eta/eta0 = K_r (1 + tau (tr C - 3)) (the raft viscosity of the
   time series, at the core) and the area-stiffness margin G (1 + 2/J0^3) - W/J0^2 (snap-through at 0).
   The phase fractions times the raft selector (1 + tanh(chi (phi - phi_bar)))/2 give the proxy of phi_Lo(t).
   The phases are free (incoherent) and K_r enters only through p_o/K_r (the stationary state has K_r mu
   uniform, not mu); against spatial runs the core phi agrees to 2-5 % (README, "Reproducing the paper").
3. Linear stability (fipy_rafts.stability.fastest_mode): the rest state must be stable and the state at
   the peak of mean xi unstable (rafts form) at every E of the studies.

Objective: the squared scaled misfits of TARGETS (paper, model guide §8; zero inside a range), plus penalties
for the constraints. Search: a grid over (E_ref, r) at the reference ligand, a least-squares fit of (Q, theta)
(activation time and peak phi_Lo), then the grid again at the fitted ligand. `--check` repeats the search and
exits 1 if the result differs from base.toml.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
from scipy.optimize import brentq, least_squares

import fipy_rafts as fr
from fipy_rafts.stability import fastest_mode

HERE = Path(__file__).resolve().parent
REFERENCE = HERE.parent / "reference.toml"
BASE = HERE / "base.toml"
STUDY_MODULI = (2.0, 5.0, 8.0, 13.0)      # MPa, the E of studies A and B

#: the paper's numbers (model guide §8) that the closures are fitted to
TARGETS = {
    "activation_time": 430.0,          # s, peak of mean xi, eta = 100 Pa s (§8.2)
    "core_phi": (1.25, 1.5),           # raft-core phi at E = 5 MPa: the phi at which the law gives 4-10x (§8.1, §8.4)
    "raft_viscosity": (4.0, 10.0),     # eta_raft/eta0 at peak activity, tau0, E = 5 MPa (§8.4)
    "thickening": (0.2, 0.5),          # phi_core/phi_rest - 1 at E = 2 and 13 MPa, growing with E (§8.1)
    "peak_phi_Lo": 0.25,               # E = 5 MPa: phi_Ld = 0.75, the middle of the phi_Ld figure's span 0.5-1 (§8.6)
}
GRID_EREF = tuple(float(e) for e in range(10, 23))
GRID_R = (1.0, 1.15, 1.35, 1.5)
CORE_MODULI = (2.0, 5.0, 13.0)         # E at which the cores are constructed (the ends and the reference)


#: the package's homogeneous elastic state J0(G, p_o, W, K_r) (model guide §9): fipy_rafts.homogeneous_J0, named
#: homogeneous_stretch in earlier versions of the package (the one place this script names it)
homogeneous_J0 = getattr(fr, "homogeneous_J0", None) or fr.homogeneous_stretch


# ------------------------------------------------------------------ the scene with given closures
@dataclasses.dataclass(frozen=True)
class Closures:
    E_ref: float        # MPa
    r: float            # rho_P / rho_L
    Q: float            # Q_L / Q
    theta: float        # s

    def overrides(self) -> dict:
        return {"parameters": {"coupling_reference_modulus": self.E_ref, "density_ratio": self.r},
                "ligand": {"amount_ratio": self.Q, "kernel_scale": self.theta}}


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


# ------------------------------------------------------------------ the joint evaluation
_HULLS: dict = {}


def coexistence_of(scene) -> "Coexistence":
    """Coexistence of a scene, cached by the values it depends on (not the ligand)."""
    P = scene.parameters
    key = (P.young_modulus, P.coupling_reference_modulus, P.density_ratio, P.outer_pressure)
    if key not in _HULLS:
        _HULLS[key] = Coexistence(scene)
    return _HULLS[key]


def evaluate(closures: Closures, base=None, kin=None) -> dict:
    """Every calibration observable of one closure set.

    Per E of CORE_MODULI: the raft core (the richest phase at the peak of the well-mixed mean xi), its
    thickening over the rest state, the lever-rule phi_Lo(t) every 10 s (peak, time above the lifespan
    threshold, last time above it). Per E of STUDY_MODULI: the rest-state and peak-state growth rates.
    """
    scene5 = scene_with(closures, base=base)
    kin = kin or kinetics(scene5)
    out = {"closures": closures, "activation_time": kin["activation_time"], "peak_xi": kin["peak_xi"]}
    t, xi, zeta = kin["t"], kin["xi"], kin["zeta"]
    every = slice(0, None, 10)
    per_E = {}
    for E in STUDY_MODULI:
        s = scene_with(closures, E, base=base)
        d = {"rest_growth": rest_growth(s, s.initial.xi), "peak_growth": rest_growth(s, kin["peak_xi"])}
        if E in CORE_MODULI:
            co = coexistence_of(s)
            core = raft_core(s, kin["peak_xi"], kin["zeta_at_peak"], co)
            tt = t[every]
            lo = np.array([_phi_lo(s, co, x, z) for x, z in zip(xi[every], zeta[every])])
            above = lo > s.observables.lifespan_threshold
            phi_rest = 1.0 / homogeneous_J0(s.parameters.shear_modulus, s.parameters.outer_pressure)
            d.update(core=core, phi_rest=phi_rest,
                     thickening=(core["phi_core"] / phi_rest - 1) if core else 0.0,
                     peak_phi_Lo=float(lo.max()), lifespan=float(above.sum() * (tt[1] - tt[0])),
                     gone=float(tt[above][-1]) if above.any() else math.nan)
        per_E[E] = d
    out["per_E"] = per_E
    return out


def _phi_lo(scene, co, xi_mean, zeta_mean):
    """Lever-rule phi_Lo: the phases' area fractions times the raft selector at their phi."""
    obs = scene.observables
    total = 0.0
    for x, z, frac in co.phases(xi_mean, zeta_mean):
        phi = float(bulk_phase(scene, x, z)["phi"])
        total += frac * 0.5 * (1 + math.tanh(obs.raft_sharpness * (phi - obs.raft_threshold)))
    return total


def residuals(ev) -> dict:
    """Scaled misfits of TARGETS (0 inside a target range) and the constraint penalty."""
    def band(x, lo, hi, scale):
        if x is None or not math.isfinite(x):
            return 10.0
        return (lo - x) / scale if x < lo else (x - hi) / scale if x > hi else 0.0

    e2, e5, e13 = (ev["per_E"][E] for E in CORE_MODULI)
    c5 = e5["core"]
    r = {"activation_time": (ev["activation_time"] - TARGETS["activation_time"]) / 20.0,
         "core_phi": band(c5["phi_core"] if c5 else None, *TARGETS["core_phi"], 0.05),
         "raft_viscosity": band(math.log(c5["eta_core"]) if c5 and c5["eta_core"] > 0 else None,
                                *map(math.log, TARGETS["raft_viscosity"]), 0.2),
         "thickening_E2": band(e2["thickening"], *TARGETS["thickening"], 0.05),
         "thickening_E13": band(e13["thickening"], *TARGETS["thickening"], 0.05),
         "peak_phi_Lo": (e5["peak_phi_Lo"] - TARGETS["peak_phi_Lo"]) / 0.05}
    pen = 0.0
    for E, d in ev["per_E"].items():
        pen += 10.0 * (d["rest_growth"] > 0)           # the rest state must be stable
        pen += 10.0 * (d["peak_growth"] <= 0)          # rafts must form at the peak
    for d in (e2, e5, e13):
        pen += 10.0 * bool(d["core"] and (d["core"]["snap"] or d["core"]["at_edge"]))  # no snap-through
    pen += 10.0 * (e13["thickening"] <= e2["thickening"])   # thickening grows with E
    r["constraints"] = pen
    return r


def cost(ev) -> float:
    return float(sum(v * v for v in residuals(ev).values()))


# ------------------------------------------------------------------ the search
def fit_ligand(base, closures: Closures) -> Closures:
    """Q and theta: least squares on the activation time and the peak phi_Lo at E = 5 MPa."""
    def fun(x):
        c = dataclasses.replace(closures, Q=float(x[0]), theta=float(x[1]))
        r = residuals(evaluate(c, base=base))
        return [r["activation_time"], r["peak_phi_Lo"]]
    sol = least_squares(fun, [closures.Q, closures.theta], bounds=([0.2, 60.0], [1.0, 400.0]),
                        x_scale=[0.05, 10.0], diff_step=[1e-2, 1e-2], xtol=1e-4, ftol=1e-4, max_nfev=30)
    return dataclasses.replace(closures, Q=round(float(sol.x[0]), 3), theta=round(float(sol.x[1]), 1))


def grid_search(base, closures: Closures):
    """Every (E_ref, r) of the grid at the ligand of ``closures``: [(cost, closures, evaluation)], best first."""
    kin = kinetics(scene_with(closures, base=base))
    rows = []
    for E_ref in GRID_EREF:
        for r in GRID_R:
            c = dataclasses.replace(closures, E_ref=E_ref, r=r)
            ev = evaluate(c, base=base, kin=kin)
            rows.append((cost(ev), c, ev))
    rows.sort(key=lambda x: x[0])
    return rows


def search(log=print):
    """Grid over (E_ref, r) at the reference ligand, fit (Q, theta), grid again: the calibrated closures."""
    base = fr.load_scene(REFERENCE)
    P, lig = base.parameters, base.ligand
    start = Closures(E_ref=P.coupling_reference_modulus, r=P.density_ratio, Q=lig.amount_ratio,
                     theta=lig.kernel_scale)
    rows = grid_search(base, start)
    log(f"grid at the reference ligand: best E_ref = {rows[0][1].E_ref:g} MPa, r = {rows[0][1].r:g}, "
        f"cost {rows[0][0]:.3g}")
    best = fit_ligand(base, rows[0][1])
    log(f"ligand: Q_L/Q = {best.Q:g}, theta = {best.theta:g} s")
    rows = grid_search(base, best)
    log(f"grid at the fitted ligand: best E_ref = {rows[0][1].E_ref:g} MPa, r = {rows[0][1].r:g}, "
        f"cost {rows[0][0]:.3g}")
    return rows[0][1], rows


# ------------------------------------------------------------------ report
def achieved(ev) -> dict:
    """The numbers of the table (plain floats, JSON-ready)."""
    per = ev["per_E"]

    def core(E, key):
        c = per[E].get("core")
        return float(c[key]) if c else math.nan

    return {
        "activation_time": ev["activation_time"],
        "peak_mean_xi": ev["peak_xi"],
        "core_phi_E5": core(5.0, "phi_core"),
        "core_xi_E5": core(5.0, "xi_core"), "core_zeta_E5": core(5.0, "zeta_core"),
        "core_trC_E5": core(5.0, "trC_core"), "core_Kr_E5": core(5.0, "Kr_core"),
        "raft_viscosity_E5": core(5.0, "eta_core"), "matrix_viscosity_E5": core(5.0, "eta_matrix"),
        "core_phi_E2": core(2.0, "phi_core"), "core_phi_E13": core(13.0, "phi_core"),
        "thickening_E2": per[2.0]["thickening"], "thickening_E5": per[5.0]["thickening"],
        "thickening_E13": per[13.0]["thickening"],
        "snap_margin_E13": core(13.0, "margin_core"),
        "peak_phi_Lo_E5": per[5.0]["peak_phi_Lo"],
        "lifespan_E2": per[2.0]["lifespan"], "lifespan_E5": per[5.0]["lifespan"],
        "lifespan_E13": per[13.0]["lifespan"], "gone_E5": per[5.0]["gone"],
        "rest_stable": all(d["rest_growth"] <= 0 for d in per.values()),
        "rafts_form": all(d["peak_growth"] > 0 for d in per.values()),
    }


#: (label, paper, key, format) of the calibration table
ROWS = (
    ("GPCR activation, peak of well-mixed mean ξ [s]", "≈ 430 (fitted)", "activation_time", "{:.0f}"),
    ("raft-core φ, E = 5 MPa", "1.25–1.5 (fitted)", "core_phi_E5", "{:.3f}"),
    ("η_raft/η0 at the core, K_r (1 + τ (tr C − 3)), E = 5 MPa", "4–10 (fitted)", "raft_viscosity_E5", "{:.2f}"),
    ("thickening φ_core/φ_rest − 1, E = 2 MPa", "0.2–0.5 (fitted)", "thickening_E2", "{:.2f}"),
    ("thickening φ_core/φ_rest − 1, E = 13 MPa", "0.2–0.5, > E = 2 (fitted)", "thickening_E13", "{:.2f}"),
    ("peak φ_Lo (lever rule × selector), E = 5 MPa", "φ_Ld 0.5–1 (fitted: 0.25)", "peak_phi_Lo_E5", "{:.2f}"),
    ("raft-core φ, E = 2 / 13 MPa", "—", ("core_phi_E2", "core_phi_E13"), "{:.3f}"),
    ("raft core ξ, ζ, K_r, E = 5 MPa", "—", ("core_xi_E5", "core_zeta_E5", "core_Kr_E5"), "{:.2f}"),
    ("η/η0 of the matrix, E = 5 MPa", "—", "matrix_viscosity_E5", "{:.2f}"),
    ("snap-through margin G(1 + 2/J0³) − W/J0², core, E = 13 MPa [MPa]", "> 0", "snap_margin_E13", "{:.2f}"),
    ("lever-rule lifespan, E = 2 MPa [s]", "≈ 10 (not fitted)", "lifespan_E2", "{:.0f}"),
    ("lever-rule lifespan, E = 13 MPa [s]", "≈ 100 (not fitted)", "lifespan_E13", "{:.0f}"),
    ("rafts gone (lever φ_Lo < 0.05), E = 5 MPa [s]", "≈ 800 (not fitted)", "gone_E5", "{:.0f}"),
    ("rest state stable, E = 2–13 MPa", "yes", "rest_stable", "{}"),
    ("rafts form at the peak (unstable), E = 2–13 MPa", "yes", "rafts_form", "{}"),
)


def table(values: dict, reference: dict | None = None) -> str:
    def fmt(vals, key, f):
        keys = key if isinstance(key, tuple) else (key,)
        out = []
        for k in keys:
            v = vals.get(k)
            if isinstance(v, bool):
                out.append("yes" if v else "NO")
            elif v is None or (isinstance(v, float) and not math.isfinite(v)):
                out.append("—")
            else:
                out.append(f.format(v))
        return " / ".join(out)

    lines = ["| quantity (cheap models) | paper | reference scene | calibrated base |", "|---|---|---|---|"]
    for label, paper, key, f in ROWS:
        ref = fmt(reference, key, f) if reference else "—"
        lines.append(f"| {label} | {paper} | {ref} | {fmt(values, key, f)} |")
    return "\n".join(lines)


def write_base(closures: Closures, path: Path = BASE):
    text = REFERENCE.read_text()
    data = tomllib.loads(text)
    header = (
        "# Calibrated base scene of the paper studies (runs/paper/*.toml), written by runs/paper/calibrate.py\n"
        "# (issue 12, item 4): the reference scene with the four open closures chosen jointly by cheap models\n"
        "# (well-mixed kinetics, a two-phase raft-core construction, linear stability); the table of targets\n"
        "# against achieved values is in the README (\"Reproducing the paper\"). Do not edit by hand: rerun\n"
        "#   python runs/paper/calibrate.py\n"
        f"#   coupling_reference_modulus = {closures.E_ref:g} MPa   (reference scene: "
        f"{data['parameters']['coupling_reference_modulus']})\n"
        f"#   density_ratio              = {closures.r:g}        (reference scene: "
        f"{data['parameters'].get('density_ratio', 1.35)})\n"
        f"#   ligand.amount_ratio        = {closures.Q:g}       (reference scene: {data['ligand']['amount_ratio']})\n"
        f"#   ligand.kernel_scale        = {closures.theta:g} s     (reference scene: "
        f"{data['ligand']['kernel_scale']})\n"
        "# Everything else is runs/reference.toml.\n\n")
    parameters = {**data["parameters"], "coupling_reference_modulus": f"{closures.E_ref:g} MPa",
                  "density_ratio": closures.r}
    body = (
        "[scene]\n"
        "name = \"paper-base\"\n"
        "model = \"full\"\n"
        "description = \"calibrated base scene of the paper studies (runs/paper/calibrate.py)\"\n\n"
        f"[mesh]\n{_table(data['mesh'])}\n"
        f"[parameters]\n{_table(parameters)}\n"
        f"[viscosity]\n{_table(data['viscosity'])}\n"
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


CALIBRATION = HERE / "calibration.json"


def stored_closures(path: Path = BASE) -> Closures:
    scene = fr.load_scene(path)
    return Closures(E_ref=scene.parameters.coupling_reference_modulus, r=scene.parameters.density_ratio,
                    Q=scene.ligand.amount_ratio, theta=scene.ligand.kernel_scale)


def reference_closures() -> Closures:
    return stored_closures(REFERENCE)


def main(argv=None) -> int:
    import json
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true",
                    help="rerun the search and compare with base.toml and calibration.json (writes nothing)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    best, rows = search()
    ev, ev_ref = evaluate(best), evaluate(reference_closures())
    values, ref_values = achieved(ev), achieved(ev_ref)
    print(f"\ncalibrated: E_ref = {best.E_ref:g} MPa, r = {best.r:g}, Q_L/Q = {best.Q:g}, theta = {best.theta:g} s")
    print("residuals: " + ", ".join(f"{k} {v:+.2f}" for k, v in residuals(ev).items()))
    print(table(values, ref_values))
    print("\nthe five best (E_ref, r) of the last grid: " + "; ".join(
        f"{c.E_ref:g} MPa, {c.r:g}: cost {k:.3g}" for k, c, _ in rows[:5]))
    for E in CORE_MODULI:   # the lifespan no closure of the grid brings to the paper's 10-100 s
        life = [e["per_E"][E]["lifespan"] for _, _, e in rows if e["per_E"][E]["lifespan"] > 0]
        print(f"lever-rule lifespan at E = {E:g} MPa over the last grid: " +
              (f"{min(life):.0f}-{max(life):.0f} s where rafts form, none in {len(rows) - len(life)} of {len(rows)}"
               if life else f"no rafts in any of {len(rows)}"))
    tau = fr.load_scene(REFERENCE).viscosity.tau
    print("\nwhat the law needs on a homogeneous state (eta/eta0 = K_r (1 + tau (tr C - 3))):")
    needs = []
    for ratio in (4.0, 10.0):
        for kr in sorted({1.0, values["core_Kr_E5"], ref_values["core_Kr_E5"]}):
            n = law_needs(tau, ratio, kr)
            needs.append(n)
            print(f"  {ratio:g}x with K_r = {kr:.3f}: tr C = {n['trC']:.4f}, J0 = {n['J0']:.4f}, phi = {n['phi']:.4f}")
    print(f"\n({time.perf_counter() - t0:.1f} s)")
    record = {"closures": dataclasses.asdict(best), "achieved": values, "reference_scene": ref_values,
              "residuals": residuals(ev), "targets": {k: v for k, v in TARGETS.items()}, "law_needs": needs}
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
