"""Ground truth of one stub run: DIR/truth.csv (trajectory.csv columns, target columns empty)
and the DIR/summary.json counters written at clean shutdown.
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from companion.analysis.trajectory import HEADER
from sim.stub.airframes import AirframeState

TRUTH_FILE = "truth.csv"
FDM_FILE = "fdm.csv"
FDM_HEADER = "t_s,vehicle,roll_rad,pitch_rad,true_airspeed_m_s,alpha_rad,beta_rad"
"""An FDM's own state beside truth.csv (a JSBSim aircraft), at the truth's sample times:
truth.csv keeps trajectory.csv's columns, which replay, analysis and plots read."""
SUMMARY_FILE = "summary.json"
_FLUSH_EVERY_ROWS = 50
MAX_COMMAND_TIMES = 256
"""Mission times kept per command id in summary.json (the first ones)."""


class TruthWriter:
    """Appends one row per sample period (mission time) as physics steps arrive."""

    def __init__(self, path: Path, vehicle: str, period_s: float, *,
                 append: bool = False,
                 fdm_state: Callable[[], tuple[float, ...]] | None = None) -> None:
        """``append``: carry on an existing file (a stub restarted mid-flight): a torn last
        row (the old process killed mid-write) is cut off first, no second header."""
        path.parent.mkdir(parents=True, exist_ok=True)
        if append and path.exists():
            _cut_torn_row(path)
            self._file: IO[str] = path.open("a", encoding="ascii", newline="")
        else:
            self._file = path.open("w", encoding="ascii", newline="")
            self._file.write(HEADER + "\n")
        self._vehicle = vehicle
        self._fdm_state = fdm_state
        self._fdm_file: IO[str] | None = None
        if fdm_state is not None:
            fdm_path = path.with_name(FDM_FILE)
            fresh = not (append and fdm_path.exists())
            if not fresh:
                _cut_torn_row(fdm_path)
            self._fdm_file = fdm_path.open("w" if fresh else "a", encoding="ascii", newline="")
            if fresh:
                self._fdm_file.write(FDM_HEADER + "\n")
        self._period_s = period_s
        self._next_t_s: float | None = None
        self._rows = 0

    def on_step(self, t_s: float, s: AirframeState) -> None:
        if t_s < 0.0:  # before the mission epoch: not part of the run
            return
        if self._next_t_s is None:
            self._next_t_s = math.ceil(t_s / self._period_s - 1e-9) * self._period_s
        if t_s + 1e-9 < self._next_t_s:
            return
        self._next_t_s += self._period_s
        if self._next_t_s <= t_s:
            self._next_t_s = t_s + self._period_s
        self._file.write(f"{t_s:.3f},{self._vehicle},{s.x_m:.4f},{s.y_m:.4f},{s.h_m:.4f},"
                         f"{s.psi_rad:.6f},{s.airspeed_m_s:.4f},{s.turn_rate_rad_s:.6f},,\n")
        if self._fdm_file is not None and self._fdm_state is not None:
            values = ",".join(f"{v:.6f}" for v in self._fdm_state())
            self._fdm_file.write(f"{t_s:.3f},{self._vehicle},{values}\n")
        self._rows += 1
        if self._rows % _FLUSH_EVERY_ROWS == 0:
            self._file.flush()
            if self._fdm_file is not None:
                self._fdm_file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()
        if self._fdm_file is not None and not self._fdm_file.closed:
            self._fdm_file.close()


def _cut_torn_row(path: Path) -> None:
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if end < len(data):
        with path.open("r+b") as f:
            f.truncate(end)


@dataclass(frozen=True)
class TruthRow:
    """The last ground-truth sample of a run: where a restarted stub picks the vehicle up."""

    t_s: float
    x_m: float
    y_m: float
    h_m: float
    psi_rad: float
    airspeed_m_s: float


def last_truth_row(path: Path) -> TruthRow:
    """The last complete row of a truth.csv; ValueError naming the file when there is none."""
    if not path.exists():
        raise ValueError(f"{path}: no such file (--resume-flight needs the previous run's "
                         "truth.csv in --log DIR)")
    lines = path.read_text(encoding="ascii", errors="replace").split("\n")
    # the last line is "" after a complete row, or a torn row
    for line in reversed(lines[1:-1]):
        cells = line.split(",")
        try:
            t, x, y, h, psi, v = (float(cells[k]) for k in (0, 2, 3, 4, 5, 6))
        except (ValueError, IndexError):
            continue
        if all(math.isfinite(c) for c in (t, x, y, h, psi, v)):
            return TruthRow(t, x, y, h, psi, v)
    raise ValueError(f"{path}: no complete ground-truth row to resume from")


class RunSummary:
    """Counters for summary.json."""

    def __init__(self) -> None:
        self.received: Counter[str] = Counter()
        self.commands: defaultdict[str, Counter[str]] = defaultdict(Counter)
        self.rejected: Counter[str] = Counter()
        self.sent: Counter[str] = Counter()
        self.command_times: defaultdict[str, list[float]] = defaultdict(list)

    def command(self, command_id: int, result_name: str, t_s: float | None = None) -> None:
        self.commands[str(command_id)][result_name] += 1
        times = self.command_times[str(command_id)]
        if t_s is not None and len(times) < MAX_COMMAND_TIMES:
            times.append(round(t_s, 3))

    def to_dict(self, extra: dict[str, Any]) -> dict[str, Any]:
        return {
            "received_by_type": dict(sorted(self.received.items())),
            "commands_by_id": {k: dict(v) for k, v in sorted(self.commands.items())},
            "command_times_s": dict(sorted(self.command_times.items())),
            "rejected_by_reason": dict(sorted(self.rejected.items())),
            "rejected_total": sum(self.rejected.values()),
            **extra,
        }


def write_summary(path: Path, payload: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(payload, indent=2, sort_keys=False) + "\n", encoding="utf-8")
    tmp.replace(path)
