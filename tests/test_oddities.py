"""The remaining tracebacks and silent oddities of issue 21, item 7: one line each, or the right result."""
import subprocess
import sys

import numpy as np
import pytest

from fipy_rafts import mesh as mesh_module
from fipy_rafts.cli import main
from fipy_rafts.ligand import user_pattern
from fipy_rafts.mesh import MeshSpec, build_mesh
from fipy_rafts.scene import SceneError, load_scene
from fipy_rafts.study import load_study

from test_faults import TINY, one_error_line, write_scene


@pytest.mark.parametrize("overrides, words", [
    (["parameters.young_modulus='1e-300 MPa'"], ["parameters.young_modulus", ">= 1e-06 MPa"]),
    (["ligand.spot_count=100000000"], ["ligand.spot_count", "[1, 10000]"]),
    (["mesh.rim_size='1e-4 um'"], ["mesh.rim_size", "choose a larger rim size"]),
    (["ligand.pattern='file'", "ligand.pattern_file='zeros.npy'"], ["all values are zero"]),
])
def test_one_line_for_each(tmp_path, capsys, monkeypatch, overrides, words):
    monkeypatch.chdir(tmp_path)
    np.save(tmp_path / "zeros.npy", np.zeros(41))
    args = ["-q", "run", str(write_scene(tmp_path)), "--output", str(tmp_path / "run")]
    for o in overrides:
        args += ["--set", o]
    with _no_warnings():
        code = main(args)
    one_error_line(capsys, code, 2, *words)
    assert not (tmp_path / "run").exists()


class _no_warnings:
    def __enter__(self):
        import warnings
        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("error", RuntimeWarning)

    def __exit__(self, *exc):
        self._ctx.__exit__(*exc)


def test_a_huge_uniform_pattern_is_a_uniform_source():
    pts = np.zeros((3, 2))
    np.testing.assert_allclose(user_pattern(np.full(3, 1e308), pts, np.ones(3)), 1.0)


def test_a_scene_and_a_study_with_a_byte_order_mark(tmp_path):
    scene = tmp_path / "bom.toml"
    scene.write_bytes(b"\xef\xbb\xbf" + TINY.encode())
    assert load_scene(scene).scene.name == "tiny"
    study = tmp_path / "study.toml"
    study.write_bytes(b"\xef\xbb\xbf" + f"[study]\nname = 's'\nbase = 'bom.toml'\n".encode())
    assert len(load_study(study).runs) == 1


@pytest.mark.parametrize("body, words", [
    ("[grid]\nscene.description = ['" + "x" * 120 + "']\n", ["its label", "use shorter values"]),
    ("[grid]\ninitial.xi = [0.1, 0.2]\n[figure]\ny = ['activation_tiem']\n",
     ["figure.y", "'activation_tiem' is not a summary observable", "activation_time"]),
    ("[grid]\ninitial.xi = [0.1, 0.2]\n[figure]\nx = 'max_ph'\n", ["figure.x", "'max_ph'"]),
])
def test_study_oddities_are_one_line(tmp_path, body, words):
    write_scene(tmp_path)
    study = tmp_path / "study.toml"
    study.write_text("[study]\nname = 's'\nbase = 'tiny.toml'\n" + body)
    with pytest.raises(SceneError) as info:
        load_study(study)
    for w in words:
        assert w in str(info.value)


def test_a_mesh_needing_more_memory_than_there_is(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(mesh_module, "available_memory", lambda: 1e4)      # 10 kB
    code = main(["-q", "run", str(write_scene(tmp_path)), "--output", str(tmp_path / "run")])
    one_error_line(capsys, code, 2, "GB", "available", "mesh.cell_size")
    assert not (tmp_path / "run").exists()


def test_a_stopped_run_with_a_closed_stderr_exits_3(tmp_path):
    scene = write_scene(tmp_path)
    code = ("import sys, os; os.close(2); from fipy_rafts.cli import main; "
            f"sys.exit(main(['-q', 'run', {str(scene)!r}, '--output', {str(tmp_path / 'run')!r}, "
            "'--set', 'initial.zeta=0.1', '--set', 'solver.species_min=0.09999']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120)
    assert proc.returncode == 3
