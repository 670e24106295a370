"""Linear stability of a uniform state: the dispersion relation behind ``fipy-rafts analyze``.

Perturb a uniform state (ξ, ζ) by δn_j exp(s t + i k·x).  Linearised about
the undeformed membrane, the mechanics gives the heterogeneous thickening
δφ ≈ Σ_j w_j δn_j / (4 G̃) with G̃ = G + η s (Kelvin–Voigt; model guide §2, §6),
so with A_ij(s) = f″(n_i) δ_ij − w_i w_j / (4 G̃) the chemical potentials are
δμ_i = Σ_j (A_ij + γ k² δ_ij) δn_j.  The flux ∇·(L_i ∇(K_r μ_i)) then gives

    s δn = M(s, k) δn,
    M_ij = −k² L_i [ K_r (A_ij(s) + γ k² δ_ij) + m · μ⁰_i K_r′ ]

where K_r′ = ∂K_r/∂ξ = ∂K_r/∂ζ, μ⁰_i = f′(n_i) − w_i (φ⁰ − 1) is the base
chemical potential with φ⁰ the homogeneous state of the base (outer pressure
and W = Σ w_i (n_i − n_i⁰) included, :func:`homogeneous.homogeneous_J0`), and m = 1
keeps the remodelling ("morphotaxis") part of the flux (model guide §6; the
relation without it: ``morphotaxis=False``).  Reactions (rates ~1e-3 s⁻¹) are
left out: they are 10⁴–10⁷ times slower than the pattern-forming modes.

The growth rate at wavenumber k is the largest real root s of
s = λ_max(M(s, k)).  Without viscosity it is λ_max(M(0, k)).  With viscosity
the coupling weakens as s grows, so for λ_max(M(0, k)) > 0 the root lies in
(0, λ_max(M(0, k))] and is found by bisection (vectorised over k); a mode
stable without viscosity stays stable with it.

Mesh resolution: the fastest wavelength λ* = 2π/k* is compared with the
scene's cell size h; fewer than :data:`MIN_CELLS_PER_WAVELENGTH` cells per
wavelength means the pattern (and any result) is set by the mesh.
"""
from __future__ import annotations

import math

import numpy as np

from .double_well import double_well_curvature, double_well_derivative
from .kinetics import (remodelling_jacobian, thickening,
                       remodelling_jacobian_derivative)
from .errors import SceneError
from .viscosity import make_law
from .homogeneous import homogeneous_J0

__all__ = ["growth_matrix", "growth_rate", "fastest_mode", "analyze_scene", "format_report", "rest_state",
           "check_rest_state", "rest_phi_and_creep_time", "MIN_REST_STRETCH",
           "MIN_CELLS_PER_WAVELENGTH", "GrowthRateLimit", "LINEAR_GRADIENT_LIMIT"]

#: cells per fastest wavelength below which the analysis warns
MIN_CELLS_PER_WAVELENGTH = 8.0


def growth_matrix(physics, xi, zeta, k, *, xi0, zeta0, effective_shear=None, morphotaxis=True):
    """M(s, k) for an array of wavenumbers ``k`` (shape (..., 2, 2)).

    ``effective_shear`` is G̃ = G + η s (array broadcastable to ``k``); None means G.
    """
    k = np.asarray(k, dtype=float)
    G = physics.shear_modulus
    Gt = G if effective_shear is None else np.asarray(effective_shear, dtype=float)
    w = np.array(physics.couplings)
    if not physics.include_zeta:
        w = np.array([w[0], 0.0])
    n = np.array([xi, zeta])
    L = np.array([physics.mobility_xi, physics.mobility_zeta])
    if physics.mobility_law == "degenerate":
        L = L * n * (1 - n)
    eps, gam = physics.epsilon, physics.gamma
    kr = remodelling_jacobian(xi, zeta, physics.density_ratio, xi0, zeta0)
    dkr = remodelling_jacobian_derivative(xi, zeta, physics.density_ratio, xi0, zeta0)
    W0 = thickening(xi, zeta, w[0], w[1], xi0, zeta0)
    phi0 = 1.0 / homogeneous_J0(G, physics.outer_pressure, W0, kr)
    mu0 = double_well_derivative(n, eps) - w * (phi0 - 1.0)
    k2 = k[..., None, None] ** 2
    Gt = np.broadcast_to(Gt, k.shape)[..., None, None]
    A = np.diag(double_well_curvature(n, eps)) - np.outer(w, w) / (4 * Gt)
    M = -k2 * L[:, None] * (kr * (A + gam * k2 * np.eye(2)) + (mu0[:, None] * dkr if morphotaxis else 0.0))
    if not physics.include_zeta:
        M[..., 1, :] = 0.0
        M[..., :, 1] = 0.0
        M[..., 1, 1] = -np.inf  # ζ frozen: no mode
    return M


