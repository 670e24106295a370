"""Every document a tracked file refers to exists in the repository.

Checked references:

* Markdown links in the repository's ``.md`` files (the target file, and the heading for a
  ``#fragment``);
* repository paths anywhere in source, scene and documentation text: ``runs/…``, ``tests/…``,
  ``geometry/…`` and ``fipy_rafts/…`` ending in a file extension or a ``/`` (folders);
* document names ``NAME.md`` anywhere, which must name a Markdown file of the repository.
"""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("fipy_rafts", "runs", "tests", "geometry")
SUFFIXES = {".py", ".md", ".toml", ".cfg", ".geo"}

LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
PATH = re.compile(r"(?<![\w./<-])((?:%s)/(?:[\w.-]+/)*(?:[\w.-]+\.(?:py|md|toml|geo|cfg)\b|(?=[\s`'\")\]:,;.]|$)))"
                  % "|".join(FOLDERS))
DOCUMENT = re.compile(r"(?<![\w.-])([\w-]+\.md)\b")


def tracked_files():
    """The repository's text files (this test file, whose examples are not references, left out)."""
    files = [ROOT / name for name in ("README.md", "setup.cfg", "Makefile", "pyproject.toml")]
    for folder in FOLDERS:
        files += [p for p in sorted((ROOT / folder).rglob("*")) if p.suffix in SUFFIXES and "__pycache__" not in p.parts]
    return [p for p in files if p.is_file() and p != Path(__file__).resolve()]


def markdown_prose(text: str) -> str:
    """Markdown without code: fenced blocks, indented (4+ spaces) lines and inline code spans."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)
    text = "\n".join(line for line in text.splitlines() if not line.startswith("    "))
    return re.sub(r"`[^`\n]*`", "", text)


def slug(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def headings(path: Path) -> set:
    return {slug(m.group(1)) for m in re.finditer(r"^#+ (.+)$", path.read_text(), flags=re.M)}


def broken_links():
    out = []
    for md in [p for p in tracked_files() if p.suffix == ".md"]:
        for target in LINK.findall(markdown_prose(md.read_text())):
            if re.match(r"[a-z]+:", target):
                continue
            name, _, fragment = target.partition("#")
            path = (md.parent / name).resolve() if name else md
            if not path.exists():
                out.append((md.relative_to(ROOT).as_posix(), target, "no such file"))
            elif fragment and path.suffix == ".md" and fragment not in headings(path):
                out.append((md.relative_to(ROOT).as_posix(), target, "no such heading"))
    return out


def missing_paths():
    out = []
    for f in tracked_files():
        for path in set(PATH.findall(f.read_text())):
            if not (ROOT / path).exists():
                out.append((f.relative_to(ROOT).as_posix(), path))
    return sorted(out)


def missing_documents():
    names = {p.name for p in tracked_files() if p.suffix == ".md"}
    out = set()
    for f in tracked_files():
        out |= {(f.relative_to(ROOT).as_posix(), name) for name in DOCUMENT.findall(f.read_text()) if name not in names}
    return out


def test_markdown_links_and_anchors_resolve():
    assert broken_links() == []


def test_repository_paths_in_text_exist():
    assert missing_paths() == []


def test_cited_documents_are_in_the_repository():
    missing = missing_documents()
    assert missing == set(), "cites a document that is not in the repository"


def test_the_checks_find_what_they_look_for(tmp_path):
    # the patterns on text that has each kind of reference
    text = "see `runs/demos/membrane.py`, tests/test_nothing.py and runs/paper/; NOTES.md §6; elsewhere/X.md."
    assert set(PATH.findall(text)) == {"runs/demos/membrane.py", "tests/test_nothing.py", "runs/paper/"}
    assert DOCUMENT.findall(text) == ["NOTES.md", "X.md"]
    assert LINK.findall(markdown_prose("[a](b) `[c](d)`\n\n    [e](f)\n```\n[g](h)\n```\n")) == ["b"]
    assert LINK.findall("a [guide](fipy_rafts/model_guide.md#6-units) and [web](https://x.org)") == [
        "fipy_rafts/model_guide.md#6-units", "https://x.org"]
    assert slug("6. Units, the two parameter sets and linear stability") == \
        "6-units-the-two-parameter-sets-and-linear-stability"
    # the guide's contents links point at its headings
    guide = ROOT / "fipy_rafts" / "model_guide.md"
    anchors = [t.partition("#")[2] for t in LINK.findall(guide.read_text()) if t.startswith("#")]
    assert len(anchors) == 12 and set(anchors) <= headings(guide)
