"""Verification tables of the monolithic baseline (the numbers behind tests/test_baseline.py).

Run from the repository root::

    OMP_NUM_THREADS=1 python -m fipy_rafts.baseline.verification            # about a minute
    OMP_NUM_THREADS=1 python -m fipy_rafts.baseline.verification --fine     # adds a 11.7k-triangle MMS mesh

Prints: homogeneous follower-state errors, Kelvin–Voigt creep and well-mixed errors against Radau
with observed orders in Δt, manufactured-solution errors and orders in h (both rim gradients), and
Newton residual histories with their convergence orders.
"""
from __future__ import annotations

import argparse

import numpy as np

from .. import kinetics
from ..mesh import MeshSpec, build_mesh
from ..scene import scene_from_dict
from .manufactured import ManufacturedMechanics
from ..homogeneous import homogeneous_J0
from .reference import homogeneous_curve
from .solver import MonolithicSolver


def _orders(xs, errs):
    xs, errs = np.asarray(xs, float), np.asarray(errs, float)
    return np.log(errs[:-1] / errs[1:]) / np.log(xs[:-1] / xs[1:])


def homogeneous_table(mesh):
    print("\n## Homogeneous follower-traction state: max |J0 - J0_exact| over triangles")
    for po, xi in [(0.8, 0.1), (0.8, 0.3), (0.3, 0.45)]:
        sc = scene_from_dict({"scene": {"model": "mechanics"}, "parameters": {"outer_pressure": po},
                              "viscosity": {"law": "newtonian", "eta0": 0.0}})
        s = MonolithicSolver(mesh, sc)
        s.set_fields(xi=xi)
        info = s.step(1.0)
        p = sc.parameters
        W = p.couplings[0] * (xi - sc.initial.xi)
        Kr = kinetics.remodelling_jacobian(xi, sc.initial.zeta, p.density_ratio, sc.initial.xi, sc.initial.zeta)
        J = homogeneous_J0(p.shear_modulus, po, W, Kr)
        c = s.cell_fields()
        print(f"p_o={po} xi={xi}: J0_exact={J:.10f} phi={1 / J:.6f} err={np.max(np.abs(c['J0'] - J)):.1e} "
              f"newton={info.iterations} residuals={['%.1e' % r for r in info.residuals]}")


def time_series_errors(mesh, sc, scheme, dts, samples, keys):
    """Fixed-step runs of a homogeneous scene against :func:`homogeneous_curve`.

    Returns (errors, spread): ``errors[i, k]`` is max over ``samples`` of |mean field k − reference|
    at step ``dts[i]``; ``spread[k]`` is the largest max − min of field k over the cells seen at any
    sample (a homogeneous state must stay homogeneous).
    """
    ref = homogeneous_curve(sc, samples)
    errs = []
    spread = np.zeros(len(keys))
    for dt in dts:
        s = MonolithicSolver(mesh, sc, time_scheme=scheme)
        got = []
        while s.t < samples[-1] - 1e-9:
            assert s.step(dt).converged
            if np.min(np.abs(s.t - np.array(samples))) < 1e-9:
                c = s.cell_fields()
                got.append([c[k].mean() for k in keys])
                spread = np.maximum(spread, [np.ptp(c[k]) for k in keys])
        got = np.array(got)
        errs.append(np.max(np.abs(got - np.stack([ref[k] for k in keys], axis=1)), axis=0))
    return np.array(errs), spread


def creep_table(mesh):
    print("\n## Kelvin-Voigt creep from J0 = 1 (E = 5 MPa, p_o = 0.8 MPa): max |J0 - J0_Radau| at t = 0.4, 1, 2 s")
    dts = [0.2, 0.1, 0.05]
    for visc in ({"law": "newtonian", "eta0": 2.0}, {"law": "strain-sensitive", "eta0": 2.0, "tau": 5.0}):
        sc = scene_from_dict({"ligand": {"kernel": "none", "pattern": "uniform"}, "time": {"adaptive": False},
                              "viscosity": visc, "parameters": {"decay_xi": 0.0, "decay_zeta": 0.0}})
        for scheme in ("bdf1", "bdf2"):
            e = time_series_errors(mesh, sc, scheme, dts, [0.4, 1.0, 2.0], ["J0"])[0][:, 0]
            print(f"{visc['law']:16s} {scheme}: dt={dts} err={['%.2e' % x for x in e]} "
                  f"orders={['%.2f' % x for x in _orders(dts, e)]}")


def well_mixed_table(mesh):
    print("\n## Well-mixed limit (uniform source, theta = 100 s, Q_L/Q = 0.3): max error of mean xi, zeta, J0 "
          "at t = 100, 200 s")
    sc = scene_from_dict({"ligand": {"pattern": "uniform", "kernel_scale": 100.0, "amount_ratio": 0.3},
                          "time": {"adaptive": False}})
    dts = [10.0, 5.0, 2.5]
    for scheme in ("bdf1", "bdf2"):
        e, _ = time_series_errors(mesh, sc, scheme, dts, [100.0, 200.0], ["xi", "zeta", "J0"])
        for k, name in enumerate(("xi", "zeta", "J0")):
            print(f"{scheme} {name:5s}: dt={dts} err={['%.2e' % x for x in e[:, k]]} "
                  f"orders={['%.2f' % x for x in _orders(dts, e[:, k])]}")


