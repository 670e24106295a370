"""Studies and sweeps: study files resolve and validate, the tiny well-mixed study runs, equals plain runs,
resumes, isolates failures, runs on a 2-worker LocalCluster (the paper studies: tests/test_paper.py)."""
import csv
from pathlib import Path

import numpy as np
import pytest

from fipy_rafts import sweep
from fipy_rafts.cli import main
from fipy_rafts.output import RunDirectory, read_timeseries, scene_hash
from fipy_rafts.plots import plot_study
from fipy_rafts.scene import SceneError, load_scene
from fipy_rafts.simulation import RunStopped, run_scene
from fipy_rafts.study import load_study
from fipy_rafts.sweep import read_summary, run_study

RUNS = Path(__file__).resolve().parents[1] / "runs"
TINY = RUNS / "studies" / "well-mixed-E.toml"


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _write_study(folder: Path, body: str, end: str = "300 s") -> Path:
    """A study over the well-mixed scene, short and without figures (fast tests)."""
    path = folder / "study.toml"
    path.write_text(f"[study]\nname = 'tiny'\nbase = '{(RUNS / 'well-mixed.toml').as_posix()}'\n"
                    f"[set]\ntime.end = '{end}'\noutput.figures = false\n" + body)
    return path


# ------------------------------------------------------------------ the tiny study file
@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory):
    """runs/studies/well-mixed-E.toml swept in this process (3 runs, ~7 s)."""
    study = load_study(TINY)
    out = tmp_path_factory.mktemp("tiny") / "sweep"
    return study, out, run_study(study, out, workers=0)


def test_well_mixed_E_study_runs_and_each_run_equals_a_plain_run(tiny_sweep, tmp_path):
    study, out, result = tiny_sweep

    rows = _rows(out / "summary.csv")
    assert len(rows) == 3
    assert [float(r["parameters.young_modulus"]) for r in rows] == [2.0, 5.0, 13.0]
    assert all(r["status"] == "completed" and r["resumed"] == "0" for r in rows)
    plain = run_scene(study.runs[1].scene, tmp_path / "plain")
    columns = list(rows[0])
    assert columns[:2] == ["run", "parameters.young_modulus"]
    for col in ("seed", "status", "resumed", "wall_time_s", "cpu_time_s", "diagnosis", "folder"):
        assert col in columns
    # CPU time beside the wall time (the run's own, from its summary)
    assert columns.index("cpu_time_s") == columns.index("wall_time_s") + 1
    assert all(float(r["cpu_time_s"]) > 0 for r in rows)
    # every scalar observable run_scene returns is a column
    assert set(plain) <= set(columns)
    assert float(rows[1]["max_phi"]) == pytest.approx(plain["max_phi"], rel=1e-12)
    assert float(rows[1]["activation_time"]) == pytest.approx(plain["activation_time"], rel=1e-12)

    # the run folder holds exactly what a plain run of the same scene writes
    folder = out / rows[1]["folder"]
    assert (folder / "timeseries.csv").read_text() == (tmp_path / "plain" / "timeseries.csv").read_text()
    # and the study's scene is the base scene with the value set as on the command line
    cli_scene = load_scene(RUNS / "well-mixed.toml", ["parameters.young_modulus='5 MPa'"])
    renamed = study.runs[1].scene.replace(scene={"name": cli_scene.scene.name})
    assert scene_hash(renamed.to_toml()) == scene_hash(cli_scene.to_toml())
    assert result.figure_path == out / "study.png" and result.figure_path.stat().st_size > 0


def test_study_plot_runs_on_the_tiny_study_output(tiny_sweep, tmp_path):
    study, out, _ = tiny_sweep
    rows = read_summary(out / "summary.csv")
    png = plot_study(rows, study.figure, tmp_path / "fig.png", title="tiny")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # nothing to draw: no completed run
    assert plot_study([dict(r, status="failed") for r in rows], study.figure, tmp_path / "none.png") is None
    assert not (tmp_path / "none.png").exists()


def test_second_sweep_runs_nothing_and_reruns_unfinished_runs(tmp_path, monkeypatch):
    path = _write_study(tmp_path, "[grid]\nparameters.young_modulus = ['2 MPa', '5 MPa']\n")
    out = tmp_path / "sweep"
    first = run_study(load_study(path), out, workers=0, figure=False)
    assert first.count("completed") == 2
    before = _rows(out / "summary.csv")

    def must_not_run(scene, folder, restart=False, overwrite=False):
        raise AssertionError(f"ran {folder}")

    monkeypatch.setattr(sweep, "run_scene", must_not_run)
    second = run_study(load_study(path), out, workers=0, figure=False)
    assert all(r.resumed and r.status == "completed" for r in second.records)
    after = _rows(out / "summary.csv")
    assert [r["resumed"] for r in after] == ["1", "1"]
    skip = {"resumed"}
    assert [{k: v for k, v in r.items() if k not in skip} for r in after] == \
           [{k: v for k, v in r.items() if k not in skip} for r in before]

    # a run whose provenance is not "completed" for this scene runs again, the other does not
    monkeypatch.setattr(sweep, "run_scene", run_scene)
    prov = out / before[0]["folder"] / "provenance.json"
    prov.write_text(prov.read_text().replace('"status": "completed"', '"status": "interrupted"'))
    third = run_study(load_study(path), out, workers=0, figure=False)
    assert [r.resumed for r in third.records] == [False, True]
    assert all(r.status == "completed" for r in third.records)


