"""The ensemble mode of ``fipy-rafts compare``: observables over seeds, errors against a separate
finer reference, means ± 95 % CI, and the verdict at equal error."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fipy_rafts.compare import (aggregate_ensemble, compare_ensemble, format_ensemble_table,
                                plot_ensemble_work_precision, relative_error, rereference, seed_scene,
                                verdict, wall_at_error)
from fipy_rafts.scene import load_scene

SCENE = Path(__file__).resolve().parent.parent / "runs" / "agreement.toml"


def _record(solver, hf, wall, errors, seed):
    rec = {"solver": solver, "cell_factor": hf, "tolerance_factor": hf, "reference": False, "cells": 100,
           "cell_size": 0.1 * hf, "tolerance": 1e-3 * hf, "seed": seed, "wall": wall, "steps": 1, "iterations": 1,
           "status": "ok"}
    for name, e in errors.items():
        rec[name] = 1.0 + e
        rec[f"{name}_err"] = e
    return rec


def test_wall_at_error_interpolates_in_log_log_along_the_envelope():
    # error = 1/wall: at error 0.1 (between wall 5 and 20) the interpolation is exact, wall 10
    points = [(5.0, 0.2), (20.0, 0.05), (7.0, 0.3)]   # (7, 0.3) is dominated and ignored
    assert wall_at_error(points, 0.1) == pytest.approx(10.0)
    assert wall_at_error(points, 0.5) == 5.0           # the cheapest run is already that accurate
    assert math.isnan(wall_at_error(points, 0.01))     # more accurate than any run


def test_aggregate_gives_the_student_t_interval_and_the_verdict_a_known_speed_up():
    # staggered errors e = 1/wall, monolithic e = 3/wall: at equal error the baseline needs 3x the time
    records = []
    for seed, jitter in zip((1, 2, 3), (-0.1, 0.0, 0.1)):
        for hf, wall in ((2.0, 1.0), (1.0, 4.0)):
            records.append(_record("staggered", hf, wall, {"activation_time": (1 + jitter) / wall}, seed))
            records.append(_record("monolithic", hf, 3 * wall, {"activation_time": (1 + jitter) / wall}, seed))
    rows = aggregate_ensemble(records, observables=("activation_time",))
    first = next(r for r in rows if r["solver"] == "staggered" and r["cell_factor"] == 2.0)
    mean, half = first["activation_time_err"]
    # samples 0.9, 1.0, 1.1: s = 0.1, t(0.975, 2) = 4.3027
    assert mean == pytest.approx(1.0) and half == pytest.approx(4.302653 * 0.1 / math.sqrt(3), rel=1e-5)
    assert first["wall"] == (1.0, 0.0)
    speed, lines = verdict(rows, observables=("activation_time",))
    assert [round(x[3], 9) for x in speed["activation_time"]] == [3.0, 3.0]
    assert "staggered >= 2x faster" in lines[0]
    assert "activation_time" in format_ensemble_table(rows, observables=("activation_time",))


def test_rereference_takes_each_seed_s_errors_against_the_other_reference():
    rungs = [_record("staggered", 2.0, 1.0, {"burst_time": 0.0}, seed) for seed in (1, 2)]
    for r, value in zip(rungs, (101.0, 204.0)):
        r["burst_time"] = value
    old = [dict(_record("staggered", 0.5, 9.0, {"burst_time": 0.0}, s), reference=True, burst_time=100.0) for s in (1, 2)]
    new = [dict(_record("monolithic", 0.5, 30.0, {"burst_time": 0.0}, s), reference=True, burst_time=b)
           for s, b in ((1, 110.0), (2, 200.0))]
    out = rereference(rungs + old, new, observables=("burst_time",))
    assert sorted((r["solver"], r["reference"]) for r in out) == [("monolithic", True)] * 2 + [("staggered", False)] * 2
    errs = {r["seed"]: r["burst_time_err"] for r in out if not r["reference"]}
    assert errs == {1: pytest.approx(9 / 110), 2: pytest.approx(4 / 200)}   # paired by seed, not by order
    assert rungs[0]["burst_time_err"] == 0.0                                  # the input is not changed
    with pytest.raises(ValueError, match="no reference run for seed 2"):
        rereference(rungs, new[:1], observables=("burst_time",))


def test_verdict_on_cpu_time_when_the_wall_time_was_loaded():
    # the monolithic runs took 3x the wall time but the same CPU (a loaded machine): no winner on CPU
    records = []
    for seed in (1, 2):
        for hf, t in ((2.0, 1.0), (1.0, 4.0)):
            for solver, wall in (("staggered", t), ("monolithic", 3 * t)):
                records.append(dict(_record(solver, hf, wall, {"burst_time": 1 / t}, seed), cpu=t))
    rows = aggregate_ensemble(records, observables=("burst_time",))
    assert "staggered >= 2x faster" in verdict(rows, observables=("burst_time",))[1][0]
    assert "no clear winner" in verdict(rows, observables=("burst_time",), cost="cpu")[1][0]
    with pytest.raises(ValueError, match="cost"):
        verdict(rows, observables=("burst_time",), cost="steps")


def test_verdict_reports_no_clear_winner_when_both_cost_the_same():
    records = [_record(s, hf, w, {"max_thickening": 1 / w}, seed)
               for seed in (1, 2) for s in ("staggered", "monolithic") for hf, w in ((2.0, 1.0), (1.0, 4.0))]
    rows = aggregate_ensemble(records, observables=("max_thickening",))
    assert "no clear winner" in verdict(rows, observables=("max_thickening",))[1][0]


def test_relative_error_and_seed_scene():
    assert relative_error(1.1, 1.0) == pytest.approx(0.1)
    assert math.isnan(relative_error(float("nan"), 1.0)) and math.isnan(relative_error(1.0, 0.0))
    sc = seed_scene(load_scene(SCENE), 7)
    assert sc.ligand.seed == 7 and sc.initial.noise_seed == 7


def test_the_reference_must_be_finer_than_every_rung():
    with pytest.raises(ValueError, match="finer than every rung"):
        compare_ensemble(load_scene(SCENE), ladder=((2.0, 2.0), (1.0, 1.0)), seeds=(1, 2),
                         reference_refinement=(1.0, 0.5))
    with pytest.raises(ValueError, match="no seeds"):
        compare_ensemble(load_scene(SCENE), ladder=((1.0, 1.0),), seeds=(), reference_refinement=(0.5, 0.5))


def test_cli_refuses_an_ensemble_of_one_seed(capsys):
    from fipy_rafts.cli import main
    assert main(["compare", str(SCENE), "--ensemble", "1"]) == 2
    assert "at least 2 seeds" in capsys.readouterr().err


def test_ensemble_on_a_small_scene_runs_both_solvers_and_pairs_each_seed_with_its_reference(tmp_path):
    # the agreement physics on a 2.5 um disk, 60 s of fixed 10 s steps (the rungs scale the step)
    scene = load_scene(SCENE).replace(mesh={"radius": 2.5, "cell_size": 0.7},
                                      time={"end": 60.0, "dt_initial": 10.0, "dt_max": 10.0},
                                      output={"snapshot_times": []})
    names = ("max_thickening", "activation_time")
    records = compare_ensemble(scene, ladder=((1.4, 2.0), (1.0, 1.0)), seeds=(1, 2), reference="staggered",
                               reference_refinement=(0.7, 0.5), observables=names)
    assert len(records) == 2 * (1 + 2 * 2)
    assert all(r["status"] == "ok" for r in records)
    assert all(0 < r["cpu"] and math.isfinite(r["wall"]) for r in records)      # CPU beside wall
    refs = {r["seed"]: r for r in records if r["reference"]}
    assert sorted(refs) == [1, 2]
    for r in records:
        assert r["max_thickening"] > 0
        expected = abs(r["max_thickening"] - refs[r["seed"]]["max_thickening"]) / refs[r["seed"]]["max_thickening"]
        assert r["max_thickening_err"] == pytest.approx(expected, rel=1e-12, abs=0)
    # the two seeds draw different spot patterns: different trajectories
    assert refs[1]["max_thickening"] != refs[2]["max_thickening"]
    rows = aggregate_ensemble(records, observables=names)
    assert {(r["solver"], r["reference"]) for r in rows} == {("staggered", True), ("staggered", False),
                                                             ("monolithic", False)}
    assert all(r["completed"] == 2 for r in rows)
    assert all(r["cpu"][0] > 0 for r in rows) and "cpu[s]" in format_ensemble_table(rows, observables=names)
    # finer rungs of the same solver are closer to the finer reference
    stag = {r["cell_factor"]: r["max_thickening_err"][0] for r in rows if r["solver"] == "staggered"
            and not r["reference"]}
    assert stag[1.0] < stag[1.4]
    path = plot_ensemble_work_precision(rows, tmp_path / "wp.png", observables=names)
    assert path.stat().st_size > 1000


def test_verdict_bounds_the_speed_up_where_only_one_solver_reached_the_error():
    # staggered: (1 s, 0.1), (4 s, 0.01); monolithic: (3 s, 0.1) and its best (9 s, 0.05)
    def rows_of(points):
        recs = [_record(s, hf, w, {"burst_time": e}, seed) for seed in (1, 2)
                for s, pts in points.items() for hf, (w, e) in zip((2.0, 1.0), pts)]
        return aggregate_ensemble(recs, observables=("burst_time",))
    rows = rows_of({"staggered": [(1.0, 0.1), (4.0, 0.01)], "monolithic": [(3.0, 0.1), (9.0, 0.05)]})
    speed, lines = verdict(rows, observables=("burst_time",))
    assert [(round(x[3], 9), x[4]) for x in speed["burst_time"]] == [(3.0, "equal"), (2.25, "at least")]
    assert "staggered >= 2x faster" in lines[0] and ">= 2.25x at 0.01" in lines[0]
    # the baseline alone reaches 0.001: only an upper bound there, so no clear winner
    rows = rows_of({"staggered": [(1.0, 0.1), (4.0, 0.01)], "monolithic": [(3.0, 0.1), (9.0, 0.001)]})
    speed, lines = verdict(rows, observables=("burst_time",))
    assert speed["burst_time"][-1][4] == "at most" and speed["burst_time"][-1][3] == pytest.approx(2.25)
    assert "no clear winner" in lines[0]
