"""Disk full and unwritable paths (issue 21, item 6), with injected OSErrors (no tmpfs needed): one line,
exit 3, the folder consistent; a refused action creates no parent folders."""
import errno
import json
import os

import pytest

from fipy_rafts import sweep
from fipy_rafts.cli import main
from fipy_rafts.output import RunFolderError, RunLock
from fipy_rafts.study import load_study
from fipy_rafts.sweep import run_study

from test_faults import TINY, one_error_line, write_scene

FULL = OSError(errno.ENOSPC, "No space left on device")


def test_disk_full_while_writing_a_figure_is_one_line_and_recorded(tmp_path, capsys, monkeypatch):
    from fipy_rafts import plots

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "run" / "figures" / "x.png"))

    monkeypatch.setattr(plots, "plot_timeseries", full)
    scene = write_scene(tmp_path, TINY.replace("figures = false", "figures = true"))
    code = main(["-q", "run", str(scene), "--output", str(tmp_path / "run")])
    line = one_error_line(capsys, code, 3, "No space left on device")
    assert "x.png" in line
    prov = json.loads((tmp_path / "run" / "provenance.json").read_text())
    assert prov["session"]["status"] == "failed" and "No space left" in prov["session"]["message"]


def test_a_lock_that_cannot_be_written_leaves_no_lock_file(tmp_path, monkeypatch):
    real = os.write

    def full(fd, data):
        if b'"pid"' in data:
            raise FULL
        return real(fd, data)

    monkeypatch.setattr(os, "write", full)
    with pytest.raises(RunFolderError, match="No space left"):
        RunLock(tmp_path).acquire()
    assert not (tmp_path / ".lock").exists()


def test_a_sweep_in_process_survives_an_unwritable_error_txt(tmp_path, monkeypatch):
    path = tmp_path / "study.toml"
    write_scene(tmp_path)
    path.write_text("[study]\nname = 's'\nbase = 'tiny.toml'\n[grid]\ninitial.xi = [0.1, 0.2]\n")

    def failing_run(scene, folder, restart=False, overwrite=False):
        raise ValueError("the run failed")

    def no_space(*a, **k):
        raise FULL

    monkeypatch.setattr(sweep, "run_scene", failing_run)
    monkeypatch.setattr(sweep, "atomic_write_text", no_space)
    monkeypatch.setattr(sweep, "_write_summary", lambda *a, **k: None)
    result = run_study(load_study(path), tmp_path / "out", workers=0, figure=False)
    assert [r.status for r in result.records] == ["failed", "failed"]


def test_a_refused_action_creates_no_parent_folders(tmp_path, capsys):
    scene = write_scene(tmp_path)
    code = main(["-q", "run", str(scene), "--output", str(tmp_path / "a" / "b" / "c"), "--restart"])
    one_error_line(capsys, code, 2, "no checkpoint")
    assert not (tmp_path / "a").exists()
