"""Faults and bad input: refused actions change nothing, one run per folder, user errors are one line.

Exit status of `fipy-rafts`: 2 for refused input (scene, command line, run folder, mesh), 3 for a run
that stopped with a diagnosis; either way one line on stderr and nothing half-written.
"""
import hashlib
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from fipy_rafts import mesh as mesh_module
from fipy_rafts.cli import main
from fipy_rafts.mesh import MAX_CELLS, MeshError, MeshSpec, build_mesh
from fipy_rafts.output import (CheckpointSchedule, RunDirectory, RunLock, atomic_write_text,
                               read_checkpoint, write_checkpoint)
from fipy_rafts.scene import SceneError, load_scene, scene_from_dict
from fipy_rafts.simulation import RunStopped, Simulation, run_scene
from fipy_rafts.stability import MIN_REST_STRETCH, analyze_scene, rest_state

#: a species-only scene of two fixed steps on 41 cells (well under a second)
TINY = """
[scene]
name = "tiny"
model = "species"
[mesh]
cell_size = "1.5 um"
radius = "3 um"
[time]
end = "2 s"
dt_initial = "1 s"
adaptive = false
[output]
figures = false
vtu = false
log_interval = 1e9
"""


def write_scene(folder, text=TINY, name="tiny.toml"):
    path = folder / name
    path.write_text(text)
    return path


