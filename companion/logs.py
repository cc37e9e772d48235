"""Logs: JSONL records in files, and structured one-line logs on stderr.

stderr lines look like ``2026-12-12T07:45:00.123Z info companion uav1: offboard confirmed
t_s=12.30 mode=[6, 0]`` so a journal (systemd) keeps them greppable.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from pathlib import Path
from typing import Any, TextIO


def _clean(value: Any) -> Any:
    """JSON-safe: non-finite floats become null (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


class JsonlLog:
    """Append-only JSONL file, flushed at least once a second (wall) and on close."""

    def __init__(self, path: Path, flush_every_s: float = 1.0) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file: TextIO | None = path.open("a", encoding="utf-8")
        self._flush_every_s = flush_every_s
        self._last_flush = time.monotonic()
        self.records = 0

    def write(self, record: dict[str, Any]) -> None:
        if self._file is None:
            return
        self._file.write(json.dumps(_clean(record), separators=(",", ":")) + "\n")
        self.records += 1
        now = time.monotonic()
        if now - self._last_flush >= self._flush_every_s:
            self._file.flush()
            self._last_flush = now

    def close(self) -> None:
        if self._file is not None:
            self._file.flush()
            self._file.close()
            self._file = None


class _OneLine(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
        fields = getattr(record, "fields", None) or {}
        extra = " ".join(f"{k}={json.dumps(_clean(v))}" for k, v in fields.items())
        line = (f"{stamp}.{int(record.msecs):03d}Z {record.levelname.lower()} "
                f"{record.name} {record.getMessage()}")
        if extra:
            line += " " + extra
        if record.exc_info:
            line += " exc=" + json.dumps(self.formatException(record.exc_info))
        return line


def setup_stderr_logging(level: str = "info", stream: TextIO | None = None) -> None:
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.setFormatter(_OneLine())
    root = logging.getLogger("companion")
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
    root.propagate = False
