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
    range_error_max_m: dict[str, float | None]
    """max |r - r_d| over the metrics window (the run's last 100 s), per vehicle."""
    range_error_final_m: dict[str, float | None]
    """|r - r_d| at the vehicle's last sample."""
    phase_gap_deg: tuple[float | None, float | None]
    """min and max neighbour phase gap over the metrics window."""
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
    metrics_verdict: str = ""
    """The guidance metrics' own verdict (metrics.json's): PASS, FAIL or TOO SHORT."""

    @property
    def verdict(self) -> str:
        """The row's: TOO SHORT when the run could not be judged, else PASS or FAIL."""
        if self.metrics_verdict == "TOO SHORT":
            return "TOO SHORT"
        return "PASS" if self.passed else "FAIL"


def _fmt(value: float | None, unit: str = "") -> str:
    return "-" if value is None else f"{value:g}{unit}"


def _span(values: Sequence[float | None]) -> str:
    known = [v for v in values if v is not None]
    if not known:
        return "-"
    lo, hi = min(known), max(known)
    return f"{lo:g}" if lo == hi else f"{lo:g}-{hi:g}"


TABLE_HEADER = ("| fault | result | settle (s) | max range error, last 100 s (m) "
                "| final range error (m) | phase gaps, last 100 s (deg) "
                "| phase settled at (s) | min clearance (m) | recovery: commanded / in range / "
                "re-spaced (s) | wall (s) |")


def table_row(r: FaultResult) -> str:
    gaps = r.phase_gap_deg
    recovery = " / ".join(_fmt(v) for v in (r.recovery_commanded_s, r.recovery_range_s,
                                            r.recovery_phase_s))
    return (f"| {r.fault} | {r.verdict} | {_span(list(r.settle_s.values()))}"
            f" | {_span(list(r.range_error_max_m.values()))}"
            f" | {_span(list(r.range_error_final_m.values()))} | {_fmt(gaps[0])}-{_fmt(gaps[1])}"
            f" | {_fmt(r.phase_settle_s)} | {_fmt(r.min_clearance_m)} | {recovery}"
            f" | {r.wall_s:g} |")


def write_results(results: Sequence[FaultResult], path: Path) -> None:
    rows = [{**asdict(r), "verdict": r.verdict} for r in results]
    path.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
