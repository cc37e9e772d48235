"""What a restarted companion needs from its previous process, and one process per log folder.

LOGDIR/state.json holds, per vehicle, its offboard lifecycle phase and whether an operator
engaged it, rewritten atomically on every change and every ``REFRESH_S`` while a vehicle is
engaged. A start keeps a takeover, hold or end however old, re-engages a vehicle whose record
is fresh (``PICKUP_WINDOW_S``), and otherwise waits for an operator. LOGDIR/engage.json is a
``companion engage`` request; LOGDIR/companion.lock (``flock``) refuses a second companion on
the folder. The rules: docs/operations.md, "What a restart does"."""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from companion.errors import CompanionError
from companion.vehicle.lifecycle import COMMANDING, NOT_COMMANDABLE, Phase

STATE_FILE = "state.json"
LOCK_FILE = "companion.lock"
STATE_VERSION = 2
PICKUP_WINDOW_S = 30.0
"""Wall seconds: an engaged vehicle's record saved this recently is a crash's (systemd restarts
5 s after one); an older one is no valid record, since who flies the vehicle now is unknown."""
REFRESH_S = 5.0
"""Wall seconds between rewrites that only refresh an engaged vehicle's record's age."""
CLOCK_SLACK_S = 1.0
"""A record this far in the future still counts (clock steps of a time synchronisation)."""


class AlreadyRunningError(CompanionError, RuntimeError):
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

    def check_free(self) -> None:
        """AlreadyRunningError when another process holds the lock; otherwise nothing is
        taken or written (a start that refuses the folder leaves its lock file as it was)."""
        if not self.path.exists():
            return
        with self.path.open("r", encoding="utf-8") as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = f.read().strip() or "?"
                raise AlreadyRunningError(
                    f"{self.path}: another companion (pid {holder}) runs on this log folder; "
                    "two would command the same vehicles") from None
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)

    def release(self) -> None:
        if self._file is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._file.fileno(), fcntl.LOCK_UN)
            with contextlib.suppress(OSError):
                self._file.close()
            self._file = None


@dataclass(frozen=True)
class Record:
    """One vehicle's line of state.json."""

    sysid: int
    phase: Phase
    engaged: bool


@dataclass(frozen=True)
class Restored:
    """What a start makes of one vehicle's record."""

    phase: Phase | None
    """A phase to restore (kept as it was, or one to pick up from telemetry); None: none."""
    engaged: bool
    """The operator's engagement carries over."""
    why: str
    """For the log: what the record said and what is made of it."""


def restored(rec: Record, age_s: float) -> Restored:
    """The rule of the module docstring for one record ``age_s`` wall seconds old."""
    if rec.phase in NOT_COMMANDABLE:
        return Restored(rec.phase, rec.engaged, f"{rec.phase.value} before the restart")
    if not rec.engaged:
        return Restored(None, False, "not engaged before the restart")
    if not -CLOCK_SLACK_S <= age_s <= PICKUP_WINDOW_S:
        return Restored(None, False, f"engaged, but the record is {age_s:.0f} s old (at most "
                                     f"{PICKUP_WINDOW_S:g} s is a restart)")
    return Restored(rec.phase if rec.phase in COMMANDING else None, True,
                    f"engaged, {rec.phase.value} before the restart")


