"""Exact resume: a run stopped anywhere (SIGINT, SIGTERM, SIGKILL) and resumed with --restart equals the
uninterrupted run, every CSV row (all columns but wall_time), every snapshot and the final fields bit for bit.

The scene is small (79 cells, 17 steps) but has everything a step depends on: viscous mechanics (the
Kelvin-Voigt rate needs the previous deformation), adaptive BDF2 steps (two earlier states and steps),
the growth-rate limit, anderson-reuse coupling (secant columns carried from step to step), snapshots and
checkpoints on a schedule.  Signals are real: raised in this process at chosen points inside a step, and
sent to a `fipy-rafts run` subprocess at whatever moment it has reached.
"""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from fipy_rafts.interrupts import Interrupted
from fipy_rafts.output import TimeSeriesWriter
from fipy_rafts.scene import load_scene
from fipy_rafts.simulation import run_scene
from fipy_rafts.species import SpeciesSolver
from fipy_rafts.staggered import StaggeredStepper

SCENE = """
[scene]
name = "resume"
model = "full"
[mesh]
radius = "3 um"
cell_size = "1.0 um"
[viscosity]
eta0 = "1e9 Pa*s"
[ligand]
kernel_scale = "8 s"
amount_ratio = 0.05
[time]
end = "15 s"
dt_initial = "0.5 s"
dt_max = "1 s"
[solver]
coupling = "anderson-reuse"
mechanics_newton = "exact"
[output]
figures = false
vtu = false
checkpoint_interval = "3 s"
snapshot_times = ["4 s", "10 s"]
log_interval = 1e9
"""


@pytest.fixture(scope="module")
def scene_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "resume.toml"
    path.write_text(SCENE)
    return path


def _interrupt_at_accept_then_resume(tmp_path, monkeypatch, scene_text, call, check_checkpoint):
    """Run ``scene_text`` uninterrupted, then again with SIGINT after the ``call``-th accepted step;
    ``check_checkpoint(ck)`` asserts what the checkpoint holds at the interrupt; the resumed run must
    equal the uninterrupted one row by row."""
    path = tmp_path / "scene.toml"
    path.write_text(scene_text)
    reference = (tmp_path / "reference", run_scene(load_scene(path), tmp_path / "reference"))
    folder = tmp_path / "run"
    with monkeypatch.context() as m:
        raise_signal_on_call(m, StaggeredStepper, "accept", call, signal.SIGINT)
        with pytest.raises(Interrupted):
            run_scene(load_scene(path), folder)
    with np.load(folder / "checkpoint.npz") as ck:
        check_checkpoint(ck)
    run_scene(load_scene(path), folder, restart=True)
    assert_same_run(folder, reference, ["interrupted", "completed"])


def test_resume_with_the_modified_mechanics_newton(tmp_path, monkeypatch):
    # the modified Newton keeps its Jacobian factor across steps: the checkpoint holds its
    # linearisation point and loads (without them a resumed run differed by 2e-10 and in its
    # iteration counts), and the resumed run rebuilds the same factor; the species keep theirs
    # within a step only
    def kept_state_not_empty(ck):
        kept = [k for k in ck.files if k.endswith("mechanics_kept_x")]
        assert kept and ck[kept[0]].size > 0 and np.any(ck[kept[0]] != 0), "mechanics_kept_x"

    _interrupt_at_accept_then_resume(tmp_path, monkeypatch,
                                     SCENE.replace('mechanics_newton = "exact"', 'mechanics_newton = "modified"'),
                                     5, kept_state_not_empty)


def test_resume_carries_the_kept_secant_columns(tmp_path, monkeypatch):
    """anderson-reuse keeps the secant columns of the last steps: at a tight coupling tolerance (3-4
    sweeps a step) the checkpoint written at the interrupt holds them (asserted: the default scene's
    two sweeps a step form none), and the resumed run equals the uninterrupted one row by row (with the
    columns left out of the checkpoint, it does not)."""
    def columns_kept(ck):
        assert int(ck["state_accelerator_count"]) >= 1 and ck["state_accelerator_dR0"].shape[1] >= 1

    _interrupt_at_accept_then_resume(tmp_path, monkeypatch,
                                     SCENE.replace('coupling = "anderson-reuse"',
                                                   'coupling = "anderson-reuse"\ncoupling_tolerance = 1e-9'),
                                     9, columns_kept)


@pytest.fixture(scope="module")
def reference(scene_path, tmp_path_factory):
    folder = tmp_path_factory.mktemp("reference") / "run"
    summary = run_scene(load_scene(scene_path), folder)
    return folder, summary


def rows(folder):
    """Header and rows of the time series as strings (exact values), without the wall_time column."""
    lines = (folder / "timeseries.csv").read_text().splitlines()
    header = lines[0].split(",")
    keep = [i for i, c in enumerate(header) if c != "wall_time"]
    return [header[i] for i in keep], [tuple(line.split(",")[i] for i in keep) for line in lines[1:]]


