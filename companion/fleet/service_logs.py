"""The fleet service's logs (a part of companion.fleet.service.FleetService): the events log
every event goes to, the per-tick JSONL log and the tlogs, opened once the log folder is the
service's, the run's sidecar, and what the bounded logs did, written at the end."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from companion.clock import MissionClock
from companion.config.companion import CompanionConfig
from companion.logs import JsonlLog, failure_info, start_new_file
from companion.mavlink.tlog import TlogWriter, write_sidecar
from companion.vehicle.protocol import Session
from companion.vehicle.session import VehicleSession

log = logging.getLogger("companion")


class ServiceLogs:
    """Events and logs of a FleetService (its fields)."""

    config: CompanionConfig
    clock: MissionClock
    dry_run: bool
    log_dir: Path | None
    source: str
    sessions: list[Session]
    jsonl: JsonlLog | None
    events: JsonlLog | None
    tlogs: list[TlogWriter]

    def _on_event(self, session: Session, text: str, fields: dict[str, Any]) -> None:
        t_s = round(self.clock.mission_time_s(), 3)
        log.info("%s: %s", session.name, text, extra={"fields": {"t_s": t_s, **fields}})
        if self.events is not None:
            self.events.write({"t_s": t_s, "vehicle": session.name, "event": text, **fields})

    def _on_bus_event(self, text: str, fields: dict[str, Any]) -> None:
        t_s = round(self.clock.mission_time_s(), 3)
        log.info("bus: %s", text, extra={"fields": {"t_s": t_s, **fields}})
        if self.events is not None:
            self.events.write({"t_s": t_s, "vehicle": None, "event": text, **fields})

    def _on_log_rotated(self, info: dict[str, Any]) -> None:
        """An event per rotation (written to the fresh events file when it rotates itself)."""
        t_s = round(self.clock.mission_time_s(), 3)
        log.info("log rotated", extra={"fields": {"t_s": t_s, **info}})
        if self.events is not None:
            self.events.write({"t_s": t_s, "vehicle": None, "event": "log rotated", **info})

    def _on_log_failed(self, info: dict[str, Any], event: str = "log stopped") -> None:
        """A log the OS refused (a full disk) is stopped; the guidance goes on. One event
        (to stderr alone when the events log is the one that failed)."""
        t_s = round(self.clock.mission_time_s(), 3)
        log.error("%s: %s", event, info["log"], extra={"fields": {"t_s": t_s, **info}})
        if self.events is not None:
            self.events.write({"t_s": t_s, "vehicle": None, "event": event, **info})

    def _open_logs(self) -> None:
        """Every log, only once the folder's lock is held (a second companion refused by it
        must not touch the first one's files); earlier runs' files are kept
        (``companion.logs``: JSONL appends, a tlog starts a new file)."""
        if self.log_dir is None:
            return
        rotation = self.config.logging.rotation()
        # events first, so that a log that fails to open is reported in it
        # (events are few and are what a crash must not lose: each is flushed when written)
        self.events = JsonlLog(self.log_dir / "events.jsonl", flush_every_s=0.0,
                               rotation=rotation, on_rotate=self._on_log_rotated,
                               on_error=self._on_log_failed)
        if self.config.logging.jsonl:
            self.jsonl = JsonlLog(self.log_dir / "ticks.jsonl", rotation=rotation,
                                  on_rotate=self._on_log_rotated, on_error=self._on_log_failed)
        for s in self.sessions:
            if self.config.logging.tlog and isinstance(s, VehicleSession):
                # (MAVSDK owns its port: the companion never sees its frames)
                tlog = TlogWriter(self.log_dir / f"{s.name}.tlog", rotation=rotation,
                                  on_rotate=self._on_log_rotated, on_error=self._on_log_failed)
                self.tlogs.append(tlog)
                s.tlog = tlog
        sidecar = self.log_dir / "companion.json"
        try:
            start_new_file(sidecar)  # an earlier start's becomes companion.1.json
            self._write_sidecar(sidecar)
        except OSError as exc:
            self._on_log_failed(failure_info(sidecar, "write", exc))

    def _write_sidecar(self, path: Path) -> None:
        write_sidecar(path, {
            "epoch_utc": self.clock.epoch_utc, "time_scale": self.clock.time_scale,
            "dry_run": self.dry_run, "source": self.source,
            # (what this start writes; each line says its own, the reader goes by the line)
            "tick_format": self.config.logging.tick_format,
            "config": json.loads(self.config.model_dump_json()),
            "vehicles": [{"name": s.name, "sysid": s.config.sysid, "link": s.config.link,
                          "tlog": s.tlog.path.name if isinstance(s, VehicleSession)
                          and s.tlog is not None else None}
                         for s in self.sessions]})

    def _close_logs(self) -> None:
        if self.events is not None:  # what the bounded logs and queues did (the soak reads it)
            self.events.write({"t_s": round(self.clock.mission_time_s(), 3), "vehicle": None,
                               "event": "resources", "logs": {
                                   lg.path.name: lg.stats() for lg in (self.jsonl, self.events)
                                   if lg is not None} | {
                                   t.path.name: {"frames": t.frames_written,
                                                 "bytes": t.bytes_written,
                                                 "rotations": t.rotations,
                                                 "failed": t.failed} for t in self.tlogs},
                               # (a MAVSDK session's commands are MAVSDK's own)
                               "commands": {s.name: vars(s.commands.stats)
                                            for s in self.sessions
                                            if isinstance(s, VehicleSession)}})
        for lg in (self.jsonl, self.events):
            if lg is not None:
                lg.close()
        for tlog in self.tlogs:
            tlog.close()
