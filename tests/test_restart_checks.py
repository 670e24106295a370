"""A restart checks what it continues (issue 21, item 2): the time series up to the checkpoint's time, its
header, the checkpoint's content and ranges; a refusal is one line, exit 2, and changes no file."""
import logging

import numpy as np
import pytest

from fipy_rafts.cli import main
from fipy_rafts.output import read_checkpoint, read_timeseries, write_checkpoint

from test_faults import finished_run, folder_state, one_error_line  # noqa: F401 (fixture)

EXTEND = ["--set", "time.end='3 s'"]


def _rewrite_checkpoint(ck, change):
    good = read_checkpoint(ck)
    state = dict(good)
    change(state)
    write_checkpoint(ck, state, scene_toml_text=good.scene_toml, metadata=good.metadata,
                     ignore=[str(x) for x in np.load(ck)["__hash_ignore__"]])


@pytest.mark.parametrize("damage", ["a middle row removed", "a garbage middle row", "csv deleted",
                                    "header changed", "a row moved in time", "xi = 7", "float32 copy",
                                    "fields edited in place"])
def test_a_restart_refuses_what_it_cannot_continue(finished_run, capsys, damage):
    scene, folder = finished_run
    csv = folder / "timeseries.csv"
    ck = folder / "checkpoint.npz"
    lines = csv.read_text().splitlines(keepends=True)
    assert len(lines) == 4                                   # header, t = 0, 1, 2 s
    if damage == "a middle row removed":
        csv.write_text("".join(lines[:2] + lines[3:]))
        words = ["timeseries.csv", "does not follow"]
    elif damage == "a garbage middle row":
        csv.write_text("".join(lines[:2] + ["x" * len(lines[2]) + "\n"] + lines[3:]))
        words = ["timeseries.csv", "rows run from t = 0 s to 0 s", "checkpoint is at t = 2 s"]
    elif damage == "csv deleted":
        csv.unlink()
        words = ["timeseries.csv", "missing"]
    elif damage == "header changed":
        csv.write_text(lines[0].replace("xi_mean", "xi_avg") + "".join(lines[1:]))
        words = ["timeseries.csv", "header", "xi_avg"]
    elif damage == "a row moved in time":
        fields = lines[2].split(",")
        fields[0] = "0.5"
        csv.write_text("".join(lines[:2] + [",".join(fields)] + lines[3:]))
        words = ["timeseries.csv", "does not follow"]
    elif damage == "xi = 7":
        _rewrite_checkpoint(ck, lambda s: s.update(species_xi=np.full_like(s["species_xi"], 7.0)))
        words = ["species_xi", "outside the species range"]
    elif damage == "float32 copy":
        _rewrite_checkpoint(ck, lambda s: s.update(species_xi=s["species_xi"].astype(np.float32)))
        words = ["species_xi", "float64"]
    else:                                  # the arrays changed inside the file, its digest not updated
        with np.load(ck) as data:
            arrays = {k: data[k] for k in data.files}
        arrays["state_species_xi"] = arrays["state_species_xi"] + 1e-3
        with open(ck, "wb") as fh:
            np.savez(fh, **arrays)
        words = ["digest"]
    capsys.readouterr()
    before = folder_state(folder)
    code = main(["-q", "run", str(scene), "--output", str(folder), "--restart", *EXTEND])
    one_error_line(capsys, code, 2, *words)
    assert folder_state(folder) == before


def test_an_intact_restart_continues_the_series(finished_run):
    scene, folder = finished_run
    assert main(["-q", "run", str(scene), "--output", str(folder), "--restart", *EXTEND]) == 0
    assert read_timeseries(folder / "timeseries.csv")["t"].tolist() == [0.0, 1.0, 2.0, 3.0]


def test_a_snapshot_time_before_the_checkpoint_is_a_warning(finished_run, caplog):
    scene, folder = finished_run
    with caplog.at_level(logging.WARNING, logger="fipy_rafts"):
        assert main(["run", str(scene), "--output", str(folder), "--restart", *EXTEND,
                     "--set", "output.snapshot_times=['1 s']"]) == 0
    assert "snapshot times 1 s lie before the checkpoint" in caplog.text