class RunState:
    """LOGDIR/state.json."""

    def __init__(self, path: Path, epoch_utc: float) -> None:
        self.path = path
        self.epoch_utc = epoch_utc
        self._written: dict[str, Any] = {}
        self._written_utc = -math.inf

    def load(self, vehicles: dict[str, int], now_utc: float
             ) -> tuple[dict[str, Restored], str | None]:
        """What the previous process recorded of ``vehicles`` (name -> sysid), and a note when
        a file was there but could not be used (then kept aside as .unreadable)."""
        if not self.path.exists():
            return {}, None
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            if not isinstance(data, dict) or data.get("v") != STATE_VERSION:
                raise ValueError(f"not a version-{STATE_VERSION} state file")
            saved_utc = float(data["saved_utc"])
            records = data["vehicles"]
            if not isinstance(records, dict) or not math.isfinite(saved_utc):
                raise TypeError("vehicles is not an object, or saved_utc not a number")
        except (OSError, ValueError, KeyError, TypeError) as exc:
            with contextlib.suppress(OSError):
                self.path.replace(self.path.with_name(self.path.name + ".unreadable"))
            return {}, (f"{self.path}: unreadable ({exc}): no valid record of any vehicle "
                        "(kept as state.json.unreadable)")
        out: dict[str, Restored] = {}
        for name, sysid in vehicles.items():
            rec = records.get(name)
            if not isinstance(rec, dict) or rec.get("sysid") != sysid:
                continue  # (another sysid under the same name is another vehicle)
            phase = rec.get("phase")
            if isinstance(phase, str) and phase in {p.value for p in Phase}:
                out[name] = restored(Record(sysid, Phase(phase), rec.get("engaged") is True),
                                     now_utc - saved_utc)
        return out, None

    def save(self, records: dict[str, Record], t_s: float, now_utc: float) -> bool:
        """Write the records if they changed, or to refresh an engaged vehicle's age; True if
        written. Atomic: a reader (or a crash) sees the old file or the new one, never a mix."""
        vehicles = {name: {"sysid": r.sysid, "phase": r.phase.value, "engaged": r.engaged}
                    for name, r in records.items()}
        refresh = any(r.engaged and r.phase not in NOT_COMMANDABLE for r in records.values())
        if vehicles == self._written and not (
                refresh and now_utc - self._written_utc >= REFRESH_S):
            return False
        tmp = self.path.with_name(self.path.name + ".tmp")
        text = json.dumps({"v": STATE_VERSION, "epoch_utc": self.epoch_utc,
                           "saved_utc": round(now_utc, 3), "t_s": round(t_s, 3),
                           "vehicles": vehicles}) + "\n"
        with tmp.open("w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())  # the data on disk before the name points at it
        tmp.replace(self.path)
        fd = os.open(self.path.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)  # the rename itself on disk
        finally:
            os.close(fd)
        self._written = vehicles
        self._written_utc = now_utc
        return True




ENGAGE_FILE = "engage.json"
ENGAGE_MAX_AGE_S = 60.0
"""Wall seconds: an engage request older than this (left while no companion ran) is dropped."""


def write_engage_request(log_dir: Path, names: list[str] | None, now_utc: float) -> Path:
    """``companion engage``: ask the companion on ``log_dir`` to engage ``names`` (None: all).
    Written atomically; the companion takes it (and deletes it) within a second."""
    path = log_dir / ENGAGE_FILE
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"vehicles": names, "utc": now_utc}) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def take_engage_request(log_dir: Path, now_utc: float) -> tuple[list[str] | None, str] | None:
    """The pending engage request (names, None: all) and a description, removing it; None
    when there is none. A malformed or old request is removed and returned with no names
    and a description that says why (``[]``)."""
    path = log_dir / ENGAGE_FILE
    try:
        text = path.read_text(encoding="utf-8")
        path.unlink()
    except FileNotFoundError:
        return None
    try:
        data = json.loads(text)
        names = data["vehicles"]
        utc = float(data["utc"])
        if names is not None and not (isinstance(names, list)
                                      and all(isinstance(n, str) for n in names)):
            raise TypeError("vehicles is not a list of names")
    except (ValueError, KeyError, TypeError) as exc:
        return [], f"{path}: malformed ({exc}): ignored"
    if not -CLOCK_SLACK_S <= now_utc - utc <= ENGAGE_MAX_AGE_S:
        return [], f"{path}: written {now_utc - utc:.0f} s ago: too old, ignored"
    return names, f"{path}: engage {'all' if names is None else ', '.join(names)}"


__all__ = ["ENGAGE_FILE", "LOCK_FILE", "PICKUP_WINDOW_S", "REFRESH_S", "STATE_FILE",
           "AlreadyRunningError", "Record", "Restored", "RunLock", "RunState", "restored",
           "take_engage_request", "write_engage_request"]
