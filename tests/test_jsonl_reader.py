"""companion.logs.read_jsonl, the one JSONL reader (replay, companion_log, sim.fleet.runs)."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.analysis.companion_log import trajectory_from_ticks
from companion.logs import JsonlError, read_jsonl
from sim.fleet.runs import read_jsonl as sim_read_jsonl


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_a_rotation_set_is_read_oldest_first(tmp_path: Path) -> None:
    _write(tmp_path / "ticks.2.jsonl", '{"n": 1}\n')
    _write(tmp_path / "ticks.1.jsonl", '{"n": 2}\n')
    path = _write(tmp_path / "ticks.jsonl", '{"n": 3}\n{"n": 4}')
    assert [r["n"] for r in read_jsonl(path)] == [1, 2, 3, 4]
    assert [r["n"] for r in read_jsonl(path, rotated=False)] == [3, 4]


def test_a_bad_line_raises_naming_the_file_and_line(tmp_path: Path) -> None:
    path = _write(tmp_path / "ticks.jsonl", '{"n": 1}\n{"n": 2, "to\n{"n": 3}\n')
    with pytest.raises(JsonlError, match=r"ticks\.jsonl: line 2: not JSON"):
        list(read_jsonl(path))
    with pytest.raises(ValueError, match="line 2: not JSON"):  # what companion plot catches
        trajectory_from_ticks(path)


def test_skip_bad_skips_blank_and_torn_lines_anywhere(tmp_path: Path) -> None:
    path = _write(tmp_path / "events.jsonl", '{"n": 1}\n\n{"n": 2, "to\n{"n": 3}\n{"n"')
    assert [r["n"] for r in read_jsonl(path, skip_bad=True)] == [1, 3]
    assert [r["n"] for r in sim_read_jsonl(path)] == [1, 3]


def test_no_file_at_all_fails_to_open(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        list(read_jsonl(tmp_path / "ticks.jsonl"))
