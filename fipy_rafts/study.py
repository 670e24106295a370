"""Study files: a base scene, the overrides that vary, and seeds, resolved into one scene per run.

A study is a TOML file with these tables::

    [study]
    name = "well-mixed-E"              # results go to <output.directory>/<name> by default
    description = "free text"
    base = "../well-mixed.toml"        # the base scene, relative to the study file
    seeds = [1, 2, 3]                  # optional: an ensemble, one run per seed and combination
    seed_keys = ["ligand.seed", "initial.noise_seed"]   # the integer scene keys a seed sets

    [set]                              # optional: fixed overrides of every run
    time.end = "1200 s"

    [grid]                             # optional: every combination of these values
    parameters.young_modulus = ["2 MPa", "5 MPa", "13 MPa"]

    [[cases]]                          # optional: a list of override sets
    label = "tough"                    # optional name of the case (run folders, summary)
    viscosity.eta0 = "1e9 Pa*s"

    [figure]                           # optional: the study figure
    x = "parameters.young_modulus"     # a study key, or a summary observable
    y = ["activation_time", "max_phi"] # summary observables, one panel each
    lines = ["viscosity.eta0"]         # study keys whose values make separate lines
    log_x = false                      # default: log when x spans more than a factor 100

Any scene key can be varied, with units as in a scene file (a bare number is
in the internal unit).  The runs are the product cases × grid × seeds
(a missing table contributes one empty factor).  Each run's scene is the base
scene with ``[set]``, then the case, then the grid values, then the seed
applied, validated like a scene file; its ``scene.name`` is the base scene's
name and the run label.  Every run is resolved when the study is loaded, so an
invalid value anywhere stops before anything runs, with one line
(:class:`fipy_rafts.scene.SceneError`) naming the study file, the run and the
key.

The *study keys* are the scene keys that vary (grid and case keys); the
summary reports each run's resolved value of every study key, in internal
units.
"""
from __future__ import annotations

import dataclasses
import difflib
import itertools
import logging
import math
import re
import tomllib
from pathlib import Path

from .output import scene_hash
from .scene import SECTIONS, Scene, SceneError, _parse_override, load_scene, scene_from_dict
from .units import INTERNAL

log = logging.getLogger(__name__)

__all__ = ["Study", "StudyRun", "FigureSpec", "load_study", "find_study", "key_unit", "scene_value",
           "default_output", "is_number",
           "DEFAULT_FIGURE_OBSERVABLES", "DEFAULT_SEED_KEYS"]

#: scene keys a seed sets unless the study names others
DEFAULT_SEED_KEYS = ("ligand.seed", "initial.noise_seed")
#: observables of the study figure unless the study names others (those the summary holds)
DEFAULT_FIGURE_OBSERVABLES = ("activation_time", "raft_lifespan", "max_phi", "peak_raft_viscosity_ratio")
#: length of the scene-hash prefix in run folder names
HASH_LENGTH = 10

_TABLES = ("study", "set", "grid", "cases", "figure")
_STUDY_KEYS = ("name", "description", "base", "seeds", "seed_keys")
_FIGURE_KEYS = ("x", "y", "lines", "log_x")


@dataclasses.dataclass(frozen=True)
class FigureSpec:
    """What the study figure shows: ``y`` observables against ``x``, one line per value of ``lines``."""
    x: str
    y: tuple[str, ...]
    lines: tuple[str, ...]
    log_x: bool | None = None


@dataclasses.dataclass(frozen=True)
class StudyRun:
    """One run of a study.

    Attributes
    ----------
    label : str
        The run folder name: the varied values, the seed and a scene-hash prefix.
    values : dict
        Resolved value of every study key (internal units), in study-key order.
    seed : int or None
    case : str
        The case label ("" without labelled cases).
    scene : Scene
    scene_sha256 : str
        :func:`fipy_rafts.output.scene_hash` of the resolved scene, as written in the run's provenance.
    """
    label: str
    values: dict
    seed: int | None
    case: str
    scene: Scene
    scene_sha256: str


@dataclasses.dataclass(frozen=True)
class Study:
    """A loaded study: every run resolved and validated."""
    name: str
    description: str
    path: Path
    base: Scene
    keys: tuple[str, ...]
    runs: tuple[StudyRun, ...]
    figure: FigureSpec
    text: str

    @property
    def has_cases(self) -> bool:
        return any(r.case for r in self.runs)

    @property
    def has_seeds(self) -> bool:
        return any(r.seed is not None for r in self.runs)


# ------------------------------------------------------------------ helpers
def _fields(section: str) -> dict:
    return {f.name: f for f in dataclasses.fields(SECTIONS[section])}


