"""What a restarted companion needs from its previous process, and one process per log folder.

LOGDIR/state.json holds the mission epoch and, per vehicle, its sysid and offboard lifecycle
phase; it is rewritten (atomically: a temporary file renamed over it) whenever a phase changes,
so a crash loses at most the last tick's change. On start, a record of the same mission (same
epoch, same vehicle name and sysid) is handed to the lifecycle (``OffboardLifecycle.restore``):
a takeover stays a takeover across restarts, and a vehicle the old process was commanding is
picked up from telemetry without repeating commands that are already in effect. Everything
else (guidance state, target track, wind estimate, neighbours) is rebuilt from telemetry and
the bus, as at a first start. With ``epoch: now`` every start is a new mission and the record
is ignored (logged). A companion stopped by a signal (systemctl restart) records the phases
from before its end-of-mission hold, so that its successor picks the vehicles up again; a
mission that ran its duration records "ended". A dry run keeps no state.

LOGDIR/companion.lock is held (``flock``) for the life of the process: a second companion on
the same log folder, which would command the same vehicles twice, refuses to start.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from companion.vehicle.lifecycle import Phase

STATE_FILE = "state.json"
LOCK_FILE = "companion.lock"
STATE_VERSION = 1


class AlreadyRunningError(RuntimeError):
    """Another companion process holds this log folder."""


class RunLock:
    """An exclusive ``flock`` on LOGDIR/companion.lock (released by the OS if we die)."""

    def __init__(self, log_dir: Path) -> None:
        self.path = log_dir / LOCK_FILE
        self._file: IO[str] | None = None

    def acquire(self) -> None:
        f = self.path.open("a+", encoding="utf-8")
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "?"
            f.close()
            raise AlreadyRunningError(
                f"{self.path}: another companion (pid {holder}) runs on this log folder; "
                "two would command the same vehicles") from None
        with contextlib.suppress(OSError):  # the pid is for the message above (a full disk)
            f.seek(0)
            f.truncate()
            f.write(f"{os.getpid()}\n")
            f.flush()
        self._file = f

    def release(self) -> None:
        if self._file is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._file.fileno(), fcntl.LOCK_UN)
            with contextlib.suppress(OSError):
                self._file.close()
            self._file = None


@dataclass
class RunState:
    """LOGDIR/state.json of one mission (``epoch_utc``)."""

    path: Path
    epoch_utc: float
    _written: dict[str, Any] = field(default_factory=dict)

    def load(self, vehicles: dict[str, int]) -> tuple[dict[str, Phase], str | None]:
        """The previous process's phases of ``vehicles`` (name -> sysid) in this mission,
        and a note when a file was there but not used (another mission, unreadable)."""
        if not self.path.exists():
            return {}, None
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            if not isinstance(data, dict) or data.get("v") != STATE_VERSION:
                return {}, f"{self.path}: not a version-{STATE_VERSION} state file: ignored"
            epoch = float(data["epoch_utc"])
            records = data["vehicles"]
            if not isinstance(records, dict):
                raise TypeError("vehicles is not an object")
        except (OSError, ValueError, KeyError, TypeError) as exc:
            return {}, f"{self.path}: unreadable ({exc}): ignored"
        if not (math.isfinite(epoch) and abs(epoch - self.epoch_utc) < 1e-3):
            return {}, (f"{self.path}: from another mission (epoch {epoch!r}, this one "
                        f"{self.epoch_utc!r}): a fresh start")
        phases: dict[str, Phase] = {}
        for name, sysid in vehicles.items():
            rec = records.get(name)
            if not isinstance(rec, dict) or rec.get("sysid") != sysid:
                continue
            phase = rec.get("phase")
            if isinstance(phase, str) and phase in {p.value for p in Phase}:
                phases[name] = Phase(phase)
        return phases, None

    def save(self, phases: dict[str, tuple[int, Phase]], t_s: float) -> bool:
        """Write the phases (name -> (sysid, phase)) if they changed; True if written."""
        vehicles = {name: {"sysid": sysid, "phase": phase.value}
                    for name, (sysid, phase) in phases.items()}
        if vehicles == self._written:
            return False
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps({"v": STATE_VERSION, "epoch_utc": self.epoch_utc,
                                   "t_s": round(t_s, 3), "vehicles": vehicles}) + "\n",
                       encoding="utf-8")
        tmp.replace(self.path)
        self._written = vehicles
        return True


__all__ = ["LOCK_FILE", "STATE_FILE", "AlreadyRunningError", "RunLock", "RunState"]
