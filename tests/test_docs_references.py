"""Every reference to the project's documentation points into the repository: a ``docs/x.md``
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
    assert DOC_PATH.findall("see docs/nowhere.md") == ["nowhere.md"]
