"""The Python API refuses misuse with the package's own errors (issue 21, item 8)."""
import json

import numpy as np
import pytest

import fipy_rafts as fr
from fipy_rafts.mesh import MeshSpec, build_mesh
from fipy_rafts.output import RunDirectory, TimeSeriesError, read_timeseries

from test_faults import TINY, write_scene


def test_run_scene_takes_a_path(tmp_path):
    path = write_scene(tmp_path)
    summary = fr.run_scene(path, tmp_path / "a")
    assert summary["steps"] == 2
    assert fr.run_scene(str(path), tmp_path / "b")["steps"] == 2


def test_numpy_numbers_and_one_override_string(tmp_path):
    scene = fr.scene_from_dict({"ligand": {"seed": np.int64(3), "spot_count": np.int32(2)},
                                "initial": {"xi": np.float32(0.25)}, "output": {"figures": np.bool_(False)}})
    assert scene.ligand.seed == 3 and type(scene.ligand.seed) is int and scene.ligand.spot_count == 2
    assert scene.initial.xi == 0.25 and scene.output.figures is False
    path = write_scene(tmp_path)
    assert fr.load_scene(path, "parameters.young_modulus='7 MPa'").parameters.young_modulus == 7.0


def test_simulation_step_out_of_its_lifecycle(tmp_path):
    scene = fr.load_scene(write_scene(tmp_path))
    sim = fr.Simulation(scene)
    with pytest.raises(fr.SimulationStateError, match="initialise"):
        sim.step()
    sim.initialise()
    sim.evolve()
    with pytest.raises(fr.SimulationStateError, match="done"):
        sim.step()


@pytest.mark.parametrize("G", [-1.0, 0.0, float("nan")])
def test_mechanics_solver_refuses_a_shear_modulus_that_is_not_positive(G):
    mesh = build_mesh(MeshSpec(cell_size=1.5, radius=3.0))
    with pytest.raises(ValueError, match="shear_modulus"):
        fr.MechanicsSolver(mesh, shear_modulus=G)


def test_the_errors_are_exported():
    for name in ("RunFolderError", "RunStopped", "SimulationStateError", "TimeSeriesError", "SceneError"):
        assert name in fr.__all__ and isinstance(getattr(fr, name), type)


def test_read_timeseries_of_a_file_that_is_not_one(tmp_path):
    for name, data in (("a.png", b"\x89PNG\r\n\x1a\n\x00\x00"), ("b.toml", b"[scene]\nname = 'x'\n"),
                       ("c.csv", b"t,x\n0,1\n1,garbage\n")):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(TimeSeriesError, match=name):
            read_timeseries(tmp_path / name)


def test_provenance_is_strict_json(tmp_path):
    run = RunDirectory(tmp_path / "run")
    run.write_provenance("[scene]\n")
    run.finish(1.0, "completed", summary={"activation_time": float("nan"), "x": np.float64("inf"), "n": 2})
    text = (tmp_path / "run" / "provenance.json").read_text()
    record = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in provenance.json"))
    assert record["summary"] == {"activation_time": None, "x": None, "n": 2}