def mms_errors(meshes, rim_gradient="recovered", outer_pressure=0.5, **kw):
    """One manufactured-mechanics step per mesh.

    Returns a dict of lists, one entry per mesh: ``h`` (√(area/triangles)), ``l2``, ``h1`` and
    ``nodal`` (max) errors of u, ``phi`` and ``phi_element`` (max over the triangles of the error of
    the cell φ, recovered and per-triangle P1, against φ(u*) at the centroids) and the step ``infos``."""
    sc = scene_from_dict({"parameters": {"outer_pressure": outer_pressure}})
    mms = ManufacturedMechanics(**kw)
    out = {k: [] for k in ("h", "l2", "h1", "nodal", "phi", "phi_element", "infos")}
    for m in meshes:
        s = mms.solver(m, sc, rim_gradient=rim_gradient)
        info = s.step(1.0)
        assert info.converged
        e = mms.errors(s)
        cells = s.cell_fields()
        phi = mms.phi(np.asarray(m.vertices)[np.asarray(m.triangles)].mean(axis=1).T)
        out["h"].append(np.sqrt(m.area / m.n_cells))
        out["l2"].append(e["l2"])
        out["h1"].append(e["h1"])
        out["nodal"].append(np.max(np.abs(s.U[:, 0:2] - mms.u(s.skmesh.p).T)))
        out["phi"].append(np.max(np.abs(cells["phi"] - phi)))
        out["phi_element"].append(np.max(np.abs(cells["phi_element"] - phi)))
        out["infos"].append(info)
    return out


def mms_table(cell_sizes):
    print("\n## Manufactured mechanics (finite strain, wavy xi, follower p_o = 0.5 MPa unless noted)")
    meshes = [build_mesh(MeshSpec(cell_size=cs)) for cs in cell_sizes]
    for po, rim in ((0.0, "recovered"), (0.5, "recovered"), (0.5, "element")):
        r = mms_errors(meshes, rim_gradient=rim, outer_pressure=po)
        for k, m in enumerate(meshes):
            print(f"p_o={po} rim={rim:9s} triangles={m.n_cells:6d} h={r['h'][k]:.3f} L2={r['l2'][k]:.3e} "
                  f"H1={r['h1'][k]:.3e} nodal={r['nodal'][k]:.2e} max|phi err| recovered={r['phi'][k]:.2e} "
                  f"P1={r['phi_element'][k]:.2e} newton residuals={['%.1e' % x for x in r['infos'][k].residuals]}")
        print("   orders: " + "  ".join(f"{key} {['%.2f' % x for x in _orders(r['h'], r[key])]}"
                                      for key in ("l2", "h1", "nodal", "phi", "phi_element")))


def newton_table(mesh):
    print("\n## Newton: scaled residual r_k and order p_k = log(r_k+1/r_k)/log(r_k/r_k-1)")
    cases = {
        "MMS step, u = 0 -> |grad u| ~ 0.13": None,
        "coupled step (spots, noise 0.02, dt = 1e-3 s)": {"initial": {"noise": 0.02}},
        "coupled step (uniform source, t = 300 s, dt = 5 s)": {"ligand": {"pattern": "uniform"}},
    }
    for label, d in cases.items():
        if d is None:
            s = ManufacturedMechanics().solver(mesh, scene_from_dict({"parameters": {"outer_pressure": 0.5}}))
            info = s.step(1.0)
        else:
            s = MonolithicSolver(mesh, scene_from_dict(d))
            if "ligand" in d:
                s.t = 300.0
                info = s.step(5.0)
            else:
                info = s.step(1e-3)
        r = np.array(info.residuals)
        rr = r[r > 1e-12]
        p = np.log(rr[2:] / rr[1:-1]) / np.log(rr[1:-1] / rr[:-2])
        print(f"{label}: r={['%.2e' % x for x in r]} p={['%.2f' % x for x in p]} damping={info.damping}")


def main(argv=None):
    ap = argparse.ArgumentParser(description="verification tables of the monolithic baseline")
    ap.add_argument("--fine", action="store_true", help="add a 0.125 um MMS mesh (11.7k triangles)")
    args = ap.parse_args(argv)
    coarse = build_mesh(MeshSpec(cell_size=1.5))
    homogeneous_table(coarse)
    creep_table(coarse)
    well_mixed_table(coarse)
    mms_table([1.0, 0.5, 0.25] + ([0.125] if args.fine else []))
    newton_table(build_mesh(MeshSpec(cell_size=0.5)))


if __name__ == "__main__":
    main()
