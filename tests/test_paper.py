"""The paper studies (runs/paper/): every study file loads on the calibrated base, the calibration script
reproduces its stored values, one study runs end to end at a tiny size and its figure and table come out
with the right rows and columns, and the plotting of every study runs on sweep output."""
import csv
import importlib.util
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

import fipy_rafts as fr
from fipy_rafts.study import load_study
from fipy_rafts.sweep import read_summary, run_study

PAPER = Path(__file__).resolve().parents[1] / "runs" / "paper"
STUDIES = sorted(p for p in PAPER.glob("*.toml") if p.name != "base.toml")
TINY = ['mesh.cell_size="1 um"', 'time.end="2 s"', 'output.snapshot_times=["2 s"]', "output.figures=false",
        "output.vtu=false"]


def _module(name):
    spec = importlib.util.spec_from_file_location(f"paper_{name}", PAPER / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def calibrate():
    return _module("calibrate")


@pytest.fixture(scope="module")
def figures():
    return _module("figures")


# ------------------------------------------------------------------ study files
def test_paper_study_files_exist():
    names = {p.stem.split("-")[0] for p in STUDIES}
    assert {"A", "B", "CD", "tau", "po", "phiLd"} <= names


@pytest.mark.parametrize("path", STUDIES, ids=[p.stem for p in STUDIES])
def test_paper_study_loads_and_validates(path):
    study = load_study(path)
    text = path.read_text()
    assert text.startswith("# Stud")          # the header says what it reproduces
    header = text.split("[study]")[0]
    for word in ("Base: base.toml", "mesh", "tolerance", "seeds", "Cost:", "Tiny size"):
        assert word in header, word
    assert "@@" not in header
    assert Path(study.base.source).name == "base.toml"
    assert study.runs and study.keys
    assert all(r.scene.scene.model == "full" for r in study.runs)
    assert len({r.label for r in study.runs}) == len(study.runs)
    assert study.name in _module("figures").STUDIES
    # and at the tiny size
    assert len(load_study(path, TINY).runs) == len(study.runs)


# ------------------------------------------------------------------ the calibration
def test_base_is_the_reference_scene_with_the_calibrated_closures(calibrate):
    stored = json.loads((PAPER / "calibration.json").read_text())["closures"]
    base = fr.load_scene(PAPER / "base.toml")
    ref = fr.load_scene(PAPER.parent / "reference.toml")
    a, b = ref.to_dict(units=False), base.to_dict(units=False)
    changed = {(s, k) for s in a for k in a[s] if a[s][k] != b[s][k]}
    assert changed <= {("scene", "name"), ("scene", "description"), ("parameters", "coupling_reference_modulus"),
                       ("parameters", "density_ratio"), ("ligand", "amount_ratio"), ("ligand", "kernel_scale")}
    assert calibrate.stored_closures() == calibrate.Closures(**stored)


def test_vectorised_homogeneous_stretch_equals_the_package(calibrate):
    rng = np.random.default_rng(3)
    for G in (2 / 3, 5 / 3, 13 / 3):
        W, Kr = rng.uniform(-1, 8, 300), rng.uniform(0.5, 1.2, 300)
        J = calibrate.homogeneous_stretch_many(G, 0.8, W, Kr)
        for j, w, k in zip(J, W, Kr):
            try:
                assert j == pytest.approx(calibrate.homogeneous_J0(G, 0.8, w, k), rel=1e-12)
            except ValueError:
                assert math.isnan(j)


def test_two_phase_model_gives_the_raft_cores_of_the_reference_scene(calibrate):
    """The cheap model's core phi on the reference closures against the spatial runs (README): 1.123-1.142."""
    ev = calibrate.evaluate(calibrate.reference_closures())
    assert 1.10 < ev["per_E"][5.0]["core"]["phi_core"] < 1.16
    assert ev["per_E"][5.0]["core"]["Kr_core"] == pytest.approx(0.61, abs=0.01)


def test_calibration_reproduces_its_stored_values_and_is_a_grid_optimum(calibrate):
    record = json.loads((PAPER / "calibration.json").read_text())
    best = calibrate.stored_closures()
    ev = calibrate.evaluate(best)
    got = calibrate.achieved(ev)
    for key, value in record["achieved"].items():
        if isinstance(value, bool):
            assert got[key] is value, key
        elif value is None or math.isnan(value):
            assert math.isnan(got[key]), key
        else:
            assert got[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    assert calibrate.residuals(ev) == pytest.approx(record["residuals"], rel=1e-9, abs=1e-12)
    # no neighbour on the (E_ref, r) grid does better at the same ligand
    kin = calibrate.kinetics(calibrate.scene_with(best))
    c0 = calibrate.cost(ev)
    grid_e, grid_r = calibrate.GRID_EREF, calibrate.GRID_R
    i, j = grid_e.index(best.E_ref), grid_r.index(best.r)
    for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        if 0 <= i + di < len(grid_e) and 0 <= j + dj < len(grid_r):
            c = calibrate.Closures(grid_e[i + di], grid_r[j + dj], best.Q, best.theta)
            assert calibrate.cost(calibrate.evaluate(c, kin=kin)) >= c0
    # the fitted targets are met within their ranges, as stored
    assert abs(got["activation_time"] - 430) < 5
    assert 1.25 <= got["core_phi_E5"] <= 1.5 and 4 <= got["raft_viscosity_E5"] <= 10


# ------------------------------------------------------------------ a study end to end, and the plotting
@pytest.fixture(scope="module")
def tiny_tau(tmp_path_factory):
    """runs/paper/tau-raft-viscosity.toml at the tiny size, in this process (9 runs of 2 s simulated)."""
    study = load_study(PAPER / "tau-raft-viscosity.toml", TINY)
    out = tmp_path_factory.mktemp("tau") / "sweep"
    return study, out, run_study(study, out, workers=0, figure=False)


def _table_rows(md: str):
    lines = [l for l in md.splitlines() if l.startswith("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    return header, [[c.strip() for c in l.strip("|").split("|")] for l in lines[2:]]


def test_tiny_tau_study_makes_its_figure_and_table(tiny_tau, figures, tmp_path):
    study, out, result = tiny_tau
    assert result.count("completed") == 9
    png, md, text = figures.make(out, tmp_path)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    header, rows = _table_rows(md.read_text())
    assert header[:2] == ["τ", "seeds"] and len(header) == 6
    assert [float(r[0]) for r in rows] == [8.675, 17.35, 34.7]
    assert all(r[1] == "3" for r in rows)
    assert "4–10× at peak activity" in text and "grows with τ" in text


def _fake_sweep(study, tiny_out, folder: Path):
    """A sweep folder for ``study`` whose rows reuse the tiny runs' folders and vary their observables."""
    donors = read_summary(tiny_out / "summary.csv")
    folder.mkdir(parents=True)
    (folder / "study.toml").write_text(study.path.read_text())
    shutil.copytree(tiny_out / "runs", folder / "runs")
    cols = list(donors[0])
    rng = np.random.default_rng(0)
    with open(folder / "summary.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        keys = list(study.keys) + (["case"] if study.has_cases else [])
        header = ["run"] + keys + [c for c in cols if c not in ("run", "case") and c not in study.keys]
        w.writerow(header)
        for k, run in enumerate(study.runs):
            d = dict(donors[k % len(donors)])
            for obs in ("max_phi", "max_thickening", "peak_phi_Lo", "raft_viscosity_ratio_resolved",
                        "activation_time", "raft_lifespan"):
                d[obs] = float(rng.uniform(0.1, 1.0))
            d.update(run.values, run=run.label, case=run.case, seed=run.seed, status="completed")
            w.writerow(["" if d.get(c) is None else d.get(c) for c in header])
    return folder


@pytest.mark.parametrize("path", STUDIES, ids=[p.stem for p in STUDIES])
def test_every_study_plots_and_tabulates(path, tiny_tau, figures, tmp_path):
    _, tiny_out, _ = tiny_tau
    study = load_study(path, TINY)
    folder = _fake_sweep(study, tiny_out, tmp_path / "sweep")
    png, md, text = figures.make(folder, tmp_path / "fig")
    assert png.stat().st_size > 1000
    header, rows = _table_rows(md.read_text())
    groups = {tuple(v for k, v in r.values.items()) for r in study.runs}
    expected = len(study.runs) if study.name == "paper-phiLd" else len(groups)
    assert len(rows) == expected
    assert all(len(r) == len(header) for r in rows)
    assert text.count("\n- ") >= 2            # a verdict per claim