def _lambda_max(M):
    """Largest real part of the eigenvalues of the 2×2 matrices ``M`` (shape (..., 2, 2)).

    In closed form, λ = h ± √d with h = (a + d₂)/2 and d = ((a − d₂)/2)² + b c: the real part
    is h + √d for d ≥ 0 and h for a complex pair (20× faster than a batched LAPACK call on
    these small matrices; the same values to rounding, ~1e-16 relative).
    """
    if np.isinf(M).any():
        return np.real(M[..., 0, 0])
    a, b, c, d2 = M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1]
    h = 0.5 * (a + d2)
    disc = (0.5 * (a - d2)) ** 2 + b * c
    return h + np.sqrt(np.maximum(disc, 0.0))


def growth_rate(physics, xi, zeta, k, *, xi0, zeta0, viscosity=0.0, morphotaxis=True):
    """Largest growth rate s(k) (1/s) of the uniform state (ξ, ζ); ``viscosity`` η in MPa·s."""
    k = np.atleast_1d(np.asarray(k, dtype=float))
    kw = dict(xi0=xi0, zeta0=zeta0, morphotaxis=morphotaxis)
    s0 = _lambda_max(growth_matrix(physics, xi, zeta, k, **kw))
    if viscosity <= 0 or np.max(viscosity * np.maximum(s0, 0)) < 1e-13 * physics.shear_modulus:
        return s0
    G = physics.shear_modulus
    lo = np.zeros_like(s0)
    hi = np.maximum(s0, 0.0)
    unstable = s0 > 0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        f = mid - _lambda_max(growth_matrix(physics, xi, zeta, k, effective_shear=G + viscosity * mid, **kw))
        lo = np.where(f < 0, mid, lo)
        hi = np.where(f >= 0, mid, hi)
        if np.all(hi - lo <= 1e-12 * np.maximum(hi, 1e-300)):
            break
    return np.where(unstable, 0.5 * (lo + hi), s0)


def fastest_mode(physics, xi, zeta, *, xi0, zeta0, viscosity=0.0, morphotaxis=True, k_min=1e-3, k_max=1e6):
    """(k*, s*) maximising s(k) over k in [k_min, k_max] (1/µm, 1/s).

    A log-spaced grid, then a fine grid between the neighbours of the grid
    maximum and a parabola through the best three points (in log k).
    """
    kw = dict(xi0=xi0, zeta0=zeta0, viscosity=viscosity, morphotaxis=morphotaxis)
    k = np.logspace(math.log10(k_min), math.log10(k_max), 901)
    for _ in range(2):
        s = growth_rate(physics, xi, zeta, k, **kw)
        i = int(np.argmax(s))
        k = np.exp(np.linspace(math.log(k[max(i - 1, 0)]), math.log(k[min(i + 1, len(k) - 1)]), 201))
    s = growth_rate(physics, xi, zeta, k, **kw)
    i = int(np.clip(np.argmax(s), 1, len(k) - 2))
    x = np.log(k[i - 1:i + 2])
    y = s[i - 1:i + 2]
    denom = (y[0] - 2 * y[1] + y[2])
    lk = x[1] + 0.5 * (x[1] - x[0]) * (y[0] - y[2]) / denom if denom < 0 else x[1]
    kstar = float(np.exp(lk))
    return kstar, float(growth_rate(physics, xi, zeta, [kstar], **kw)[0])