def assert_same_run(folder, reference, sessions):
    ref_folder, ref_summary = reference
    ref_header, ref_rows = rows(ref_folder)
    header, got = rows(folder)
    assert header == ref_header
    assert len(got) == len(ref_rows) > 10
    for k, (a, b) in enumerate(zip(got, ref_rows)):
        assert a == b, f"row {k} differs: {dict((h, (x, y)) for h, x, y in zip(header, a, b) if x != y)}"
    names = sorted(p.name for p in (folder / "snapshots").iterdir())
    assert names == sorted(p.name for p in (ref_folder / "snapshots").iterdir())
    for name in names:
        with np.load(folder / "snapshots" / name) as a, np.load(ref_folder / "snapshots" / name) as b:
            assert set(a.files) == set(b.files)
            for key in a.files:
                assert a[key].tobytes() == b[key].tobytes(), (name, key)
    prov = json.loads((folder / "provenance.json").read_text())
    assert [s["status"] for s in prov["previous_sessions"]] + [prov["session"]["status"]] == sessions
    assert prov["summary"]["steps"] == ref_summary["steps"]
    assert prov["summary"]["rejected"] == ref_summary["rejected"]
    assert prov["summary"]["sweeps_per_step"] == ref_summary["sweeps_per_step"]
    assert leftovers(folder) == []


def leftovers(folder):
    """Temporary files of the atomic writer and the run lock, anywhere in the run folder."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob(".*"))


def raise_signal_on_call(monkeypatch, owner, name, call, signum):
    """Make the ``call``-th call of ``owner.name`` (counted from now) run, then receive ``signum``."""
    original = getattr(owner, name)
    count = [0]

    def wrapper(*args, **kwargs):
        result = original(*args, **kwargs)
        count[0] += 1
        if count[0] == call:
            signal.raise_signal(signum)
        return result

    monkeypatch.setattr(owner, name, wrapper)


def interrupted_status(folder):
    return json.loads((folder / "provenance.json").read_text())["session"]


#: (where, call number counted from the start of the session, signal) of successive interrupts
INTERRUPTS = [
    (SpeciesSolver, "solve_step", 13, signal.SIGINT),      # mid-sweep, the species iterate half-way (step ~6)
    (StaggeredStepper, "accept", 5, signal.SIGTERM),       # step accepted, its row not yet written
    (TimeSeriesWriter, "write", 4, signal.SIGINT),         # row written, the step not yet committed
    (StaggeredStepper, "solve_step", 1, signal.SIGTERM),   # the first step after a restart
]


def test_interrupts_inside_steps_then_resume_equals_uninterrupted(scene_path, reference, tmp_path, monkeypatch):
    """Four real signals at points inside steps, each followed by --restart: the end result equals the
    uninterrupted run."""
    folder = tmp_path / "run"
    for k, (owner, name, call, signum) in enumerate(INTERRUPTS):
        with monkeypatch.context() as m:
            raise_signal_on_call(m, owner, name, call, signum)
            with pytest.raises(Interrupted) as exc:
                run_scene(load_scene(scene_path), folder, restart=k > 0)
        assert exc.value.signum == signum
        session = interrupted_status(folder)
        assert session["status"] == "interrupted" and exc.value.name in session["message"], session
        assert leftovers(folder) == []
    run_scene(load_scene(scene_path), folder, restart=True)
    assert_same_run(folder, reference, ["interrupted"] * len(INTERRUPTS) + ["completed"])


def _start(scene_path, folder, *extra):
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    return subprocess.Popen([sys.executable, "-m", "fipy_rafts", "-q", "run", str(scene_path), "--output",
                             str(folder), *extra], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _signal_after_rows(proc, folder, n_rows, signum, timeout=120):
    """Send ``signum`` once the time series has ``n_rows`` data rows (a moment inside some step)."""
    csv = folder / "timeseries.csv"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if csv.is_file() and csv.read_bytes().count(b"\n") - 1 >= n_rows:
            proc.send_signal(signum)
            break
        time.sleep(0.005)
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, err


def test_signals_to_a_running_process_then_resume_equals_uninterrupted(scene_path, reference, tmp_path):
    """SIGKILL (no clean-up at all), then SIGTERM to the resumed process, then a final resume."""
    folder = tmp_path / "run"
    code, err = _signal_after_rows(_start(scene_path, folder), folder, 8, signal.SIGKILL)
    assert code == -signal.SIGKILL, err
    assert interrupted_status(folder)["status"] == "running"       # nobody could record the kill
    code, err = _signal_after_rows(_start(scene_path, folder, "--restart"), folder, 12, signal.SIGTERM)
    assert code == 128 + signal.SIGTERM, err
    assert err.strip().splitlines()[-1].startswith("fipy-rafts: interrupted (SIGTERM)")
    assert interrupted_status(folder)["status"] == "interrupted"
    assert not (folder / ".lock").exists()
    run_scene(load_scene(scene_path), folder, restart=True)
    # the killed session is recorded as interrupted by the session that found it
    assert_same_run(folder, reference, ["interrupted", "interrupted", "completed"])
