"""Ctrl-C at any moment of `fipy-rafts` (issue 21): one line on stderr, exit status 130, nothing half-written.

The command is started as a process (``python -m fipy_rafts`` and the console script) and sent SIGINT once it
has reached a given state, seen in ``/proc/<pid>``: numpy mapped (the command's imports have begun; SciPy, FiPy
and the rest still take a large part of a second of CPU), or gmsh's library mapped and 0.25 s of CPU spent since
(``import gmsh`` is done, and the scene's mesh takes gmsh over half a second of CPU).  Each test then checks
from the files which state the signal met.  Before the interpreter reaches the package, a SIGINT is Python's
own (it ends the process by the signal, or with a traceback from ``site``): no delay here is measured from the
process start.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from test_faults import TINY, write_scene

pytestmark = pytest.mark.skipif(not Path("/proc/self/maps").is_file(), reason="needs /proc/<pid>/maps (Linux)")

#: a mesh of ~28 000 triangles (gmsh takes over half a second of CPU, import gmsh 0.1 s); the scene never steps
LARGE_MESH = TINY.replace('cell_size = "1.5 um"', 'cell_size = "0.4 um"').replace('radius = "3 um"',
                                                                                  'radius = "25 um"')
#: the tiny scene stepping for a long time (100 000 steps of 0.01 s)
LONG = TINY.replace('end = "2 s"', 'end = "1000 s"').replace('dt_initial = "1 s"', 'dt_initial = "0.01 s"')

CONSOLE_SCRIPT = Path(sys.executable).with_name("fipy-rafts")


def _maps(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return ""


def _cpu_seconds(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")     # utime + stime


def _interrupt(command, tmp_path, scene_text, mapped: str, delay: float = 0.0, cpu: float = 0.0):
    """Start ``command run <scene> --output <tmp>/run`` with its own empty mesh cache, send SIGINT once a path
    containing ``mapped`` is in its memory map and it has spent ``cpu`` s of CPU since, ``delay`` s later;
    returns (rc, stderr lines)."""
    scene = write_scene(tmp_path, scene_text)
    env = {**os.environ, "FIPY_RAFTS_CACHE": str(tmp_path / "cache"), "MPLBACKEND": "Agg",
           "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([*command, "run", str(scene), "--output", str(tmp_path / "run")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    try:
        deadline = time.time() + 120
        while mapped not in _maps(proc.pid):
            assert proc.poll() is None and time.time() < deadline, f"{mapped} never mapped"
            time.sleep(0.005)
        cpu0 = _cpu_seconds(proc.pid)
        while _cpu_seconds(proc.pid) < cpu0 + cpu:
            assert proc.poll() is None and time.time() < deadline, f"not {cpu} s of CPU after {mapped}"
            time.sleep(0.005)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        err = proc.communicate(timeout=120)[1].decode()
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, err.strip().splitlines()


def _one_line(rc, err):
    assert rc == 130 and not any("Traceback" in line for line in err), "\n".join(err)
    assert err and err[-1].startswith("fipy-rafts: interrupted"), err


def _nothing_written(tmp_path):
    assert not (tmp_path / "run").exists()
    assert not list((tmp_path / "cache").glob("*.npz")) if (tmp_path / "cache").exists() else True


MODULE = [sys.executable, "-m", "fipy_rafts"]
COMMANDS = [pytest.param(MODULE, id="python -m fipy_rafts"),
            pytest.param([str(CONSOLE_SCRIPT)], id="console script",
                         marks=pytest.mark.skipif(not CONSOLE_SCRIPT.is_file(), reason="no console script"))]


@pytest.mark.parametrize("command", COMMANDS)
def test_ctrl_c_during_the_imports(tmp_path, command):
    rc, err = _interrupt(command, tmp_path, TINY, mapped="numpy")
    _one_line(rc, err)
    assert err == ["fipy-rafts: interrupted"]      # nothing logged before: still importing
    _nothing_written(tmp_path)


def test_ctrl_c_during_meshing(tmp_path):
    """gmsh set SIGINT to its default action while it meshed (exit status -2, silently); now Python's
    KeyboardInterrupt comes when gmsh returns, before the mesh is cached."""
    rc, err = _interrupt(MODULE, tmp_path, LARGE_MESH, mapped="libgmsh", cpu=0.25)
    _one_line(rc, err)
    _nothing_written(tmp_path)                     # the interrupt ends the command before the mesh is cached


@pytest.mark.parametrize("delay", [0.05, 0.2, 0.5, 1.0])
def test_ctrl_c_at_any_moment(tmp_path, delay):
    """Wherever the signal falls (imports, meshing, the session, the steps), the same line and status; a run
    folder is there only when the run had begun, and then it says "interrupted" and holds no lock."""
    rc, err = _interrupt(MODULE, tmp_path, LONG, mapped="numpy", delay=delay)
    _one_line(rc, err)
    run = tmp_path / "run"
    if run.exists():
        assert not (run / ".lock").exists()
        status = json.loads((run / "provenance.json").read_text())["session"]["status"]
        assert status == "interrupted" and (run / "checkpoint.npz").is_file()


@pytest.mark.parametrize("model", ["species", "well-mixed"])
def test_a_signal_between_the_first_two_files_of_a_run_leaves_no_folder(tmp_path, monkeypatch, model):
    """A SIGINT that lands after scene.toml is written and before provenance.json (the session's first
    two files) left a folder with scene.toml alone, which a later run refused as "holds the results of an
    earlier run (status unknown)"; the interrupt test at a 1 s delay hit it once on a fresh clone."""
    from fipy_rafts.interrupts import Interrupted
    from fipy_rafts.output import run_folder
    from fipy_rafts.simulation import run_scene
    from fipy_rafts.scene import load_scene
    from test_faults import write_scene

    real = run_folder.atomic_write_json

    def interrupted(path, record, *a, **k):
        if path.name == "provenance.json":
            raise Interrupted(signal.SIGINT)
        return real(path, record, *a, **k)

    monkeypatch.setattr(run_folder, "atomic_write_json", interrupted)
    scene = load_scene(write_scene(tmp_path, TINY.replace('model = "species"', f'model = "{model}"')))
    with pytest.raises(Interrupted):
        run_scene(scene, tmp_path / "run")
    assert not (tmp_path / "run").exists()
