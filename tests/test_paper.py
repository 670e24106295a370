"""The paper studies (runs/paper/): every study file loads on the calibrated base, the calibration script
reproduces its stored values, one study runs end to end at a tiny size, and the figure script turns sweep
output into each figure and table with the numbers a hand computation gives."""
import csv
import importlib.util
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

import fipy_rafts as fr
from fipy_rafts.study import load_study
from fipy_rafts.sweep import read_summary, run_study

PAPER = Path(__file__).resolve().parents[1] / "runs" / "paper"
STUDIES = sorted(p for p in PAPER.glob("fig*.toml"))
TINY = ['mesh.cell_size="1 um"', 'time.end="2 s"', 'output.snapshot_times=["2 s"]', "output.figures=false",
        "output.vtu=false"]
FIGURES = ("fig3A", "fig3B", "fig3CD", "fig5B", "fig6", "fig7")


def _module(name):
    spec = importlib.util.spec_from_file_location(f"paper_{name}", PAPER / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def calibrate():
    return _module("calibrate")


@pytest.fixture(scope="module")
def figures():
    return _module("figures")


# ------------------------------------------------------------------ study files
def test_paper_study_files_exist():
    assert {p.stem.split("-")[0] for p in STUDIES} == set(FIGURES)
    reproduce = _module("reproduce")
    assert set(reproduce.ORDER) == set(FIGURES)
    assert all(reproduce.study_file(f).is_file() for f in reproduce.ORDER)


@pytest.mark.parametrize("path", STUDIES, ids=[p.stem for p in STUDIES])
def test_paper_study_loads_and_validates(path, figures):
    study = load_study(path)
    text = path.read_text()
    assert text.startswith("# Study of Fig")          # the header says what it reproduces
    header = text.split("[study]")[0]
    for word in ("Paper:", "Base: base.toml", "mesh", "tolerance", "seeds", "Cost:", "Tiny size"):
        assert word in header, word
    assert Path(study.base.source).name == "base.toml"
    assert study.runs and study.keys
    assert all(r.scene.scene.model == "full" for r in study.runs)
    assert all(r.scene.mesh.cell_size == 0.15 and r.scene.time.tolerance == 1e-2 for r in study.runs)
    assert len({r.seed for r in study.runs}) >= (8 if study.name == "paper-fig3B" else 2)
    assert len({r.label for r in study.runs}) == len(study.runs)
    assert study.name in figures.STUDIES
    assert len(load_study(path, TINY).runs) == len(study.runs)


def test_each_study_runs_the_law_its_figure_states():
    laws = {p.stem.split("-")[0]: {r.scene.viscosity.law for r in load_study(p).runs} for p in STUDIES}
    assert laws["fig3A"] == laws["fig3B"] == laws["fig3CD"] == {"newtonian"}
    assert laws["fig5B"] == laws["fig6"] == laws["fig7"] == {"strain-sensitive"}
    fig7 = load_study(PAPER / "fig7-ordered-fraction.toml")
    assert {r.scene.parameters.outer_pressure for r in fig7.runs} == {0.8}        # the paper's value for Fig. 7
    assert {r.scene.viscosity.tau for r in fig7.runs} == {17.35}
    fig6 = load_study(PAPER / "fig6-outer-pressure.toml")
    p_base = fr.load_scene(PAPER / "base.toml").parameters.outer_pressure
    assert p_base in {r.scene.parameters.outer_pressure for r in fig6.runs}     # Fig. 5B's tau0 runs


# ------------------------------------------------------------------ the calibration
def test_base_is_the_reference_scene_with_the_calibrated_closures(calibrate):
    record = json.loads((PAPER / "calibration.json").read_text())
    base = fr.load_scene(PAPER / "base.toml")
    ref = fr.load_scene(PAPER.parent / "convergence.toml")
    a, b = ref.to_dict(units=False), base.to_dict(units=False)
    changed = {(s, k) for s in a for k in a[s] if a[s][k] != b[s][k]}
    assert changed <= {("scene", "name"), ("scene", "description"), ("parameters", "coupling_reference_modulus"),
                       ("parameters", "outer_pressure"), ("parameters", "density_ratio"), ("ligand", "amount_ratio"),
                       ("ligand", "kernel_scale"), ("viscosity", "law")}
    assert base.viscosity.law == "newtonian" and base.viscosity.eta0 == pytest.approx(1e-4)
    assert calibrate.stored_closures() == calibrate.Closures(**record["closures"])
    # the stored spatial check ends inside every tolerance, at the closures base.toml holds
    last = record["spatial_rounds"][-1]
    assert calibrate.Closures(**last["closures"]) == calibrate.stored_closures()
    assert calibrate.within_tolerance(last["residuals"])


def test_vectorised_homogeneous_stretch_equals_the_package(calibrate):
    rng = np.random.default_rng(3)
    for G in (2 / 3, 5 / 3, 13 / 3):
        W, Kr = rng.uniform(-1, 8, 300), rng.uniform(0.5, 1.2, 300)
        J = calibrate.homogeneous_stretch_many(G, 0.8, W, Kr)
        for j, w, k in zip(J, W, Kr):
            try:
                assert j == pytest.approx(calibrate.homogeneous_J0(G, 0.8, w, k), rel=1e-12)
            except ValueError:
                assert math.isnan(j)


def test_two_phase_model_gives_the_raft_cores_of_the_reference_scene(calibrate):
    """The cheap model's core phi on the reference scene against its spatial runs (README): 1.123-1.142."""
    ref = fr.load_scene(PAPER.parent / "convergence.toml")
    kin = calibrate.kinetics(ref)
    core = calibrate.raft_core(ref, kin["peak_xi"], kin["zeta_at_peak"])
    assert 1.10 < core["phi_core"] < 1.16
    assert core["Kr_core"] == pytest.approx(0.61, abs=0.01)


def test_calibration_stage_one_reproduces_its_stored_optimum(calibrate):
    """The stored stage-1 optimum has the stored cheap values and no grid neighbour in (E_ref, p_o) is better."""
    record = json.loads((PAPER / "calibration.json").read_text())
    start = calibrate.Closures(**record["stage1"])
    final = calibrate.stored_closures()
    got = calibrate.achieved(calibrate.evaluate(final))
    for key, value in record["cheap"].items():
        if isinstance(value, bool):
            assert got[key] is value, key
        else:
            assert got[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    c0 = calibrate.cost(calibrate.evaluate(start))
    i, j = calibrate.GRID_EREF.index(start.E_ref), calibrate.GRID_PO.index(start.p_o)
    for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        if 0 <= i + di < len(calibrate.GRID_EREF) and 0 <= j + dj < len(calibrate.GRID_PO):
            c = calibrate.Closures(calibrate.GRID_EREF[i + di], calibrate.GRID_PO[j + dj], start.Q, start.theta)
            assert calibrate.cost(calibrate.evaluate(c)) >= c0
    assert got["rest_stable"] and got["rafts_form"]


def test_space_mapping_step_moves_towards_the_targets(calibrate):
    """A spatial max phi 0.05 too thick on the soft membrane moves p_o up (p_o thins the soft membrane most)
    and leaves the ligand alone; an activation 20 s late moves the ligand and not the mechanics."""
    c = calibrate.stored_closures()
    thick = calibrate.space_mapping_step(c, {"thickening_E2": 0.05, "thickening_E13": 0.0, "activation_E2": 0.0,
                                             "gone_E2": 0.0})
    assert thick.p_o > c.p_o and (thick.Q, thick.theta) == (c.Q, c.theta)
    late = calibrate.space_mapping_step(c, {"thickening_E2": 0.0, "thickening_E13": 0.0, "activation_E2": 20.0,
                                            "gone_E2": 0.0})
    assert (late.E_ref, late.p_o) == (c.E_ref, c.p_o) and (late.Q, late.theta) != (c.Q, c.theta)
    ev = calibrate.evaluate(late)
    assert ev["activation_time"] < calibrate.evaluate(c)["activation_time"]


# ------------------------------------------------------------------ a study end to end
@pytest.fixture(scope="module")
def tiny_cd(tmp_path_factory):
    """runs/paper/fig3CD-weak-vs-tough.toml at the tiny size, in this process (6 runs of 2 s simulated)."""
    study = load_study(PAPER / "fig3CD-weak-vs-tough.toml", TINY)
    out = tmp_path_factory.mktemp("cd") / "sweep"
    return study, out, run_study(study, out, workers=0, figure=False)


def _table_rows(md: str):
    lines = []
    for line in md.splitlines():
        if line.startswith("|"):
            lines.append(line)
        elif lines:
            break                                      # the first table only
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    return header, [[c.strip() for c in l.strip("|").split("|")] for l in lines[2:]]


def test_tiny_study_makes_its_figure_and_table(tiny_cd, figures, tmp_path):
    study, out, result = tiny_cd
    assert result.count("completed") == 6
    png, md, text = figures.make(out, tmp_path)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    header, rows = _table_rows(md.read_text())
    assert header[:2] == ["case", "seeds"] and header[-1] == figures.CONTRAST_HEADER
    # 2 s runs: the creep of a tough membrane outlasts them, so max phi is over the whole run (†)
    assert [r[0] for r in rows] == ["η = 1e+07 Pa·s (†)", "η = 1e+09 Pa·s (†)"]
    assert "(†) the membrane's creep under the outer pressure outlasts the run" in md.read_text()
    assert all(r[3] != "—" for r in rows)                     # a max phi all the same
    assert all(r[1] == "3" for r in rows)
    assert "the same GPCR kinetics" in text


# ------------------------------------------------------------------ every figure on synthetic sweeps
def _synthetic_sweep(study, donor: Path, folder: Path, values):
    """A sweep folder for ``study`` whose rows reuse one tiny run's folder and carry the observables
    ``values(run) -> dict`` (the hand-set numbers the figure must reproduce)."""
    donor_row = read_summary(donor / "summary.csv")[0]
    folder.mkdir(parents=True)
    (folder / "study.toml").write_text(study.path.read_text())
    for run in study.runs:                     # the donor's series and snapshots, the run's own scene
        shutil.copytree(donor / donor_row["folder"], folder / "runs" / run.label)
        (folder / "runs" / run.label / "scene.toml").write_text(run.scene.to_toml())
    keys = list(study.keys) + (["case"] if study.has_cases else [])
    obs = sorted({k for run in study.runs for k in values(run)})
    header = ["run"] + keys + ["seed", "status"] + obs + ["folder"]
    with open(folder / "summary.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for run in study.runs:
            d = {**run.values, **values(run), "run": run.label, "case": run.case, "seed": run.seed,
                 "status": "completed", "folder": f"runs/{run.label}"}
            w.writerow(["" if d.get(c) is None else d.get(c) for c in header])
    return folder


def _value(run, key):
    return run.values.get(key)


def _synthetic(run):
    """Hand-set observables: every number a known function of the run's study values and seed."""
    E = _value(run, "parameters.young_modulus") or 5.0
    eta = _value(run, "viscosity.eta0") or 1e-4
    tau = _value(run, "viscosity.tau") or 17.35
    p = _value_or(run, "parameters.outer_pressure", 0.45)
    s = float(run.seed)
    return {"activation_time": 400.0 + 2 * E + s, "raft_duration_longest": 10.0 * E + s, "raft_duration_total": 20.0 * E,
            "raft_first_time": 180.0, "raft_lifespan_end": 700.0 + E, "max_phi_after_creep": 1.2 + 0.02 * E + 0.001 * s,
            "max_phi_after_creep_time": 600.0 + math.log10(eta), "max_thickening": 0.5,
            "raft_matrix_viscosity_ratio_at_activation": 2.0 + 0.1 * s, "raft_viscosity_ratio_at_activation":
            1.0 + 0.2 * tau - p + 0.01 * s, "raft_viscosity_ratio_resolved": 1.5 * tau / 17.35,
            "raft_viscosity_ratio_resolved_time": 650.0, "peak_phi_Lo": 0.4 - 0.2 * p + 0.05 * (
                _value(run, "ligand.amount_ratio") or 0) + 0.001 * s, "peak_phi_Lo_time": 2.0,
            "membrane_viscosity_ratio_at_peak_phi_Lo": 3.0 + _value_or(run, "ligand.amount_ratio", 0.0),
            "raft_matrix_viscosity_ratio_resolved": 2.5, "t_end": 3600.0}


def _value_or(run, key, default):
    v = run.values.get(key)
    return default if v is None else v


@pytest.fixture(scope="module")
def synthetic(tiny_cd, tmp_path_factory):
    _, donor, _ = tiny_cd
    root = tmp_path_factory.mktemp("synthetic")
    return {p.stem.split("-")[0]: _synthetic_sweep(load_study(p), donor, root / p.stem, _synthetic) for p in STUDIES}


def _make(figures, synthetic, name, tmp_path, *extra):
    others = {figures.Sweep(synthetic[n]).name: figures.Sweep(synthetic[n]) for n in (name, *extra)}
    return figures.make(synthetic[name], tmp_path, others=others)


def test_fig3B_table_by_hand(figures, synthetic, tmp_path):
    png, md, text = _make(figures, synthetic, "fig3B", tmp_path)
    header, rows = _table_rows(md.read_text())
    assert [r[0] for r in rows] == ["2", "5", "8", "13"] and all(r[1] == "8" for r in rows)
    # activation 400 + 2E + seed over seeds 1-8: mean 404 + 4.5 at E = 2
    assert rows[0][2].startswith("408 ±")
    assert "stiffer → later activation — 408, 414, 420, 430" in text


def test_fig3A_combines_the_fig3B_bars(figures, synthetic, tmp_path):
    png, md, text = _make(figures, synthetic, "fig3A", tmp_path, "fig3B")
    header, rows = _table_rows(md.read_text())
    assert len(rows) == 3 * 4                                  # 1e-3 and 1e5 Pa s here, 100 Pa s from Fig. 3B
    assert {r[0] for r in rows} == {"η = 0.001 Pa·s", "η = 100 Pa·s", "η = 100000 Pa·s"}
    by = {(r[0], r[1]): r for r in rows}
    # max phi - 1 = 0.2 + 0.02 E + 0.001 seed: at E = 13 over seeds 1-3 (0.002), and 1-8 for the 100 Pa s bars
    assert by[("η = 0.001 Pa·s", "13")][3].startswith("0.462 ±")
    assert float(by[("η = 100 Pa·s", "13")][3].split(" ±")[0]) == pytest.approx(0.4645, abs=6e-4)
    assert by[("η = 100 Pa·s", "13")][2] == "8"


def test_fig5B_line_through_the_activation_ratios(figures, synthetic, tmp_path):
    png, md, text = _make(figures, synthetic, "fig5B", tmp_path, "fig6")
    # η̄/η0 at activation = 1 + 0.2 τ − p_o + 0.01 seed: slope 0.2, intercept 1 − 0.45 + 0.02 (seeds 1-3)
    assert "= 0.570 + 0.2000 τ" in text
    header, rows = _table_rows(md.read_text())
    taus = {r.scene.viscosity.tau for r in load_study(PAPER / "fig5B-raft-viscosity.toml").runs}
    assert len(rows) == len(taus | {17.35})                      # the tau0 runs come from Fig. 6
    assert [r[1] for r in rows] == ["3"] * len(rows)


def test_fig6_falls_with_p_o(figures, synthetic, tmp_path):
    png, md, text = _make(figures, synthetic, "fig6", tmp_path)
    header, rows = _table_rows(md.read_text())
    assert [float(r[0]) for r in rows] == [0.0, 0.2, 0.45, 0.8, 1.2]
    assert rows[0][2].startswith(f"{1 + 0.2 * 17.35 + 0.02:.2f}")
    assert "η̄_raft/η0 at activation falls as p_o grows" in text and "**yes**: peak φ_Lo falls" in text


def test_fig7_ratio_against_the_disordered_state(figures, synthetic, tmp_path):
    """⟨η⟩/η_Ld = (3 + Q)/η_rest with η_rest/η0 = 1 + τ0 (2 J0 + J0⁻² − 3) of the rest state at 0.8 MPa."""
    png, md, text = _make(figures, synthetic, "fig7", tmp_path)
    base = fr.load_scene(PAPER / "base.toml")
    J0 = fr.homogeneous_J0(base.parameters.shear_modulus, 0.8)
    rest = 1 + 17.35 * (2 * J0 + J0 ** -2 - 3)
    header, rows = _table_rows(md.read_text())
    assert len(rows) == 18
    row = next(r for r in rows if r[1] == "0.5")
    assert float(row[4]) == pytest.approx(3.5 / rest, abs=0.006)


def test_model_figures(figures, tmp_path):
    png1, text1 = figures.fig1(tmp_path)
    png5, text5 = figures.fig5A(tmp_path)
    assert png1.stat().st_size > 1000 and png5.stat().st_size > 1000
    assert "**yes**: thickening (φ > 1) makes the active state the lower minimum" in text1
    # 4x at tau0 needs 1 + 17.35 (2 J0 + 1/J0^2 - 3) = 4, i.e. 2 J0 + 1/J0^2 = 3.1729: J0 = 0.795
    # (2 (0.795) + 1/0.632 = 3.172)
    assert "| 17.35 | 4 | 0.795 |" in text5


# ------------------------------------------------------------------ what the model cannot do: the bounds
@pytest.fixture(scope="module")
def limits():
    return _module("limits")


def test_raft_duration_decay_bound(limits):
    """In a zeta = 1 domain after the ligand has passed, xi'/xi = -(delta_xi + beta_xi_zeta): halving xi
    takes ln 2/0.0136 = 51 s at the table rates, five times the paper's ~10 s soft raft duration. The rate
    is checked against the well-mixed ODE with zeta frozen (at 0.5: a state needs xi + zeta <= 1) and no
    ligand."""
    base = fr.load_scene(PAPER / "base.toml")
    bound = limits.decay_bound(base)
    assert bound["rate"] == pytest.approx(1.1e-3 + 1.25e-2)
    assert bound["halving_time"] == pytest.approx(math.log(2) / 0.0136, rel=1e-12)
    frozen = base.replace(scene={"model": "well-mixed"}, ligand={"kernel": "none", "pattern": "uniform"},
                          initial={"xi": 0.5, "zeta": 0.5}, parameters={"include_zeta": False},
                          time={"end": 200.0}, output={"snapshot_times": []})
    res = fr.solve_well_mixed(frozen, np.linspace(0, 200, 201), rtol=1e-10, atol=1e-12, mechanics="quasi-static")
    t_half = float(np.interp(0.25, res.xi[::-1], res.t[::-1]))
    assert t_half == pytest.approx(limits.decay_bound(base, zeta=0.5)["halving_time"], rel=1e-3)
    assert bound["halving_time"] > 3 * 10.0


def test_raft_duration_feeding_bound(limits):
    """On the calibrated kinetics the mean xi enters the spinodal ~250 s before its peak and rises all the
    way: rafts that form at the burst are fed until the activation time, far longer than ~10-100 s."""
    f = limits.feeding_bound(fr.load_scene(PAPER / "base.toml"))
    assert f["rising"] and 150 < f["entry"] < 200 and abs(f["activation"] - 430) < 5
    assert f["feeding"] > 200


def test_inhibition_correlation_moves_the_activation_earlier():
    """The mechanism of 'stiffer -> earlier activation': the mean GPCR equation carries beta <xi zeta>; where
    MRP collects in the GPCR domains <xi zeta> = c mean(xi) mean(zeta) with c > 1, which the well-mixed ODE
    reproduces by a stronger inhibition beta c: the peak comes earlier as c grows (the stiffer membrane
    separates more, c larger)."""
    base = fr.load_scene(PAPER / "base.toml").replace(scene={"model": "well-mixed"}, ligand={"pattern": "uniform"},
                                                      time={"end": 1200.0}, output={"snapshot_times": []})
    peaks = []
    for c in (1.0, 2.0, 4.0):
        s = base.replace(parameters={"inhibition_xi": c * base.parameters.inhibition_xi})
        res = fr.solve_well_mixed(s, np.linspace(0, 1200, 1201), rtol=1e-9, atol=1e-12, mechanics="quasi-static")
        peaks.append(float(res.t[np.argmax(res.xi)]))
    assert peaks[0] > peaks[1] > peaks[2], peaks


def test_compare_summaries_pairs_runs_by_label_and_reports_the_largest_difference(tmp_path, capsys):
    cs = _module("compare_summaries")
    old = {"a": {"run": "a", "steps": "10", "activation_time": "400"},
           "b": {"run": "b", "steps": "12", "activation_time": "nan"}}
    new = {"b": {"run": "b", "steps": "12", "activation_time": "1"}, "a": {"run": "a", "steps": "10",
                                                                            "activation_time": "404"}}
    c = cs.compare(old, new, ("activation_time",))
    assert c["runs"] == 2 and c["same_steps"] and c["activation_time"] == pytest.approx(0.01)
    assert not cs.compare(old, dict(new, a=dict(new["a"], steps="11")), ("activation_time",))["same_steps"]
    for parent, rows in (("old", old), ("new", new)):
        folder = tmp_path / parent / "paper-figX"
        folder.mkdir(parents=True)
        with open(folder / "summary.csv", "w") as fh:
            fh.write("run,steps,activation_time,wall_time_s,cpu_time_s\n")
            for r in rows.values():
                fh.write(f"{r['run']},{r['steps']},{r['activation_time']},5,4\n")
    assert cs.main([str(tmp_path / "old"), str(tmp_path / "new"), "--observables", "activation_time"]) == 0
    line = next(l for l in capsys.readouterr().out.splitlines() if l.startswith("| paper-figX"))
    assert "2 of 2" in line and "1.0e-02" in line and line.endswith("| 10 | 8 |")
    assert cs.main([str(tmp_path / "old"), str(tmp_path / "nowhere")]) == 2


def test_fig3A_paired_spread_uses_the_seeds_every_viscosity_ran(figures):
    groups = {(1e-9, 2.0): [{"seed": 1.0, "max_phi_after_creep": 1.20}, {"seed": 2.0, "max_phi_after_creep": 1.10}],
              (1e-4, 2.0): [{"seed": 1.0, "max_phi_after_creep": 1.26}, {"seed": 2.0, "max_phi_after_creep": 1.11},
                            {"seed": 3.0, "max_phi_after_creep": 2.00}]}        # seed 3 ran at one eta only
    spread = figures._paired_spread(groups, [1e-9, 1e-4], [2.0])
    assert spread[2.0] == pytest.approx(0.05)                                   # seed 1: 1.26 / 1.20 - 1