def _split_key(key: str, where: str) -> tuple[str, str]:
    """``section.key`` checked against the scene schema (did-you-mean hints)."""
    parts = key.split(".")
    if len(parts) != 2:
        raise SceneError(f"{where}: {key!r}: expected a scene key section.key (e.g. parameters.young_modulus)")
    sec, name = parts
    if sec not in SECTIONS:
        close = difflib.get_close_matches(sec, list(SECTIONS), n=1)
        hint = f" (did you mean {close[0]}.{name}?)" if close else ""
        raise SceneError(f"{where}: {key}: unknown section{hint}; sections are {', '.join(SECTIONS)}")
    fields = _fields(sec)
    if name not in fields:
        close = difflib.get_close_matches(name, list(fields), n=1)
        hint = f" (did you mean {sec}.{close[0]}?)" if close else ""
        raise SceneError(f"{where}: {key}: unknown key{hint}; keys of [{sec}] are {', '.join(fields)}")
    return sec, name


def key_unit(key: str) -> str:
    """Internal unit of a scene key ("" for dimensionless, strings, choices)."""
    sec, name = key.split(".")
    kind = _fields(sec)[name].metadata["kind"]
    return INTERNAL.get(kind.removeprefix("list:"), "").replace("**", "^")


def scene_value(scene: Scene, key: str):
    """The resolved value of ``section.key`` in ``scene`` (internal units)."""
    sec, name = key.split(".")
    return getattr(getattr(scene, sec), name)


def _flatten(table: dict, where: str) -> dict:
    """Dotted keys of a table whose entries are scene keys (``time.end = ...`` or ``[x.time] end = ...``)."""
    out = {}
    for k, v in table.items():
        if isinstance(v, dict):
            for kk, vv in v.items():
                if isinstance(vv, dict):
                    raise SceneError(f"{where}: {k}.{kk}: expected a scene key section.key, found a table")
                out[f"{k}.{kk}"] = vv
        else:
            out[k] = v
    for k in out:
        _split_key(k, where)
    return out


def _check_table_keys(table: dict, allowed: tuple, section: str, path: Path):
    for k in table:
        if k not in allowed:
            close = difflib.get_close_matches(k, allowed, n=1)
            hint = f" (did you mean {section}.{close[0]}?)" if close else ""
            raise SceneError(f"{path}: {section}.{k}: unknown key{hint}; keys of [{section}] are "
                             f"{', '.join(allowed)}")


def _slug(text) -> str:
    """A run-folder-safe rendering of a value as written in the study file ("100 Pa*s" -> "100Pas")."""
    s = re.sub(r"[^A-Za-z0-9.+-]", "", str(text).replace("/", "per"))
    return s or "x"


def _label(parts: list[tuple[str, object]], seed, case: str) -> str:
    items = [case] if case else []
    items += [f"{name}-{_slug(value)}" for name, value in parts]
    if seed is not None:
        items.append(f"seed{seed}")
    return "_".join(items) or "base"


def _short_names(keys) -> dict:
    """Last component of each key, or the full key where two keys share it."""
    last = [k.split(".")[1] for k in keys]
    return {k: (n if last.count(n) == 1 else k.replace(".", "-")) for k, n in zip(keys, last)}


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


# ------------------------------------------------------------------ loading
def _read_toml(path: Path) -> dict:
    if not path.is_file():
        raise SceneError(f"{path}: no such study file")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8").removeprefix("\ufeff"))
    except UnicodeDecodeError:
        raise SceneError(f"{path}: not UTF-8 text; save the study file as UTF-8") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: not valid TOML ({exc})") from None


def _study_table(data: dict, path: Path) -> dict:
    for k in data:
        if k not in _TABLES:
            close = difflib.get_close_matches(k, _TABLES, n=1)
            hint = f" (did you mean [{close[0]}]?)" if close else ""
            raise SceneError(f"{path}: [{k}]: unknown table{hint}; tables are {', '.join(_TABLES)}")
    study = data.get("study")
    if not isinstance(study, dict):
        raise SceneError(f"{path}: [study]: required table with name and base")
    _check_table_keys(study, _STUDY_KEYS, "study", path)
    for k in ("name", "base"):
        if not isinstance(study.get(k), str) or not study[k]:
            raise SceneError(f"{path}: study.{k}: required string")
    if not re.fullmatch(r"[A-Za-z0-9._+-]+", study["name"]):
        raise SceneError(f"{path}: study.name: use letters, digits and . _ + - only, got {study['name']!r}")
    return study