def test_interrupted_spatial_run_restarts_from_its_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "study.toml"
    path.write_text(f"[study]\nname = 'sp'\nbase = '{(RUNS / 'convergence.toml').as_posix()}'\n"
                    "[grid]\nparameters.young_modulus = ['5 MPa', '8 MPa', '13 MPa']\n")
    study = load_study(path)
    out = tmp_path / "sweep"
    states = {0: "interrupted", 1: "running", 2: "stopped"}
    for i, status in states.items():
        run = RunDirectory(out / "runs" / study.runs[i].label)
        run.write_provenance(study.runs[i].scene.to_toml())
        run.finish(1.0, status, "")
        run.checkpoint_path.write_bytes(b"")
    calls = {}

    def spy(scene, folder, restart=False, overwrite=False):
        calls[scene.parameters.young_modulus] = restart
        return {"max_phi": 1.0, "wall_time_s": 0.0}

    monkeypatch.setattr(sweep, "run_scene", spy)
    result = run_study(study, out, workers=0, figure=False)
    assert calls == {5.0: True, 8.0: True, 13.0: False}      # a stopped run starts again from t = 0
    assert [r.status for r in result.records] == ["completed"] * 3


def test_failed_run_is_recorded_and_does_not_stop_the_others(tmp_path, capsys):
    # eta0 = 0 with viscous mechanics: the well-mixed integration refuses the run (ValueError)
    path = _write_study(tmp_path, "[grid]\nparameters.young_modulus = ['2 MPa', '5 MPa']\n"
                                  "[[cases]]\nlabel = 'ok'\n"
                                  "[[cases]]\nlabel = 'bad'\nviscosity.eta0 = 0.0\nsolver.mechanics = 'viscous'\n")
    out = tmp_path / "sweep"
    code = main(["-q", "sweep", str(path), "--workers", "0", "--output", str(out)])
    assert code == 3
    stdout = capsys.readouterr().out
    assert "2 completed" in stdout and "2 failed" in stdout
    rows = _rows(out / "summary.csv")
    assert [r["case"] for r in rows] == ["ok", "ok", "bad", "bad"]
    assert [r["status"] for r in rows] == ["completed", "completed", "failed", "failed"]
    assert all("viscous mechanics needs a positive viscosity" in r["diagnosis"] for r in rows[2:])
    assert all(r["max_phi"] == "" for r in rows[2:]) and all(r["max_phi"] for r in rows[:2])
    bad = out / rows[2]["folder"]
    assert "ValueError" in (bad / "error.txt").read_text()
    assert '"status": "failed"' in (bad / "provenance.json").read_text()
    assert (out / "study.png").is_file()


def test_stopped_run_is_recorded_with_its_diagnosis(tmp_path, monkeypatch):
    path = _write_study(tmp_path, "[grid]\nparameters.young_modulus = ['2 MPa', '5 MPa', '8 MPa']\n")

    def stop_at_5(scene, folder, restart=False, overwrite=False):
        if scene.parameters.young_modulus == 5.0:
            raise RunStopped("xi left the allowed range at t = 12 s")
        return run_scene(scene, folder, restart, overwrite)

    monkeypatch.setattr(sweep, "run_scene", stop_at_5)
    result = run_study(load_study(path), tmp_path / "sweep", workers=0, figure=False)
    assert [r.status for r in result.records] == ["completed", "stopped", "completed"]
    assert result.records[1].diagnosis == "xi left the allowed range at t = 12 s"


def test_sweep_on_a_local_cluster_of_two_workers(tmp_path):
    path = _write_study(tmp_path, "[grid]\nparameters.young_modulus = ['2 MPa', '5 MPa', '13 MPa']\n", "600 s")
    study = load_study(path)
    result = run_study(study, tmp_path / "dask", workers=2, figure=False)
    assert [r.status for r in result.records] == ["completed"] * 3
    for rec in result.records:
        assert rec.environment["OMP_NUM_THREADS"] == "1" and rec.environment["MPLBACKEND"] == "Agg"
    local = run_study(study, tmp_path / "local", workers=0, figure=False)
    for a, b in zip(result.records, local.records):
        sa = read_timeseries(tmp_path / "dask" / "runs" / a.run.label / "timeseries.csv")
        sb = read_timeseries(tmp_path / "local" / "runs" / b.run.label / "timeseries.csv")
        for col in ("t", "xi_mean", "phi_max", "raft_viscosity_ratio"):
            np.testing.assert_allclose(sa[col], sb[col], rtol=1e-6, atol=1e-12)


