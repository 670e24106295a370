"""Sweeps as safe as a run (issue 21, items 3 and 5): one sweep per folder, a summary that says what the
run folders' provenance says, refusals before any run starts."""
import os
from pathlib import Path

import pytest

from fipy_rafts import sweep
from fipy_rafts.cli import main
from fipy_rafts.output import RunFolderError, RunLock
from fipy_rafts.study import load_study
from fipy_rafts.sweep import read_summary, run_study

from test_faults import folder_state, one_error_line

RUNS = Path(__file__).resolve().parents[1] / "runs"


def _study(folder: Path, body="[grid]\nparameters.young_modulus = ['2 MPa', '5 MPa']\n") -> Path:
    path = folder / "study.toml"
    path.write_text(f"[study]\nname = 'tiny'\nbase = '{(RUNS / 'well-mixed.toml').as_posix()}'\n"
                    "[set]\ntime.end = '300 s'\noutput.figures = false\n" + body)
    return path


def test_a_second_sweep_into_a_folder_in_use_is_refused(tmp_path, capsys):
    path = _study(tmp_path)
    out = tmp_path / "sweep"
    out.mkdir()
    with RunLock(out, what="sweep"):          # another sweep holds the folder
        with pytest.raises(RunFolderError, match="in use by another sweep"):
            run_study(load_study(path), out, workers=0, figure=False)
        code = main(["-q", "sweep", str(path), "--workers", "0", "--output", str(out)])
        one_error_line(capsys, code, 2, "in use by another sweep", f"pid {os.getpid()}")
        assert sorted(p.name for p in out.iterdir()) == [".lock"]
    result = run_study(load_study(path), out, workers=0, figure=False)
    assert result.count("completed") == 2 and not (out / ".lock").exists()


def test_the_summary_says_what_the_run_folders_say(tmp_path, monkeypatch):
    path = _study(tmp_path)
    real = sweep.execute_run

    def completed_then_lost(scene, folder, restart=False):   # the worker died after its run completed
        real(scene, folder, restart)
        return {"status": "failed", "wall_time_s": float("nan"), "summary": {},
                "diagnosis": "worker lost: KilledWorker", "environment": {}}

    monkeypatch.setattr(sweep, "execute_run", completed_then_lost)
    result = run_study(load_study(path), tmp_path / "sweep", workers=0, figure=False)
    assert [r.status for r in result.records] == ["completed", "completed"]
    rows = read_summary(tmp_path / "sweep" / "summary.csv")
    assert [r["status"] for r in rows] == ["completed", "completed"]
    assert all(r["max_phi"] is not None for r in rows)


# ------------------------------------------------------------------ refuse before computing (item 5)
@pytest.fixture
def no_solver(monkeypatch):
    """Any solver built fails the test: a refusal must come before computing."""
    from fipy_rafts import compare

    def must_not_run(*a, **k):
        raise AssertionError("a solver ran")

    monkeypatch.setattr(compare, "run_staggered", must_not_run)
    monkeypatch.setattr(compare, "run_monolithic", must_not_run)
    monkeypatch.setattr(sweep, "execute_run", must_not_run)


@pytest.mark.parametrize("case", ["species scene on the monolithic solver", "well-mixed scene",
                                  "output is a file", "output under a file", "rung over the cell limit"])
def test_compare_refuses_before_computing(tmp_path, capsys, no_solver, case):
    from test_faults import TINY, write_scene
    scene = write_scene(tmp_path)
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    args = ["-q", "compare", str(scene), "--ladder", "1:1", "--output", str(tmp_path / "cmp")]
    words = []
    if case == "species scene on the monolithic solver":
        words = ["'species'", "--solvers staggered"]
    elif case == "well-mixed scene":
        scene.write_text(TINY.replace('model = "species"', 'model = "well-mixed"'))
        words = ["well-mixed"]
    elif case == "output is a file":
        args[-1], words = str(blocker), ["not a folder"]
        args += ["--solvers", "staggered", "--reference", "staggered"]
    elif case == "output under a file":
        args[-1], words = str(blocker / "a" / "b"), ["cannot create"]
        args += ["--solvers", "staggered", "--reference", "staggered"]
    else:
        args = args[:4] + ["0.001:1"] + args[5:] + ["--solvers", "staggered", "--reference", "staggered"]
        words = ["--ladder 0.001:1", "limit"]
    before = folder_state(tmp_path)
    code = main(args)
    one_error_line(capsys, code, 2, *words)
    assert folder_state(tmp_path) == before and not (tmp_path / "cmp").exists()


