"""The literate demos of runs/demos/ at small sizes: each one's own check, plus its numbers here.

Each demo is a jupytext percent script with a ``main(**parameters)`` that prints its tables and a
CHECK line against an independent number and returns the numbers with ``passed``.  The sizes
below are smaller than the demos' defaults (which are sized for a reader, under a minute each);
the tolerances are the ones measured at these sizes.
"""
from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

DEMOS = Path(__file__).resolve().parents[1] / "runs" / "demos"
NAMES = ("well_mixed", "membrane", "linear_stability", "cahn_hilliard", "staggered_step", "raft_burst")


def load(name):
    spec = importlib.util.spec_from_file_location(f"demo_{name}", DEMOS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", NAMES)
def test_demo_is_a_percent_notebook_with_a_main(name):
    text = (DEMOS / f"{name}.py").read_text()
    assert text.startswith("# ---\n# jupyter:\n"), "jupytext header"
    cells = re.findall(r"^# %%( \[markdown\])?$", text, flags=re.M)
    assert cells[0] == " [markdown]" and cells.count("") >= 3, "opens with a markdown cell, has code cells"
    first = text.split("# %%", 2)[1]
    for word in ("**Cost.**", "**Run.**", f"runs/demos/{name}.py"):
        assert word in first, f"the opening cell states {word}"
    assert "# Parameters" in text.split("# %%", 3)[2], "the second cell is the parameter block"
    assert not re.search(r"^\s*(import|from) (jupytext|IPython)", text, flags=re.M), "runs as a plain script"
    assert 'if __name__ == "__main__":\n    results = main()\n    if not results["passed"]:\n        sys.exit(1)' in text


def test_well_mixed_activation_time_against_the_ode(tmp_path):
    # local-linear mechanics: the kinetics do not depend on it, and it skips the Newton solves
    r = load("well_mixed").main(end=650.0, dt_max=(20.0, 10.0), mechanics="local-linear", figure=tmp_path / "f.png")
    assert r["passed"]
    assert abs(r["kernel"]["integral"] - 1.0) < 1e-9 and r["kernel"]["max_difference"] < 1e-15
    assert abs(r["zero_d_activation_time"] - r["ode_activation_time"]) < 0.01
    assert abs(r["ode_activation_time"] - 606.69) < 0.01                 # the calibration table's row
    coarse, fine = (abs(run["activation_value"] - r["ode_activation_value"]) for run in r["runs"])
    assert coarse > 3 * fine                                             # BDF2: ~4x per halving (measured 3.6)
    assert r["error"] < 0.2                                              # measured 0.105 s at dt_max = 10 s
    assert (tmp_path / "f.png").is_file()


def test_membrane_root_and_creep_orders(tmp_path):
    demo = load("membrane")
    r = demo.main(cell_size=1.0, figure=tmp_path / "f.png")
    assert r["passed"]
    assert r["root_error"] < 1e-9
    assert abs(r["observed_orders"][1] - 1) < 0.1 and abs(r["observed_orders"][2] - 2) < 0.1
    assert r["creep_errors"][2][-1] < 5e-5                               # measured 2.8e-5 at 32 steps
    # the check can fail: a demand the first-order creep cannot meet
    assert not demo.main(cell_size=1.0, creep_steps=(4, 8), check_order=0.01, cases=((0.8, 0.0, 1.0),),
                         figure=None)["passed"]


def test_linear_stability_one_mode_against_the_dispersion_relation(tmp_path):
    r = load("linear_stability").main(cell_size=0.12, steps=20, figure=tmp_path / "f.png")
    assert r["passed"]
    assert abs(r["relative_difference"]) < 0.005                         # measured -0.0015
    # the remodelling (grad K_r) flux is what the solver does: 13 % above the relation without it
    assert r["measured"] > 1.1 * r["without_remodelling_flux"]
    literal = r["sets"]["literal"]
    assert not literal["rest_stable"] and literal["fastest_wavelength_rest"] < 0.01 and literal["rate_at_mesh_scale"] > 0
    assert r["sets"]["demo"]["rest_stable"]


def test_cahn_hilliard_orders_energy_and_mass(tmp_path):
    r = load("cahn_hilliard").main(half_side=10.0, report_times=(10.0, 50.0, 100.0, 200.0, 500.0),
                                   order_half_side=6.0, figure=tmp_path / "f.png")
    assert r["passed"]
    assert abs(r["orders"]["bdf1"][0] - 1) < 0.1 and abs(r["orders"]["bdf2"][0] - 2) < 0.1
    assert r["differences"]["bdf2"][0] < 0.2 * r["differences"]["bdf1"][0]
    assert r["largest_energy_rise"] < 0 and r["mass_change"] < 1e-12
    lengths = [row["length"] for row in r["rows"]]
    assert lengths[-1] > 2 * lengths[0]                                  # it coarsened


def test_staggered_step_by_hand_equals_the_stepper(tmp_path):
    r = load("staggered_step").main(cell_size=0.6, figure=tmp_path / "f.png")
    assert r["passed"]
    assert r["difference"] < 1e-7
    assert r["sweeps"]["gauss-seidel+fixed-stress"] < r["sweeps"]["gauss-seidel"]


def test_raft_burst_growth_limit(tmp_path):
    r = load("raft_burst").main(mechanics="local-linear", growth_limits=(0.5, 0.0), figure=tmp_path / "f.png")
    assert r["passed"]
    limited, free = r["runs"]
    assert abs(r["t_entry"] - 191.6) < 0.5                               # the well-mixed ODE, no mesh
    assert 0 < limited["delay"] < 12 and limited["unresolved_steps"] == 1     # measured 8.8 s
    assert free["burst_time"] is None or free["burst_time"] > limited["burst_time"] + 40   # measured 56 s