#: smallest thickness stretch φ0 of the rest state that ``run`` accepts: below it the outer pressure
#: alone thins the membrane to under a quarter of its thickness (area stretch J0 > 4) before any
#: ligand acts (the paper's ranges E = 2-13 MPa, p_o = 0-1.2 MPa give φ0 >= 0.49)
MIN_REST_STRETCH = 0.25


def rest_state(physics) -> dict:
    """The homogeneous rest equilibrium G (J0 − J0⁻²) = p_o (W = 0, K_r = 1): p_o, J0, φ0 = 1/J0,
    and ``usable`` (φ0 >= :data:`MIN_REST_STRETCH`)."""
    G, p_o = physics.shear_modulus, physics.outer_pressure
    try:
        J0 = homogeneous_J0(G, p_o)
    except (ValueError, np.linalg.LinAlgError):
        J0 = math.nan
    phi0 = 1.0 / J0
    return {"outer_pressure_MPa": p_o, "J0": J0, "phi0": phi0, "usable": bool(phi0 >= MIN_REST_STRETCH),
            "max_outer_pressure_MPa": G * (1 / MIN_REST_STRETCH - MIN_REST_STRETCH ** 2)}


def rest_phi_and_creep_time(scene) -> tuple[float, float]:
    """(φ_rest, creep time) of the scene's membrane: the homogeneous follower equilibrium at W = 0,
    K_r = 1 (:func:`~fipy_rafts.homogeneous.homogeneous_J0`) and ten Kelvin–Voigt relaxation times of the
    linearised homogeneous creep, 3η/(G J0 (1 + 2/J0³)) with η at the rest state."""
    P = scene.parameters
    J0 = homogeneous_J0(P.shear_modulus, P.outer_pressure)
    eta = float(make_law(scene.viscosity).value(2 * J0 + J0 ** -2))
    return 1.0 / J0, 10 * 3 * eta / (P.shear_modulus * J0 * (1 + 2 / J0 ** 3))


def check_rest_state(scene):
    """Refuse (:class:`SceneError`) a scene with mechanics whose rest state is not usable
    (:func:`rest_state`)."""
    if scene.scene.model == "species":
        return
    r = rest_state(scene.parameters)
    if not r["usable"]:
        raise SceneError(
            f"parameters.outer_pressure: p_o = {r['outer_pressure_MPa']:g} MPa thins the rest membrane to "
            f"phi0 = {r['phi0']:.3g} (area stretch J0 = {r['J0']:.3g}); a run needs phi0 >= {MIN_REST_STRETCH:g}, "
            f"i.e. p_o <= {r['max_outer_pressure_MPa']:.3g} MPa at E = {scene.parameters.young_modulus:g} MPa")


