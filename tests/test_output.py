"""Run-folder output: atomic files, CSV time series and restart, snapshots, checkpoints, provenance, plots."""
import json
import os

import numpy as np
import pytest

from fipy_rafts import output
from fipy_rafts.mesh import MeshSpec, build_mesh
from fipy_rafts.observables import TIME_SERIES_COLUMNS
from fipy_rafts.output import (CheckpointError, RunDirectory, TimeSeriesWriter, atomic_path,
                               atomic_write_bytes, atomic_write_text, read_checkpoint, read_snapshot,
                               read_timeseries, scene_hash, write_checkpoint, write_snapshot)
from fipy_rafts.scene import Scene


@pytest.fixture(scope="module")
def mesh():
    return build_mesh(MeshSpec(cell_size=0.5))


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


# ------------------------------------------------------------------ atomic files
def test_atomic_write_replaces_whole_file(tmp_path):
    target = tmp_path / "a.txt"
    atomic_write_text(target, "old\n")
    atomic_write_bytes(target, b"new contents\n")
    assert target.read_bytes() == b"new contents\n"
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_atomic_write_leaves_old_file_when_writer_fails_midway(tmp_path, error):
    target = tmp_path / "state.npz"
    atomic_write_bytes(target, b"complete old file")
    with pytest.raises(error):
        with atomic_path(target) as tmp:
            with open(tmp, "wb") as fh:
                fh.write(b"half of the new")
                fh.flush()
                raise error("crash mid-write")
    assert target.read_bytes() == b"complete old file"
    assert leftovers(tmp_path) == []
    # a first write that fails leaves nothing at all
    fresh = tmp_path / "fresh.bin"
    with pytest.raises(RuntimeError):
        with atomic_path(fresh) as tmp:
            tmp.write_bytes(b"partial")
            raise RuntimeError
    assert not fresh.exists() and leftovers(tmp_path) == []


def test_atomic_write_survives_failing_fsync(tmp_path, monkeypatch):
    """A failure after the data are written but before the rename (e.g. disk full) changes nothing."""
    target = tmp_path / "c.npz"
    write_checkpoint(target, {"x": np.arange(3.0)}, scene_toml_text=Scene().to_toml())
    before = target.read_bytes()

    def broken_fsync(fd):
        raise OSError("no space left on device")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError):
        write_checkpoint(target, {"x": np.arange(5.0)}, scene_toml_text=Scene().to_toml())
    assert target.read_bytes() == before
    assert leftovers(tmp_path) == []


# ------------------------------------------------------------------ time series
def test_timeseries_rows_round_trip_exactly(tmp_path):
    path = tmp_path / "ts.csv"
    cols = ("t", "dt", "xi_mean", "phi_Lo")
    rows = [{"t": 0.1 * k, "dt": 0.1, "xi_mean": 1 / 3 + k, "phi_Lo": np.float64(np.pi) * k} for k in range(5)]
    with TimeSeriesWriter(path, cols) as w:
        for r in rows:
            w.write(r)
        # readable while the writer is open (each row flushed whole)
        assert len(read_timeseries(path)["t"]) == 5
        w.write({"t": 0.5})                                   # missing columns -> nan
        with pytest.raises(KeyError):
            w.write({"t": 0.6, "nope": 1.0})
    data = read_timeseries(path)
    for c in cols:
        np.testing.assert_array_equal(data[c][:5], [r[c] for r in rows])
    assert np.isnan(data["xi_mean"][5])


def test_timeseries_restart_truncates_and_matches_uninterrupted_run(tmp_path):
    cols = TIME_SERIES_COLUMNS
    times = np.cumsum(np.full(20, 0.37))

    def row(t):
        return {"t": t, "dt": 0.37, "xi_mean": np.sin(t), "phi_Lo": np.cos(t) ** 2}

    full = tmp_path / "full.csv"
    with TimeSeriesWriter(full, cols) as w:
        for t in times:
            w.write(row(t))
    # interrupted run: checkpoint after step 8, crash after step 13 in the middle of a row
    part = tmp_path / "part.csv"
    with TimeSeriesWriter(part, cols) as w:
        for t in times[:13]:
            w.write(row(t))
    with open(part, "a") as fh:
        fh.write("4.81,0.37,0.99")                           # torn last line, no newline
    assert len(read_timeseries(part)["t"]) == 13             # readable despite the torn line
    restart_time = times[7]
    with TimeSeriesWriter(part, cols, restart_time=restart_time) as w:
        assert len(read_timeseries(part)["t"]) == 8
        for t in times[8:]:
            w.write(row(t))
    assert part.read_bytes() == full.read_bytes()
    assert leftovers(tmp_path) == []