def test_compare_whose_runs_all_stopped_exits_3(tmp_path, capsys):
    from test_faults import write_scene
    scene = write_scene(tmp_path)
    code = main(["-q", "compare", str(scene), "--ladder", "1:1", "--solvers", "staggered", "--reference",
                 "staggered", "--output", str(tmp_path / "cmp"), "--set", "initial.zeta=0.1",
                 "--set", "solver.species_min=0.09999", "--set", "solver.species_max=0.2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3 and "every run of the comparison stopped" in err[-1], err
    assert not any("Traceback" in line for line in err)


@pytest.mark.parametrize("case", ["output is a file", "output under a file", "address does not parse",
                                  "nobody answers"])
def test_sweep_refuses_before_computing(tmp_path, capsys, monkeypatch, no_solver, case):
    import socket
    path = _study(tmp_path)
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    out = tmp_path / "sweep"
    extra = ["--workers", "0"]
    if case == "output is a file":
        out, words = blocker, ["not a folder"]
    elif case == "output under a file":
        out, words = blocker / "a" / "b", ["cannot create"]
    elif case == "address does not parse":
        extra, words = ["--scheduler", "nonsense"], ["--scheduler nonsense", "not a dask scheduler address"]
    else:
        with socket.socket() as s:                         # a port nobody listens on
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        monkeypatch.setattr(sweep, "SCHEDULER_TIMEOUT", 1.0)
        extra, words = ["--scheduler", f"tcp://127.0.0.1:{port}"], ["no dask scheduler answered"]
    before = folder_state(tmp_path)
    code = main(["-q", "sweep", str(path), "--output", str(out), *extra])
    one_error_line(capsys, code, 2, *words)
    assert folder_state(tmp_path) == before and not (tmp_path / "sweep").exists()


# ------------------------------------------------------------------ sweeps survive their workers (item 4)
def test_duplicate_runs_run_once(tmp_path, caplog):
    path = _study(tmp_path, "[grid]\nparameters.young_modulus = ['4 MPa', '4e6 Pa', '5 MPa']\n")
    study = load_study(path)
    assert [r.values["parameters.young_modulus"] for r in study.runs] == [4.0, 5.0]
    assert "same scene" in caplog.text


@pytest.mark.slow
def test_sigterm_to_an_in_process_sweep_is_like_sigint(tmp_path):
    import signal
    import subprocess
    import sys
    import time
    from test_faults import TINY, write_scene
    # steps of 0.01 s: the first run needs some 20 s of stepping before its xi leaves the allowed range, so the
    # signal falls inside it (with 1 s steps it stopped within a second on a fast machine: CI of 2026-12-21)
    write_scene(tmp_path, TINY.replace('end = "2 s"', 'end = "2000 s"').replace('dt_initial = "1 s"',
                                                                              'dt_initial = "0.01 s"'))
    path = tmp_path / "study.toml"
    path.write_text("[study]\nname = 's'\nbase = 'tiny.toml'\n[grid]\ninitial.xi = [0.1, 0.2]\n")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "fipy_rafts", "-q", "sweep", str(path), "--workers", "0",
                             "--output", str(out)], stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while not list(out.glob("runs/*/provenance.json")) and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)                                  # into the stepping
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=60)[1].decode()
    assert proc.returncode == 143 and "Traceback" not in err, err
    (prov,) = out.glob("runs/*/provenance.json")
    import json
    assert json.loads(prov.read_text())["session"]["status"] == "interrupted"


@pytest.mark.parametrize("left", ["completed", "killed after a checkpoint"])
def test_a_task_run_again_after_its_worker_died_repeats_no_work(tmp_path, monkeypatch, left):
    """dask runs a task again by itself when its worker dies: that call must not redo what the first did."""
    import json
    from fipy_rafts.scene import load_scene
    from test_faults import write_scene
    scene = load_scene(write_scene(tmp_path))
    folder = tmp_path / "run"
    first = sweep.execute_run(scene, folder)           # the attempt whose worker died after it
    assert first["status"] == "completed"
    prov_path = folder / "provenance.json"
    if left != "completed":                            # as a SIGKILLed run leaves it: "running", a checkpoint
        prov = json.loads(prov_path.read_text())
        prov["session"]["status"] = "running"
        prov_path.write_text(json.dumps(prov))
    calls = []
    monkeypatch.setattr(sweep, "run_scene", lambda scene, folder, restart, overwrite: calls.append(
        (restart, overwrite)) or {"wall_time_s": 1.0})
    again = sweep.execute_run(scene, folder)
    assert again["status"] == "completed"
    if left == "completed":
        assert calls == [] and again["summary"]["max_phi"] == first["summary"]["max_phi"]
    else:
        assert calls == [(True, False)]                 # resumed, not overwritten


