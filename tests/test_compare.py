"""Staggered FiPy solver vs monolithic FE baseline on one small coupled scene (issue 6).

Scene ``runs/agreement.toml``: the reference physics (consistent set, E = 5 MPa, p_o = 0.8 MPa,
w_i at E_ref = 10 MPa, strain-sensitive η, six seeded ligand spots) on the 5 µm disk, no noise,
0–150 s with fixed steps (``time.adaptive = false``, so both solvers take the same backward-Euler
steps); max ξ stays ≈ 0.145 < the spinodal of the uniform state (≈ 0.17–0.18 with this coupling
and the ∇K_r flux).  Ladder (cell size,
step): (0.8 µm, 20 s), (0.57 µm, 10 s), (0.4 µm, 5 s) = 302, 606, 1175 triangles/cells.
All fields are compared at the cells of the finest mesh.

Measured (one core, about 35 s for the six runs):

====================  =========  =========  =========  ==========  ==========
field @ t             D coarse   D middle   D finest   e_S finest  e_M finest
====================  =========  =========  =========  ==========  ==========
ξ @ 150 s (RMS)       1.6e-4     5.9e-5     3.2e-5     2.3e-3      2.3e-3
φ @ 150 s (RMS)       6.5e-5     2.3e-5     1.3e-5     9.2e-4      9.1e-4
ξ @ 150 s pattern     1.4e-5     7.6e-6     5.1e-6     —           —
max φ @ 150 s         5.9e-5     2.0e-5     1.0e-5     9.2e-4      9.1e-4
====================  =========  =========  =========  ==========  ==========

D = staggered − monolithic at the same rung; e_X = ‖X_finest − X_middle‖, the ladder's estimate
of solver X's error at the finest rung (first order per rung: Δt halves, h² halves).  The
"pattern" row is the mean-free part (ξ − ξ̄), whose size is only 1.8e-5 (RMS; ξ̄ = 0.145): ligand
heterogeneity is smoothed by the fast Cahn–Hilliard diffusion below the spinodal.

What the numbers say: the full fields, dominated by the spatially uniform kinetics, agree ~70×
better than either solver's discretisation error (the uniform mode has the same BDF1 time error in
both); their difference shrinks like h² (1.6e-4 → 5.9e-5 → 3.2e-5: the midpoint-rule integration
of the ligand source in the FV cells).  The pattern has the same shape in both (residual after an
amplitude fit ≈ 3 % of its size) but the staggered amplitude is 0.41, 0.61, 0.71 × the monolithic
one on the three rungs: the time error of the staggered solver's convex-split double well near the
spinodal (FiPy species, f'_concave at the old level) against the baseline's fully implicit one.
At fixed h = 0.8 µm the factor goes 0.62, 0.84, 0.96 for Δt = 10, 2.5, 0.625 s (the slow test),
so it is discretisation, not model.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fipy_rafts.compare import field_difference, ladder_scene, run_monolithic, run_staggered
from fipy_rafts.mesh import build_mesh
from fipy_rafts.scene import load_scene

SCENE = Path(__file__).resolve().parent.parent / "runs" / "agreement.toml"
LADDER = ((2.0, 4.0), (1.41, 2.0), (1.0, 1.0))
TIMES = (75.0, 150.0)


def _ladder_runs(scene, ladder):
    runs = []
    for hf, tf in ladder:
        sc = ladder_scene(scene, hf, tf)
        mesh = build_mesh(sc.mesh_spec())
        runs.append({"staggered": run_staggered(sc, mesh, TIMES), "monolithic": run_monolithic(sc, mesh, TIMES)})
        for r in runs[-1].values():
            assert r.status == "ok", (r.solver, r.status)
    return runs


@pytest.fixture(scope="module")
def agreement_runs():
    return _ladder_runs(load_scene(SCENE), LADDER)


def test_ladder_scene_scales_the_fixed_step_or_the_tolerance():
    sc = load_scene(SCENE)
    fixed = ladder_scene(sc, 2.0, 4.0)
    assert fixed.mesh.cell_size == pytest.approx(2 * sc.mesh.cell_size)
    assert fixed.time.dt_initial == pytest.approx(4 * sc.time.dt_initial)
    assert fixed.time.dt_max == pytest.approx(4 * sc.time.dt_max)
    assert fixed.time.tolerance == sc.time.tolerance
    adaptive = ladder_scene(sc.replace(time={"adaptive": True}), 1.0, 2.0)
    assert adaptive.time.tolerance == pytest.approx(2 * sc.time.tolerance)
    assert adaptive.time.dt_initial == sc.time.dt_initial


def test_agreement_scene_is_below_the_spinodal(agreement_runs):
    finest = agreement_runs[-1]
    for r in finest.values():
        assert r.fields[150.0]["xi"].max() < 0.16
        assert r.steps == 30


@pytest.mark.parametrize("t", TIMES)
@pytest.mark.parametrize("name", ["xi", "phi"])
def test_solvers_agree_within_the_discretisation_error(agreement_runs, name, t):
    target = agreement_runs[-1]["monolithic"].mesh
    D = [field_difference(rung["staggered"], rung["monolithic"], t, name, target) for rung in agreement_runs]
    self_err = {s: field_difference(agreement_runs[-1][s], agreement_runs[-2][s], t, name, target)
                for s in ("staggered", "monolithic")}
    e = min(self_err["staggered"]["rms"], self_err["monolithic"]["rms"])
    # full field: the solvers are far closer to each other than to their own coarser rung
    assert D[-1]["rms"] < 0.05 * e, (D[-1]["rms"], e)
    # and they converge toward each other
    assert D[0]["rms"] > D[1]["rms"] > D[2]["rms"]
    assert D[2]["rms"] < 0.35 * D[0]["rms"]
    # max over the cells at t
    dmax = abs(D[-1]["max_a"] - D[-1]["max_b"])
    e_max = min(abs(self_err[s]["max_a"] - self_err[s]["max_b"]) for s in self_err)
    assert dmax < 0.05 * e_max, (dmax, e_max)
    # the spatial pattern: same shape, amplitudes converging toward each other
    assert D[-1]["shape"] < 0.1
    assert D[0]["fluctuation"] > D[1]["fluctuation"] > D[2]["fluctuation"]
    assert D[2]["fluctuation"] < 0.5 * D[0]["fluctuation"]
    assert D[0]["amplitude"] < D[1]["amplitude"] < D[2]["amplitude"] <= 1.0


@pytest.mark.slow
def test_pattern_amplitude_difference_is_the_time_step():
    """At fixed h = 0.8 µm, Δt = 10, 2.5, 0.625 s: the staggered/monolithic amplitude factor of the
    ξ pattern at 150 s goes 0.62, 0.84, 0.96 (measured; about 95 s), while the difference of the
    means (spatial, 1.3e-4) does not change."""
    sc = load_scene(SCENE).replace(mesh={"cell_size": 0.8})
    amps, means = [], []
    for dt in (10.0, 2.5, 0.625):
        s = sc.replace(time={"dt_initial": dt, "dt_max": dt})
        mesh = build_mesh(s.mesh_spec())
        a, b = run_staggered(s, mesh, TIMES), run_monolithic(s, mesh, TIMES)
        d = field_difference(a, b, 150.0, "xi", mesh)
        amps.append(d["amplitude"])
        means.append(d["mean"])
    gaps = 1.0 - np.array(amps)
    assert np.all(gaps > 0) and gaps[1] < 0.6 * gaps[0] and gaps[2] < 0.4 * gaps[1]
    assert gaps[2] < 0.06
    assert np.ptp(means) < 0.2 * abs(means[-1])