def _seeds(study: dict, path: Path):
    seeds = study.get("seeds", [])
    if not isinstance(seeds, list) or not all(_is_int(s) for s in seeds):
        raise SceneError(f"{path}: study.seeds: expected a list of integers, got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        raise SceneError(f"{path}: study.seeds: repeated seed in {seeds!r}")
    seed_keys = study.get("seed_keys", list(DEFAULT_SEED_KEYS))
    if not isinstance(seed_keys, list) or not seed_keys or not all(isinstance(k, str) for k in seed_keys):
        raise SceneError(f"{path}: study.seed_keys: expected a non-empty list of scene keys")
    for k in seed_keys:
        sec, name = _split_key(k, f"{path}: study.seed_keys")
        if _fields(sec)[name].metadata["kind"] != "int":
            raise SceneError(f"{path}: study.seed_keys: {k} is not an integer scene key")
    return seeds, tuple(seed_keys)


def _grid(data: dict, path: Path) -> dict:
    grid = data.get("grid", {})
    if not isinstance(grid, dict):
        raise SceneError(f"{path}: grid: expected a table [grid]")
    grid = _flatten(grid, f"{path}: grid")
    for k, values in grid.items():
        if not isinstance(values, list) or not values:
            raise SceneError(f"{path}: grid.{k}: expected a non-empty list of values, got {values!r}")
    return grid


def _cases(data: dict, path: Path) -> list[tuple[str, dict]]:
    cases = data.get("cases", [])
    if not isinstance(cases, list) or not all(isinstance(c, dict) for c in cases):
        raise SceneError(f"{path}: cases: expected an array of tables [[cases]]")
    out = []
    for i, case in enumerate(cases, 1):
        case = dict(case)
        label = case.pop("label", "")
        if not isinstance(label, str) or (label and not re.fullmatch(r"[A-Za-z0-9._+-]+", label)):
            raise SceneError(f"{path}: cases[{i}].label: use letters, digits and . _ + - only, got {label!r}")
        out.append((label, _flatten(case, f"{path}: cases[{i}]")))
    labels = [lb for lb, _ in out if lb]
    if len(set(labels)) != len(labels):
        raise SceneError(f"{path}: cases: repeated label")
    if labels and len(labels) != len(out):
        raise SceneError(f"{path}: cases: label every case or none")
    return out or [("", {})]


def _figure(data: dict, keys: tuple, path: Path) -> FigureSpec:
    fig = data.get("figure", {})
    if not isinstance(fig, dict):
        raise SceneError(f"{path}: figure: expected a table [figure]")
    _check_table_keys(fig, _FIGURE_KEYS, "figure", path)
    x = fig.get("x", keys[0] if keys else "seed")
    if not isinstance(x, str) or not x:
        raise SceneError(f"{path}: figure.x: expected a study key or an observable name, got {x!r}")
    if "." in x and x not in keys:
        raise SceneError(f"{path}: figure.x: {x} is not a study key (study keys: {', '.join(keys) or 'none'})")
    y = fig.get("y", list(DEFAULT_FIGURE_OBSERVABLES))
    if isinstance(y, str):
        y = [y]
    if not isinstance(y, list) or not y or not all(isinstance(v, str) and v for v in y):
        raise SceneError(f"{path}: figure.y: expected a list of observable names, got {y!r}")
    known = observable_names()
    for where, names in (("figure.x", [x] if "." not in x and x != "seed" else []), ("figure.y", y)):
        for name in names:
            if name not in known and "@" not in name:
                close = difflib.get_close_matches(name, sorted(known), n=1)
                hint = f" (did you mean {close[0]}?)" if close else ""
                raise SceneError(f"{path}: {where}: {name!r} is not a summary observable{hint}")
    lines = fig.get("lines", [k for k in keys if k != x])
    if not isinstance(lines, list) or not all(isinstance(k, str) and k in keys for k in lines):
        raise SceneError(f"{path}: figure.lines: expected a list of study keys ({', '.join(keys) or 'none'}), "
                         f"got {lines!r}")
    log_x = fig.get("log_x")
    if log_x is not None and not isinstance(log_x, bool):
        raise SceneError(f"{path}: figure.log_x: expected true or false, got {log_x!r}")
    return FigureSpec(x=x, y=tuple(y), lines=tuple(lines), log_x=log_x)


def observable_names() -> set:
    """The scalar observables a run's summary holds (:class:`~fipy_rafts.observables.TimeSeriesSummary`
    and the run's counts); pattern observables at a snapshot time are named ``<name>@<t>s``."""
    from .observables import TimeSeriesSummary
    names = {f.name for f in dataclasses.fields(TimeSeriesSummary)}
    names |= {"model", "cells", "steps", "rejected", "growth_limited_steps", "sweeps_per_step", "wall_time_s",
              "viscous_mechanics", "resumed"}
    return names


def _apply(data: dict, overrides: dict):
    for key, value in overrides.items():
        sec, name = key.split(".")
        data.setdefault(sec, {})[name] = value


def load_study(path, overrides=()) -> Study:
    """Read a study file and resolve every run into a validated :class:`Scene`.

    Parameters
    ----------
    path : path-like
    overrides : sequence of str
        ``section.key=value`` applied to every run after ``[set]`` and before
        the varied values (the CLI's ``--set``).

    Raises
    ------
    SceneError
        With one line naming the study file, the run and the key.
    """
    path = Path(path)
    if isinstance(overrides, str):
        overrides = [overrides]          # one override, not one per character
    data = _read_toml(path)
    text = path.read_text(encoding="utf-8")
    study = _study_table(data, path)
    seeds, seed_keys = _seeds(study, path)
    if not isinstance(data.get("set", {}), dict):
        raise SceneError(f"{path}: set: expected a table [set]")
    fixed = _flatten(data.get("set", {}), f"{path}: set")
    for text_override in overrides:
        sec, k, value = _parse_override(text_override)
        _split_key(f"{sec}.{k}", f"{path}: --set")
        fixed[f"{sec}.{k}"] = value
    grid = _grid(data, path)
    cases = _cases(data, path)
    keys = tuple(dict.fromkeys([k for _, c in cases for k in c] + list(grid)))
    for k in keys:
        if k in seed_keys and seeds:
            raise SceneError(f"{path}: {k}: varied by the study and set by study.seed_keys")
    figure = _figure(data, keys, path)

    base_path = (path.parent / study["base"]).resolve()
    try:
        base = load_scene(base_path)
    except SceneError as exc:
        raise SceneError(f"{path}: study.base: {exc}") from None
    base_data = base.to_dict(units=False)
    names = _short_names(keys)
    runs, seen, same_physics = [], {}, {}
    for (case, case_overrides), combo, seed in itertools.product(
            cases, itertools.product(*grid.values()), seeds or [None]):
        grid_overrides = dict(zip(grid, combo))
        varied = {**case_overrides, **grid_overrides}
        shown = [(names[k], v) for k, v in (grid_overrides.items() if case else varied.items())]
        label = _label(shown, seed, case)
        data_run = {sec: dict(table) for sec, table in base_data.items()}
        _apply(data_run, fixed)
        _apply(data_run, varied)
        if seed is not None:
            _apply(data_run, {k: seed for k in seed_keys})
        data_run["scene"]["name"] = f"{base.scene.name}-{label}"
        if len(data_run["scene"]["name"]) > 100:
            raise SceneError(f"{path}: run {label[:60]}...: its label, made from the study's values, makes a run "
                             f"name of {len(data_run['scene']['name'])} characters (at most 100 with the base "
                             f"scene's name {base.scene.name!r}); use shorter values or labelled [[cases]]")
        try:
            scene = scene_from_dict(data_run, source=str(base_path))
        except SceneError as exc:
            raise SceneError(f"{path}: run {label}: {exc}") from None
        digest = scene_hash(scene.to_toml())
        if digest in seen:
            raise SceneError(f"{path}: runs {seen[digest]} and {label} resolve to the same scene")
        seen[digest] = label
        # the same physics under another label ("4 MPa" and "4e6 Pa"): run once
        physics = scene_hash(scene.to_toml(), ignore=("scene.name", "scene.description"))
        if physics in same_physics:
            log.warning("%s: run %s resolves to the same scene as run %s; it runs once, as %s", path, label,
                        same_physics[physics], same_physics[physics])
            continue
        same_physics[physics] = label
        runs.append(StudyRun(label=f"{label}__{digest[:HASH_LENGTH]}",
                             values={k: scene_value(scene, k) for k in keys}, seed=seed, case=case,
                             scene=scene, scene_sha256=digest))
    return Study(name=study["name"], description=str(study.get("description", "")), path=path, base=base,
                 keys=keys, runs=tuple(runs), figure=figure, text=text)


def find_study(text: str, folders) -> Path:
    """A study file: ``text`` as a path, or ``<folder>/<text>.toml`` in the first folder that has it."""
    p = Path(text)
    if p.is_file():
        return p
    for folder in folders:
        cand = Path(folder) / f"{text}.toml"
        if cand.is_file():
            return cand
    names = sorted(q.stem for folder in folders if Path(folder).is_dir() for q in Path(folder).glob("*.toml"))
    raise SceneError(f"{text}: no such study file, and no study of that name (studies: {', '.join(names) or 'none'})")


def default_output(study: Study) -> Path:
    """``<output.directory of the base scene>/<study name>``."""
    return Path(study.base.output.directory) / study.name


def is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
