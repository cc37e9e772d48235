"""What ``sim fleet`` tells its user while a run flies and after it.

Progress: mission time, how many vehicles a companion has in control, and the fleet's worst
range error (distance to the target minus the standoff radius) and worst phase error (neighbour
gaps against the desired spacing), read from the run's own files, which is cheap and honest:
the last row of each stub's ground truth (DIR/stub-<sysid>/truth.csv, flushed every few mission
seconds; the target from the scenario) and each companion's DIR/companion*/state.json (a
vehicle counts as engaged in the offboard phase). On a terminal it is one line rewritten in
place; otherwise (a log file, a pipe) a plain line every tenth of the run, with no carriage
returns.

The end: the run's folders and the commands that come next (``companion plot`` on a
companion's log, ``companion run --replay``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import numpy as np

from companion.analysis.fleet_grid import desired_gaps_deg
from companion.guidance.phase_keeping import neighbour_gaps_rad
from companion.vehicle.lifecycle import Phase

if TYPE_CHECKING:
    from sim.fleet.run import FleetRun

TAIL_BYTES = 4096
"""Bytes read from the end of a truth.csv for its last row (a row is under 100)."""
TERMINAL_PERIOD_S = 0.5
"""Wall seconds between two rewrites of the terminal line."""
PLAIN_LINES = 10
"""Plain lines over a run of known duration (one every tenth of it)."""
PLAIN_PERIOD_OPEN_S = 60.0
"""Mission seconds between plain lines of a run without a duration."""


def last_truth_xy(path: Path) -> tuple[float, float, float] | None:
    """(t_s, x_m, y_m) of the last complete row of a truth.csv; None before the first."""
    try:
        with path.open("rb") as f:
            f.seek(0, 2)
            size = f.tell()
            f.seek(max(0, size - TAIL_BYTES))
            tail = f.read().decode("ascii", errors="replace")
    except OSError:
        return None
    for line in reversed(tail.split("\n")[1:-1] if size > TAIL_BYTES else tail.split("\n")[:-1]):
        cells = line.split(",")
        try:
            return float(cells[0]), float(cells[2]), float(cells[3])
        except (IndexError, ValueError):
            continue  # the header, or a row cut by the read
    return None


@dataclass(frozen=True)
class Snapshot:
    t_s: float
    vehicles: int
    engaged: int | None
    """Vehicles in the offboard phase by the companions' state files (None: no companion)."""
    range_error_m: float | None
    phase_error_deg: float | None


def snapshot(run: FleetRun) -> Snapshot:
    """The run as its files show it now."""
    scn = run.scenario
    range_errors: list[float] = []
    phase_errors: list[float] = []
    plans = run.plans  # (one per vehicle, in the scenario's order)
    for group, _ in scn.group_scenarios():  # (one without groups: every vehicle)
        standoff_m = group.guidance.standoff_radius_m
        phases: list[float] = []
        for i in group.indices:
            plan = plans[i] if i < len(plans) else None
            row = None if plan is None else last_truth_xy(plan.log_dir / "truth.csv")
            if row is None:
                continue
            t_s, x_m, y_m = row
            target = group.target.state_at(t_s)
            dx, dy = x_m - target.x_m, y_m - target.y_m
            range_errors.append(abs(math.hypot(dx, dy) - standoff_m))
            phases.append(math.atan2(dy, dx))
        if len(phases) >= 2:
            spacing = group.guidance.phase_spacing_rad
            gaps = np.sort(np.degrees(neighbour_gaps_rad(np.array(phases))))
            desired = desired_gaps_deg(None if spacing is None else math.degrees(spacing),
                                       len(phases))
            phase_errors.append(float(np.max(np.abs(gaps - desired))))
    phase_error = max(phase_errors) if phase_errors else None
    engaged: int | None = None
    for state in sorted(run.out_dir.glob("companion*/state.json")):
        with contextlib.suppress(OSError, ValueError, AttributeError):
            records = json.loads(state.read_text(encoding="utf-8"))["vehicles"]
            engaged = (engaged or 0) + sum(1 for r in records.values()
                                           if r.get("phase") == Phase.OFFBOARD.value)
    if engaged is None and any(p.name.startswith("companion") for p in run.processes):
        engaged = 0  # (no state file yet)
    return Snapshot(run.mission_time_s(), len(run.plans), engaged,
                    max(range_errors) if range_errors else None, phase_error)


def progress_line(s: Snapshot, duration_s: float | None) -> str:
    parts = [f"t {max(0.0, s.t_s):5.0f}" + ("" if duration_s is None else f"/{duration_s:g}")
             + " s"]
    if s.engaged is not None:
        parts.append(f"engaged {s.engaged}/{s.vehicles}")
    parts.append("worst range error " + ("-" if s.range_error_m is None
                                         else f"{s.range_error_m:.0f} m"))
    parts.append("worst phase error " + ("-" if s.phase_error_deg is None
                                         else f"{s.phase_error_deg:.0f} deg"))
    return ", ".join(parts)


class Progress:
    """The progress of a run on ``stream`` (stdout): ``start`` it once the fleet is up, ``stop``
    it when the run ends."""

    def __init__(self, run: FleetRun, duration_s: float | None, stream: TextIO | None = None,
                 *, terminal: bool | None = None) -> None:
        self.run, self.duration_s = run, duration_s
        self.stream = sys.stdout if stream is None else stream
        self.terminal = self.stream.isatty() if terminal is None else terminal
        self.period_s = (PLAIN_PERIOD_OPEN_S if duration_s is None
                         else max(1.0, duration_s / PLAIN_LINES))
        self._task: asyncio.Task[None] | None = None
        self._width = 0

    def start(self) -> None:
        self._task = asyncio.create_task(self._loop())

    async def _loop(self) -> None:
        next_s = self.period_s
        while True:
            await asyncio.sleep(TERMINAL_PERIOD_S)
            if self.terminal:
                line = progress_line(snapshot(self.run), self.duration_s)
                self.stream.write("\r" + line.ljust(self._width))
                self._width = len(line)
            elif self.run.mission_time_s() >= next_s:
                self.stream.write(progress_line(snapshot(self.run), self.duration_s) + "\n")
                while next_s <= self.run.mission_time_s():
                    next_s += self.period_s
            else:
                continue
            self.stream.flush()

    async def stop(self) -> None:
        if self._task is None:
            return
        self._task.cancel()
        # (a progress line that failed to be read is no reason to fail the run's shutdown)
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await self._task
        self._task = None
        if self.terminal and self._width:
            self.stream.write("\n")
            self.stream.flush()


def end_lines(run: FleetRun, out_dir: Path, *, figures: bool) -> list[str]:
    """The run's folders and the commands that come next."""
    stubs = ", ".join(f"{p.log_dir.name}/" for p in run.plans)
    lines = [f"folders: {out_dir}/ (trajectory.csv, metrics.json, scenario.resolved.json"
             + (", figures" if figures else "") + f"); stub logs {stubs} (truth.csv, "
             "summary.json)"]
    logs = [d for d in sorted(out_dir.glob("companion*")) if (d / "companion.json").exists()]
    if logs:
        lines.append("companion logs: " + ", ".join(f"{d}/" for d in logs))
        first = logs[0]
        lines += ["next:",
                  f"  companion plot {first}    (metrics and figures from the companion's own "
                  "view)",
                  f"  companion run --replay {first} --out {out_dir}/replay-{first.name}    "
                  "(its recorded telemetry through the guidance again, with its own config, "
                  "compared with what it sent)"]
    return lines