def analyze_scene(scene, xi_values=None, morphotaxis=True) -> dict:
    """Stability of the scene's rest state and of uniform states over a range of ξ.

    Returns a JSON-ready dict: per state, stable or not, fastest wavenumber,
    wavelength, growth rate and time, cells per wavelength on the scene's mesh;
    plus the mechanical relaxation time η/(4G) against the first time step,
    and plain-language warnings.
    """
    P, ic = scene.parameters, scene.initial
    law = make_law(scene.viscosity)
    eta = law.reference
    h = scene.mesh.cell_size
    G = P.shear_modulus
    if xi_values is None:
        xi_values = np.round(np.linspace(0.0, 0.9, 19), 6)

    def state(xi, morphotaxis=morphotaxis):
        kstar, sstar = fastest_mode(P, xi, ic.zeta, xi0=ic.xi, zeta0=ic.zeta, viscosity=eta,
                                    morphotaxis=morphotaxis)
        unstable = sstar > 0
        lam = 2 * math.pi / kstar if unstable else None
        return {
            "xi": float(xi), "zeta": float(ic.zeta), "stable": not unstable,
            "fastest_wavenumber_per_um": kstar if unstable else None,
            "fastest_wavelength_um": lam,
            "growth_rate_per_s": sstar if unstable else None,
            "growth_time_s": 1 / sstar if unstable else None,
            "cells_per_wavelength": lam / h if unstable else None,
            "resolved": (lam / h >= MIN_CELLS_PER_WAVELENGTH) if unstable else True,
        }

    equilibrium = rest_state(P)
    try:
        with np.errstate(over="raise", invalid="raise"):
            rest = state(ic.xi)
            rest_other = state(ic.xi, morphotaxis=not morphotaxis)
            scan = [state(x) for x in xi_values]
    except (FloatingPointError, np.linalg.LinAlgError, ValueError) as exc:
        raise SceneError(f"analyze: the dispersion relation cannot be evaluated for this scene ({exc}); "
                         f"check the magnitudes of E = {P.young_modulus:g} MPa, p_o = {P.outer_pressure:g} MPa "
                         f"and the couplings") from None
    relax = eta / (4 * G)
    warnings = []
    if not equilibrium["usable"]:
        warnings.append(f"NO USABLE REST STATE: p_o = {P.outer_pressure:g} MPa thins the rest membrane to "
                        f"phi0 = {equilibrium['phi0']:.3g} (J0 = {equilibrium['J0']:.3g}); `run` refuses "
                        f"phi0 < {MIN_REST_STRETCH:g} (p_o > {equilibrium['max_outer_pressure_MPa']:.3g} MPa)")
    if not rest["stable"]:
        warnings.append(f"the rest state (xi = {ic.xi:g}) is linearly unstable: patterns grow from t = 0 "
                        f"(growth time {rest['growth_time_s']:.3g} s)")
    bad = [s for s in [rest] + scan if not s["resolved"]]
    if bad:
        worst = min(bad, key=lambda s: s["cells_per_wavelength"])
        warnings.append(
            f"MESH CANNOT RESOLVE THE PATTERN: fastest wavelength {worst['fastest_wavelength_um']:.3g} um "
            f"at xi = {worst['xi']:g} is {worst['cells_per_wavelength']:.3g} cells of {h:g} um "
            f"(need >= {MIN_CELLS_PER_WAVELENGTH:g}); results would be set by the mesh")
    unstable_xi = [s["xi"] for s in scan if not s["stable"]]
    return {
        "scene": scene.scene.name,
        "parameter_set": P.set,
        "young_modulus_MPa": P.young_modulus,
        "rest_equilibrium": equilibrium,
        "couplings_MPa": list(P.couplings),
        "viscosity_MPa_s": eta,
        "cell_size_um": h,
        "morphotaxis": morphotaxis,
        "rest": rest,
        "rest_other_relation": dict(rest_other, morphotaxis=not morphotaxis),
        "scan": scan,
        "unstable_xi_range": [min(unstable_xi), max(unstable_xi)] if unstable_xi else None,
        "relaxation_time_s": relax,
        "first_time_step_s": scene.time.dt_initial,
        "relaxation_vs_step": relax / scene.time.dt_initial,
        "warnings": warnings,
    }


