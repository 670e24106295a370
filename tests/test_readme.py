"""The README's "From Python" example runs as written, and what it reads back is consistent."""
from __future__ import annotations

import re
import shutil
from pathlib import Path

import matplotlib
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def from_python_block() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## From Python\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "one python block in the section"
    return blocks[0]


def test_from_python_example_runs(tmp_path, monkeypatch, capsys):
    matplotlib.use("Agg")
    (tmp_path / "runs").mkdir()
    shutil.copy(ROOT / "runs" / "demo.toml", tmp_path / "runs" / "demo.toml")
    monkeypatch.chdir(tmp_path)
    namespace = {"__name__": "readme_example"}
    exec(compile(from_python_block(), "README.md (From Python)", "exec"), namespace)
    folder = tmp_path / "results" / "from-python"
    for name in ("timeseries.csv", "scene.toml", "provenance.json", "from-python.png", "checkpoint.npz"):
        assert (folder / name).is_file(), name
    series, snapshot, summary = namespace["series"], namespace["snapshot"], namespace["summary"]
    # one row at t = 0 and one per accepted step, except that the first step (by step doubling)
    # writes one row for its two half steps
    assert series["t"][0] == 0.0 and series["t"][-1] == 30.0 and len(series["t"]) == summary["steps"]
    assert snapshot["t"] == 30.0 and snapshot["fields"]["phi"].shape == (summary["cells"],)
    # the last time-series row and the last snapshot describe the same state
    assert abs(series["phi_max"][-1] - snapshot["fields"]["phi"].max()) < 1e-12
    assert abs(series["xi_mean"][-1] - np.average(snapshot["fields"]["xi"], weights=snapshot["cell_areas"])) < 1e-12
    # the in-memory run reached 10 s on the same path as the run folder's
    simulation = namespace["simulation"]
    assert simulation.t >= 10.0 and simulation.run is None
    assert namespace["fields"]["phi"].shape == (summary["cells"],)
    out = capsys.readouterr().out
    assert f"{summary['steps']} steps, {summary['cells']} cells" in out
