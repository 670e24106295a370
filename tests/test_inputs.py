"""Inputs identified by their content (issue 21, item 1): a ligand pattern file counts by its bytes and a
relative one lies beside its scene file; the mesh cache is checked when loaded and an unwritable cache is a
warning; the resolved scene.toml reproduces the run's values bit for bit; a description is not physics."""
import logging
import os

import numpy as np
import pytest

from fipy_rafts import mesh as mesh_module
from fipy_rafts.cli import main
from fipy_rafts.mesh import MeshSpec, build_mesh
from fipy_rafts.output import scene_hash
from fipy_rafts.scene import SECTIONS, load_scene, scene_from_dict
from fipy_rafts.study import load_study
from fipy_rafts.sweep import run_study

from test_faults import TINY, one_error_line, write_scene

SPEC = MeshSpec(cell_size=1.5, radius=3.0)          # TINY's mesh


def _pattern_scene(folder, values):
    np.save(folder / "pattern.npy", values)
    return write_scene(folder, TINY.replace('model = "species"', 'model = "species"\n[ligand]\n'
                                            'pattern = "file"\npattern_file = "pattern.npy"'))


def test_a_relative_pattern_file_lies_beside_the_scene_file(tmp_path, monkeypatch):
    n = build_mesh(SPEC).n_cells
    scene_dir = tmp_path / "scenes"
    scene_dir.mkdir()
    path = _pattern_scene(scene_dir, np.linspace(1, 2, n))
    monkeypatch.chdir(tmp_path)                      # not the scene's folder
    scene = load_scene(path)
    assert scene.ligand.pattern_file == str(scene_dir / "pattern.npy")
    assert len(scene.ligand.pattern_file_sha256) == 64


def test_a_changed_pattern_file_refuses_the_restart_and_reruns_in_a_sweep(tmp_path, capsys):
    n = build_mesh(SPEC).n_cells
    path = _pattern_scene(tmp_path, np.linspace(1, 2, n))
    folder = tmp_path / "run"
    assert main(["-q", "run", str(path), "--output", str(folder)]) == 0
    np.save(tmp_path / "pattern.npy", np.linspace(2, 1, n))          # another pattern, same name
    capsys.readouterr()
    code = main(["-q", "run", str(path), "--output", str(folder), "--restart", "--set", "time.end='3 s'"])
    one_error_line(capsys, code, 2, "restart refused", "ligand.pattern_file_sha256")
    # the resolved scene.toml of the run names the old content: refused in one line too
    code = main(["-q", "run", str(folder / "scene.toml"), "--output", str(tmp_path / "other")])
    one_error_line(capsys, code, 2, "ligand.pattern_file", "content changed")

    study = tmp_path / "study.toml"
    study.write_text(f"[study]\nname = 's'\nbase = '{path.name}'\n[grid]\ninitial.xi = [0.1]\n")
    first = run_study(load_study(study), tmp_path / "sweep", workers=0, figure=False)
    np.save(tmp_path / "pattern.npy", np.linspace(1, 3, n))
    second = run_study(load_study(study), tmp_path / "sweep", workers=0, figure=False)
    assert first.records[0].status == second.records[0].status == "completed"
    assert not second.records[0].resumed                              # run again for the new pattern
    assert first.records[0].run.label != second.records[0].run.label


