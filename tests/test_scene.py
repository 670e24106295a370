"""Scene loading: units, defaults, overrides, and one clear error per bad input."""
import pytest

from fipy_rafts.scene import Scene, SceneError, load_scene, scene_from_dict
from fipy_rafts.units import to_internal


def write(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_units_are_converted_to_micrometre_second_megapascal():
    assert to_internal("100 Pa*s", "viscosity") == pytest.approx(1e-4, rel=1e-12)
    assert to_internal("7e-17 m^2/(Pa*s)", "mobility") == pytest.approx(70.0, rel=1e-12)
    assert to_internal("0.1 Pa*um^2", "gradient_energy") == pytest.approx(1e-7, rel=1e-12)
    assert to_internal("0.05 1/Pa", "compliance") == pytest.approx(5e4, rel=1e-12)
    assert to_internal("5000 nm", "length") == pytest.approx(5.0, rel=1e-12)
    assert to_internal("1 h", "time") == 3600.0


def test_scene_file_values_and_defaults(tmp_path):
    s = load_scene(write(tmp_path, """
[parameters]
young_modulus = "13 MPa"
outer_pressure = "1200 kPa"
[viscosity]
law = "newtonian"
eta0 = "1e9 Pa*s"
"""))
    assert s.parameters.young_modulus == 13.0
    assert s.parameters.outer_pressure == pytest.approx(1.2)
    assert s.viscosity.eta0 == pytest.approx(1e3)
    assert s.parameters.shear_modulus == pytest.approx(13 / 3)
    assert s.parameters.epsilon == 0.05 and s.parameters.gamma == 0.1
    assert s.parameters.couplings == pytest.approx((5.25 * 13 / 10, 2.25 * 13 / 10))
    with pytest.raises(Exception):
        s.parameters.young_modulus = 1.0  # frozen


def test_literal_set_changes_epsilon_and_gamma():
    s = scene_from_dict({"parameters": {"set": "literal"}})
    assert s.parameters.epsilon == pytest.approx(5e4)
    assert s.parameters.gamma == pytest.approx(1e-7)


def test_overrides_and_resolved_round_trip(tmp_path):
    p = write(tmp_path, "[mesh]\ncell_size = '0.5 um'\n")
    s = load_scene(p, ["parameters.young_modulus=2MPa", "time.end='10 min'", "solver.max_sweeps=7"])
    assert s.parameters.young_modulus == 2.0 and s.time.end == 600.0 and s.solver.max_sweeps == 7
    again = load_scene(write(tmp_path, s.to_toml()))
    assert again.to_dict() == s.to_dict()


@pytest.mark.parametrize("text, fragment", [
    ("[parameters]\nyoung_modulos = '5 MPa'", "parameters.young_modulos: unknown key (did you mean parameters.young_modulus?)"),
    ("[paramters]\nyoung_modulus = '5 MPa'", "did you mean [parameters]?"),
    ("[parameters]\nyoung_modulus = '5 Pa*s'", "parameters.young_modulus: '5 Pa*s' has dimension"),
    ("[parameters]\nyoung_modulus = '-5 MPa'", "parameters.young_modulus: must be > 0"),
    ("[parameters]\nyoung_modulus = 0", "parameters.young_modulus: must be > 0"),
    ("[mesh]\nradius = '0 um'", "mesh.radius: must be > 0"),
    ("[mesh]\ncell_size = '6 um'", "mesh.cell_size: must be smaller than mesh.radius"),
    ("[viscosity]\neta0 = '-1 Pa*s'", "viscosity.eta0: must be >= 0"),
    ("[initial]\nxi = 1.2", "initial.xi: must lie in [0, 1]"),
    ("[initial]\nzeta = -0.1", "initial.zeta: must lie in [0, 1]"),
    ("[viscosity]\nlaw = 'newtonain'", "did you mean 'newtonian'?"),
    ("[time]\nend = 'five s'", "time.end: cannot read"),
    ("[solver]\nmax_sweeps = 2.5", "solver.max_sweeps: expected an integer"),
])
def test_bad_input_gives_one_clear_line(tmp_path, text, fragment):
    with pytest.raises(SceneError) as err:
        load_scene(write(tmp_path, text))
    msg = str(err.value)
    assert fragment in msg
    assert "\n" not in msg


def test_bad_override_names_the_key(tmp_path):
    with pytest.raises(SceneError, match="unknown key"):
        load_scene(write(tmp_path, ""), ["parameters.youngs=5"])
    with pytest.raises(SceneError, match="expected section.key=value"):
        load_scene(write(tmp_path, ""), ["parameters.young_modulus"])


def test_defaults_scene_is_valid():
    s = Scene()
    assert s.mesh.radius == 5.0 and s.initial.xi == 0.1 and s.initial.zeta == 0.01
