"""The fipy-rafts command: help lists scenes, bad scenes write nothing, analyze, well-mixed run."""
import csv
import json

import pytest

from fipy_rafts.cli import main


def test_help_lists_scenes(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "scenes in runs/" in out and "well-mixed" in out and "convergence" in out


@pytest.mark.parametrize("body, key", [
    ("[parameters]\nyoung_modulus = '-2 MPa'\n", "parameters.young_modulus"),
    ("[mesh]\ncell_size = '7 um'\n", "mesh.cell_size"),
    ("[viscosity]\neta0 = '-3 Pa*s'\n", "viscosity.eta0"),
    ("[initial]\nxi = 1.5\n", "initial.xi"),
    ("[parameters]\nouter_pressure = '1 s'\n", "parameters.outer_pressure"),
    ("[mesh]\nradius = '-1 um'\n", "mesh.radius"),
    ("[ligand]\nspot_radios = '1 um'\n", "did you mean ligand.spot_radius"),
])
def test_invalid_scene_gives_one_line_and_writes_nothing(tmp_path, capsys, body, key):
    scene = tmp_path / "bad.toml"
    scene.write_text("[scene]\nname = 'bad'\nmodel = 'well-mixed'\n" + body)
    out = tmp_path / "results"
    code = main(["run", str(scene), "--output", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and key in err[0]
    assert not out.exists()


def test_bad_override_on_command_line(tmp_path, capsys):
    code = main(["run", "well-mixed", "--set", "time.end=-5", "--output", str(tmp_path / "r")])
    assert code == 2
    assert "time.end: must be > 0" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_analyze_json_flags_literal(capsys):
    assert main(["analyze", "literal", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert not r["rest"]["resolved"] and r["warnings"]


def test_analyze_text_reports_stable_rest_with_model_relation(capsys):
    assert main(["analyze", "well-mixed", "--relation", "model"]) == 0
    out = capsys.readouterr().out
    assert "rest state xi = 0.1: STABLE" in out


def test_well_mixed_run_writes_series_and_figure(tmp_path, capsys):
    out = tmp_path / "wm"
    assert main(["-q", "run", "well-mixed", "--set", "time.end='1200 s'", "--output", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "timeseries.csv")))
    assert float(rows[-1]["t"]) == 1200.0
    peak = max(rows, key=lambda r: float(r["xi_mean"]))
    assert 300 < float(peak["t"]) < 1000
    assert (out / "figures" / "timeseries.png").stat().st_size > 10_000
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["session"]["status"] == "completed"
    assert "young_modulus" in (out / "scene.toml").read_text()