def folder_state(folder):
    """Every file under ``folder`` with its bytes' hash and its modification time."""
    return {str(p.relative_to(folder)): (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def one_error_line(capsys, code, expected_code, *words):
    err = capsys.readouterr().err.strip().splitlines()
    assert code == expected_code, err
    assert len(err) == 1, err
    assert err[0].startswith("fipy-rafts")
    for w in words:
        assert w in err[0], err[0]
    return err[0]


@pytest.fixture
def finished_run(tmp_path):
    """A completed tiny run: (scene path, run folder)."""
    scene = write_scene(tmp_path)
    folder = tmp_path / "run"
    assert main(["-q", "run", str(scene), "--output", str(folder)]) == 0
    return scene, folder


# ------------------------------------------------------------------ refused restarts change nothing
@pytest.mark.parametrize("damage", ["changed scene", "torn checkpoint", "wrong size", "nan", "past the end"])
def test_refused_restart_leaves_the_folder_as_it_was(finished_run, capsys, damage):
    scene, folder = finished_run
    args = ["-q", "run", str(scene), "--output", str(folder), "--restart"]
    ck = folder / "checkpoint.npz"
    if damage == "changed scene":
        args += ["--set", "parameters.young_modulus='7 MPa'"]
        words = ["restart refused", "parameters.young_modulus"]
    elif damage == "torn checkpoint":
        ck.write_bytes(ck.read_bytes()[:300])
        words = ["not a readable"]
    else:
        good = read_checkpoint(ck)
        state = dict(good)
        if damage == "wrong size":
            state["species_xi"] = state["species_xi"][:-1]
            words = ["species_xi", "cells"]
        elif damage == "nan":
            state["species_zeta"] = np.where(np.arange(len(state["species_zeta"])) == 3, np.nan,
                                             state["species_zeta"])
            words = ["non-finite", "species_zeta"]
        else:
            state["stepper_t"] = np.float64(5.0)
            words = ["t = 5 s", "outside"]
        write_checkpoint(ck, state, scene_toml_text=good.scene_toml, metadata=good.metadata,
                         ignore=[str(x) for x in np.load(ck)["__hash_ignore__"]])
    capsys.readouterr()
    before = folder_state(folder)
    code = main(args)
    one_error_line(capsys, code, 2, *words)
    assert folder_state(folder) == before


def test_restart_without_checkpoint_is_refused_and_creates_nothing(tmp_path, capsys):
    scene = write_scene(tmp_path)
    code = main(["-q", "run", str(scene), "--output", str(tmp_path / "new"), "--restart"])
    one_error_line(capsys, code, 2, "no checkpoint")
    assert not (tmp_path / "new").exists()


# ------------------------------------------------------------------ one run per folder
def test_a_second_run_into_a_folder_in_use_is_refused(tmp_path, capsys):
    scene = write_scene(tmp_path)
    folder = tmp_path / "run"
    folder.mkdir()
    with RunLock(folder):              # another run holds the folder (a second open file, as another process)
        code = main(["-q", "run", str(scene), "--output", str(folder)])
        line = one_error_line(capsys, code, 2, "in use by another run", f"pid {os.getpid()}")
        assert os.uname().nodename in line
        assert sorted(p.name for p in folder.iterdir()) == [".lock"]
    assert list(folder.iterdir()) == []                      # the lock file goes with its owner


def test_a_lock_left_by_a_killed_run_does_not_block(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / ".lock").write_text(json.dumps({"pid": 999999, "host": "gone", "since": "then"}))
    with RunLock(folder):
        assert json.loads((folder / ".lock").read_text())["pid"] == os.getpid()
    assert not (folder / ".lock").exists()


def test_a_second_process_into_a_running_folder_is_refused(tmp_path):
    """Two processes into one folder: the second exits 2 naming the first, whose rows are intact."""
    scene = write_scene(tmp_path, TINY.replace('end = "2 s"', 'end = "1000 s"') + '[ligand]\nkernel = "none"\n')
    folder = tmp_path / "run"
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    cmd = [sys.executable, "-m", "fipy_rafts", "-q", "run", str(scene), "--output", str(folder)]
    first = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    csv = folder / "timeseries.csv"
    while first.poll() is None and not (csv.is_file() and csv.read_text().count("\n") >= 3):
        time.sleep(0.01)
    second = subprocess.run(cmd, env=env, stderr=subprocess.PIPE, text=True)
    first.send_signal(signal.SIGTERM)
    first.communicate()
    assert second.returncode == 2, second.stderr
    assert f"in use by another run (pid {first.pid} on {os.uname().nodename}" in second.stderr
    assert first.returncode == 128 + signal.SIGTERM
    t = [float(line.split(",")[0]) for line in csv.read_text().splitlines()[1:]]
    assert t == [float(k) for k in range(len(t))]          # one run's rows, each once, in order


def test_a_new_run_into_a_folder_with_results_needs_overwrite(finished_run, capsys):
    scene, folder = finished_run
    (folder / "snapshots" / "t00000099.000s.npz").write_bytes(b"an old run's snapshot")
    (folder / "figures").mkdir(exist_ok=True)
    (folder / "figures" / "old.png").write_bytes(b"an old figure")
    (folder / "notes.txt").write_text("mine")
    before = folder_state(folder)
    capsys.readouterr()
    code = main(["-q", "run", str(scene), "--output", str(folder)])
    one_error_line(capsys, code, 2, "holds the results of an earlier run", "completed", "--overwrite")
    assert folder_state(folder) == before
    code = main(["-q", "run", str(scene), "--output", str(folder), "--restart", "--overwrite"])
    one_error_line(capsys, code, 2, "choose one")
    assert main(["-q", "run", str(scene), "--output", str(folder), "--overwrite"]) == 0
    names = sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())
    assert names == ["checkpoint.npz", "notes.txt", "provenance.json", "scene.toml",
                     "snapshots/t00000002.000s.npz", "timeseries.csv"]
    assert (folder / "notes.txt").read_text() == "mine"
    prov = json.loads((folder / "provenance.json").read_text())
    assert prov["previous_sessions"] == [] and prov["session"]["status"] == "completed"


@pytest.mark.parametrize("target", ["a file", "read-only"])
def test_unusable_output_is_one_line(tmp_path, capsys, monkeypatch, target):
    scene = write_scene(tmp_path)
    out = tmp_path / "out"
    if target == "a file":
        out.write_text("not a folder")
        words = ["not a folder"]
    else:
        out.mkdir()
        real_open = os.open

        def read_only_open(path, flags, *args):      # a read-only folder (tests may run as root)
            if str(path).startswith(str(out)) and flags & os.O_CREAT:
                raise PermissionError(13, "Permission denied", str(path))
            return real_open(path, flags, *args)

        monkeypatch.setattr(os, "open", read_only_open)
        words = ["cannot write there", "Permission denied"]
    code = main(["-q", "run", str(scene), "--output", str(out)])
    one_error_line(capsys, code, 2, *words)
    monkeypatch.undo()
    assert (out.read_text() == "not a folder") if target == "a file" else list(out.iterdir()) == []


def test_the_next_session_removes_temporary_files_a_killed_run_left(finished_run):
    scene, folder = finished_run
    leftovers = [folder / ".checkpoint.npz.0123456789ab.npz",
                 folder / "snapshots" / ".t00000002.000s.npz.a1b2c3d4e5f6.npz"]
    for p in leftovers:
        p.write_bytes(b"half a file")
    (folder / ".mine").write_text("a user's hidden file")
    assert main(["-q", "run", str(scene), "--output", str(folder), "--restart"]) == 0
    assert not any(p.exists() for p in leftovers) and (folder / ".mine").exists()


# ------------------------------------------------------------------ provenance never stays "running"
def test_a_failing_run_records_failed_and_keeps_its_last_good_state(tmp_path, monkeypatch):
    sc = load_scene(write_scene(tmp_path, TINY.replace('end = "2 s"', 'end = "4 s"')))
    folder = tmp_path / "run"
    original = Simulation.observe
    count = [0]

    def failing_observe(self, *args):
        count[0] += 1
        if count[0] == 4:                  # while observing step 3
            raise MemoryError("out of memory")
        return original(self, *args)

    monkeypatch.setattr(Simulation, "observe", failing_observe)
    with pytest.raises(MemoryError):
        run_scene(sc, folder)
    session = json.loads((folder / "provenance.json").read_text())["session"]
    assert session["status"] == "failed" and "MemoryError: out of memory" in session["message"]
    assert float(read_checkpoint(folder / "checkpoint.npz")["stepper_t"]) == 2.0     # step 2, the last written
    assert not (folder / ".lock").exists()
    monkeypatch.undo()
    run_scene(sc, folder, restart=True)
    assert len((folder / "timeseries.csv").read_text().splitlines()) == 1 + 5


def test_a_stopped_run_records_stopped(tmp_path):
    sc = load_scene(write_scene(tmp_path)).replace(solver={"species_max": 0.102},
                                                  ligand={"kernel": "step", "amount_ratio": 1.0})
    with pytest.raises(RunStopped, match="left the allowed range"):
        run_scene(sc, tmp_path / "run")
    assert json.loads((tmp_path / "run" / "provenance.json").read_text())["session"]["status"] == "stopped"


def test_a_run_that_cannot_start_leaves_nothing(tmp_path, capsys):
    pattern = tmp_path / "iota.npy"
    np.save(pattern, np.ones(7))                  # readable, but not one value per cell
    scene = write_scene(tmp_path, TINY + f'[ligand]\npattern = "file"\npattern_file = "{pattern}"\n')
    code = main(["-q", "run", str(scene), "--output", str(tmp_path / "run")])
    one_error_line(capsys, code, 2, "ligand.pattern_file", "7 values", "41 cells")
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------ checkpoints by wall time
def test_checkpoint_schedule_by_simulated_and_wall_time():
    now = [0.0]
    s = CheckpointSchedule(interval=10.0, wall_interval=60.0, next_time=0.0, clock=lambda: now[0])
    assert s.due(0.0)
    s.written(0.0)
    assert not s.due(9.0)
    now[0] = 59.0
    assert not s.due(9.5) and s.due(10.0)
    now[0] = 60.0
    assert s.due(9.5)                                    # a minute of wall time, whatever the simulated time
    s.written(9.5)
    assert s.next_time == 19.5 and not s.due(19.0)


@pytest.mark.parametrize("wall_interval, expected", [("1e-6 s", [0.0, 1.0, 2.0, 3.0, 4.0]),
                                                     ("1 h", [0.0, 0.0, 0.0, 0.0, 4.0])])
def test_a_short_run_has_recent_checkpoints_by_wall_time(tmp_path, monkeypatch, wall_interval, expected):
    """checkpoint_interval beyond the run: only the wall-time schedule writes checkpoints between the first
    (t = 0) and the last; a kill after any step finds the checkpoint ``expected`` on disk."""
    text = TINY.replace('end = "2 s"', 'end = "4 s"').replace(
        "[output]", f'[output]\ncheckpoint_interval = "1 h"\ncheckpoint_wall_interval = "{wall_interval}"')
    folder = tmp_path / "run"
    original = Simulation.write
    on_disk = []

    def write_then_look(self):
        original(self)
        on_disk.append(float(read_checkpoint(folder / "checkpoint.npz")["stepper_t"]))

    monkeypatch.setattr(Simulation, "write", write_then_look)
    run_scene(load_scene(write_scene(tmp_path, text)), folder)
    assert on_disk == expected


# ------------------------------------------------------------------ mesh size
def test_mesh_expecting_too_many_cells_is_refused_before_meshing(tmp_path, capsys):
    with pytest.raises(SceneError, match=r"about 1\.81e\+10 cells, more than the limit of 1,000,000"):
        scene_from_dict({"mesh": {"cell_size": "1e-4 um"}})
    with pytest.raises(MeshError, match="more than the limit"):
        build_mesh(MeshSpec(cell_size=1e-4))
    assert MeshSpec(cell_size=0.5, rim_size=0.15).expected_cell_count() > 1.5 * MeshSpec(cell_size=0.5) \
        .expected_cell_count()                    # the rim refinement counts (gmsh: 1581 vs 755 cells)
    assert MAX_CELLS == 1_000_000


def test_a_mesh_that_does_not_match_its_spec_is_an_error_and_is_not_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("FIPY_RAFTS_CACHE", str(tmp_path / "cache"))      # not the cache other tests share
    coarse = build_mesh(MeshSpec(cell_size=2.0), cache=False)

    def gmsh_gave_up(spec, geo_file):             # a few huge triangles for a fine spec
        return coarse.vertices, coarse.triangles, "x"

    monkeypatch.setattr(mesh_module, "_generate", gmsh_gave_up)
    with pytest.raises(MeshError, match=r"largest edge of .* for a requested size of 0\.5 um"):
        build_mesh(MeshSpec(cell_size=0.5, radius=4.9))
    assert not list((tmp_path / "cache").glob("*.npz"))


def test_a_damaged_mesh_cache_file_is_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("FIPY_RAFTS_CACHE", str(tmp_path / "cache"))
    spec = MeshSpec(cell_size=1.5, radius=2.9)
    good = build_mesh(spec)
    (cache_file,) = (tmp_path / "cache").glob("*.npz")
    for damage in (b"garbage", cache_file.read_bytes()[:100]):
        cache_file.write_bytes(damage)
        again = build_mesh(spec)
        np.testing.assert_array_equal(again.triangles, good.triangles)
        assert len(np.load(cache_file)["triangles"]) == good.n_cells          # rewritten


# ------------------------------------------------------------------ input ranges, names, files
@pytest.mark.parametrize("overrides, words", [
    (["initial.noise=1e6"], ["initial.noise", "[-1e+06, 1e+06]", "species range"]),
    (["initial.xi=0.4", "initial.noise=0.5", "solver.species_max=0.8"], ["initial.noise", "0.9"]),
    (["ligand.seed=-1"], ["ligand.seed: must be >= 0"]),
    (["initial.noise=0.01", "initial.noise_seed=-1"], ["initial.noise_seed: must be >= 0"]),
    (["ligand.pattern='file'", "ligand.pattern_file='no/such.npy'"], ["ligand.pattern_file", "no such file"]),
    (["scene.name='../../x'"], ["scene.name: must be a plain name"]),
    (["scene.name='/srv/abs'"], ["scene.name: must be a plain name"]),
    (["scene.name=''"], ["scene.name: must be a plain name"]),
    (["scene.name='.hidden'"], ["scene.name: must be a plain name"]),
    (["parameters.young_modulus=1e308"], ["parameters.young_modulus: must be <= 1e+06 MPa"]),
    (["mesh.cell_size='1e-3 um'"], ["mesh.cell_size", "6.53e+07 cells", "limit of 1,000,000"]),
])
def test_bad_input_is_refused_at_load_in_one_line(tmp_path, capsys, monkeypatch, overrides, words):
    monkeypatch.chdir(tmp_path)
    args = ["-q", "run", str(write_scene(tmp_path))]
    for o in overrides:
        args += ["--set", o]
    code = main(args)
    one_error_line(capsys, code, 2, *words)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.toml"]


def test_a_plain_name_is_the_folder_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sc = scene_from_dict({"scene": {"name": "demo-1.5_b", "model": "well-mixed"}, "time": {"end": "10 s"},
                          "output": {"figures": False}})
    assert sc.scene.name == "demo-1.5_b"
    assert main(["-q", "run", str(write_scene(tmp_path, sc.to_toml(), "wm.toml"))]) == 0
    assert (tmp_path / "results" / "demo-1.5_b" / "timeseries.csv").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results", "wm.toml"]


def test_empty_and_non_utf8_scene_files_are_refused(tmp_path, capsys):
    empty = write_scene(tmp_path, "# nothing but a comment\n", "empty.toml")
    code = main(["-q", "run", str(empty), "--output", str(tmp_path / "out")])
    one_error_line(capsys, code, 2, "the scene file is empty")
    latin = tmp_path / "latin.toml"
    latin.write_bytes('[scene]\nname = "caf\u00e9"\n'.encode("latin-1"))
    code = main(["-q", "run", str(latin), "--output", str(tmp_path / "out")])
    one_error_line(capsys, code, 2, "not UTF-8", "0xe9")
    assert not (tmp_path / "out").exists()


def test_outer_pressure_without_a_usable_rest_state(tmp_path, capsys):
    scene = write_scene(tmp_path, TINY.replace('model = "species"', 'model = "full"'))
    for p_o in ("'10 MPa'", "'1 GPa'"):
        code = main(["-q", "run", str(scene), "--set", f"parameters.outer_pressure={p_o}", "--output",
                     str(tmp_path / "out")])
        one_error_line(capsys, code, 2, "parameters.outer_pressure", "phi0 =", "p_o <= 6.56 MPa")
    assert not (tmp_path / "out").exists()
    code = main(["analyze", str(scene), "--set", "parameters.outer_pressure='10 MPa'"])
    out = capsys.readouterr().out
    assert code == 0
    assert "outer pressure p_o = 10 MPa: rest thickness stretch phi0 = 0.1659" in out and "NOT USABLE" in out
    # independent check of phi0: G (J - 1/J^2) = p_o with G = 5/3 MPa, p_o = 10 MPa
    J = 1 / 0.16590
    assert abs(5 / 3 * (J - J ** -2) - 10.0) < 2e-3 * 10
    # the paper's ranges (E 2-13 MPa, p_o 0-1.2 MPa) are usable
    worst = rest_state(scene_from_dict({"parameters": {"young_modulus": 2.0, "outer_pressure": 1.2}}).parameters)
    assert worst["usable"] and 0.49 < worst["phi0"] < 0.491 and MIN_REST_STRETCH == 0.25
    r = analyze_scene(scene_from_dict({"parameters": {"outer_pressure": "1 GPa"}}), xi_values=[0.1])
    assert not r["rest_equilibrium"]["usable"] and any("NO USABLE REST STATE" in w for w in r["warnings"])


# ------------------------------------------------------------------ command line
@pytest.mark.parametrize("args, words", [
    (["compare", "demo", "--ladder", "1"], ["--ladder 1:", "HF:TF"]),
    (["compare", "demo", "--ladder", "1:2:3"], ["--ladder 1:2:3:", "HF:TF"]),
    (["compare", "demo", "--ladder", "0:1"], ["--ladder 0:1:", "positive"]),
    (["compare", "demo", "--solvers", "foo"], ["--solvers", "invalid choice: 'foo'"]),
    (["compare", "demo", "--solvers", "monolithic", "--reference", "staggered"],
     ["--reference staggered: not among --solvers monolithic"]),
    (["run", "demo", "--frobnicate"], ["unrecognized arguments: --frobnicate"]),
])
def test_bad_command_lines_are_one_line(tmp_path, capsys, monkeypatch, args, words):
    monkeypatch.chdir(tmp_path)
    try:
        code = main(["-q", *args])
    except SystemExit as exc:               # argparse
        code = exc.code
    one_error_line(capsys, code, 2, *words)
    assert list(tmp_path.iterdir()) == []


def test_closed_stdout_is_not_a_traceback():
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.Popen([sys.executable, "-m", "fipy_rafts", "show-defaults"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env)
    proc.stdout.close()                       # the reader went away (`| head`)
    err = proc.stderr.read().decode()
    proc.wait()
    assert proc.returncode == 141 and "Traceback" not in err and err == ""


# ------------------------------------------------------------------ file modes
@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_output_files_respect_the_umask(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
        write_checkpoint(tmp_path / "c.npz", {"x": np.ones(2)}, scene_toml_text="[scene]\n")
        RunDirectory(tmp_path / "run").write_provenance("[scene]\n")
        plain = tmp_path / "plain.txt"
        plain.write_text("x")                 # what any other program would create
    finally:
        os.umask(old)
    for p in (tmp_path / "a.txt", tmp_path / "c.npz", tmp_path / "run" / "provenance.json", plain):
        assert p.stat().st_mode & 0o777 == mode, (p.name, oct(p.stat().st_mode))