def test_timeseries_restart_refuses_other_columns(tmp_path):
    path = tmp_path / "ts.csv"
    with TimeSeriesWriter(path, ("t", "a")) as w:
        w.write({"t": 0.0, "a": 1.0})
    with pytest.raises(ValueError, match="columns"):
        TimeSeriesWriter(path, ("t", "b"), restart_time=0.0)
    with pytest.raises(ValueError, match="first column"):
        TimeSeriesWriter(tmp_path / "x.csv", ("a", "t"))


# ------------------------------------------------------------------ snapshots
def test_snapshot_npz_and_vtu_round_trip(tmp_path, mesh):
    import meshio

    rng = np.random.default_rng(0)
    n = mesh.n_cells
    fields = {"xi": rng.random(n), "phi": 1 + 0.2 * rng.random(n), "eta": 1e-4 * (1 + rng.random(n)),
              "u": rng.standard_normal((n, 2))}
    run = RunDirectory(tmp_path / "run")
    stem = run.snapshot_stem(430.25)
    paths = write_snapshot(stem, mesh, 430.25, fields)
    assert paths["npz"].name == "t00000430.250s.npz" and paths["vtu"].suffix == ".vtu"
    snap = read_snapshot(paths["npz"])
    assert snap["t"] == 430.25
    np.testing.assert_array_equal(snap["vertices"], mesh.vertices)
    np.testing.assert_array_equal(snap["triangles"], mesh.triangles)
    for k, v in fields.items():
        np.testing.assert_array_equal(snap["fields"][k], v)
    vtu = meshio.read(paths["vtu"])
    np.testing.assert_array_equal(vtu.points[:, :2], mesh.vertices)
    np.testing.assert_array_equal(vtu.cells_dict["triangle"], mesh.triangles)
    for k in ("xi", "phi", "eta"):
        np.testing.assert_array_equal(vtu.cell_data[k][0], fields[k])
    np.testing.assert_array_equal(vtu.cell_data["u"][0][:, :2], fields["u"])
    assert leftovers(run.snapshots_dir) == []
    with pytest.raises(ValueError, match="cells"):
        write_snapshot(tmp_path / "bad", mesh, 0.0, {"xi": np.zeros(n - 1)}, vtu=False)


# ------------------------------------------------------------------ checkpoints
def test_checkpoint_round_trip_is_bitwise(tmp_path):
    rng = np.random.default_rng(42)
    state = {
        "xi": rng.random(1000), "u": rng.standard_normal((1000, 2)),
        "xi_old": np.nextafter(rng.random(1000), 2.0),          # last-bit differences must survive
        "t": np.float64(0.1 + 0.2), "dt": 1e-300, "step": np.int64(12345),
        "accepted": np.array([True, False, True]), "history": rng.random((3, 5)).astype(np.float32),
    }
    meta = {"step": 12345, "next_snapshot": 2, "wall_so_far": 0.1 + 0.7, "note": "ξ ok"}
    scene = Scene().to_toml()
    path = write_checkpoint(tmp_path / "checkpoint.npz", state, scene_toml_text=scene, metadata=meta)
    ck = read_checkpoint(path, scene_toml_text=scene)
    assert set(ck) == set(state)
    for k, v in state.items():
        a, b = np.asarray(ck[k]), np.asarray(v)
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), k
    assert ck.metadata == meta and ck.metadata["wall_so_far"] == 0.1 + 0.7
    assert ck.format_version == output.CHECKPOINT_FORMAT_VERSION
    assert ck.scene_sha256 == scene_hash(scene)
    with np.load(path, allow_pickle=False) as data:                 # plain npz, no pickled objects
        assert all(data[k].dtype != object for k in data.files)
    with pytest.raises(TypeError):
        write_checkpoint(tmp_path / "c2.npz", {"bad": np.array([{}], dtype=object)}, scene_toml_text=scene)