def format_report(r: dict) -> str:
    """Human-readable text of :func:`analyze_scene`'s result."""
    out = [f"Stability of scene '{r['scene']}' (parameter set '{r['parameter_set']}', E = "
           f"{r['young_modulus_MPa']:g} MPa, w = {r['couplings_MPa'][0]:.4g}, {r['couplings_MPa'][1]:.4g} MPa, "
           f"eta = {r['viscosity_MPa_s']:.3g} MPa s, cell size {r['cell_size_um']:g} um)"]
    eq = r["rest_equilibrium"]
    out.append(f"  outer pressure p_o = {eq['outer_pressure_MPa']:g} MPa: rest thickness stretch phi0 = "
               f"{eq['phi0']:.4g} (area stretch J0 = {eq['J0']:.4g})" + ("" if eq["usable"] else ": NOT USABLE"))
    rest = r["rest"]
    if rest["stable"]:
        out.append(f"  rest state xi = {rest['xi']:g}: STABLE")
    else:
        out.append(f"  rest state xi = {rest['xi']:g}: UNSTABLE, fastest wavelength "
                   f"{rest['fastest_wavelength_um']:.4g} um, growth rate {rest['growth_rate_per_s']:.4g} /s")
    o = r["rest_other_relation"]
    label = "with" if o["morphotaxis"] else "without"
    out.append(f"    (relation {label} the grad K_r flux: " + ("stable)" if o["stable"] else
               f"unstable, wavelength {o['fastest_wavelength_um']:.4g} um, growth {o['growth_rate_per_s']:.4g} /s)"))
    out.append("     xi   stable  wavelength[um]  growth[1/s]  growth time[s]  cells/wavelength")
    for s in r["scan"]:
        if s["stable"]:
            out.append(f"  {s['xi']:5.2f}   yes")
        else:
            out.append(f"  {s['xi']:5.2f}   no   {s['fastest_wavelength_um']:14.4g}  {s['growth_rate_per_s']:11.4g}"
                       f"  {s['growth_time_s']:14.4g}  {s['cells_per_wavelength']:16.4g}")
    if r["unstable_xi_range"]:
        out.append(f"  unstable for xi in [{r['unstable_xi_range'][0]:g}, {r['unstable_xi_range'][1]:g}] "
                   "(scan points)")
    out.append(f"  mechanical relaxation time eta/(4G) = {r['relaxation_time_s']:.3g} s vs first step "
               f"{r['first_time_step_s']:.3g} s (ratio {r['relaxation_vs_step']:.3g})")
    for w in r["warnings"]:
        out.append(f"WARNING: {w}")
    return "\n".join(out)


#: a cell counts as "still linear" while |∇ξ| is below this (1/µm); a saturated raft interface has
#: |∇ξ| ≈ Δξ/width ≈ 3–6 /µm, a growing mode of amplitude a at k* ≈ 5 /µm has |∇ξ| ≈ a k*
LINEAR_GRADIENT_LIMIT = 1.0


