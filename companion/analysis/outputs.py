"""Writing a run's files (the "Files a run writes" contract) in one place.

Used by ``sim scenario`` and by the fleet launcher / demo, so every run writes the same set:
trajectory.csv, scenario.resolved.json, metrics.json and the three figures.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.analysis.metrics import compute_metrics, metrics_pass, write_metrics_json
from companion.analysis.plots import write_figures
from companion.analysis.trajectory import Trajectory


@dataclass(frozen=True)
class RunOutputs:
    out_dir: Path
    metrics: dict[str, Any]
    failures: list[str]
    files: list[Path]


def write_resolved_json(resolved: Mapping[str, Any], path: Path) -> Path:
    path.write_text(json.dumps(resolved, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def write_run_outputs(out_dir: str | Path, trajectory: Trajectory, resolved: Mapping[str, Any],
                      *, sample_period_s: float | None = None, figures: bool = True
                      ) -> RunOutputs:
    """Metrics from the full trajectory; the CSV decimated to ``sample_period_s`` (None: all)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics = compute_metrics(trajectory, resolved)
    written = [
        (trajectory.decimate(sample_period_s) if sample_period_s else trajectory)
        .write_csv(out / "trajectory.csv"),
        write_resolved_json(resolved, out / "scenario.resolved.json"),
        write_metrics_json(metrics, out / "metrics.json"),
    ]
    if figures:
        written += write_figures(trajectory, resolved, out)
    return RunOutputs(out, metrics, metrics_pass(metrics), written)


def summary_lines(metrics: Mapping[str, Any], failures: list[str]) -> list[str]:
    """A short human summary of a run's metrics and its pass/fail against the criteria."""
    lines = []
    for name, m in metrics["vehicles"].items():
        settle = m["settle_time_s"]
        clear = m["min_clearance_m"]
        lines.append(
            f"  {name}: settle {'never' if settle is None else f'{settle:.1f} s'}, "
            f"final |r - r_d| {m['final_range_error_m']:.2f} m, "
            f"min clearance {'n/a' if clear is None else f'{clear:.1f} m'}, "
            f"max turn rate {m['max_turn_rate_rad_s']:.3f} rad/s")
    fleet = metrics["fleet"]
    gap = fleet["phase_gap_deg"]
    settle = fleet["phase_settle_time_s"]
    if gap["min"] is not None:
        lines.append(f"  phase gaps over the last {metrics['criteria']['window_s']:.0f} s: "
                     f"{gap['min']:.1f}-{gap['max']:.1f} deg "
                     f"(phase settled {'never' if settle is None else f'at {settle:.1f} s'})")
    sep = fleet["min_vehicle_separation_m"]
    if sep is not None:
        lines.append(f"  min vehicle separation {sep:.1f} m")
    lines.append("  criteria: " + ("PASS" if not failures else "FAIL"))
    lines += [f"    - {f}" for f in failures]
    return lines
