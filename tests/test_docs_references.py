"""Every reference to the project's documentation points into the repository: a ``docs/<name>.md``
path names a file that exists, and the short forms the code uses (``guidance.md 3.2``,
``mavlink-notes 1.7``, ``architecture: Time contract``) name a section that file has."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCANNED = ("companion", "sim", "tests", "scripts", "configs", "docs")
SUFFIXES = {".py", ".md", ".yaml", ".service", ".toml"}

DOC_PATH = re.compile(r"docs/([A-Za-z0-9_-]+\.md)")
SHORT_FORM = re.compile(r"(guidance\.md|mavlink-notes)(?:\.md)?,? (?:sections? )?(\d+(?:\.\d+)*)")
ARCHITECTURE = re.compile(r"architecture: ([A-Z][a-z]+(?: [a-z]+)*)")


def _files() -> list[Path]:
    found = [ROOT / "README.md"]
    for top in SCANNED:
        found += [p for p in (ROOT / top).rglob("*") if p.suffix in SUFFIXES and p.is_file()]
    return [p for p in found if p.name != Path(__file__).name]


def _headings(doc: str) -> list[str]:
    path = ROOT / "docs" / doc
    if not path.exists():
        return []  # (its references are then reported as missing)
    text = path.read_text(encoding="utf-8")
    return [line.lstrip("#").strip() for line in text.splitlines() if line.startswith("#")]


def _section_exists(headings: list[str], number: str) -> bool:
    # "1" or "1.4" or "3.3.3": a heading numbered so, or one of its subsections
    return any(re.match(rf"{re.escape(number)}(\.|\s|$)", h) for h in headings)


def test_every_docs_reference_names_an_existing_file_and_section() -> None:
    missing: list[str] = []
    for path in _files():
        text = path.read_text(encoding="utf-8", errors="replace")
        where = path.relative_to(ROOT)
        for name in DOC_PATH.findall(text):
            if not (ROOT / "docs" / name).exists():
                missing.append(f"{where}: docs/{name}")
        for doc, number in SHORT_FORM.findall(text):
            if not _section_exists(_headings(f"{doc.removesuffix('.md')}.md"), number):
                missing.append(f"{where}: {doc} {number}")
        for heading in ARCHITECTURE.findall(text):
            if not any(heading in h for h in _headings("architecture.md")):
                missing.append(f"{where}: architecture: {heading}")
    assert missing == [], missing


def test_the_check_finds_a_reference_that_is_not_there() -> None:
    assert not _section_exists(_headings("guidance.md"), "9.9")
    assert _section_exists(_headings("guidance.md"), "3.3.3")
    missing = "nowhere" + ".md"  # (built, so this line is not itself a reference)
    assert DOC_PATH.findall(f"see docs/{missing}") == [missing]


SOURCE_PATH = re.compile(
    r"(?<![\w./-])((?:companion|sim|tests|scripts|configs|docs)/[A-Za-z0-9_./-]*[A-Za-z0-9_])")
README_SECTION = re.compile(r"README: ([A-Z][a-z]+(?: [a-z]+)*)")
OUTSIDE = re.compile(r"\.\./shared|reference/paper\.txt")
NOT_REPOSITORY_PATHS = frozenset({
    "configs/bad.yaml",  # an example of a user's wrong file name in an error message
    "companion/ticks.jsonl",  # a path inside a run's output folder, not in the repository
})


def _source_path_exists(path: str) -> bool:
    return (ROOT / path).exists() or (ROOT / f"{path}.py").exists() or any(
        ROOT.glob(f"{path}*"))  # a prefix such as tests/test_fuzz_ names a family of files


def test_every_source_path_and_readme_section_named_exists() -> None:
    """A file path of the repository named in code, docs or README exists (after a move, the
    old name is stale); a "README: Heading" names a README heading; nothing points outside."""
    readme = _readme_headings()
    missing: list[str] = []
    for path in _files():
        text = path.read_text(encoding="utf-8", errors="replace")
        where = path.relative_to(ROOT)
        for found in SOURCE_PATH.findall(text):
            name = found.rstrip(".")
            if name not in NOT_REPOSITORY_PATHS and not _source_path_exists(name):
                missing.append(f"{where}: {name}")
        for heading in README_SECTION.findall(text):
            if not any(heading in h for h in readme):
                missing.append(f"{where}: README: {heading}")
        missing += [f"{where}: {m}" for m in OUTSIDE.findall(text)]
    assert missing == [], missing


def _readme_headings() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return [line.lstrip("#").strip() for line in text.splitlines() if line.startswith("#")]


def test_the_source_path_check_finds_a_stale_path() -> None:
    assert SOURCE_PATH.findall("see sim/launcher.py and `companion/fleet/`") == [
        "sim/launcher.py", "companion/fleet"]
    assert not _source_path_exists("sim/nowhere.py")
    assert _source_path_exists("sim/cli.py")
