"""A fault's result row: what DIR/faults.json holds per fault and the printed table."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class FaultResult:
    """One printed row, also written to DIR/faults.json."""

    fault: str
    what: str
    passed: bool
    failures: list[str]
    settle_s: dict[str, float | None]
    final_range_error_m: dict[str, float | None]
    phase_gap_deg: tuple[float | None, float | None]
    phase_gap_desired_deg: list[float] | None
    min_clearance_m: float | None
    recovery_commanded_s: float | None = None
    recovery_range_s: float | None = None
    recovery_phase_s: float | None = None
    """Vehicle lost for good: from the loss until the others' phase gaps settle."""
    phase_settle_s: float | None = None
    """Mission time from which the fleet's phase gaps stay within tolerance."""
    checks: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    out_dir: str = ""


def _fmt(value: float | None, unit: str = "") -> str:
    return "-" if value is None else f"{value:g}{unit}"


def _span(values: Sequence[float | None]) -> str:
    known = [v for v in values if v is not None]
    if not known:
        return "-"
    lo, hi = min(known), max(known)
    return f"{lo:g}" if lo == hi else f"{lo:g}-{hi:g}"


TABLE_HEADER = ("| fault | result | settle (s) | final range error (m) | final phase gaps (deg) "
                "| phase settled at (s) | min clearance (m) | recovery: commanded / in range / "
                "re-spaced (s) | wall (s) |")


def table_row(r: FaultResult) -> str:
    gaps = r.phase_gap_deg
    recovery = " / ".join(_fmt(v) for v in (r.recovery_commanded_s, r.recovery_range_s,
                                            r.recovery_phase_s))
    return (f"| {r.fault} | {'PASS' if r.passed else 'FAIL'} | {_span(list(r.settle_s.values()))}"
            f" | {_span(list(r.final_range_error_m.values()))} | {_fmt(gaps[0])}-{_fmt(gaps[1])}"
            f" | {_fmt(r.phase_settle_s)} | {_fmt(r.min_clearance_m)} | {recovery}"
            f" | {r.wall_s:g} |")


def write_results(results: Sequence[FaultResult], path: Path) -> None:
    path.write_text(json.dumps([asdict(r) for r in results], indent=2) + "\n",
                    encoding="utf-8")
