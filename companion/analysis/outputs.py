"""Writing a run's files (the "Files a run writes" contract) in one place.

Used by ``sim scenario`` and by the fleet launcher / demo, so every run writes the same set:
trajectory.csv, scenario.resolved.json, metrics.json and the three figures.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.analysis.metrics import compute_metrics, write_metrics_json
from companion.analysis.trajectory import Trajectory

if TYPE_CHECKING:
    from companion.analysis.figure_worker import FigureWorker



@dataclass(frozen=True)
class RunOutputs:
    out_dir: Path
    metrics: dict[str, Any]
    failures: list[str]
    files: list[Path]

    @property
    def verdict(self) -> str:
        """"PASS", "FAIL" or "TOO SHORT" (metrics.json's ``verdict``)."""
        return str(self.metrics["verdict"])


def write_resolved_json(resolved: Mapping[str, Any], path: Path) -> Path:
    path.write_text(json.dumps(resolved, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def write_run_outputs(out_dir: str | Path, trajectory: Trajectory, resolved: Mapping[str, Any],
                      *, sample_period_s: float | None = None, figures: bool = True,
                      guidance: Mapping[str, Any] | None = None,
                      figure_worker: FigureWorker | None = None) -> RunOutputs:
    """Metrics from the full trajectory; the CSV decimated to ``sample_period_s`` (None: all).
    ``guidance`` (what the guidance reported: infeasibility, safety overrides; the kinematic
    simulator's ``SimulationResult.guidance_report()``) goes into metrics.json as is.
    ``figure_worker`` (started before the run) draws the figures while the other files are
    written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if figures and figure_worker is not None:
        figure_worker.submit(trajectory, resolved, out)
    metrics = compute_metrics(trajectory, resolved)
    if guidance:
        metrics["guidance"] = dict(guidance)
    written = [
        (trajectory.decimate(sample_period_s) if sample_period_s else trajectory)
        .write_csv(out / "trajectory.csv"),
        write_resolved_json(resolved, out / "scenario.resolved.json"),
        write_metrics_json(metrics, out / "metrics.json"),
    ]
    if figures and figure_worker is not None:
        written += figure_worker.finish()
    elif figures:
        # matplotlib is imported here, not at module level: it is most of the start-up time
        # of a command that writes no figures (--no-figures, sweeps, tests).
        from companion.analysis.plots import write_figures  # noqa: PLC0415

        written += write_figures(trajectory, resolved, out)
    return RunOutputs(out, metrics, list(metrics["failures"]), written)


def _fmt(value: float | None, spec: str, unit: str = "", none: str = "n/a") -> str:
    return none if value is None else f"{value:{spec}}{unit}"


def _criterion_line(name: str, c: Mapping[str, Any]) -> str:
    mark = {True: "PASS", False: "FAIL", None: "n/a "}[c.get("pass")]
    limit = c.get("limit")
    value = c.get("value")
    if c.get("pass") is None:
        shown = c.get("note", "not judged")
    elif name == "length":
        shown = f"{_fmt(value, '.1f', ' s')} (needs {limit:g} s)"
    else:
        worst = f" ({c['worst']})" if c.get("worst") and "vehicles" in c and \
            len(c["vehicles"]) > 1 else ""
        none = "never" if name == "settle" else "none"
        shown = (f"{'worst ' if worst else ''}{_fmt(value, '.4g', none=none)}{worst}, "
                 f"limit {'none' if limit is None else f'{limit:g}'}")
    return f"    {mark}  {name}: {c.get('what', '')}: {shown}"


def summary_lines(metrics: Mapping[str, Any]) -> list[str]:
    """A short human summary of a run's metrics, each criterion and the verdict.

    Every figure is named for what it is: final (at the last sample) or over the window (the
    last N s of the run, N clipped to the run). The failures recorded in ``metrics`` (by
    compute_metrics or judge_metrics) are listed under the verdict.
    """
    window = metrics["window"]
    used = window["window_s"]
    last = f"last {used:.0f} s"
    lines = []
    for name, m in metrics["vehicles"].items():
        settle = m["settle_time_s"]
        clear = m["min_clearance_m"]
        lines.append(
            f"  {name}: {'never settled' if settle is None else f'settled at {settle:.1f} s'}, "
            f"|r - r_d| final {_fmt(m['range_error_final_m'], '.2f', ' m')}, "
            f"max over the {last} {_fmt(m['range_error_max_m'], '.2f', ' m')}, "
            f"min clearance {_fmt(clear, '.1f', ' m')}, "
            f"max turn rate {_fmt(m['max_turn_rate_rad_s'], '.3f', ' rad/s')}")
    fleet = metrics["fleet"]
    gap = fleet["phase_gap_deg"]
    settle = fleet["phase_settle_time_s"]
    if gap["min"] is not None:
        final = fleet.get("phase_gap_final_deg")
        final_text = ("n/a" if not final else f"{min(final):.1f}-{max(final):.1f} deg")
        lines.append(f"  phase gaps over the {last}: {gap['min']:.1f}-{gap['max']:.1f} deg "
                     f"(at most {fleet['phase_gap_error_deg_max']:.1f} deg from the desired), "
                     f"final {final_text}; phase settled "
                     f"{'never' if settle is None else f'at {settle:.1f} s'}")
    sep = fleet["min_vehicle_separation_m"]
    if sep is not None:
        lines.append(f"  min vehicle separation {sep:.1f} m")
    clipped = used < window["requested_s"] - 1e-9
    lines.append(f"  criteria: judged over the {last} of the {window['run_s']:.1f} s run"
                 + (f" (the window is {window['requested_s']:g} s: clipped to the run)"
                    if clipped else ""))
    criteria: Mapping[str, Mapping[str, Any]] = metrics["criteria"]
    lines += [_criterion_line(name, c) for name, c in criteria.items()]
    verdict = metrics["verdict"]
    failing = [n for n in metrics["failing"] if n != "length"]
    if verdict == "TOO SHORT":
        lines.append(f"  verdict: TOO SHORT to judge: the run is {window['run_s']:.1f} s, the "
                     f"criteria need {window['requested_s']:g} s"
                     + (f"; failing over the {used:.0f} s it has: {', '.join(failing)}"
                        if failing else ""))
    elif verdict == "FAIL":
        lines.append("  verdict: FAIL" + (f" ({', '.join(failing)})" if failing else ""))
    else:
        lines.append(f"  verdict: {verdict}")
    lines += [f"    - {f}" for f in metrics["failures"]]
    return lines
