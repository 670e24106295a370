"""Run folders and checkpoints written by an earlier version of fipy_rafts are the same runs.

Earlier versions wrote the retired key ``scene.solver = "staggered"`` into every resolved scene, so
their scene hashes (in provenance, checkpoints and a sweep's folder names) differ from today's for
the same run.  A sweep must recognise such a completed run instead of running it again, and
``--restart`` must resume such a checkpoint instead of refusing it.
"""
from __future__ import annotations

import hashlib
import json
import tomllib
from pathlib import Path

import numpy as np

from fipy_rafts.output import read_checkpoint, scene_hash, write_checkpoint
from fipy_rafts.scene import load_scene
from fipy_rafts.study import HASH_LENGTH, load_study
from fipy_rafts.sweep import run_study

RUNS = Path(__file__).resolve().parent.parent / "runs"


def _old_text(text: str) -> str:
    return text.replace("[scene]\n", '[scene]\nsolver = "staggered"\n', 1)


def _old_hash(text: str) -> str:
    # the earlier rule: every key of the resolved scene, the retired one included
    def flatten(d, prefix=""):
        out = {}
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out
    flat = flatten(tomllib.loads(text))
    assert flat["scene.solver"] == "staggered"
    return hashlib.sha256(json.dumps(flat, sort_keys=True, default=str).encode()).hexdigest()


def _write_study(tmp_path):
    path = tmp_path / "study.toml"
    path.write_text(f"[study]\nname = 'old'\nbase = '{(RUNS / 'well-mixed.toml').as_posix()}'\n"
                    "[set]\ntime.end = '120 s'\noutput.figures = false\n"
                    "[grid]\nparameters.young_modulus = ['2 MPa', '8 MPa']\n")
    return path


def test_a_sweep_skips_the_completed_runs_of_an_earlier_version(tmp_path):
    path, out = _write_study(tmp_path), tmp_path / "sweep"
    first = run_study(load_study(path), out, workers=0, figure=False)
    assert first.count("completed") == 2
    # turn every run folder into what the earlier version left: scene text, provenance hash, folder name
    for folder in sorted((out / "runs").iterdir()):
        text = _old_text((folder / "scene.toml").read_text())
        (folder / "scene.toml").write_text(text)
        prov = json.loads((folder / "provenance.json").read_text())
        prov["scene_sha256"] = _old_hash(text)
        (folder / "provenance.json").write_text(json.dumps(prov))
        folder.rename(folder.with_name(folder.name.rsplit("__", 1)[0] + "__" + prov["scene_sha256"][:HASH_LENGTH]))
    again = run_study(load_study(path), out, workers=0, figure=False)
    assert again.count("completed") == 2
    assert all(rec.resumed for rec in again.records), "an earlier version's completed run was run again"
    assert len(list((out / "runs").iterdir())) == 2


def test_restart_accepts_a_checkpoint_of_an_earlier_version(tmp_path):
    resolved = load_scene(RUNS / "well-mixed.toml").to_toml()
    path = write_checkpoint(tmp_path / "checkpoint.npz", {"t": np.float64(3.0)}, scene_toml_text=_old_text(resolved))
    # forge the earlier version's stored hash
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["__scene_sha256__"] = np.array(_old_hash(_old_text(resolved)))
    np.savez(path, **arrays)
    assert str(np.load(path)["__scene_sha256__"]) != scene_hash(resolved)
    ck = read_checkpoint(path, scene_toml_text=resolved)
    assert float(ck["t"]) == 3.0