class GrowthRateLimit:
    r"""The step limit Δt ≤ c / s_max that resolves the growth of unstable modes.

    An implicit step damps (backward Euler, fixed-stress coupling) or caps (convex splitting:
    growth per step ≤ f_e″/(f_c″ + γk²)) the growth of a mode with s Δt ≫ 1, so a step chosen by
    the local-error estimate alone — which cannot see a mode of amplitude 1e-6 — steps over the
    onset of the spinodal burst and delays it arbitrarily.  This limit keeps s_max Δt ≤ c where
    s_max is the fastest growth rate (:func:`fastest_mode`, with the Kelvin–Voigt self-consistency)
    of the uniform states (ξ_c, ζ_c) of the cells that are still in the linear regime
    (:meth:`linear_cells`: small |∇ξ| and no raft interface within a fastest wavelength).
    Saturated rafts and the membrane between them do not limit the step, so the step grows again
    once the pattern has formed.

    s_max(ξ, ζ) is tabulated lazily on a grid (Δξ = Δζ = ``spacing``), so a step costs a table
    look-up.  The uniform-state rate is the right one here because at these mobilities ξ stays
    nearly uniform until the burst (the ligand spots modulate it by ~2 %, measured at t = 290 s in
    the reference scene); measured on the reference scene, large backward-Euler steps without this
    limit delayed the burst from the spinodal entry (ξ ≈ 0.175, t ≈ 180 s) to t ≈ 293 s
    (Anderson) or > 310 s (Gauss–Seidel).

    Parameters
    ----------
    physics : Physics
    xi0, zeta0 : float
        The reference fractions (K_r = 1, W = 0).
    viscosity : float
        η (MPa·s) of the self-consistency G → G + η s.
    factor : float
        c; 0 disables the limit.
    centers : (n_cells, 2) array or None
        Cell centres (µm), for the distance to the nearest raft interface.
    """

    @classmethod
    def from_scene(cls, scene, *, viscosity, centers=None) -> "GrowthRateLimit":
        """The limit of a scene: its physics, the initial fractions as the reference state and
        c = ``time.growth_limit``; ``viscosity`` is η of the self-consistency (0 without mechanics)."""
        return cls(scene.parameters, xi0=scene.initial.xi, zeta0=scene.initial.zeta, viscosity=viscosity,
                   factor=scene.time.growth_limit, centers=centers)

    def __init__(self, physics, *, xi0, zeta0, viscosity=0.0, factor=0.5, spacing=0.01, centers=None):
        self.physics = physics
        self.xi0, self.zeta0 = float(xi0), float(zeta0)
        self.viscosity = float(viscosity)
        self.factor = float(factor)
        self.spacing = float(spacing)
        self._table = {}
        self._k = np.logspace(-1, 2, 241)
        self._centers = None if centers is None else np.asarray(centers, dtype=float)

    def _node(self, i, j):
        """(s_max, fastest wavelength) at the table node (i, j)."""
        key = (int(i), int(j))
        if key not in self._table:
            s = growth_rate(self.physics, key[0] * self.spacing, key[1] * self.spacing, self._k,
                            xi0=self.xi0, zeta0=self.zeta0, viscosity=self.viscosity)
            m = int(np.argmax(s))
            self._table[key] = (float(s[m]), 2 * math.pi / self._k[m])
        return self._table[key]

    def _node_values(self, i, j, which):
        """Table entry ``which`` (0: s_max, 1: wavelength) at the nodes (i, j) of integer arrays,
        evaluated once per distinct node."""
        i, j = np.asarray(i).astype(np.int64), np.asarray(j).astype(np.int64)
        if i.size == 0:
            return np.zeros(0)
        # one integer key per node (a 1-D unique is ~10x faster than np.unique(axis=0) on pairs)
        j0 = int(j.min())
        span = int(j.max()) - j0 + 1
        keys, inverse = np.unique(i * span + (j - j0), return_inverse=True)
        ni, nj = np.divmod(keys, span)
        return np.array([self._node(a, b + j0)[which] for a, b in zip(ni, nj)])[inverse.ravel()]

    def linear_cells(self, xi, zeta, gradient_norm):
        """Mask of the cells in the linear regime: ``gradient_norm`` (the larger of |∇ξ| and |∇ζ|;
        MRP phase-separates too, late in the reference scene) below :data:`LINEAR_GRADIENT_LIMIT`
        and, when cell centres were given, farther than one fastest wavelength (at that cell's
        state) from any cell above it (the composition between rafts is set by the rafts, not by a
        uniform-state instability)."""
        steep = np.asarray(gradient_norm) >= LINEAR_GRADIENT_LIMIT
        linear = ~steep
        if self._centers is None or not np.any(steep) or not np.any(linear):
            return linear
        from scipy.spatial import cKDTree
        wavelength = self._node_values(np.rint(np.asarray(xi, dtype=float)[linear] / self.spacing),
                                       np.rint(np.asarray(zeta, dtype=float)[linear] / self.spacing), 1)
        # only whether the nearest steep cell lies within a wavelength matters: the search stops at the
        # longest one (a cell with none that near gets distance inf, which compares as farther)
        bound = float(np.max(wavelength)) * (1.0 + 1e-9)
        distance, _ = cKDTree(self._centers[steep]).query(self._centers[linear], distance_upper_bound=bound)
        out = np.zeros_like(linear)
        out[np.flatnonzero(linear)] = distance > wavelength
        return out

    def max_rate(self, xi, zeta, gradient_norm) -> float:
        """Largest s_max over the cells in the linear regime (0 if none).

        Linear interpolation in ξ between table nodes (s is convex near the spinodal edge, so this
        errs on the safe side), nearest node in ζ.
        """
        linear = self.linear_cells(xi, zeta, gradient_norm)
        if not np.any(linear):
            return 0.0
        x = np.asarray(xi, dtype=float)[linear] / self.spacing
        i = np.floor(x).astype(int)
        j = np.rint(np.asarray(zeta, dtype=float)[linear] / self.spacing).astype(int)
        lo, hi = self._node_values(i, j, 0), self._node_values(i + 1, j, 0)
        frac = x - i
        return max(0.0, float(np.max((1.0 - frac) * lo + frac * hi)))

    def dt_limit(self, xi, zeta, gradient_norm) -> float:
        """c / s_max (inf when disabled or nothing grows)."""
        if self.factor <= 0:
            return np.inf
        s = self.max_rate(xi, zeta, gradient_norm)
        return self.factor / s if s > 0 else np.inf