def test_sweep_on_a_running_scheduler_by_address(tmp_path):
    from distributed import LocalCluster

    path = _write_study(tmp_path, "[grid]\nparameters.young_modulus = ['2 MPa', '5 MPa']\n")
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        result = run_study(load_study(path), tmp_path / "sweep", scheduler=cluster.scheduler_address,
                           figure=False)
    assert [r.status for r in result.records] == ["completed"] * 2


# ------------------------------------------------------------------ study files
def test_seeds_set_the_seed_keys_and_name_the_runs(tmp_path):
    path = _write_study(tmp_path, "[grid]\nparameters.young_modulus = ['2 MPa', '5 MPa']\n"
                                  "[figure]\ny = 'max_phi'\n")
    text = path.read_text().replace("[set]", "seeds = [3, 4]\n[set]")
    path.write_text(text)
    study = load_study(path, ["time.end='100 s'"])
    assert len(study.runs) == 4
    assert [(r.values["parameters.young_modulus"], r.seed) for r in study.runs] == [(2.0, 3), (2.0, 4), (5.0, 3),
                                                                                    (5.0, 4)]
    for r in study.runs:
        assert r.scene.ligand.seed == r.seed == r.scene.initial.noise_seed
        assert f"seed{r.seed}" in r.label and r.label.endswith(r.scene_sha256[:10])
        assert r.scene.time.end == 100.0 and r.scene.output.figures is False
    assert study.figure.y == ("max_phi",)


@pytest.mark.parametrize("body, message", [
    ("[gird]\n", "[gird]: unknown table (did you mean [grid]?)"),
    ("[grid]\nparameters.young_modulos = ['2 MPa']\n", "did you mean parameters.young_modulus"),
    ("[grid]\nparameters.young_modulus = ['2 MPa', '-5 MPa']\n",
     "run young_modulus--5MPa: parameters.young_modulus: must be > 0"),
    ("[grid]\nparameters.young_modulus = ['2 s']\n", "parameters.young_modulus"),
    ("[grid]\nparameters.young_modulus = []\n", "grid.parameters.young_modulus: expected a non-empty list"),
    ("[grid]\nyoung_modulus = ['2 MPa']\n", "expected a scene key section.key"),
    ("[grid]\nparameters.young_modulus = ['2 MPa', '2 MPa']\n", "resolve to the same scene"),
    ("[[cases]]\nlabel = 'a'\nviscosity.eta0 = '1 Pa*s'\n[[cases]]\nviscosity.eta0 = '2 Pa*s'\n",
     "label every case or none"),
    ("[figure]\nx = 'viscosity.tau'\n", "figure.x: viscosity.tau is not a study key"),
    ("[figure]\nwhy = 'max_phi'\n", "figure.why: unknown key"),
])
def test_invalid_study_gives_one_line(tmp_path, body, message):
    path = _write_study(tmp_path, body)
    with pytest.raises(SceneError) as err:
        load_study(path)
    text = str(err.value)
    assert message in text and "\n" not in text and str(path) in text


@pytest.mark.parametrize("study_table, message", [
    ("name = 'x'\nbase = 'nowhere.toml'\n", "study.base: "),
    ("name = 'x'\n", "study.base: required string"),
    ("name = 'x'\nbase = 'b.toml'\nseeds = [1, 'two']\n", "study.seeds: expected a list of integers"),
    ("name = 'x'\nbase = 'b.toml'\nseeds = [1]\nseed_keys = ['time.end']\n", "time.end is not an integer"),
    ("name = 'x'\nbase = 'b.toml'\nsedes = [1]\n", "study.sedes: unknown key (did you mean study.seeds?)"),
])
def test_invalid_study_table(tmp_path, study_table, message):
    (tmp_path / "b.toml").write_text("[scene]\nmodel = 'well-mixed'\n")
    path = tmp_path / "s.toml"
    path.write_text("[study]\n" + study_table)
    with pytest.raises(SceneError, match=None) as err:
        load_study(path)
    assert message in str(err.value)


def test_cli_refuses_an_invalid_study_and_writes_nothing(tmp_path, capsys):
    path = _write_study(tmp_path, "[grid]\nparameters.young_modulus = ['-2 MPa']\n")
    out = tmp_path / "sweep"
    assert main(["sweep", str(path), "--workers", "0", "--output", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "parameters.young_modulus: must be > 0" in err[0]
    assert not out.exists()
