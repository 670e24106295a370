"""Every scene in runs/ loads, analyzes, and runs a few steps into a run folder (a smoke test: the scenes
are what users run first, and a key renamed in the code must not break them)."""
import json
from pathlib import Path

import numpy as np
import pytest

from fipy_rafts.output import RunDirectory, read_timeseries
from fipy_rafts.scene import load_scene
from fipy_rafts.simulation import run_scene
from fipy_rafts.stability import analyze_scene, check_rest_state

RUNS = Path(__file__).resolve().parents[1] / "runs"
SCENES = sorted(p.stem for p in RUNS.glob("*.toml"))
#: steps of each spatial scene
STEPS = 2


def test_the_scenes_are_there():
    assert {"agreement", "demo", "literal", "rafts", "convergence", "well-mixed"} <= set(SCENES)


def test_default_scene_is_the_calibrated_paper_scene_at_tau0():
    """runs/rafts.toml (`make run`) is runs/paper/base.toml with the strain-sensitive law at tau0 and its own
    name and outputs: the calibration's closures, not a copy that drifts."""
    rafts, base = load_scene(RUNS / "rafts.toml"), load_scene(RUNS / "paper" / "base.toml")
    a, b = rafts.to_dict(units=False), base.to_dict(units=False)
    changed = {(s, k) for s in a for k in a[s] if a[s][k] != b[s][k]}
    assert changed <= {("scene", "name"), ("scene", "description"), ("viscosity", "law"), ("output", "snapshot_times"),
                       ("output", "snapshot_interval")}
    assert rafts.viscosity.law == "strain-sensitive" and rafts.viscosity.tau == 17.35
    assert rafts.output.snapshot_interval > 0 and rafts.output.animation and rafts.output.vtu


@pytest.mark.parametrize("name", SCENES)
def test_scene_loads_analyzes_and_runs_a_few_steps(name, tmp_path):
    scene = load_scene(RUNS / f"{name}.toml")
    check_rest_state(scene)
    report = analyze_scene(scene, xi_values=[scene.initial.xi])
    assert report["rest_equilibrium"]["usable"]
    run = RunDirectory(tmp_path / name)
    if scene.scene.model == "well-mixed":
        summary = run_scene(scene, run.path)          # the whole scene, a second
        assert summary["t_end"] == scene.time.end
    else:
        # the scene's first steps at its own dt_initial, fixed (adaptive steps spend a dozen attempts on the
        # pressure transient at t = 0)
        short = scene.replace(time={"adaptive": False, "end": STEPS * scene.time.dt_initial},
                              output={"snapshot_times": ()})
        summary = run_scene(short, run.path)
        assert summary["steps"] == STEPS and summary["t_end"] == short.time.end
    series = read_timeseries(run.timeseries_path)
    assert len(series["t"]) >= STEPS + 1 and np.all(np.diff(series["t"]) > 0)
    assert all(np.all(np.isfinite(series[c])) for c in ("xi_mean", "zeta_mean", "phi_mean"))
    assert json.loads(run.provenance_path.read_text())["session"]["status"] == "completed"