def _held_run(out: Path, min_t: float, deadline: float):
    """A run folder of the sweep in ``out`` that is stepping past ``min_t`` with a checkpoint and a lock:
    (folder, pid of the process holding it), with that process stopped (SIGSTOP), so its state cannot move
    on between the look and the kill."""
    import json
    import signal
    import time
    while time.time() < deadline:
        for folder in sorted(out.glob("runs/*")):
            try:
                pid = json.loads((folder / ".lock").read_text())["pid"]
                rows = (folder / "timeseries.csv").read_text().splitlines()
                status = json.loads((folder / "provenance.json").read_text())["session"]["status"]
            except (OSError, ValueError, KeyError):
                continue
            if status != "running" or len(rows) < 3 or float(rows[-2].split(",")[0]) < min_t:
                continue
            os.kill(pid, signal.SIGSTOP)
            try:                                 # still the same run, still running, now frozen
                if (json.loads((folder / ".lock").read_text())["pid"] == pid and
                        json.loads((folder / "provenance.json").read_text())["session"]["status"] == "running"):
                    return folder, pid
            except (OSError, ValueError, KeyError):
                pass
            os.kill(pid, signal.SIGCONT)         # it ended in between: look again
        time.sleep(0.02)
    raise AssertionError(f"no run of the sweep in {out} was seen stepping past t = {min_t} s with a checkpoint")


@pytest.mark.slow
def test_a_run_whose_worker_is_killed_resumes_from_its_checkpoint(tmp_path):
    import json
    import signal
    import subprocess
    import sys
    import time
    from fipy_rafts.output import read_checkpoint, read_timeseries
    from test_faults import TINY, write_scene
    # 400 steps of 0.01 s, a checkpoint every 0.2 s of simulated time: the first checkpoint comes after 20
    # steps and the run goes on for 360 more after the look at t >= 0.3 s (a second of CPU on a fast machine)
    write_scene(tmp_path, TINY.replace('end = "2 s"', 'end = "4 s"').replace('dt_initial = "1 s"',
                                                                            'dt_initial = "0.01 s"')
                + 'checkpoint_interval = "0.2 s"\n')
    path = tmp_path / "study.toml"
    # three runs on two workers: one waits while the others step, and must not be marked failed
    path.write_text("[study]\nname = 's'\nbase = 'tiny.toml'\n[grid]\ninitial.xi = [0.1, 0.105, 0.11]\n")
    out = tmp_path / "out"
    env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1"}
    # the sweep of `fipy-rafts sweep --workers 2`, without its figure (seconds on a busy machine)
    code = ("import logging, sys; from fipy_rafts.study import load_study; from fipy_rafts.sweep import run_study;"
            "logging.basicConfig(level=logging.INFO);"
            "run_study(load_study(sys.argv[1]), sys.argv[2], workers=2, figure=False)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(path), str(out)], stderr=subprocess.PIPE, env=env)
    try:
        folder, pid = _held_run(out, min_t=0.3, deadline=time.time() + 120)
        t_checkpoint = read_checkpoint(folder / "checkpoint.npz").metadata["t"]
        killed_rows = read_timeseries(folder / "timeseries.csv")
        os.kill(pid, signal.SIGKILL)              # a stopped process dies of it at once
        err = proc.communicate(timeout=180)[1].decode()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert 0.2 - 1e-9 <= t_checkpoint < 4.0
    rows = read_summary(out / "summary.csv")
    assert [r["status"] for r in rows] == ["completed"] * 3, err
    prov = json.loads((folder / "provenance.json").read_text())
    # the killed attempt is on record, and the last session resumed from its checkpoint
    assert prov["session"]["status"] == "completed" and prov["session"]["restart"] is True, prov["session"]
    (killed,) = [s for s in prov["previous_sessions"] if s["status"] == "interrupted"]
    assert "killed" in killed["message"]
    # rows up to the checkpoint are the killed attempt's own (same wall-time stamps), not recomputed
    series = read_timeseries(folder / "timeseries.csv")
    kept = killed_rows["t"] <= t_checkpoint + 1e-9
    n = int(kept.sum())
    assert n >= 20 and series["t"][-1] == pytest.approx(4.0)
    assert (series["wall_time"][:n] == killed_rows["wall_time"][:n]).all()
    assert series["t"][n] > t_checkpoint
    # the other runs ran once, uninterrupted
    for other in out.glob("runs/*"):
        if other != folder:
            session = json.loads((other / "provenance.json").read_text())
            assert session["session"]["restart"] is False and not session["previous_sessions"], other.name
