"""companion.logs.json_line writes what json.dumps(_clean(record)) wrote, NaN or not."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from companion.logs import _clean, json_line


def _old(record: dict[str, Any]) -> str:
    return json.dumps(_clean(record), separators=(",", ":"))


def test_json_line_equals_the_cleaned_dump() -> None:
    records: list[dict[str, Any]] = [
        {"t_s": 1.25, "vehicle": "uav1", "state": {"x_m": 1e-7, "y_m": -0.0}, "ok": True},
        {"t_s": 0.1, "setpoint": None, "nested": [1, (2.5, math.nan), {"a": math.inf}]},
        {"v": np.float64(3.14159), "n": np.float64(math.nan), "k": -math.inf},
        {"name": "gr\u00fc\u00dfe \u2713", "ids": (1, 2, 3), 7: "int key"},
    ]
    for r in records:
        line = json_line(r)
        assert line == _old(r)
        assert "NaN" not in line and "Infinity" not in line
        assert len(line) == len(line.encode("utf-8"))
