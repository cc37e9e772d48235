"""The fleet service across restarts (a part of companion.fleet.service.FleetService): the log
folder's lock, the run state restored at a start and saved on every change
(companion/fleet/run_state.py), and ``companion engage`` requests."""

from __future__ import annotations

import logging
from collections.abc import Set
from typing import Literal

from companion.clock import monotonic_s, wall_s
from companion.fleet.run_state import (
    LOCK_FILE,
    STATE_FILE,
    Record,
    Restored,
    RunLock,
    RunState,
    take_engage_request,
)
from companion.fleet.service_logs import ServiceLogs
from companion.logs import clear_folder, failure_info, folder_entries, refuse_used_folder
from companion.mavlink.signing import SIGNING_STATE_SUFFIX
from companion.vehicle.session import VehicleSession

log = logging.getLogger("companion")

ExistingLogs = Literal["refuse", "resume", "clear"]
"""What a start does with a log folder that holds an earlier run's files: refuse it (exit 2),
resume that run (``--resume``: a restart, as systemd's unit does) or clear it (``--force``)."""

RESUME_HINT = "continues that run (a restart; the systemd unit passes it)"
STATE_CHECK_WALL_S = 1.0
"""An unchanged run state is handed to RunState.save (its refresh of an engaged vehicle's age,
every REFRESH_S) at most this often; a change goes at once (the tick of 200 vehicles built
200 records every tick to find nothing new)."""


class ServiceRestarts(ServiceLogs):
    """The run state of a FleetService (its fields)."""

    engage: Set[str]
    existing_logs: ExistingLogs
    _lock: RunLock | None
    _state: RunState | None
    _state_failed: bool
    _saved_key: tuple[tuple[object, bool], ...] | None = None
    _saved_check_s = -float("inf")

    def _claim_log_dir(self) -> None:
        """Take the log folder: its lock first (another companion on it: AlreadyRunningError,
        whatever the folder holds), then one run, one folder (``existing_logs``): an earlier
        run's files are refused (FolderInUseError) unless this start resumes that run (a
        restart) or clears them (``--force``: all but the lock and the signing-timestamp
        reservations, which protect the autopilots' replay check, not a run's record)."""
        if self.log_dir is None:
            return
        earlier = folder_entries(self.log_dir, (LOCK_FILE,))
        if earlier and self.existing_logs == "refuse":
            RunLock(self.log_dir).check_free()  # (a live companion's folder: exit 6 first)
            raise refuse_used_folder(self.log_dir, earlier, option="--log",
                                     resume=RESUME_HINT)  # (not a byte written)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._lock = RunLock(self.log_dir)
        self._lock.acquire()
        if earlier and self.existing_logs == "clear":
            kept = [n for n in earlier if n.endswith(SIGNING_STATE_SUFFIX)]
            cleared = clear_folder(self.log_dir, keep=(LOCK_FILE, *kept))
            log.warning("%s: --force: cleared an earlier run's files", self.log_dir,
                        extra={"fields": {"cleared": len(cleared), "kept": kept}})
        for s in self.sessions:  # under the lock: one writer per reservation file
            if isinstance(s, VehicleSession):
                s.signing_state = self.log_dir / f"{s.name}{SIGNING_STATE_SUFFIX}"
        if not self.dry_run:  # a dry run's phases are not the vehicles'
            self._state = RunState(self.log_dir / STATE_FILE, self.clock.epoch_utc)

    def _restore_state(self) -> None:
        """Which vehicles this start may take (companion/fleet/run_state.py): the operator's
        ``--engage``, else a valid record; a dry run commands nothing and takes them all."""
        if self.dry_run:
            return
        records: dict[str, Restored] = {}
        if self._state is not None:
            records, note = self._state.load({s.name: s.config.sysid for s in self.sessions},
                                             wall_s())
            if note is not None:
                log.warning("%s", note)
        for s in self.sessions:
            rec = records.get(s.name)
            if s.name in self.engage:
                s.lifecycle.engaged = True
                self._on_event(s, "engaged by the operator at start", {
                    "record": None if rec is None else rec.why})
                continue
            s.lifecycle.engaged = rec is not None and rec.engaged
            event = None if rec is None or rec.phase is None else s.lifecycle.restore(rec.phase)
            if event is not None:
                self._on_event(s, event, {"record": rec.why if rec else None})
            elif rec is not None and not s.lifecycle.engaged:
                self._on_event(s, "restarted: the record gives no engagement", {
                    "record": rec.why})

    def _save_state(self, *, force: bool = False) -> None:
        if self._state is not None:
            key = tuple((s.lifecycle.recorded_phase, s.lifecycle.engaged) for s in self.sessions)
            now_s = monotonic_s()
            if (not force and key == self._saved_key
                    and now_s - self._saved_check_s < STATE_CHECK_WALL_S):
                return
            self._saved_key, self._saved_check_s = key, now_s
            try:
                self._state.save({s.name: Record(s.config.sysid, s.lifecycle.recorded_phase,
                                                 s.lifecycle.engaged)
                                  for s in self.sessions}, self.clock.mission_time_s(),
                                 wall_s())
            except OSError as exc:  # a full disk must not stop the guidance: said once
                if not self._state_failed:  # (and tried again at the next change)
                    self._state_failed = True
                    self._on_log_failed(failure_info(self._state.path, "write", exc),
                                        "state not saved")

    def _take_engage_request(self) -> None:
        """``companion engage`` on this log folder: engage (and lift) the named vehicles."""
        if self.log_dir is None or self.dry_run:
            return
        try:
            request = take_engage_request(self.log_dir, wall_s())
        except OSError as exc:
            request = [], f"engage request unreadable: {exc}"
        if request is None:
            return
        names, what = request
        known = {s.name for s in self.sessions}
        unknown = [] if names is None else [n for n in names if n not in known]
        if names == [] or unknown:
            self._on_bus_event("engage request refused", {
                "request": what, "unknown": unknown})
            return
        self._on_bus_event("engage request", {"request": what})
        for s in self.sessions:
            if names is None or s.name in names:
                event = s.lifecycle.engage(lift=True)
                if event is not None:
                    self._on_event(s, event, {"by": "companion engage"})
