"""Probe bad inputs and faults across run, restart, sweep, compare and the Python API (issue 21).

Each probe does one wrong thing (or one thing that used to go wrong) on a tiny scene (41 cells, two
steps) and checks what a user should see: the exit status, one line on stderr naming the problem, no
traceback, the folder left as it was (refusals) or a correct result (what must work).  Prints one row
per probe (probe, expected, got, ok) and exits 1 if any probe is not ok.

    MPLBACKEND=Agg nice -n 5 .venv/bin/python runs/probe_faults.py [-k SUBSTRING]

Everything is written in a temporary folder (also the mesh cache); nothing else is touched.  About
3-6 minutes on a busy core.
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

import fipy_rafts as fr  # noqa: E402
from fipy_rafts import mesh as mesh_module  # noqa: E402
from fipy_rafts import sweep  # noqa: E402
from fipy_rafts.cli import main  # noqa: E402
from fipy_rafts.output import RunLock, read_checkpoint, read_timeseries, write_checkpoint  # noqa: E402

TINY = """
[scene]
name = "tiny"
model = "species"
[mesh]
cell_size = "1.5 um"
radius = "3 um"
[time]
end = "2 s"
dt_initial = "1 s"
adaptive = false
[output]
figures = false
vtu = false
log_interval = 1e9
"""
#: the same with mechanics (and a viscosity given in Pa s, which does not round to 12 digits)
TINY_FULL = TINY.replace('model = "species"', 'model = "full"') + '[viscosity]\neta0 = "100 Pa*s"\n'
#: stops at its first step (xi decays below species_min)
STOPS = ["--set", "initial.zeta=0.1", "--set", "solver.species_min=0.09999"]
N_CELLS = 41

PROBES = []


def probe(area, name, expected):
    def wrap(fn):
        PROBES.append((area, name, expected, fn))
        return fn
    return wrap


# ------------------------------------------------------------------ helpers
class Box:
    """A fresh folder per probe."""

    def __init__(self, base: Path, name: str):
        self.path = base / name
        self.path.mkdir(parents=True)

    def scene(self, text=TINY, name="tiny.toml") -> Path:
        p = self.path / name
        p.write_text(text)
        return p

    def study(self, body="[grid]\ninitial.xi = [0.1]\n", base="tiny.toml") -> Path:
        if not (self.path / base).exists():
            self.scene(name=base)
        p = self.path / "study.toml"
        p.write_text(f"[study]\nname = 's'\nbase = '{base}'\n" + body)
        return p


def state(folder: Path) -> dict:
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def cli(*args, cwd=None):
    """``fipy-rafts -q ARGS`` in this process: (exit status, stderr lines)."""
    err = io.StringIO()
    old = os.getcwd()
    try:
        if cwd:
            os.chdir(cwd)
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = main(["-q", *map(str, args)])
            except SystemExit as exc:          # argparse
                code = exc.code
            except BaseException as exc:       # noqa: BLE001 - a traceback is what the probe looks for
                import traceback
                traceback.print_exc(file=err)
                code = f"raised {type(exc).__name__}"
    finally:
        os.chdir(old)
    return code, [ln for ln in err.getvalue().splitlines() if ln.strip()]


def refused(code, lines, expected_code, *words, before=None, after=None):
    """(got, ok) of a refusal: the status, one line (the last; log lines before it are allowed only
    when they are log lines), no traceback, the words, and the folder unchanged."""
    text = "\n".join(lines)
    last = lines[-1] if lines else ""
    ok = code == expected_code and "Traceback" not in text and all(w in last for w in words)
    ok = ok and all(" ERROR " in ln or " WARNING " in ln for ln in lines[:-1])
    if before is not None:
        ok = ok and before == after
    got = f"exit {code}: {last[:110]}" + ("" if before is None or before == after else " [FOLDER CHANGED]")
    if "Traceback" in text:
        got += " [TRACEBACK]"
    return got, ok


def run_refusal(box, args, expected_code, *words, folder=None, cwd=None):
    folder = folder or box.path
    before = state(folder)
    code, lines = cli(*args, cwd=cwd)
    return refused(code, lines, expected_code, *words, before=before, after=state(folder))


def finished(box, text=TINY, extra=()):
    scene = box.scene(text)
    folder = box.path / "run"
    code, lines = cli("run", scene, "--output", folder, *extra)
    assert code == 0, lines
    return scene, folder


def rewrite_checkpoint(ck, change):
    good = read_checkpoint(ck)
    st = dict(good)
    change(st)
    write_checkpoint(ck, st, scene_toml_text=good.scene_toml, metadata=good.metadata,
                     ignore=[str(x) for x in np.load(ck)["__hash_ignore__"]])


def raises(fn, exc_type, *words):
    try:
        fn()
    except exc_type as exc:
        msg = str(exc)
        return f"{type(exc).__name__}: {msg[:100]}", all(w in msg for w in words)
    except BaseException as exc:  # noqa: BLE001
        return f"{type(exc).__name__} (wrong type): {str(exc)[:80]}", False
    return "no error", False


# ------------------------------------------------------------------ run: bad scene input
def _bad_set(override, *words):
    def fn(box):
        return run_refusal(box, ["run", box.scene(), "--output", box.path / "run", "--set", override], 2, *words)
    return fn


for _name, _set, _words in [
    ("unknown key", "parameters.young_modulos=5", ["unknown key", "young_modulus"]),
    ("wrong unit", "parameters.young_modulus='5 um'", ["parameters.young_modulus", "dimension"]),
    ("negative modulus", "parameters.young_modulus='-5 MPa'", ["must be > 0"]),
    ("modulus 1e-300 MPa", "parameters.young_modulus='1e-300 MPa'", [">= 1e-06 MPa"]),
    ("modulus 1e308", "parameters.young_modulus=1e308", ["<= 1e+06 MPa"]),
    ("spot_count 1e8", "ligand.spot_count=100000000", ["ligand.spot_count", "[1, 10000]"]),
    ("rim_size 1e-4 um", "mesh.rim_size='1e-4 um'", ["mesh.rim_size"]),
    ("cell_size 1e-3 um", "mesh.cell_size='1e-3 um'", ["mesh.cell_size", "limit"]),
    ("scene.name with a path", "scene.name='../../x'", ["scene.name", "plain name"]),
    ("noise beyond the species range", "initial.noise=1e6", ["initial.noise"]),
    ("xi + zeta > 1", "initial.xi=0.995", ["initial.xi + initial.zeta"]),
    ("infinite end time", "time.end=inf", ["time.end", "finite"]),
    ("negative seed", "ligand.seed=-1", ["ligand.seed"]),
    ("a string for an integer", "solver.max_sweeps='many'", ["solver.max_sweeps", "integer"]),
]:
    probe("run", _name, "exit 2, one line")(_bad_set(_set, *_words))


@probe("run", "outer pressure without a rest state", "exit 2, one line")
def _(box):
    return run_refusal(box, ["run", box.scene(TINY_FULL), "--output", box.path / "run", "--set",
                             "parameters.outer_pressure='10 MPa'"], 2, "parameters.outer_pressure", "phi0")


@probe("run", "--set without =", "exit 2, one line")
def _(box):
    return run_refusal(box, ["run", box.scene(), "--set", "parameters.young_modulus"], 2, "expected section.key=value")


@probe("run", "snapshot time after the end", "exit 2, one line")
def _(box):
    return run_refusal(box, ["run", box.scene(), "--output", box.path / "r", "--set",
                             "output.snapshot_times=['5 s']"], 2, "output.snapshot_times")


@probe("run", "no such scene", "exit 2, one line")
def _(box):
    return run_refusal(box, ["run", box.path / "nope.toml"], 2, "no such scene")


@probe("run", "empty scene file", "exit 2, one line")
def _(box):
    return run_refusal(box, ["run", box.scene("")], 2, "empty")


@probe("run", "not UTF-8", "exit 2, one line")
def _(box):
    p = box.path / "latin.toml"
    p.write_bytes(TINY.replace("tiny", "t\xe9").encode("latin-1"))
    return run_refusal(box, ["run", p], 2, "not UTF-8")


@probe("run", "not TOML", "exit 2, one line")
def _(box):
    return run_refusal(box, ["run", box.scene("[scene\nname=")], 2, "not valid TOML")


@probe("run", "UTF-8 byte-order mark", "runs (exit 0)")
def _(box):
    p = box.path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + TINY.encode())
    code, lines = cli("run", p, "--output", box.path / "run")
    return f"exit {code}", code == 0


def _pattern(box, values, name="pattern.npy"):
    np.save(box.path / name, values)
    return box.scene(TINY.replace('model = "species"', f'model = "species"\n[ligand]\npattern = "file"\n'
                                                      f'pattern_file = "{name}"'))


@probe("run", "pattern file missing", "exit 2, one line")
def _(box):
    scene = _pattern(box, np.ones(N_CELLS))
    (box.path / "pattern.npy").unlink()
    return run_refusal(box, ["run", scene, "--output", box.path / "run"], 2, "no such file")


@probe("run", "pattern file all zero", "exit 2, one line")
def _(box):
    return run_refusal(box, ["run", _pattern(box, np.zeros(N_CELLS)), "--output", box.path / "run"], 2, "zero")


@probe("run", "pattern file negative", "exit 2, one line")
def _(box):
    return run_refusal(box, ["run", _pattern(box, -np.ones(N_CELLS)), "--output", box.path / "run"], 2, ">= 0")


@probe("run", "pattern file not .npy", "exit 2, one line")
def _(box):
    scene = _pattern(box, np.ones(N_CELLS))
    (box.path / "pattern.npy").write_text("1,2,3")
    return run_refusal(box, ["run", scene, "--output", box.path / "run"], 2, "not a readable .npy")


@probe("run", "pattern file of the wrong length", "exit 2, nothing left")
def _(box):
    return run_refusal(box, ["run", _pattern(box, np.ones(7)), "--output", box.path / "run"], 2, "7 values")


@probe("run", "pattern of 1e308 everywhere", "a uniform source (alpha finite, > 0)")
def _(box):
    scene = fr.load_scene(_pattern(box, np.full(N_CELLS, 1e308)))
    sim = fr.Simulation(scene)
    sim.initialise()
    a = sim.fields()["alpha"]
    return f"alpha in [{a.min():.3g}, {a.max():.3g}]", bool(np.all(np.isfinite(a)) and np.ptp(a) == 0)


@probe("run", "relative pattern file, run from elsewhere", "exit 0, file beside the scene")
def _(box):
    scenes = box.path / "scenes"
    scenes.mkdir()
    np.save(scenes / "pattern.npy", np.linspace(1, 2, N_CELLS))
    scene = scenes / "p.toml"
    scene.write_text(TINY.replace('model = "species"', 'model = "species"\n[ligand]\npattern = "file"\n'
                                                       'pattern_file = "pattern.npy"'))
    code, lines = cli("run", scene, "--output", box.path / "run", cwd=box.path)
    return f"exit {code}", code == 0


@probe("run", "output is a file", "exit 2, one line")
def _(box):
    (box.path / "f").write_text("x")
    return run_refusal(box, ["run", box.scene(), "--output", box.path / "f"], 2, "not a folder")


@probe("run", "output under a file", "exit 2, one line")
def _(box):
    (box.path / "f").write_text("x")
    return run_refusal(box, ["run", box.scene(), "--output", box.path / "f" / "a"], 2, "cannot")


@probe("run", "a folder with results, no --overwrite", "exit 2, unchanged")
def _(box):
    scene, folder = finished(box)
    return run_refusal(box, ["run", scene, "--output", folder], 2, "--overwrite replaces it")


@probe("run", "--restart with --overwrite", "exit 2, unchanged")
def _(box):
    scene, folder = finished(box)
    return run_refusal(box, ["run", scene, "--output", folder, "--restart", "--overwrite"], 2, "choose one")


@probe("run", "a folder in use by another run", "exit 2, unchanged")
def _(box):
    folder = box.path / "run"
    folder.mkdir()
    with RunLock(folder):
        return run_refusal(box, ["run", box.scene(), "--output", folder], 2, "in use by another run")


@probe("run", "more memory than available", "exit 2, before meshing")
def _(box):
    old = mesh_module.available_memory
    mesh_module.available_memory = lambda: 1e4
    try:
        return run_refusal(box, ["run", box.scene(), "--output", box.path / "run"], 2, "GB", "available")
    finally:
        mesh_module.available_memory = old


@probe("run", "a run that stops", "exit 3, diagnosis")
def _(box):
    code, lines = cli("run", box.scene(), "--output", box.path / "run", *STOPS)
    prov = json.loads((box.path / "run" / "provenance.json").read_text())
    ok = code == 3 and prov["session"]["status"] == "stopped" and not any("Traceback" in ln for ln in lines)
    return f"exit {code}, status {prov['session']['status']}", ok


@probe("run", "a run that stops, stderr closed", "exit 3")
def _(box):
    code = ("import sys, os; os.close(2); from fipy_rafts.cli import main; "
            f"sys.exit(main(['-q', 'run', {str(box.scene())!r}, '--output', {str(box.path / 'run')!r}, "
            + ", ".join(repr(a) for a in STOPS) + "]))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    return f"exit {proc.returncode}", proc.returncode == 3


def _cache_probe(damage):
    def fn(box):
        old = os.environ.get("FIPY_RAFTS_CACHE")
        os.environ["FIPY_RAFTS_CACHE"] = str(box.path / "cache")
        try:
            spec = fr.MeshSpec(cell_size=1.0, radius=5.0)
            good = fr.build_mesh(spec)
            (f,) = (box.path / "cache").glob("*.npz")
            v, t = good.vertices.copy(), good.triangles.copy()
            if damage == "half":
                np.savez(f, vertices=v, triangles=t[: len(t) // 2])
            elif damage == "stretched":
                v[:, 0] *= 2
                np.savez(f, vertices=v, triangles=t)
            again = fr.build_mesh(spec)
            return f"area {again.area:.4g} um^2", abs(again.area - good.area) < 1e-9
        finally:
            os.environ["FIPY_RAFTS_CACHE"] = old or ""
    return fn


probe("run", "mesh cache with half the triangles", "meshed again (78.04 um^2)")(_cache_probe("half"))
probe("run", "mesh cache stretched in x", "meshed again (78.04 um^2)")(_cache_probe("stretched"))


@probe("run", "mesh cache folder is a file", "warning, meshes in memory")
def _(box):
    old = os.environ.get("FIPY_RAFTS_CACHE")
    (box.path / "blocker").write_text("x")
    os.environ["FIPY_RAFTS_CACHE"] = str(box.path / "blocker")
    try:
        code, lines = cli("run", box.scene(), "--output", box.path / "run")
    finally:
        os.environ["FIPY_RAFTS_CACHE"] = old or ""
    return f"exit {code}", code == 0 and any("cannot be written" in ln for ln in lines)


# ------------------------------------------------------------------ restart
@probe("restart", "changed physics", "exit 2, unchanged")
def _(box):
    scene, folder = finished(box)
    return run_refusal(box, ["run", scene, "--output", folder, "--restart", "--set",
                             "parameters.young_modulus='7 MPa'"], 2, "restart refused", "young_modulus")


@probe("restart", "no checkpoint", "exit 2, nothing created")
def _(box):
    return run_refusal(box, ["run", box.scene(), "--output", box.path / "new", "--restart"], 2, "no checkpoint")


@probe("restart", "well-mixed scene", "exit 2")
def _(box):
    return run_refusal(box, ["run", box.scene(TINY.replace('"species"', '"well-mixed"')), "--output",
                             box.path / "r", "--restart"], 2, "well-mixed")


def _restart_damage(damage, *words):
    def fn(box):
        scene, folder = finished(box)
        ck, csv = folder / "checkpoint.npz", folder / "timeseries.csv"
        lines = csv.read_text().splitlines(keepends=True)
        if damage == "torn":
            ck.write_bytes(ck.read_bytes()[:300])
        elif damage == "xi7":
            rewrite_checkpoint(ck, lambda s: s.update(species_xi=np.full_like(s["species_xi"], 7.0)))
        elif damage == "float32":
            rewrite_checkpoint(ck, lambda s: s.update(species_xi=s["species_xi"].astype(np.float32)))
        elif damage == "nan":
            rewrite_checkpoint(ck, lambda s: s.update(species_zeta=s["species_zeta"] * np.nan))
        elif damage == "size":
            rewrite_checkpoint(ck, lambda s: s.update(species_xi=s["species_xi"][:-1]))
        elif damage == "in place":
            with np.load(ck) as data:
                arrays = {k: data[k] for k in data.files}
            arrays["state_species_xi"] = arrays["state_species_xi"] + 1e-3
            with open(ck, "wb") as fh:
                np.savez(fh, **arrays)
        elif damage == "row removed":
            csv.write_text("".join(lines[:2] + lines[3:]))
        elif damage == "garbage row":
            csv.write_text("".join(lines[:2] + ["garbage\n"] + lines[3:]))
        elif damage == "csv deleted":
            csv.unlink()
        elif damage == "header":
            csv.write_text(lines[0].replace("xi_mean", "xi_avg") + "".join(lines[1:]))
        return run_refusal(box, ["run", scene, "--output", folder, "--restart", "--set", "time.end='3 s'"], 2,
                           *words, folder=folder)
    return fn


for _name, _damage, _words in [
    ("torn checkpoint", "torn", ["not a readable"]),
    ("checkpoint with xi = 7", "xi7", ["species_xi", "species range"]),
    ("float32 copy of the checkpoint", "float32", ["float64"]),
    ("non-finite checkpoint", "nan", ["non-finite"]),
    ("checkpoint of another mesh size", "size", ["species_xi", "cells"]),
    ("checkpoint fields edited in place", "in place", ["digest"]),
    ("a time-series row removed", "row removed", ["timeseries.csv", "does not follow"]),
    ("a garbage time-series row", "garbage row", ["timeseries.csv", "checkpoint is at"]),
    ("time series deleted", "csv deleted", ["timeseries.csv", "missing"]),
    ("time-series header changed", "header", ["timeseries.csv", "header"]),
]:
    probe("restart", _name, "exit 2, unchanged")(_restart_damage(_damage, *_words))


@probe("restart", "pattern file replaced", "exit 2, unchanged")
def _(box):
    scene = _pattern(box, np.linspace(1, 2, N_CELLS))
    folder = box.path / "run"
    assert cli("run", scene, "--output", folder)[0] == 0
    np.save(box.path / "pattern.npy", np.linspace(2, 1, N_CELLS))
    return run_refusal(box, ["run", scene, "--output", folder, "--restart", "--set", "time.end='3 s'"], 2,
                       "pattern_file_sha256", folder=folder)


@probe("restart", "only the description changed", "exit 0")
def _(box):
    scene, folder = finished(box)
    code, lines = cli("run", scene, "--output", folder, "--restart", "--set", "time.end='3 s'",
                      "--set", "scene.description='another text'")
    return f"exit {code}", code == 0


@probe("restart", "from the run's own scene.toml (100 Pa*s)", "bit-identical to an uninterrupted run")
def _(box):
    scene = box.scene(TINY_FULL)
    ref, run = box.path / "ref", box.path / "run"
    assert cli("run", scene, "--output", ref, "--set", "time.end='3 s'")[0] == 0
    assert cli("run", scene, "--output", run)[0] == 0
    code, lines = cli("run", run / "scene.toml", "--output", run, "--restart", "--set", "time.end='3 s'")

    def rows(folder):
        text = (folder / "timeseries.csv").read_text().splitlines()
        keep = [i for i, c in enumerate(text[0].split(",")) if c != "wall_time"]
        return [[ln.split(",")[i] for i in keep] for ln in text]

    same = code == 0 and rows(ref) == rows(run)
    return f"exit {code}, rows {'identical' if same else 'DIFFER'}", same


@probe("restart", "a value differing beyond 12 digits", "exit 2, unchanged")
def _(box):
    scene, folder = finished(box, TINY_FULL)
    return run_refusal(box, ["run", scene, "--output", folder, "--restart", "--set", "time.end='3 s'",
                             "--set", "viscosity.eta0='0.0001 MPa*s'"], 2, "restart refused", "eta0",
                       folder=folder)


@probe("restart", "a snapshot time before the checkpoint", "exit 0, warning")
def _(box):
    scene, folder = finished(box)
    code, lines = cli("run", scene, "--output", folder, "--restart", "--set", "time.end='3 s'",
                      "--set", "output.snapshot_times=['1 s']")
    return f"exit {code}", code == 0 and any("before the checkpoint" in ln for ln in lines)


# ------------------------------------------------------------------ sweep
@probe("sweep", "a second sweep into the folder", "exit 2, nothing written")
def _(box):
    study = box.study()
    out = box.path / "out"
    out.mkdir()
    with RunLock(out, what="sweep"):
        return run_refusal(box, ["sweep", study, "--workers", "0", "--output", out], 2, "in use by another sweep")


@probe("sweep", "output is a file", "exit 2")
def _(box):
    (box.path / "f").write_text("x")
    return run_refusal(box, ["sweep", box.study(), "--workers", "0", "--output", box.path / "f"], 2, "not a folder")


@probe("sweep", "output under a file", "exit 2, no folder created")
def _(box):
    (box.path / "f").write_text("x")
    return run_refusal(box, ["sweep", box.study(), "--workers", "0", "--output", box.path / "f" / "a" / "b"], 2,
                       "cannot create")


@probe("sweep", "scheduler address that does not parse", "exit 2, nothing written")
def _(box):
    return run_refusal(box, ["sweep", box.study(), "--scheduler", "nonsense", "--output", box.path / "o"], 2,
                       "not a dask scheduler address")


@probe("sweep", "scheduler that does not answer", "exit 2, nothing written")
def _(box):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    old, sweep.SCHEDULER_TIMEOUT = sweep.SCHEDULER_TIMEOUT, 1.0
    try:
        return run_refusal(box, ["sweep", box.study(), "--scheduler", f"tcp://127.0.0.1:{port}", "--output",
                                 box.path / "o"], 2, "no dask scheduler answered")
    finally:
        sweep.SCHEDULER_TIMEOUT = old


@probe("sweep", "--workers -1", "exit 2")
def _(box):
    return run_refusal(box, ["sweep", box.study(), "--workers", "-1"], 2, "--workers -1")


@probe("sweep", "no such study", "exit 2")
def _(box):
    return run_refusal(box, ["sweep", box.path / "none.toml"], 2, "no such study")


@probe("sweep", "unknown table", "exit 2")
def _(box):
    return run_refusal(box, ["sweep", box.study("[grdi]\ninitial.xi = [0.1]\n")], 2, "unknown table")


@probe("sweep", "unknown figure.y observable", "exit 2")
def _(box):
    return run_refusal(box, ["sweep", box.study("[grid]\ninitial.xi = [0.1]\n[figure]\ny = ['max_pih']\n")], 2,
                       "figure.y", "max_phi")


@probe("sweep", "unknown figure.x observable", "exit 2")
def _(box):
    return run_refusal(box, ["sweep", box.study("[grid]\ninitial.xi = [0.1]\n[figure]\nx = 'max_pih'\n")], 2,
                       "figure.x")


@probe("sweep", "a grid value too long for a run name", "exit 2, blames the values")
def _(box):
    return run_refusal(box, ["sweep", box.study("[grid]\nscene.description = ['" + "x" * 150 + "']\n")], 2,
                       "use shorter values")


@probe("sweep", "an invalid grid value", "exit 2, names the run")
def _(box):
    return run_refusal(box, ["sweep", box.study("[grid]\ninitial.xi = [0.1, 7]\n")], 2, "run", "initial.xi")


@probe("sweep", "study file with a byte-order mark", "exit 0")
def _(box):
    p = box.study()
    p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    code, lines = cli("sweep", p, "--workers", "0", "--output", box.path / "o")
    return f"exit {code}", code == 0


@probe("sweep", "pattern file replaced between sweeps", "the run runs again")
def _(box):
    _pattern(box, np.linspace(1, 2, N_CELLS))
    study = box.study()
    out = box.path / "o"
    first = sweep.run_study(fr_study(study), out, workers=0, figure=False)
    np.save(box.path / "pattern.npy", np.linspace(1, 3, N_CELLS))
    second = sweep.run_study(fr_study(study), out, workers=0, figure=False)
    ok = (first.count("completed") == second.count("completed") == 1 and not second.records[0].resumed
          and first.records[0].run.label != second.records[0].run.label)
    return f"second: {second.records[0].status}, resumed {second.records[0].resumed}", ok


def fr_study(path):
    from fipy_rafts.study import load_study
    return load_study(path)


@probe("sweep", "worker lost after its run completed", "summary says completed")
def _(box):
    study = box.study()
    real = sweep.execute_run

    def lost(scene, folder, restart=False):
        real(scene, folder, restart)
        return {"status": "failed", "wall_time_s": float("nan"), "summary": {}, "diagnosis": "worker lost",
                "environment": {}}

    sweep.execute_run = lost
    try:
        result = sweep.run_study(fr_study(study), box.path / "o", workers=0, figure=False)
    finally:
        sweep.execute_run = real
    rows = sweep.read_summary(box.path / "o" / "summary.csv")
    return f"summary: {rows[0]['status']}", rows[0]["status"] == "completed" and result.count("completed") == 1


@probe("sweep", "a run that stops", "exit 3, others recorded")
def _(box):
    study = box.study("[grid]\nsolver.species_min = [0.09999, -0.5]\n[set]\ninitial.zeta = 0.1\n")
    code, lines = cli("sweep", study, "--workers", "0", "--output", box.path / "o")
    rows = sweep.read_summary(box.path / "o" / "summary.csv")
    ok = code == 3 and sorted(r["status"] for r in rows) == ["completed", "stopped"]
    return f"exit {code}, {[r['status'] for r in rows]}", ok


# ------------------------------------------------------------------ compare
def _compare(box, *args):
    return ["compare", box.scene(), "--ladder", "1:1", "--output", box.path / "cmp", *args]


STAGGERED = ["--solvers", "staggered", "--reference", "staggered"]


@probe("compare", "species scene on the monolithic solver", "exit 2 before any run")
def _(box):
    t0 = time.perf_counter()
    got, ok = run_refusal(box, _compare(box), 2, "'species'")
    return got + f" ({time.perf_counter() - t0:.1f} s)", ok


@probe("compare", "well-mixed scene", "exit 2 before any run")
def _(box):
    box.scene(TINY.replace('"species"', '"well-mixed"'))
    return run_refusal(box, ["compare", box.path / "tiny.toml", "--output", box.path / "c"], 2, "well-mixed")


@probe("compare", "output is a file", "exit 2 before any run")
def _(box):
    (box.path / "f").write_text("x")
    args = _compare(box, *STAGGERED)
    args[args.index(box.path / "cmp")] = box.path / "f"
    return run_refusal(box, args, 2, "not a folder")


@probe("compare", "a rung over the cell limit", "exit 2 before any run")
def _(box):
    args = _compare(box, *STAGGERED)
    args[args.index("1:1")] = "0.001:1"
    return run_refusal(box, args, 2, "--ladder 0.001:1", "limit")


@probe("compare", "a ladder that does not parse", "exit 2")
def _(box):
    args = _compare(box, *STAGGERED)
    args[args.index("1:1")] = "2:x"
    return run_refusal(box, args, 2, "--ladder 2:x")


@probe("compare", "reference not among the solvers", "exit 2")
def _(box):
    return run_refusal(box, _compare(box, "--solvers", "staggered"), 2, "--reference monolithic")


@probe("compare", "every run stopped", "exit 3, one line")
def _(box):
    code, lines = cli(*_compare(box, *STAGGERED, *STOPS))
    return refused(code, lines, 3, "every run of the comparison stopped")


@probe("compare", "ensemble of one seed", "exit 2")
def _(box):
    return run_refusal(box, _compare(box, *STAGGERED, "--ensemble", "1"), 2, "at least 2 seeds")


# ------------------------------------------------------------------ Python API
@probe("api", "run_scene(path)", "runs")
def _(box):
    s = fr.run_scene(box.scene(), box.path / "run")
    return f"steps {s['steps']}", s["steps"] == 2


@probe("api", "numpy integers and floats in a scene dict", "accepted as numbers")
def _(box):
    s = fr.scene_from_dict({"ligand": {"seed": np.int64(3)}, "initial": {"xi": np.float32(0.25)}})
    return f"seed {s.ligand.seed!r}, xi {s.initial.xi!r}", s.ligand.seed == 3 and s.initial.xi == 0.25


@probe("api", "overrides as one string", "one override")
def _(box):
    s = fr.load_scene(box.scene(), "parameters.young_modulus='7 MPa'")
    return f"E = {s.parameters.young_modulus:g} MPa", s.parameters.young_modulus == 7.0


@probe("api", "Simulation.step() before initialise()", "SimulationStateError")
def _(box):
    return raises(lambda: fr.Simulation(fr.load_scene(box.scene())).step(), fr.SimulationStateError, "initialise")


@probe("api", "Simulation.step() after done", "SimulationStateError")
def _(box):
    sim = fr.Simulation(fr.load_scene(box.scene()))
    sim.initialise()
    sim.evolve()
    return raises(sim.step, fr.SimulationStateError, "done")


@probe("api", "MechanicsSolver(shear_modulus=-1)", "ValueError")
def _(box):
    mesh = fr.build_mesh(fr.MeshSpec(cell_size=1.5, radius=3.0))
    return raises(lambda: fr.MechanicsSolver(mesh, shear_modulus=-1), ValueError, "shear_modulus")


@probe("api", "errors in __all__", "RunFolderError, RunStopped, ...")
def _(box):
    names = ("RunFolderError", "RunStopped", "SceneError", "SimulationStateError", "TimeSeriesError")
    missing = [n for n in names if n not in fr.__all__ or not isinstance(getattr(fr, n, None), type)]
    return f"missing {missing}", not missing


@probe("api", "read_timeseries of a PNG", "TimeSeriesError")
def _(box):
    (box.path / "x.png").write_bytes(b"\x89PNG\r\n\x1a\n\x00")
    return raises(lambda: read_timeseries(box.path / "x.png"), fr.TimeSeriesError, "x.png")


@probe("api", "read_timeseries of a scene file", "TimeSeriesError")
def _(box):
    return raises(lambda: read_timeseries(box.scene()), fr.TimeSeriesError, "not a time series")


@probe("api", "provenance.json of a stopped run", "strict JSON")
def _(box):
    cli("run", box.scene(), "--output", box.path / "run", *STOPS)
    text = (box.path / "run" / "provenance.json").read_text()
    try:
        json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
    except ValueError as exc:
        return f"not strict: {exc}", False
    return "strict", True


@probe("api", "load_scene of a missing file", "SceneError")
def _(box):
    return raises(lambda: fr.load_scene(box.path / "none.toml"), fr.SceneError, "no such scene file")


@probe("api", "scene_from_dict with an unknown section", "SceneError")
def _(box):
    return raises(lambda: fr.scene_from_dict({"mesh": {"cell_size": "1 um"}, "mehs": {}}), fr.SceneError,
                  "unknown section")


# ------------------------------------------------------------------ main
def main_probe(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-k", default="", help="only probes whose area or name contains this")
    args = ap.parse_args(argv)
    base = Path(tempfile.mkdtemp(prefix="probe_faults_"))
    os.environ["FIPY_RAFTS_CACHE"] = str(base / "mesh-cache")
    default_cache = os.environ["FIPY_RAFTS_CACHE"]
    rows = []
    selected = [p for p in PROBES if args.k in f"{p[0]} {p[1]}"]
    for i, (area, name, expected, fn) in enumerate(selected, 1):
        os.environ["FIPY_RAFTS_CACHE"] = default_cache
        box = Box(base, f"p{i:03d}")
        t0 = time.perf_counter()
        try:
            got, ok = fn(box)
        except BaseException as exc:  # noqa: BLE001 - a probe that raises is a failed probe
            got, ok = f"probe raised {type(exc).__name__}: {str(exc)[:90]}", False
        rows.append((area, name, expected, got, ok, time.perf_counter() - t0))
        print(f"{i:3d} {'ok ' if ok else 'BAD'} {area:8s} {name} ({time.perf_counter() - t0:.1f} s)",
              file=sys.stderr, flush=True)
    w = max(len(r[1]) for r in rows)
    e = max(len(r[2]) for r in rows)
    print(f"{'area':8s} {'probe':{w}s} {'expected':{e}s} ok   got")
    for area, name, expected, got, ok, _ in rows:
        print(f"{area:8s} {name:{w}s} {expected:{e}s} {'ok ' if ok else 'BAD'}  {got}")
    bad = sum(not r[4] for r in rows)
    print(f"\n{len(rows)} probes, {len(rows) - bad} ok, {bad} not ok" + (f" (files in {base})" if bad else ""))
    if not bad:
        shutil.rmtree(base, ignore_errors=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main_probe())