def test_checkpoint_refuses_another_scene(tmp_path):
    scene = Scene()
    path = write_checkpoint(tmp_path / "ck.npz", {"x": np.ones(3)}, scene_toml_text=scene.to_toml())
    other = scene.replace(parameters={"young_modulus": 2.0})
    with pytest.raises(CheckpointError, match=r"restart refused.*parameters\.young_modulus.*5 MPa.*2 MPa"):
        read_checkpoint(path, scene_toml_text=other.to_toml())
    # the source comment and the layout are not part of the scene's identity
    same = "# resolved scene (source: elsewhere.toml)\n\n" + scene.to_toml()
    assert scene_hash(same) == scene_hash(scene.to_toml())
    read_checkpoint(path, scene_toml_text=same)
    # keys the writer chose to ignore (e.g. extending the run) do not block the restart
    longer = scene.replace(time={"end": 7200.0}).to_toml()
    path2 = write_checkpoint(tmp_path / "ck2.npz", {"x": np.ones(3)}, scene_toml_text=scene.to_toml(),
                             ignore=("time.end",))
    read_checkpoint(path2, scene_toml_text=longer)
    with pytest.raises(CheckpointError):
        read_checkpoint(path, scene_toml_text=longer)


def test_checkpoint_refuses_damaged_or_foreign_files(tmp_path):
    scene = Scene().to_toml()
    good = write_checkpoint(tmp_path / "ck.npz", {"x": np.ones(100)}, scene_toml_text=scene)
    torn = tmp_path / "torn.npz"
    torn.write_bytes(good.read_bytes()[:200])
    with pytest.raises(CheckpointError, match="not a readable"):
        read_checkpoint(torn)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        read_checkpoint(tmp_path / "missing.npz")
    future = tmp_path / "future.npz"
    with open(future, "wb") as fh:
        np.savez(fh, __format_version__=np.int64(99))
    with pytest.raises(CheckpointError, match="format 99"):
        read_checkpoint(future)


# ------------------------------------------------------------------ provenance
def test_provenance_records_scene_versions_mesh_and_sessions(tmp_path, mesh):
    import numpy
    import scipy

    scene = Scene()
    text = scene.to_toml()
    run = RunDirectory(tmp_path / "run")
    run.write_provenance(text, mesh.quality(), {"cells": mesh.n_cells})
    rec = json.loads(run.provenance_path.read_text())
    assert run.scene_path.read_text() == text
    assert rec["scene_toml"] == text and rec["scene_sha256"] == scene_hash(text)
    assert rec["scene"]["parameters"]["young_modulus"] == "5 MPa"          # values with units
    assert rec["scene"]["viscosity"]["eta0"] == "0.0001 MPa*s"
    pk = rec["session"]["packages"]
    assert pk["numpy"] == numpy.__version__ and pk["scipy"] == scipy.__version__
    assert set(output.DEPENDENCIES) <= set(pk) and pk["fipy"] and pk["meshio"] and pk["scikit-fem"]
    assert rec["mesh_quality"]["cells"] == mesh.n_cells
    assert set(rec["session"]["git"]) == {"commit", "dirty"}
    assert rec["session"]["status"] == "running" and rec["session"]["command_line"]
    run.finish(12.5, "completed", "reached t_end", summary={"activation_time": 431.0})
    rec = run.read_provenance()
    assert rec["session"]["wall_time_s"] == 12.5 and rec["session"]["status"] == "completed"
    assert rec["summary"]["activation_time"] == 431.0
    # a restart keeps the first session
    run2 = RunDirectory(tmp_path / "run")
    run2.write_provenance(text, mesh.quality(), restart=True)
    run2.finish(3.0, "interrupted", "Ctrl-C")
    rec = run2.read_provenance()
    assert [s["status"] for s in rec["previous_sessions"]] == ["completed"]
    assert rec["session"]["restart"] and rec["session"]["status"] == "interrupted"
    assert leftovers(run.path) == []