@pytest.mark.parametrize("damage", ["half the triangles", "stretched in x", "another spec"])
def test_a_tampered_mesh_cache_is_rebuilt(tmp_path, monkeypatch, caplog, damage):
    monkeypatch.setenv("FIPY_RAFTS_CACHE", str(tmp_path / "cache"))
    spec = MeshSpec(cell_size=1.0, radius=5.0)
    good = build_mesh(spec)
    (cache_file,) = (tmp_path / "cache").glob("*.npz")
    v, t = good.vertices.copy(), good.triangles.copy()
    if damage == "half the triangles":
        t = t[: len(t) // 2]
    elif damage == "stretched in x":
        v[:, 0] *= 2
    if damage == "another spec":             # another spec's cache file copied over this one
        build_mesh(MeshSpec(cell_size=0.9, radius=5.0))
        (other,) = set((tmp_path / "cache").glob("*.npz")) - {cache_file}
        cache_file.write_bytes(other.read_bytes())
    else:
        np.savez(cache_file, vertices=v, triangles=t)
    with caplog.at_level(logging.WARNING, logger="fipy_rafts"):
        again = build_mesh(spec)
    np.testing.assert_array_equal(again.triangles, good.triangles)
    assert abs(again.area - 78.036) < 1e-3
    assert "mesh cache" in caplog.text


@pytest.mark.parametrize("where", ["a file in its place", "under a file"])
def test_an_unwritable_mesh_cache_is_a_warning(tmp_path, monkeypatch, caplog, where):
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    monkeypatch.setenv("FIPY_RAFTS_CACHE", str(blocker if where == "a file in its place" else blocker / "c"))
    with caplog.at_level(logging.WARNING, logger="fipy_rafts"):
        mesh = build_mesh(MeshSpec(cell_size=1.5, radius=2.9))
    assert mesh.n_cells > 0 and "cannot be written" in caplog.text


def test_mesh_cache_files_follow_the_umask(tmp_path, monkeypatch):
    monkeypatch.setenv("FIPY_RAFTS_CACHE", str(tmp_path / "cache"))
    old = os.umask(0o022)
    try:
        build_mesh(MeshSpec(cell_size=1.5, radius=2.8))
    finally:
        os.umask(old)
    (cache_file,) = (tmp_path / "cache").glob("*.npz")
    assert cache_file.stat().st_mode & 0o777 == 0o644


def test_the_resolved_scene_reads_back_bit_for_bit(tmp_path):
    scene = scene_from_dict({"viscosity": {"eta0": "100 Pa*s"}, "parameters": {"young_modulus": "4e6 Pa",
                             "mobility_xi": "7e-17 m^2/(Pa*s)"}, "time": {"end": "0.1 h"},
                             "output": {"snapshot_times": ["1e-3 min", "3 s"]}})
    assert scene.viscosity.eta0 != 1e-4             # 9.999999999999999e-05
    path = tmp_path / "scene.toml"
    path.write_text(scene.to_toml())
    again = load_scene(path)
    assert again.to_toml().splitlines()[1:] == scene.to_toml().splitlines()[1:]
    for name in SECTIONS:
        if name != "parameters":                  # whose epsilon and gamma come from the set until resolved
            assert getattr(again, name) == getattr(scene, name), name
    for key in ("young_modulus", "mobility_xi", "epsilon", "gamma"):
        assert getattr(again.parameters, key) == getattr(scene.parameters, key), key
    # the hash sees 12 digits, as before: run folders of earlier versions keep their hash
    old_text = scene.to_toml().replace("9.999999999999999e-05 MPa*s", "0.0001 MPa*s")
    assert old_text != scene.to_toml()
    assert scene_hash(old_text) == scene_hash(scene.to_toml())


def test_restart_with_the_run_s_own_scene_toml_and_a_changed_description(tmp_path, capsys):
    path = write_scene(tmp_path, TINY.replace('name = "tiny"', 'name = "tiny"\ndescription = "first"')
                       + '[viscosity]\neta0 = "100 Pa*s"\n')
    folder = tmp_path / "run"
    assert main(["-q", "run", str(path), "--output", str(folder)]) == 0
    assert main(["-q", "run", str(folder / "scene.toml"), "--output", str(folder), "--restart",
                 "--set", "time.end='3 s'", "--set", "scene.description='second'"]) == 0
    # a value that differs beyond 12 digits is another scene
    capsys.readouterr()
    code = main(["-q", "run", str(path), "--output", str(folder), "--restart", "--set", "time.end='4 s'",
                 "--set", "viscosity.eta0='0.0001 MPa*s'"])
    one_error_line(capsys, code, 2, "restart refused", "viscosity.eta0")
