"""Running a scene: the lifecycle initialise → step → observe → write.

:func:`run_scene` dispatches on ``scene.scene.model``: ``"well-mixed"`` runs
the 0D model (:mod:`fipy_rafts.wellmixed`); the spatial models run the
staggered stepper.  Every run folder gets the resolved scene
(``scene.toml``, every value with its unit), ``provenance.json``, the time
series ``timeseries.csv`` and figures.
"""
from __future__ import annotations

import csv
import io
import logging
import time
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["run_scene", "well_mixed_rows"]


def well_mixed_rows(result, scene) -> tuple[list[str], np.ndarray]:
    """Time-series columns of a well-mixed result, named as in full runs."""
    from .observables import raft_selector

    obs = scene.observables
    f = raft_selector(result.phi, obs.raft_threshold, obs.raft_sharpness)
    eta0 = scene.viscosity.eta0
    tau = scene.viscosity.tau if scene.viscosity.law == "strain-sensitive" else 0.0
    cols = {
        "t": result.t, "dt": np.gradient(result.t) if len(result.t) > 1 else result.t * 0,
        "mean_xi": result.xi, "min_xi": result.xi, "max_xi": result.xi,
        "mean_zeta": result.zeta, "min_zeta": result.zeta, "max_zeta": result.zeta,
        "mean_phi": result.phi, "max_phi": result.phi, "mean_J0": result.J0,
        "phi_Lo": f / 2.0, "phi_Ld": 1 - f / 2.0,
        "raft_viscosity_ratio": result.Kr * (1 + tau * (result.trC - 3)) * eta0 / eta0 if eta0 > 0 else result.Kr,
        "mean_alpha": result.alpha,
    }
    names = list(cols)
    return names, np.column_stack([cols[n] for n in names])


def _atomic_text(path: Path, text: str):
    from .output import atomic_write_text
    atomic_write_text(path, text)


def run_scene(scene, outdir, restart: bool = False) -> dict:
    """Run ``scene`` and write its results into ``outdir``; returns a summary dict."""
    outdir = Path(outdir)
    wall = time.perf_counter()
    model = scene.scene.model
    if model == "well-mixed":
        from .output import RunDirectory
        from .wellmixed import solve_well_mixed

        run = RunDirectory(outdir)
        run.write_provenance(scene.to_toml(), mesh_quality={}, extra={"model": model})
        result = solve_well_mixed(scene)
        names, data = well_mixed_rows(result, scene)
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(names)
        w.writerows(data.tolist())
        _atomic_text(outdir / "timeseries.csv", buf.getvalue())
        if scene.output.figures:
            from .plots import plot_timeseries
            plot_timeseries(outdir / "timeseries.csv", outdir / "timeseries.png")
        i = int(np.argmax(result.xi))
        summary = {"model": model, "activation_time_s": float(result.t[i]), "max_xi": float(result.xi[i]),
                   "max_phi": float(result.phi.max()), "min_phi": float(result.phi.min()),
                   "wall_time_s": time.perf_counter() - wall}
        run.finish(time.perf_counter() - wall, "completed", "")
        log.info("well-mixed run done in %.2f s", summary["wall_time_s"])
        return summary
    from .stepper import run_spatial
    return run_spatial(scene, outdir, restart=restart)
