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
