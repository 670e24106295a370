"""Provenance of a run: package versions, the git commit and the hash of the resolved scene."""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import subprocess
import tomllib
from pathlib import Path
from typing import Iterable, Mapping

log = logging.getLogger(__name__)

__all__ = ["DEPENDENCIES", "package_versions", "git_commit", "scene_hash", "scene_differences", "now"]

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


def _canonical_scene(scene_toml_text: str, ignore: Iterable[str] = ()) -> dict:
    try:
        flat = _flatten(tomllib.loads(scene_toml_text))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"scene text is not valid TOML ({exc})") from None
    if flat.get("scene.solver") == "staggered":
        # resolved scenes of earlier versions carry this retired key (scene.RETIRED_SOLVER_KEY): the same run
        del flat["scene.solver"]
    for key in ignore:
        flat.pop(key, None)
    return flat


def scene_hash(scene_toml_text: str, ignore: Iterable[str] = ()) -> str:
    """SHA-256 of the resolved scene's values (comments and layout do not count).

    The TOML is parsed and re-serialised as sorted JSON, so the comment line
    naming the source file and the key order do not change the hash.  Dotted
    keys in ``ignore`` (e.g. ``"time.end"`` to allow extending a run) are
    left out.
    """
    flat = _canonical_scene(scene_toml_text, ignore)
    return hashlib.sha256(json.dumps(flat, sort_keys=True, default=str).encode()).hexdigest()


def scene_differences(old_text: str, new_text: str, ignore: Iterable[str]) -> list[str]:
    try:
        a, b = _canonical_scene(old_text, ignore), _canonical_scene(new_text, ignore)
    except ValueError:
        return []
    diffs = []
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            diffs.append(f"{k}: {a.get(k, '(absent)')!r} -> {b.get(k, '(absent)')!r}")
    return diffs
