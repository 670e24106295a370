"""Provenance of a run: package versions, the git commit and the hash of the resolved scene."""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import re
import subprocess
import tomllib
from pathlib import Path
from typing import Iterable, Mapping

log = logging.getLogger(__name__)

__all__ = ["DEPENDENCIES", "package_versions", "git_commit", "scene_hash", "scene_differences", "exact_differences",
           "now"]

#: distributions whose versions go into provenance.json
DEPENDENCIES = ("fipy_rafts", "fipy", "gmsh", "numpy", "scipy", "matplotlib", "pint", "meshio",
                "scikit-fem")


def package_versions(names: Iterable[str] = DEPENDENCIES) -> dict:
    """Installed versions of distributions (``None`` when not installed)."""
    from importlib import metadata

    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_commit(folder=None) -> dict:
    """Commit of the git checkout holding ``folder`` (default: this package).

    Returns ``{"commit": sha or None, "dirty": bool or None}``; any failure
    (no git, not a repository, time-out) gives ``None`` values.
    """
    folder = Path(folder) if folder is not None else Path(__file__).resolve().parent

    def run(*args):
        return subprocess.run(["git", *args], cwd=folder, capture_output=True, text=True, timeout=10,
                              check=True).stdout.strip()

    try:
        commit = run("rev-parse", "HEAD")
        dirty = bool(run("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": dirty}


def now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _flatten(d: Mapping, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


#: a quantity of a resolved scene: a number and its unit ("5 MPa", "9.999999999999999e-05 MPa*s")
_QUANTITY = re.compile(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s+(\S.*)")


#: free-text keys of a scene (never quantities)
_TEXT_KEYS = ("scene.name", "scene.description", "output.directory", "ligand.pattern_file")


def _hash_form(value):
    """A quantity whose number has more than 12 significant digits, at 12, as resolved scenes wrote it
    before they stored exact values (units.exact_number): the hash of every scene stays what it was."""
    if isinstance(value, list):
        return [_hash_form(v) for v in value]
    if isinstance(value, str):
        m = _QUANTITY.fullmatch(value)
        if m:
            digits = m.group(1).lstrip("+-").split("e")[0].split("E")[0].replace(".", "").lstrip("0")
            if len(digits) > 12:
                return f"{float(m.group(1)):.12g} {m.group(2)}"
    return value


def _canonical_scene(scene_toml_text: str, ignore: Iterable[str] = (), exact: bool = False) -> dict:
    try:
        flat = _flatten(tomllib.loads(scene_toml_text))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"scene text is not valid TOML ({exc})") from None
    if flat.get("scene.solver") == "staggered":
        # resolved scenes of earlier versions carry this retired key (scene.RETIRED_SOLVER_KEY): the same run
        del flat["scene.solver"]
    if flat.get("ligand.pattern_file_sha256"):
        # a pattern file counts by its content, not by where it lies
        flat.pop("ligand.pattern_file", None)
    for key in ignore:
        flat.pop(key, None)
    if not exact:
        flat = {k: (v if k in _TEXT_KEYS else _hash_form(v)) for k, v in flat.items()}
    return flat


def scene_hash(scene_toml_text: str, ignore: Iterable[str] = ()) -> str:
    """SHA-256 of the resolved scene's values (comments and layout do not count).

    The TOML is parsed and re-serialised as sorted JSON, so the comment line
    naming the source file and the key order do not change the hash.  Dotted
    keys in ``ignore`` (e.g. ``"time.end"`` to allow extending a run) are
    left out.  A ligand pattern file counts by its content digest
    (``ligand.pattern_file_sha256``), not its path.  Quantities count at 12
    significant digits, as resolved scenes stored them until they stored exact
    values, so every earlier hash stays valid; :func:`exact_differences` tells
    values apart beyond that.
    """
    flat = _canonical_scene(scene_toml_text, ignore)
    return hashlib.sha256(json.dumps(flat, sort_keys=True, default=str).encode()).hexdigest()


def scene_differences(old_text: str, new_text: str, ignore: Iterable[str], exact: bool = False) -> list[str]:
    try:
        a, b = _canonical_scene(old_text, ignore, exact), _canonical_scene(new_text, ignore, exact)
    except ValueError:
        return []
    diffs = []
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            diffs.append(f"{k}: {a.get(k, '(absent)')!r} -> {b.get(k, '(absent)')!r}")
    return diffs


def exact_differences(old_text: str, new_text: str, ignore: Iterable[str] = ()) -> list[str]:
    """Keys whose values differ beyond the 12 digits :func:`scene_hash` sees, where the old text tells
    (it stores the exact value: an old text that holds the 12-digit rounding of the new value is an earlier
    version's record of the same scene, and is not a difference)."""
    try:
        a, b = _canonical_scene(old_text, ignore, True), _canonical_scene(new_text, ignore, True)
    except ValueError:
        return []
    diffs = []
    for k in sorted(set(a) & set(b)):
        if a[k] != b[k] and _hash_form(a[k]) != _hash_form(b[k]):
            continue                  # a difference scene_hash sees already
        if a[k] != b[k] and a[k] != _hash_form(b[k]):
            diffs.append(f"{k}: {a[k]!r} -> {b[k]!r}")
    return diffs