def test_git_commit_is_tolerant_outside_a_repository(tmp_path):
    assert output.git_commit(tmp_path) == {"commit": None, "dirty": None}


# ------------------------------------------------------------------ plots
def _png_pixels(path):
    import matplotlib.image as mpimg

    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return mpimg.imread(path)


def test_plots_write_nonblank_pngs(tmp_path, mesh):
    from fipy_rafts.plots import plot_fields, plot_mesh_quality, plot_timeseries

    x, y = mesh.cell_centers.T
    fields = {"xi": 0.1 + 0.05 * x, "phi": 1 + 0.02 * y, "eta": 1e-4 * (1 + 0.1 * x ** 2)}
    img = _png_pixels(plot_fields(mesh, fields, tmp_path / "f.png", title="t = 0 s"))
    assert img.shape[1] > 2.5 * img.shape[0] and img[..., :3].std() > 0.05   # three maps side by side

    csv = tmp_path / "ts.csv"
    t = np.linspace(0, 800, 60)
    with TimeSeriesWriter(csv, TIME_SERIES_COLUMNS) as w:
        for tk in t:
            w.write({"t": tk, "dt": 1 + tk / 100, "xi_mean": 0.1 + 0.3 * np.exp(-((tk - 430) / 100) ** 2),
                     "xi_max": 0.9, "zeta_mean": 0.01, "zeta_max": 0.02, "phi_max": 1.2, "phi_mean": 1.05,
                     "phi_Lo": 0.1, "raft_viscosity_ratio": 4.0})
    img = _png_pixels(plot_timeseries(csv, tmp_path / "ts.png"))
    assert img.shape[0] > img.shape[1] and img[..., :3].std() > 0.05
    img = _png_pixels(plot_mesh_quality(mesh, tmp_path / "mesh.png"))
    assert img[..., :3].std() > 0.05
    with pytest.raises(ValueError):
        plot_fields(mesh, {"xi": np.zeros(3)}, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists() and leftovers(tmp_path) == []
    assert os.listdir(tmp_path)


def test_collection_lists_every_vtu_snapshot_with_its_time(tmp_path):
    """fields.pvd: one DataSet per t*.vtu, sorted by time, times read from the names (also those of an
    earlier session: the folder is listed, not the session's own snapshots)."""
    import xml.etree.ElementTree as ET

    from fipy_rafts.output import write_collection
    for t in (600.0, 30.5, 1800.0):
        (tmp_path / f"t{t:012.3f}s.vtu").write_text("")
    (tmp_path / "t00000001.000s.npz").write_text("")            # not a VTU: not listed
    root = ET.parse(write_collection(tmp_path)).getroot()
    sets = root.find("Collection").findall("DataSet")
    assert [float(d.get("timestep")) for d in sets] == [30.5, 600.0, 1800.0]
    assert [d.get("file") for d in sets] == ["t00000030.500s.vtu", "t00000600.000s.vtu", "t00001800.000s.vtu"]


def test_snapshot_interval_adds_frames_and_the_run_animates_them(tmp_path):
    """output.snapshot_interval = 10 s on a 25 s run: snapshots at 10, 20 and the end, a fields.pvd of
    the three and figures/animation.gif with three frames."""
    from pathlib import Path

    from PIL import Image

    import fipy_rafts as fr
    from fipy_rafts.simulation import snapshot_times
    scene = fr.load_scene(Path(__file__).resolve().parents[1] / "runs" / "demo.toml",
                          overrides=["mesh.cell_size=1.5", 'time.end="25 s"', "output.snapshot_times=[]",
                                     'output.snapshot_interval="10 s"'])
    assert snapshot_times(scene) == [10.0, 20.0, 25.0]
    assert snapshot_times(scene.replace(output={"snapshot_interval": 12.5})) == [12.5, 25.0]
    fr.run_scene(scene, tmp_path / "run")
    snaps = tmp_path / "run" / "snapshots"
    assert (snaps / "fields.pvd").read_text().count("<DataSet") == 3
    with Image.open(tmp_path / "run" / "figures" / "animation.gif") as gif:
        assert gif.n_frames == 3
